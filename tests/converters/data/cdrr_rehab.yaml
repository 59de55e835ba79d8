# The cable-driven rehabilitation robot bag (../shared/data/real/cdrr_ros2_db3, see its PROVENANCE.md):
# a ROS 2 sqlite3 bag (metadata v5, no stored message definitions: rosbags' Humble type store
# reads them), std_msgs/Int32 topics without headers (stamped by log time) at ~10.5 Hz.
# 1-DoF: /mes_pos is the measured position (state), /ref_pos the reference the controller
# follows (action). Their unit is not stated by the source repo (ok701/cdrr_bayes_ros); values run
# -38..419 and 0..300. The slot space has no linear rehabilitation axis, so this mapping places
# the value / 1000 in arm0_joint0 to check the numeric path of a real sqlite3 bag; it is not a
# physical joint angle.
# The recorder lost data 7 times for 1.5-2.0 s: the bag is split at those gaps (--max-gap-ms).
#
#   rhinovla-convert rosbag ../shared/data/real/cdrr_ros2_db3 --mapping tests/converters/data/cdrr_rehab.yaml \
#       --task "follow the reference trajectory" --out out/cdrr
robot: cdrr_rehab_1dof
description: 1-DoF cable-driven rehabilitation robot (measured position = state, reference = action), ROS 2 sqlite3 bag
instance_id: 231
converter: rosbag
slot_schema_version: 1
fps: 10

state:
  - name: position
    sources: [{field: /mes_pos, index: [0], scale: 0.001}]
    slots: [arm0_joint0]
    unit: rad

action:
  - name: position
    sources: [{field: /ref_pos, index: [0], scale: 0.001}]
    slots: [arm0_joint0]
    unit: rad

views: []
