# Episodes of one scenario per belt speed and adaptation flag, into a resumable CSV table, and
# the paper's Fig. 18 (error per speed) and Fig. 22 (histograms with / without adaptation).
#   python experiments/simulate.py speeds=[0.2,0.3,0.4] n_episodes=5
#   python experiments/simulate.py scenario.profile.kind=sinusoid adaptation=[true,false]
#   python experiments/simulate.py physics=mujoco_drag backend=mujoco   # (MJX refuses the fluid)
#   python experiments/simulate.py backend=mjx batch_size=1000          # (a GPU)
# Scenario and physics are jaxtoss.sim.Scenario / PhysicsConfig (defaults in the code); the
# belt speed of each condition replaces scenario.profile.speed.
defaults:
  - physics: default
  - scenario: default         # jaxtoss.sim.Scenario (the paper's trial; override its keys)
  - _self_
name: constant                # the table's folder: <results_dir>/<name>/episodes.csv
backend: mujoco               # kinematic, mujoco (MuJoCo C on the host) or mjx
speeds: [0.30]                # m/s, one condition each
adaptation: [true]            # [true, false]: with and without (Fig. 22)
n_episodes: 5                 # per condition
chunk_size: 5                 # episodes per simulate call: the unit of resumption
seed: 0                       # jax.random.key(seed), folded with the speed per condition
method: null                  # MJX batch method: null picks (map on a CPU, vmap on a GPU)
batch_size: null              # MJX episodes per compiled call (null: the chunk)
threads: 1                    # MuJoCo C host threads over episodes
x64: false
results_dir: outputs/simulate
figures:
  fig18: sim_fig18_error_per_speed.png     # when there are several speeds
  fig22: sim_fig22_error_histograms.png    # when both adaptation flags were run
docs_dir: docs/figures        # copies of the PNGs; null: none
compilation_cache: ${oc.env:JAXTOSS_CACHE_DIR,"~/.cache/jaxtoss/jax"}  # null: none
cpu_devices: auto             # JAX CPU devices: auto = one per core (a batch's episodes split over them); 1: one

hydra:
  run:
    dir: ${results_dir}/${name}/hydra/${now:%Y-%m-%d_%H-%M-%S}
