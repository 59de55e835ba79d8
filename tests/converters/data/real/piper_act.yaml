# Mapping for the REAL AgileX Piper set in ../shared/data/real/piper_act_v30 (LeRobot v3.0), written
# as a new user would from what is published (chenfei-source/ACT-robot-manipulation@befd64aa7765c72358fa61869b7e675a5e6bbffd):
# - docs/dataset.md: SO101 leader arm, Piper follower, LeRobot-record, 15 fps; docs/deployment.md
#   runs the policy with `--robot.type=piper --robot.use_degrees=false`: joints are not in degrees
#   but lerobot's RANGE_M100_100 normalization (lerobot 0.6 motors/motors_bus.py `_normalize`),
#   a joint's limit range mapped onto -100..100.
# - The range is taken as Piper's default joint limits (AgileX piper_sdk: j1 +-150 deg, j2 0..180,
#   j3 -170..0, j4 +-100, j5 +-70), which the data bears out: at rest (all joints 0 rad) joint_2
#   reads exactly -100 (its limit range starts at 0) and joint_3 reads 99.7 (its range ends at 0).
#   joint_6 is left masked: Piper plugins disagree on its range (+-120 deg or +-86 deg).
# - gripper.pos is lerobot's RANGE_0_100 (0..100), not mm: the leader's action spans exactly 0..100
#   and the follower's state 0.6..98.4 (meta/stats.json), past Piper's 70 mm stroke. 0 = closed: each
#   episode rests at ~1, opens to ~40-46 before the grasp, closes onto the grape (4-16), opens again.
# - action is the SO101 leader's 6 values (its own names); each tracks one follower joint three
#   frames later (mean |action - state| 0.4..2.4 on the -100..100 scale): shoulder_pan -> joint_1,
#   shoulder_lift -> joint_2, elbow_flex -> joint_3, wrist_flex -> joint_5, wrist_roll -> joint_6
#   (masked, as joint_6), gripper -> gripper. joint_4 is not commanded (its state barely moves).
# - The two AV1 views are declared in info.json but not in the repository: optional, left out.
robot: piper_act
description: AgileX Piper (joints 1-5 and gripper from lerobot's -100..100 / 0..100 normalization), no cameras on disk
instance_id: 92
converter: lerobot
slot_schema_version: 1
fps: 15

state:
  - name: arm
    sources: [{field: observation.state, names: [joint_1.pos, joint_2.pos, joint_3.pos, joint_4.pos, joint_5.pos]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4]
    unit: norm_m100_100
    conversion: {kind: range_to_rad, at_min: [-2.6179, 0.0, -2.967, -1.745, -1.22], at_max: [2.6179, 3.14, 0.0, 1.745, 1.22]}
  - name: gripper
    sources: [{field: observation.state, names: [gripper.pos]}]
    slots: [gripper_0]
    unit: norm_0_100
    conversion: {kind: closed_ratio, open: 100.0, closed: 0.0}
    verify_polarity_with: gripper

action:
  - name: arm
    sources: [{field: action, names: [shoulder_pan.pos, shoulder_lift.pos, elbow_flex.pos, wrist_flex.pos]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint4]
    unit: norm_m100_100
    conversion: {kind: range_to_rad, at_min: [-2.6179, 0.0, -2.967, -1.22], at_max: [2.6179, 3.14, 0.0, 1.22]}
  - name: gripper
    sources: [{field: action, names: [gripper.pos]}]
    slots: [gripper_0]
    unit: norm_0_100
    conversion: {kind: closed_ratio, open: 100.0, closed: 0.0}

views:
  - {camera: front, source: observation.images.front, role: front, modality: rgb, required: false}
  - {camera: wrist, source: observation.images.wrist, role: wrist, modality: rgb, required: false}
