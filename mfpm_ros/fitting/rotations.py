"""Small rotation helpers (numpy, float64) for initialisation and output; the optimiser's own
Rodrigues lives in the fast forward (``mfpm_ros.model.forward.axis_angle_to_matrix``)."""
from __future__ import annotations

import numpy as np


def aa_to_matrix(aa: np.ndarray) -> np.ndarray:
    """(...,3) axis-angle -> (...,3,3)."""
    aa = np.asarray(aa, dtype=np.float64)
    theta = np.linalg.norm(aa, axis=-1, keepdims=True)[..., None]        # (...,1,1)
    k = np.zeros(aa.shape[:-1] + (3, 3))
    x, y, z = aa[..., 0], aa[..., 1], aa[..., 2]
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -z, y, -x
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = z, -y, x
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0, np.sin(safe) / safe)
    b = np.where(small, 0.5, (1.0 - np.cos(safe)) / (safe * safe))
    return np.eye(3) + a * k + b * (k @ k)


def matrix_to_aa(r: np.ndarray) -> np.ndarray:
    """(...,3,3) rotation -> (...,3) axis-angle with angle in [0, pi]; exact near pi (flips
    are 180-degree turns) through a quaternion (Shepperd's method)."""
    r = np.asarray(r, dtype=np.float64)
    m = r.reshape(-1, 3, 3)
    q = np.empty((m.shape[0], 4))                                           # w, x, y, z
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    diag = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    pick = np.argmax(diag, axis=1)
    for i in range(m.shape[0]):
        a = m[i]
        if pick[i] == 0:
            s = np.sqrt(max(tr[i] + 1.0, 1e-12)) * 2
            q[i] = (0.25 * s, (a[2, 1] - a[1, 2]) / s, (a[0, 2] - a[2, 0]) / s,
                    (a[1, 0] - a[0, 1]) / s)
        elif pick[i] == 1:
            s = np.sqrt(max(1.0 + a[0, 0] - a[1, 1] - a[2, 2], 1e-12)) * 2
            q[i] = ((a[2, 1] - a[1, 2]) / s, 0.25 * s, (a[0, 1] + a[1, 0]) / s,
                    (a[0, 2] + a[2, 0]) / s)
        elif pick[i] == 2:
            s = np.sqrt(max(1.0 + a[1, 1] - a[0, 0] - a[2, 2], 1e-12)) * 2
            q[i] = ((a[0, 2] - a[2, 0]) / s, (a[0, 1] + a[1, 0]) / s, 0.25 * s,
                    (a[1, 2] + a[2, 1]) / s)
        else:
            s = np.sqrt(max(1.0 + a[2, 2] - a[0, 0] - a[1, 1], 1e-12)) * 2
            q[i] = ((a[1, 0] - a[0, 1]) / s, (a[0, 2] + a[2, 0]) / s, (a[1, 2] + a[2, 1]) / s,
                    0.25 * s)
    q[q[:, 0] < 0] *= -1.0                                                  # w >= 0: angle <= pi
    v = q[:, 1:]
    vn = np.linalg.norm(v, axis=1)
    angle = 2.0 * np.arctan2(vn, q[:, 0])
    scale = np.where(vn > 1e-12, angle / np.maximum(vn, 1e-12), 2.0)
    return (v * scale[:, None]).reshape(r.shape[:-2] + (3,))


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.float64)


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)
