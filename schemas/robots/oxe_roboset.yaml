# Open X-Embodiment: RoboSet (Franka Panda, RoboHive), RLDS `roboset`, read by converters/oxe.py.
# Key layout (as read by the Octo / OpenVLA loaders; the least certain of these mappings):
# steps/observation/state (8) = [7 joint angles, 1 gripper], image_left / image_right /
# image_top / image_wrist (JPEG); steps/action (8) = [7 joint targets, 1 gripper in -1 .. 1];
# steps/language_instruction. Not checked against a downloaded features.json.
robot: oxe_roboset
description: OXE RoboSet, Franka Panda 7-DoF (state[:7]), gripper command -1 open .. +1 closed
instance_id: 113
converter: oxe
fps: 5  # OXE overview sheet: 5 Hz (unverified)
slot_schema_version: 1

state:
  - name: arm
    sources: [{field: steps/observation/state, index: [0, 1, 2, 3, 4, 5, 6]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4, arm0_joint5, arm0_joint6]
    unit: rad
  # state[7] gripper: scale undocumented: masked.

action:
  # action[7]: -1 = open .. +1 = closed (the loaders clip to [0, 1] and invert it to reach
  # +1 = open). Mapped linearly -1 -> 0, +1 -> 1.
  - name: gripper
    sources: [{field: steps/action, index: [7]}]
    slots: [gripper_0]
    unit: normalized
    conversion: {kind: closed_ratio, open: -1.0, closed: 1.0}
  # action[:7]: RoboHive actions may be normalized to [-1, 1] rather than radians; until that is
  # checked the joint action slots stay masked.

views:
  - {camera: image_left, source: steps/observation/image_left, role: third_person, modality: rgb}
  - {camera: image_top, source: steps/observation/image_top, role: overhead, modality: rgb}
  - {camera: image_wrist, source: steps/observation/image_wrist, role: wrist, modality: rgb}
# Not mapped: image_right (one camera per role).
