# experiments/render_episode.py: one simulated episode of a study, rendered to a GIF or MP4.
#   python experiments/render_episode.py +study=constant_speed             # docs/figures/toss.gif
#   python experiments/render_episode.py +study=pull_back episode=3 out=pull_back.mp4
# The study (configs/study/*.yaml) gives the scenario and the controller's settings; the
# episode is simulated again with its trace (simulate(..., n_trace=episode + 1)) and replayed in
# the MuJoCo scene offscreen (MUJOCO_GL, egl by default; jaxtoss.sim.render).
backend: kinematic            # the simulate() backend whose trace is replayed
episode: 0                    # which episode of the study (its key: split(key(study.seed), n)[episode])
out: docs/figures/toss.gif    # .gif (Pillow) or .mp4 (ffmpeg); relative paths: the checkout's
fps: 12                       # frames per simulated second
width: 400
height: 300
t_start: 3.5                  # first time drawn (s): the robot waits in standby before
t_end: 7.5                    # last time drawn (s); null: the end of the trace
camera:                       # a free camera (jaxtoss.sim.render.DEFAULT_CAMERA's keys)
  lookat: [0.6, 0.0, 0.25]
  distance: 2.4
  azimuth: 150.0
  elevation: -25.0

hydra:
  run:
    dir: outputs/render/${now:%Y-%m-%d_%H-%M-%S}
