rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 13380000000
  starting_time:
    nanoseconds_since_epoch: 1767609480000000000
  message_count: 447
  topics_with_message_count:
    - topic_metadata:
        name: /worker/position
        type: geometry_msgs/msg/PointStamped
        serialization_format: cdr
        offered_qos_profiles: []
        type_description_hash: ""
      message_count: 447
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - trial_08_0.mcap
  files:
    - path: trial_08_0.mcap
      starting_time:
        nanoseconds_since_epoch: 1767609480000000000
      duration:
        nanoseconds: 13380000000
      message_count: 447
  custom_data: ~
  ros_distro: ""
