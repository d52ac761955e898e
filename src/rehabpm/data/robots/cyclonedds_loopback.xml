<?xml version="1.0" encoding="UTF-8"?>
<!-- What a ROS 2 node on this host needs to talk to rehabpm with its defaults
     (loopback only, multicast off): export CYCLONEDDS_URI=file://$PWD/robots/cyclonedds_loopback.xml
     Generated from rehabpm.ros2.dds.LOOPBACK_CONFIG_XML (tests/test_ros2_bridge.py checks it). -->
<CycloneDDS>
<Domain Id="any">
<General>
<Interfaces>
<NetworkInterface name="lo"/>
</Interfaces>
<AllowMulticast>false</AllowMulticast>
</General>
<Discovery>
<ParticipantIndex>auto</ParticipantIndex>
<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>
<Peers>
<Peer address="127.0.0.1"/>
</Peers>
</Discovery>
</Domain>
</CycloneDDS>
