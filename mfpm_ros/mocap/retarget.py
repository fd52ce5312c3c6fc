"""Retarget a mocap clip onto the body model: per-frame pose, one shape per clip.

For one clip subsampled to ``rate_hz``, with the mocap's target points ``X (T, M, 3)`` (metres,
the mocap's world frame: y up), find ``betas (10)``, per frame ``global_orient (T,3)``,
``body_pose (T,69)`` and ``transl (T,3)``, and per target an offset ``o_m (3)`` in the frame of
the SMPL joint that carries it (:mod:`.skeletons`), minimising, in one batched fit of all
frames with the project's fast forward (:class:`~mfpm_ros.forward.KeypointForward`) and
L-BFGS::

    sum_t,m |J_j(t) + R_j(t) o_m - X_m(t)|^2 / s_data^2            data (s_data = 1 cm)
  + sum_m |o_m|^2 / s_kind^2                                         offsets (skeletons.OFFSET_SD_M)
  + sum_t,j sum_axis (theta_j,axis / s_axis)^2                        twist / hinge regulariser
  + sum_t |theta(t+1) - 2 theta(t) + theta(t-1)|^2 / s_acc^2         temporal smoothness
  + |beta|^2 / s_beta^2 + relu(backward knee / elbow)^2 / s_hinge^2

The offsets are learned per clip: CMU's root, spine, neck and head joints sit elsewhere than
SMPL's (the root about 10 cm above the hip joints, the spine joints spaced differently), the
MotionBuilder-friendly clips carry each subject's own skeleton and the Daz-friendly ones a
fixed character, so a per-clip offset absorbs any rig; limb joint centres get a tight prior
(they are the same anatomical joint on both), markers a loose one.

Twist: joint positions cannot see a rotation about the bone that leaves the joint (a straight
arm's roll, a forearm's pronation) nor tell a 3-DOF elbow or knee bent about the wrong axis
combined with a twisted shoulder or hip from the anatomical hinge. The regulariser is a
Gaussian on each axis-angle component in the joint's rest frame (SMPL's rest frames are the
world axes: x = left, y = up, z = forward): the twist component (about the bone: x for the
arms, y for the legs and spine) is pulled to zero with 0.5 rad, an elbow's and knee's
off-hinge component with 0.15 rad, everything else only with a weak 3 rad; markers rigid
with a segment (a toe tip, an eye, CMU's hand and head orientation) override it where present.
SMPL's hand joints (22, 23: the fingers as one block) stay at rest: no clip captures fingers.

Frames are initialised from the torso (a Kabsch fit of the hips and shoulders to the rest
model's) with the rest pose, fitted first on the joint targets, then the markers' offsets are
started in closed form and everything is refined. The result carries per-target residuals;
:func:`residual_stats` summarises them (mm, mean and p95 over targets and frames).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from ..geometry.rotations import matrix_to_axis_angle
from ..model.body_model import BodyModel
from ..model.forward import KeypointForward
from ..model.skeleton import JOINT_INDEX as _J
from ..model.skeleton import SMPL_JOINT_NAMES, SMPL_PARENTS
from .bvh import BVHClip
from .skeletons import LIMB_JOINTS, OFFSET_SD_M, Release, Target

__all__ = ["RetargetConfig", "RetargetResult", "clip_targets", "initial_pose", "retarget", "residual_stats",
           "subsample_indices"]

HAND_JOINTS = (_J["left_hand"], _J["right_hand"])
FREE_JOINTS = tuple(j for j in range(1, 24) if j not in HAND_JOINTS)     # 21 body joints


@dataclass(frozen=True)
class RetargetConfig:
    rate_hz: float = 30.0               # [ours] the 10-30 Hz; 120 Hz / 4
    data_sd_m: float = 0.01             # [ours] residual scale of a target coordinate
    twist_sd_rad: float = 0.5           # [ours] about the bone (see module docstring)
    hinge_sd_rad: float = 0.15          # [ours] elbow/knee off their hinge axis
    free_sd_rad: float = 3.0            # [ours] every other component: nearly free
    backward_sd_rad: float = 0.05       # [ours] knee/elbow bent backwards beyond 5 degrees
    accel_sd_rad: float = 0.15          # [ours] 2nd difference per frame at 30 Hz (135 rad/s^2)
    accel_sd_m: float = 0.03            # [ours] 2nd difference of transl (27 m/s^2 at 30 Hz)
    betas_sd: float = 2.0               # [ours] unit-variance shape space, per frame like the data
    # L-BFGS iterations: shape pass joint centres only, shape pass everything, pose pass
    iterations: tuple[int, int, int] = (20, 60, 60)
    key_frames: int = 120               # [ours] frames of the shape/offset fit, spread evenly
    window: int = 150                   # [ours] frames per L-BFGS of the pose pass
    dtype: torch.dtype = torch.float64


@dataclass
class RetargetResult:
    betas: np.ndarray                   # (10,)
    global_orient: np.ndarray           # (T,3) axis-angle, mocap world frame (y up)
    body_pose: np.ndarray               # (T,69)
    transl: np.ndarray                  # (T,3) metres
    offsets: np.ndarray                 # (M,3) per target, in its SMPL joint's frame
    errors_m: np.ndarray                # (T,M) distance of each target from its model point
    targets: tuple[Target, ...]
    frames: np.ndarray                  # (T,) source frame indices
    seconds: float = 0.0
    iterations: dict = field(default_factory=dict)

    def params(self) -> np.ndarray:
        """(T,85) = betas, global_orient, body_pose, transl per frame."""
        T = len(self.frames)
        return np.concatenate([np.repeat(self.betas[None], T, 0), self.global_orient,
                               self.body_pose, self.transl], axis=1)


def subsample_indices(num_frames: int, fps: float, rate_hz: float, skip_first: bool) -> np.ndarray:
    """Frame indices at about ``rate_hz`` (every round(fps/rate)-th frame)."""
    step = max(1, int(round(fps / rate_hz)))
    return np.arange(1 if skip_first else 0, num_frames, step)


def clip_targets(clip: BVHClip, release: Release, frames=None, scale: float | None = None
                 ) -> np.ndarray:
    """(T, M, 3) metres: the release's target points (:class:`Target`) of ``frames``."""
    scale = release.metres_per_unit if scale is None else scale
    pos, rot = clip.forward_kinematics(frames, scale=scale)
    index = clip.skeleton.index
    out = np.empty((pos.shape[0], len(release.targets), 3))
    for m, t in enumerate(release.targets):
        j = index[t.bvh]
        out[:, m] = pos[:, j]
        if t.vector_m is not None:
            out[:, m] += rot[:, j] @ np.asarray(t.vector_m)
    return out


# SMPL child that a joint's segment points at (for the rest alignment of initial_pose)
_SMPL_TOWARD = {"spine1": "spine2", "spine2": "spine3", "spine3": "neck", "neck": "head",
                **{f"{s}_{a}": f"{s}_{b}" for s in ("left", "right") for a, b in (
                    ("collar", "shoulder"), ("shoulder", "elbow"), ("elbow", "wrist"),
                    ("wrist", "hand"), ("hip", "knee"), ("knee", "ankle"), ("ankle", "foot"))}}


def _align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3,3) turning direction a onto direction b."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    v, c = np.cross(a, b), float(a @ b)
    if c < -1 + 1e-9:                      # opposite: turn half way about any perpendicular
        axis = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1 + c)


def initial_pose(clip: BVHClip, release: Release, rest_joints: np.ndarray, frames=None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(global_orient (T,3), body_pose (T,69)) copied from the mocap's own joint rotations.

    A SMPL joint j and the BVH joint b of ``release.rotations`` turn the same body segment, so
    the segment's world rotation is ``W_j = G_b A_j``, with ``A_j`` the smallest rotation
    taking the segment's direction in SMPL's rest pose (``rest_joints`` (24,3)) onto its
    direction in the BVH's rest pose (both rigs stand upright facing +z at rest, so
    ``A = I`` where no direction is given). SMPL joints with no BVH joint keep their parent's
    world rotation. The local rotations ``W_parent^T W_j`` are SMPL's pose.
    """
    sk = clip.skeleton
    _, G = clip.forward_kinematics(frames)
    rest = np.zeros((len(sk.names), 3))
    for j, p in enumerate(sk.parents):
        rest[j] = sk.offsets[j] + (rest[p] if p >= 0 else 0.0)
    T = G.shape[0]
    W = np.zeros((T, 24, 3, 3))
    mapped = {smpl: (bvh, toward) for smpl, bvh, toward in release.rotations}
    for j, name in enumerate(SMPL_JOINT_NAMES):
        if name in mapped:
            bvh, toward = mapped[name]
            A = np.eye(3)
            if toward is not None and name in _SMPL_TOWARD:
                d_smpl = rest_joints[_J[_SMPL_TOWARD[name]]] - rest_joints[j]
                d_bvh = rest[sk.index[toward]] - rest[sk.index[bvh]]
                A = _align(d_smpl, d_bvh)
            W[:, j] = G[:, sk.index[bvh]] @ A
        else:
            W[:, j] = W[:, SMPL_PARENTS[j]] if j > 0 else np.eye(3)
    local = np.einsum("tjki,tjkl->tjil", W[:, list(SMPL_PARENTS[1:])], W[:, 1:])
    local[:, [h - 1 for h in HAND_JOINTS]] = np.eye(3)
    return matrix_to_axis_angle(W[:, 0]), matrix_to_axis_angle(local).reshape(T, 69)


def _axis_sd(config: RetargetConfig) -> np.ndarray:
    """(23,3) prior sd of each body-pose axis-angle component (module docstring)."""
    sd = np.full((23, 3), config.free_sd_rad)
    for j in range(1, 24):
        name = SMPL_JOINT_NAMES[j]
        arm = any(k in name for k in ("collar", "shoulder", "elbow", "wrist", "hand"))
        sd[j - 1, 0 if arm else 1] = config.twist_sd_rad        # about the bone
        if name.endswith("elbow"):
            sd[j - 1, 2] = config.hinge_sd_rad                   # the hinge is y
        if name.endswith("knee"):
            sd[j - 1, 2] = config.hinge_sd_rad                   # the hinge is x
    return sd


def _kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Rotations (T,3,3) taking centred src (K,3) onto centred dst (T,K,3) (least squares)."""
    s = src - src.mean(0)
    d = dst - dst.mean(1, keepdims=True)
    u, _, vt = np.linalg.svd(np.einsum("tki,kj->tij", d, s))
    sign = np.sign(np.linalg.det(u @ vt))
    u[:, :, -1] *= sign[:, None]
    return u @ vt


def retarget(targets_xyz: np.ndarray, targets: tuple[Target, ...], model: BodyModel,
             config: RetargetConfig = RetargetConfig(), frames: np.ndarray | None = None,
             forward: KeypointForward | None = None, init=None) -> RetargetResult:
    """Fit the body model to one clip's target points ``targets_xyz (T, M, 3)`` (see the
    module docstring). ``forward``: a KeypointForward of ``model`` in ``config.dtype`` (made
    if not given; without landmarks is fastest). ``init``: (global_orient (T,3), body_pose
    (T,69)) to start from (:func:`initial_pose`), else the torso's Kabsch fit and the rest
    pose."""
    started = time.perf_counter()
    dt = config.dtype
    if forward is None:
        forward = KeypointForward(model, landmark_names=()).to(dt)
    X = torch.as_tensor(targets_xyz, dtype=dt)                    # (T,M,3)
    T, M = X.shape[:2]
    carrier = torch.as_tensor([_J[t.smpl] for t in targets])
    kinds = [t.kind for t in targets]
    off_sd = torch.as_tensor([OFFSET_SD_M[k] for k in kinds], dtype=dt)
    is_joint = torch.as_tensor([k == "joint" for k in kinds])
    axis_sd = torch.as_tensor(_axis_sd(config), dtype=dt)[[j - 1 for j in FREE_JOINTS]]

    # --- initialisation: rest pose, torso orientation by Kabsch, pelvis on the root target
    zeros = lambda *s: torch.zeros(*s, dtype=dt)  # noqa: E731
    with torch.no_grad():
        rest = forward(zeros(1, 10), zeros(1, 3), zeros(1, 69), zeros(1, 3)).joints[0].numpy()
    torso = [m for m, t in enumerate(targets) if t.kind == "joint" and
             t.smpl in ("left_hip", "right_hip", "left_shoulder", "right_shoulder")]
    rot0 = _kabsch(rest[[_J[targets[m].smpl] for m in torso]], targets_xyz[:, torso])
    orient = torch.as_tensor(matrix_to_axis_angle(rot0), dtype=dt)
    centre = targets_xyz[:, torso].mean(1) - np.einsum(
        "tij,j->ti", rot0, rest[[_J[targets[m].smpl] for m in torso]].mean(0))
    transl = torch.as_tensor(centre, dtype=dt)
    pose = zeros(T, len(FREE_JOINTS), 3)
    free_index = torch.as_tensor(FREE_JOINTS) - 1
    if init is not None:
        orient = torch.as_tensor(init[0], dtype=dt).clone()
        pose = torch.as_tensor(init[1], dtype=dt).view(T, 23, 3)[:, free_index].clone()
        with torch.no_grad():
            out = forward(zeros(1, 10), orient, torch.as_tensor(init[1], dtype=dt), zeros(T, 3))
        ids = [_J[targets[m].smpl] for m in torso]
        transl = torch.as_tensor(targets_xyz[:, torso].mean(1), dtype=dt) - out.joints[:, ids].mean(1)
    betas = zeros(1, 10)
    offsets = zeros(M, 3)

    def full_pose(p: Tensor) -> Tensor:
        out = zeros(p.shape[0], 23, 3)
        out[:, free_index] = p
        return out.reshape(-1, 69)

    def model_points(b, o, p, tr, off):
        fw = forward(b, o, full_pose(p), tr)
        J = fw.joints[:, carrier]                                # (t,M,3)
        R = fw.rotations[:, carrier]                             # (t,M,3,3)
        return J + torch.einsum("tmij,mj->tmi", R, off), full_pose(p)

    def energy(b, o, p, tr, off, x, stage: str, temporal: bool) -> Tensor:
        """The module docstring's energy over the frames of x (t,M,3)."""
        t = x.shape[0]
        pts, full = model_points(b, o, p, tr, off)
        r = (pts - x) / config.data_sd_m
        if stage == "joints":
            r = r[:, is_joint]
        e = r.square().sum()
        # per frame, like the data: an offset of one sd costs what 1 data sd does every frame
        e = e + t * (off / off_sd[:, None]).square().sum()
        e = e + t * (b / config.betas_sd).square().sum()
        e = e + (p / axis_sd).square().sum()
        if temporal and t > 2:
            acc = lambda a: a[2:] - 2 * a[1:-1] + a[:-2]  # noqa: E731
            e = e + (acc(p) / config.accel_sd_rad).square().sum()
            e = e + (acc(o) / config.accel_sd_rad).square().sum()
            e = e + (acc(tr) / config.accel_sd_m).square().sum()
        # knees flex with +x, a left elbow with -y and a right elbow with +y (SMPL's frames)
        back = torch.cat([-full[:, [3 * 3, 3 * 4]],                    # knees x
                          full[:, [3 * 17 + 1]], -full[:, [3 * 18 + 1]]], 1)  # elbows y
        e = e + (torch.relu(back - 0.087) / config.backward_sd_rad).square().sum()
        return e

    used: dict[str, int] = {}

    def run(values: dict, free: tuple[str, ...], x, iterations: int, stage: str,
            temporal: bool) -> None:
        """L-BFGS on the ``free`` entries of ``values`` (b, o, p, tr, off), in place."""
        params = [values[k] for k in free]
        for q in params:
            q.requires_grad_(True)
        opt = torch.optim.LBFGS(params, lr=1.0, max_iter=iterations, history_size=20,
                                line_search_fn="strong_wolfe", tolerance_grad=1e-9,
                                tolerance_change=1e-12)

        def closure():
            opt.zero_grad()
            e = energy(values["b"], values["o"], values["p"], values["tr"], values["off"], x,
                       stage, temporal)
            e.backward()
            used[stage] = used.get(stage, 0) + 1
            return e

        opt.step(closure)
        for q in params:
            q.requires_grad_(False)

    # 1. shape and offsets on key frames spread over the clip: first the limb joint centres
    # alone with the offsets held at zero (the pose, not the offsets, must explain where the
    # limbs are), then everything, the torso and marker offsets started at their
    # least-squares value for that pose
    key = torch.as_tensor(np.unique(np.linspace(0, T - 1, min(T, config.key_frames))
                                    .round().astype(np.int64)))
    k_vals = {"b": betas, "o": orient[key].clone(), "p": pose[key].clone(),
              "tr": transl[key].clone(), "off": offsets}
    run(k_vals, ("b", "o", "p", "tr"), X[key], config.iterations[0], "joints", False)
    with torch.no_grad():
        fw = forward(betas, k_vals["o"], full_pose(k_vals["p"]), k_vals["tr"])
        local = torch.einsum("tmji,tmj->tmi", fw.rotations[:, carrier],
                             X[key] - fw.joints[:, carrier])
        offsets[~is_joint] = local.mean(0)[~is_joint]
    run(k_vals, ("b", "o", "p", "tr", "off"), X[key], config.iterations[1], "shape", False)
    # 2. every frame with that shape and those offsets, a window at a time (each window its own
    # line search: one step length for a whole long clip converges slowly), smooth in time
    for w0 in range(0, T, config.window):
        w = slice(w0, min(T, w0 + config.window))
        w_vals = {"b": betas, "o": orient[w], "p": pose[w], "tr": transl[w], "off": offsets}
        for name, tensor in (("o", orient), ("p", pose), ("tr", transl)):
            w_vals[name] = tensor[w].clone()
        run(w_vals, ("o", "p", "tr"), X[w], config.iterations[2], "pose", True)
        orient[w], pose[w], transl[w] = w_vals["o"], w_vals["p"], w_vals["tr"]

    with torch.no_grad():
        pts, full = model_points(betas, orient, pose, transl, offsets)
        errors = torch.linalg.vector_norm(pts - X, dim=-1)
    return RetargetResult(
        betas=betas[0].numpy().copy(), global_orient=orient.numpy().copy(),
        body_pose=full.numpy().copy(), transl=transl.numpy().copy(),
        offsets=offsets.numpy().copy(), errors_m=errors.numpy(), targets=tuple(targets),
        frames=np.arange(T) if frames is None else np.asarray(frames),
        seconds=time.perf_counter() - started, iterations=used)


def residual_stats(result: RetargetResult) -> dict[str, float]:
    """Residuals in mm: mean and p95 over all targets and frames, and over the 12 limb joint
    centres only; the largest per-frame mean."""
    e = result.errors_m * 1000.0
    limb = [m for m, t in enumerate(result.targets) if t.kind == "joint" and t.smpl in LIMB_JOINTS]
    return {"mean_mm": float(e.mean()), "p95_mm": float(np.percentile(e, 95)),
            "limb_mean_mm": float(e[:, limb].mean()),
            "limb_p95_mm": float(np.percentile(e[:, limb], 95)),
            "worst_frame_mm": float(e.mean(1).max()),
            "frames": int(e.shape[0]), "seconds": round(result.seconds, 2)}
