# Open X-Embodiment: UT Austin VIOLA (Franka Panda), RLDS `viola` 0.1.0, read by converters/oxe.py.
# Key layout (OXE standardized version, as used by the Octo / OpenVLA loaders):
# steps/observation/joint_states (7), gripper_states (2 finger positions), ee_states (16),
# agentview_rgb and eye_in_hand_rgb (224x224 JPEG), natural_language_instruction;
# steps/action/{world_vector, rotation_delta, gripper_closedness_action, terminate_episode}.
# Not checked against a downloaded features.json.
robot: oxe_viola
description: OXE VIOLA, Franka Panda 7-DoF (joint_states), eef delta actions, +-1 gripper command
instance_id: 108
converter: oxe
fps: 20  # OXE overview sheet: 20 Hz (unverified)
slot_schema_version: 1

state:
  - name: arm
    sources: [{field: steps/observation/joint_states, index: [0, 1, 2, 3, 4, 5, 6]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4, arm0_joint5, arm0_joint6]
    unit: rad
  # gripper_states: two finger positions of unknown zero and stroke: masked.

action:
  # gripper_closedness_action: -1 = open, +1 = close (the loaders clip to [0, 1] and invert to
  # reach +1 = open). Linear -1 -> 0, +1 -> 1.
  - name: gripper
    sources: [{field: steps/action/gripper_closedness_action, index: [0]}]
    slots: [gripper_0]
    unit: normalized
    conversion: {kind: closed_ratio, open: -1.0, closed: 1.0}

views:
  - {camera: agentview_rgb, source: steps/observation/agentview_rgb, role: third_person, modality: rgb}
  - {camera: eye_in_hand_rgb, source: steps/observation/eye_in_hand_rgb, role: wrist, modality: rgb}
