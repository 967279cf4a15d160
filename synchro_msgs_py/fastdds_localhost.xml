<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile that keeps a participant's sockets on the loopback interface.
  synchro_msgs_py.discovery installs it (FASTRTPS_DEFAULT_PROFILES_FILE) only when discovery is
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and the user has set no Fast DDS profile of their own
  and no ROS_STATIC_PEERS. It replaces Fast DDS's built-in transports (UDPv4 on every interface,
  shared memory) by UDPv4 restricted to 127.0.0.1 and the same shared-memory transport.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>synchro_loopback_udpv4</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>synchro_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="synchro_localhost" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>synchro_loopback_udpv4</transport_id>
          <transport_id>synchro_shm</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
