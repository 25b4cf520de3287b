# The contact grasp (MuJoCo C only): the pads squeeze the box and friction holds it, no weld.
# Its release needs the hands to let go cleanly: release velocities nearly across the grasp
# axis (into a pad otherwise) and a follow-through, the pads moving with the free box while
# they open (docs/simulation.md):
#   python experiments/simulate.py physics=contact backend=mujoco
defaults:
  - schema
  - _self_
grasp: contact
agent:
  controller:
    follow_through: 0.08
  planner:
    release:
      max_grasp_axis_speed: 0.1
  carry_planner:
    release:
      max_grasp_axis_speed: 0.1
