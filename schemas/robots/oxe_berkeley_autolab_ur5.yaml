# Open X-Embodiment: Berkeley Autolab UR5 (UR5e, 6 joints, Robotiq gripper), RLDS
# `berkeley_autolab_ur5` 0.1.0, read by converters/oxe.py.
# Key layout (OXE standardized version, as used by the Octo / OpenVLA loaders):
# steps/observation/robot_state (15) = 6 joint angles, then end-effector pose (xyz + quaternion)
# and the gripper at [6:14] (the loaders read robot_state[6:14] as pose + gripper);
# steps/observation/image and hand_image (480x640 JPEG), image_with_depth (float depth tensor),
# steps/observation/natural_language_instruction, steps/action/{world_vector, rotation_delta,
# gripper_closedness_action, terminate_episode}. Not checked against a downloaded features.json.
robot: oxe_berkeley_autolab_ur5
description: OXE Berkeley Autolab UR5, 6-DoF arm (robot_state[:6]), end-effector delta actions
instance_id: 101
converter: oxe
fps: 5  # OXE overview sheet: 5 Hz (unverified)
slot_schema_version: 1

state:
  # robot_state[:6]: UR5 joint angles in rad, base to wrist 3. A 6-DoF arm fills canonical
  # joints 0..5; arm0_joint6 stays masked (nothing shifts).
  - name: arm
    sources: [{field: steps/observation/robot_state, index: [0, 1, 2, 3, 4, 5]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4, arm0_joint5]
    unit: rad
  # robot_state[13] is read as the gripper by the loaders, but its range and polarity are not
  # documented: gripper_0 state stays masked.

# Actions: end-effector deltas (joint slots masked); gripper_closedness_action is a RELATIVE
# command (+1 close / -1 open / 0 keep, per the loaders' rel2abs conversion), not a closed ratio:
# masked.
action: []

views:
  - {camera: image, source: steps/observation/image, role: third_person, modality: rgb}
  - {camera: hand_image, source: steps/observation/hand_image, role: wrist, modality: rgb}
# image_with_depth is a float tensor of unknown unit (m vs mm not established): not mapped.
