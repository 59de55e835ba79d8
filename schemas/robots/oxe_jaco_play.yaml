# Open X-Embodiment: Jaco Play (Kinova Jaco 2, 6 joints + 2 fingers), RLDS `jaco_play` 0.1.0,
# read by converters/oxe.py.
# Key layout (OXE standardized version, as used by the Octo / OpenVLA loaders):
# steps/observation/joint_pos (8) = [6 arm joints, 2 fingers], end_effector_cartesian_pos (7),
# end_effector_cartesian_velocity (6), image and image_wrist (224x224 JPEG),
# natural_language_instruction; steps/action/{world_vector, gripper_closedness_action,
# terminate_episode}. Not checked against a downloaded features.json.
robot: oxe_jaco_play
description: OXE Jaco Play, Kinova Jaco 6-DoF (joint_pos[:6]), eef velocity actions
instance_id: 112
converter: oxe
fps: 10  # OXE overview sheet: 10 Hz (unverified)
slot_schema_version: 1

state:
  # joint_pos[:6] in rad -> canonical joints 0..5; arm0_joint6 masked. If a release stores
  # degrees, values beyond +-2 pi are rejected by the slot limits (episode quarantined).
  - name: arm
    sources: [{field: steps/observation/joint_pos, index: [0, 1, 2, 3, 4, 5]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4, arm0_joint5]
    unit: rad
  # joint_pos[6:8]: two finger positions of a 2-finger Kinova hand; unit (rad vs encoder ticks)
  # and closed value are not documented, and the fingers are not a parallel gripper's single
  # width: masked.

# action: end-effector velocity (world_vector) and a RELATIVE gripper command (loaders apply
# rel2abs): nothing maps to slot targets.
action: []

views:
  - {camera: image, source: steps/observation/image, role: third_person, modality: rgb}
  - {camera: image_wrist, source: steps/observation/image_wrist, role: wrist, modality: rgb}
