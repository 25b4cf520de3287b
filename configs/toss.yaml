# Main job: python -m jaxtoss [key=value ...]   (python -m jaxtoss --help)
# Plans a toss of the object onto the moving target with jaxtoss.plan_toss. The defaults of
# every setting live in the code (jaxtoss.PlannerConfig, jaxtoss.TossObject, ...) and reach
# Hydra as structured configs (jaxtoss.config); this file holds only the job's own keys.
defaults:
  - planner: default          # jaxtoss.PlannerConfig: release solver, intercept search, robot path
  - object: paper_box         # jaxtoss.OBJECTS: paper_box | sim_box | small_box | open_box | bottles_pack
  - robot: default            # the dual arm (jaxtoss.robot.DualArm.from_config)
  - _self_

target:                       # the tray on the conveyor (setup.md): position and velocity estimates
  position: [0.75, 2.0, 0.25] # m, centre of the tray's surface
  velocity: [0.0, -0.3, 0.0]  # m/s, along the belt towards the robot
eta: null                     # 1/m; null: from the object (Eq. 8)
workspace: null               # tossable-workspace .npz of this object; null: the shipped one
x64: false                    # float64 throughout
compilation_cache: ${oc.env:JAXTOSS_CACHE_DIR,"~/.cache/jaxtoss/jax"}  # null: no persistent cache
figure: plan.png              # written into the run directory
plan_file: plan.json          # the plan (or why there is none), machine-readable

hydra:
  run:
    dir: outputs/toss/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
  help:
    app_name: jaxtoss
    header: |
      jaxtoss: plan a toss of a box onto a tray moving on a conveyor (Bombile & Billard).

      Finds the intercept on the tray's predicted path with the highest tossable likelihood,
      the feasible release state of both arms there, the box's flight, the robot's path and
      when the robot must start (the tray's state-to-go). Prints the plan and writes
      plan.json and plan.png into outputs/toss/<date>/. Exit status 0: a plan; 1: no plan
      (the cause is printed); 2: an invalid setting.
    footer: |
      Main keys (SI units):
        target.position=[x,y,z]     m, tray surface centre        (default [0.75,2.0,0.25])
        target.velocity=[vx,vy,vz]  m/s                            (default [0,-0.3,0])
        object=NAME                 paper_box (0.26 m, 1.9 kg), sim_box, small_box, open_box,
                                    bottles_pack; or object.mass=2.1 object.size=[...]
        eta=VALUE                   1/m, overrides the object's drag parameter
        planner.backend=jax|clarabel           QP backend of the release solver (jax)
        planner.release.max_release_spin=0.1   rad/s, box spin allowed at release
        planner.release.landing_tol=0.05       m, accepted landing error
        planner.max_candidates=8               intercepts tried on the path
        workspace=PATH              tossable workspace of another object (.npz)
        x64=true                    float64
        compilation_cache=null      no persistent JAX compilation cache
      Every setting: python -m jaxtoss --cfg job
      Example: python -m jaxtoss target.velocity=[0,-0.45,0] planner.backend=clarabel
    template: |
      ${hydra.help.header}
      ${hydra.help.footer}
