# TD3 guided by course-based LOS (not in the letter; docs/training.md, "The guided recipe"): the
# guided options of ddpg_guided.yaml on TD3's loss (twin critics, target policy smoothing, the
# actor and the targets updated every second critic step), with 128 x 128 networks, the pull
# toward CLOS with a 0.75 s course lead (docs/model.md, "A course lead") and a mirror-odd actor
# (docs/model.md, "A mirror-odd PFACN"); measured over seeds 0-6 (experiments/results/LOG.md,
# 2026-12-25, rule ODD). The PFACN of +experiment=guided_pf and guided.
defaults:
  - ddpg_guided
  - _self_
name: td3
policy_delay: 2          # Fujimoto et al. (as td3.yaml)
hidden: [128, 128]
prior_pull_course_lead: 0.75   # s
pf_mirror_odd: true
