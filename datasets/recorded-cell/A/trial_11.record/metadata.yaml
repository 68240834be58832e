rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 14936000000
  starting_time:
    nanoseconds_since_epoch: 1767604800000000000
  message_count: 4233
  topics_with_message_count:
    - topic_metadata:
        name: /worker/position
        type: geometry_msgs/msg/PointStamped
        serialization_format: cdr
        offered_qos_profiles: []
        type_description_hash: ""
      message_count: 498
    - topic_metadata:
        name: /arm/joint_states
        type: sensor_msgs/msg/JointState
        serialization_format: cdr
        offered_qos_profiles: []
        type_description_hash: ""
      message_count: 1867
    - topic_metadata:
        name: /tf
        type: tf2_msgs/msg/TFMessage
        serialization_format: cdr
        offered_qos_profiles: []
        type_description_hash: ""
      message_count: 1867
    - topic_metadata:
        name: /tf_static
        type: tf2_msgs/msg/TFMessage
        serialization_format: cdr
        offered_qos_profiles: []
        type_description_hash: ""
      message_count: 1
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - trial_11.record_0.mcap
  files:
    - path: trial_11.record_0.mcap
      starting_time:
        nanoseconds_since_epoch: 1767604800000000000
      duration:
        nanoseconds: 14936000000
      message_count: 4233
  custom_data: ~
  ros_distro: ""
