# TD3 (Fujimoto, van Hoof and Meger 2018) on TorchRL's TD3Loss: twin critics (the TD target
# takes the smaller), target policy smoothing (algorithm.target_noise, target_noise_clip) and
# delayed actor and target updates. The same actor and critic networks and exploration as
# ddpg.yaml; what TD3 changes is below.
defaults:
  - ddpg
  - _self_
name: td3
policy_delay: 2          # Fujimoto et al.
