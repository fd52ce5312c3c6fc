"""Evaluation metrics for 3D body fits: plain numpy, no torch, no model.

All functions take 3D joints in **BODY_25 order** (OpenPose: 0 Nose, 1 Neck, 2 RShoulder,
3 RElbow, 4 RWrist, 5 LShoulder, 6 LElbow, 7 LWrist, 8 MidHip, 9 RHip, 10 RKnee, 11 RAnkle,
12 LHip, 13 LKnee, 14 LAnkle, 15 REye, 16 LEye, 17 REar, 18 LEar, 19..24 feet), in **metres**,
in the camera optical frame (x right, y down, z forward), shaped ``(25, 3)`` for one body or
``(B, 25, 3)`` for a batch. Errors are returned in **millimetres** (angles in degrees): a float
for one body, a ``(B,)`` array for a batch. NaN in the input gives NaN in the output (so the
caller sees an unusable frame instead of a silently wrong number).

The 14 evaluation joints (``EVAL14``)
-------------------------------------
The paper evaluates on the 14 joints LSP and MPI-INF-3DHP share with SMPL:
ankles, knees, hips, wrists, elbows, shoulders, neck, head top. BODY_25 has no head-top point,
so the 14th joint here is the **nose** (the only head point on the body's midline; it moves
with the head like the head top does). In order (LSP's order, right before left per limb):
R ankle, R knee, R hip, L hip, L knee, L ankle, R wrist, R elbow, R shoulder, L shoulder,
L elbow, L wrist, neck, nose.

* ``pa_mpjpe``: per body, similarity-Procrustes-align (scale, rotation, translation) the 14
  predicted joints to the ground truth, then mean Euclidean distance (mm). The paper's figure
  is ``pa_sum14`` = the *sum* over the 14 joints = 14 * ``pa_mpjpe``.
* ``mpjpe_pelvis``: no rotation or scale; both skeletons are translated so their pelvis
  (BODY_25 MidHip) is at the origin; mean distance over the 14 joints (mm). Unlike PA-MPJPE it
  sees a body facing the wrong way.

Directions
----------
* ``facing_direction``: the torso's forward unit vector, ``normalize(left x up)`` with
  ``left`` = (L hip - R hip) + (L shoulder - R shoulder) and ``up`` = neck - MidHip. For SMPL's
  rest pose (left +x, up +y) this is +z, the way the body faces. ``facing_error_deg`` is the
  3D angle between the predicted and true forward vectors (camera frame, no alignment: a flip is
  relative to the viewer); ``is_flip`` flags an error above 90 degrees (a front/back flip).
* ``head_direction``: the head's forward unit vector from the five head landmarks, i.e. from the
  mesh geometry, not from a joint rotation (so it works the same on any body model and on
  ground truth that has no rotations): ``left_h`` = L ear - R ear (falling back to the eyes
  when an ear is NaN in either body), ``fwd`` = nose - midpoint of the ears (or eyes); the forward vector is
  ``fwd`` with its component along ``left_h`` removed, normalised. ``head_error_deg`` is the 3D
  angle between predicted and true head forward vectors in the camera frame.
"""

from __future__ import annotations

import numpy as np

# BODY_25 indices (see module docstring).
NOSE, NECK, R_SHOULDER, R_ELBOW, R_WRIST, L_SHOULDER, L_ELBOW, L_WRIST = 0, 1, 2, 3, 4, 5, 6, 7
MID_HIP, R_HIP, R_KNEE, R_ANKLE, L_HIP, L_KNEE, L_ANKLE = 8, 9, 10, 11, 12, 13, 14
R_EYE, L_EYE, R_EAR, L_EAR = 15, 16, 17, 18

#: The 14 evaluation joints as BODY_25 indices, LSP order (head top -> nose, see docstring).
EVAL14: tuple[int, ...] = (R_ANKLE, R_KNEE, R_HIP, L_HIP, L_KNEE, L_ANKLE,
                           R_WRIST, R_ELBOW, R_SHOULDER, L_SHOULDER, L_ELBOW, L_WRIST,
                           NECK, NOSE)
EVAL14_NAMES: tuple[str, ...] = ("right_ankle", "right_knee", "right_hip", "left_hip",
                                 "left_knee", "left_ankle", "right_wrist", "right_elbow",
                                 "right_shoulder", "left_shoulder", "left_elbow",
                                 "left_wrist", "neck", "nose")


def _batched(a: np.ndarray) -> tuple[np.ndarray, bool]:
    """(J,3) -> (1,J,3), True; (B,J,3) -> itself, False."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 2:
        return a[None], True
    if a.ndim != 3 or a.shape[-1] != 3:
        raise ValueError(f"expected joints shaped (J,3) or (B,J,3), got {a.shape}")
    return a, False


def _out(x: np.ndarray, single: bool):
    return float(x[0]) if single else x


def _select(a: np.ndarray, joints) -> np.ndarray:
    return a if joints is None else a[:, list(joints)]


def procrustes_align(pred: np.ndarray, gt: np.ndarray, *, return_transform: bool = False):
    """Similarity (Umeyama) alignment of ``pred`` onto ``gt``.

    pred, gt: (N,3) or (B,N,3) point sets in corresponding order.
    Returns the aligned pred, same shape: ``s * pred @ R.T + t`` minimising the squared
    distance to gt, with R a proper rotation (det +1: a mirror image is not "aligned").
    With ``return_transform=True`` also returns ``(s (B,), R (B,3,3), t (B,3))`` (batch axis
    kept even for one body).
    """
    p, single = _batched(pred)
    g, _ = _batched(gt)
    if p.shape != g.shape:
        raise ValueError(f"pred {p.shape} and gt {g.shape} differ")
    mu_p = p.mean(axis=1, keepdims=True)
    mu_g = g.mean(axis=1, keepdims=True)
    # SVD raises on NaN: align the finite bodies, leave the rest NaN.
    ok = np.isfinite(p).all(axis=(1, 2)) & np.isfinite(g).all(axis=(1, 2))
    if not ok.all():
        aligned = np.full_like(p, np.nan)
        s_, r_, t_ = (np.full(len(p), np.nan), np.full((len(p), 3, 3), np.nan),
                      np.full((len(p), 3), np.nan))
        if ok.any():
            a, (s_[ok], r_[ok], t_[ok]) = procrustes_align(p[ok], g[ok], return_transform=True)
            aligned[ok] = a
        out = aligned[0] if single else aligned
        return (out, (s_, r_, t_)) if return_transform else out
    p0, g0 = p - mu_p, g - mu_g
    var_p = (p0 ** 2).sum(axis=(1, 2))                       # (B,)
    cov = np.einsum("bni,bnj->bij", g0, p0)                  # (B,3,3) sum g p^T
    u, sig, vt = np.linalg.svd(cov)
    # Reflection guard: flip the smallest singular direction when det(U V^T) < 0.
    d = np.sign(np.linalg.det(u @ vt))
    d[d == 0] = 1.0
    corr = np.ones_like(sig)
    corr[:, -1] = d
    r = u @ (corr[:, :, None] * vt)                          # (B,3,3) = U diag(1,1,d) V^T
    s = (sig * corr).sum(axis=1) / np.where(var_p > 0, var_p, np.nan)
    t = mu_g[:, 0] - s[:, None] * np.einsum("bij,bj->bi", r, mu_p[:, 0])
    aligned = s[:, None, None] * np.einsum("bij,bnj->bni", r, p) + t[:, None]
    out = aligned[0] if single else aligned
    if return_transform:
        return out, (s, r, t)
    return out


def pa_joint_errors(pred: np.ndarray, gt: np.ndarray, joints=EVAL14) -> np.ndarray:
    """Per-joint errors after Procrustes alignment on the selected joints.

    pred, gt: (J,3) or (B,J,3) metres (BODY_25 order when ``joints`` indexes it).
    joints: indices to select before aligning (default ``EVAL14``), or None for all.
    Returns (n,) or (B,n) millimetres.
    """
    p, single = _batched(pred)
    g, _ = _batched(gt)
    p, g = _select(p, joints), _select(g, joints)
    err = np.linalg.norm(procrustes_align(p, g) - g, axis=-1) * 1000.0
    return err[0] if single else err


def pa_mpjpe(pred: np.ndarray, gt: np.ndarray, joints=EVAL14):
    """Mean PA-MPJPE in mm. pred, gt: (J,3) -> float, or (B,J,3) -> (B,).

    joints: default ``EVAL14`` (BODY_25 input); pass None to use every joint given.
    """
    _, single = _batched(pred)
    e = np.atleast_2d(pa_joint_errors(pred, gt, joints))
    return _out(e.mean(axis=1), single)


def pa_sum14(pred: np.ndarray, gt: np.ndarray, joints=EVAL14):
    """The paper's figure: the SUM over the 14 joints of the Procrustes-aligned errors, mm.

    pred, gt: (25,3) -> float or (B,25,3) -> (B,).
    """
    _, single = _batched(pred)
    e = np.atleast_2d(pa_joint_errors(pred, gt, joints))
    return _out(e.sum(axis=1), single)


def mpjpe(pred: np.ndarray, gt: np.ndarray, joints=EVAL14):
    """MPJPE without any alignment, mm: pose, scale and position together (camera frame).

    pred, gt: (25,3) -> float or (B,25,3) -> (B,).
    """
    p, single = _batched(pred)
    g, _ = _batched(gt)
    e = np.linalg.norm(_select(p, joints) - _select(g, joints), axis=-1) * 1000.0
    return _out(e.mean(axis=1), single)


def mpjpe_pelvis(pred: np.ndarray, gt: np.ndarray, joints=EVAL14, pelvis: int = MID_HIP):
    """MPJPE after pelvis alignment (translation only), mm.

    pred, gt: (25,3) -> float or (B,25,3) -> (B,); both translated so joint ``pelvis``
    (BODY_25 MidHip) is at the origin, then the mean distance over ``joints``.
    """
    pred, gt = np.asarray(pred), np.asarray(gt)
    return mpjpe(pred - pred[..., pelvis:pelvis + 1, :], gt - gt[..., pelvis:pelvis + 1, :], joints)


def _normalize(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, np.nan)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between unit vectors a, b (...,3) in degrees (arctan2: accurate near 0 and 180)."""
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    dot = (a * b).sum(axis=-1)
    return np.degrees(np.arctan2(cross, dot))


def facing_direction(joints: np.ndarray) -> np.ndarray:
    """Torso forward unit vector. joints (25,3) -> (3,), or (B,25,3) -> (B,3).

    forward = normalize(left x up): left = (LHip - RHip) + (LShoulder - RShoulder),
    up = Neck - MidHip (see module docstring; +z for SMPL's rest pose).
    """
    j, single = _batched(joints)
    left = (j[:, L_HIP] - j[:, R_HIP]) + (j[:, L_SHOULDER] - j[:, R_SHOULDER])
    up = j[:, NECK] - j[:, MID_HIP]
    f = _normalize(np.cross(left, up))
    return f[0] if single else f


def facing_error_deg(pred: np.ndarray, gt: np.ndarray):
    """Angle between predicted and true torso forward vectors, degrees in [0, 180].

    pred, gt: (25,3) -> float or (B,25,3) -> (B,).
    """
    _, single = _batched(pred)
    e = _angle_deg(np.atleast_2d(facing_direction(pred)), np.atleast_2d(facing_direction(gt)))
    return _out(e, single)


def is_flip(pred: np.ndarray, gt: np.ndarray, threshold_deg: float = 90.0):
    """Front/back flip: facing error above ``threshold_deg``. (25,3) -> bool, (B,25,3) -> (B,) bool.

    NaN input counts as not flipped here; callers count unfitted frames separately.
    """
    _, single = _batched(pred)
    e = np.atleast_1d(facing_error_deg(pred, gt))
    f = np.nan_to_num(e, nan=0.0) > threshold_deg
    return bool(f[0]) if single else f


def head_direction(joints: np.ndarray, use_ears=None) -> np.ndarray:
    """Head forward unit vector from the head landmarks. (25,3) -> (3,), (B,25,3) -> (B,3).

    left_h = LEar - REar (the eyes where an ear is NaN), fwd = Nose - mid(ears or eyes),
    result = normalize(fwd - (fwd . l) l) with l = normalize(left_h).
    use_ears: optional (B,) bool forcing ears (True) or eyes (False) per body.
    """
    j, single = _batched(joints)
    if use_ears is None:
        use_ears = np.isfinite(j[:, [L_EAR, R_EAR]]).all(axis=(1, 2))
    use_ears = np.broadcast_to(np.asarray(use_ears, bool), (len(j),))[:, None]
    lo = np.where(use_ears, j[:, L_EAR], j[:, L_EYE])
    ro = np.where(use_ears, j[:, R_EAR], j[:, R_EYE])
    left = _normalize(lo - ro)
    fwd = j[:, NOSE] - 0.5 * (lo + ro)
    fwd = fwd - (fwd * left).sum(axis=-1, keepdims=True) * left
    f = _normalize(fwd)
    return f[0] if single else f


def head_error_deg(pred: np.ndarray, gt: np.ndarray):
    """Angle between predicted and true head forward vectors (camera frame), degrees.

    pred, gt: (25,3) -> float or (B,25,3) -> (B,). Both use the ears when both have finite
    ears, else both use the eyes (the two constructions differ by a fixed tilt).
    """
    p, single = _batched(pred)
    g, _ = _batched(gt)
    ears = (np.isfinite(p[:, [L_EAR, R_EAR]]).all(axis=(1, 2))
            & np.isfinite(g[:, [L_EAR, R_EAR]]).all(axis=(1, 2)))
    e = _angle_deg(head_direction(p, ears), head_direction(g, ears))
    return _out(e, single)


def percentile(values, q: float) -> float:
    """Percentile of a 1-D sample ignoring NaN; NaN for an empty sample (never raises)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    return float(np.percentile(v, q)) if v.size else float("nan")
