# The physics plants' settings: jaxtoss.sim.PhysicsConfig, every default in the code.
defaults:
  - schema
  - _self_
