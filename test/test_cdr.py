"""msg_adapters.cdr: rclpy's CDR bytes with the alignment padding zeroed.

Compared byte by byte with rclpy's own serializer on every message type the project writes:
the same length, the same decoded message, and wherever the two differ ours holds a zero (the
padding rclpy leaves uninitialised).
"""
from __future__ import annotations

import array
from types import SimpleNamespace

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose, PoseArray, TransformStamped
from rclpy.serialization import deserialize_message
from rclpy.serialization import serialize_message as rclpy_serialize
from sensor_msgs.msg import Image
from std_msgs.msg import Float32MultiArray, Header, MultiArrayDimension, String
from visualization_msgs.msg import MarkerArray

from msg_adapters import outputs
from msg_adapters.cdr import serialize_message
from msg_adapters.encoders import camera_info_message, keypoint_message


def _person(track_id):
    rng = np.random.default_rng(track_id)
    return SimpleNamespace(fitted=True, joints3d=rng.normal(size=(25, 3)),
                           joint_rotations=np.broadcast_to(np.eye(3), (25, 3, 3)),
                           betas=rng.normal(size=10), global_orient=rng.normal(size=3),
                           body_pose=rng.normal(size=69), transl=rng.normal(size=3),
                           vertices=rng.normal(size=(6, 3)), track_id=track_id,
                           energy={"data": 1.5})


PEOPLE = [_person(1), _person(7)]
FACES = np.array([[0, 1, 2], [3, 4, 5]])


def _messages():
    camera = SimpleNamespace(fx=900.0, fy=900.0, cx=640.0, cy=360.0, width=1280, height=720)
    keypoints = np.random.default_rng(0).uniform(0, 1, (2, 25, 3))
    return {
        "PoseArray": outputs.build_joints(PEOPLE, 1_700_000_000_123_456_789, "camera_optical_frame"),
        "Float32MultiArray smpl": outputs.build_smpl(PEOPLE),
        "DiagnosticArray": outputs.build_diagnostics(
            {"fit_latency_mean_ms": 12.5, "model": "open_body_neutral", "frames": 3}, 5,
            energies={"person 1": {"data": 1.0}}, warning="2 malformed"),
        "MarkerArray": outputs.build_markers(PEOPLE, 5, "camera_optical_frame", FACES, 0.5, True),
        "CameraInfo": camera_info_message(camera, 7, "camera_optical_frame"),
        "Float32MultiArray keypoints": keypoint_message("float32_multiarray", keypoints, 0),
        "PoseArray keypoints": keypoint_message("pose_array", keypoints, 9),
        "TransformStamped": TransformStamped(header=Header(stamp=Time(sec=3), frame_id="world"),
                                             child_frame_id="camera_link"),
        "Image": Image(height=1, width=3, encoding="rgb8", step=9, data=list(range(9))),
        "String": String(data="person"),
        "DiagnosticStatus byte level": DiagnosticStatus(level=DiagnosticStatus.ERROR, name="x",
                                                        values=[KeyValue(key="k", value="v")]),
    }


MESSAGES = _messages()


@pytest.mark.parametrize("name", sorted(MESSAGES))
def test_bytes_are_rclpys_with_zero_padding(name):
    message = MESSAGES[name]
    ours = serialize_message(message)
    theirs = rclpy_serialize(message)
    assert len(ours) == len(theirs)
    assert deserialize_message(ours, type(message)) == message
    differing = [i for i in range(len(ours)) if ours[i] != theirs[i]]
    assert all(ours[i] == 0 for i in differing), name
    assert serialize_message(message) == ours


def test_the_padding_after_a_string_is_zero():
    # A string of 6 bytes + NUL after the 4-byte length leaves 1 byte before the next uint32.
    message = DiagnosticArray(status=[DiagnosticStatus(name="person", message="ok")])
    data = serialize_message(message)
    at = data.index(b"person\x00") + len(b"person\x00")
    pad = -(at - 4) % 4                 # offsets count from the end of the 4-byte header
    assert pad == 1 and data[at:at + pad] == b"\x00"


def test_cdr_markers_equal_the_generic_encoding_of_the_built_message():
    built = outputs.build_markers(PEOPLE, 5, "camera_optical_frame", FACES, 0.5, True)
    fast = outputs.build_markers_cdr(PEOPLE, 5, "camera_optical_frame", FACES, 0.5, True)
    assert fast == serialize_message(built)
    assert deserialize_message(fast, MarkerArray) == built


def test_numeric_sequences_from_arrays_and_lists_agree():
    from_array = Float32MultiArray(data=array.array("f", [1.0, 2.5]))
    from_list = Float32MultiArray(data=[1.0, 2.5])
    from_list.layout.dim = from_array.layout.dim = [MultiArrayDimension(label="a", size=2, stride=2)]
    assert serialize_message(from_array) == serialize_message(from_list)
    poses = PoseArray(poses=[Pose()] * 3)
    assert deserialize_message(serialize_message(poses), PoseArray) == poses


def test_not_a_message_is_refused():
    with pytest.raises(TypeError):
        serialize_message({"data": 1})


@pytest.mark.parametrize("people", [PEOPLE, PEOPLE[:1], []])
@pytest.mark.parametrize("frame_id", ["camera_optical_frame", "c", "cam1234"])
def test_joints_cdr_equals_the_serialised_message(people, frame_id):
    """The node publishes build_joints_cdr's bytes: they must be build_joints' message exactly
    (frame ids of several lengths move the doubles' alignment)."""
    stamp = 1_700_000_000_123_456_789
    ours = outputs.build_joints_cdr(people, stamp, frame_id)
    assert ours == serialize_message(outputs.build_joints(people, stamp, frame_id))
    assert deserialize_message(ours, PoseArray) == outputs.build_joints(people, stamp, frame_id)
