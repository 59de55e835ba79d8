# PrismaX bimanual teleop recordings (../shared/data/real/prismax_airbot_mcap, see its PROVENANCE.md):
# bare ROS 2 MCAP files, sensor_msgs/JointState at ~50 Hz on /robot/arm_{left,right}_{follow,lead}/joint_states,
# 7 names per message. The follow arms are the robot (state); the lead arms are the operator's
# arms (action). airbot_config.YAML beside the files names the joints: [shoulder_pan, shoulder_lift,
# elbow_flex, wrist_flex, wrist_roll, gripper] are the 6 arm joints of an AIRBOT Play ("gripper" is
# its 6th joint: it turns through -1.0..3.0 rad in these files) and [gripper_finger] is the gripper.
# gripper_finger reads 0.0..0.065 (m of opening, 0 = closed) over the three files; the stroke is
# not stated there, so open = 0.07 m is an assumption covering the recorded range.
# The *_lead messages are malformed CDR (rosbags: "CDR message size mismatch"): the lead entries
# are optional, so they are masked with a warning, and the action is derived from the next
# follow state (action_from: next_state + derive_missing_actions: true).
#
#   rhinovla-convert rosbag ../shared/data/real/prismax_airbot_mcap --mapping tests/converters/data/prismax_airbot.yaml \
#       --task "assemble a work station" --out out/prismax
robot: prismax_airbot_play
description: PrismaX bimanual AIRBOT Play teleop (follow arms = state, lead arms = action), bare ROS 2 MCAP
instance_id: 230
converter: rosbag
slot_schema_version: 1
fps: 30
action_from: next_state
derive_missing_actions: true

state:
  - name: left_arm
    sources: [{field: /robot/arm_left_follow/joint_states/position, names: [shoulder_pan, shoulder_lift, elbow_flex, wrist_flex, wrist_roll, gripper]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4, arm0_joint5]
    unit: rad
  - name: left_gripper
    sources: [{field: /robot/arm_left_follow/joint_states/position, names: [gripper_finger]}]
    slots: [gripper_0]
    unit: m
    conversion: {kind: closed_ratio, open: 0.07, closed: 0.0}
  - name: right_arm
    sources: [{field: /robot/arm_right_follow/joint_states/position, names: [shoulder_pan, shoulder_lift, elbow_flex, wrist_flex, wrist_roll, gripper]}]
    slots: [arm1_joint0, arm1_joint1, arm1_joint2, arm1_joint3, arm1_joint4, arm1_joint5]
    unit: rad
  - name: right_gripper
    sources: [{field: /robot/arm_right_follow/joint_states/position, names: [gripper_finger]}]
    slots: [gripper_1]
    unit: m
    conversion: {kind: closed_ratio, open: 0.07, closed: 0.0}

action:
  - name: left_arm
    sources: [{field: /robot/arm_left_lead/joint_states/position, names: [shoulder_pan, shoulder_lift, elbow_flex, wrist_flex, wrist_roll, gripper]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2, arm0_joint3, arm0_joint4, arm0_joint5]
    unit: rad
    required: false
  - name: left_gripper
    sources: [{field: /robot/arm_left_lead/joint_states/position, names: [gripper_finger]}]
    slots: [gripper_0]
    unit: m
    conversion: {kind: closed_ratio, open: 0.07, closed: 0.0}
    required: false
  - name: right_arm
    sources: [{field: /robot/arm_right_lead/joint_states/position, names: [shoulder_pan, shoulder_lift, elbow_flex, wrist_flex, wrist_roll, gripper]}]
    slots: [arm1_joint0, arm1_joint1, arm1_joint2, arm1_joint3, arm1_joint4, arm1_joint5]
    unit: rad
    required: false
  - name: right_gripper
    sources: [{field: /robot/arm_right_lead/joint_states/position, names: [gripper_finger]}]
    slots: [gripper_1]
    unit: m
    conversion: {kind: closed_ratio, open: 0.07, closed: 0.0}
    required: false

views: []
