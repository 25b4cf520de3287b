# Fig. 16-17 and 20-21 of the paper from kinematic episodes (jaxtoss.sim.simulate, traced).
# python experiments/episode_figures.py [speed=0.3] [seed=0] [key=value ...]
# The controller's, planner's and estimator's defaults live in the code; this file holds the
# figures' own choices.
speed: 0.30                   # m/s, the constant trial of Fig. 16-17 (the paper's)
sinusoid:                     # the perturbed trial of Fig. 20-21 (the paper's values)
  speed: 0.30
  amplitude: 0.15
seed: 0                       # jax.random.key(seed): the same episode with and without adaptation
window: [3.0, 9.0]            # s, the time axis drawn
figures:
  fig16: episode_fig16_states.png          # positions and velocities of object and target
  fig17: episode_fig17_trajectories.png    # 3-D paths of both pads, the object, the target
  fig20: episode_fig20_no_adaptation.png   # |v| of pads, object, target and beta, beta = 1
  fig21: episode_fig21_adaptation.png      # the same episode with adaptation
docs_dir: docs/figures        # copies of the PNGs; null: none

hydra:
  run:
    dir: outputs/episode_figures/${now:%Y-%m-%d_%H-%M-%S}
