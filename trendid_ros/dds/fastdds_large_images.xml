<?xml version="1.0" encoding="UTF-8" ?>
<!--
  trendid_ros: Fast DDS (2.x, ROS 2 Jazzy) participant profile for a process that publishes
  depth images (a camera driver), on any network: give it to the camera driver with
  FASTRTPS_DEFAULT_PROFILES_FILE=<this file> (docs/INTERFACE.md, "The camera side").

  The stock transports (shared memory and UDPv4 on every interface, so other hosts reach the
  process as before), with room for a 614 kB 640x480 16UC1 image:
  - shared memory with a 4 MiB segment (stock: 512 kB, less than one image): the sender
    keeps every fragment of an image in its own segment until the receiver on this host has
    read it; with the stock segment a best-effort image loses fragments when the receiver is
    a moment late (measured: docs/BENCHMARKS.md, "Images from a stock camera driver");
  - UDPv4 with 4 MiB socket buffers (Linux caps them at net.core.rmem_max / wmem_max) for
    receivers on other hosts.
  Unlike fastdds_localhost.xml it does not restrict DDS to 127.0.0.1.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>trendid_images_shm</transport_id>
        <type>SHM</type>
        <segment_size>4194304</segment_size>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>trendid_images_udp</transport_id>
        <type>UDPv4</type>
        <sendBufferSize>4194304</sendBufferSize>
        <receiveBufferSize>4194304</receiveBufferSize>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="trendid_large_images" is_default_profile="true">
      <rtps>
        <sendSocketBufferSize>4194304</sendSocketBufferSize>
        <listenSocketBufferSize>4194304</listenSocketBufferSize>
        <userTransports>
          <transport_id>trendid_images_shm</transport_id>
          <transport_id>trendid_images_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
