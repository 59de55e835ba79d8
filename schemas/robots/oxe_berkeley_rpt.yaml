# Open X-Embodiment: Berkeley RPT (Franka Panda), RLDS `berkeley_rpt_converted_externally_to_rlds`,
# read by converters/oxe.py. (berkeley_mvp has the same key layout on an xArm; add
# oxe_berkeley_mvp.yaml when its joint order is checked.)
# Key layout (as read by the OpenVLA loader): steps/observation/joint_pos (7), gripper (1),
# hand_image (JPEG), steps/action (8) = [7 joint position DELTAS, 1 gripper],
# steps/language_instruction. Not checked against a downloaded features.json.
robot: oxe_berkeley_rpt
description: OXE Berkeley RPT, Franka Panda 7-DoF (joint_pos), joint-delta actions
instance_id: 109
converter: oxe
fps: 30  # OXE overview sheet: 30 Hz (unverified)
slot_schema_version: 1

state:
  - name: arm
    sources: [{field: steps/observation/joint_pos, index: [0, 1, 2, 3, 4, 5, 6]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4, arm0_joint5, arm0_joint6]
    unit: rad
  # observation/gripper: binary vs width and its polarity are not documented: masked.

# action[:7] are joint position deltas, not the absolute targets the slots mean (adding the
# delta to the state would be an assumption about timing): masked. action[7] gripper: polarity
# undocumented: masked.
action: []

views:
  # The only camera is on the hand.
  - {camera: hand_image, source: steps/observation/hand_image, role: wrist, modality: rgb}
