rosbag2_bagfile_information:
  version: 4
  storage_identifier: sqlite3
  relative_file_paths:
    - cdr_test.db3
  duration:
    nanoseconds: 155979811
  starting_time:
    nanoseconds_since_epoch: 1537282604241440135
  message_count: 7
  topics_with_message_count:
    - topic_metadata:
        name: /test_topic
        type: test_msgs/BasicTypes
        serialization_format: cdr
      message_count: 3
    - topic_metadata:
        name: /array_topic
        type: test_msgs/Arrays
        serialization_format: cdr
      message_count: 4
  compression_format: ""
  compression_mode: ""
