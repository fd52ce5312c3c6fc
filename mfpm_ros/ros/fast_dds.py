"""A larger Fast DDS shared-memory segment for the node's own participant (see below)."""
from __future__ import annotations

import os


# Fast DDS's shared-memory segment is 512 KB by default, less than one mesh MarkerArray
# (~1.4 MB), so the mesh goes out as UDP fragments instead; a process subscribed to both
# ~/markers and ~/joints (RViz showing both, the benchmark) then got ~/joints samples seconds
# late (lost packets waiting for DDS's reliable repair): measured here 12 of 60 frames 1.5-2.8 s
# late with the default, none with an 8 MB segment (room for a few people's meshes). Only the
# node's own participant is configured, and only when the user has not configured Fast DDS;
# MFPM_DEFAULT_DDS=1 keeps Fast DDS's defaults.
FASTDDS_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>mfpm_shm</transport_id>
      <type>SHM</type>
      <segment_size>8388608</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>mfpm_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="mfpm_node" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>mfpm_shm</transport_id>
        <transport_id>mfpm_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
"""
DDS_SETTINGS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE",
                 "FASTDDS_BUILTIN_TRANSPORTS", "MFPM_DEFAULT_DDS")


def configure_fast_dds() -> str | None:
    """Points Fast DDS at FASTDDS_PROFILE (a private temporary file, removed by the caller);
    None when another RMW is used or Fast DDS is configured already."""
    if os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") not in (
            "rmw_fastrtps_cpp", "rmw_fastrtps_dynamic_cpp"):
        return None
    if any(os.environ.get(name) for name in DDS_SETTINGS):
        return None
    import tempfile

    handle, path = tempfile.mkstemp(prefix="mfpm_fastdds_", suffix=".xml")
    with os.fdopen(handle, "w") as stream:
        stream.write(FASTDDS_PROFILE)
    os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = path
    return path
