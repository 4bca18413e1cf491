rosbag2_bagfile_information:
  version: 4
  storage_identifier: sqlite3
  relative_file_paths:
    - test_bag_for_seek_0.db3
  duration:
    nanoseconds: 400000000
  starting_time:
    nanoseconds_since_epoch: 1000000000
  message_count: 5
  topics_with_message_count:
    - topic_metadata:
        name: topic1
        type: test_msgs/BasicTypes
        serialization_format: cdr
        offered_qos_profiles: ""
      message_count: 5
  compression_format: ""
  compression_mode: ""