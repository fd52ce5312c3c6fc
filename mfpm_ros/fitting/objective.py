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

import math
from dataclasses import dataclass
from typing import Callable

import torch
from torch import Tensor

from mfpm_ros.geometry import Camera
from . import energy as E
from . import priors as Pr
from .energy import Energy, ZeroJacobian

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


class FreeColumns:
    """A stage's free parameters ``free`` (n,) as the columns of its Jacobians: the one-hot
    map (85, n) and the products of it the terms need, each made once per free set and kept by
    the fitter (:meth:`Fitter.free_columns`). A warm fit builds one TermsAt per frame; made
    anew each time, these constants cost a sixth of its Jacobian [measured: 0.8 of 4.9 ms]."""

    def __init__(self, free: Tensor, dtype=torch.float64, device=None) -> None:
        self.one_hot = torch.zeros(NUM_PARAMS, len(free), dtype=dtype, device=device)
        self.one_hot[free, torch.arange(len(free))] = 1.0
        self._rows: dict[tuple, Tensor] = {}
        self._mixtures: dict[tuple[int, int], tuple[Pr.GMMPrior, Tensor]] = {}
        self._scaled: dict[bytes, Tensor] = {}
        self._kept: dict[tuple, object] = {}

    def kept(self, key: tuple, make: Callable[[], object]):
        """Another constant of this free set (the solver's bounds and step limits), ``make()``
        the first time ``key`` is asked for."""
        if key not in self._kept:
            self._kept[key] = make()
        return self._kept[key]

    def rows(self, params: slice | list[int]) -> Tensor:
        """(m, n): the one-hot rows of the parameters ``params`` (a slice or indices)."""
        key = (params.start, params.stop) if isinstance(params, slice) else tuple(params)
        rows = self._rows.get(key)
        if rows is None:
            rows = self._rows[key] = self.one_hot[params]
        return rows

    def mixture(self, gmm: Pr.GMMPrior, params: slice) -> Tensor:
        """(K, D + 1, n): each component's Jacobian of a mixture over the parameters ``params``
        (``priors.gmm_jacobians``, without its scale) in these columns. One kept per parameter
        range (the pose prior's, the shape prior's), remade when another prior arrives there."""
        key = (params.start, params.stop)
        kept = self._mixtures.get(key)
        if kept is None or kept[0] is not gmm:
            kept = self._mixtures[key] = (gmm, Pr.gmm_jacobians(gmm) @ self.rows(params))
        return kept[1]

    def scaled(self, weights: Tensor) -> Tensor:
        """(85, n): the Jacobian of the residuals ``weights * p`` (weights (85,))."""
        key = weights.cpu().numpy().tobytes()
        scaled = self._scaled.get(key)
        if scaled is None:
            scaled = self._scaled[key] = weights.unsqueeze(-1) * self.one_hot
        return scaled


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
        # column i of every Jacobian is free parameter i
        self.columns = None if free is None else fitter.free_columns(free)
        self._fwd = fwd
        self._kinematic = None
        self._uv = None
        self._keypoint = None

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

    def projected(self, rows: Tensor | None):
        """(S, B, k, 2) px: the layout's keypoints ``rows`` (k,) of the model (None: all K), in
        the image; with ``free`` the pair (that, its Jacobian (S, B, k, 2, n)). All keypoints
        are projected once, in one product with the regressor; a caller takes its rows."""
        if self._uv is None:
            fwd = self.forward
            S, B = self.p.shape[:2]
            regressor = self.info.regressor
            keypoints = regressor @ torch.cat([fwd.joints, fwd.landmarks], 1)   # (SB,K,3)
            uv = self.camera.project(keypoints).view(S, B, -1, 2)
            if self.free is None:
                self._uv = uv
            else:
                d_joints, d_landmarks = self._kinematics()
                n = len(self.free)
                d_points = torch.cat([d_joints, d_landmarks], 1).flatten(2)     # (SB,24+L,3n)
                d_keypoints = (regressor @ d_points).view(S * B, -1, 3, n)
                d_uv = self.camera.project_derivative(keypoints, d_keypoints)   # (SB,K,2,n)
                self._uv = (uv, d_uv.view(S, B, -1, 2, n))
        if rows is None:
            return self._uv
        if self.free is None:
            return self._uv.index_select(2, rows)
        return self._uv[0].index_select(2, rows), self._uv[1].index_select(2, rows)

    def image_points(self) -> Tensor:
        """(S, B, K, 2) px: all keypoints of the layout in the image (without their Jacobian)."""
        uv = self.projected(None)
        return uv if self.free is None else uv[0]

    def _diagonal(self, derivative: Tensor, params) -> Tensor:
        """The Jacobian (S, B, m, n) of residuals whose i-th entry depends on parameter
        ``params[i]`` alone, with ``derivative`` (S, B, m) d r_i / d p_params[i]."""
        return derivative.unsqueeze(-1) * self.columns.rows(params)

    def _keypoint_residuals(self):
        """E_B's residuals of every keypoint of the layout, (S, B, K, 2) (and their Jacobian
        (S, B, K, 2, n) with ``free``), computed once; the image terms take their rows."""
        if self._keypoint is None:
            t, uv = self.targets, self.projected(None)
            if self.free is None:
                self._keypoint = (E.keypoint_residuals(uv, t.target, t.weight, self.scale,
                                                       self.sigma), None)
            else:
                self._keypoint = E.keypoint_residuals(uv[0], t.target, t.weight, self.scale,
                                                      self.sigma, uv[1])
        return self._keypoint

    def _image_term(self, name: str, rows: Tensor, weight: float = 1.0) -> Energy:
        """The Geman-McClure term of the keypoints ``rows``, each residual times sqrt(weight)
        (an energy weight)."""
        if len(rows) == 0:
            return Energy()
        residuals, jacobian = self._keypoint_residuals()
        scale = math.sqrt(weight)
        residuals = residuals.index_select(2, rows).flatten(-2)
        if jacobian is not None:
            jacobian = jacobian.index_select(2, rows).flatten(-3, -2)
            if weight != 1.0:
                jacobian = scale * jacobian
        return Energy.term(name, residuals if weight == 1.0 else scale * residuals, jacobian)

    # --- data terms ----------------------------------------------------------------------------

    def E_B(self) -> Energy:  # noqa: N802 - the paper's symbols
        """E_B, the joint term [paper eq. 3]: ``sum_i c_i rho(|Pi(J M)_i - B_i|)`` over the body
        keypoints (every keypoint but the head points), c_i the detection's confidence."""
        return self._image_term("joints", self.info.body_rows_t)

    def E_torso(self) -> Energy:  # noqa: N802
        """E_B over the four torso keypoints only (stage 1)."""
        return self._image_term("torso", self.info.torso_rows_t)

    def E_H(self, weight: float) -> Energy:  # noqa: N802
        """E_H, the head term [paper eq. 5]: ``sum_j gamma_j rho(|Pi(M_j) - H_j|)`` over the head
        points (nose, eyes, ears: mesh landmarks), ``gamma_j = weight * c_j`` (higher when the
        point is clearly visible)."""
        return self._image_term("head", self.info.head_rows_t, weight)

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
            if not jac:
                return Energy.term("pose_prior", Pr.gmm_residuals(pose, f.gmm, weight))
            residuals, best = Pr.gmm_residuals(pose, f.gmm, weight, with_best=True)
            return Energy.term("pose_prior", residuals, Pr.gmm_jacobian_scale(weight)
                               * self.columns.mixture(f.gmm, POSE)[best])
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
        prior, jac = self.f.shape_prior, self.free is not None
        if not jac:
            return Energy.term("shape_prior", Pr.shape_residuals(self.p[..., BETAS], weight, prior))
        if prior is None:
            out = Pr.shape_residuals(self.p[..., BETAS], weight)
            return Energy.term("shape_prior", out, self._diagonal(torch.full_like(out, weight),
                                                                  BETAS))
        residuals, best = Pr.shape_residuals(self.p[..., BETAS], weight, prior, with_best=True)
        scale = Pr.gmm_jacobian_scale(Pr.shape_mixture_weight(weight))
        return Energy.term("shape_prior", residuals,
                           scale * self.columns.mixture(prior, BETAS)[best])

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
        residuals, jacobian = Pr.interpenetration_residuals(
            joints, self.p[..., BETAS], self.f.spheres, weight, d_joints, self.columns.rows(BETAS))
        return Energy.term("interpenetration", residuals,
                           ZeroJacobian(len(self.free)) if jacobian is None else jacobian)

    def E_temporal(self, previous: Tensor, weights: Tensor) -> Energy:  # noqa: N802
        """Tracking's smoothness towards the previous frame's fit ``previous`` (B, 85);
        ``weights`` (85,) residual weight per parameter."""
        return self._pull("temporal", previous, weights)

    def E_lifter_pull(self, lifted: Tensor, weights: Tensor) -> Energy:  # noqa: N802
        """The pull towards the lifter's pose ``lifted`` (B, 85) (the cold fit's start, or this
        frame's lift in a warm fit), ``weights`` (85,) as :meth:`E_temporal`'s."""
        return self._pull("lifter_pull", lifted, weights)

    def _pull(self, name: str, towards: Tensor, weights: Tensor) -> Energy:
        residuals = E.temporal_residuals(self.p, self.per_person(towards), weights)
        if self.free is None:
            return Energy.term(name, residuals)
        return Energy.term(name, residuals,
                           self.columns.scaled(weights).expand(*self.p.shape, -1))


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
        self.columns = fitter.free_columns(free)
        # base with the free entries zeroed, plus a one-hot selection: p = base0 + X @ select
        self.base0 = base.clone()
        self.base0[:, free] = 0.0
        self.select = self.columns.one_hot.T                              # (n, 85)
        # the last two evaluations of all rows at one point (the solver's last accepted point
        # and its last trial): the fitter reports the energy at the solution, and builds its
        # outputs from that evaluation's forward, without a rerun
        self._seen: list[tuple[Tensor, TermsAt, Energy]] = []

    def _evaluate(self, p: Tensor, idx: Tensor | None, terms: TermsAt) -> Energy:
        """The energy of ``terms`` (at p (S, Ba, 85)); remembered when it is of all rows at one
        point (S = 1, every person)."""
        energy = self.energy(terms)
        if idx is None and p.shape[0] == 1:
            self._seen = [*self._seen[-1:], (p[0], terms, energy)]
        return energy

    def evaluation_at(self, params: Tensor) -> tuple[TermsAt, Energy] | None:
        """The terms (with their forward) and the energy (blocks (1, B, m)) this objective
        evaluated at exactly ``params`` (B, 85) among its last two evaluations, else None."""
        for seen, terms, energy in reversed(self._seen):
            if seen.shape == params.shape and torch.equal(seen, params):
                return terms, energy
        return None

    def max_step(self, config) -> Tensor:
        """(n,) largest change per LM step of each free parameter: rotations and betas are
        bounded (config.lm_max_step_rad / lm_max_step_beta), translations are not. Made once
        per free set and limits (the solver does not write to it)."""
        def make() -> Tensor:
            step = torch.full((len(self.free),), float("inf"), dtype=torch.float64)
            free = self.free
            step[(free >= ORIENT.start) & (free < POSE.stop)] = config.lm_max_step_rad
            step[free < BETAS.stop] = config.lm_max_step_beta
            return step
        return self.columns.kept(("max_step", config.lm_max_step_rad, config.lm_max_step_beta),
                                 make)

    def bounds(self) -> tuple[Tensor, Tensor]:
        """(lower (n,), upper (n,)) of the free parameters: the anatomical range limits of the
        body joints (priors.JOINT_RANGES_DEG), unbounded elsewhere. Made once per free set."""
        def make() -> tuple[Tensor, Tensor]:
            lower = torch.full((len(self.free),), -float("inf"), dtype=torch.float64)
            upper = torch.full((len(self.free),), float("inf"), dtype=torch.float64)
            pose = (self.free >= POSE.start) & (self.free < POSE.stop)
            k = self.free[pose] - POSE.start
            lower[pose] = self.f.range_lo[k]
            upper[pose] = self.f.range_hi[k]
            return lower, upper
        return self.columns.kept(("bounds",), make)

    def params(self, x: Tensor, idx: Tensor | None = None) -> Tensor:
        """Free entries x (..., B, n) -> full parameters (..., B, 85)."""
        base = self.base0 if idx is None else self.base0[idx]
        return base + x @ self.select

    def __call__(self, x: Tensor, idx: Tensor | None) -> Tensor:
        """x (S, Ba, n) -> residuals (S, Ba, M)."""
        p = self.params(x, idx)
        terms = TermsAt(self.f, self.info, self.camera, self.targets, p, idx)
        return self._evaluate(p, idx, terms).residuals()

    def _linearised(self, x: Tensor, idx: Tensor | None) -> Energy:
        p = self.params(x.unsqueeze(0), idx)
        terms = TermsAt(self.f, self.info, self.camera, self.targets, p, idx, free=self.free)
        return self._evaluate(p, idx, terms)

    def jacobian(self, x: Tensor, idx: Tensor | None) -> tuple[Tensor, Tensor]:
        """x (Ba, n) -> residuals (Ba, M) and their exact Jacobian (Ba, M, n)."""
        energy = self._linearised(x, idx)
        return energy.residuals()[0], energy.jacobian()[0]

    def normal_equations(self, x: Tensor, idx: Tensor | None) -> tuple[Tensor, Tensor, Tensor]:
        """x (Ba, n) -> cost (Ba,), J^T r (Ba, n), J^T J (Ba, n, n) of the residuals and their
        exact Jacobian (what the LM solver takes; :meth:`Energy.normal_equations`)."""
        cost, gradient, normal = self._linearised(x, idx).normal_equations()
        return cost[0], gradient[0], normal[0]
