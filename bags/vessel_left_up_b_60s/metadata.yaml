rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    command: microrobot make-reference-bag --out DIR --duration 60 --rate 1000 
      --branch left_up_b --clearance 2e-05
    generator: microrobot_control.reference.centerline_reference along the 
      phantom from its root toward the end of left_up_b and back, as far as the 
      robot (radius 0.00025 m) fits with 2e-05 m clearance (synthetic, not an 
      operator)
  duration:
    nanoseconds: 59999000000
  files:
  - duration:
      nanoseconds: 59999000000
    message_count: 60000
    path: vessel_left_up_b_60s.mcap
    starting_time:
      nanoseconds_since_epoch: 0
  message_count: 60000
  relative_file_paths:
  - vessel_left_up_b_60s.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 0
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 60000
    topic_metadata:
      name: /reference
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 2000
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: trajectory_msgs/msg/MultiDOFJointTrajectory
      type_description_hash: 
        RIHS01_3a18fd095292a65cfde8833c72985a30af981f3ec44494655c6267262b443a4a
  version: 9
