# Open X-Embodiment: CMU IAM Lab pick-up / insert (Franka Panda), RLDS
# `iamlab_cmu_pickup_insert_converted_externally_to_rlds`, read by converters/oxe.py.
# Key layout (as read by the OpenVLA loader): steps/observation/state (20) = [7 joint angles,
# 1 gripper status, 6 joint torques, 6 end-effector pose], steps/observation/image and
# wrist_image (JPEG), steps/action (8) = [3 eef position, 4 eef quaternion, 1 gripper],
# steps/language_instruction. Not checked against a downloaded features.json.
robot: oxe_iamlab_cmu_pickup_insert
description: OXE CMU IAM Lab pickup/insert, Franka Panda 7-DoF (state[:7]), absolute eef pose actions
instance_id: 104
converter: oxe
fps: 20  # OXE overview sheet: 20 Hz (unverified)
slot_schema_version: 1

state:
  - name: arm
    sources: [{field: steps/observation/state, index: [0, 1, 2, 3, 4, 5, 6]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4, arm0_joint5, arm0_joint6]
    unit: rad
  # state[7] "gripper status": its values (binary? width?) are not documented: masked.

action:
  # action[7]: binary gripper command, 1 = open, 0 = close (the OpenVLA transform passes it
  # unchanged into its +1 = open / 0 = close convention). Uncertain: taken from that loader, not
  # from the dataset authors.
  - name: gripper
    sources: [{field: steps/action, index: [7]}]
    slots: [gripper_0]
    unit: normalized
    conversion: {kind: closed_ratio, open: 1.0, closed: 0.0}
  # action[:7] is an absolute end-effector pose, not joints: joint action slots masked.

views:
  - {camera: image, source: steps/observation/image, role: third_person, modality: rgb}
  - {camera: wrist_image, source: steps/observation/wrist_image, role: wrist, modality: rgb}
