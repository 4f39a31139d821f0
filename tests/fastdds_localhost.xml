<?xml version="1.0" encoding="UTF-8"?>
<!-- The DDS of the ROS tests and benchmarks stays on this machine: shared memory, and UDP on 127.0.0.1 only
     (no built-in transports, so no other interface and no multicast off the host). The shared-memory segment holds
     a 640x480 colour frame (0.9 MB) whole: the default 0.5 MB drops such a frame to a best-effort subscriber. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shared_memory</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="deepterra_localhost" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>shared_memory</transport_id>
        <transport_id>loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
  <!-- A reliable subscriber that keeps all (the node's reliable:=true) holds a whole bag played fast: at Fast DDS's
       default of 5,000 samples the writer blocks, and then waits on heartbeats (a few hundred messages a second). -->
  <data_reader profile_name="deepterra_reader" is_default_profile="true">
    <topic>
      <resourceLimitsQos>
        <max_samples>200000</max_samples>
        <max_samples_per_instance>200000</max_samples_per_instance>
        <allocated_samples>100</allocated_samples>
      </resourceLimitsQos>
    </topic>
  </data_reader>
  <data_writer profile_name="deepterra_writer" is_default_profile="true">
    <topic>
      <resourceLimitsQos>
        <max_samples>200000</max_samples>
        <max_samples_per_instance>200000</max_samples_per_instance>
        <allocated_samples>100</allocated_samples>
      </resourceLimitsQos>
    </topic>
  </data_writer>
</profiles>
