rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 14340000000
  starting_time:
    nanoseconds_since_epoch: 1767608640000000000
  message_count: 479
  topics_with_message_count:
    - topic_metadata:
        name: /worker/position
        type: geometry_msgs/msg/PointStamped
        serialization_format: cdr
        offered_qos_profiles: []
        type_description_hash: ""
      message_count: 479
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - trial_01_0.mcap
  files:
    - path: trial_01_0.mcap
      starting_time:
        nanoseconds_since_epoch: 1767608640000000000
      duration:
        nanoseconds: 14340000000
      message_count: 479
  custom_data: ~
  ros_distro: ""
