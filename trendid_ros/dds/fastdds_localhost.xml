<?xml version="1.0" encoding="UTF-8" ?>
<!--
  trendid_ros: Fast DDS (2.x, ROS 2 Jazzy) participant profile that keeps DDS on this machine.

  Used by every process the project starts (trendid_ros/rosenv.py) unless
  FASTRTPS_DEFAULT_PROFILES_FILE or FASTDDS_DEFAULT_PROFILES_FILE is set already.
  - UDPv4 only on 127.0.0.1 (interface allowlist): the participant announces 127.0.0.1, so a
    participant of another DDS implementation on this host (e.g. Cyclone DDS on loopback)
    matches; its DDS ports listen on 127.0.0.1 only (stock: 0.0.0.0).
  - Shared memory with a 4 MiB segment (six 640x480 16UC1 images of 614 kB; stock: 512 kB,
    less than one): an image travels as one sample between Fast DDS participants instead of
    ten UDP fragments, of which a lone best-effort image often loses one (measured here: 298
    of 1000 arrived stock, 77 of 200 over UDP alone even with the 4 MiB buffers below).
    The segment is a sparse file in /dev/shm per participant.
  - 4 MiB UDP socket buffers (Linux caps them at net.core.rmem_max / wmem_max) for what
    still goes over UDP: participants of other DDS implementations.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>trendid_shm</transport_id>
        <type>SHM</type>
        <segment_size>4194304</segment_size>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>trendid_udp_loopback</transport_id>
        <type>UDPv4</type>
        <sendBufferSize>4194304</sendBufferSize>
        <receiveBufferSize>4194304</receiveBufferSize>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="trendid_localhost" is_default_profile="true">
      <rtps>
        <sendSocketBufferSize>4194304</sendSocketBufferSize>
        <listenSocketBufferSize>4194304</listenSocketBufferSize>
        <userTransports>
          <transport_id>trendid_shm</transport_id>
          <transport_id>trendid_udp_loopback</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
