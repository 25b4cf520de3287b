# Sec. 7.2.2 (Fig. 23-24): the tray pulled back (-0.15 m/s for 1 s) at a random moment in
# 4-6 s (BeltProfile defaults), while the robot reaches or carries the box.
#   python experiments/study.py +study=pull_back
defaults:
  - schema
  - _self_
name: pull_back
title: tray pulled back during the approach (Sec. 7.2.2)
section: "7.2.2"
figures: Fig. 23-24
paper: []
scenario:
  profile:
    kind: pull_back
