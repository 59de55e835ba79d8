# Open X-Embodiment: Berkeley Fanuc manipulation (Fanuc Mate 200iD, 6 joints), RLDS
# `berkeley_fanuc_manipulation`, read by converters/oxe.py.
# Key layout (as read by the OpenVLA loader): steps/observation/state (13) = [6 joint angles,
# 1 gripper open status, 6 joint velocities], steps/observation/end_effector_state (7),
# steps/observation/image and wrist_image (JPEG), steps/action (6) = eef delta (no gripper
# action), steps/language_instruction. Not checked against a downloaded features.json.
robot: oxe_berkeley_fanuc
description: OXE Berkeley Fanuc, 6-DoF arm (state[:6]), eef delta actions
instance_id: 107
converter: oxe
fps: 10  # OXE overview sheet: 10 Hz (unverified)
slot_schema_version: 1

state:
  # 6 joint angles in rad -> canonical joints 0..5; arm0_joint6 masked.
  - name: arm
    sources: [{field: steps/observation/state, index: [0, 1, 2, 3, 4, 5]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4, arm0_joint5]
    unit: rad
  # state[6] is documented as "gripper open status" but the OpenVLA loader inverts it to get
  # +1 = open, i.e. treats raw 1 as closed: the two readings contradict, so gripper_0 is masked.
  # state[7:13] are joint velocities: no slot.

# action (6) is an end-effector delta; there is no gripper action. Nothing is mapped.
action: []

views:
  - {camera: image, source: steps/observation/image, role: third_person, modality: rgb}
  - {camera: wrist_image, source: steps/observation/wrist_image, role: wrist, modality: rgb}
