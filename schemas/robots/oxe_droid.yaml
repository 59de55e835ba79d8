# Open X-Embodiment: DROID (Franka Panda + Robotiq 2F-85), RLDS `droid` 1.0.x, read by
# converters/oxe.py.
# Key layout (DROID RLDS release, as read by the OpenVLA / openpi loaders):
# steps/observation/joint_position (7), gripper_position (1), cartesian_position (6),
# exterior_image_1_left / exterior_image_2_left / wrist_image_left (180x320 JPEG);
# steps/action (7) = [6 cartesian velocities, 1 gripper position];
# steps/action_dict/{joint_position (7), joint_velocity (7), gripper_position (1),
# cartesian_position, cartesian_velocity, gripper_velocity}; steps/language_instruction(_2, _3)
# (empty for the episodes without annotation, which are quarantined: no task text).
robot: oxe_droid
description: OXE DROID, Franka Panda 7-DoF, absolute joint-position actions, Robotiq gripper (1 = closed)
instance_id: 111
converter: oxe
fps: 15  # DROID is recorded at 15 Hz
slot_schema_version: 1

state:
  - name: arm
    sources: [{field: steps/observation/joint_position, index: [0, 1, 2, 3, 4, 5, 6]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4, arm0_joint5, arm0_joint6]
    unit: rad
  # gripper_position in [0, 1], 0 = open, 1 = closed (SPEC section 4 / DROID docs): a closed
  # ratio already. Polarity is verified against the commanded gripper per episode.
  - name: gripper
    sources: [{field: steps/observation/gripper_position, index: [0]}]
    slots: [gripper_0]
    unit: closed_ratio
    verify_polarity_with: gripper

action:
  # action_dict/joint_position: the absolute joint targets (the slot meaning of a joint action).
  - name: arm
    sources: [{field: steps/action_dict/joint_position, index: [0, 1, 2, 3, 4, 5, 6]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4, arm0_joint5, arm0_joint6]
    unit: rad
  # Commanded gripper position, same 0 = open / 1 = closed convention; steps/action[6] holds the
  # same value and is the fallback.
  - name: gripper
    sources:
      - {field: steps/action_dict/gripper_position, index: [0]}
      - {field: steps/action, index: [6]}
    slots: [gripper_0]
    unit: closed_ratio

views:
  - {camera: exterior_image_1_left, source: steps/observation/exterior_image_1_left, role: third_person, modality: rgb}
  - {camera: wrist_image_left, source: steps/observation/wrist_image_left, role: wrist, modality: rgb}
# Not mapped: exterior_image_2_left (a second free-viewpoint camera: one camera per role; calling
# it `front` would be a guess about its mounting).
