<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile of the SEA suite (rmw_fastrtps_cpp; Fast DDS 2.14 in ROS 2 Jazzy).
  `sea run`, `sea replay`, `sea check-driver` and sim.launch.py point
  FASTRTPS_DEFAULT_PROFILES_FILE at this file unless it is already set.

  It changes only the writers' heartbeat period (Fast DDS default: 3 s). A RELIABLE reader
  asks for the samples it lost (a stalled recorder's shared-memory port queue overflows)
  only when a heartbeat announces them, and the writer can resend only what is still in its
  history: the loop's publishers keep 1 s (KEEP_LAST 1000 at 1 kHz). With 3 s the repairs
  came too late and a recorder stalled twice for 0.6 s lost hundreds of states; with 50 ms
  it lost none (docs/safety.md, "Recorder stalls"). The ROS 2 QoS (history, depth,
  reliability, durability) still comes from the nodes' code.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <data_writer profile_name="sea_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>50000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
