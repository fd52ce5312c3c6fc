"""numpy rotations for initialisation, synthetic data and output, all through
``scipy.spatial.transform.Rotation`` (float64). Leading dimensions ``...`` are free.

The optimiser's own Rodrigues, on the hot path and differentiated, is the torch one in the fast
forward (``mfpm_ros.model.forward.axis_angle_to_matrix``).

Axis-angle vectors come back with the angle in [0, pi] (scipy's canonical quaternion, w >= 0).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def _rotations(matrices: np.ndarray) -> tuple[Rotation, tuple[int, ...]]:
    m = np.asarray(matrices, dtype=np.float64)
    return Rotation.from_matrix(m.reshape(-1, 3, 3)), m.shape[:-2]


def axis_angle_to_matrix(axis_angle: np.ndarray) -> np.ndarray:
    """(..., 3) axis-angle (rad) -> (..., 3, 3)."""
    aa = np.asarray(axis_angle, dtype=np.float64)
    return Rotation.from_rotvec(aa.reshape(-1, 3)).as_matrix().reshape(aa.shape[:-1] + (3, 3))


def matrix_to_axis_angle(matrices: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 3) axis-angle, angle in [0, pi] (exact near pi: flips are
    180-degree turns)."""
    rotations, lead = _rotations(matrices)
    return rotations.as_rotvec().reshape(lead + (3,))


def euler_to_matrix(angles_deg: np.ndarray, order: str = "XYZ") -> np.ndarray:
    """(..., 3) intrinsic Euler angles in degrees -> (..., 3, 3); the default 'XYZ' is
    ``Rx(a) @ Ry(b) @ Rz(c)``."""
    e = np.asarray(angles_deg, dtype=np.float64)
    return Rotation.from_euler(order, e.reshape(-1, 3), degrees=True).as_matrix().reshape(
        e.shape[:-1] + (3, 3))


def about_axis(axis: str, angle_rad) -> np.ndarray:
    """Rotation about one coordinate axis ('x', 'y' or 'z'): angle (...) rad -> (..., 3, 3)."""
    a = np.asarray(angle_rad, dtype=np.float64)
    return Rotation.from_euler(axis, a.reshape(-1, 1)).as_matrix().reshape(a.shape + (3, 3))

