# TD3 guided by course-based LOS (not in the letter; docs/training.md, "The guided recipe"): the
# guided options of ddpg_guided.yaml on TD3's loss (twin critics, target policy smoothing, the
# actor and the targets updated every second critic step), with 128 x 128 networks and the price
# on the actor's own command rate raised to 0.5; measured over seeds 0-6 (experiments/results/
# LOG.md, 2026-12-25, rules MIDR and R5F). The PFACN of +experiment=guided_pf and guided.
defaults:
  - ddpg_guided
  - _self_
name: td3
policy_delay: 2          # Fujimoto et al. (as td3.yaml)
hidden: [128, 128]
actor_rate_penalty: 0.5
