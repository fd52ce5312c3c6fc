"""msg_adapters.schemas: full ros2msg schema text, as rosbag2 writes it, for standard and
third-party types; MCAP files written with it decode with mcap_ros2 and with rosbags."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer
from rclpy.serialization import serialize_message

from msg_adapters.inputs import INPUT_TYPES, message_type_name
from shared_data import shared_path
from msg_adapters.outputs import build_markers_cdr
from msg_adapters.schemas import (SEPARATOR, THIRD_PARTY_DIR, SchemaNotFoundError,
                                  message_definition, ros2msg_schema)

PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
              "int32", "uint32", "int64", "uint64", "string", "wstring"}
TYPES = (["std_msgs/msg/Float32MultiArray", "geometry_msgs/msg/PoseArray",
          "visualization_msgs/msg/MarkerArray", "diagnostic_msgs/msg/DiagnosticArray",
          "sensor_msgs/msg/CameraInfo"] + [message_type_name(t) for t in INPUT_TYPES])


def blocks(schema: str) -> dict[str, str]:
    """Split a schema into {type name: definition text}; the root is under ''."""
    parts = schema.split(f"\n{SEPARATOR}\n")
    named = {"": parts[0]}
    for part in parts[1:]:
        header, _, text = part.partition("\n")
        assert header.startswith("MSG: "), header
        named[header[len("MSG: "):]] = text
    return named


def field_types(text: str, package: str) -> set[str]:
    found = set()
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        base = re.sub(r"\[.*\]$", "", line.split()[0])
        base = re.sub(r"<=\d+$", "", base)
        if base in PRIMITIVES:
            continue
        found.add(base if "/" in base else f"{package}/{base}")
    return found


def test_header_schema_is_exactly_the_rosbag2_layout():
    header, time = message_definition("std_msgs/msg/Header"), message_definition("builtin_interfaces/Time")
    assert ros2msg_schema("std_msgs/msg/Header") == (
        header + "\n" + "=" * 80 + "\nMSG: builtin_interfaces/Time\n" + time)
    assert ros2msg_schema("std_msgs/Header") == ros2msg_schema("std_msgs/msg/Header")


@pytest.mark.parametrize("type_name", TYPES)
def test_every_dependency_once_and_complete(type_name):
    named = blocks(ros2msg_schema(type_name))
    package = type_name.split("/")[0]
    assert named[""] == message_definition(type_name)
    for name, text in named.items():
        if name:
            assert text == message_definition(name)          # verbatim
        for dependency in field_types(text, name.split("/")[0] if name else package):
            assert dependency in named, f"{name or type_name} needs {dependency}"
    assert len(named) == len(set(named))


def test_third_party_copies_are_complete():
    copies = sorted(p.relative_to(THIRD_PARTY_DIR) for p in THIRD_PARTY_DIR.rglob("*.msg"))
    # yolo_msgs 12, hri_msgs 2, openpose_ros 4, openpose_ros2 3; tf2_msgs 1 (the PyPI wheels
    # lack it; its one line is geometry2's tf2_msgs/msg/TFMessage.msg)
    assert len(copies) == 22, copies
    assert (THIRD_PARTY_DIR / "README.md").is_file()
    assert (THIRD_PARTY_DIR / "tf2_msgs" / "TFMessage.msg").read_text() == \
        "geometry_msgs/TransformStamped[] transforms\n"


@pytest.mark.shared_data("msgs")
def test_third_party_copies_are_verbatim():
    """The vendored definitions are byte for byte those of the upstream packages (kept in
    ../shared/msgs, where the copies came from)."""
    upstream = shared_path("msgs")
    copies = sorted(p.relative_to(THIRD_PARTY_DIR) for p in THIRD_PARTY_DIR.rglob("*.msg")
                    if p.parent.name != "tf2_msgs")        # not a detector message: see above
    for relative in copies:
        assert (THIRD_PARTY_DIR / relative).read_bytes() == (upstream / relative).read_bytes()


def test_unknown_types():
    with pytest.raises(SchemaNotFoundError, match="no_such_msgs/msg/Thing"):
        ros2msg_schema("no_such_msgs/msg/Thing")
    with pytest.raises(ValueError):
        ros2msg_schema("not a type")


def write_mcaps(directory: Path) -> list[Path]:
    """Two files: third-party types encoded by mcap_ros2 from the schema text, and standard
    types stored as rclpy CDR bytes (what a recorder stores) by the plain mcap writer."""
    from std_msgs.msg import Float32MultiArray

    encoded, raw = directory / "encoded.mcap", directory / "raw.mcap"
    with open(encoded, "wb") as stream:
        writer = Writer(stream)
        yolo = writer.register_msgdef("yolo_msgs/msg/DetectionArray",
                                      ros2msg_schema("yolo_msgs/msg/DetectionArray"))
        writer.write_message("/yolo/detections", yolo, {
            "header": {"stamp": {"sec": 7, "nanosec": 8}, "frame_id": "cam"},
            "detections": [{"id": "3", "keypoints": {"data": [
                {"id": 1, "point": {"x": 10.5, "y": 20.25}, "score": 0.75}]}}]}, log_time=1)
        hri = writer.register_msgdef("hri_msgs/msg/Skeleton2D", ros2msg_schema("hri_msgs/msg/Skeleton2D"))
        writer.write_message("/humans/bodies/a/skeleton2d", hri, {
            "header": {"stamp": {"sec": 1, "nanosec": 0}, "frame_id": "cam"},
            "skeleton": [{"x": i / 32, "y": 0.5, "c": 1.0} for i in range(18)]}, log_time=2)
        writer.finish()
    with open(raw, "wb") as stream:
        writer = McapWriter(stream)
        writer.start(profile="ros2", library="mfpm_ros tests")
        for topic, type_name, data in [
            ("/keypoints", "std_msgs/msg/Float32MultiArray",
             serialize_message(Float32MultiArray(data=[1.0, 2.0, 3.0]))),
            ("/mfpm/markers", "visualization_msgs/msg/MarkerArray",
             build_markers_cdr([], 5, "cam", None, 0.5, False)),
        ]:
            schema_id = writer.register_schema(type_name, "ros2msg", ros2msg_schema(type_name).encode())
            channel_id = writer.register_channel(topic, "cdr", schema_id)
            writer.add_message(channel_id, log_time=3, publish_time=3, data=data)
        writer.finish()
    return [encoded, raw]


def test_mcap_decodes_with_mcap_ros2_and_rosbags(tmp_path):
    from rosbags.highlevel import AnyReader

    ours, theirs = {}, {}
    for path in write_mcaps(tmp_path):
        with open(path, "rb") as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            ours.update({channel.topic: message
                         for _, channel, _, message in reader.iter_decoded_messages()})
        with AnyReader([path]) as reader:
            theirs.update({connection.topic: reader.deserialize(raw, connection.msgtype)
                           for connection, _, raw in reader.messages()})

    for decoded in (ours, theirs):
        detection = decoded["/yolo/detections"].detections[0]
        assert detection.id == "3" and detection.keypoints.data[0].point.x == 10.5
        assert decoded["/yolo/detections"].header.stamp.nanosec == 8
        skeleton = decoded["/humans/bodies/a/skeleton2d"].skeleton
        assert len(skeleton) == 18 and skeleton[5].x == 5 / 32
        assert list(np.asarray(decoded["/keypoints"].data)) == [1.0, 2.0, 3.0]
        (marker,) = decoded["/mfpm/markers"].markers
        assert marker.action == 3 and marker.header.frame_id == "cam"
