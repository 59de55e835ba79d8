# Galbot G1 (wheeled base, torso, 2-DoF head, two 7-DoF arms, parallel grippers commanded by
# width in metres), from two recorded forms, read by converters/galbot.py:
#   (a) LeRobot releases in the RoboCOIN layout (SPEC section 4):
#       observation.state (21) = torso 3 | head 2 | left arm 7 | left gripper | right arm 7 | right gripper
#       action (16)            = left arm 7 | right arm 7 | left gripper | right gripper
#       cameras observation.images.cam_{front_head,left_wrist,right_wrist}_rgb
#   (b) MCAP (ROS 2) logs: per-part sensor_msgs/JointState, std_msgs/Float64 gripper widths,
#       sensor_msgs/CompressedImage cameras. The topic and joint names below are the ones of
#       converters/galbot_fixtures.py; no public Galbot log could be checked here, so a real
#       log with other names needs its own copy of this file (--robot FILE.yaml).
# Each entry lists the LeRobot source first and the ROS source second; the converter uses the
# first that the input has.
# Not mapped, on purpose: the 3 torso joints and the 2 head joints (their order and physical
# roles -- which is pitch, which is lift, which is yaw -- are not established by the RoboCOIN
# layout; they stay masked rather than guessed), the leg joints (not supervised, SPEC section 1)
# and the base (no velocity command is recorded in either form).
# Gripper: width in metres; the 0.10 m stroke (open) is an ASSUMPTION of this file, not a vendor
# figure: a recording that opens wider fails loudly (closed ratio outside [0, 1]) instead of
# being silently clipped. The state/action polarity is verified per episode.
robot: galbot_g1
description: Galbot G1, bimanual 7-DoF arms with width-commanded grippers (arms and grippers mapped)
instance_id: 20
converter: galbot
slot_schema_version: 1
fps: 30

state:
  - name: left_arm
    sources:
      - {field: observation.state, index: [5, 6, 7, 8, 9, 10, 11]}
      - {field: /galbot/left_arm/joint_states/position, names: [left_arm_joint1, left_arm_joint2, left_arm_joint3, left_arm_joint4, left_arm_joint5, left_arm_joint6, left_arm_joint7]}
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4, arm0_joint5, arm0_joint6]
    unit: rad
  - name: right_arm
    sources:
      - {field: observation.state, index: [13, 14, 15, 16, 17, 18, 19]}
      - {field: /galbot/right_arm/joint_states/position, names: [right_arm_joint1, right_arm_joint2, right_arm_joint3, right_arm_joint4, right_arm_joint5, right_arm_joint6, right_arm_joint7]}
    slots: [arm1_joint0, arm1_joint1, arm1_joint2, arm1_joint3, arm1_joint4, arm1_joint5, arm1_joint6]
    unit: rad
  - name: left_gripper
    sources:
      - {field: observation.state, index: [12]}
      - {field: /galbot/left_gripper/width, index: [0]}
    slots: [gripper_0]
    unit: m
    conversion: {kind: closed_ratio, open: 0.1, closed: 0.0}
    verify_polarity_with: left_gripper
  - name: right_gripper
    sources:
      - {field: observation.state, index: [20]}
      - {field: /galbot/right_gripper/width, index: [0]}
    slots: [gripper_1]
    unit: m
    conversion: {kind: closed_ratio, open: 0.1, closed: 0.0}
    verify_polarity_with: right_gripper

action:
  - name: left_arm
    sources:
      - {field: action, index: [0, 1, 2, 3, 4, 5, 6]}
      - {field: /galbot/left_arm/joint_command/position, names: [left_arm_joint1, left_arm_joint2, left_arm_joint3, left_arm_joint4, left_arm_joint5, left_arm_joint6, left_arm_joint7]}
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4, arm0_joint5, arm0_joint6]
    unit: rad
  - name: right_arm
    sources:
      - {field: action, index: [7, 8, 9, 10, 11, 12, 13]}
      - {field: /galbot/right_arm/joint_command/position, names: [right_arm_joint1, right_arm_joint2, right_arm_joint3, right_arm_joint4, right_arm_joint5, right_arm_joint6, right_arm_joint7]}
    slots: [arm1_joint0, arm1_joint1, arm1_joint2, arm1_joint3, arm1_joint4, arm1_joint5, arm1_joint6]
    unit: rad
  - name: left_gripper
    sources:
      - {field: action, index: [14]}
      - {field: /galbot/left_gripper/width_command, index: [0]}
    slots: [gripper_0]
    unit: m
    conversion: {kind: closed_ratio, open: 0.1, closed: 0.0}
  - name: right_gripper
    sources:
      - {field: action, index: [15]}
      - {field: /galbot/right_gripper/width_command, index: [0]}
    slots: [gripper_1]
    unit: m
    conversion: {kind: closed_ratio, open: 0.1, closed: 0.0}

views:
  - {camera: cam_front_head_rgb, source: [observation.images.cam_front_head_rgb, /galbot/cam_front_head/compressed], role: head, modality: rgb}
  - {camera: cam_left_wrist_rgb, source: [observation.images.cam_left_wrist_rgb, /galbot/cam_left_wrist/compressed], role: left_wrist, modality: rgb}
  - {camera: cam_right_wrist_rgb, source: [observation.images.cam_right_wrist_rgb, /galbot/cam_right_wrist/compressed], role: right_wrist, modality: rgb}
