"""Where the fitter puts the body relative to the camera: the frame convention, the upright
start and the torso depth guess. (The camera itself is :class:`mfpm_ros.geometry.Camera`.)

Frame convention used by the whole fitter
-----------------------------------------
The body model's own frame is SMPL's: y up, the body facing +z, its left on +x. The fitted
``global_orient`` and ``transl`` are expressed directly in the camera optical frame (x right,
y down, z forward), so the model's vertices are
``X_cam = R(global_orient) (X_rest - J_root) + J_root + transl``. A person standing upright and
facing the camera is therefore ``global_orient = (pi, 0, 0)`` (180 degrees about x: the model's
up +y becomes the image's up -y, and its facing +z becomes -z, towards the camera);
:data:`UPRIGHT_FACING_CAMERA` is that rotation and stage 1 starts from it.
"""
from __future__ import annotations

import numpy as np

#: Rotation taking the model frame (y up, facing +z) to the optical frame for an upright person
#: facing the camera: 180 degrees about x.
UPRIGHT_FACING_CAMERA = np.diag([1.0, -1.0, -1.0])


def depth_from_torso(torso_height_px: np.ndarray, torso_height_m: float, focal_px: float
                     ) -> np.ndarray:
    """Similar triangles (SMPLify's camera init): depth = f * H_3d / H_2d, (P,) -> (P,) m.

    The torso height (mid-shoulders to mid-hips) is used rather than its width: it changes
    little with the body's turn about its vertical axis, which the width measures instead.
    """
    h = np.maximum(np.asarray(torso_height_px, dtype=np.float64), 1e-6)
    return focal_px * float(torso_height_m) / h
