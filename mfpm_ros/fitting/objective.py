"""The terms of the energy at given parameters, and a stage's objective: which parameters
move, which energy they minimise, as one residual function.

Parameters of a person are one vector ``p (85,) = [betas (10) | global_orient (3) |
body_pose (69) | transl (3)]`` (SMPL order, camera optical frame). :class:`TermsAt` evaluates
every MFPM term at parameters p (the residual functions of ``energy.py`` / ``priors.py`` on
one shared forward); a stage's energy is a function of it that adds the terms it minimises
(``stages.py``). A stage frees a subset of the 85 entries; the rest stay at the person's
``base`` values. :class:`Objective` maps samples of the free entries ``X (S, B, n)`` to the
stacked residuals ``(S, B, M)`` of the stage's energy; the solver evaluates all
finite-difference samples of all people in one call, so the forward runs once per iteration on
an (S*B)-row batch.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from torch import Tensor

from mfpm_ros.geometry import Camera
from . import energy as E
from . import priors as Pr
from .energy import Energy

NB = 10
BETAS = slice(0, 10)
ORIENT = slice(10, 13)
POSE = slice(13, 82)
TRANSL = slice(82, 85)
NUM_PARAMS = 85


def pose_index(joint: int) -> list[int]:
    """Parameter-vector indices of SMPL joint ``joint``'s axis-angle (joint >= 1)."""
    start = POSE.start + 3 * (joint - 1)
    return [start, start + 1, start + 2]


@dataclass
class FrameTargets:
    """Per-person detections of the people in a batch, float64 tensors.

    target (B,K,2) px (0 where missing), weight (B,K) confidence (0 = ignored).
    """
    target: Tensor
    weight: Tensor

    def select(self, idx: Tensor) -> "FrameTargets":
        return FrameTargets(self.target[idx], self.weight[idx])


class TermsAt:
    """The MFPM terms at parameters ``p`` (S, B, 85) of the people ``idx`` of a batch (None =
    all): each method returns one term as an :class:`~.energy.Energy` with one named block of
    residuals (S, B, m), or an empty one when its weight is 0. Weights are residual weights (the
    energy carries their square, see config.py). The forward and the projection run once, when
    a term first needs them; ``fwd`` passes a forward of p's S*B rows the caller already has.

    ``free`` (n,): the parameters (indices into the 85) to differentiate by; then every term
    also carries its exact Jacobian (S, B, m, n), from the forward's closed-form kinematic
    Jacobian (``KeypointForward.jacobian``) and each term's own derivative.
    """

    def __init__(self, fitter, layout_info, camera: Camera, targets: FrameTargets, p: Tensor,
                 idx: Tensor | None = None, fwd=None, free: Tensor | None = None) -> None:
        self.f = fitter
        self.info = layout_info
        self.camera = camera
        self.p = p
        self.idx = idx
        self.targets = targets if idx is None else targets.select(idx)
        self.scale = fitter.config.reference_height_px / float(camera.height)
        self.sigma = fitter.config.sigma_px
        self.free = free
        # (85, n) one-hot: column i is free parameter i
        self.columns = None
        if free is not None:
            self.columns = torch.zeros(NUM_PARAMS, len(free), dtype=p.dtype, device=p.device)
            self.columns[free, torch.arange(len(free))] = 1.0
        self._fwd = fwd
        self._kinematic = None
        self._uv: dict = {}

    def per_person(self, value: Tensor) -> Tensor:
        """Per-person data of the whole batch (B, ...) -> the rows of ``idx``."""
        return value if self.idx is None else value[self.idx]

    def _flat(self) -> Tensor:
        return self.p.reshape(-1, NUM_PARAMS)

    @property
    def forward(self):
        if self._fwd is None:
            if self.free is not None:
                self._kinematics()
            else:
                flat = self._flat()
                self._fwd = self.f.forward(flat[:, BETAS], flat[:, ORIENT], flat[:, POSE],
                                           flat[:, TRANSL])
        return self._fwd

    def _kinematics(self) -> tuple[Tensor, Tensor]:
        """d joints (S*B, 24, 3, n) and d landmarks (S*B, L, 3, n) by the free parameters."""
        if self._kinematic is None:
            flat = self._flat()
            self._fwd, joints, landmarks = self.f.forward.jacobian(
                flat[:, BETAS], flat[:, ORIENT], flat[:, POSE], flat[:, TRANSL])
            self._kinematic = (joints.index_select(-1, self.free),
                               landmarks.index_select(-1, self.free))
        return self._kinematic

    def projected(self, rows: Tensor):
        """(S, B, k, 2) px: the layout's keypoints ``rows`` (k,) of the model, in the image;
        with ``free`` the pair (that, its Jacobian (S, B, k, 2, n))."""
        key = tuple(rows.tolist())
        if key not in self._uv:
            regressor, needs_landmarks = self.info.regressor_rows(key)
            fwd = self.forward
            points = torch.cat([fwd.joints, fwd.landmarks], 1) if needs_landmarks else fwd.joints
            S, B = self.p.shape[:2]
            keypoints = regressor @ points                                   # (SB,k,3)
            uv = self.camera.project(keypoints).view(S, B, -1, 2)
            if self.free is None:
                self._uv[key] = uv
            else:
                d_joints, d_landmarks = self._kinematics()
                d_points = torch.cat([d_joints, d_landmarks], 1) if needs_landmarks else d_joints
                n = len(self.free)
                d_keypoints = (regressor @ d_points.flatten(2)).view(S * B, -1, 3, n)
                d_uv = self.camera.project_derivative(keypoints, d_keypoints)   # (SB,k,2,n)
                self._uv[key] = (uv, d_uv.view(S, B, -1, 2, n))
        return self._uv[key]

    def _diagonal(self, derivative: Tensor, params) -> Tensor:
        """The Jacobian (S, B, m, n) of residuals whose i-th entry depends on parameter
        ``params[i]`` alone, with ``derivative`` (S, B, m) d r_i / d p_params[i]."""
        return derivative.unsqueeze(-1) * self.columns[params]

    def _image_term(self, name: str, rows: Tensor, residuals) -> Energy:
        """A term of keypoints ``rows``: ``residuals(uv, target, confidence[, d_uv])``."""
        if len(rows) == 0:
            return Energy()
        t = self.targets
        uv = self.projected(rows)
        if self.free is None:
            return Energy.term(name, residuals(uv, t.target[:, rows], t.weight[:, rows]))
        return Energy.term(name, residuals(uv[0], t.target[:, rows], t.weight[:, rows], uv[1]))

    # --- data terms ----------------------------------------------------------------------------

    def E_B(self) -> Energy:  # noqa: N802 - the paper's symbols
        """E_B, the joint term over the body keypoints (every keypoint but the head points)."""
        return self._image_term("joints", self.info.body_rows_t, self._joints)

    def E_torso(self) -> Energy:  # noqa: N802
        """E_B over the four torso keypoints only (stage 1)."""
        return self._image_term("torso", self.info.torso_rows_t, self._joints)

    def _joints(self, uv, target, weight, d_uv=None):
        return E.joint_residuals(uv, target, weight, self.scale, self.sigma, d_uv)

    def E_H(self, weight: float) -> Energy:  # noqa: N802
        """E_H, the head term over the head points, gamma_j = weight * confidence_j."""
        def head(uv, target, confidence, d_uv=None):
            return E.head_residuals(uv, target, confidence, self.scale, self.sigma, weight, d_uv)
        return self._image_term("head", self.info.head_rows_t, head)

    def E_depth(self, depth: Tensor, weight: float) -> Energy:  # noqa: N802
        """Relative distance of the depth from the similar-triangles estimate ``depth`` (B,)."""
        if weight <= 0:
            return Energy()
        depth = self.per_person(depth).clamp(min=1e-6)
        z = TRANSL.start + 2
        residuals = (weight * (self.p[..., z] - depth) / depth).unsqueeze(-1)
        if self.free is None:
            return Energy.term("depth", residuals)
        derivative = (weight / depth).expand(self.p.shape[:-1]).unsqueeze(-1)
        return Energy.term("depth", residuals, self._diagonal(derivative, [z]))

    # --- priors ----------------------------------------------------------------------------------

    def E_theta(self, weight: float) -> Energy:  # noqa: N802
        """E_theta, the pose prior: SMPLify's mixture when a GMM is loaded, else the pull to
        the neutral pose."""
        if weight <= 0:
            return Energy()
        f, pose, jac = self.f, self.p[..., POSE], self.free is not None
        if f.gmm is not None:
            out = Pr.gmm_residuals(pose, f.gmm, weight, derivative=jac)
            if not jac:
                return Energy.term("pose_prior", out)
            return Energy.term("pose_prior", out[0], out[1] @ self.columns[POSE])
        cfg = f.config
        out = Pr.neutral_residuals(pose, f.neutral_pose, weight, f.neutral_sigma(cfg),
                                   cfg.neutral_robust, derivative=jac)
        if not jac:
            return Energy.term("pose_prior", out)
        return Energy.term("pose_prior", out[0], self._diagonal(out[1], POSE))

    def E_range(self, weight: float) -> Energy:  # noqa: N802
        """The anatomical range limits as a penalty (with the built-in prior). With LM they are
        the solver's box bounds instead, where this penalty would always be 0."""
        f = self.f
        if weight <= 0 or f.gmm is not None or f.config.optimizer == "lm":
            return Energy()
        out = Pr.range_residuals(self.p[..., POSE], f.range_lo, f.range_hi, weight,
                                 derivative=self.free is not None)
        if self.free is None:
            return Energy.term("range", out)
        return Energy.term("range", out[0], self._diagonal(out[1], POSE))

    def E_a(self, weight: float) -> Energy:  # noqa: N802
        """E_a, the angle prior (elbows and knees bending backwards)."""
        if weight <= 0:
            return Energy()
        out = Pr.angle_prior_residuals(self.p[..., POSE], weight, derivative=self.free is not None)
        if self.free is None:
            return Energy.term("angle_prior", out)
        params = [POSE.start + i for i in Pr.ANGLE_PRIOR_INDEX]
        return Energy.term("angle_prior", out[0], self._diagonal(out[1], params))

    def E_beta(self, weight: float) -> Energy:  # noqa: N802
        """E_beta, the shape prior."""
        if weight <= 0:
            return Energy()
        betas, prior = self.p[..., BETAS], self.f.shape_prior
        if prior is None:
            residuals = Pr.shape_residuals(betas, weight)
            if self.free is None:
                return Energy.term("shape_prior", residuals)
            return Energy.term("shape_prior", residuals,
                               self._diagonal(torch.full_like(residuals, weight), BETAS))
        out = Pr.shape_residuals(betas, weight, prior, derivative=self.free is not None)
        if self.free is None:
            return Energy.term("shape_prior", out)
        return Energy.term("shape_prior", out[0], out[1] @ self.columns[BETAS])

    def E_sp(self, weight: float) -> Energy:  # noqa: N802
        """E_sp, interpenetration of the body's spheres."""
        if weight <= 0:
            return Energy()
        S, B = self.p.shape[:2]
        joints = self.forward.joints.view(S, B, 24, 3)
        if self.free is None:
            return Energy.term("interpenetration", Pr.interpenetration_residuals(
                joints, self.p[..., BETAS], self.f.spheres, weight))
        d_joints = self._kinematics()[0].view(S, B, 24, 3, -1)
        return Energy.term("interpenetration", Pr.interpenetration_residuals(
            joints, self.p[..., BETAS], self.f.spheres, weight, d_joints, self.columns[BETAS]))

    def E_temporal(self, previous: Tensor, weights: Tensor) -> Energy:  # noqa: N802
        """Tracking's smoothness towards the previous frame's fit ``previous`` (B, 85);
        ``weights`` (85,) residual weight per parameter."""
        residuals = E.temporal_residuals(self.p, self.per_person(previous), weights)
        if self.free is None:
            return Energy.term("temporal", residuals)
        return Energy.term("temporal", residuals,
                           (weights.unsqueeze(-1) * self.columns).expand(*self.p.shape, -1))


class Objective:
    """Residual function of one stage for a batch of people (see module docstring): the free
    entries ``free`` (n,) of the people's parameters ``base`` (B, 85) move, and ``energy(terms)``
    (terms: :class:`TermsAt`) is the stage's energy."""

    def __init__(self, fitter, layout_info, camera: Camera, targets: FrameTargets, base: Tensor,
                 free: Tensor, energy: Callable[[TermsAt], Energy]) -> None:
        self.f = fitter
        self.info = layout_info
        self.camera = camera
        self.targets = targets
        self.energy = energy
        self.free = free
        # base with the free entries zeroed, plus a one-hot selection: p = base0 + X @ select
        self.base0 = base.clone()
        self.base0[:, free] = 0.0
        self.select = torch.zeros(len(free), NUM_PARAMS, dtype=base.dtype)
        self.select[torch.arange(len(free)), free] = 1.0

    def max_step(self, config) -> Tensor:
        """(n,) largest change per LM step of each free parameter: rotations and betas are
        bounded (config.lm_max_step_rad / lm_max_step_beta), translations are not."""
        step = torch.full((len(self.free),), float("inf"), dtype=torch.float64)
        free = self.free
        rot = (free >= ORIENT.start) & (free < POSE.stop)
        step[rot] = config.lm_max_step_rad
        step[free < BETAS.stop] = config.lm_max_step_beta
        return step

    def bounds(self) -> tuple[Tensor, Tensor]:
        """(lower (n,), upper (n,)) of the free parameters: the anatomical range limits of the
        body joints (priors.JOINT_RANGES_DEG), unbounded elsewhere."""
        lower = torch.full((len(self.free),), -float("inf"), dtype=torch.float64)
        upper = torch.full((len(self.free),), float("inf"), dtype=torch.float64)
        pose = (self.free >= POSE.start) & (self.free < POSE.stop)
        k = self.free[pose] - POSE.start
        lower[pose] = self.f.range_lo[k]
        upper[pose] = self.f.range_hi[k]
        return lower, upper

    def params(self, x: Tensor, idx: Tensor | None = None) -> Tensor:
        """Free entries x (..., B, n) -> full parameters (..., B, 85)."""
        base = self.base0 if idx is None else self.base0[idx]
        return base + x @ self.select

    def __call__(self, x: Tensor, idx: Tensor | None) -> Tensor:
        """x (S, Ba, n) -> residuals (S, Ba, M)."""
        terms = TermsAt(self.f, self.info, self.camera, self.targets, self.params(x, idx), idx)
        return self.energy(terms).residuals()

    def jacobian(self, x: Tensor, idx: Tensor | None) -> tuple[Tensor, Tensor]:
        """x (Ba, n) -> residuals (Ba, M) and their exact Jacobian (Ba, M, n)."""
        terms = TermsAt(self.f, self.info, self.camera, self.targets,
                        self.params(x.unsqueeze(0), idx), idx, free=self.free)
        energy = self.energy(terms)
        return energy.residuals()[0], energy.jacobian()[0]
