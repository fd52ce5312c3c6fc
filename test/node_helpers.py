"""Helpers for the node's topic-level tests (test_node.py, test_node_abuse.py): keypoint messages
from a synthetic sequence, reading the node's outputs, and starting several nodes at once through
mfpm_ros.testing (the harness users get). Real rclpy and DDS throughout."""
from __future__ import annotations

import contextlib
from functools import lru_cache

import numpy as np

from mfpm_ros.testing import NodeHandle, stamp_ns, started_nodes as start_nodes  # noqa: F401

# The synthetic camera (mfpm_ros.bench.synth.SceneConfig): 1280x720, f = 900 px, principal point at
# the centre, so the node's own parameters describe it exactly (no CameraInfo needed).
CAMERA_PARAMETERS = {"focal_length_px": 900.0, "image_width": 1280, "image_height": 720}


def probe_message(input_type: str):
    """One fittable frame (pose_array: stamped 1 ns, long before any test's stamps)."""
    keypoints = sequence().frames[0].keypoints
    if input_type == "pose_array":
        return pose_array_message(keypoints, 1, "probe")
    return float32_message(keypoints)


@contextlib.contextmanager
def started_nodes(endpoint, specs: dict):
    """mfpm_node processes started together (their model loads overlap), each with the synthetic
    camera, all outputs collected here and a probe frame sent through before the test starts.
    specs: key -> (namespace, input_type, parameters, extra --ros-args)."""
    kwargs, probes = {}, {}
    for key, (namespace, input_type, parameters, ros_args) in specs.items():
        kwargs[key] = dict(parameters={**CAMERA_PARAMETERS, **parameters}, namespace=namespace,
                           ros_args=ros_args, input_type=input_type, collect_outputs=True)
        probes[key] = probe_message(input_type)
    with start_nodes(endpoint, kwargs, probes) as started:
        yield started


# ----------------------------------------------------------------------------------------------
# Inputs

@lru_cache(maxsize=None)
def sequence(people: int = 1, seconds: float = 2.0, rate_hz: float = 30.0, layout: str = "body25",
             name: str = "Chatting", view_deg: float = 20.0, start_ns: int = 1_000_000_000_000):
    """A synthetic sequence from the real (shipped open) model with exact keypoints: the fitter
    is told the true camera, so its 3D joints can be compared with the generating truth."""
    from mfpm_ros.bench.synth import CorruptionConfig, SynthConfig, make_sequence

    config = SynthConfig(corruption=CorruptionConfig(enabled=False))
    return make_sequence(name, people=people, seconds=seconds, rate_hz=rate_hz, layout=layout,
                         seed=3, setting="same-model", view_deg=view_deg, start_ns=start_ns,
                         config=config)


def float32_message(keypoints: np.ndarray, labels=("person", "keypoint", "channel")):
    """std_msgs/Float32MultiArray from (P, K, 3) keypoints (msg_adapters.encoders), with the
    dims relabelled when a test wants wrong labels."""
    from msg_adapters.encoders import keypoint_message

    msg = keypoint_message("float32_multiarray", keypoints, 0)
    for dim, label in zip(msg.layout.dim, labels):
        dim.label = label
    return msg


def pose_array_message(keypoints: np.ndarray, stamp: int, frame_id: str):
    """geometry_msgs/PoseArray: P*K poses person-major, position = (x px, y px, confidence)."""
    from msg_adapters.encoders import keypoint_message

    return keypoint_message("pose_array", keypoints, stamp, frame_id=frame_id)


def malformed_float32_messages() -> dict[str, object]:
    """One Float32MultiArray per way a detector's message can be broken."""
    from std_msgs.msg import Float32MultiArray, MultiArrayDimension

    good = sequence().frames[0].keypoints
    two_dims = float32_message(good)
    two_dims.layout.dim = two_dims.layout.dim[:2]
    wrong_k = float32_message(np.zeros((1, 20, 3)) + 100.0)       # 20 keypoints: no layout
    short = float32_message(good)
    short.data = short.data[:-7]                                   # fewer values than layout.dim
    transposed = float32_message(np.transpose(good, (1, 0, 2)), labels=("keypoint", "person", "channel"))
    zero_dims = Float32MultiArray()
    zero_dims.layout.dim = [MultiArrayDimension(label="", size=0, stride=0) for _ in range(2)]
    return {
        "wrong layout.dim (2 dims)": two_dims,
        "empty": Float32MultiArray(),
        "wrong K (20)": wrong_k,
        "data shorter than layout": short,
        "transposed labels": transposed,
        "4 channels": float32_message(np.ones((1, 25, 4))),
        "zero dims": zero_dims,
    }


def nan_float32_message():
    """Readable but all NaN: the adapter sanitises NaN to missing points, so this is a frame
    with nobody fittable (it is not rejected; the fit reports the person not fitted)."""
    return float32_message(np.full((1, 25, 3), np.nan))


# ----------------------------------------------------------------------------------------------
# Outputs

def joints_array(msg) -> np.ndarray:
    """PoseArray (or its CDR bytes, as the pipeline returns it) -> (P, 25, 3) metres."""
    if isinstance(msg, bytes):
        from geometry_msgs.msg import PoseArray
        from rclpy.serialization import deserialize_message
        msg = deserialize_message(msg, PoseArray)
    points = np.array([[p.position.x, p.position.y, p.position.z] for p in msg.poses])
    return points.reshape(-1, 25, 3)


MARKER_ADD = 0    # visualization_msgs/Marker.ADD; DELETE markers of people gone are not counted


def marker_namespaces(msg) -> set[str]:
    return {m.ns for m in msg.markers if m.action == MARKER_ADD}


def marker_ids(msg, ns: str = "joints") -> list[int]:
    return sorted(m.id for m in msg.markers if m.ns == ns and m.action == MARKER_ADD)


def all_finite(msg) -> bool:
    """No NaN/inf anywhere in a PoseArray, MarkerArray or Float32MultiArray."""
    if hasattr(msg, "poses"):
        values = [v for p in msg.poses for v in (p.position.x, p.position.y, p.position.z,
                                                  p.orientation.x, p.orientation.y,
                                                  p.orientation.z, p.orientation.w)]
    elif hasattr(msg, "markers"):
        values = [v for m in msg.markers for p in m.points for v in (p.x, p.y, p.z)]
    else:
        values = list(msg.data)
    return bool(np.isfinite(np.asarray(values, dtype=np.float64)).all())


def process_rss_mb(pid: int) -> float:
    import psutil

    return psutil.Process(pid).memory_info().rss / 2**20
