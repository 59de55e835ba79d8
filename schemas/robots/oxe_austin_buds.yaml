# Open X-Embodiment: UT Austin BUDS (Franka Panda), RLDS `austin_buds_dataset_converted_externally_to_rlds`, read by converters/oxe.py.
# Key layout (OXE dataset card as reproduced in the Octo / OpenVLA loaders):
# steps/observation/state (24) = [7 joint angles, 1 gripper position, 16 end-effector
# homogeneous matrix], steps/observation/image and wrist_image (128x128 JPEG), steps/action (7)
# = [6 end-effector delta, 1 gripper], steps/language_instruction. Not checked against a
# downloaded features.json.
robot: oxe_austin_buds
description: OXE UT Austin BUDS, Franka Panda 7-DoF (state[:7]), end-effector delta actions, +-1 gripper command
instance_id: 102
converter: oxe
fps: 20  # OXE overview sheet: 20 Hz (unverified)
slot_schema_version: 1

state:
  - name: arm
    sources: [{field: steps/observation/state, index: [0, 1, 2, 3, 4, 5, 6]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4, arm0_joint5, arm0_joint6]
    unit: rad
  # state[7] "gripper position": a width, but whether it is the full Panda stroke (0 .. 0.08 m)
  # or one finger (0 .. 0.04 m) is not documented, and a wrong stroke would give a plausible but
  # wrong closed ratio. Left masked. Once verified, enable with e.g.:
  #   - {name: gripper, sources: [{field: steps/observation/state, index: [7]}], slots: [gripper_0],
  #      unit: m, conversion: {kind: closed_ratio, open: 0.08, closed: 0.0}, verify_polarity_with: gripper}

action:
  # action[6]: -1 = open, +1 = close (the Octo / OpenVLA transforms clip it to [0, 1] and invert
  # it to reach their +1 = open convention, so raw +1 is closed). Linear -1 -> 0, +1 -> 1.
  - name: gripper
    sources: [{field: steps/action, index: [6]}]
    slots: [gripper_0]
    unit: normalized
    conversion: {kind: closed_ratio, open: -1.0, closed: 1.0}
  # action[:6] is an end-effector delta: joint action slots stay masked.

views:
  - {camera: image, source: steps/observation/image, role: third_person, modality: rgb}
  - {camera: wrist_image, source: steps/observation/wrist_image, role: wrist, modality: rgb}
