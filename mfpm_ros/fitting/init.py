"""Where a cold fit starts: the learned lifter (``init="lifter"``, the default) or the torso's
closed form (``init="torso"``), and the candidate orientations the fit carries from there.

The paper starts MFPM from HMR's pose and camera; the lifter (``mfpm_ros.lifter``) plays that
role from the keypoints alone. :func:`lifted_start` turns its output into start parameters:
every facing hypothesis of every person, posed with the lifted rotations (and, on the open body
model it was trained on, the lifted shape), placed by the least-squares translation that
projects its keypoints onto the detections (``mfpm_ros.lifter.placement``).

:func:`cold_start` builds the rows of a cold fit's batch for either start (:class:`ColdStart`):
one row per person, then a second candidate orientation for some of them, decided by MFPM's
E_o (stage 2) or by the total energy after the body stage:

* from the torso: the 180-degree turn for side-on people (MFPM's test; SMPLify's
  shoulder test instead when the orientation term is off), else, for oblique views, the other
  sign of the closed-form turn (the torso cannot tell them apart);
* from the lifter: for people side-on (as above) or whose lifted facing is unsure, the lifter's
  second hypothesis when it faces the other way (more than 90 degrees off), else the 180-degree
  turn of the first; both decided by E_o. The body stage then anneals from a shorter schedule
  (:func:`body_config`) with a pull towards the lifted start (``ColdStart.anchor``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import stages as S
from .config import FitConfig
from .objective import ORIENT, POSE

INIT_CHOICES: tuple[str, ...] = ("lifter", "torso")

__all__ = ["INIT_CHOICES", "LiftedStart", "ColdStart", "lifted_start", "cold_start",
           "body_config", "facing_angle_deg"]


@dataclass
class LiftedStart:
    """Start parameters of P people with H hypotheses each, most likely first."""
    params: np.ndarray           # (P,H,85) betas, global_orient, body_pose, transl
    probability: np.ndarray      # (P,H)
    facing_deg: np.ndarray       # (P,) angle between the facings of hypotheses 0 and 1 (0 if H=1)


@dataclass
class ColdStart:
    """The candidate rows of n people's cold fit: the n people's first candidates in order,
    then the others, several per person from the torso (``owner[c]``: the person of row c)."""
    params: np.ndarray           # (rows,85)
    owner: list[int]
    depth: np.ndarray            # (rows,) depth the torso stage is pulled towards (m)
    second: np.ndarray           # (n,) bool: the person has a second candidate
    by_e_o: np.ndarray           # (n,) bool: decided by E_o (else by the total energy)
    anchor: np.ndarray | None    # (rows,85) the lifted start to pull towards; None from the torso


def facing_angle_deg(orient_a: np.ndarray, orient_b: np.ndarray) -> np.ndarray:
    """Angle (deg) between the facings (the model's +z) of two body orientations (...,3,3),
    both taken perpendicular to the first body's own up axis (its turn about the vertical)."""
    up = orient_a[..., :, 1]

    def facing(r):
        f = r[..., :, 2]
        f = f - (f * up).sum(-1, keepdims=True) * up
        return f / np.maximum(np.linalg.norm(f, axis=-1, keepdims=True), 1e-9)
    cos = (facing(orient_a) * facing(orient_b)).sum(-1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def lifted_start(lifter, forward, regressor, target: np.ndarray, weight: np.ndarray, camera,
                 layout: str, use_betas: bool) -> LiftedStart:
    """The lifter's start for people with detections ``target`` (P,K,2) px and ``weight``
    (P,K) (the fitter's cleaned keypoints: 0 = unusable); ``forward`` / ``regressor`` the
    fitter's model forward and the layout's keypoint regressor on it; ``use_betas``: the model
    is the open model the lifter was trained on (otherwise the mean shape)."""
    from mfpm_ros.lifter.features import intrinsics_of
    from mfpm_ros.lifter.placement import lifted_params

    keypoints = np.concatenate([target, weight[..., None]], -1)
    lift = lifter.lift(keypoints, layout, camera)
    params = lifted_params(lift, forward, regressor, target, weight,
                           intrinsics_of(camera, len(target)), use_betas=use_betas)
    hyps = lift.orient_matrix.shape[1]
    facing = facing_angle_deg(lift.orient_matrix[:, 0], lift.orient_matrix[:, 1]) if hyps > 1 \
        else np.zeros(len(target))
    return LiftedStart(params, lift.probability, facing)


def lifted_pull(lifter, params: np.ndarray, target: np.ndarray, weight: np.ndarray, camera,
                layout: str) -> np.ndarray:
    """A warm fit's pull target: ``params`` (P,85), the warm starts, with the body pose
    replaced by the lifter's pose for these detections (``target`` (P,K,2) px, ``weight``
    (P,K)) of the hypothesis facing most nearly as the start does (the track knows which way
    the person faces better than one frame's lift). No placement: only the joint rotations
    are pulled."""
    from scipy.spatial.transform import Rotation

    lift = lifter.lift(np.concatenate([target, weight[..., None]], -1), layout, camera)
    start = Rotation.from_rotvec(params[:, ORIENT]).as_matrix()                     # (P,3,3)
    turn = np.stack([facing_angle_deg(start, lift.orient_matrix[:, h])
                     for h in range(lift.orient_matrix.shape[1])], 1)                # (P,H)
    nearest = turn.argmin(1)
    out = params.copy()
    out[:, POSE] = lift.body_pose[np.arange(len(params)), nearest]
    return out


def _with_second(first: np.ndarray, second_rows: np.ndarray, second: np.ndarray):
    owner = list(range(len(first))) + [b for b in range(len(first)) if second[b]]
    params = np.concatenate([first, second_rows]) if second.any() else first
    return params, owner


def cold_start(fitter, info, camera, target: np.ndarray, weight: np.ndarray,
               torso: S.TorsoInit, good: list[int], config: FitConfig) -> ColdStart:
    """The candidate rows of the people ``good`` of ``torso`` (the closed-form torso start of
    a frame's cold people; ``good`` the ones it could start), with detections ``target``
    (n,K,2), ``weight`` (n,K) of those n people; module docstring."""
    n = len(good)
    torso = S.TorsoInit(ok=torso.ok[good], reason=[torso.reason[k] for k in good],
                        params=torso.params[good], depth=torso.depth[good],
                        side_on=torso.side_on[good], shoulders_narrow=torso.shoulders_narrow[good],
                        yaw=torso.yaw[good], cos_yaw=torso.cos_yaw[good],
                        width_ratios=torso.width_ratios[good])
    side_on = torso.side_on
    if config.use_orientation_term and len(info.end_rows_t):
        turn = side_on.copy()
    elif config.smplify_flip_test:
        turn = torso.shoulders_narrow.copy()
    else:
        turn = np.zeros(n, bool)
    by_e_o = turn if config.use_orientation_term else np.zeros(n, bool)
    if config.init == "lifter":
        lifted = lifted_start(fitter.lifter, fitter.forward, info.regressor, target, weight,
                              camera, info.name, fitter.lifter_shapes_apply)
        first = lifted.params[:, 0]
        if config.use_orientation_term and len(info.end_rows_t):
            unsure = lifted.probability[:, 0] < config.lifter_unsure_probability
            second = by_e_o = side_on | unsure
        else:
            second = turn              # SMPLify's test: decided by the total energy
        other_way = lifted.facing_deg > 90.0 if lifted.params.shape[1] > 1 else np.zeros(n, bool)
        turned = S.turned_about_vertical(first[second], info, np.pi)
        alternative = np.where(other_way[second, None], lifted.params[second, -1], turned)
        params, owner = _with_second(first, alternative, second)
        depth = np.maximum(params[:, -1] + info.rest_root[2], 1e-2)
        return ColdStart(params, owner, depth, second, by_e_o, anchor=params.copy())
    # From the torso: the 180-degree turn for the people the flip test names; for the others
    # the closed-form turn's other sign off axis, and the turns of bodies wider or narrower
    # than the mean (config.cold_width_factors; S.yaw_hypotheses). Side-on bodies are the
    # orientation stage's: with it off they keep the plain fit.
    owner, angle = list(range(n)), []
    for b in range(n):
        turns = [np.pi] if turn[b] else [] if side_on[b] else \
            [y - torso.yaw[b] for y in S.yaw_hypotheses(torso.cos_yaw[b], config)]
        owner += [b] * len(turns)
        angle += turns
    second = np.isin(np.arange(n), owner[n:])
    params = np.concatenate([torso.params, S.turned_about_vertical(
        torso.params[owner[n:]], info, np.asarray(angle))]) if angle else torso.params
    return ColdStart(params, owner, torso.depth[owner], second, by_e_o, anchor=None)


def body_config(config: FitConfig) -> FitConfig:
    """The configuration the body stage runs with from the lifter: its shorter annealing
    schedule and orientation-test step (the torso start keeps SMPLify's). The lifter's pose
    prior weights are used as they are with every prior (``open_prior_weights``' four steps do
    not apply to its shorter schedule; they were measured with the open prior of h/mocap 39984ec)."""
    if config.init != "lifter":
        return config
    return config.replace(pose_prior_weights=config.lifter_pose_prior_weights,
                          open_prior_weights=None,
                          shape_prior_weights=config.lifter_shape_prior_weights,
                          body_iterations=config.lifter_body_iterations,
                          flip_test_after_steps=config.lifter_flip_test_after_steps,
                          torso_iterations=config.lifter_torso_iterations)


def head_config(config: FitConfig) -> FitConfig:
    """The configuration the head stage runs with from the lifter: its own iteration counts
    (the torso start keeps the head stage's)."""
    if config.init != "lifter":
        return config
    return config.replace(head_iterations=config.lifter_head_iterations,
                          head_refine_iterations=config.lifter_head_refine_iterations)


def anchor_weights(config: FitConfig):
    """(85,) residual weights of the pull towards the lifted start: pose and orientation per
    radian, shape per unit beta, none on the translation (its depth is the least certain)."""
    import torch

    from .objective import ORIENT, POSE
    w = torch.zeros(85, dtype=torch.float64)
    w[:10] = config.lifter_anchor_shape_weight
    w[ORIENT] = config.lifter_anchor_pose_weight
    w[POSE] = config.lifter_anchor_pose_weight
    return w
