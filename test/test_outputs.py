"""Output builders: fit results -> MarkerArray, PoseArray, Float32MultiArray, DiagnosticArray.

The results are plain objects with the FitResult fields (the builders read them by name). Every
message is checked as built, after rclpy serialisation, and (markers) from the CDR fast path
decoded by both rclpy and mcap_ros2."""
from __future__ import annotations

import io
import math
from dataclasses import dataclass, field, replace

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseArray
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Float32MultiArray
from visualization_msgs.msg import Marker, MarkerArray

from msg_adapters import outputs
from msg_adapters.outputs import (BODY25_BONES, SMPL_PARAM_COUNT, build_diagnostics, build_joints,
                                  build_markers, build_markers_cdr, build_smpl, publishable)
from msg_adapters.schemas import ros2msg_schema

STAMP_NS = 1_734_100_000_987_654_321
FRAME = "camera_optical"


@dataclass
class Result:
    """The FitResult fields the builders read (mfpm_ros.fitting.FitResult)."""
    fitted: bool
    betas: np.ndarray
    global_orient: np.ndarray
    body_pose: np.ndarray
    transl: np.ndarray
    joints3d: np.ndarray
    joint_rotations: np.ndarray
    vertices: np.ndarray | None
    track_id: int | None
    reason: str = ""
    energy: dict = field(default_factory=dict)


def random_rotations(rng: np.random.Generator, count: int) -> np.ndarray:
    """(count, 3, 3) rotations from random axis-angles (Rodrigues), angles up to pi."""
    axis = rng.normal(size=(count, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = rng.uniform(0, np.pi, count)
    k = np.zeros((count, 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    k -= k.transpose(0, 2, 1)
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1 - c) * k @ k


def make_result(rng: np.random.Generator, track_id, *, vertices: int = 300, fitted=True) -> Result:
    return Result(fitted=fitted, betas=rng.normal(size=10), global_orient=rng.normal(size=3),
                  body_pose=rng.normal(size=69) * 0.3, transl=rng.normal(size=3) + [0, 0, 3],
                  joints3d=rng.normal(size=(25, 3)) * 0.4 + [0, 0, 3],
                  joint_rotations=random_rotations(rng, 25),
                  vertices=rng.normal(size=(vertices, 3)) * 0.4 + [0, 0, 3],
                  track_id=track_id, energy={"data": float(rng.uniform(1, 5)), "prior": 0.5})


def random_faces(rng: np.random.Generator, vertices: int, count: int) -> np.ndarray:
    return rng.integers(0, vertices, size=(count, 3))


def all_floats(message):
    """Every float in a message object, recursively (rclpy messages, lists, arrays)."""
    if isinstance(message, float):
        yield message
    elif isinstance(message, (list, tuple)):
        for item in message:
            yield from all_floats(item)
    elif hasattr(message, "get_fields_and_field_types"):
        for name in message.get_fields_and_field_types():
            yield from all_floats(getattr(message, name))
    elif hasattr(message, "typecode") or isinstance(message, np.ndarray):   # array.array
        yield from (float(v) for v in message)


def assert_no_nan(message):
    values = list(all_floats(message))
    assert values and all(math.isfinite(v) for v in values)
    # and the same after a trip through CDR
    again = deserialize_message(serialize_message(message), type(message))
    assert all(math.isfinite(v) for v in all_floats(again))


# ---------------------------------------------------------------------------------------------
# Markers.

def by_namespace(markers: MarkerArray) -> dict[str, list[Marker]]:
    grouped: dict[str, list[Marker]] = {}
    for marker in markers.markers:
        grouped.setdefault(marker.ns, []).append(marker)
    return grouped


def test_markers_per_person_namespaces_header_and_lifetime():
    rng = np.random.default_rng(0)
    results = [make_result(rng, 4), make_result(rng, 9)]
    faces = random_faces(rng, 300, 500)
    markers = build_markers(results, STAMP_NS, FRAME, faces, 0.25, True)
    grouped = by_namespace(markers)
    assert set(grouped) == {"joints", "skeleton", "mesh"}
    for marker in markers.markers:
        assert marker.header.stamp.sec * 10**9 + marker.header.stamp.nanosec == STAMP_NS
        assert marker.header.frame_id == FRAME
        assert marker.lifetime.sec == 0 and marker.lifetime.nanosec == 250_000_000
        assert marker.action == Marker.ADD
        assert marker.pose.orientation.w == 1.0
    for result, joints, skeleton, mesh in zip(results, grouped["joints"], grouped["skeleton"],
                                              grouped["mesh"]):
        assert joints.type == Marker.SPHERE_LIST and skeleton.type == Marker.LINE_LIST
        assert mesh.type == Marker.TRIANGLE_LIST
        assert joints.id == skeleton.id == mesh.id == result.track_id
        assert joints.scale.x > 0 and skeleton.scale.x > 0
        np.testing.assert_array_equal([[p.x, p.y, p.z] for p in joints.points], result.joints3d)
        bones = np.array([[p.x, p.y, p.z] for p in skeleton.points]).reshape(-1, 2, 3)
        assert len(bones) == len(BODY25_BONES)
        for (parent, child), (start, end) in zip(BODY25_BONES, bones):
            np.testing.assert_array_equal(start, result.joints3d[parent])
            np.testing.assert_array_equal(end, result.joints3d[child])
        triangles = np.array([[p.x, p.y, p.z] for p in mesh.points])
        np.testing.assert_array_equal(triangles, result.vertices[faces.reshape(-1)])
    assert_no_nan(markers)


def test_a_person_gone_is_deleted_in_every_namespace_and_a_kept_mesh_is_not():
    rng = np.random.default_rng(5)
    a, b = make_result(rng, 4), make_result(rng, 9)
    faces = random_faces(rng, 300, 50)
    shown: set = set()

    def actions(results, with_mesh, drop_mesh=False):
        kwargs = dict(shown=shown, drop_mesh=drop_mesh)
        before = set(shown)
        built = build_markers(results, STAMP_NS, FRAME, faces, 0.5, with_mesh, **kwargs)
        shown.clear()
        shown.update(before)
        fast = outputs.build_markers_cdr(results, STAMP_NS, FRAME, faces, 0.5, with_mesh, **kwargs)
        assert deserialize_message(fast, MarkerArray) == built     # both paths, same state change
        return {(m.ns, m.id): m.action for m in built.markers}

    assert set(actions([a, b], True).values()) == {Marker.ADD}
    # b is gone, no mesh this frame: b's three markers are deleted, a's mesh stays up.
    second = actions([a], False)
    assert {key for key, act in second.items() if act == Marker.DELETE} == {
        ("joints", 9), ("skeleton", 9), ("mesh", 9)}
    assert ("mesh", 4) in shown and ("mesh", 9) not in shown
    # The mesh switched off: a's mesh goes too, nothing else.
    third = actions([a], False, drop_mesh=True)
    assert {key for key, act in third.items() if act == Marker.DELETE} == {("mesh", 4)}
    assert shown == {("joints", 4), ("skeleton", 4)}
    # Nobody: one DELETEALL, and nothing is left to delete later.
    assert list(actions([], False).values()) == [Marker.DELETEALL] and not shown
    # The mesh is opaque by default; mesh_alpha sets it.
    mesh = [m for m in build_markers([a], STAMP_NS, FRAME, faces, 0.5, True).markers if m.ns == "mesh"]
    assert mesh[0].color.a == 1.0
    mesh = [m for m in build_markers([a], STAMP_NS, FRAME, faces, 0.5, True, mesh_alpha=0.5).markers
            if m.ns == "mesh"]
    assert mesh[0].color.a == 0.5
    with pytest.raises(ValueError, match="mesh_alpha"):
        build_markers([a], STAMP_NS, FRAME, faces, 0.5, True, mesh_alpha=0.0)


def test_body25_bones_form_one_tree_over_all_points():
    children = [child for _, child in BODY25_BONES]
    assert len(BODY25_BONES) == 24 and sorted(children + [1]) == list(range(25))  # neck is root
    reached = {1}
    for _ in range(25):
        reached |= {c for p, c in BODY25_BONES if p in reached}
    assert reached == set(range(25))


def test_marker_ids_and_colours_stable_per_track():
    rng = np.random.default_rng(1)
    first = build_markers([make_result(rng, 12), make_result(rng, 3)], STAMP_NS, FRAME, None, 0.5, False)
    # next frame: the people in the other order and a newcomer
    second = build_markers([make_result(rng, 3), make_result(rng, 40), make_result(rng, 12)],
                           STAMP_NS + 33_000_000, FRAME, None, 0.5, False)

    def identity(markers):
        return {(m.ns, m.id): (m.color.r, m.color.g, m.color.b) for m in markers.markers}

    a, b = identity(first), identity(second)
    for key in a:
        assert b[key] == a[key]      # same (ns, id) and same colour for tracks 12 and 3
    colours = {b[("joints", track)] for track in (3, 40, 12)}
    assert len(colours) == 3
    assert outputs.track_colour(12, 0) == outputs.track_colour(12, 5)   # a function of the id


def test_people_without_track_ids_get_ids_no_track_can_have():
    rng = np.random.default_rng(2)
    markers = build_markers([make_result(rng, None), make_result(rng, None)], STAMP_NS, FRAME, None,
                            0.5, False)
    ids = {(m.ns, m.id) for m in markers.markers}
    assert ids == {("joints", -1), ("skeleton", -1), ("joints", -2), ("skeleton", -2)}
    assert outputs.marker_id(2**31 + 5, 0) == 5     # Marker.id is int32


def test_deleteall_when_nobody_is_published():
    rng = np.random.default_rng(3)
    unfitted = make_result(rng, 1, fitted=False)
    broken = make_result(rng, 2)
    broken.joints3d[3, 1] = np.nan            # fitted but not finite: never published
    for results in ([], [unfitted], [broken]):
        markers = build_markers(results, STAMP_NS, FRAME, None, 0.5, True)
        assert len(markers.markers) == 1
        (marker,) = markers.markers
        assert marker.action == Marker.DELETEALL and marker.ns == ""
        assert marker.header.frame_id == FRAME
        assert marker.header.stamp.sec * 10**9 + marker.header.stamp.nanosec == STAMP_NS


def test_only_publishable_people_in_every_output():
    rng = np.random.default_rng(4)
    good, unfitted, broken, huge = (make_result(rng, 1), make_result(rng, 2, fitted=False),
                                    make_result(rng, 3), make_result(rng, 4))
    broken.joint_rotations[0, 0, 0] = np.inf
    huge.betas[0] = 1e39                       # finite, but not as float32
    results = [unfitted, good, broken, huge]
    assert publishable(results) == [good]
    markers = build_markers(results, STAMP_NS, FRAME, random_faces(rng, 300, 10), 0.5, True)
    assert {m.id for m in markers.markers} == {1}
    assert len(build_joints(results, STAMP_NS, FRAME).poses) == 25
    assert len(build_smpl(results).data) == SMPL_PARAM_COUNT
    # a wrong shape is the fitter's bug, not data to skip
    wrong = replace(make_result(rng, 5), betas=np.zeros(16))
    with pytest.raises(ValueError, match="betas"):
        publishable([wrong])


def test_mesh_only_with_faces_and_vertices():
    rng = np.random.default_rng(5)
    with_vertices, without = make_result(rng, 1), replace(make_result(rng, 2), vertices=None)
    faces = random_faces(rng, 300, 20)
    markers = build_markers([with_vertices, without], STAMP_NS, FRAME, faces, 0.5, True)
    assert [(m.ns, m.id) for m in markers.markers if m.ns == "mesh"] == [("mesh", 1)]
    assert not [m for m in build_markers([with_vertices], STAMP_NS, FRAME, faces, 0.5, False).markers
                if m.ns == "mesh"]
    with pytest.raises(ValueError, match="faces"):
        build_markers([with_vertices], STAMP_NS, FRAME, faces + 300, 0.5, True)


def test_lifetime_and_stamp_validation():
    rng = np.random.default_rng(6)
    result = make_result(rng, 1)
    forever = build_markers([result], STAMP_NS, FRAME, None, 0.0, False)
    assert all(m.lifetime.sec == 0 and m.lifetime.nanosec == 0 for m in forever.markers)
    long = build_markers([result], STAMP_NS, FRAME, None, 2.75, False)
    assert all((m.lifetime.sec, m.lifetime.nanosec) == (2, 750_000_000) for m in long.markers)
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="lifetime_s"):
            build_markers([result], STAMP_NS, FRAME, None, bad, False)
    with pytest.raises(ValueError, match="stamp_ns"):
        build_markers([result], 1.5e18, FRAME, None, 0.5, False)


def mcap_decode(type_name: str, data: bytes):
    buffer = io.BytesIO()
    writer = McapWriter(buffer)
    writer.start(profile="ros2", library="mfpm_ros tests")
    schema_id = writer.register_schema(type_name, "ros2msg", ros2msg_schema(type_name).encode())
    channel_id = writer.register_channel("/markers", "cdr", schema_id)
    writer.add_message(channel_id, log_time=1, publish_time=1, data=data)
    writer.finish()
    buffer.seek(0)
    reader = make_reader(buffer, decoder_factories=[DecoderFactory()])
    return [m for _, _, _, m in reader.iter_decoded_messages()][0]


@pytest.mark.parametrize("people,with_mesh", [(0, False), (1, False), (2, True), (3, True)])
def test_cdr_fast_path_decodes_to_the_same_markers(people, with_mesh):
    rng = np.random.default_rng(7 + people)
    results = [make_result(rng, 10 + i, vertices=2000) for i in range(people)]
    faces = random_faces(rng, 2000, 3000)
    built = build_markers(results, STAMP_NS, FRAME, faces, 0.5, with_mesh)
    data = build_markers_cdr(results, STAMP_NS, FRAME, faces, 0.5, with_mesh)
    # rclpy reads the bytes back to an equal message, of the same length as its own encoding
    assert deserialize_message(data, MarkerArray) == built
    assert len(data) == len(serialize_message(built))
    # and an independent CDR reader (mcap_ros2, from the schema text) agrees
    decoded = mcap_decode("visualization_msgs/msg/MarkerArray", data)
    assert len(decoded.markers) == len(built.markers)
    for ours, theirs in zip(built.markers, decoded.markers):
        assert ((theirs.ns, theirs.id, theirs.type, theirs.action)
                == (ours.ns, ours.id, ours.type, ours.action))
        assert theirs.header.frame_id == FRAME
        np.testing.assert_array_equal([[p.x, p.y, p.z] for p in theirs.points],
                                      [[p.x, p.y, p.z] for p in ours.points])
        assert (theirs.lifetime.sec, theirs.lifetime.nanosec) == (ours.lifetime.sec, ours.lifetime.nanosec)


# ---------------------------------------------------------------------------------------------
# Joints, SMPL parameters, diagnostics.

def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def test_joints_pose_array_person_major_with_unit_quaternions():
    rng = np.random.default_rng(8)
    results = [make_result(rng, 5), make_result(rng, 6, fitted=False), make_result(rng, 7)]
    # include the hard cases for quaternion extraction: identity and 180-degree turns
    results[0].joint_rotations[0] = np.eye(3)
    results[0].joint_rotations[1] = np.diag([1.0, -1.0, -1.0])
    results[0].joint_rotations[2] = np.diag([-1.0, -1.0, 1.0])
    poses = build_joints(results, STAMP_NS, FRAME)
    assert isinstance(poses, PoseArray)
    assert poses.header.frame_id == FRAME
    assert poses.header.stamp.sec * 10**9 + poses.header.stamp.nanosec == STAMP_NS
    assert len(poses.poses) == 50
    fitted = [results[0], results[2]]
    for i, pose in enumerate(poses.poses):
        person, joint = fitted[i // 25], i % 25
        np.testing.assert_array_equal([pose.position.x, pose.position.y, pose.position.z],
                                      person.joints3d[joint])
        q = np.array([pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w])
        assert abs(np.linalg.norm(q) - 1) < 1e-12 and q[3] >= 0
        np.testing.assert_allclose(quaternion_to_matrix(q), person.joint_rotations[joint], atol=1e-9)
    assert_no_nan(poses)
    assert build_joints([], STAMP_NS, FRAME).poses == []


def test_smpl_85_values_per_person_with_labelled_layout():
    rng = np.random.default_rng(9)
    results = [make_result(rng, 1), make_result(rng, 2, fitted=False), make_result(rng, 3)]
    message = build_smpl(results)
    assert isinstance(message, Float32MultiArray)
    dims = message.layout.dim
    assert [(d.label, d.size, d.stride) for d in dims] == [("person", 2, 170), ("param", 85, 85)]
    assert message.layout.data_offset == 0
    values = np.asarray(message.data, dtype=np.float64).reshape(2, 85)
    for row, result in zip(values, [results[0], results[2]]):
        expected = np.concatenate([result.betas, result.global_orient, result.body_pose, result.transl])
        np.testing.assert_array_equal(row, expected.astype(np.float32))
    assert [name for name, _ in outputs.SMPL_PARAMS] == ["betas", "global_orient", "body_pose", "transl"]
    assert_no_nan(message)
    empty = build_smpl([])
    assert len(empty.data) == 0 and [(d.size, d.stride) for d in empty.layout.dim] == [(0, 0), (85, 85)]


def test_diagnostics_levels_values_and_energies():
    stats = {"input_rate_hz": 29.97, "fit_latency_mean_ms": 12.5, "fit_latency_p95_ms": math.nan,
             "dropped": 3, "rejected": 0, "model": "open_body_neutral", "mesh": True}
    energies = {"person 4": {"data": 2.0, "prior": 0.5}, "person 9": 7.25}
    ok = build_diagnostics(stats, STAMP_NS, energies=energies, hardware_id="camera_optical")
    assert isinstance(ok, DiagnosticArray)
    (status,) = ok.status
    assert status.level == DiagnosticStatus.OK and status.hardware_id == "camera_optical"
    values = {kv.key: kv.value for kv in status.values}
    assert values["input_rate_hz"] == "29.97" and values["dropped"] == "3"
    assert values["model"] == "open_body_neutral" and values["mesh"] == "true"
    assert values["fit_latency_p95_ms"] == "n/a"          # never 'nan' on the wire
    assert values["energy person 4"] == "total=2.5 data=2 prior=0.5"
    assert values["energy person 9"] == "7.25"
    assert ok.header.stamp.sec * 10**9 + ok.header.stamp.nanosec == STAMP_NS
    warn = build_diagnostics(stats, STAMP_NS, warning="12 messages rejected since the last report")
    assert warn.status[0].level == DiagnosticStatus.WARN
    assert warn.status[0].message == "12 messages rejected since the last report"
    for message in (ok, warn):
        deserialize_message(serialize_message(message), DiagnosticArray)
        assert not any("nan" in kv.value.lower() for kv in message.status[0].values)


def test_cdr_markers_published_over_dds_arrive_as_the_built_message(ros_endpoint):
    """Publisher.publish(bytes) sends the fast path's bytes unchanged; a normal subscriber
    (real rclpy, real DDS) gets a MarkerArray equal to build_markers'."""
    from mfpm_ros.testing import wait_until

    ros_node = ros_endpoint
    rng = np.random.default_rng(11)
    results = [make_result(rng, 21, vertices=3000), make_result(rng, 22, vertices=3000)]
    faces = random_faces(rng, 3000, 6000)
    received = ros_node.collect("/mfpm_test/markers", MarkerArray)
    publisher = ros_node.publisher("/mfpm_test/markers", MarkerArray)
    ros_node.wait_for_subscribers(publisher)
    publisher.publish(build_markers_cdr(results, STAMP_NS, FRAME, faces, 0.5, True))
    publisher.publish(build_markers_cdr([], STAMP_NS + 1, FRAME, None, 0.5, False))
    wait_until(lambda: len(received) >= 2, 30.0, "two MarkerArrays")
    assert received[0] == build_markers(results, STAMP_NS, FRAME, faces, 0.5, True)
    assert received[1] == build_markers([], STAMP_NS + 1, FRAME, None, 0.5, False)
