# EXAMPLE (SPEC section 1, the 4-3-3-3-3 hand table): a bimanual LeRobot export whose hands record
# 10 actuators each as command counts 0..250, mapped onto the 16 slots of each hand. Not a shipped
# robot: copy it, rename robot / instance_id, and put YOUR hand's limits in.
#
#   rhinovla-convert lerobot /data/my_hands --robot configs/lerobot/hand10_counts.yaml --out out/hands
#
# The rules it follows (SPEC section 1):
# - only motor-actuated joints take hand slots; a joint coupled to another (here every PIP joint,
#   the thumb IP) or absent (middle finger abduction) stays masked: nothing shifts into its slot;
# - counts are converted to radians from the hand's stated limits: `range_to_rad` maps raw_min
#   (0 counts) to at_min and raw_max (250 counts) to at_max, one angle per column (lists). This
#   example's hand reads 250 when open: a flexion at 250 counts is 0 rad, at 0 counts fully bent.
#   The angles below are placeholders of the right sign and size: take yours from the vendor.
#
#   actuator (column)      hand slot (H)          at 0 counts   at 250 counts
#   thumb_abduction        H0  thumb_abd          1.10          0.0
#   thumb_rotation         H1  thumb_opp          1.60          0.0
#   thumb_flexion          H2  thumb_mcp          0.90          0.0
#   index_abduction        H4  index_abd         -0.30          0.30
#   index_flexion          H5  index_mcp          1.45          0.0
#   middle_flexion         H8  middle_mcp         1.45          0.0
#   ring_abduction         H10 ring_abd           0.30         -0.30
#   ring_flexion           H11 ring_mcp           1.45          0.0
#   little_abduction       H13 little_abd         0.30         -0.30
#   little_flexion         H14 little_mcp         1.45          0.0
#   (masked: H3 thumb_ip, H6 / H9 / H12 / H15 PIP joints, H7 middle_abd)
robot: hand10_counts_example
description: two 7-DoF arms in radians, two 10-actuator hands in counts 0..250 (example)
instance_id: 900
converter: lerobot
slot_schema_version: 1
fps: 30

state:
  - name: left_arm
    sources: [{field: observation.state, names: [left_arm_1, left_arm_2, left_arm_3, left_arm_4, left_arm_5, left_arm_6, left_arm_7]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4, arm0_joint5, arm0_joint6]
    unit: rad
  - name: left_hand
    sources: [{field: observation.state, names: [left_thumb_abduction, left_thumb_rotation, left_thumb_flexion, left_index_abduction, left_index_flexion,
                                                 left_middle_flexion, left_ring_abduction, left_ring_flexion, left_little_abduction, left_little_flexion]}]
    slots: [hand0_thumb_abd, hand0_thumb_opp, hand0_thumb_mcp, hand0_index_abd, hand0_index_mcp,
            hand0_middle_mcp, hand0_ring_abd, hand0_ring_mcp, hand0_little_abd, hand0_little_mcp]
    unit: ticks
    conversion:
      kind: range_to_rad
      raw_min: 0
      raw_max: 250
      at_min: [1.10, 1.60, 0.90, -0.30, 1.45, 1.45, 0.30, 1.45, 0.30, 1.45]
      at_max: [0.0, 0.0, 0.0, 0.30, 0.0, 0.0, -0.30, 0.0, -0.30, 0.0]
  - name: right_hand
    sources: [{field: observation.state, names: [right_thumb_abduction, right_thumb_rotation, right_thumb_flexion, right_index_abduction, right_index_flexion,
                                                 right_middle_flexion, right_ring_abduction, right_ring_flexion, right_little_abduction, right_little_flexion]}]
    slots: [hand1_thumb_abd, hand1_thumb_opp, hand1_thumb_mcp, hand1_index_abd, hand1_index_mcp,
            hand1_middle_mcp, hand1_ring_abd, hand1_ring_mcp, hand1_little_abd, hand1_little_mcp]
    unit: ticks
    conversion:
      kind: range_to_rad
      raw_min: 0
      raw_max: 250
      at_min: [1.10, 1.60, 0.90, -0.30, 1.45, 1.45, 0.30, 1.45, 0.30, 1.45]
      at_max: [0.0, 0.0, 0.0, 0.30, 0.0, 0.0, -0.30, 0.0, -0.30, 0.0]

action:
  - name: left_hand
    sources: [{field: action, names: [left_thumb_abduction, left_thumb_rotation, left_thumb_flexion, left_index_abduction, left_index_flexion,
                                      left_middle_flexion, left_ring_abduction, left_ring_flexion, left_little_abduction, left_little_flexion]}]
    slots: [hand0_thumb_abd, hand0_thumb_opp, hand0_thumb_mcp, hand0_index_abd, hand0_index_mcp,
            hand0_middle_mcp, hand0_ring_abd, hand0_ring_mcp, hand0_little_abd, hand0_little_mcp]
    unit: ticks
    conversion:
      kind: range_to_rad
      raw_min: 0
      raw_max: 250
      at_min: [1.10, 1.60, 0.90, -0.30, 1.45, 1.45, 0.30, 1.45, 0.30, 1.45]
      at_max: [0.0, 0.0, 0.0, 0.30, 0.0, 0.0, -0.30, 0.0, -0.30, 0.0]

views: []
