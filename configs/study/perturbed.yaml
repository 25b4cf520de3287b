# Sec. 7.2 (Fig. 20-22): the belt speed perturbed, v = 0.30 + 0.15 sin((2 pi + 0.2 U(0, 2 pi)) t),
# with and without the adaptation of Eq. 38-41:
#   python experiments/study.py -m +study=perturbed study.adaptation=true,false
# and with the periodic belt predictor (beyond the paper; jaxtoss.motion.periodic):
#   python experiments/study.py -m +study=perturbed study.kinematic.periodic.enabled=true
defaults:
  - schema
  - _self_
name: perturbed
title: sinusoidal belt-speed perturbation (Sec. 7.2)
section: "7.2"
figures: Fig. 20-22
paper: [R10, R11]
adaptation: true
scenario:
  profile:
    kind: sinusoid            # amplitude, omega, omega_spread: the paper's (BeltProfile defaults)
