"""The MFPM energy terms as plain functions over tensors.

Every term is written as a *residual vector* ``r`` whose sum of squares is the term's energy,
so one definition serves both the Levenberg-Marquardt solver (which needs residuals) and the
gradient solvers (which take ``(r ** 2).sum()``). Leading dimensions ``...`` are free (the
solver evaluates (S, B) stacks of parameter samples at once).

Image errors are in reference pixels (see ``config.py``): ``scale = reference_height_px /
image_height`` multiplies pixel differences before they enter a term.

Derivatives: a term given the derivative of its input (e.g. ``d_projected_px (..., N, 2, n)``,
the input's change per unit change of each of n parameters) also returns its Jacobian
(..., m, n), written beside the residual so the two cannot drift apart (the solver's exact
Jacobians; ``test/test_jacobians.py`` checks them against finite differences).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from .solver import normal_products


def gmof_residuals(error: Tensor, weight: Tensor, sigma: float, d_error: Tensor | None = None):
    """Geman-McClure penalty in SMPLify's scaling, as residuals: ``sum_i w_i sigma^2 rho(|e_i|)``
    with ``rho(e) = e^2 / (sigma^2 + e^2)`` [paper eq. 4]: equal to ``w e^2`` for small errors,
    saturating at ``w sigma^2``, so an outlier cannot pull the fit further than about sigma.

    error (..., N, 2) reference px, weight (..., N) >= 0 -> (..., N, 2): ``r_i = a_i e_i`` with
    ``a_i = sqrt(w_i) sigma / sqrt(q_i)``, ``q_i = sigma^2 + |e_i|^2``. Smooth at e = 0 (unlike
    ``sqrt(rho)``), so Gauss-Newton sees the exact cost. With ``d_error`` (..., N, 2, n) also
    the Jacobian (..., N, 2, n): ``dr = a (de - e (e . de) / q)``.
    """
    squared = sigma * sigma + (error * error).sum(-1, keepdim=True)       # (...,N,1): q
    factor = sigma * torch.rsqrt(squared) * weight.clamp(min=0).sqrt().unsqueeze(-1)
    residuals = error * factor
    if d_error is None:
        return residuals
    along = (error.unsqueeze(-1) * d_error).sum(-2, keepdim=True)        # (...,N,1,n)
    jacobian = factor.unsqueeze(-1) * (d_error - error.unsqueeze(-1) * along / squared.unsqueeze(-1))
    return residuals, jacobian


def keypoint_residuals(projected_px: Tensor, target_px: Tensor, confidence: Tensor, scale: float,
                       sigma: float, d_projected_px: Tensor | None = None):
    """The data terms per keypoint [paper eq. 3-5]: ``E_B = sum_i c_i rho(|Pi(J M)_i - B_i|)``
    over the body keypoints and ``E_H = sum_j gamma_j rho(|Pi(M_j) - H_j|)`` over the head
    points with ``gamma_j = head_weight c_j``, i.e. sqrt(head_weight) times these residuals.

    projected_px (..., N, 2) model keypoints in the image, target_px (..., N, 2) detections,
    confidence (..., N) (0 = ignore), scale: px -> reference px -> (..., N, 2); with
    ``d_projected_px`` (..., N, 2, n) also the Jacobian (..., N, 2, n).
    """
    error = (projected_px - target_px) * scale
    if d_projected_px is None:
        return gmof_residuals(error, confidence, sigma)
    return gmof_residuals(error, confidence, sigma, scale * d_projected_px)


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
    per parameter (0 = free) -> (..., D); its Jacobian is ``diag(weights)``.
    """
    return (params - previous) * weights


def squared_norm(residuals: Tensor) -> Tensor:
    """(..., M) -> (...) energy of a residual vector."""
    return (residuals * residuals).sum(-1)


@dataclass(frozen=True)
class ZeroJacobian:
    """A block's Jacobian that is identically zero here, (..., m, columns) not materialised
    (the interpenetration pairs when nothing overlaps: about half the rows of a fit's residual
    vector, which would be half the work of its normal matrix)."""
    columns: int


class Energy:
    """A sum of squares kept as named residual blocks (..., m), one per term, with their
    Jacobians (..., m, n) when they were asked for: ``+`` adds terms, :meth:`residuals` is the
    vector the least-squares solver minimises (:meth:`jacobian` its Jacobian,
    :meth:`normal_equations` what the solver takes of the two), :meth:`terms` the energy of each
    term and :meth:`total` their sum (the one place a total is computed)."""

    #: the order of the blocks in the residual vector, whatever order the terms were added in
    ORDER = ("joints", "torso", "head", "depth", "pose_prior", "range", "angle_prior",
             "shape_prior", "interpenetration", "temporal", "lifter_pull")

    def __init__(self, blocks: dict[str, Tensor] | None = None,
                 jacobians: dict[str, Tensor | ZeroJacobian] | None = None) -> None:
        self.blocks = dict(blocks or {})
        self.jacobians = dict(jacobians or {})

    @classmethod
    def term(cls, name: str, residuals, jacobian: Tensor | ZeroJacobian | None = None
             ) -> "Energy":
        """One term from its residuals, or from a (residuals, jacobian) pair."""
        if name not in cls.ORDER:    # it would silently drop out of the residual vector
            raise ValueError(f"unknown energy term {name!r}: add it to Energy.ORDER")
        if isinstance(residuals, tuple):
            residuals, jacobian = residuals
        return cls({name: residuals}, None if jacobian is None else {name: jacobian})

    def __add__(self, other: "Energy") -> "Energy":
        twice = self.blocks.keys() & other.blocks.keys()
        if twice:
            raise ValueError(f"term(s) {sorted(twice)} added twice")
        return Energy({**self.blocks, **other.blocks}, {**self.jacobians, **other.jacobians})

    def _ordered(self) -> list[str]:
        return [name for name in self.ORDER if name in self.blocks]

    def residuals(self) -> Tensor:
        """(..., M) all blocks, concatenated in :data:`ORDER`."""
        return torch.cat([self.blocks[name] for name in self._ordered()], dim=-1)

    def _jacobian_of(self, name: str) -> Tensor:
        jacobian = self.jacobians[name]
        if isinstance(jacobian, ZeroJacobian):
            return self.blocks[name].new_zeros(*self.blocks[name].shape, jacobian.columns)
        return jacobian

    def jacobian(self) -> Tensor:
        """(..., M, n) the Jacobian of :meth:`residuals`."""
        return torch.cat([self._jacobian_of(name) for name in self._ordered()], dim=-2)

    def normal_equations(self) -> tuple[Tensor, Tensor, Tensor]:
        """(cost (...), J^T r (..., n), J^T J (..., n, n)) of :meth:`residuals` r and
        :meth:`jacobian` J, the blocks with a :class:`ZeroJacobian` left out of the products
        (they add to the cost only)."""
        residuals = self.residuals()
        cost = squared_norm(residuals)
        moving = [name for name in self._ordered()
                  if not isinstance(self.jacobians[name], ZeroJacobian)]
        if not moving:                         # nothing moves the energy at all
            columns = next(iter(self.jacobians.values())).columns
            return cost, cost.new_zeros(*cost.shape, columns), \
                cost.new_zeros(*cost.shape, columns, columns)
        if len(moving) < len(self.blocks):
            residuals = torch.cat([self.blocks[name] for name in moving], dim=-1)
        jacobian = torch.cat([self.jacobians[name] for name in moving], dim=-2)    # (...,m,n)
        return (cost, *normal_products(residuals, jacobian))

    def terms(self) -> dict[str, Tensor]:
        """name -> (...) energy of the term."""
        return {name: squared_norm(self.blocks[name]) for name in self._ordered()}

    def total(self) -> Tensor:
        """(...) the energy: the sum of the terms."""
        return sum(self.terms().values())
