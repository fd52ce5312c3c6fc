"""The stage objective: which parameters move, which terms count, as one residual function.

Parameters of a person are one vector ``p (85,) = [betas (10) | global_orient (3) |
body_pose (69) | transl (3)]`` (SMPL order, camera optical frame). A stage frees a subset of
the 85 entries; the rest stay at the person's ``base`` values. :class:`Objective` maps samples
of the free entries ``X (S, B, n)`` to the stacked residuals ``(S, B, M)`` of the enabled terms
(see ``energy.py`` / ``priors.py``); the solver evaluates all finite-difference samples of all
people in one call, so the forward runs once per iteration on an (S*B)-row batch.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from . import energy as E
from . import priors as Pr
from .camera import Camera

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


@dataclass
class Terms:
    """Which terms a stage minimises and with what weights (residual weights, see config)."""
    body_rows: Tensor | None = None       # keypoint rows of E_B (layout indices), None = off
    torso_rows: Tensor | None = None      # stage 1: the torso points only
    head_rows: Tensor | None = None       # E_H rows, None = off
    head_weight: float = 1.0
    depth_target: Tensor | None = None    # (B,) stage 1 similar-triangles depth
    depth_weight: float = 0.0
    pose_weight: float = 0.0              # pose prior (GMM or neutral pull); 0 = off
    angle_weight: float = 0.0
    range_weight: float = 0.0
    shape_weight: float = 0.0
    interpenetration_weight: float = 0.0
    temporal_target: Tensor | None = None  # (B,85) previous frame's parameters
    temporal_weights: Tensor | None = None  # (85,)


class Objective:
    """Residual function of one stage for a batch of people (see module docstring)."""

    def __init__(self, fitter, layout_info, camera: Camera, targets: FrameTargets, base: Tensor,
                 free: Tensor, terms: Terms) -> None:
        self.f = fitter
        self.info = layout_info
        self.camera = camera
        self.targets = targets
        self.terms = terms
        self.free = free
        # base with the free entries zeroed, plus a one-hot selection: p = base0 + X @ select
        self.base0 = base.clone()
        self.base0[:, free] = 0.0
        self.select = torch.zeros(len(free), NUM_PARAMS, dtype=base.dtype)
        self.select[torch.arange(len(free)), free] = 1.0
        rows = [r for r in (terms.body_rows, terms.torso_rows, terms.head_rows) if r is not None]
        self.rows = torch.unique(torch.cat(rows)) if rows else torch.zeros(0, dtype=torch.long)
        self.regressor = layout_info.regressor[self.rows]                   # (k, 24+L)
        self._slot = {int(r): i for i, r in enumerate(self.rows.tolist())}
        self.scale = fitter.config.reference_height_px / float(camera.height)
        self.sigma = fitter.config.sigma_px
        self.needs_landmarks = bool(self.regressor[:, 24:].abs().sum() > 0) if len(self.rows) else False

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

    def _slots(self, rows: Tensor) -> Tensor:
        return torch.as_tensor([self._slot[int(r)] for r in rows.tolist()], dtype=torch.long)

    def blocks(self, p: Tensor, idx: Tensor | None, fwd=None) -> dict[str, Tensor]:
        """Full parameters p (S, B, 85) -> named residual blocks (S, B, m). ``fwd``: the
        forward output of p (S*B rows) when the caller already has it."""
        t, f, cfg = self.terms, self.f, self.f.config
        S, B = p.shape[:2]
        flat = p.reshape(S * B, NUM_PARAMS)
        targets = self.targets if idx is None else self.targets.select(idx)
        out: dict[str, Tensor] = {}
        joints = None
        if len(self.rows) or t.interpenetration_weight > 0:
            if fwd is None:
                fwd = f.forward(flat[:, BETAS], flat[:, ORIENT], flat[:, POSE], flat[:, TRANSL])
            joints = fwd.joints
            if len(self.rows):
                points = torch.cat([fwd.joints, fwd.landmarks], 1) if self.needs_landmarks \
                    else fwd.joints
                regressor = self.regressor if self.needs_landmarks else self.regressor[:, :24]
                uv = self.camera.project(regressor @ points).view(S, B, -1, 2)   # (S,B,k,2)
        for name, rows, weight in (("joints", t.body_rows, 1.0), ("torso", t.torso_rows, 1.0),
                                   ("head", t.head_rows, t.head_weight)):
            if rows is None or len(rows) == 0:
                continue
            slots = self._slots(rows)
            out[name] = E.joint_residuals(uv[:, :, slots], targets.target[:, rows],
                                          weight * targets.weight[:, rows], self.scale, self.sigma)
        if t.depth_target is not None and t.depth_weight > 0:
            depth = t.depth_target if idx is None else t.depth_target[idx]
            out["depth"] = (t.depth_weight * (p[..., TRANSL.start + 2] - depth)
                            / depth.clamp(min=1e-6)).unsqueeze(-1)
        pose = p[..., POSE]
        if t.pose_weight > 0:
            if f.gmm is not None:
                out["pose_prior"] = Pr.gmm_residuals(pose, f.gmm, t.pose_weight)
            else:
                out["pose_prior"] = Pr.neutral_residuals(pose, f.neutral_pose, t.pose_weight,
                                                         f.neutral_sigma(cfg), cfg.neutral_robust)
        if t.range_weight > 0 and f.gmm is None and cfg.optimizer != "lm":
            # (with LM the ranges are box bounds of the solver; this penalty would be 0)
            out["range"] = Pr.range_residuals(pose, f.range_lo, f.range_hi, t.range_weight)
        if t.angle_weight > 0:
            out["angle_prior"] = Pr.angle_prior_residuals(pose, t.angle_weight)
        if t.shape_weight > 0:
            out["shape_prior"] = Pr.shape_residuals(p[..., BETAS], t.shape_weight, f.shape_prior)
        if t.interpenetration_weight > 0:
            out["interpenetration"] = Pr.interpenetration_residuals(
                joints.view(S, B, 24, 3), p[..., BETAS], f.spheres, t.interpenetration_weight)
        if t.temporal_target is not None:
            prev = t.temporal_target if idx is None else t.temporal_target[idx]
            out["temporal"] = E.temporal_residuals(p, prev, t.temporal_weights)
        return out

    def __call__(self, x: Tensor, idx: Tensor | None) -> Tensor:
        """x (S, Ba, n) -> residuals (S, Ba, M)."""
        blocks = self.blocks(self.params(x, idx), idx)
        return torch.cat(list(blocks.values()), dim=-1)

    def energies(self, x: Tensor, fwd=None) -> dict[str, Tensor]:
        """Free entries x (B, n) -> energy per block (B,)."""
        blocks = self.blocks(self.params(x.unsqueeze(0)), None, fwd)
        return {name: E.squared_norm(r)[0] for name, r in blocks.items()}
