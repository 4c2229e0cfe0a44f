# The trained PFACN (DDPG) as the guidance law: r_d = actor(X_PF).
# checkpoint: null uses the policy shipped in usv_marl/pretrained/pfacn.pt (make pretrained);
# any actor or stage checkpoint of a path-following stage works.
defaults:
  - guidance_schema
  - _self_
name: ddpg
checkpoint: null
ensemble: []      # [A.pt, B.pt, ...]: r_d combines these PFACNs' commands (a seed ensemble; beyond the letter)
ensemble_reduce: null   # mean | median of the members' r_d; null: mean for `ensemble`, a checkpoint's own rule
r_max: 0.5
