# The unified 72-D physical slot space (SPEC section 1). Data only: rhinovla_data.schema loads
# and validates it. A slot has ONE physical meaning across all robots; robots activate subsets.
# Every state/action vector in every dataset uses these indices. Limits are nominal bounds
# (slot unit) used by the validator to catch unit errors; they are not joint limits of any robot.
# Changing the meaning or order of a slot requires bumping `version`.
version: 1
dim: 72
units:
  rad: radian
  m: metre
  closed_ratio: 0 = fully open, 1 = fully closed
  m/s: metre per second
  rad/s: radian per second
  none: reserved, no unit
groups:
  arm_0: arm 0 canonical joints (single arm, or LEFT arm of a bimanual robot)
  arm_1: arm 1 canonical joints (RIGHT arm)
  grippers: parallel grippers 0 and 1
  hand_0: hand 0 active DoF H0-H15 (first / left dexterous hand)
  hand_1: hand 1 active DoF H0-H15 (second / right dexterous hand)
  head: head / neck roll, pitch, yaw
  torso: torso pitch, torso lift
  folded_leg: folded-leg mechanism joints
  waist: waist roll, pitch, yaw
  base: base velocity command vx, vy, yaw rate (actions are velocities)
  reserved: ALWAYS masked in state and action
reserved_group: reserved
slots:
- {index: 0, name: arm0_joint0, group: arm_0, unit: rad, limits: [-6.2832, 6.2832]}
- {index: 1, name: arm0_joint1, group: arm_0, unit: rad, limits: [-6.2832, 6.2832]}
- {index: 2, name: arm0_joint2, group: arm_0, unit: rad, limits: [-6.2832, 6.2832]}
- {index: 3, name: arm0_joint3, group: arm_0, unit: rad, limits: [-6.2832, 6.2832]}
- {index: 4, name: arm0_joint4, group: arm_0, unit: rad, limits: [-6.2832, 6.2832]}
- {index: 5, name: arm0_joint5, group: arm_0, unit: rad, limits: [-6.2832, 6.2832]}
- {index: 6, name: arm0_joint6, group: arm_0, unit: rad, limits: [-6.2832, 6.2832]}
- {index: 7, name: arm1_joint0, group: arm_1, unit: rad, limits: [-6.2832, 6.2832]}
- {index: 8, name: arm1_joint1, group: arm_1, unit: rad, limits: [-6.2832, 6.2832]}
- {index: 9, name: arm1_joint2, group: arm_1, unit: rad, limits: [-6.2832, 6.2832]}
- {index: 10, name: arm1_joint3, group: arm_1, unit: rad, limits: [-6.2832, 6.2832]}
- {index: 11, name: arm1_joint4, group: arm_1, unit: rad, limits: [-6.2832, 6.2832]}
- {index: 12, name: arm1_joint5, group: arm_1, unit: rad, limits: [-6.2832, 6.2832]}
- {index: 13, name: arm1_joint6, group: arm_1, unit: rad, limits: [-6.2832, 6.2832]}
- {index: 14, name: gripper_0, group: grippers, unit: closed_ratio, limits: [0.0, 1.0], note: '0 = fully open, 1 = fully closed'}
- {index: 15, name: gripper_1, group: grippers, unit: closed_ratio, limits: [0.0, 1.0], note: '0 = fully open, 1 = fully closed'}
- {index: 16, name: hand0_thumb_abd, group: hand_0, unit: rad, limits: [-1.6, 2.6]}
- {index: 17, name: hand0_thumb_opp, group: hand_0, unit: rad, limits: [-1.6, 2.6]}
- {index: 18, name: hand0_thumb_mcp, group: hand_0, unit: rad, limits: [-1.6, 2.6]}
- {index: 19, name: hand0_thumb_ip, group: hand_0, unit: rad, limits: [-1.6, 2.6]}
- {index: 20, name: hand0_index_abd, group: hand_0, unit: rad, limits: [-1.6, 2.6]}
- {index: 21, name: hand0_index_mcp, group: hand_0, unit: rad, limits: [-1.6, 2.6]}
- {index: 22, name: hand0_index_pip, group: hand_0, unit: rad, limits: [-1.6, 2.6]}
- {index: 23, name: hand0_middle_abd, group: hand_0, unit: rad, limits: [-1.6, 2.6]}
- {index: 24, name: hand0_middle_mcp, group: hand_0, unit: rad, limits: [-1.6, 2.6]}
- {index: 25, name: hand0_middle_pip, group: hand_0, unit: rad, limits: [-1.6, 2.6]}
- {index: 26, name: hand0_ring_abd, group: hand_0, unit: rad, limits: [-1.6, 2.6]}
- {index: 27, name: hand0_ring_mcp, group: hand_0, unit: rad, limits: [-1.6, 2.6]}
- {index: 28, name: hand0_ring_pip, group: hand_0, unit: rad, limits: [-1.6, 2.6]}
- {index: 29, name: hand0_little_abd, group: hand_0, unit: rad, limits: [-1.6, 2.6]}
- {index: 30, name: hand0_little_mcp, group: hand_0, unit: rad, limits: [-1.6, 2.6]}
- {index: 31, name: hand0_little_pip, group: hand_0, unit: rad, limits: [-1.6, 2.6]}
- {index: 32, name: hand1_thumb_abd, group: hand_1, unit: rad, limits: [-1.6, 2.6]}
- {index: 33, name: hand1_thumb_opp, group: hand_1, unit: rad, limits: [-1.6, 2.6]}
- {index: 34, name: hand1_thumb_mcp, group: hand_1, unit: rad, limits: [-1.6, 2.6]}
- {index: 35, name: hand1_thumb_ip, group: hand_1, unit: rad, limits: [-1.6, 2.6]}
- {index: 36, name: hand1_index_abd, group: hand_1, unit: rad, limits: [-1.6, 2.6]}
- {index: 37, name: hand1_index_mcp, group: hand_1, unit: rad, limits: [-1.6, 2.6]}
- {index: 38, name: hand1_index_pip, group: hand_1, unit: rad, limits: [-1.6, 2.6]}
- {index: 39, name: hand1_middle_abd, group: hand_1, unit: rad, limits: [-1.6, 2.6]}
- {index: 40, name: hand1_middle_mcp, group: hand_1, unit: rad, limits: [-1.6, 2.6]}
- {index: 41, name: hand1_middle_pip, group: hand_1, unit: rad, limits: [-1.6, 2.6]}
- {index: 42, name: hand1_ring_abd, group: hand_1, unit: rad, limits: [-1.6, 2.6]}
- {index: 43, name: hand1_ring_mcp, group: hand_1, unit: rad, limits: [-1.6, 2.6]}
- {index: 44, name: hand1_ring_pip, group: hand_1, unit: rad, limits: [-1.6, 2.6]}
- {index: 45, name: hand1_little_abd, group: hand_1, unit: rad, limits: [-1.6, 2.6]}
- {index: 46, name: hand1_little_mcp, group: hand_1, unit: rad, limits: [-1.6, 2.6]}
- {index: 47, name: hand1_little_pip, group: hand_1, unit: rad, limits: [-1.6, 2.6]}
- {index: 48, name: head_roll, group: head, unit: rad, limits: [-3.1416, 3.1416]}
- {index: 49, name: head_pitch, group: head, unit: rad, limits: [-3.1416, 3.1416]}
- {index: 50, name: head_yaw, group: head, unit: rad, limits: [-3.1416, 3.1416]}
- {index: 51, name: torso_pitch, group: torso, unit: rad, limits: [-3.1416, 3.1416]}
- {index: 52, name: torso_lift, group: torso, unit: m, limits: [-1.0, 2.0]}
- {index: 53, name: leg_fold_0, group: folded_leg, unit: rad, limits: [-3.1416, 3.1416]}
- {index: 54, name: leg_fold_1, group: folded_leg, unit: rad, limits: [-3.1416, 3.1416]}
- {index: 55, name: waist_roll, group: waist, unit: rad, limits: [-3.1416, 3.1416]}
- {index: 56, name: waist_pitch, group: waist, unit: rad, limits: [-3.1416, 3.1416]}
- {index: 57, name: waist_yaw, group: waist, unit: rad, limits: [-3.1416, 3.1416]}
- {index: 58, name: base_vx, group: base, unit: m/s, limits: [-3.0, 3.0], note: 'action: velocity command'}
- {index: 59, name: base_vy, group: base, unit: m/s, limits: [-3.0, 3.0], note: 'action: velocity command'}
- {index: 60, name: base_yaw_rate, group: base, unit: rad/s, limits: [-6.2832, 6.2832], note: 'action: velocity command'}
- {index: 61, name: reserved_61, group: reserved, unit: none, limits: null, note: always masked}
- {index: 62, name: reserved_62, group: reserved, unit: none, limits: null, note: always masked}
- {index: 63, name: reserved_63, group: reserved, unit: none, limits: null, note: always masked}
- {index: 64, name: reserved_64, group: reserved, unit: none, limits: null, note: always masked}
- {index: 65, name: reserved_65, group: reserved, unit: none, limits: null, note: always masked}
- {index: 66, name: reserved_66, group: reserved, unit: none, limits: null, note: always masked}
- {index: 67, name: reserved_67, group: reserved, unit: none, limits: null, note: always masked}
- {index: 68, name: reserved_68, group: reserved, unit: none, limits: null, note: always masked}
- {index: 69, name: reserved_69, group: reserved, unit: none, limits: null, note: always masked}
- {index: 70, name: reserved_70, group: reserved, unit: none, limits: null, note: always masked}
- {index: 71, name: reserved_71, group: reserved, unit: none, limits: null, note: always masked}
hand_layout:
  description: per-hand 4-3-3-3-3 allocation, thumb to little finger; H = offset inside the 16 hand slots
  offsets:
  - {h: 0, suffix: thumb_abd, finger: thumb, motion: abduction/adduction}
  - {h: 1, suffix: thumb_opp, finger: thumb, motion: opposition rotation}
  - {h: 2, suffix: thumb_mcp, finger: thumb, motion: MCP flexion/extension}
  - {h: 3, suffix: thumb_ip, finger: thumb, motion: IP flexion/extension}
  - {h: 4, suffix: index_abd, finger: index, motion: abduction/adduction}
  - {h: 5, suffix: index_mcp, finger: index, motion: MCP flexion/extension}
  - {h: 6, suffix: index_pip, finger: index, motion: PIP flexion/extension}
  - {h: 7, suffix: middle_abd, finger: middle, motion: abduction/adduction}
  - {h: 8, suffix: middle_mcp, finger: middle, motion: MCP flexion/extension}
  - {h: 9, suffix: middle_pip, finger: middle, motion: PIP flexion/extension}
  - {h: 10, suffix: ring_abd, finger: ring, motion: abduction/adduction}
  - {h: 11, suffix: ring_mcp, finger: ring, motion: MCP flexion/extension}
  - {h: 12, suffix: ring_pip, finger: ring, motion: PIP flexion/extension}
  - {h: 13, suffix: little_abd, finger: little, motion: abduction/adduction}
  - {h: 14, suffix: little_mcp, finger: little, motion: MCP flexion/extension}
  - {h: 15, suffix: little_pip, finger: little, motion: PIP flexion/extension}
  hand_groups:
    hand_0: 16
    hand_1: 32
