<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for lossless max-rate replay on one host (config/pipeline.yaml,
  pipeline.dds_profile: the pipeline exports FASTRTPS_DEFAULT_PROFILES_FILE for its children
  unless it is already set). Why each setting:

  - Shared-memory segment 16 MiB (default 0.5 MiB) and port queue 8192 (default 512): at
    max rate the replay writes ~1 k depth images of 300 kB and ~40 k tactile samples in a few
    seconds. With the defaults one image fills the writer's segment and the reader's
    notification queue overflows; the samples that did not fit are only repaired by the
    reliable protocol at the next heartbeat. Measured on the 2-core machine: /gripper/action
    reached the nodes ~2.7 s late, after all 1051 camera frames, so the mask projector's
    frame buffer had to hold the whole episode.
  - Writer heartbeat period 50 ms (default 3 s): a sample that still needs a repair is
    repaired within 50 ms instead of up to 3 s.
  UDP stays available (other hosts, tools that do not use shared memory).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>cmlf_shm</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
      <port_queue_capacity>8192</port_queue_capacity>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>cmlf_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="cmlf_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>cmlf_shm</transport_id>
        <transport_id>cmlf_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
  <data_writer profile_name="cmlf_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
