rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  duration:
    nanoseconds: 100000000
  files:
  - duration:
      nanoseconds: 100000000
    message_count: 150
    path: rewriter_a_0.mcap
    starting_time:
      nanoseconds_since_epoch: 0
  message_count: 150
  relative_file_paths:
  - rewriter_a_0.mcap
  starting_time:
    nanoseconds_since_epoch: 0
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 100
    topic_metadata:
      name: a_empty
      offered_qos_profiles: "- history: 1\n  depth: 1\n  reliability: 1\n  durability:\
        \ 1\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions:\
        \ false\n- history: 1\n  depth: 2\n  reliability: 2\n  durability: 1\n  deadline:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n\
        \    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n    sec:\
        \ 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false"
      serialization_format: cdr
      type: test_msgs/msg/Empty
  - message_count: 50
    topic_metadata:
      name: b_basictypes
      offered_qos_profiles: "- history: 1\n  depth: 1\n  reliability: 1\n  durability:\
        \ 1\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions:\
        \ false"
      serialization_format: cdr
      type: test_msgs/msg/BasicTypes
  version: 5
