<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS transports of the cnn_ibvs_ros loop (docs/safety.md, "DDS transport profile").

  Camera frames are large (640x480 rgb8: 0.9 MB, 1280x720: 2.8 MB, 1920x1080: 6.2 MB).  The
  shared-memory transport Fast DDS uses by default has a 512 KB segment per participant, so
  anything larger falls back to fragmented best-effort UDP and most frames never arrive.  This
  profile gives shared memory a 64 MB segment and keeps UDPv4 for other hosts.

  A participant that dies without saying goodbye (SIGKILL, a crash, a pulled cable) is
  dropped by its peers when its lease runs out: 20 s by default, 4 s here (announced every
  1 s), so a restarted node's peers forget the dead one, its shared-memory segment and its
  port within seconds (docs/safety.md, "Restarts").

  Used through FASTRTPS_DEFAULT_PROFILES_FILE (the Makefile, cnn_ibvs_ros.tools.processes and
  launch/servo.launch.py set it); set it in the environment of your own camera driver too.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>cnn_ibvs_shm</transport_id>
        <type>SHM</type>
        <segment_size>67108864</segment_size>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>cnn_ibvs_udp</transport_id>
        <type>UDPv4</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="cnn_ibvs_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>cnn_ibvs_shm</transport_id>
          <transport_id>cnn_ibvs_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <discovery_config>
            <leaseDuration><sec>4</sec></leaseDuration>
            <leaseAnnouncement><sec>1</sec></leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
