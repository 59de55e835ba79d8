# Mapping for the two ROS 2 test bags in ../shared/data/real/ros2_bags/ (test_bag_mcap/ and
# test_bag_sqlite3/, from geocamxyz/rosbags-rs tests, Apache-2.0), read by converters/rosbag.py:
#
#   uv run rhinovla-convert rosbag ../shared/data/real/ros2_bags --mapping configs/rosbag/ros2_test_bag.yaml --out out/ros2_test
#
# What those bags are (inspected with rosbags): a message-type test corpus, 94 topics with 2
# messages each (188 messages, 18.7 s of log time). Header stamps of all topics lie within about
# 60 ms of each other, while log times are spread over 18.7 s, so the converter aligns on header
# stamps (the default) and gets 2 frames at 30 fps.
#   /test/sensor_msgs/joint_state       sensor_msgs/JointState joint1..3, position [0.1, 0.2, 0.3]
#                                       (rad by ROS convention; the bag does not state a robot)
#   /test/sensor_msgs/image             sensor_msgs/Image rgb8 480x640, step 1920 -- but only 30 bytes
#                                       of data (10 red pixels): a placeholder, not a full frame
#   /test/sensor_msgs/compressed_image  sensor_msgs/CompressedImage "jpeg" -- 10 bytes, the JPEG
#                                       SOI + APP0 marker only, no image
#   /test/sensor_msgs/camera_info       480x640 intrinsics (not used: the contract has no field for it)
# Because neither camera message holds decodable pixels, BOTH real bags are quarantined with a
# reason naming the topic and the missing bytes / failed decode; the numeric path (JointState by
# name, header stamps, alignment) is exercised on them by tests/converters/test_rosbag.py.
# The camera roles are a guess (the bags do not say where the cameras are): the raw Image as
# third_person, the CompressedImage as front.
# No command topic is recorded, so there are no actions: every action slot stays masked.
robot: ros2_test_arm
description: 3-joint arm of the rosbags-rs ROS 2 test bags (JointState joint1..3, one raw and one JPEG camera)
instance_id: 200
converter: rosbag
slot_schema_version: 1
fps: 30

state:
  - name: arm
    sources: [{field: /test/sensor_msgs/joint_state/position, names: [joint1, joint2, joint3]}]
    slots: [arm0_joint0, arm0_joint1, arm0_joint2]
    unit: rad

action: []

views:
  - {camera: /test/sensor_msgs/image, source: /test/sensor_msgs/image, role: third_person, modality: rgb}
  - {camera: /test/sensor_msgs/compressed_image, source: /test/sensor_msgs/compressed_image, role: front, modality: rgb}
