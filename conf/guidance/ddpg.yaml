# The trained PFACN (DDPG or TD3) as the guidance law: r_d = actor(X_PF).
# guidance.checkpoint=null (GuidanceConfig's default) uses the policy shipped in
# usv_marl/pretrained/pfacn.pt (make pretrained); any actor or stage checkpoint of a
# path-following stage works, and guidance.ensemble=[A.pt,B.pt,...] combines several.
defaults:
  - guidance_schema
  - _self_
name: ddpg
