# Sec. 7.3 (Fig. 25-27): tossing against placing, the whole cycle's time and energy
# (E = sum_i int |qdot_i| |tau_i| dt) at 0.10-0.45 m/s.
#   python experiments/study.py -m +study=toss_vs_place backend=mujoco \
#     study.strategy=toss,place study.target_speed=0.10,0.20,0.30,0.45
# NEEDS THE PHYSICS BACKEND: the place strategy (simulate(..., strategy=...)) and the joint
# torques (Episodes.energy) come from the mujoco/mjx backends; on a simulate()
# without them the job fails and says so (it never reports the kinematic toss as a result).
defaults:
  - schema
  - _self_
name: toss_vs_place
title: toss against place, cycle time and energy (Sec. 7.3)
section: "7.3"
figures: Fig. 25-27
paper: [R12]
strategy: place
requires: [strategy, energy]
