"""The one pinhole camera of the package: intrinsics, image size, projection, CameraInfo.

Frame: the camera optical frame (x right, y down, z forward, metres); pixels with the origin at
the top-left corner of the image, x to the right, y down.

Points at or behind the camera
------------------------------
One rule for every caller: a point is *in front* of the camera when its depth is greater than
:data:`MIN_DEPTH_M` (1 cm), see :meth:`Camera.in_front`. :meth:`Camera.project` divides by
``max(z, MIN_DEPTH_M)``, so it returns finite pixels for every finite point, including points at
or behind the camera; those pixels mean nothing, and a caller that asks "what does the camera
see" masks them with :meth:`Camera.in_front` (the synthetic detector reports them missing).
Why clamp rather than return NaN: the optimiser differentiates the projection, and an iterate
that steps through the camera plane must give a large but finite error with a finite Jacobian,
so the step is rejected instead of poisoning the solve with NaN. A 1 cm floor is far nearer
than any person a camera can fit (the whole body must be in view), so no real fit reaches it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

#: Nearest depth (m) counted as in front of the camera; :meth:`Camera.project` divides by at
#: least this (see the module docstring).
MIN_DEPTH_M = 1e-2


class CameraInfoError(ValueError):
    """A sensor_msgs/CameraInfo that gives no usable pinhole camera; the text starts with the
    field (``"CameraInfo.k: ..."``), the form msg_adapters' AdapterError parses."""


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics (px) and image size (px). Immutable: use ``dataclasses.replace``."""
    fx: float
    fy: float
    cx: float
    cy: float
    width: float
    height: float

    @classmethod
    def from_image(cls, width: float, height: float, focal_length_px: float | None = None
                   ) -> "Camera":
        """Principal point at the image centre, fx = fy = ``focal_length_px``; None: the image
        diagonal (about a 55 degree diagonal field of view, the default CLIFF (ECCV 2022) uses
        when the intrinsics are unknown)."""
        width, height = float(width), float(height)
        if focal_length_px is None:
            focal_length_px = math.hypot(width, height)
        return cls(fx=float(focal_length_px), fy=float(focal_length_px), cx=width / 2.0,
                   cy=height / 2.0, width=width, height=height)

    @classmethod
    def from_camera_info(cls, msg) -> "Camera":
        """A sensor_msgs/CameraInfo (an rclpy message or a decoded MCAP one: read by field
        name) -> Camera. Reads K (row-major 3x3) and the image size; a rectified camera's P
        would differ only by the rectification, which keypoint detectors running on raw images
        do not apply. Raises :class:`CameraInfoError` naming the field."""
        try:
            k = [float(value) for value in msg.k]
            width, height = int(msg.width), int(msg.height)
        except (AttributeError, TypeError, ValueError) as error:
            raise CameraInfoError(f"CameraInfo: unreadable k/width/height ({error})") from None
        if len(k) != 9:
            raise CameraInfoError(f"CameraInfo.k: expected 9 values, got {len(k)}")
        fx, fy, cx, cy = k[0], k[4], k[2], k[5]
        if not all(math.isfinite(v) for v in (fx, fy, cx, cy)) or fx <= 0 or fy <= 0:
            raise CameraInfoError("CameraInfo.k: focal lengths must be finite and positive "
                                  f"(fx={fx}, fy={fy})")
        if width <= 0 or height <= 0:
            raise CameraInfoError(f"CameraInfo.width/height: must be positive (got {width}x{height})")
        return cls(fx=fx, fy=fy, cx=cx, cy=cy, width=width, height=height)

    @property
    def K(self) -> np.ndarray:
        """(3,3) intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def focal(self) -> float:
        """Mean of fx and fy (px)."""
        return 0.5 * (float(self.fx) + float(self.fy))

    def is_valid(self) -> bool:
        """Finite values, positive focal lengths and image size."""
        values = (self.fx, self.fy, self.cx, self.cy, self.width, self.height)
        return all(math.isfinite(float(v)) for v in values) and self.fx > 0 and self.fy > 0 \
            and self.width > 0 and self.height > 0

    def project(self, points):
        """(..., 3) camera-frame points (m) -> (..., 2) pixels; a torch tensor gives a tensor
        (differentiable, same dtype and device), anything else a float64 numpy array. Depth is
        clamped at MIN_DEPTH_M (module docstring)."""
        if isinstance(points, torch.Tensor):
            z = points[..., 2:3].clamp(min=MIN_DEPTH_M)
            scale = points.new_tensor([self.fx, self.fy])
            centre = points.new_tensor([self.cx, self.cy])
            return points[..., :2] / z * scale + centre
        points = np.asarray(points, dtype=np.float64)
        z = np.maximum(points[..., 2:3], MIN_DEPTH_M)
        return points[..., :2] / z * np.array([self.fx, self.fy]) + np.array([self.cx, self.cy])

    def project_derivative(self, points: torch.Tensor, d_points: torch.Tensor) -> torch.Tensor:
        """The derivative of :meth:`project` (torch): points (..., 3) and their derivatives
        d_points (..., 3, n) by n parameters -> (..., 2, n), ``d(f x / z) = f (dx - (x / z) dz)
        / z``; depth below MIN_DEPTH_M is clamped as in :meth:`project`, so it contributes no
        change there."""
        z = points[..., 2:3]
        inverse = 1.0 / z.clamp(min=MIN_DEPTH_M)                           # (...,1)
        ratio = points[..., :2] * inverse * (z >= MIN_DEPTH_M)              # (...,2): x/z, y/z
        focal = points.new_tensor([self.fx, self.fy]).view(2, 1)
        return (focal * inverse.unsqueeze(-1)) * (d_points[..., :2, :]
                                                  - ratio.unsqueeze(-1) * d_points[..., 2:3, :])

    def in_front(self, points) -> np.ndarray:
        """(..., 3) points -> (...) bool: depth above MIN_DEPTH_M (module docstring)."""
        return np.asarray(points, dtype=np.float64)[..., 2] > MIN_DEPTH_M

    def inside(self, xy) -> np.ndarray:
        """(..., 2) pixels -> (...) bool, inside [0, width) x [0, height)."""
        xy = np.asarray(xy)
        return (xy[..., 0] >= 0) & (xy[..., 0] < self.width) & (xy[..., 1] >= 0) \
            & (xy[..., 1] < self.height)
