# The joint stream of the two ROS 2 test bags in ../shared/data/real/ros2_bags/, WITHOUT their
# cameras: both camera messages in those bags are placeholders (a 30-byte "480x640 rgb8" Image
# and a 10-byte "jpeg"), so ros2_test_bag.yaml (with views) quarantines both bags, honestly.
# This mapping converts what the bags really hold, JointState joint1..3 by name:
#
#   uv run rhinovla-convert rosbag ../shared/data/real/ros2_bags --mapping configs/rosbag/ros2_test_bag_joints.yaml --out out/ros2_joints
#
# A dataset without views is valid for the slot contract but gives a VLA nothing to look at:
# it exists to check the numeric path on real files.
robot: ros2_test_arm_joints
description: 3-joint arm of the rosbags-rs ROS 2 test bags, joint states only (their images are placeholders)
instance_id: 201
converter: rosbag
slot_schema_version: 1
fps: 30

state:
  - name: arm
    sources: [{field: /test/sensor_msgs/joint_state/position, names: [joint1, joint2, joint3]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2]
    unit: rad

action: []

views: []
