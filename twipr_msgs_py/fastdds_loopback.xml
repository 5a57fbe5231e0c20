<?xml version="1.0" encoding="UTF-8"?>
<!-- The loopback profile (twipr_msgs_py.dds): discovery and data on this host only, and
     every socket of a process bound to 127.0.0.1, none to 0.0.0.0. UDPv4 on the loopback
     interface (discovery by unicast to the first 32 participants' ports of the domain, no
     multicast) plus shared memory. It stands for ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST,
     which is then replaced by SYSTEM_DEFAULT (under LOCALHOST the RMW adds a transport of
     its own with a socket on 0.0.0.0). ./run, twipr-bringup and the tests use it unless
     the user chose a profile, peers or another range (docs/safety.md).
     User data between the processes of this host goes through shared memory (no
     defaultUnicastLocatorList: each transport announces its own locator, the UDP one on
     127.0.0.1), with room for a burst of a lockstep graph several times faster than real
     time (a port queue of 4096 descriptors and a 4 MiB segment instead of 512 and
     512 KiB); reliable writers send their periodic heartbeat every 50 ms instead of 3 s,
     so a sample a slow reader could not take is repaired before the writer's history of
     1000 moves past it (docs/performance.md: composed + recorder 0.4-0.7x -> 1.9-3.3x,
     the same minutes). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>twipr_udp_loopback</transport_id>
      <type>UDPv4</type>
      <maxInitialPeersRange>32</maxInitialPeersRange>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>twipr_shm</transport_id>
      <type>SHM</type>
      <segment_size>4194304</segment_size>
      <port_queue_capacity>4096</port_queue_capacity>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="twipr_loopback" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>twipr_shm</transport_id>
        <transport_id>twipr_udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <avoid_builtin_multicast>true</avoid_builtin_multicast>
        <metatrafficUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </initialPeersList>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="twipr_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
