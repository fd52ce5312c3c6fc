"""Fit results -> ROS messages (MarkerArray, PoseArray, Float32MultiArray, DiagnosticArray).

A fit result is any object with the FitResult fields: fitted, joints3d (25, 3) metres in the
camera optical frame, BODY_25 order; joint_rotations (25, 3, 3) global rotations; betas (10,),
global_orient (3,), body_pose (69,), transl (3,); vertices (V, 3) or None; track_id int or None;
energy dict[str, float].

The people published are the `publishable` ones: fitted and with every array finite
(and within float32 range, since the SMPL parameters go out as float32). All builders apply the
same rule, so the markers, joints and parameters of one frame always describe the same people,
and no builder can emit a NaN (each asserts it on the arrays it sends).

Only the generated message modules are imported (no rclpy): the results are plain message
objects, ready for Publisher.publish or rclpy.serialization.

Cost of the mesh marker (the open model: 24,724 triangles = 74,172 points; 2-core Xeon, median
of 15, measured while other jobs ran): Point(x=, y=, z=) per triangle corner 240 ms; this module's
build_markers 17 ms (one Point per vertex, shared by its triangles, created through the slots),
but rclpy then spends ~90-110 ms serialising those Points on every publish. `build_markers_cdr`
writes the same MarkerArray straight to CDR with numpy in 3-7 ms, and `Publisher.publish(bytes)`
or an MCAP writer takes the bytes as they are: use it for the mesh.
"""
from __future__ import annotations

import array
import colorsys
import math
import numbers
import operator

import numpy as np
from scipy.spatial.transform import Rotation
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, Pose, PoseArray, Quaternion
from std_msgs.msg import ColorRGBA, Float32MultiArray, Header, MultiArrayDimension
from visualization_msgs.msg import Marker, MarkerArray

from msg_adapters.cdr import CdrWriter

JOINT_COUNT = 25  # BODY_25

# BODY_25 bones as (parent, child) keypoint indices, following OpenPose's BODY_25 skeleton:
# 0 nose, 1 neck, 2-4 right arm, 5-7 left arm, 8 mid hip, 9-11 right leg, 12-14 left leg,
# 15/16 right/left eye, 17/18 right/left ear, 19-21 left big toe/small toe/heel,
# 22-24 right big toe/small toe/heel. A tree: 24 bones over 25 points.
BODY25_BONES: tuple[tuple[int, int], ...] = (
    (1, 0), (1, 2), (2, 3), (3, 4), (1, 5), (5, 6), (6, 7), (1, 8),
    (8, 9), (9, 10), (10, 11), (8, 12), (12, 13), (13, 14),
    (0, 15), (15, 17), (0, 16), (16, 18),
    (14, 19), (19, 20), (14, 21), (11, 22), (22, 23), (11, 24),
)

# The 85 values per person of build_smpl, in order: (name, count).
SMPL_PARAMS: tuple[tuple[str, int], ...] = (
    ("betas", 10), ("global_orient", 3), ("body_pose", 69), ("transl", 3))
SMPL_PARAM_COUNT = sum(count for _, count in SMPL_PARAMS)  # 85

NS_JOINTS, NS_SKELETON, NS_MESH = "joints", "skeleton", "mesh"
JOINT_DIAMETER_M = 0.05   # sphere size: visible at room scale, smaller than a limb
BONE_WIDTH_M = 0.02
# Opaque by default: a translucent mesh makes Foxglove turn depth writes off for it, and its
# triangles then sort wrongly against each other.
MESH_ALPHA = 1.0

_FLOAT32_MAX = float(np.finfo(np.float32).max)


# ---------------------------------------------------------------------------------------------
# Which people go out, and how they look.

def _checked_array(value, shape: tuple[int, ...], name: str) -> np.ndarray:
    """value as float64 of `shape`. A wrong shape is a programming error (the fitter's
    contract) and raises."""
    data = np.asarray(value, dtype=np.float64)
    if data.shape != shape:
        raise ValueError(f"fit result {name}: shape {data.shape}, expected {shape}")
    return data


def publishable(results) -> list:
    """The results that are published: fitted, every array finite and within float32's range.
    Same order as given."""
    kept = []
    for result in results:
        if not getattr(result, "fitted", False):
            continue
        arrays = [
            _checked_array(result.joints3d, (JOINT_COUNT, 3), "joints3d").reshape(-1),
            _checked_array(result.joint_rotations, (JOINT_COUNT, 3, 3), "joint_rotations").reshape(-1),
        ] + [_checked_array(getattr(result, name), (count,), name) for name, count in SMPL_PARAMS]
        vertices = getattr(result, "vertices", None)
        if vertices is not None:
            vertices = np.asarray(vertices, dtype=np.float64)
            if vertices.ndim != 2 or vertices.shape[1] != 3:
                raise ValueError(f"fit result vertices: shape {vertices.shape}, expected (V, 3)")
            arrays.append(vertices.reshape(-1))
        # one test over all of a person's numbers (publishable runs once per output builder)
        values = np.concatenate(arrays)
        if np.isfinite(values).all() and np.abs(values).max() <= _FLOAT32_MAX:
            kept.append(result)
    return kept


def marker_id(track_id, index: int) -> int:
    """Marker id of a person: the track id (mod 2^31, Marker.id is int32), so a track keeps its
    markers across frames; without a track id, -(index + 1), which no track id can collide with."""
    if track_id is None or isinstance(track_id, bool) or not isinstance(track_id, numbers.Integral):
        return -(index + 1)
    return int(track_id) % 2**31


def track_colour(track_id, index: int) -> tuple[float, float, float]:
    """A colour per track, a pure function of the id: hues spaced by the golden ratio, so
    consecutive ids are far apart on the colour wheel. (r, g, b) in [0, 1], rounded to float32
    (ColorRGBA's type) so a message object equals its own serialised form."""
    hue = (marker_id(track_id, index) * 0.6180339887498949) % 1.0
    return tuple(_float32(c) for c in colorsys.hsv_to_rgb(hue, 0.65, 0.95))


def _float32(value: float) -> float:
    return float(np.float32(value))


def rotations_to_quaternions(rotations: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices -> (N, 4) unit quaternions in geometry_msgs/Quaternion's
    field order (x, y, z, w), w >= 0. scipy's Rotation returns scalar-last quaternions, the
    same order; a slightly non-orthogonal matrix (a float32 fit) gives the nearest rotation's."""
    m = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    return Rotation.from_matrix(m).as_quat(canonical=True)


def _stamp(stamp_ns) -> tuple[int, int]:
    if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, numbers.Integral):
        raise ValueError(f"stamp_ns must be an integer number of nanoseconds, got {stamp_ns!r}")
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    if not -2**31 <= sec < 2**31:
        raise ValueError(f"stamp_ns {stamp_ns} does not fit builtin_interfaces/Time")
    return sec, nanosec


def _lifetime(lifetime_s) -> tuple[int, int]:
    seconds = float(lifetime_s)
    if not math.isfinite(seconds) or seconds < 0 or seconds >= 2**31:
        raise ValueError(f"lifetime_s must be finite and >= 0, got {lifetime_s!r}")
    total_ns = round(seconds * 1e9)
    return total_ns // 1_000_000_000, total_ns % 1_000_000_000


def _lifetimes(lifetime_s, mesh_lifetime_s) -> tuple[tuple[int, int], tuple[int, int]]:
    """(joints and skeleton, mesh) lifetimes as (sec, nanosec)."""
    return _lifetime(lifetime_s), _lifetime(lifetime_s if mesh_lifetime_s is None else mesh_lifetime_s)


def _header(stamp_ns, frame_id: str) -> Header:
    sec, nanosec = _stamp(stamp_ns)
    return Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=str(frame_id))


# ---------------------------------------------------------------------------------------------
# Markers. Both the message-object builder and the CDR builder work from the same plain specs,
# so they cannot disagree (test_outputs compares the bytes).

class _MarkerSpec:
    """One marker: ns, id, type, action, scale (3,), colour (4,), points (N, 3) float64 or,
    for a mesh, (vertices (V, 3), faces (F, 3)) so points are gathered only when encoding."""

    __slots__ = ("ns", "marker_id", "marker_type", "action", "scale", "colour", "points", "mesh")

    def __init__(self, ns, marker_id_, marker_type, action, scale, colour, points=None, mesh=None):
        self.ns, self.marker_id, self.marker_type, self.action = ns, marker_id_, marker_type, action
        self.scale, self.colour, self.points, self.mesh = scale, colour, points, mesh


def _marker_specs(results, faces, with_mesh: bool, mesh_alpha: float = MESH_ALPHA,
                  shown: set | None = None, drop_mesh: bool = False) -> list[_MarkerSpec]:
    """The markers of one frame. `shown`, when given, is the set of (ns, id) the previous
    arrays left on screen: a DELETE goes out for each one this frame no longer has (a track
    that ended, a person not fitted), the set is updated in place. A mesh is not sent on every
    frame, so a shown mesh of a person still present stays unless `drop_mesh`."""
    people = publishable(results)
    if not people:
        if shown is not None:
            shown.clear()
        return [_MarkerSpec("", 0, Marker.ARROW, Marker.DELETEALL, (0.0, 0.0, 0.0),
                            (0.0, 0.0, 0.0, 0.0), points=np.zeros((0, 3)))]
    alpha = float(mesh_alpha)
    if not 0.0 < alpha <= 1.0:
        raise ValueError(f"mesh_alpha must be in (0, 1], got {mesh_alpha!r}")
    if with_mesh and faces is not None:
        faces = np.asarray(faces)
        if faces.ndim != 2 or faces.shape[1] != 3 or faces.dtype.kind not in "iu":
            raise ValueError(f"faces: expected (F, 3) integers, got {faces.shape} {faces.dtype}")
    bones = np.asarray(BODY25_BONES).reshape(-1)
    specs = []
    for index, result in enumerate(people):
        ident = marker_id(result.track_id, index)
        r, g, b = track_colour(result.track_id, index)
        joints = np.asarray(result.joints3d, dtype=np.float64)
        specs.append(_MarkerSpec(NS_JOINTS, ident, Marker.SPHERE_LIST, Marker.ADD,
                                 (JOINT_DIAMETER_M,) * 3, (r, g, b, 1.0), points=joints))
        specs.append(_MarkerSpec(NS_SKELETON, ident, Marker.LINE_LIST, Marker.ADD,
                                 (BONE_WIDTH_M, 0.0, 0.0), (r, g, b, 1.0), points=joints[bones]))
        vertices = getattr(result, "vertices", None)
        if with_mesh and faces is not None and vertices is not None:
            vertices = np.asarray(vertices, dtype=np.float64)
            if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
                raise ValueError(f"faces index outside the {len(vertices)} vertices")
            specs.append(_MarkerSpec(NS_MESH, ident, Marker.TRIANGLE_LIST, Marker.ADD,
                                     (1.0, 1.0, 1.0), (r, g, b, _float32(alpha)),
                                     mesh=(vertices, faces)))
    if shown is None:
        return specs
    present = {spec.marker_id for spec in specs}
    now = {(spec.ns, spec.marker_id) for spec in specs}
    if not drop_mesh:
        now |= {(ns, ident) for ns, ident in shown if ns == NS_MESH and ident in present}
    deletes = [_MarkerSpec(ns, ident, Marker.ARROW, Marker.DELETE, (0.0, 0.0, 0.0),
                           (0.0, 0.0, 0.0, 0.0), points=np.zeros((0, 3)))
               for ns, ident in sorted(shown - now)]
    shown.clear()
    shown.update(now)
    return deletes + specs


# geometry_msgs/Point objects are the cost of a mesh marker (3 per triangle). Creating them with
# __new__ and the slots directly is ~2x faster than Point(x=, y=, z=) (it skips the keyword
# handling and per-field setters); it is used only when the class has exactly the slots of the
# rosidl generator we were written against, otherwise the public constructor is used.
_POINT_FAST = list(getattr(Point, "__slots__", ())) == ["_x", "_y", "_z", "_check_fields"]


def _point_objects(values: np.ndarray) -> list:
    """(N, 3) float64 -> list of N geometry_msgs/Point."""
    assert np.isfinite(values).all(), "non-finite marker point"
    rows = values.tolist()   # Python floats: what the field setters expect
    if not _POINT_FAST:
        return [Point(x=x, y=y, z=z) for x, y, z in rows]
    new = Point.__new__
    points = []
    append = points.append
    for x, y, z in rows:
        point = new(Point)
        point._check_fields = False
        point._x, point._y, point._z = x, y, z
        append(point)
    return points


def _spec_points(spec: _MarkerSpec) -> list:
    if spec.mesh is None:
        return _point_objects(spec.points)
    vertices, faces = spec.mesh
    # One Point per vertex, shared by every triangle that uses it: V objects instead of 3F
    # (~14k instead of ~80k). Serialisation reads each list entry, so sharing is invisible on
    # the wire; a caller that mutates one point of the list mutates them all.
    per_vertex = _point_objects(vertices)
    flat = faces.reshape(-1).tolist()
    if not flat:
        return []
    if len(flat) == 1:
        return [per_vertex[flat[0]]]
    return list(operator.itemgetter(*flat)(per_vertex))


def build_markers(results, stamp_ns: int, frame_id: str, faces, lifetime_s: float,
                  with_mesh: bool, mesh_lifetime_s: float | None = None, *,
                  mesh_alpha: float = MESH_ALPHA, shown: set | None = None,
                  drop_mesh: bool = False) -> MarkerArray:
    """visualization_msgs/MarkerArray for RViz / Foxglove.

    Per published person (see `publishable`), in the input's header: `joints` SPHERE_LIST of the
    25 joints, `skeleton` LINE_LIST of BODY25_BONES, and when with_mesh and both faces (F, 3) and
    the result's vertices (V, 3) are given, `mesh` TRIANGLE_LIST (3F points, one colour). The
    marker id is the track's (`marker_id`), the colour the track's (`track_colour`), and every
    marker has `lifetime` lifetime_s (0 = forever) so a person who left disappears; the mesh,
    sent less often than the joints, may live longer (mesh_lifetime_s, default lifetime_s) so
    it does not flicker between mesh frames; its alpha is mesh_alpha (default opaque). With
    nobody to publish the array holds one DELETEALL marker (empty namespace: every namespace).
    With `shown` (the caller's set of markers on screen, see _marker_specs) the array also
    DELETEs, explicitly and at once, every marker of a person who is no longer published, so
    nobody lingers for the rest of a lifetime.
    """
    sec, nanosec = _stamp(stamp_ns)
    lifetimes = _lifetimes(lifetime_s, mesh_lifetime_s)
    frame_id = str(frame_id)
    markers = []
    for spec in _marker_specs(results, faces, with_mesh, mesh_alpha, shown, drop_mesh):
        marker = Marker()
        marker.header.stamp.sec, marker.header.stamp.nanosec = sec, nanosec
        marker.header.frame_id = frame_id
        marker.ns, marker.id, marker.type, marker.action = (
            spec.ns, spec.marker_id, spec.marker_type, spec.action)
        marker.pose.orientation.w = 1.0
        marker.scale.x, marker.scale.y, marker.scale.z = (float(v) for v in spec.scale)
        marker.color = ColorRGBA(r=float(spec.colour[0]), g=float(spec.colour[1]),
                                 b=float(spec.colour[2]), a=float(spec.colour[3]))
        if spec.action == Marker.ADD:
            life_sec, life_nanosec = lifetimes[spec.ns == NS_MESH]
            marker.lifetime = Duration(sec=life_sec, nanosec=life_nanosec)
        marker.points = _spec_points(spec)
        markers.append(marker)
    return MarkerArray(markers=markers)


# The Marker fields, in order, that build_markers_cdr encodes (visualization_msgs in Jazzy).
_MARKER_FIELDS = ("header", "ns", "id", "type", "action", "pose", "scale", "color", "lifetime",
                  "frame_locked", "points", "colors", "texture_resource", "texture",
                  "uv_coordinates", "text", "mesh_resource", "mesh_file",
                  "mesh_use_embedded_materials")


def build_markers_cdr(results, stamp_ns: int, frame_id: str, faces, lifetime_s: float,
                      with_mesh: bool, mesh_lifetime_s: float | None = None, *,
                      mesh_alpha: float = MESH_ALPHA, shown: set | None = None,
                      drop_mesh: bool = False) -> bytes:
    """The same MarkerArray as build_markers, serialised to CDR without creating any Point
    object, for Publisher.publish(bytes) and for MCAP writers. rclpy deserialises it to a
    message equal to build_markers'; the bytes equal rclpy.serialization.serialize_message's
    except for alignment padding, which we write as zeros and rclpy leaves undefined.
    Raises RuntimeError when the installed visualization_msgs/Marker is not the definition
    this encoder was written for."""
    if tuple(Marker.get_fields_and_field_types()) != _MARKER_FIELDS:
        raise RuntimeError("visualization_msgs/Marker differs from the Jazzy definition that "
                           "build_markers_cdr encodes; use build_markers")
    sec, nanosec = _stamp(stamp_ns)
    lifetimes = _lifetimes(lifetime_s, mesh_lifetime_s)
    frame_id = str(frame_id)
    specs = _marker_specs(results, faces, with_mesh, mesh_alpha, shown, drop_mesh)
    cdr = CdrWriter()
    cdr.uint32(len(specs))
    for spec in specs:
        cdr.int32(sec)
        cdr.uint32(nanosec)
        cdr.string(frame_id)
        cdr.string(spec.ns)
        cdr.int32(spec.marker_id)
        cdr.int32(spec.marker_type)
        cdr.int32(spec.action)
        cdr.float64s((0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0))      # pose: origin, identity
        cdr.float64s(tuple(float(v) for v in spec.scale))
        cdr.float32s(tuple(float(v) for v in spec.colour))
        if spec.action == Marker.ADD:
            life_sec, life_nanosec = lifetimes[spec.ns == NS_MESH]
            cdr.int32(life_sec)
            cdr.uint32(life_nanosec)
        else:
            cdr.int32(0)
            cdr.uint32(0)
        cdr.boolean(False)                                      # frame_locked
        if spec.mesh is None:
            points = spec.points
            assert np.isfinite(points).all(), "non-finite marker point"
        else:
            vertices, mesh_faces = spec.mesh
            assert np.isfinite(vertices).all(), "non-finite marker point"
            # take() along rows is ~6x faster than fancy indexing for (N, 3) rows
            points = np.take(vertices, mesh_faces.reshape(-1), axis=0)
        cdr.point_sequence(points)
        cdr.uint32(0)                                           # colors
        cdr.string("")                                          # texture_resource
        cdr.int32(0)                                            # texture.header.stamp
        cdr.uint32(0)
        cdr.string("")                                          # texture.header.frame_id
        cdr.string("")                                          # texture.format
        cdr.uint32(0)                                           # texture.data
        cdr.uint32(0)                                           # uv_coordinates
        cdr.string("")                                          # text
        cdr.string("")                                          # mesh_resource
        cdr.string("")                                          # mesh_file.filename
        cdr.uint32(0)                                           # mesh_file.data
        cdr.boolean(False)                                      # mesh_use_embedded_materials
    return cdr.getvalue()


# ---------------------------------------------------------------------------------------------
# Joints, SMPL parameters, diagnostics.

def _joint_poses(results) -> np.ndarray:
    """(P*25, 7) float64 [x, y, z, qx, qy, qz, qw] of the publishable people, person-major."""
    people = publishable(results)
    if not people:
        return np.zeros((0, 7))
    positions = np.concatenate([np.asarray(r.joints3d, dtype=np.float64) for r in people])
    rotations = np.concatenate([np.asarray(r.joint_rotations, dtype=np.float64).reshape(-1, 3, 3)
                                for r in people])
    poses = np.concatenate([positions, rotations_to_quaternions(rotations)], axis=1)
    assert np.isfinite(poses).all(), "non-finite joint"
    return poses


def build_joints(results, stamp_ns: int, frame_id: str) -> PoseArray:
    """geometry_msgs/PoseArray: P*25 poses, person-major (publishable people in order), BODY_25
    order; position = joint in metres in the input's frame, orientation = the joint's global
    rotation as a unit quaternion (x, y, z, w)."""
    poses = [Pose(position=Point(x=px, y=py, z=pz),
                  orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))
             for px, py, pz, qx, qy, qz, qw in _joint_poses(results).tolist()]
    return PoseArray(header=_header(stamp_ns, frame_id), poses=poses)


def build_joints_cdr(results, stamp_ns: int, frame_id: str) -> bytes:
    """build_joints' message serialised to CDR without creating a message object (the node
    and mfpm_replay publish these bytes: the objects cost more than the rest of the output)."""
    sec, nanosec = _stamp(stamp_ns)
    poses = _joint_poses(results)
    cdr = CdrWriter()
    cdr.int32(sec)
    cdr.uint32(nanosec)
    cdr.string(str(frame_id))
    cdr.uint32(len(poses))                 # Pose = Point (3 doubles) + Quaternion (4 doubles)
    cdr.primitives("f8", 8, poses.reshape(-1))
    return cdr.getvalue()


def smpl_vector(result) -> np.ndarray:
    """(85,) float64: betas(10), global_orient(3), body_pose(69), transl(3)."""
    return np.concatenate([np.asarray(getattr(result, name), dtype=np.float64).reshape(count)
                           for name, count in SMPL_PARAMS])


def build_smpl(results) -> Float32MultiArray:
    """std_msgs/Float32MultiArray of the publishable people's SMPL parameters: (P, 85) as
    layout.dim = [("person", P, P*85), ("param", 85, 85)], data_offset 0; per person the values
    of SMPL_PARAMS in order. No header (the type has none): pair it with ~/joints by arrival."""
    people = publishable(results)
    values = (np.stack([smpl_vector(r) for r in people]) if people
              else np.zeros((0, SMPL_PARAM_COUNT))).astype(np.float32)
    assert np.isfinite(values).all(), "non-finite SMPL parameter"
    message = Float32MultiArray()
    message.layout.dim = [
        MultiArrayDimension(label="person", size=len(people), stride=len(people) * SMPL_PARAM_COUNT),
        MultiArrayDimension(label="param", size=SMPL_PARAM_COUNT, stride=SMPL_PARAM_COUNT),
    ]
    message.layout.data_offset = 0
    message.data = array.array("f", values.tobytes())
    return message


def _diagnostic_text(value) -> str:
    """A KeyValue value: numbers compactly, non-finite as 'n/a' (never 'nan' on the wire)."""
    if isinstance(value, str):
        return value
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        number = float(value)
        return f"{number:.4g}" if math.isfinite(number) else "n/a"
    if isinstance(value, dict):
        return " ".join(f"{key}={_diagnostic_text(item)}" for key, item in value.items())
    if isinstance(value, (list, tuple, np.ndarray)):
        return ", ".join(_diagnostic_text(item) for item in value)
    return str(value)


def _energy_text(energy) -> str:
    """A person's energy: a number, or a dict of terms shown as 'total=.. term=..' (the total
    summed from the terms when the dict has none)."""
    if isinstance(energy, dict):
        terms = {str(k): float(v) for k, v in energy.items()}
        if "total" not in terms:
            terms = {"total": sum(terms.values()), **terms}
        return _diagnostic_text(terms)
    return _diagnostic_text(energy)


def build_diagnostics(stats: dict, stamp_ns: int, *, energies: dict | None = None,
                      hardware_id: str = "", name: str = "mfpm: body fit",
                      warning: str = "") -> DiagnosticArray:
    """diagnostic_msgs/DiagnosticArray with one DiagnosticStatus.

    stats: figures to report, in order, each as a KeyValue (key as given, value formatted;
        e.g. input_rate_hz, fit_latency_mean_ms, fit_latency_p95_ms, dropped, rejected, model).
    energies: per person (key, e.g. 'person 3') -> total energy or dict of energy terms; one
        KeyValue 'energy <key>' each.
    warning: level WARN with this message when non-empty, else OK. The caller decides what
        deserves a warning because only it knows the counters' history (e.g. rejects since the
        last report); this builder is stateless.
    """
    status = DiagnosticStatus(
        level=DiagnosticStatus.WARN if warning else DiagnosticStatus.OK,
        name=str(name), message=str(warning) if warning else "OK", hardware_id=str(hardware_id))
    values = [KeyValue(key=str(key), value=_diagnostic_text(value)) for key, value in stats.items()]
    for person, energy in (energies or {}).items():
        values.append(KeyValue(key=f"energy {person}", value=_energy_text(energy)))
    status.values = values
    return DiagnosticArray(header=_header(stamp_ns, ""), status=[status])
