# Open X-Embodiment: Stanford HYDRA (Franka Panda), RLDS
# `stanford_hydra_dataset_converted_externally_to_rlds`, read by converters/oxe.py.
# Key layout: steps/observation/state (27) = [3 eef position, 4 eef quaternion, 3 eef euler,
# 7 joint angles at [10:17], 1 gripper at [17], ...] (SPEC section 4 gives the joints at [10:17];
# the OpenVLA loader reads [:3] + [7:10] as the eef pose, consistent with it),
# steps/observation/image and wrist_image (JPEG), steps/action (7) = [6 eef delta, 1 gripper],
# steps/language_instruction. Not checked against a downloaded features.json.
robot: oxe_stanford_hydra
description: OXE Stanford HYDRA, Franka Panda 7-DoF (state[10:17]), eef delta actions, binary gripper
instance_id: 106
converter: oxe
fps: 10  # OXE overview sheet: 10 Hz (unverified)
slot_schema_version: 1

state:
  - name: arm
    sources: [{field: steps/observation/state, index: [10, 11, 12, 13, 14, 15, 16]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4, arm0_joint5, arm0_joint6]
    unit: rad
  # The gripper value's position and scale inside state are not documented consistently (the
  # OpenVLA loader reads state[-3]): masked.

action:
  # action[6]: binary, 1 = close, 0 = open (the Octo / OpenVLA transforms invert it, 1 - x, to
  # reach +1 = open). That is already a closed ratio.
  - name: gripper
    sources: [{field: steps/action, index: [6]}]
    slots: [gripper_0]
    unit: closed_ratio

views:
  - {camera: image, source: steps/observation/image, role: third_person, modality: rgb}
  - {camera: wrist_image, source: steps/observation/wrist_image, role: wrist, modality: rgb}
