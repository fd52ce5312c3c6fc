"""Camera frames for viewing, after REP-103 and REP-105, and the static transforms between them.

The fitter works in the camera's optical frame (x right, y down, z forward); every output is in
it, with the frame id of the input (`camera_optical_frame` by default, the `_optical` suffix
convention). A viewer that draws its grid in the display frame's x-y plane (RViz, Foxglove)
needs a gravity-aligned frame above it, so the bags and (optionally) the node publish on
/tf_static:

    world --(height, pitch)--> camera_link --(fixed rotation)--> camera_optical_frame

- `camera_link`: the camera's body frame (x forward, y left, z up), derived from the optical
  frame's name (`camera_optical_frame` -> `camera_link`, `front_optical` -> `front_link`,
  `cam` -> `cam_link`);
- `world`: on the ground below the camera, z up, x along the camera's heading; only where the
  camera's height above the ground and its pitch are known (the synthetic bags know them).

Transforms are geometry_msgs/TransformStamped objects (the package is always installed);
`tf_message_cdr` writes a tf2_msgs/msg/TFMessage of them as CDR without needing tf2_msgs.
"""
from __future__ import annotations

import math

import numpy as np

OPTICAL_FRAME = "camera_optical_frame"
WORLD_FRAME = "world"
TF_STATIC_TOPIC = "/tf_static"
TF_MESSAGE_TYPE = "tf2_msgs/msg/TFMessage"

# Rotation of the optical frame in the body frame: optical x (right) = -y (left), optical y
# (down) = -z (up), optical z (forward) = x. As a quaternion (x, y, z, w): the rpy
# (-pi/2, 0, -pi/2) every ROS camera driver publishes for this hop.
OPTICAL_IN_BODY = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
OPTICAL_IN_BODY_QUATERNION = (-0.5, 0.5, -0.5, 0.5)


def body_frame_for(optical_frame: str) -> str:
    """The body-convention frame above an optical frame, by REP-103's naming."""
    for suffix in ("_optical_frame", "_optical"):
        if optical_frame.endswith(suffix) and len(optical_frame) > len(suffix):
            return optical_frame[:-len(suffix)] + "_link"
    return optical_frame + "_link"


def pitch_rotation(pitch_rad: float) -> np.ndarray:
    """(3, 3) body frame in world: a rotation about y; positive pitch looks down (REP-103)."""
    c, s = math.cos(pitch_rad), math.sin(pitch_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def quaternion_from_matrix(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w), w >= 0, of a proper rotation matrix."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(rotation, dtype=float)).as_quat()
    sign = -1.0 if w < 0 else 1.0
    return tuple(float(sign * v) for v in (x, y, z, w))


def _transform(stamp_ns: int, parent: str, child: str, translation, quaternion):
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import Quaternion, Transform, TransformStamped, Vector3
    from std_msgs.msg import Header

    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    x, y, z = (float(v) for v in translation)
    qx, qy, qz, qw = (float(v) for v in quaternion)
    return TransformStamped(
        header=Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=parent), child_frame_id=child,
        transform=Transform(translation=Vector3(x=x, y=y, z=z),
                            rotation=Quaternion(x=qx, y=qy, z=qz, w=qw)))


def camera_transforms(optical_frame: str, stamp_ns: int, *, height_m: float | None = None,
                      pitch_rad: float = 0.0, world_frame: str = WORLD_FRAME) -> list:
    """The static transforms above `optical_frame`: body -> optical always, world -> body
    when `height_m` (camera above the ground, metres) is given. TransformStamped objects."""
    body = body_frame_for(optical_frame)
    transforms = []
    if height_m is not None:
        if not (math.isfinite(height_m) and math.isfinite(pitch_rad)):
            raise ValueError(f"camera height {height_m} / pitch {pitch_rad} must be finite")
        transforms.append(_transform(stamp_ns, world_frame, body, (0.0, 0.0, height_m),
                                     quaternion_from_matrix(pitch_rotation(pitch_rad))))
    transforms.append(_transform(stamp_ns, body, optical_frame, (0.0, 0.0, 0.0),
                                 OPTICAL_IN_BODY_QUATERNION))
    return transforms


def world_from_optical(height_m: float, pitch_rad: float) -> np.ndarray:
    """(4, 4) optical frame -> world of a camera at that height and pitch: the chain that
    `camera_transforms` publishes."""
    transforms = camera_transforms(OPTICAL_FRAME, 0, height_m=height_m, pitch_rad=pitch_rad)
    return chain(transforms, WORLD_FRAME, OPTICAL_FRAME)


def tf_message_cdr(transforms) -> bytes:
    """tf2_msgs/msg/TFMessage (`geometry_msgs/TransformStamped[] transforms`) as CDR bytes,
    padding zeroed: a count, then each TransformStamped as msg_adapters.cdr writes it."""
    from msg_adapters.cdr import CdrWriter, write_message

    writer = CdrWriter()
    writer.uint32(len(transforms))
    for transform in transforms:
        write_message(writer, transform)
    return writer.getvalue()


def matrix_of(transform) -> np.ndarray:
    """(4, 4) child -> parent of a TransformStamped (any object with its field names)."""
    from scipy.spatial.transform import Rotation

    t, q = transform.transform.translation, transform.transform.rotation
    matrix = np.eye(4)
    matrix[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    matrix[:3, 3] = (t.x, t.y, t.z)
    return matrix


def chain(transforms, target: str, source: str) -> np.ndarray | None:
    """(4, 4) mapping points in `source` to `target` through a tree of transforms (each child
    has one parent), or None when the two frames are not connected."""
    parent_of = {t.child_frame_id: t for t in transforms}

    def to_root(frame: str) -> tuple[list[str], dict[str, np.ndarray]]:
        path, pose, current = [frame], {frame: np.eye(4)}, np.eye(4)
        while frame in parent_of and len(path) <= len(parent_of):
            link = parent_of[frame]
            current = matrix_of(link) @ current
            frame = link.header.frame_id
            path.append(frame)
            pose[frame] = current        # source-side frame -> this ancestor
        return path, pose

    source_path, source_pose = to_root(source)
    target_path, target_pose = to_root(target)
    common = next((frame for frame in source_path if frame in target_pose), None)
    if common is None:
        return None
    return np.linalg.inv(target_pose[common]) @ source_pose[common]


def transform_points(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(..., 3) points through a (4, 4) transform."""
    points = np.asarray(points, dtype=float)
    return points @ matrix[:3, :3].T + matrix[:3, 3]
