# Sec. 7.1 (Fig. 16-19): the tray at a constant belt speed, 1 mm motion-capture noise.
# The paper's speeds, one job each:
#   python experiments/study.py -m +study=constant_speed \
#     study.target_speed=0.10,0.15,0.20,0.25,0.30,0.35,0.40,0.45
defaults:
  - schema
  - _self_
name: constant_speed
title: constant belt speed (Sec. 7.1)
section: "7.1"
figures: Fig. 16-19
paper: [R9]
