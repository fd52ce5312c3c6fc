"""Pinhole camera in the optical frame (x right, y down, z forward), and the torso depth guess.

Frame convention used by the whole fitter
-----------------------------------------
The body model's own frame is SMPL's: y up, the body facing +z, its left on +x. The fitted
``global_orient`` and ``transl`` are expressed directly in the camera optical frame, so the
model's vertices are ``X_cam = R(global_orient) (X_rest - J_root) + J_root + transl``. A person
standing upright and facing the camera is therefore ``global_orient = (pi, 0, 0)`` (180 degrees
about x: the model's up +y becomes the image's up -y, and its facing +z becomes -z, towards the
camera); :data:`UPRIGHT_FACING_CAMERA` is that rotation and stage 1 starts from it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

#: Rotation taking the model frame (y up, facing +z) to the optical frame for an upright person
#: facing the camera: 180 degrees about x.
UPRIGHT_FACING_CAMERA = np.diag([1.0, -1.0, -1.0])

#: Nearest depth (m) the projection divides by; points closer (or behind the camera) are
#: clamped there so an optimiser step through the camera plane gives large but finite errors.
MIN_DEPTH_M = 1e-2


@dataclass
class Camera:
    """Pinhole intrinsics in pixels; image size in pixels."""
    fx: float
    fy: float
    cx: float
    cy: float
    width: float
    height: float

    @classmethod
    def from_image(cls, width: float, height: float, focal_length_px: float | None = None
                   ) -> "Camera":
        """Principal point at the image centre. ``focal_length_px`` None: the image diagonal
        (about a 55 degree diagonal field of view, the default CLIFF (ECCV 2022) uses when the
        intrinsics are unknown)."""
        width, height = float(width), float(height)
        if focal_length_px is None:
            focal_length_px = math.hypot(width, height)
        return cls(fx=float(focal_length_px), fy=float(focal_length_px), cx=width / 2.0,
                   cy=height / 2.0, width=width, height=height)

    def is_valid(self) -> bool:
        values = (self.fx, self.fy, self.cx, self.cy, self.width, self.height)
        return all(math.isfinite(float(v)) for v in values) and self.fx > 0 and self.fy > 0 \
            and self.width > 0 and self.height > 0

    @property
    def focal(self) -> float:
        return 0.5 * (float(self.fx) + float(self.fy))

    def project(self, points: torch.Tensor) -> torch.Tensor:
        """(..., N, 3) camera-frame points (m) -> (..., N, 2) pixels."""
        z = points[..., 2:3].clamp(min=MIN_DEPTH_M)
        xy = points[..., :2] / z
        scale = points.new_tensor([self.fx, self.fy])
        centre = points.new_tensor([self.cx, self.cy])
        return xy * scale + centre

    def project_np(self, points: np.ndarray) -> np.ndarray:
        """numpy version of :meth:`project`."""
        points = np.asarray(points, dtype=np.float64)
        z = np.maximum(points[..., 2:3], MIN_DEPTH_M)
        return points[..., :2] / z * np.array([self.fx, self.fy]) + np.array([self.cx, self.cy])

    def inside(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) pixels -> (...) bool, inside [0, width) x [0, height)."""
        return (xy[..., 0] >= 0) & (xy[..., 0] < self.width) & (xy[..., 1] >= 0) \
            & (xy[..., 1] < self.height)


def depth_from_torso(torso_height_px: np.ndarray, torso_height_m: float, focal_px: float
                     ) -> np.ndarray:
    """Similar triangles (SMPLify's camera init): depth = f * H_3d / H_2d, (P,) -> (P,) m.

    The torso height (mid-shoulders to mid-hips) is used rather than its width: it changes
    little with the body's turn about its vertical axis, which the width measures instead.
    """
    h = np.maximum(np.asarray(torso_height_px, dtype=np.float64), 1e-6)
    return focal_px * float(torso_height_m) / h
