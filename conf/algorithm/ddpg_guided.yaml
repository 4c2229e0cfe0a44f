# DDPG guided by course-based LOS (not in the letter; docs/training.md, "The guided recipe"):
# the letter's DDPG loss and networks with five additions measured together over seeds 0-4
# (experiments/results/LOG.md, 2026-12-22 and 2026-12-24):
# - prior: clos, a jump-start (behaviour cloning of CLOS, then the critic alone);
# - prior_pull: 1.0, a pull toward CLOS far from the path (nil on it);
# - pf_features: course, CLOS's two angles as inputs of both PF networks;
# - critic_layer_norm: true;
# - actor_rate_penalty: 0.02, the actor pays the rate of its own command (the target's c).
# compile: true traces the update once (the same rule, faster; the screens ran with it).
# td3_guided.yaml extends it for the PF stages of +experiment=guided and guided_pf; guided's
# formation stage trains with these values.
defaults:
  - ddpg
  - _self_
prior: clos
prior_pull: 1.0
pf_features: course
critic_layer_norm: true
actor_rate_penalty: 0.02
compile: true
