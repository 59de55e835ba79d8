# Open X-Embodiment: Functional Manipulation Benchmark (Franka Panda), RLDS `fmb`, read by
# converters/oxe.py.
# Key layout (as read by the Octo / OpenVLA loaders): steps/observation/joint_pos (7),
# joint_vel (7), eef_pose (7), state_gripper_pose (scalar), image_side_1 / image_side_2 /
# image_wrist_1 / image_wrist_2 (JPEG) and depth_* views; steps/action (7) = [6 eef delta,
# 1 gripper]; steps/language_instruction. Not checked against a downloaded features.json.
robot: oxe_fmb
description: OXE FMB, Franka Panda 7-DoF (joint_pos), eef delta actions
instance_id: 110
converter: oxe
fps: 10  # OXE overview sheet: 10 Hz (unverified)
slot_schema_version: 1

state:
  - name: arm
    sources: [{field: steps/observation/joint_pos, index: [0, 1, 2, 3, 4, 5, 6]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4, arm0_joint5, arm0_joint6]
    unit: rad
  # state_gripper_pose: scale and polarity undocumented: masked. joint_vel: no slot.

# action is an end-effector delta; the gripper value's polarity is undocumented: nothing mapped.
action: []

views:
  - {camera: image_side_1, source: steps/observation/image_side_1, role: third_person, modality: rgb}
  - {camera: image_wrist_1, source: steps/observation/image_wrist_1, role: wrist, modality: rgb}
# Not mapped: image_side_2 / image_wrist_2 (one camera per role), depth views (unit unverified).
