"""The four MFPM stages (paper section 3.2), the warm-start stage used when tracking, and the
energy each of them minimises.

The energies (first section): ``E = E_o + E_B + E_H + lambda E_p``, one small function per
stage (:func:`torso_energy`, :func:`body_energy`, :func:`head_energy`, :func:`final_energy`,
:func:`warm_energy`, with :func:`prior_energy` for ``lambda E_p``), each a sum of the terms of
``objective.TermsAt`` with the weights of the config.

1. :func:`torso_init` + :func:`torso_stage`: depth from the torso's size, orientation in closed
   form from the torso's 2D shape, then global orientation and translation fitted on the four
   torso joints.
2. :func:`turned_about_vertical`, :func:`orientation_energy`, :class:`Candidates`: for a
   side-on body (``TorsoInit.side_on``: shoulder and hip widths small against the torso height)
   the body turned 180 degrees about its own vertical axis is fitted alongside (the two share
   the batch); the candidate with the lower E_o (wrists, ankles) is kept. When each decision is
   taken is ``Fitter._fit_cold``'s.
3. :func:`body_step` (one per annealing step): E_B + lambda E_p with SMPLify's weights.
4. :func:`head_stage`: E_H over the five head points, moving the neck and head joints, then
   a short refinement of the whole body with E_B + E_H.

All functions work on a batch of people; parameter vectors as in ``objective.py``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from mfpm_ros.geometry import Camera
from mfpm_ros.geometry.rotations import about_axis, axis_angle_to_matrix, matrix_to_axis_angle
from . import energy as E
from .camera import UPRIGHT_FACING_CAMERA, depth_from_torso
from .config import FitConfig
from .energy import Energy
from .objective import NUM_PARAMS, ORIENT, POSE, TRANSL, FrameTargets, Objective, TermsAt
from .solver import gradient_solve, levenberg_marquardt


# --- the energy of each stage ---------------------------------------------------------------
# E = E_o + E_B + E_H + lambda E_p [paper eq. 1], E_p = l_a E_a + l_theta E_theta + l_sp E_sp +
# l_beta E_beta [eq. 6]; E_o only compares the two candidate orientations of stage 2
# (stage-2 code below), the rest is minimised stage by stage with SMPLify's annealed weights.
# ``t`` holds the terms at the parameters being evaluated (objective.TermsAt).

def prior_energy(t: TermsAt, config: FitConfig, step: int) -> Energy:
    """lambda E_p at annealing step ``step``: SMPLify's pose prior weight w of the step, the
    angle prior at 0.317 w, its shape prior weight, a constant interpenetration weight (and the
    range penalty, which LM replaces by box bounds)."""
    w = config.pose_prior_weights[step]
    l_sp = config.interpenetration_weight if config.use_interpenetration else 0.0
    return (t.E_theta(w) + t.E_range(config.range_weight) + t.E_a(config.angle_prior_factor * w)
            + t.E_beta(config.shape_prior_weights[step]) + t.E_sp(l_sp))


def torso_energy(t: TermsAt, config: FitConfig, depth: Tensor) -> Energy:
    """Stage 1: E_B on the four torso points + a weak pull of the depth towards the
    similar-triangles estimate ``depth`` (B,) (SMPLify's camera init)."""
    return t.E_torso() + t.E_depth(depth, config.torso_depth_weight)


def body_energy(t: TermsAt, config: FitConfig, step: int) -> Energy:
    """Stage 3, annealing step ``step``: E_B + lambda E_p."""
    return t.E_B() + prior_energy(t, config, step)


def head_energy(t: TermsAt, config: FitConfig) -> Energy:
    """Stage 4 (neck and head only): E_H + the final pose prior (and ranges)."""
    w = config.pose_prior_weights[-1]
    return t.E_H(config.head_weight) + t.E_theta(w) + t.E_range(config.range_weight)


def final_energy(t: TermsAt, config: FitConfig, *, head: bool) -> Energy:
    """The last stage: E_B (+ E_H) + lambda E_p with the final annealing weights; also the
    energy a result reports."""
    e_h = t.E_H(config.head_weight) if head else Energy()
    return t.E_B() + e_h + prior_energy(t, config, len(config.pose_prior_weights) - 1)


def warm_energy(t: TermsAt, config: FitConfig, previous: Tensor, *, head: bool,
                weights: Tensor | None = None,
                pull: tuple[Tensor, Tensor] | None = None) -> Energy:
    """Tracking: the final energy + smoothness towards the previous frame's fit ``previous``
    (B, 85), ``weights`` (85,) its residual weights (default :func:`temporal_weights`), + the
    pull ``pull`` = (lifted (B, 85), weights (85,)) towards this frame's lifted pose, if any."""
    weights = temporal_weights(config) if weights is None else weights
    energy = final_energy(t, config, head=head) + t.E_temporal(previous, weights)
    return energy if pull is None else energy + t.E_lifter_pull(*pull)


def warm_pull_weights(config: FitConfig, dtype=torch.float64) -> Tensor:
    """(85,) residual weights of a warm fit's pull towards its frame's lifted pose: the body
    joints' rotations only, ``config.warm_lifter_pull`` x the cold fit's pull per radian."""
    w = torch.zeros(NUM_PARAMS, dtype=dtype)
    w[POSE] = config.warm_lifter_pull * config.lifter_anchor_pose_weight
    return w


def temporal_weights(config: FitConfig, dtype=torch.float64) -> Tensor:
    """(85,) residual weights of the temporal term per parameter."""
    w = torch.zeros(NUM_PARAMS, dtype=dtype)
    w[:10] = config.temporal_shape_weight
    w[ORIENT] = config.temporal_pose_weight
    w[POSE] = config.temporal_pose_weight
    w[TRANSL] = config.temporal_transl_weight
    return w


def solve(objective: Objective, x0: Tensor, iterations: int, config: FitConfig,
          damping: Tensor | None = None):
    """Run the configured optimiser: (x (B,n), iterations used (B,), damping (B,)). With no
    iterations: x0 as it is, without evaluating the objective (a stage a schedule leaves out).

    ``damping``: LM's per-person damping to start from (carried through the annealing steps,
    so a person whose landscape needed strong damping does not relearn it each step)."""
    if iterations <= 0:
        return x0.clone(), torch.zeros(x0.shape[0], dtype=torch.long), damping
    if config.optimizer == "lm":
        start = config.lm_initial_damping if damping is None else \
            damping.clamp(min=config.lm_initial_damping)
        lower, upper = objective.bounds()
        exact = objective.normal_equations if config.jacobian == "exact" else None
        x, _, used, damping = levenberg_marquardt(
            objective, x0, iterations, damping=start, rel_tol=config.lm_rel_tol,
            max_step=objective.max_step(config), lower=lower, upper=upper, return_damping=True,
            linearise=exact)
        return x, used, damping
    budget = iterations * (config.lbfgs_iterations_factor if config.optimizer == "lbfgs" else 10)
    x, cost, used = gradient_solve(objective, x0, budget, method=config.optimizer, lr=config.adam_lr)
    return x, used, torch.full_like(cost, config.lm_initial_damping)


# --- stage 1 ----------------------------------------------------------------------------------

@dataclass
class TorsoInit:
    """Closed-form start of the people whose torso is usable (``ok``); others get ``reason``."""
    ok: np.ndarray             # (P,) bool
    reason: list[str]          # (P,) '' when ok
    params: np.ndarray         # (P,85) start parameters (rows of not-ok people are zeros)
    depth: np.ndarray          # (P,) similar-triangles depth (m)
    side_on: np.ndarray        # (P,) MFPM's test: shoulders AND hips narrow
    shoulders_narrow: np.ndarray  # (P,) SMPLify's test: shoulders narrow
    yaw: np.ndarray            # (P,) closed-form turn about the vertical axis, [0, pi]
    cos_yaw: np.ndarray        # (P,) its cosine before clipping, at the mean proportions
    width_ratios: np.ndarray   # (P,2) 2D shoulder, hip width / torso height against the mean
                               # model's (nan: not seen); side-on when both are small


def torso_init(info, target: np.ndarray, weight: np.ndarray, camera: Camera, config: FitConfig,
               neutral_pose: np.ndarray) -> TorsoInit:
    """Closed-form initial pose from the four torso points.

    target (P,K,2) px, weight (P,K) (0 = unusable). For each person:

    * depth ``z = f H_3d / H_2d`` from the mid-shoulder to mid-hip distance (SMPLify);
    * roll about the optical axis from the 2D direction hips -> shoulders;
    * turn about the body's vertical axis from the signed 2D shoulder and hip widths
      (left minus right, across the torso axis): ``cos(yaw) = w_2d / (H_2d * w_3d / H_3d)``.
      The sign of the yaw is not observable from the torso (a body turned +yaw or -yaw
      projects alike under near-orthographic viewing); the plain fit takes +yaw (facing
      image-right for an upright body seen from the side). ``Fitter._fit_cold`` fits the
      other sign alongside for oblique views, and stage 2's 180-degree turn for side-on ones.

    The body starts from ``UPRIGHT_FACING_CAMERA`` (180 degrees about x, see camera.py), its
    pose the relaxed neutral pose, its shape the mean.
    """
    P = target.shape[0]
    ls, rs, lh, rh = (int(i) for i in info.torso_rows)
    ok = np.zeros(P, bool)
    reason = [""] * P
    params = np.zeros((P, NUM_PARAMS))
    depth = np.ones(P)
    side = np.zeros(P, bool)
    narrow = np.zeros(P, bool)
    yaws = np.zeros(P)
    cos_yaws = np.ones(P)
    width_ratios = np.full((P, 2), np.nan)
    w3s, w3h, h3 = info.shoulder_width, info.hip_width, info.torso_height
    root = info.rest_root
    centre3 = info.rest_torso_centre
    for b in range(P):
        v = weight[b, [ls, rs, lh, rh]] > 0
        count = int(v.sum())
        if count < config.min_torso_points or not (v[0] or v[1]) or not (v[2] or v[3]):
            reason[b] = (f"too few torso keypoints ({count} of 4 shoulders/hips usable; "
                         f"need {config.min_torso_points} with a shoulder and a hip)")
            continue
        t = target[b]
        shoulders = [t[i] for i, good in ((ls, v[0]), (rs, v[1])) if good]
        hips = [t[i] for i, good in ((lh, v[2]), (rh, v[3])) if good]
        mid_sh, mid_hip = np.mean(shoulders, 0), np.mean(hips, 0)
        up = mid_sh - mid_hip
        h2 = float(np.linalg.norm(up))
        if not math.isfinite(h2) or h2 < config.min_torso_px:
            reason[b] = f"degenerate torso (2D torso height {h2:.3g} px)"
            continue
        u = up / h2
        roll = math.atan2(u[0], -u[1])
        across = np.array([math.cos(roll), math.sin(roll)])   # image direction of the body's left
        num, den, ratios = 0.0, 0.0, []
        if v[0] and v[1]:
            num += float((t[ls] - t[rs]) @ across)
            den += w3s
            ratios.append(float(np.linalg.norm(t[ls] - t[rs])) / h2 / (w3s / h3))
            narrow[b] = ratios[-1] < config.side_on_ratio
            width_ratios[b, 0] = ratios[-1]
        if v[2] and v[3]:
            num += float((t[lh] - t[rh]) @ across)
            den += w3h
            ratios.append(float(np.linalg.norm(t[lh] - t[rh])) / h2 / (w3h / h3))
            width_ratios[b, 1] = ratios[-1]
        cos_yaws[b] = num / (h2 * den / h3) if den > 0 else 1.0
        cos_yaw = float(np.clip(cos_yaws[b], -1.0, 1.0))
        yaw = math.acos(cos_yaw)
        side[b] = bool(ratios) and all(r < config.side_on_ratio for r in ratios)
        rotation = about_axis("z", roll) @ UPRIGHT_FACING_CAMERA @ about_axis("y", yaw)
        z = float(depth_from_torso(h2, h3, camera.focal))
        centre2 = 0.5 * (mid_sh + mid_hip)
        goal = np.array([(centre2[0] - camera.cx) / camera.fx * z,
                         (centre2[1] - camera.cy) / camera.fy * z, z])
        transl = goal - (rotation @ (centre3 - root) + root)
        params[b, ORIENT] = matrix_to_axis_angle(rotation)
        params[b, POSE] = neutral_pose
        params[b, TRANSL] = transl
        depth[b] = z
        yaws[b] = yaw
        ok[b] = np.isfinite(params[b]).all()
        if not ok[b]:
            reason[b] = "torso initialisation not finite"
    return TorsoInit(ok, reason, params, depth, side, narrow, yaws, cos_yaws, width_ratios)


def yaw_hypotheses(cos_yaw: float, config: FitConfig) -> list[float]:
    """The turns (rad, signed) a cold fit tries for a body whose torso gives ``cos_yaw`` at
    the mean proportions, other than the plain ``acos(cos_yaw)``: the same torso seen on a body
    whose widths are ``config.cold_width_factors`` times the mean's (``acos(cos_yaw / f)``:
    narrow shoulders look turned away, wide ones frontal), each with both signs when off-axis
    (``yaw_sign_min_deg``); turns within ``cold_yaw_merge_deg`` of one already tried are not."""
    plain = math.acos(float(np.clip(cos_yaw, -1.0, 1.0)))
    tried = [plain]
    out = []
    for f in (1.0,) + tuple(config.cold_width_factors):
        yaw = math.acos(float(np.clip(cos_yaw / f, -1.0, 1.0)))
        off_axis = math.degrees(min(yaw, math.pi - yaw)) >= config.yaw_sign_min_deg
        for y in (yaw, -yaw) if off_axis else (yaw,):
            if all(abs(y - t) >= math.radians(config.cold_yaw_merge_deg) for t in tried):
                tried.append(y)
                out.append(y)
    return out


def turned_about_vertical(params: np.ndarray, info, angle) -> np.ndarray:
    """The bodies turned by ``angle`` (rad, scalar or (B,)) about their own vertical axis
    through the torso centre: ``R' = R Ry(angle)`` (right-multiplied: a turn in the body's
    frame). pi is the paper's flip; -2 yaw mirrors the closed-form yaw. (B,85) -> (B,85)."""
    out = params.copy()
    angle = np.broadcast_to(np.asarray(angle, dtype=np.float64), (len(params),))
    rotation = axis_angle_to_matrix(params[:, ORIENT])                       # (B,3,3)
    turned = rotation @ about_axis("y", angle)
    offset = info.rest_torso_centre - info.rest_root
    out[:, ORIENT] = matrix_to_axis_angle(turned)
    out[:, TRANSL] = params[:, TRANSL] + rotation @ offset - turned @ offset
    return out


def torso_stage(fitter, info, camera, targets: FrameTargets, params: Tensor, depth: Tensor,
                config: FitConfig):
    """Stage 1: global orientation + translation on the 4 torso joints (+ a weak depth prior
    towards the similar-triangles estimate, as in SMPLify's camera init). With
    ``config.torso_iterations`` 0 the start is returned as it is (a start placed on all
    keypoints already)."""
    free = torch.arange(ORIENT.start, ORIENT.stop).tolist() + \
        torch.arange(TRANSL.start, TRANSL.stop).tolist()
    free = torch.as_tensor(free)
    objective = Objective(fitter, info, camera, targets, params, free,
                          lambda t: torso_energy(t, config, depth))
    x, used, _ = solve(objective, params[:, free], config.torso_iterations, config)
    out = params.clone()
    out[:, free] = x
    return out, used


# --- stage 3 ----------------------------------------------------------------------------------

def body_step(fitter, info, camera, targets: FrameTargets, params: Tensor, config: FitConfig,
              step: int, damping: Tensor | None = None, anchor: tuple[Tensor, Tensor] | None = None):
    """One annealing step of stage 3 over shape, orientation, translation and the body joints
    the layout's keypoints can see (neck and head wait for stage 4). ``anchor``: (start (B,85),
    weights (85,)), a pull towards the lifter's start (the tracker's temporal term's form)."""
    free = info.body_free
    if anchor is None:
        energy = lambda t: body_energy(t, config, step)  # noqa: E731
    else:
        energy = lambda t: body_energy(t, config, step) + t.E_lifter_pull(*anchor)  # noqa: E731
    objective = Objective(fitter, info, camera, targets, params, free, energy)
    x, used, damping = solve(objective, params[:, free], config.body_iterations[step], config,
                                damping)
    out = params.clone()
    out[:, free] = x
    return out, used, damping


# --- stage 2 ----------------------------------------------------------------------------------

def orientation_energy(fitter, info, camera, targets: FrameTargets, params: Tensor) -> Tensor:
    """E_o (wrists, ankles) of each row of params (B,85) -> (B,) reference px."""
    rows = info.end_rows_t
    with torch.no_grad():
        out = fitter.forward(params[:, :10], params[:, ORIENT], params[:, POSE], params[:, TRANSL])
        points = torch.cat([out.joints, out.landmarks], 1)
        uv = camera.project(info.regressor[rows] @ points)
    scale = fitter.config.reference_height_px / float(camera.height)
    return E.orientation_energy(uv, targets.target[:, rows], targets.weight[:, rows], scale)


def choose_orientation(owner: list[int], score: Tensor, n_people: int) -> list[int]:
    """For each person, the row (of the candidate list) with the lowest score. ``owner[c]`` is
    the person of candidate row c; the first row of a person is its plain orientation, which
    wins ties (a flip needs evidence)."""
    best = list(range(n_people))
    for c in range(n_people, len(owner)):
        b = owner[c]
        if float(score[c]) < float(score[best[b]]):
            best[b] = c
    return best


class Candidates:
    """The rows of a cold fit's batch through stages 1-3: one per person, then a second
    orientation for some of them (``owner[c]`` is the person of row c, the first n rows are the
    n people's plain orientations, in order). :meth:`decide` keeps one row per decided person;
    every per-row quantity follows."""

    def __init__(self, n: int, owner: list[int], params: Tensor, targets: FrameTargets,
                 torso_iterations: Tensor) -> None:
        self.n = n
        self.owner = list(owner)
        self.params = params                          # (rows, 85)
        self.targets = targets
        self.torso_iterations = torso_iterations      # (rows,)
        self.body_iterations = torch.zeros(len(owner), dtype=torch.long)
        self.damping: Tensor | None = None            # LM's, carried through the annealing
        self.anchor: Tensor | None = None             # (rows, 85) the lifted start, if any
        # per person, the rejected candidate's score: (kind, value) once decided
        self.rejected: list[tuple[str, float] | None] = [None] * n

    def decide(self, persons: set[int], score: Tensor, kind: str) -> None:
        """Keep the best-scoring row (``score`` (rows,), lower is better) of each of
        ``persons``; the rows of undecided people stay."""
        keep = choose_orientation(self.owner, score, self.n)
        for b in persons:
            other = [c for c, o in enumerate(self.owner) if o == b and c != keep[b]]
            self.rejected[b] = (kind, float(score[other[0]]))
        order = [keep[b] if b in persons else b for b in range(self.n)]
        order += [c for c in range(self.n, len(self.owner)) if self.owner[c] not in persons]
        index = torch.as_tensor(order)
        self.params = self.params[index]
        self.torso_iterations = self.torso_iterations[index]
        self.body_iterations = self.body_iterations[index]
        if self.damping is not None:
            self.damping = self.damping[index]
        if self.anchor is not None:
            self.anchor = self.anchor[index]
        self.targets = self.targets.select(index)
        self.owner = [self.owner[c] for c in order]


# --- stage 4 ----------------------------------------------------------------------------------

def head_stage(fitter, info, camera, targets: FrameTargets, params: Tensor, config: FitConfig,
               anchor: tuple[Tensor, Tensor] | None = None):
    """Stage 4: E_H over the head points, moving the neck and head joints only (the final pose
    prior weight keeps them near neutral, the ranges bound them), then
    ``config.head_refine_iterations`` of everything with E_B + E_H + the final priors.
    Returns (params, iterations, the refinement's objective when its energy is the final
    energy, else None). ``anchor``: the body stage's pull towards the lifted start, kept in
    both parts (without it the refinement walks the whole body away from the start the body
    stage held it near)."""
    pull = (lambda t: t.E_lifter_pull(*anchor)) if anchor is not None else (lambda t: Energy())
    objective = Objective(fitter, info, camera, targets, params, info.head_free,
                          lambda t: head_energy(t, config) + pull(t))
    x, used, _ = solve(objective, params[:, info.head_free], config.head_iterations, config)
    out = params.clone()
    out[:, info.head_free] = x
    final = None
    if config.head_refine_iterations > 0:
        # then the whole body with E_B + E_H together, briefly: the head points also inform
        # the neck, shoulders and the body's turn (the paper's Table 2: the head term lowers the
        # error of the whole body, not just of the head)
        free = torch.unique(torch.cat([info.body_free, info.head_free]))
        objective = Objective(fitter, info, camera, targets, out, free,
                              lambda t: final_energy(t, config, head=True) + pull(t))
        x, more, _ = solve(objective, out[:, free], config.head_refine_iterations, config)
        out[:, free] = x
        used = used + more
        final = objective if anchor is None else None
    return out, used, final


# --- warm start -------------------------------------------------------------------------------

def warm_stage(fitter, info, camera, targets: FrameTargets, params: Tensor, config: FitConfig,
               pull: tuple[Tensor, Tensor] | None = None):
    """Tracking: only the final stage (body + head, final weights) from the previous frame's
    fit, a few iterations, plus temporal smoothness towards that fit, and ``pull`` (see
    :func:`warm_energy`). Returns (params, iterations, the objective)."""
    head = config.use_head_term and len(info.head_rows_t) > 0
    free = torch.unique(torch.cat([info.body_free, info.head_free])) if head else info.body_free
    previous = params.clone()
    weights = temporal_weights(config)
    objective = Objective(fitter, info, camera, targets, params, free,
                          lambda t: warm_energy(t, config, previous, head=head, weights=weights,
                                                pull=pull))
    x, used, _ = solve(objective, params[:, free], config.warm_iterations, config)
    out = params.clone()
    out[:, free] = x
    return out, used, objective
