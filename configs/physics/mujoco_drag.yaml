# Model mismatch: MuJoCo's own fluid model (inertia box, per axis) instead of the paper's
# isotropic drag (Eq. 7) that the planner assumes (jaxtoss.sim.drag).
defaults:
  - schema
  - _self_
drag: mujoco
