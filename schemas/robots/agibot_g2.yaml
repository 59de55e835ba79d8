# AgiBot G2, AgiBot World 2026 archives: LeRobot v2.1 datasets, robot_type g2a (SPEC section 4).
# Read by converters/agibot_g2.py. Validated on load against schemas/slots72.yaml and
# schemas/views.yaml.
#
# The layout of `observation.state` / `action` varies per archive; info.json describes it with
# `field_descriptions` (formats accepted: rhinovla_data/lerobot_source.py). Every source below
# therefore names a SUB-FIELD (`subfield:`) and reads columns inside it (`index:` = position
# within the sub-field, or `names:` = column names from the archive's metadata), never a fixed
# position in the field. An archive whose field_descriptions lack a sub-field used by a
# required entry is quarantined with a reason naming its info.json and the sub-field.
#
# Sub-field and column names used here are the converter's assumption about the release
# (left_arm, right_arm, left_effector, right_effector, waist, head; joint names as written by
# converters/lerobot_fixtures.py): the real info.json could not be checked when this file was
# written. If a release spells them differently, edit the names here; nothing else changes.
robot: agibot_g2
description: AgiBot G2, bimanual 7-DoF arms, split parallel grippers, 5-joint waist, 3-joint head
instance_id: 10
converter: agibot_g2
slot_schema_version: 1
fps: 30

state:
  - name: left_arm
    sources: [{field: observation.state, subfield: left_arm, index: [0, 1, 2, 3, 4, 5, 6]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4, arm0_joint5, arm0_joint6]
    unit: rad
  - name: right_arm
    sources: [{field: observation.state, subfield: right_arm, index: [0, 1, 2, 3, 4, 5, 6]}]
    slots: [arm1_joint0, arm1_joint1, arm1_joint2, arm1_joint3, arm1_joint4, arm1_joint5, arm1_joint6]
    unit: rad
  # Gripper state: observed in [-0.91, 0] with 0 = open, i.e. the OPPOSITE sign to G1's
  # 0..120 "mm" signal. closed_ratio maps open 0.0 -> 0 and closed -0.91 -> 1 (unit
  # `normalized`: a dimensionless stroke position, not a width). The polarity is verified per
  # episode against the action gripper; a disagreeing state slot is masked with a warning.
  - name: left_gripper
    sources: [{field: observation.state, subfield: left_effector, index: [0]}]
    slots: [gripper_0]
    unit: normalized
    conversion: {kind: closed_ratio, open: 0.0, closed: -0.91}
    verify_polarity_with: left_gripper
  - name: right_gripper
    sources: [{field: observation.state, subfield: right_effector, index: [0]}]
    slots: [gripper_1]
    unit: normalized
    conversion: {kind: closed_ratio, open: 0.0, closed: -0.91}
    verify_polarity_with: right_gripper
  # Head (3 joints) and waist (5 joints): mapped ONLY by column name, one joint per entry, and
  # only where the name states the physical role (roll / pitch / yaw / lift). A joint whose
  # name the archive does not give (or gives differently) is not placed: its slot stays masked
  # (with a warning) and nothing shifts. Raw order inside the sub-field does not matter.
  #   head:  head_roll -> D48, head_pitch -> D49, head_yaw -> D50
  #   waist: waist_torso_pitch -> D51 torso pitch, waist_lift -> D52 torso lift (m),
  #          waist_roll -> D55, waist_pitch -> D56, waist_yaw -> D57
  - {name: head_roll, sources: [{field: observation.state, subfield: head, names: [head_roll]}], slots: [head_roll], unit: rad, required: false}
  - {name: head_pitch, sources: [{field: observation.state, subfield: head, names: [head_pitch]}], slots: [head_pitch], unit: rad, required: false}
  - {name: head_yaw, sources: [{field: observation.state, subfield: head, names: [head_yaw]}], slots: [head_yaw], unit: rad, required: false}
  - {name: torso_pitch, sources: [{field: observation.state, subfield: waist, names: [waist_torso_pitch]}], slots: [torso_pitch], unit: rad, required: false}
  - {name: torso_lift, sources: [{field: observation.state, subfield: waist, names: [waist_lift]}], slots: [torso_lift], unit: m, required: false}
  - {name: waist_roll, sources: [{field: observation.state, subfield: waist, names: [waist_roll]}], slots: [waist_roll], unit: rad, required: false}
  - {name: waist_pitch, sources: [{field: observation.state, subfield: waist, names: [waist_pitch]}], slots: [waist_pitch], unit: rad, required: false}
  - {name: waist_yaw, sources: [{field: observation.state, subfield: waist, names: [waist_yaw]}], slots: [waist_yaw], unit: rad, required: false}
  # No base velocity in state (the base state, if any, is a pose): base slots stay masked.

action:
  - name: left_arm
    sources: [{field: action, subfield: left_arm, index: [0, 1, 2, 3, 4, 5, 6]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4, arm0_joint5, arm0_joint6]
    unit: rad
  - name: right_arm
    sources: [{field: action, subfield: right_arm, index: [0, 1, 2, 3, 4, 5, 6]}]
    slots: [arm1_joint0, arm1_joint1, arm1_joint2, arm1_joint3, arm1_joint4, arm1_joint5, arm1_joint6]
    unit: rad
  # Gripper command: 0 = open, 1 = closed (the AgiBot command convention, as on G1). It is the
  # reference the state gripper's polarity is checked against.
  - name: left_gripper
    sources: [{field: action, subfield: left_effector, index: [0]}]
    slots: [gripper_0]
    unit: closed_ratio
  - name: right_gripper
    sources: [{field: action, subfield: right_effector, index: [0]}]
    slots: [gripper_1]
    unit: closed_ratio
  - {name: head_roll, sources: [{field: action, subfield: head, names: [head_roll]}], slots: [head_roll], unit: rad, required: false}
  - {name: head_pitch, sources: [{field: action, subfield: head, names: [head_pitch]}], slots: [head_pitch], unit: rad, required: false}
  - {name: head_yaw, sources: [{field: action, subfield: head, names: [head_yaw]}], slots: [head_yaw], unit: rad, required: false}
  - {name: torso_pitch, sources: [{field: action, subfield: waist, names: [waist_torso_pitch]}], slots: [torso_pitch], unit: rad, required: false}
  - {name: torso_lift, sources: [{field: action, subfield: waist, names: [waist_lift]}], slots: [torso_lift], unit: m, required: false}
  - {name: waist_roll, sources: [{field: action, subfield: waist, names: [waist_roll]}], slots: [waist_roll], unit: rad, required: false}
  - {name: waist_pitch, sources: [{field: action, subfield: waist, names: [waist_pitch]}], slots: [waist_pitch], unit: rad, required: false}
  - {name: waist_yaw, sources: [{field: action, subfield: waist, names: [waist_yaw]}], slots: [waist_yaw], unit: rad, required: false}

# `source` is the archive's LeRobot video key. Every view listed must exist in every archive
# converted into one output (a LeRobot dataset has one fixed set of video features): an archive
# lacking one is quarantined with a reason naming its info.json. Remove views your archives lack.
views:
  - {camera: head_color, source: observation.images.head_color, role: head, modality: rgb}
  - {camera: hand_left_color, source: observation.images.hand_left_color, role: left_wrist, modality: rgb}
  - {camera: hand_right_color, source: observation.images.hand_right_color, role: right_wrist, modality: rgb}
  - {camera: back_left_fisheye_color, source: observation.images.back_left_fisheye_color, role: back_left, modality: rgb}
  - {camera: back_right_fisheye_color, source: observation.images.back_right_fisheye_color, role: back_right, modality: rgb}
# Not mapped (up to 7 G2 cameras):
#  - head depth: in a LeRobot v2.1 mp4 it is an 8-bit (or unknown-scale) encoding, not uint16
#    millimetres; a head/depth view needs a verified decoding to mm first.
#  - a front / third-person camera: its mounting (on the robot or fixed in the scene) is not
#    established; add {role: front} or {role: third_person} once it is.
