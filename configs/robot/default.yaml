# Dual-arm robot (Hydra group "robot"; jaxtoss.robot.DualArm.from_config and
# jaxtoss.robot.load_scene read these keys). Facts: the reference setup facts (shared/reference/setup.md).
# Which arm is left is a choice: the authors' lab had the iiwa 7 on the left (base at +y).
left: iiwa7
right: iiwa14
# Base positions in the dual-arm (world) frame, left first; both bases face +x.
base_positions:
  - [0.0, 0.51, 0.0]
  - [0.0, -0.51, 0.0]
# Pad distance beyond the flange along flange z (authors' simulation; 0.175 / 0.195 real).
tool_length: 0.115
