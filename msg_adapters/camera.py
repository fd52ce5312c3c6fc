"""sensor_msgs/CameraInfo -> pinhole intrinsics, by field name (rclpy or decoded MCAP messages)."""
from __future__ import annotations

import math
from dataclasses import dataclass

from msg_adapters.inputs import AdapterError


@dataclass(frozen=True)
class Intrinsics:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int


def intrinsics_from_camera_info(msg) -> Intrinsics:
    """Reads K (row-major 3x3) and the image size; a rectified camera's P would differ only by
    the rectification, which keypoint detectors running on raw images do not apply."""
    try:
        k = [float(value) for value in msg.k]
        width, height = int(msg.width), int(msg.height)
    except (AttributeError, TypeError, ValueError) as error:
        raise AdapterError(f"CameraInfo: unreadable k/width/height ({error})") from None
    if len(k) != 9:
        raise AdapterError(f"CameraInfo.k: expected 9 values, got {len(k)}")
    fx, fy, cx, cy = k[0], k[4], k[2], k[5]
    if not all(math.isfinite(v) for v in (fx, fy, cx, cy)) or fx <= 0 or fy <= 0:
        raise AdapterError(f"CameraInfo.k: focal lengths must be finite and positive (fx={fx}, fy={fy})")
    if width <= 0 or height <= 0:
        raise AdapterError(f"CameraInfo.width/height: must be positive (got {width}x{height})")
    return Intrinsics(fx, fy, cx, cy, width, height)
