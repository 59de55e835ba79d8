# Mapping for the REAL bimanual SO-101 cloth set in ../shared/data/real/bi_so101_cloth_v21 (LeRobot
# v2.1), written as a new user would, from what its repository publishes
# (WangzyNicole/Bimanual-Cloth-Manipulation@4c2af680cb06082c97586d8dbfec5168fb9e7945):
# - README.md: "arm1 (RHS)", "arm2 (LHS)", "cam0 = RHS, cam1 = LHS" wrist cameras, and
#   "arm1_j1 ... arm1_j6 | int32 | Arm 1 servo ticks (IDs 1-6)": STS3215 servos, 4096 counts per turn;
#   IDs 1-6 are SO-101's shoulder_pan, shoulder_lift, elbow_flex, wrist_flex, wrist_roll, gripper
#   (the order of arm1.json / arm2.json, its lerobot calibration files).
# - Angles as lerobot's DEGREES mode reads these servos (lerobot 0.6 motors/motors_bus.py
#   `_normalize`: (ticks - mid) * 360 / 4095, mid = (range_min + range_max) / 2 of the calibration):
#   zero = that mid per joint from arm1.json / arm2.json, resolution 4095 counts per 2 pi.
# - Left arm (LHS, arm2) -> arm0 slots, right arm (RHS, arm1) -> arm1 slots (SPEC section 1).
# Not mapped: the grippers (j6): their calibrated range is known (1425..2913, 1457..2873 ticks) but
# not which end is open, so the slots stay masked (SPEC: an unknown convention is never written).
robot: bi_so101_cloth
description: Bimanual SO-101 (two 5-joint arms in servo ticks, grippers not mapped), two wrist cameras
instance_id: 91
converter: lerobot
slot_schema_version: 1
fps: 20

state:
  - name: left_arm
    sources: [{field: observation.state, names: [arm2_j1, arm2_j2, arm2_j3, arm2_j4, arm2_j5]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4]
    unit: ticks
    conversion: {kind: ticks_to_rad, resolution: 4095, zero: [2005.5, 2063.5, 2022.5, 2003.0, 2047.5]}
  - name: right_arm
    sources: [{field: observation.state, names: [arm1_j1, arm1_j2, arm1_j3, arm1_j4, arm1_j5]}]
    slots: [arm1_joint0, arm1_joint1, arm1_joint2, arm1_joint3, arm1_joint4]
    unit: ticks
    conversion: {kind: ticks_to_rad, resolution: 4095, zero: [2110.0, 2030.0, 2008.0, 2012.0, 2047.5]}

action:
  - name: left_arm
    sources: [{field: action, names: [arm2_j1, arm2_j2, arm2_j3, arm2_j4, arm2_j5]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4]
    unit: ticks
    conversion: {kind: ticks_to_rad, resolution: 4095, zero: [2005.5, 2063.5, 2022.5, 2003.0, 2047.5]}
  - name: right_arm
    sources: [{field: action, names: [arm1_j1, arm1_j2, arm1_j3, arm1_j4, arm1_j5]}]
    slots: [arm1_joint0, arm1_joint1, arm1_joint2, arm1_joint3, arm1_joint4]
    unit: ticks
    conversion: {kind: ticks_to_rad, resolution: 4095, zero: [2110.0, 2030.0, 2008.0, 2012.0, 2047.5]}

views:
  - {camera: cam1, source: observation.images.cam1, role: left_wrist, modality: rgb}
  - {camera: cam0, source: observation.images.cam0, role: right_wrist, modality: rgb}
