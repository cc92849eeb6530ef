<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile for bench_node.py --all-interfaces: UDP on every interface (as on a robot's
     network), no shared memory, 4 MB socket buffers for 640x480 images. -->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>udp_all</transport_id>
        <type>UDPv4</type>
        <sendBufferSize>4194304</sendBufferSize>
        <receiveBufferSize>4194304</receiveBufferSize>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="all_interfaces" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>udp_all</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <sendSocketBufferSize>4194304</sendSocketBufferSize>
        <listenSocketBufferSize>4194304</listenSocketBufferSize>
      </rtps>
    </participant>
  </profiles>
</dds>
