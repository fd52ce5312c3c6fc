"""Rotations the lifter predicts and trains through (torch, batched, differentiable).

The network outputs every rotation in the continuous 6D form of Zhou et al. (CVPR 2019, "On the
Continuity of Rotation Representations in Neural Networks"): the first two columns of the
matrix, made orthonormal by Gram-Schmidt. Axis-angle and quaternions are discontinuous
somewhere on the rotation group, which a regressor cannot learn across; a person upright and
facing the camera is exactly such a place for axis-angle (180 degrees about x).
"""
from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["sixd_to_matrix", "matrix_to_sixd", "matrix_to_axis_angle", "mirror_matrices"]


def sixd_to_matrix(sixd: Tensor) -> Tensor:
    """(..., 6) = two 3-vectors a1, a2 -> (..., 3, 3) rotation with columns b1, b2, b1 x b2."""
    a1, a2 = sixd[..., :3], sixd[..., 3:]
    b1 = torch.nn.functional.normalize(a1, dim=-1, eps=1e-8)
    b2 = torch.nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1, eps=1e-8)
    return torch.stack([b1, b2, torch.linalg.cross(b1, b2)], dim=-1)


def matrix_to_sixd(matrix: Tensor) -> Tensor:
    """(..., 3, 3) -> (..., 6): the first two columns (inverse of :func:`sixd_to_matrix`)."""
    return torch.cat([matrix[..., :, 0], matrix[..., :, 1]], dim=-1)


def matrix_to_axis_angle(matrix: Tensor) -> Tensor:
    """(..., 3, 3) rotation -> (..., 3) axis-angle, angle in [0, pi], differentiable.

    Through a unit quaternion by Shepperd's method (of the four candidate formulas, the one
    whose pivot is largest: well conditioned everywhere, also at 180 degrees), then
    ``2 atan2(|v|, w) v / |v|``, whose small-angle limit ``2 v / w`` is used below 1e-6.
    """
    m = matrix
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    trace = m00 + m11 + m22
    d21, d02, d10 = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    s01, s02, s12 = m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1]
    pivots = torch.stack([trace, m00, m11, m22], dim=-1)
    s = 2.0 * torch.sqrt((1.0 + torch.stack([trace, 2 * m00 - trace, 2 * m11 - trace,
                                             2 * m22 - trace], dim=-1)).clamp(min=1e-12))
    s0, s1, s2, s3 = s.unbind(-1)
    candidates = torch.stack([
        torch.stack([0.25 * s0, d21 / s0, d02 / s0, d10 / s0], -1),
        torch.stack([d21 / s1, 0.25 * s1, s01 / s1, s02 / s1], -1),
        torch.stack([d02 / s2, s01 / s2, 0.25 * s2, s12 / s2], -1),
        torch.stack([d10 / s3, s02 / s3, s12 / s3, 0.25 * s3], -1)], dim=-2)   # (...,4,4)
    choice = pivots.argmax(-1, keepdim=True)
    quat = torch.gather(candidates, -2, choice[..., None].expand(*choice.shape, 4)).squeeze(-2)
    quat = torch.where(quat[..., :1] < 0, -quat, quat)                # w >= 0: angle <= pi
    w, v = quat[..., :1], quat[..., 1:]
    norm = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    small = norm < 1e-6
    safe = torch.where(small, torch.ones_like(norm), norm)
    factor = torch.where(small, 2.0 / w.clamp(min=1e-6), 2.0 * torch.atan2(norm, w) / safe)
    return v * factor


def mirror_matrices(rotations: Tensor) -> Tensor:
    """Rotations (..., 3, 3) reflected through the x = 0 plane: ``M R M``, M = diag(-1, 1, 1)."""
    sign = rotations.new_tensor([-1.0, 1.0, 1.0])
    return rotations * sign[:, None] * sign[None, :]
