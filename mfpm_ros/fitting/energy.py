"""The MFPM energy terms as plain functions over tensors.

Every term is written as a *residual vector* ``r`` whose sum of squares is the term's energy,
so one definition serves both the Levenberg-Marquardt solver (which needs residuals) and the
gradient solvers (which take ``(r ** 2).sum()``). Leading dimensions ``...`` are free (the
solver evaluates (S, B) stacks of parameter samples at once).

Image errors are in reference pixels (see ``config.py``): ``scale = reference_height_px /
image_height`` multiplies pixel differences before they enter a term.
"""
from __future__ import annotations

import torch
from torch import Tensor


def gmof(squared_error: Tensor, sigma: float) -> Tensor:
    """Geman-McClure penalty in SMPLify's scaling: ``sigma^2 * e^2 / (sigma^2 + e^2)``.

    squared_error (...) -> (...). Equals ``e^2`` for small errors and saturates at ``sigma^2``,
    so an outlier cannot pull the fit further than about sigma [paper eq. 4].
    """
    s2 = sigma * sigma
    return s2 * squared_error / (s2 + squared_error)


def gmof_residuals(error: Tensor, weight: Tensor, sigma: float) -> Tensor:
    """Residual form of ``sum_i w_i gmof(|e_i|^2)``.

    error (..., N, 2) reference px, weight (..., N) >= 0 -> (..., N, 2) with
    ``sum r^2 = sum_i w_i sigma^2 rho(|e_i|)``: ``r_i = sqrt(w_i) sigma e_i / sqrt(sigma^2 +
    |e_i|^2)``. Smooth at e = 0 (unlike ``sqrt(rho)``), so Gauss-Newton sees the exact cost.
    """
    squared = (error * error).sum(-1, keepdim=True)                       # (...,N,1)
    factor = sigma * torch.rsqrt(sigma * sigma + squared) * weight.clamp(min=0).sqrt().unsqueeze(-1)
    return error * factor


def joint_residuals(projected_px: Tensor, target_px: Tensor, weight: Tensor, scale: float,
                    sigma: float) -> Tensor:
    """E_B, the joint term [paper eq. 3, SMPLify]: ``sum_i w_i rho(|Pi(J M)_i - B_i|)``.

    projected_px (..., N, 2) model keypoints in the image, target_px (..., N, 2) detections,
    weight (..., N) confidences (0 = ignore), scale: px -> reference px. -> (..., 2N).
    """
    error = (projected_px - target_px) * scale
    return gmof_residuals(error, weight, sigma).flatten(-2)


def head_residuals(projected_px: Tensor, target_px: Tensor, confidence: Tensor, scale: float,
                   sigma: float, head_weight: float) -> Tensor:
    """E_H, the head term [paper eq. 5]: ``sum_j gamma_j rho(|Pi(M_j) - H_j|)`` over the five
    head points (nose, eyes, ears; mesh landmarks), ``gamma_j = head_weight * confidence_j``
    (higher when the point is clearly visible). Shapes as :func:`joint_residuals`."""
    return joint_residuals(projected_px, target_px, head_weight * confidence, scale, sigma)


def orientation_energy(projected_px: Tensor, target_px: Tensor, weight: Tensor, scale: float
                       ) -> Tensor:
    """E_o, the orientation term [paper eq. 2]: ``sum_m |Pi(J M)_m - B_m|`` over the end joints
    (wrists, ankles), here weighted by the detection confidence (0 = missing).

    projected_px, target_px (..., M, 2), weight (..., M) -> (...) reference px. Not squared:
    the paper compares the plain distance sums of the two candidate orientations.
    """
    error = (projected_px - target_px) * scale
    return (torch.linalg.vector_norm(error, dim=-1) * weight).sum(-1)


def mean_pixel_error(projected_px: Tensor, target_px: Tensor, weight: Tensor) -> Tensor:
    """Confidence-weighted mean reprojection error in image px: (..., N, 2) -> (...)."""
    distance = torch.linalg.vector_norm(projected_px - target_px, dim=-1)
    total = weight.sum(-1)
    return (distance * weight).sum(-1) / total.clamp(min=1e-12)


def temporal_residuals(params: Tensor, previous: Tensor, weights: Tensor) -> Tensor:
    """Temporal smoothness for tracking: ``sum_k (w_k (x_k - x_prev_k))^2``.

    params (..., D), previous (..., D) (the last frame's fit), weights (D,) residual weights
    per parameter (0 = free) -> (..., D).
    """
    return (params - previous) * weights


def squared_norm(residuals: Tensor) -> Tensor:
    """(..., M) -> (...) energy of a residual vector."""
    return (residuals * residuals).sum(-1)
