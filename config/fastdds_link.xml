<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile for the graph across a network link (scripts/run_hosts sets it with
  FASTRTPS_DEFAULT_PROFILES_FILE; on three real machines, set it on each).

  Every topic of the graph is reliable. A reliable reader delivers in order, so after a lost
  datagram it holds every later sample until the writer's next heartbeat lets it ask for the
  missing one. Fast DDS's default heartbeat period is 3 s: across the namespaces at 2 % loss a
  3 s lock-step session had done 2.29 s of its steps after 300 s, and in real time one lost
  datagram would hold the loop for longer than the coils' deadline. The heartbeat period here is
  half the real-time frame period (config/gains_realtime.yaml: 10 ms), so that a loss is
  repaired before the next frame is due; writers answer a NACK and readers a heartbeat at once.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <data_writer profile_name="microrobot_link_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>5000000</nanosec></heartbeatPeriod>
        <nackResponseDelay><sec>0</sec><nanosec>0</nanosec></nackResponseDelay>
      </times>
    </data_writer>
    <data_reader profile_name="microrobot_link_reader" is_default_profile="true">
      <times>
        <heartbeatResponseDelay><sec>0</sec><nanosec>0</nanosec></heartbeatResponseDelay>
      </times>
    </data_reader>
  </profiles>
</dds>
