"""The four MFPM stages (paper section 3.2) and the warm-start stage used when tracking.

1. :func:`torso_init` + :func:`torso_stage`: depth from the torso's size, orientation in closed
   form from the torso's 2D shape, then global orientation and translation fitted on the four
   torso joints.
2. :func:`turned_about_vertical`, :func:`orientation_energy`, :func:`choose_orientation`: for
   a side-on body (``TorsoInit.side_on``: shoulder and hip widths small against the torso
   height) the body turned 180 degrees about its own vertical axis is fitted alongside (the
   two share the batch); the candidate with the lower E_o (wrists, ankles) is kept. The
   orchestration (which people get a second candidate, when it is decided) is in
   ``Fitter._fit_cold``.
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

from . import energy as E
from .camera import UPRIGHT_FACING_CAMERA, Camera, depth_from_torso
from .config import FitConfig
from .objective import NUM_PARAMS, ORIENT, POSE, TRANSL, FrameTargets, Objective, Terms
from .rotations import aa_to_matrix, matrix_to_aa, rot_y, rot_z
from .solver import gradient_solve, levenberg_marquardt


def solve(objective: Objective, x0: Tensor, iterations: int, config: FitConfig,
          damping: Tensor | None = None):
    """Run the configured optimiser: (x (B,n), cost (B,), iterations used (B,), damping (B,)).

    ``damping``: LM's per-person damping to start from (carried through the annealing steps,
    so a person whose landscape needed strong damping does not relearn it each step)."""
    if config.optimizer == "lm":
        start = config.lm_initial_damping if damping is None else \
            damping.clamp(min=config.lm_initial_damping)
        lower, upper = objective.bounds()
        return levenberg_marquardt(objective, x0, iterations, damping=start,
                                   rel_tol=config.lm_rel_tol, max_step=objective.max_step(config),
                                   lower=lower, upper=upper, return_damping=True)
    budget = iterations * (config.lbfgs_iterations_factor if config.optimizer == "lbfgs" else 10)
    x, cost, used = gradient_solve(objective, x0, budget, method=config.optimizer, lr=config.adam_lr)
    return x, cost, used, torch.full_like(cost, config.lm_initial_damping)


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
        if v[2] and v[3]:
            num += float((t[lh] - t[rh]) @ across)
            den += w3h
            ratios.append(float(np.linalg.norm(t[lh] - t[rh])) / h2 / (w3h / h3))
        cos_yaw = float(np.clip(num / (h2 * den / h3), -1.0, 1.0)) if den > 0 else 1.0
        yaw = math.acos(cos_yaw)
        side[b] = bool(ratios) and all(r < config.side_on_ratio for r in ratios)
        rotation = rot_z(roll) @ UPRIGHT_FACING_CAMERA @ rot_y(yaw)
        z = float(depth_from_torso(h2, h3, camera.focal))
        centre2 = 0.5 * (mid_sh + mid_hip)
        goal = np.array([(centre2[0] - camera.cx) / camera.fx * z,
                         (centre2[1] - camera.cy) / camera.fy * z, z])
        transl = goal - (rotation @ (centre3 - root) + root)
        params[b, ORIENT] = matrix_to_aa(rotation)
        params[b, POSE] = neutral_pose
        params[b, TRANSL] = transl
        depth[b] = z
        yaws[b] = yaw
        ok[b] = np.isfinite(params[b]).all()
        if not ok[b]:
            reason[b] = "torso initialisation not finite"
    return TorsoInit(ok, reason, params, depth, side, narrow, yaws)


def turned_about_vertical(params: np.ndarray, info, angle) -> np.ndarray:
    """The bodies turned by ``angle`` (rad, scalar or (B,)) about their own vertical axis
    through the torso centre: ``R' = R Ry(angle)`` (right-multiplied: a turn in the body's
    frame). pi is the paper's flip; -2 yaw mirrors the closed-form yaw. (B,85) -> (B,85)."""
    out = params.copy()
    angle = np.broadcast_to(np.asarray(angle, dtype=np.float64), (len(params),))
    rotation = aa_to_matrix(params[:, ORIENT])                               # (B,3,3)
    turned = rotation @ np.stack([rot_y(a) for a in angle]) if len(params) else rotation
    offset = info.rest_torso_centre - info.rest_root
    out[:, ORIENT] = matrix_to_aa(turned)
    out[:, TRANSL] = params[:, TRANSL] + rotation @ offset - turned @ offset
    return out


def torso_stage(fitter, info, camera, targets: FrameTargets, params: Tensor, depth: Tensor,
                config: FitConfig):
    """Stage 1: global orientation + translation on the 4 torso joints (+ a weak depth prior
    towards the similar-triangles estimate, as in SMPLify's camera init)."""
    free = torch.arange(ORIENT.start, ORIENT.stop).tolist() + \
        torch.arange(TRANSL.start, TRANSL.stop).tolist()
    free = torch.as_tensor(free)
    terms = Terms(torso_rows=info.torso_rows_t, depth_target=depth,
                  depth_weight=config.torso_depth_weight)
    objective = Objective(fitter, info, camera, targets, params, free, terms)
    x, _, used, _ = solve(objective, params[:, free], config.torso_iterations, config)
    out = params.clone()
    out[:, free] = x
    return out, used


# --- stage 3 ----------------------------------------------------------------------------------

def body_terms(info, config: FitConfig, step: int) -> Terms:
    """Terms of annealing step ``step`` of stage 3 (SMPLify's weights for that step)."""
    w = config.pose_prior_weights[step]
    return Terms(body_rows=info.body_rows_t, pose_weight=w,
                 angle_weight=config.angle_prior_factor * w, range_weight=config.range_weight,
                 shape_weight=config.shape_prior_weights[step],
                 interpenetration_weight=(config.interpenetration_weight
                                          if config.use_interpenetration else 0.0))


def body_step(fitter, info, camera, targets: FrameTargets, params: Tensor, config: FitConfig,
              step: int, damping: Tensor | None = None):
    """One annealing step of stage 3 over shape, orientation, translation and the body joints
    the layout's keypoints can see (neck and head wait for stage 4)."""
    free = info.body_free
    objective = Objective(fitter, info, camera, targets, params, free,
                          body_terms(info, config, step))
    x, _, used, damping = solve(objective, params[:, free], config.body_iterations[step], config,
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


# --- stage 4 ----------------------------------------------------------------------------------

def head_stage(fitter, info, camera, targets: FrameTargets, params: Tensor, config: FitConfig):
    """Stage 4: E_H over the head points, moving the neck and head joints only (the final pose
    prior weight keeps them near neutral, the ranges bound them), then
    ``config.head_refine_iterations`` of everything with E_B + E_H + the final priors."""
    last = len(config.pose_prior_weights) - 1
    w = config.pose_prior_weights[last]
    terms = Terms(head_rows=info.head_rows_t, head_weight=config.head_weight, pose_weight=w,
                  range_weight=config.range_weight)
    objective = Objective(fitter, info, camera, targets, params, info.head_free, terms)
    x, _, used, _ = solve(objective, params[:, info.head_free], config.head_iterations, config)
    out = params.clone()
    out[:, info.head_free] = x
    if config.head_refine_iterations > 0:
        # then the whole body with E_B + E_H together, briefly: the head points also inform
        # the neck, shoulders and the body's turn (the paper's Table 2: the head term lowers the
        # error of the whole body, not just of the head)
        free = torch.unique(torch.cat([info.body_free, info.head_free]))
        objective = Objective(fitter, info, camera, targets, out, free,
                              final_terms(info, config, head=True))
        x, _, more, _ = solve(objective, out[:, free], config.head_refine_iterations, config)
        out[:, free] = x
        used = used + more
    return out, used


# --- warm start -------------------------------------------------------------------------------

def final_terms(info, config: FitConfig, *, head: bool) -> Terms:
    """The last stage's terms: E_B (+ E_H) with the final annealing weights."""
    terms = body_terms(info, config, len(config.pose_prior_weights) - 1)
    if head and len(info.head_rows_t):
        terms.head_rows = info.head_rows_t
        terms.head_weight = config.head_weight
    return terms


def temporal_weights(config: FitConfig, dtype=torch.float64) -> Tensor:
    """(85,) residual weights of the temporal term per parameter."""
    w = torch.zeros(NUM_PARAMS, dtype=dtype)
    w[:10] = config.temporal_shape_weight
    w[ORIENT] = config.temporal_pose_weight
    w[POSE] = config.temporal_pose_weight
    w[TRANSL] = config.temporal_transl_weight
    return w


def warm_stage(fitter, info, camera, targets: FrameTargets, params: Tensor, config: FitConfig):
    """Tracking: only the final stage (body + head, final weights) from the previous frame's
    fit, a few iterations, plus temporal smoothness towards that fit."""
    head = config.use_head_term and len(info.head_rows_t) > 0
    free = torch.unique(torch.cat([info.body_free, info.head_free])) if head else info.body_free
    terms = final_terms(info, config, head=head)
    terms.temporal_target = params.clone()
    terms.temporal_weights = temporal_weights(config)
    objective = Objective(fitter, info, camera, targets, params, free, terms)
    x, _, used, _ = solve(objective, params[:, free], config.warm_iterations, config)
    out = params.clone()
    out[:, free] = x
    return out, used
