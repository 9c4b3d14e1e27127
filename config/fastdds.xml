<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile of mvee_avoidance: Fast DDS's own transports (shared memory + UDPv4), with a
  shared-memory segment large enough for depth images.

  Why: Fast DDS's default shared-memory segment is 512 KB per participant, and all of a
  participant's outgoing samples share it. A 640x480 16UC1 depth image is 614 KB (32FC1: 1.2 MB),
  so an image does not even fit: its fragments overwrite each other (and the joint states in the
  same segment) before the reader has copied them. Measured here (benchmarks/bench_replay.py,
  a bare subscriber doing no work, a 98-frame 30 Hz bag replayed at recorded speed): with the
  defaults 82-92 of 98 images arrived and the reliable joint states had 0.5-0.6 s gaps (lost
  samples are repaired late, and a KEEP_LAST reader then drops what piled up); with a 2 MB or
  larger segment 98 of 98 images and every joint state, run after run. UDP-only transport lost
  images whatever the socket buffers (208 KB to 16 MB), so the socket sizes are left alone.

  Used by every node and tool of the package: importing mvee_avoidance.ros.qos points
  FASTRTPS_DEFAULT_PROFILES_FILE (Fast DDS 2.x) and FASTDDS_DEFAULT_PROFILES_FILE (3.x) here
  unless either is already set; scripts/demo and scripts/test export them too. To use your own
  profile, set FASTRTPS_DEFAULT_PROFILES_FILE; to use none, set it to an empty string.
  A camera driver publishing large images should use such a segment as well: the writer's
  segment is the one that overflows.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>mvee_shm</transport_id>
        <type>SHM</type>
        <!-- 4 MB: six 16UC1 640x480 frames (three 32FC1) in flight per participant -->
        <segment_size>4194304</segment_size>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>mvee_udp</transport_id>
        <type>UDPv4</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="mvee_avoidance_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>mvee_shm</transport_id>
          <transport_id>mvee_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
