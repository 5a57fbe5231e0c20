<?xml version="1.0" encoding="UTF-8"?>
<!-- The loopback profile (twipr_msgs_py.dds): with the default discovery range
     (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) every receiving socket of a process is
     bound to 127.0.0.1, not to 0.0.0.0: UDPv4 on the loopback interface only, plus shared
     memory. ./run, twipr-bringup and the tests point FASTRTPS_DEFAULT_PROFILES_FILE here
     unless the user chose a profile or another discovery range (docs/safety.md). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>twipr_udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>twipr_shm</transport_id>
      <type>SHM</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="twipr_loopback" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>twipr_shm</transport_id>
        <transport_id>twipr_udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
