"""Ground truth for the fitter tests: bodies of the default model posed with smplx itself.

The keypoints a test feeds the fitter are computed by smplx's full SMPL forward
(``BodyModel.smplx_layer``, every vertex skinned) and the model's keypoint regressor, not by
the fitter's own fast forward, so a test compares the optimiser against an independent forward.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from mfpm_ros.model.body_model import SMPL_JOINT_NAMES, load_body_model
from mfpm_ros.fitting import Camera
from mfpm_ros.fitting.priors import neutral_pose_rad
from mfpm_ros.geometry.rotations import about_axis, matrix_to_axis_angle
from mfpm_ros.model.keypoints import LAYOUTS, keypoint_regressor

CAMERA = Camera.from_image(1280, 720, 900.0)
BODY25 = LAYOUTS["body25"]
HEAD = ("nose", "left_eye", "right_eye", "left_ear", "right_ear")
#: BODY_25 body joints: everything but the five head points
BODY_JOINTS = [i for i, n in enumerate(BODY25) if n not in HEAD]

# A front-view pose whose limbs move mostly in the image plane (abduction, knees and elbows
# bending the only way they can), so the truth is what the data determine.
FRONT_POSE = {"left_shoulder": (0, 0, -45), "right_shoulder": (0, 0, 55),
              "left_elbow": (0, -20, 0), "right_elbow": (0, 10, 0), "left_hip": (0, 0, 12),
              "right_hip": (0, 0, -6), "left_knee": (10, 0, 0), "right_knee": (5, 0, 0),
              "spine2": (0, 0, 5)}
FRONT_BETAS = np.array([0.3, -0.3, 0.2, 0, 0, 0, 0, 0, 0, 0], dtype=np.float64)

# Mid-stride walking: one thigh forward, knees bent, elbows bent forward; seen from the side
# the bending directions tell front from back.
WALK_POSE = {"left_hip": (-35, 0, 3), "right_hip": (15, 0, -3), "left_knee": (45, 0, 0),
             "right_knee": (25, 0, 0), "left_ankle": (10, 0, 0),
             "left_shoulder": (0, 25, -70), "right_shoulder": (0, 30, 70),
             "left_elbow": (0, -60, 0), "right_elbow": (0, 70, 0), "spine1": (8, 0, 0)}

_MODEL = None
_LAYER = None


def model64():
    global _MODEL, _LAYER
    if _MODEL is None:
        _MODEL = load_body_model(dtype=torch.float64)
        _LAYER = _MODEL.smplx_layer()
    return _MODEL, _LAYER


def body_pose(joints: dict) -> np.ndarray:
    """(69,) body_pose: the fitter's neutral pose with the given joints replaced (degrees,
    axis-angle components of the left/central joint as written)."""
    pose = neutral_pose_rad().copy()
    for name, value in joints.items():
        j = SMPL_JOINT_NAMES.index(name)
        pose[3 * (j - 1):3 * j] = np.radians(value)
    return pose


def person_params(pose: dict, *, betas=None, yaw_deg=0.0, distance=3.0, x=0.0, y=0.2,
                  pitch_deg=0.0) -> np.ndarray:
    """(85,) parameters of an upright body ``distance`` m in front of the camera, turned by
    ``yaw_deg`` about its vertical axis (0 = facing the camera, +90 = facing image-right)."""
    betas = np.zeros(10) if betas is None else np.asarray(betas, dtype=np.float64)
    rotation = about_axis("x", math.pi) @ about_axis("y", math.radians(yaw_deg)) \
        @ about_axis("x", math.radians(pitch_deg))
    return np.concatenate([betas, matrix_to_axis_angle(rotation), body_pose(pose), [x, y, distance]])


def keypoints_3d(params: np.ndarray, layout: str = "body25") -> np.ndarray:
    """(85,) -> (K,3) keypoints of ``layout`` in the camera frame, by smplx's full forward."""
    model, layer = model64()
    p = torch.as_tensor(np.asarray(params, dtype=np.float64)).view(1, 85)
    with torch.no_grad():
        out = layer(betas=p[:, :10], global_orient=p[:, 10:13], body_pose=p[:, 13:82],
                    transl=p[:, 82:85])
    verts = out.vertices[0]
    landmarks = torch.stack([(verts[torch.as_tensor(ids)] * torch.as_tensor(w).unsqueeze(1)).sum(0)
                             for ids, w in model.landmarks.values()])
    points = torch.cat([out.joints[0, :24], landmarks])
    return (keypoint_regressor(model, layout) @ points).numpy()


def detections(params: np.ndarray, layout: str = "body25", camera: Camera = CAMERA,
               noise_px: float = 0.0, seed: int = 0) -> np.ndarray:
    """(K,3) x, y, confidence 1 of the projected keypoints (optionally with Gaussian noise)."""
    uv = camera.project(keypoints_3d(params, layout))
    if noise_px:
        uv = uv + np.random.default_rng(seed).normal(0.0, noise_px, uv.shape)
    return np.concatenate([uv, np.ones((len(uv), 1))], axis=1)


def facing_yaw_deg(joints3d: np.ndarray) -> float:
    """Yaw of the torso's forward vector about the camera's vertical axis (0 = towards the
    camera, +90 = image-right), from BODY_25 joints."""
    from mfpm_ros.bench.metrics import facing_direction
    f = facing_direction(joints3d)
    return math.degrees(math.atan2(f[0], -f[2]))


def head_yaw_deg(joints3d: np.ndarray) -> float:
    """Yaw of the head's forward vector (from nose, eyes, ears) about the camera's vertical."""
    from mfpm_ros.bench.metrics import head_direction
    f = head_direction(joints3d)
    return math.degrees(math.atan2(f[0], -f[2]))


def angle_diff_deg(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def assert_all_finite(result) -> None:
    """Every output field of a FitResult is finite (never a NaN in a published message)."""
    for name in ("betas", "global_orient", "body_pose", "transl", "joints3d", "joint_rotations"):
        value = np.asarray(getattr(result, name), dtype=np.float64)
        assert np.isfinite(value).all(), f"{name} not finite: {value}"
    assert result.betas.shape == (10,) and result.body_pose.shape == (69,)
    assert result.joints3d.shape == (25, 3) and result.joint_rotations.shape == (25, 3, 3)
    for table in ("energy", "timing_ms", "iterations"):
        for key, value in getattr(result, table).items():
            assert math.isfinite(value), f"{table}[{key}] = {value}"
    if result.vertices is not None:
        assert np.isfinite(result.vertices).all()
    assert result.fitted == (result.reason == "")
