rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 237001355096
  files:
  - duration:
      nanoseconds: 237001355096
    message_count: 544
    path: session.db3
    starting_time:
      nanoseconds_since_epoch: 1718000009000944904
  message_count: 544
  relative_file_paths:
  - session.db3
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1718000009000944904
  storage_identifier: sqlite3
  topics_with_message_count:
  - message_count: 480
    topic_metadata:
      name: /joint_states
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 60
    topic_metadata:
      name: /probe/trigger
      offered_qos_profiles: []
      serialization_format: cdr
      type: std_msgs/msg/Header
      type_description_hash: 
        RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01
  - message_count: 4
    topic_metadata:
      name: /probe/plane
      offered_qos_profiles: []
      serialization_format: cdr
      type: std_msgs/msg/String
      type_description_hash: 
        RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
  version: 9
