# Sec. 7.3 (Fig. 25-27): tossing against placing, the whole cycle's time and energy
# (E = sum_i int |qdot_i| |tau_i| dt) at 0.10-0.45 m/s.
#   python experiments/study.py -m +study=toss_vs_place backend=mujoco \
#     study.strategy=toss,place study.target_speed=0.10,0.20,0.30,0.45
# NEEDS A PHYSICS BACKEND: every backend runs both strategies (simulate(..., strategy=...)),
# but the joint torques of the energy (Episodes.energy) come from the mujoco/mjx backends; on
# the kinematic backend the job fails and says so (it never reports a result without them).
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
