<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The cell's Fast DDS transports (rmw_fastrtps_cpp, the Jazzy default), loaded by every node of
  nbv_cell unless FASTRTPS_DEFAULT_PROFILES_FILE, FASTDDS_DEFAULT_PROFILES_FILE or
  FASTDDS_BUILTIN_TRANSPORTS is set (see nbv_ros/dds.py and README "Running on a real cell").

  Why: a D435 depth frame is 848 x 480 x 2 B = 0.8 MB and the 1 cm map 2 MB. With the built-in
  defaults most frames never arrive:
  - shared memory (same host): the default 0.5 MB segment of the publishing process cannot hold
    one frame's fragments, so best-effort frames are dropped (measured here: 96 of 300 frames
    of a 10 Hz stand-in lost in 15 s; none with this profile);
  - UDP (across hosts): the system's default socket buffers (often 208 KiB) overflow while the
    receiver is busy, and one lost 64 KB datagram loses the whole frame (161 of 400 lost in
    20 s; none with this profile). The kernel caps the buffers at net.core.rmem_max and
    net.core.wmem_max: raise those to at least 4194304 on a cell's hosts.
  Discovery: ROS_AUTOMATIC_DISCOVERY_RANGE still decides who meets whom. The participant lease
  is 1.5 s, announced every 0.25 s (Fast DDS's defaults: 20 s and 3 s), so that a node killed
  with kill -9 leaves the graph within 1.5 s and the nodes and clients that depend on it say so
  within 2 s (measured here: 19.5-19.8 s to notice a killed publisher with the defaults,
  1.33-1.41 s with 1.5 s); six announcements in a row must be lost before a live participant is
  dropped.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>nbv_shm</transport_id>
      <type>SHM</type>
      <!-- room for a few frames and maps in flight per publishing process [bytes] -->
      <segment_size>16777216</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>nbv_udp</transport_id>
      <type>UDPv4</type>
      <!-- five 0.8 MB frames [bytes]; the kernel caps these at net.core.{w,r}mem_max -->
      <sendBufferSize>4194304</sendBufferSize>
      <receiveBufferSize>4194304</receiveBufferSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="nbv_cell_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>nbv_shm</transport_id>
        <transport_id>nbv_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <discovery_config>
          <leaseDuration><sec>1</sec><nanosec>500000000</nanosec></leaseDuration>
          <leaseAnnouncement><sec>0</sec><nanosec>250000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
