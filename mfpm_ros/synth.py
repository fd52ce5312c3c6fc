"""Synthetic keypoint sequences with ground truth: the one generator behind the benchmark
(``mfpm_bench``) and the bag writer (``mfpm_make_bag``).

Nothing here needs a dataset: bodies come from the SMPL-format body model (the shipped open
model by default), motions from keyframes written here, detections from a pinhole projection
plus detector-like corruption. Everything is deterministic for a seed.

API (exact; what the bag writer uses)
-------------------------------------
``make_sequence(name, *, people=1, seconds=None, rate_hz=30.0, layout="body25", seed=0,
setting="same-model", view_deg=None, start_ns=0, config=None, model=None) -> SynthSequence``

* ``name``: one of ``SEQUENCES``: the paper's 11 actions ``ACTIONS`` (``"Forward"``,
  ``"Rolling"``, ``"Chatting"``, ``"Sitting"``, ``"Walking"``, ``"Working"``, ``"Boxing"``,
  ``"Batting"``, ``"Crouch"``, ``"Turn right"``, ``"Running"``; case-insensitive, ``_``/``-`` for
  spaces also accepted, e.g. ``"turn_right"``) or ``"demo"`` (person 1 walks and turns around a
  loop for the whole sequence; person 2 starts walking in from outside the right image border at
  4 s (in view, truncated, from about 4.8 s), stops beside the loop and stands chatting; further
  people enter 2 s apart). For an action, ``people`` > 1 puts several
  people side by side, each with its own shape, phase, heading and head motion.
* ``seconds``: default ``DEFAULT_SECONDS[name]`` (10 s for ``demo``); ``rate_hz`` frames/s.
* ``layout``: ``"body25" | "coco17" | "coco18"`` (the keypoint order is
  ``mfpm_ros.keypoints.LAYOUTS[layout]``).
* ``setting``: ``"same-model"`` (ground-truth bodies are the fitter's own model with betas,
  pose and the model's keypoint regressor; the fitter is told the true camera) or ``"mismatch"``
  (bodies the model cannot represent: per-person bone-length changes and a smooth per-vertex
  displacement outside its 10 shape components, every keypoint offset by a few cm from where the
  model's regressor puts it, and ``fit_camera`` with a focal length off by up to
  +-``MismatchConfig.focal_error``).
* ``view_deg``: camera azimuth measured from person 1's initial facing direction (0 = camera in
  front, 90 = the person's left side, 180 = behind); ``None`` draws one at random.
* ``start_ns``: stamp of frame 0 (frame i is at ``start_ns + round(i * 1e9 / rate_hz)``).
* ``config``: ``SynthConfig`` (scene, corruption, mismatch settings); ``model``: a loaded
  ``BodyModel`` (default: the open model, loaded once and cached, float64).

``SynthSequence`` fields: ``name, setting, layout, rate_hz, seed``, ``camera`` (true
intrinsics, ``PinholeCamera(fx, fy, cx, cy, width, height)`` with ``.K`` (3,3) and
``.project(points (...,3)) -> (...,2)``; 1280 x 720, f = 900 px by default), ``fit_camera`` (the intrinsics to
give the fitter / publish as ``CameraInfo``; equal to ``camera`` in same-model), ``people``
(list of ``PersonInfo(track_id, betas (10,), enter_s, action)``), ``frames`` (list of
``SynthFrame``), ``faces`` (F,3) and ``vertices(i) -> list[(V,3)]`` (the true meshes of frame i,
camera frame, same order as that frame's people; computed on demand).

``SynthFrame`` per frame (P = the people visible in that frame, in track order):

* ``index: int``, ``stamp_ns: int``, ``track_ids: list[str]`` (P,) e.g. ``["1", "2"]``
* ``keypoints (P,K,3) float64``: detections in ``layout``: x px, y px, confidence in [0, 1]
  (0 with x = y = 0 = missing, as OpenPose writes it)
* ``keypoints_clean (P,K,3)``: exact projections of the true keypoints, confidence 1 (0 when
  behind the camera); no noise, drops, swaps or truncation
* ``joints3d (P,25,3) float64``: true BODY_25 keypoints in metres, camera optical frame (x right,
  y down, z forward) -- the 3D points whose projections the detector saw
* ``smpl (P,85) float64``: ``betas(10) global_orient(3) body_pose(69) transl(3)`` in the camera
  optical frame (axis-angle, SMPL order). In ``mismatch`` these are the parameters of the body
  before its perturbation, so they do not reproduce ``joints3d`` exactly (that is the point).
* ``head_forward (P,3)``: unit vector the face points at (the head joint's rotation applied to
  the model's +z), camera frame.

A person is left out of a frame when fewer than ``SceneConfig.min_visible`` keypoints are
inside the image (walking in from outside the frame).

Motions
-------
Each action is a set of keyframes over the SMPL joints, in anatomical Euler angles per joint
(degrees, ``R = Rx(a) @ Ry(b) @ Rz(c)`` in the parent's frame; SMPL's rest frames are aligned
with the body: x = body's left, y = up, z = forward), interpolated with a Catmull-Rom spline
(C1-smooth; cyclic actions wrap), then per person: a tempo and amplitude scale, a constant
per-joint offset, a slow random wobble, and head turns (yaw/pitch of neck + head) that are
independent of the torso. Every angle is then clipped to ``JOINT_RANGES_DEG`` (normal active
ranges of motion, see there) and converted to axis-angle. The feet are put on the ground plane
every frame. Locomotion: walking and running go round a circle (so every viewpoint occurs),
Turn right turns on the spot, Forward steps forward and back. Interpretations (the paper gives
only the names; MPI-INF-3DHP's clips are not available): Forward = step and reach forward,
Rolling = arm circles with a rolling torso, Working = bent over a workbench, Batting = a
baseball swing, Crouch = squat down and up.

Detector corruption (``CorruptionConfig``)
------------------------------------------
Per keypoint: a difficulty d ~ Beta(2, 5); Gaussian noise with sd ``noise_px * H / 1000 *
(0.6 + 1.6 d)`` (5 px at 1000 px image height by default); confidence ``0.95 - 0.6 d`` (+-0.03)
so low confidence goes with large error; 1 % outliers (a 20-60 px jump, confidence <= 0.6); 3 %
random misses. Self-occlusion: face points on the far side of the head (eyes and nose once the
face turns > ~100 deg away, an ear once the head is turned past it) and limb points behind the
torso's 2D outline are missed with probability 0.6, else reported with 0.4 x confidence and
2 x noise. Per person-frame, 2 % left/right swaps of one limb group (arms, legs with feet, or
eyes + ears). Points outside the image (or behind the camera) are missing.

Not modelled: image evidence of any kind, detector errors correlated over time or between
joints beyond the swaps, systematic detector biases other than the mismatch offsets, people
occluding each other or objects occluding people, lens distortion, motion blur, clothing, and
real motion-capture statistics (the motions are eleven keyframed templates with random
variation).
"""

from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Sequence

import numpy as np

ACTIONS: tuple[str, ...] = ("Forward", "Rolling", "Chatting", "Sitting", "Walking", "Working",
                            "Boxing", "Batting", "Crouch", "Turn right", "Running")
SEQUENCES: tuple[str, ...] = ACTIONS + ("demo",)
SETTINGS: tuple[str, ...] = ("same-model", "mismatch")

SMPL_JOINTS: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hand", "right_hand")
_JIDX = {n: i for i, n in enumerate(SMPL_JOINTS)}
HEAD_JOINT = _JIDX["head"]

# ---------------------------------------------------------------------------------------------
# Configuration


@dataclass(frozen=True)
class SceneConfig:
    width: int = 1280                       # a common 720p camera
    height: int = 720
    focal_px: float = 900.0                 # ~71 deg horizontal field of view at 1280 px
    distance_m: tuple[float, float] = (3.5, 6.0)     # camera to the action's centre
    camera_height_m: tuple[float, float] = (0.9, 2.0)  # tripod to ceiling-ish mount
    person_spacing_m: float = 1.4           # side by side when people > 1
    min_visible: int = 4                    # fewer keypoints in the image = not detected


@dataclass(frozen=True)
class CorruptionConfig:
    enabled: bool = True                    # False: keypoints == keypoints_clean (in image)
    noise_px: float = 5.0                   # Gaussian sigma per coordinate at 1000 px height (issue 5)
    drop_prob: float = 0.03                 # random misses (confidence 0)
    outlier_prob: float = 0.01              # detector jumps to a wrong spot
    outlier_px: tuple[float, float] = (20.0, 60.0)   # size of a jump at 1000 px height
    swap_prob: float = 0.02                 # per person-frame: one limb pair's left/right swapped
    occlusion: bool = True                  # self-occlusion (torso, back of the head)
    occluded_drop_prob: float = 0.6         # an occluded point is missed, else low confidence


@dataclass(frozen=True)
class MismatchConfig:
    bone_scale_sd: float = 0.04             # per-segment length factor N(1, sd), clipped +-10 %
    vertex_offset_m: float = 0.008          # amplitude of a smooth per-vertex displacement
    keypoint_offset_m: float = 0.015        # sd of each keypoint's offset (per axis, joint frame)
    head_offset_m: float = 0.006            # the same for nose, eyes, ears (smaller head)
    focal_error: float = 0.15               # fit_camera focal = true * U(1 - e, 1 + e)


@dataclass(frozen=True)
class SynthConfig:
    scene: SceneConfig = field(default_factory=SceneConfig)
    corruption: CorruptionConfig = field(default_factory=CorruptionConfig)
    mismatch: MismatchConfig = field(default_factory=MismatchConfig)
    head_yaw_deg: float = 50.0              # amplitude of the independent head turns
    head_pitch_deg: float = 15.0
    shape_sd: float = 1.0                   # betas ~ N(0, sd) (unit-variance adult PCA), clipped
    shape_clip: float = 2.5


@dataclass(frozen=True)
class PinholeCamera:
    """Pinhole intrinsics in pixels (optical frame: x right, y down, z forward)."""
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @property
    def K(self) -> np.ndarray:
        """(3,3) intrinsic matrix."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def project(self, points: np.ndarray) -> np.ndarray:
        """points (...,3) metres, camera frame -> (...,2) pixels (NaN for z <= 0)."""
        p = np.asarray(points, dtype=np.float64)
        z = np.where(p[..., 2] > 1e-6, p[..., 2], np.nan)
        return np.stack([self.fx * p[..., 0] / z + self.cx, self.fy * p[..., 1] / z + self.cy], -1)


@dataclass
class PersonInfo:
    track_id: str
    betas: np.ndarray          # (10,)
    enter_s: float
    action: str


@dataclass
class SynthFrame:
    index: int
    stamp_ns: int
    track_ids: list[str]
    keypoints: np.ndarray          # (P,K,3)
    keypoints_clean: np.ndarray    # (P,K,3)
    joints3d: np.ndarray           # (P,25,3)
    smpl: np.ndarray               # (P,85)
    head_forward: np.ndarray       # (P,3)


@dataclass
class SynthSequence:
    name: str
    setting: str
    layout: str
    rate_hz: float
    seed: int
    camera: PinholeCamera
    fit_camera: PinholeCamera
    people: list[PersonInfo]
    frames: list[SynthFrame]
    faces: np.ndarray              # (F,3)
    _mesh: dict = field(default_factory=dict, repr=False)   # track_id -> (forward, params (T,...))

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self):
        return iter(self.frames)

    def vertices(self, i: int) -> list[np.ndarray]:
        """True meshes (V,3) of frame i in the camera frame, in that frame's people order.

        (In mismatch: the perturbed body's surface; the keypoint offsets are not in it.)
        """
        import torch
        out = []
        for tid in self.frames[i].track_ids:
            kf, smpl = self._mesh[tid]
            x = torch.as_tensor(smpl[i:i + 1], dtype=kf._shape_template.dtype)
            with torch.no_grad():
                v = kf.vertices(x[:, :10], x[:, 10:13], x[:, 13:82], x[:, 82:85])
            out.append(v[0].double().numpy())
        return out


# ---------------------------------------------------------------------------------------------
# Rotations (numpy, vectorised)


def _rot(axis: int, deg: np.ndarray) -> np.ndarray:
    """Rotation about a coordinate axis. deg (...,) -> (...,3,3)."""
    t = np.radians(np.asarray(deg, dtype=np.float64))
    c, s = np.cos(t), np.sin(t)
    o, z = np.ones_like(t), np.zeros_like(t)
    if axis == 0:
        m = [[o, z, z], [z, c, -s], [z, s, c]]
    elif axis == 1:
        m = [[c, z, s], [z, o, z], [-s, z, c]]
    else:
        m = [[c, -s, z], [s, c, z], [z, z, o]]
    return np.moveaxis(np.array(m), (0, 1), (-2, -1))


def euler_to_matrix(e_deg: np.ndarray) -> np.ndarray:
    """Anatomical Euler angles (...,3) degrees -> (...,3,3), R = Rx(a) @ Ry(b) @ Rz(c)."""
    e = np.asarray(e_deg, dtype=np.float64)
    return _rot(0, e[..., 0]) @ _rot(1, e[..., 1]) @ _rot(2, e[..., 2])


def axis_angle_to_matrix(aa: np.ndarray) -> np.ndarray:
    """Rodrigues. aa (...,3) radians -> (...,3,3)."""
    aa = np.asarray(aa, dtype=np.float64)
    th = np.linalg.norm(aa, axis=-1, keepdims=True)
    k = aa / np.where(th > 1e-12, th, 1.0)
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    z = np.zeros_like(kx)
    K = np.moveaxis(np.array([[z, -kz, ky], [kz, z, -kx], [-ky, kx, z]]), (0, 1), (-2, -1))
    s, c = np.sin(th)[..., None], np.cos(th)[..., None]
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def matrix_to_axis_angle(R: np.ndarray) -> np.ndarray:
    """(...,3,3) -> (...,3) radians, via a quaternion (Shepperd; stable near 0 and pi)."""
    R = np.asarray(R, dtype=np.float64)
    m = R.reshape(-1, 3, 3)
    m00, m11, m22 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    tr = m00 + m11 + m22
    # The four candidate quaternions (w, x, y, z), each well conditioned when its pivot is big.
    s0 = 2 * np.sqrt(np.maximum(tr + 1.0, 1e-12))
    s1 = 2 * np.sqrt(np.maximum(1.0 + m00 - m11 - m22, 1e-12))
    s2 = 2 * np.sqrt(np.maximum(1.0 + m11 - m00 - m22, 1e-12))
    s3 = 2 * np.sqrt(np.maximum(1.0 + m22 - m00 - m11, 1e-12))
    d21, d02, d10 = m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]
    a01, a02, a12 = m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1]
    cand = np.stack([
        np.stack([0.25 * s0, d21 / s0, d02 / s0, d10 / s0], 1),
        np.stack([d21 / s1, 0.25 * s1, a01 / s1, a02 / s1], 1),
        np.stack([d02 / s2, a01 / s2, 0.25 * s2, a12 / s2], 1),
        np.stack([d10 / s3, a02 / s3, a12 / s3, 0.25 * s3], 1)], 1)     # (N,4,4)
    choice = np.argmax(np.stack([tr, m00, m11, m22], 1), 1)
    q = cand[np.arange(len(m)), choice]
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)          # w >= 0: angle in [0, pi]
    v = q[:, 1:]
    sn = np.linalg.norm(v, axis=1)
    ang = 2 * np.arctan2(sn, q[:, 0])
    aa = v * np.where(sn > 1e-12, ang / np.where(sn > 1e-12, sn, 1.0), 2.0)[:, None]
    return aa.reshape(R.shape[:-2] + (3,))


# ---------------------------------------------------------------------------------------------
# Splines


def catmull_rom(knots: np.ndarray, values: np.ndarray, t: np.ndarray, *, period: float | None) -> np.ndarray:
    """Catmull-Rom (cardinal Hermite, tangent = central difference over the knot spacing).

    knots (n,) increasing; values (n,D); t (T,) query -> (T,D). With ``period`` the curve is
    closed (knots in [0, period), t wrapped); without it the ends are clamped.
    C1-continuous, passes through every knot: smooth joint trajectories without overshooting
    the keyframe values by more than a few degrees.
    """
    k = np.asarray(knots, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    n = len(k)
    if n == 1:
        return np.repeat(v, len(t), axis=0)
    if period is not None:
        kk = np.concatenate([k[-2:] - period, k, k[:2] + period])
        vv = np.concatenate([v[-2:], v, v[:2]])
        tq = np.mod(t - k[0], period) + k[0]
    else:
        kk = np.concatenate([[2 * k[0] - k[1]], k, [2 * k[-1] - k[-2]]])
        vv = np.concatenate([v[:1], v, v[-1:]])
        tq = np.clip(t, k[0], k[-1])
    # Segment index i such that kk[i] <= tq < kk[i+1], among the interior knots.
    # Segment i needs kk[i-1] .. kk[i+2]; the queried range is covered by i in [lo, len-3].
    lo = 1 if period is None else 2
    i = np.clip(np.searchsorted(kk, tq, side="right") - 1, lo, len(kk) - 3)
    t0, t1 = kk[i], kk[i + 1]
    h = np.where(t1 - t0 > 0, t1 - t0, 1.0)
    u = ((tq - t0) / h)[:, None]
    m0 = (vv[i + 1] - vv[i - 1]) / (kk[i + 1] - kk[i - 1])[:, None] * h[:, None]
    m1 = (vv[i + 2] - vv[i]) / (kk[i + 2] - kk[i])[:, None] * h[:, None]
    u2, u3 = u * u, u * u * u
    return ((2 * u3 - 3 * u2 + 1) * vv[i] + (u3 - 2 * u2 + u) * m0
            + (-2 * u3 + 3 * u2) * vv[i + 1] + (u3 - u2) * m1)


# ---------------------------------------------------------------------------------------------
# Anatomy

# Normal active ranges of motion, in this module's Euler convention (degrees, per axis
# (x, y, z) = (flexion/extension, twist or horizontal swing, ab/adduction)), left side; the right
# side is the mirror image (x, -y, -z). Values follow the AAOS / Norkin & White normal joint
# ranges (e.g. hip flexion 120, extension 30, abduction 45, adduction 30, rotation 45; knee
# flexion 135-140; shoulder flexion 180, extension 60; elbow flexion 145; cervical rotation
# 70-80, flexion 45-50, extension 45-60) split over the joints that share them (spine1-3; neck +
# head), narrowed a little where the SMPL T-pose rest makes the full range self-penetrating.
JOINT_RANGES_DEG: dict[str, tuple[tuple[float, float], ...]] = {
    # the hip flexes with negative x (thigh forward) in SMPL's frame
    "left_hip": ((-120, 30), (-40, 40), (-25, 45)),
    "left_knee": ((0, 140), (-5, 5), (-5, 5)),
    "left_ankle": ((-20, 45), (-15, 15), (-20, 20)),
    "left_foot": ((-30, 15), (-5, 5), (-5, 5)),
    "spine1": ((-15, 35), (-15, 15), (-15, 15)),
    "spine2": ((-10, 25), (-15, 15), (-12, 12)),
    "spine3": ((-10, 25), (-15, 15), (-12, 12)),
    "neck": ((-25, 25), (-35, 35), (-20, 20)),
    "head": ((-25, 30), (-45, 45), (-20, 20)),
    "left_collar": ((-10, 10), (-15, 15), (-10, 25)),
    # shoulder from the T-pose: z < 0 lowers the arm, y < 0 swings it forward, x < 0 raises a
    # hanging arm forward
    "left_shoulder": ((-120, 50), (-110, 35), (-85, 70)),
    "left_elbow": ((-60, 60), (-145, 0), (-5, 5)),
    "left_wrist": ((-30, 30), (-30, 30), (-40, 40)),
    "left_hand": ((-10, 10), (-10, 10), (-10, 10)),
}
_ROOT_RANGE = ((-60, 60), (-180, 180), (-30, 30))


def _mirror(e: np.ndarray) -> np.ndarray:
    """Mirror anatomical Euler angles across the sagittal plane: (a, b, c) -> (a, -b, -c)."""
    return e * np.array([1.0, -1.0, -1.0])


def joint_range(name: str) -> np.ndarray:
    """(3,2) [lo, hi] degrees per Euler axis for an SMPL joint name (right side mirrored)."""
    if name in JOINT_RANGES_DEG:
        return np.array(JOINT_RANGES_DEG[name], dtype=np.float64)
    if name.startswith("right_"):
        r = np.array(JOINT_RANGES_DEG["left_" + name[6:]], dtype=np.float64)
        r[1:] = -r[1:, ::-1]
        return r
    raise KeyError(name)


# ---------------------------------------------------------------------------------------------
# Actions: keyframes. Keys: plain SMPL joint name (one joint), "S:x" (left_x as written, right_x
# mirrored, same phase), "L:x" (left_x as written, right_x mirrored half a period later: gait),
# "root" (pelvis Euler added to the heading). Joints not keyed anywhere stay at STAND.

STAND = {"S:shoulder": (0, 0, -72), "S:elbow": (0, -12, 0), "S:knee": (3, 0, 0),
         "S:hip": (-2, 0, 2)}


@dataclass(frozen=True)
class Action:
    name: str
    period_s: float
    cyclic: bool
    keys: tuple                      # ((phase in [0,1), {key: (x,y,z) deg}), ...)
    locomotion: str = "none"        # none | circle | turn | forward
    speed_mps: float = 0.0           # circle speed, or forward excursion amplitude (m)
    turn_dps: float = 0.0            # turn rate (deg/s, negative = to the right)
    head_scale: float = 1.0          # head-turn amplitude factor
    default_seconds: float = 4.0


def _walk_keys(hip, knee, ankle, arm, elbow, lean, twist):
    """Gait cycle keyframes for the left limbs (right mirrored half a cycle later)."""
    return (
        (0.00, {"L:hip": (hip[0], 0, 2), "L:knee": (knee[0], 0, 0), "L:ankle": (ankle[0], 0, 0),
                "L:shoulder": (arm[1], 0, -75), "L:elbow": (0, elbow[0], 0),
                "spine1": (lean, -twist, 0), "root": (0, twist, 0)}),
        (0.15, {"L:hip": (hip[1], 0, 2), "L:knee": (knee[1], 0, 0), "L:ankle": (ankle[1], 0, 0)}),
        (0.40, {"L:hip": (hip[2], 0, 2), "L:knee": (knee[2], 0, 0), "L:ankle": (ankle[2], 0, 0)}),
        (0.55, {"L:hip": (hip[3], 0, 2), "L:knee": (knee[3], 0, 0), "L:ankle": (ankle[3], 0, 0),
                "L:shoulder": (arm[0], 0, -75), "L:elbow": (0, elbow[1], 0)}),
        (0.75, {"L:hip": (hip[4], 0, 2), "L:knee": (knee[4], 0, 0), "L:ankle": (ankle[4], 0, 0)}),
        (0.50, {"spine1": (lean, twist, 0), "root": (0, -twist, 0)}),
        (0.90, {"L:hip": (hip[5], 0, 2), "L:knee": (knee[5], 0, 0), "L:ankle": (ankle[5], 0, 0)}),
    )


ACTION_SPECS: dict[str, Action] = {a.name: a for a in (
    Action("Walking", 1.1, True, _walk_keys(
        hip=(-25, -20, 8, 12, -20, -30), knee=(5, 18, 5, 35, 62, 25),
        ankle=(-5, 8, -8, 10, 0, -5), arm=(-20, 15), elbow=(-15, -30), lean=3, twist=6),
        locomotion="circle", speed_mps=1.1, default_seconds=6.0),
    Action("Running", 0.7, True, _walk_keys(
        hip=(-40, -30, 10, 20, -35, -50), knee=(15, 35, 20, 60, 110, 60),
        ankle=(-5, 10, -10, 25, 5, -5), arm=(-40, 30), elbow=(-85, -100), lean=12, twist=10),
        locomotion="circle", speed_mps=2.8, default_seconds=4.0),
    Action("Forward", 4.0, True, (
        (0.00, {"S:hip": (-2, 0, 2), "S:knee": (3, 0, 0), "spine1": (0, 0, 0), "spine2": (0, 0, 0),
                "S:shoulder": (0, 0, -72), "S:elbow": (0, -12, 0), "left_hip": (-2, 0, 2),
                "right_hip": (-2, 0, -2)}),
        (0.30, {"left_hip": (-35, 0, 3), "left_knee": (30, 0, 0), "right_hip": (10, 0, -3),
                "spine1": (15, 0, 0), "spine2": (10, 0, 0), "S:shoulder": (0, -80, -20),
                "S:elbow": (0, -15, 0)}),
        (0.50, {"left_hip": (-40, 0, 3), "left_knee": (35, 0, 0), "right_hip": (12, 0, -3),
                "spine1": (25, 0, 0), "spine2": (15, 0, 0), "S:shoulder": (0, -90, -5),
                "S:elbow": (0, -5, 0)}),
        (0.75, {"left_hip": (-10, 0, 2), "left_knee": (10, 0, 0), "right_hip": (0, 0, -2),
                "spine1": (5, 0, 0), "spine2": (3, 0, 0), "S:shoulder": (0, -30, -60),
                "S:elbow": (0, -30, 0)}),
    ), locomotion="forward", speed_mps=0.35, default_seconds=4.0),
    Action("Rolling", 2.4, True, (
        (0.00, {"S:shoulder": (0, -70, -40), "spine1": (8, 0, 10), "spine2": (4, 0, 6),
                "root": (0, 0, -4), "S:elbow": (0, -5, 0)}),
        (0.25, {"S:shoulder": (0, -55, 35), "spine1": (-5, 0, 0), "spine2": (-3, 0, 0),
                "root": (3, 0, 0), "S:elbow": (0, -5, 0)}),
        (0.50, {"S:shoulder": (0, 0, 60), "spine1": (8, 0, -10), "spine2": (4, 0, -6),
                "root": (0, 0, 4), "S:elbow": (0, -5, 0)}),
        (0.75, {"S:shoulder": (0, 30, -25), "spine1": (15, 0, 0), "spine2": (8, 0, 0),
                "root": (-3, 0, 0), "S:elbow": (0, -10, 0)}),
    ), default_seconds=4.0),
    Action("Chatting", 6.0, True, (
        (0.00, {"right_shoulder": (0, 0, 70), "right_elbow": (0, 15, 0), "root": (0, 0, 0),
                "left_shoulder": (0, 0, -70), "left_elbow": (0, -15, 0), "left_hip": (-2, 0, 2)}),
        (0.20, {"right_shoulder": (-40, 10, 60), "right_elbow": (0, 80, 0), "root": (0, 12, 2),
                "left_hip": (-5, 0, 6)}),
        (0.40, {"right_shoulder": (-30, -20, 50), "right_elbow": (0, 60, 0),
                "left_shoulder": (-30, -15, -55), "left_elbow": (0, -70, 0), "root": (0, 0, 0)}),
        (0.60, {"right_shoulder": (0, 0, 72), "right_elbow": (0, 20, 0),
                "left_shoulder": (-45, -10, -55), "left_elbow": (0, -90, 0), "root": (0, -15, -2),
                "right_hip": (-5, 0, -6)}),
        (0.80, {"left_shoulder": (0, 0, -72), "left_elbow": (0, -15, 0), "root": (0, -5, 0),
                "right_shoulder": (-20, 0, 60), "right_elbow": (0, 100, 0)}),
    ), head_scale=1.3, default_seconds=6.0),
    Action("Sitting", 8.0, True, (
        (0.00, {"S:hip": (-88, 0, 6), "S:knee": (88, 0, 0), "S:ankle": (-5, 0, 0),
                "S:shoulder": (-35, -10, -68), "S:elbow": (0, -55, 0), "spine1": (-5, 0, 0)}),
        (0.25, {"left_knee": (70, 0, 0), "right_knee": (100, 0, 0), "spine1": (10, 0, 0),
                "spine2": (5, 5, 0), "left_shoulder": (-50, -20, -60), "left_elbow": (0, -80, 0)}),
        (0.50, {"S:hip": (-95, 0, 10), "S:knee": (95, 0, 0), "spine1": (20, 0, 0),
                "spine2": (10, 0, 0), "S:shoulder": (-45, -15, -65), "S:elbow": (0, -75, 0)}),
        (0.75, {"left_knee": (95, 0, 0), "right_knee": (65, 0, 0), "spine1": (0, 0, 5),
                "spine2": (0, -8, 0), "right_shoulder": (-60, 15, 55),
                "right_elbow": (0, 100, 0)}),
    ), default_seconds=5.0),
    Action("Working", 5.0, True, (
        (0.00, {"spine1": (18, 0, 0), "spine2": (10, 0, 0), "neck": (15, 0, 0),
                "S:shoulder": (-40, -25, -55), "S:elbow": (0, -70, 0), "S:hip": (-8, 0, 3),
                "S:knee": (8, 0, 0)}),
        (0.30, {"left_shoulder": (-55, -40, -45), "left_elbow": (0, -45, 0),
                "spine2": (10, 8, 0), "root": (0, 5, 0)}),
        (0.55, {"S:shoulder": (-40, -25, -55), "S:elbow": (0, -80, 0), "spine2": (12, 0, 0)}),
        (0.80, {"right_shoulder": (-55, 40, 45), "right_elbow": (0, 45, 0),
                "spine2": (10, -8, 0), "root": (0, -5, 0)}),
    ), head_scale=0.8, default_seconds=5.0),
    Action("Boxing", 2.0, True, (
        (0.00, {"left_hip": (-20, 0, 4), "right_hip": (10, 0, -6), "S:knee": (20, 0, 0),
                "S:shoulder": (-55, -10, -60), "S:elbow": (0, -115, 0), "spine2": (5, 0, 0),
                "root": (0, 20, 0)}),
        (0.20, {"left_shoulder": (-10, -85, -10), "left_elbow": (0, -10, 0), "root": (0, 10, 0),
                "spine2": (5, 10, 0)}),
        (0.40, {"S:shoulder": (-55, -10, -60), "S:elbow": (0, -115, 0), "root": (0, 20, 0),
                "spine2": (5, 0, 0)}),
        (0.60, {"right_shoulder": (-10, 85, 10), "right_elbow": (0, 10, 0), "root": (0, -5, 0),
                "spine2": (5, -15, 0), "right_hip": (15, 0, -6)}),
        (0.80, {"S:shoulder": (-55, -10, -60), "S:elbow": (0, -115, 0), "root": (0, 15, 0),
                "spine2": (5, 0, 0)}),
    ), default_seconds=4.0),
    Action("Batting", 3.0, True, (
        (0.00, {"S:hip": (-15, 0, 12), "S:knee": (20, 0, 0), "spine1": (10, -12, 0),
                "spine2": (5, -12, 0), "spine3": (0, -10, 0), "left_shoulder": (0, -95, -25),
                "left_elbow": (0, -20, 0), "right_shoulder": (-20, 30, 55),
                "right_elbow": (0, 100, 0), "root": (0, -10, 0)}),
        (0.35, {"spine1": (12, -15, 0), "spine2": (5, -15, 0), "spine3": (0, -12, 0),
                "root": (0, -15, 0), "right_shoulder": (-30, 40, 45), "right_elbow": (0, 110, 0)}),
        (0.50, {"spine1": (10, 5, 0), "spine2": (5, 5, 0), "spine3": (0, 5, 0),
                "left_shoulder": (0, -85, -10), "left_elbow": (0, -5, 0),
                "right_shoulder": (0, 80, 10), "right_elbow": (0, 40, 0), "root": (0, 10, 0)}),
        (0.65, {"spine1": (5, 15, 0), "spine2": (3, 15, 0), "spine3": (0, 12, 0),
                "left_shoulder": (0, -30, 20), "left_elbow": (0, -70, 0),
                "right_shoulder": (0, 100, 0), "right_elbow": (0, 30, 0), "root": (0, 35, 0),
                "right_hip": (5, -20, -5)}),
        (0.85, {"spine1": (8, 0, 0), "spine2": (4, 0, 0), "spine3": (0, 0, 0),
                "S:shoulder": (-20, -20, -60), "S:elbow": (0, -40, 0), "root": (0, 5, 0)}),
    ), default_seconds=4.5),
    Action("Crouch", 4.0, True, (
        (0.00, {"S:hip": (-5, 0, 5), "S:knee": (5, 0, 0), "S:ankle": (0, 0, 0),
                "spine1": (0, 0, 0), "S:shoulder": (0, 0, -70), "S:elbow": (0, -10, 0)}),
        (0.40, {"S:hip": (-105, 0, 15), "S:knee": (125, 0, 0), "S:ankle": (-20, 0, 0),
                "spine1": (25, 0, 0), "spine2": (10, 0, 0), "S:shoulder": (0, -80, -15),
                "S:elbow": (0, -20, 0)}),
        (0.60, {"S:hip": (-105, 0, 15), "S:knee": (125, 0, 0), "S:ankle": (-20, 0, 0),
                "spine1": (28, 0, 0), "spine2": (12, 0, 0), "S:shoulder": (-10, -70, -25),
                "S:elbow": (0, -40, 0)}),
    ), default_seconds=4.0),
    Action("Turn right", 0.9, True, (
        (0.00, {"L:hip": (-12, 0, 4), "L:knee": (10, 0, 0), "L:shoulder": (-8, 0, -72),
                "spine2": (0, -8, 0)}),
        (0.25, {"L:hip": (-15, 0, 4), "L:knee": (35, 0, 0)}),
        (0.50, {"L:hip": (5, 0, 4), "L:knee": (5, 0, 0), "L:shoulder": (8, 0, -72),
                "spine2": (0, -8, 0)}),
        (0.75, {"L:hip": (0, 0, 4), "L:knee": (8, 0, 0)}),
    ), locomotion="turn", turn_dps=-75.0, head_scale=0.8, default_seconds=4.0),
)}

DEFAULT_SECONDS: dict[str, float] = {**{a: s.default_seconds for a, s in ACTION_SPECS.items()},
                                     "demo": 10.0}


def canonical_name(name: str) -> str:
    """'turn_right' / 'TURN-RIGHT' / 'Turn right' -> 'Turn right'; raises ValueError if unknown."""
    key = name.strip().lower().replace("_", " ").replace("-", " ")
    for s in SEQUENCES:
        if s.lower() == key:
            return s
    raise ValueError(f"unknown sequence '{name}'; choose from {', '.join(SEQUENCES)}")


def action_slug(name: str) -> str:
    """'Turn right' -> 'turn_right' (for file names and JSON keys that must not hold spaces)."""
    return canonical_name(name).lower().replace(" ", "_")


def _expand_keys(action: Action) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Keyframes -> per joint name (incl. 'root'): (knots (n,) phase, values (n,3) deg)."""
    per: dict[str, dict[float, np.ndarray]] = {}

    def put(joint, phase, val):
        per.setdefault(joint, {})[round(phase % 1.0, 6)] = np.asarray(val, dtype=np.float64)

    for phase, d in action.keys:
        for key, val in d.items():
            val = np.asarray(val, dtype=np.float64)
            if key.startswith("S:"):
                put("left_" + key[2:], phase, val)
                put("right_" + key[2:], phase, _mirror(val))
            elif key.startswith("L:"):
                put("left_" + key[2:], phase, val)
                put("right_" + key[2:], phase + 0.5, _mirror(val))
            else:
                put(key, phase, val)
    for key, val in STAND.items():      # unkeyed joints hold the standing pose
        side = key[2:]
        for j, v in (("left_" + side, np.asarray(val, float)),
                     ("right_" + side, _mirror(np.asarray(val, float)))):
            per.setdefault(j, {0.0: v})
    out = {}
    for j, d in per.items():
        ph = np.array(sorted(d))
        out[j] = (ph, np.stack([d[p] for p in ph]))
    return out


def _smooth_noise(rng: np.random.Generator, t: np.ndarray, dims: int, sd: float,
                  every_s: float) -> np.ndarray:
    """A slow random curve: Catmull-Rom through N(0, sd) keys every ``every_s``. -> (T,dims)."""
    t0, t1 = float(t.min()), float(t.max())
    n = max(2, int(np.ceil((t1 - t0) / every_s)) + 2)
    knots = t0 + every_s * (np.arange(n) - 0.5)
    return catmull_rom(knots, rng.normal(0.0, sd, (n, dims)), t, period=None)


def action_pose(action: Action, t: np.ndarray, rng: np.random.Generator,
                cfg: SynthConfig, variation: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Joint angles of one person doing ``action`` at times t (T,) s.

    Returns (euler (T,24,3) deg, anatomically clipped, index 0 = root lean/yaw added to the
    heading, and head_turn (T,2) yaw, pitch deg of the independent head motion).
    """
    keys = _expand_keys(action)
    T = len(t)
    tempo = rng.uniform(0.9, 1.1) if variation else 1.0
    amp = rng.uniform(0.85, 1.15) if variation else 1.0
    phase0 = rng.uniform(0, 1) if variation else 0.0
    phase = (t / (action.period_s / tempo) + phase0)
    euler = np.zeros((T, 24, 3))
    for j, (knots, vals) in keys.items():
        idx = 0 if j == "root" else _JIDX[j]
        if action.cyclic:
            euler[:, idx] = catmull_rom(knots, vals, phase, period=1.0)
        else:
            euler[:, idx] = catmull_rom(knots, vals, np.clip(phase, 0, 1), period=None)
    euler *= amp
    if variation:
        # A constant personal style plus a slow wobble: no two people move alike, and the
        # motion never repeats exactly (a fitter cannot memorise it).
        euler[:, 1:] += rng.normal(0.0, 3.0, (1, 23, 3))
        euler[:, 1:] += _smooth_noise(rng, t, 23 * 3, 2.5, 1.2).reshape(T, 23, 3)
    # Head turns independent of the torso (issue 5): yaw and pitch keys every ~1.5 s, 40 % of
    # it in the neck and 60 % in the head, as the cervical spine shares a turn.
    if variation:
        yaw = _smooth_noise(rng, t, 1, cfg.head_yaw_deg * action.head_scale * 0.6, 1.5)[:, 0]
        pitch = _smooth_noise(rng, t, 1, cfg.head_pitch_deg * 0.6, 1.7)[:, 0]
    else:
        yaw = pitch = np.zeros(T)
    yaw = np.clip(yaw, -75, 75)
    pitch = np.clip(pitch, -35, 35)
    euler[:, _JIDX["neck"], 1] += 0.4 * yaw
    euler[:, _JIDX["head"], 1] += 0.6 * yaw
    euler[:, _JIDX["neck"], 0] += 0.4 * pitch
    euler[:, _JIDX["head"], 0] += 0.6 * pitch
    for j in range(1, 24):
        r = joint_range(SMPL_JOINTS[j])
        euler[:, j] = np.clip(euler[:, j], r[:, 0], r[:, 1])
    rr = np.array(_ROOT_RANGE, dtype=np.float64)
    euler[:, 0] = np.clip(euler[:, 0], rr[:, 0], rr[:, 1])
    return euler, np.stack([yaw, pitch], 1)


def _path(action: Action, t: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Ground-plane trajectory. Returns (heading (T,) deg, offset (T,2) metres x, z) relative to
    the person's start heading 0 (facing +z) and its action centre."""
    T = len(t)
    if action.locomotion == "circle":
        # Constant speed v on a circle of radius r, turning one way: heading psi = sign w t,
        # position = integral of v (sin psi, cos psi) dt, re-centred on the circle's centre so
        # the camera aims at the middle of the walk. Every viewpoint occurs once per lap.
        radius = rng.uniform(1.2, 1.8)
        sign = float(rng.choice([-1.0, 1.0]))
        w = action.speed_mps / radius
        psi = sign * w * t
        pos = np.stack([sign * radius * (1.0 - np.cos(w * t)), radius * np.sin(w * t)], 1)
        return np.degrees(psi), pos - np.array([sign * radius, 0.0])
    if action.locomotion == "turn":
        rate = action.turn_dps * rng.uniform(0.8, 1.2)
        return rate * t, np.zeros((T, 2))
    if action.locomotion == "forward":
        period = action.period_s
        step = action.speed_mps * np.sin(2 * np.pi * t / period) ** 2
        return np.zeros(T), np.stack([np.zeros(T), step], 1)
    return np.zeros(T), np.zeros((T, 2))


# ---------------------------------------------------------------------------------------------
# Model plumbing


@lru_cache(maxsize=4)
def _default_model():
    import torch
    from mfpm_ros.body_model import load_body_model
    return load_body_model(None, num_betas=10, dtype=torch.float64)


def _regressor(model, layout: str) -> np.ndarray:
    from mfpm_ros.keypoints import keypoint_regressor
    return keypoint_regressor(model, layout).double().cpu().numpy()


def _layout_names(layout: str) -> tuple[str, ...]:
    from mfpm_ros.keypoints import LAYOUTS
    if layout not in LAYOUTS:
        raise ValueError(f"unknown layout '{layout}'; choose from {', '.join(LAYOUTS)}")
    return tuple(LAYOUTS[layout])


def _dominant_joint_of_landmarks(model, names: Sequence[str]) -> np.ndarray:
    """For each landmark, the joint that moves it most (largest blended skinning weight). (L,)"""
    w = model.lbs_weights.double().cpu().numpy()
    out = []
    for n in names:
        vid, vw = model.landmarks[n]
        out.append(int(np.argmax((np.asarray(vw)[:, None] * w[np.asarray(vid)]).sum(0))))
    return np.array(out, dtype=np.int64)


def _perturbed_model(model, rng: np.random.Generator, mcfg: MismatchConfig, betas: np.ndarray):
    """A body the model's 10 shape components cannot express: bone-length changes (vertices
    follow their joints through the skinning weights) plus a smooth random displacement field.
    Returns a BodyModel with a new v_template (same J_regressor: the joints follow the mesh)."""
    import torch
    v = model.v_template.double().cpu().numpy()
    sd = model.shapedirs.double().cpu().numpy()
    shaped = v + np.einsum("vcb,b->vc", sd, betas)
    jr = model.J_regressor.double().cpu().numpy()
    J = jr @ shaped                                      # (24,3) rest joints of this shape
    parents = model.parents.cpu().numpy()
    w = model.lbs_weights.double().cpu().numpy()
    scale = np.clip(rng.normal(1.0, mcfg.bone_scale_sd, 24), 0.9, 1.1)
    delta = np.zeros((24, 3))
    for j in range(1, 24):                               # parents precede children in SMPL
        p = parents[j]
        delta[j] = delta[p] + (scale[j] - 1.0) * (J[j] - J[p])
    disp = w @ delta
    # Smooth displacement: a few random plane waves over the rest body (wavelength 0.3-1 m).
    k = rng.normal(size=(6, 3))
    k *= (2 * np.pi / rng.uniform(0.3, 1.0, (6, 1))) / np.linalg.norm(k, axis=1, keepdims=True)
    amp = rng.normal(0.0, mcfg.vertex_offset_m / np.sqrt(6), (6, 3))
    ph = rng.uniform(0, 2 * np.pi, 6)
    disp += np.sin(shaped @ k.T + ph) @ amp
    new_v = torch.as_tensor(v + disp, dtype=model.v_template.dtype)
    return dataclasses.replace(model, v_template=new_v)


def _camera_pose(rng: np.random.Generator, scene: SceneConfig, view_deg: float, centre: np.ndarray,
                 extent: float) -> tuple[np.ndarray, np.ndarray]:
    """World->camera rotation R (3,3) and camera centre c (3,) in the world (y up).

    The camera sits at azimuth view_deg from +z (the start facing direction) around ``centre``
    (x, z ground point), at a random height, looking at the centre at 0.95 m.
    """
    d = rng.uniform(*scene.distance_m) + extent
    h = rng.uniform(*scene.camera_height_m)
    a = np.radians(view_deg)
    c = np.array([centre[0] + d * np.sin(a), h, centre[1] + d * np.cos(a)])
    target = np.array([centre[0], 0.95, centre[1]])
    z = target - c
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 1.0, 0.0])                     # image right (see module notes)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)                                   # image down
    return np.stack([x, y, z]), c


# ---------------------------------------------------------------------------------------------
# Detector corruption


def _torso_occlusion(kp2d: np.ndarray, depth: np.ndarray, names: Sequence[str]) -> np.ndarray:
    """(K,) bool: limb points behind the torso (deeper than it and inside its 2D outline)."""
    ids = [names.index(n) for n in ("left_shoulder", "right_shoulder", "right_hip", "left_hip")]
    quad = kp2d[ids]
    if not np.isfinite(quad).all():
        return np.zeros(len(names), bool)
    centre = quad.mean(axis=0)
    quad = centre + 1.15 * (quad - centre)               # a body is wider than its joints
    tdepth = depth[ids].mean()
    inside = np.ones(len(names), bool)
    # Inside a convex quad: same side of all four edges (either orientation).
    signs = []
    for a in range(4):
        p, q = quad[a], quad[(a + 1) % 4]
        signs.append((q[0] - p[0]) * (kp2d[:, 1] - p[1]) - (q[1] - p[1]) * (kp2d[:, 0] - p[0]))
    signs = np.stack(signs, 1)
    inside = (signs >= 0).all(1) | (signs <= 0).all(1)
    behind = depth > tdepth + 0.06
    torso = np.isin(np.arange(len(names)), ids)
    return inside & behind & ~torso


def _head_occlusion(names: Sequence[str], head_fwd: np.ndarray, head_left: np.ndarray,
                    to_cam: np.ndarray) -> np.ndarray:
    """(K,) bool: face points on the far side of the head from the camera."""
    occ = np.zeros(len(names), bool)
    facing = float(head_fwd @ to_cam)
    side = float(head_left @ to_cam)
    for i, n in enumerate(names):
        if n in ("nose", "left_eye", "right_eye"):
            # Eyes and nose vanish once the face turns more than ~100 deg away.
            occ[i] = facing < -0.17 or (n == "left_eye" and side < -0.8) or (n == "right_eye" and side > 0.8)
        elif n == "left_ear":
            occ[i] = side < -0.25
        elif n == "right_ear":
            occ[i] = side > 0.25
    return occ


_SWAP_GROUPS = (("shoulder", "elbow", "wrist"), ("hip", "knee", "ankle", "big_toe", "small_toe", "heel"),
                ("eye", "ear"))


def corrupt(clean: np.ndarray, occluded: np.ndarray, camera: PinholeCamera, names: Sequence[str],
            rng: np.random.Generator, cfg: CorruptionConfig) -> np.ndarray:
    """Detector-like corruption of one person's clean keypoints.

    clean (K,3) px (confidence 1, 0 behind the camera); occluded (K,) bool; returns (K,3).
    Noise scales with the image height (``noise_px`` is at 1000 px). Confidence falls as the
    point's noise grows, like a detector's heatmap peak does. Points outside the image are
    missing (0, 0, 0), as OpenPose reports them.
    """
    K = len(names)
    out = clean.copy()
    if not cfg.enabled:
        inside = ((out[:, 0] >= 0) & (out[:, 0] < camera.width) & (out[:, 1] >= 0)
                  & (out[:, 1] < camera.height) & (out[:, 2] > 0))
        out[~inside] = 0.0
        return out
    scale = camera.height / 1000.0
    sigma = cfg.noise_px * scale
    difficulty = rng.beta(2.0, 5.0, K)                  # most points easy, a tail of hard ones
    sd = sigma * (0.6 + 1.6 * difficulty)
    conf = np.clip(0.95 - 0.6 * difficulty + rng.normal(0.0, 0.03, K), 0.05, 1.0)
    if cfg.occlusion:
        sd = np.where(occluded, 2.0 * sd, sd)
        conf = np.where(occluded, 0.4 * conf, conf)
    out[:, :2] += rng.normal(0.0, 1.0, (K, 2)) * sd[:, None]
    jump = rng.random(K) < cfg.outlier_prob
    if jump.any():
        ang = rng.uniform(0, 2 * np.pi, K)
        mag = rng.uniform(*cfg.outlier_px, K) * scale
        out[jump, 0] += (mag * np.cos(ang))[jump]
        out[jump, 1] += (mag * np.sin(ang))[jump]
        conf = np.where(jump, np.minimum(conf, rng.uniform(0.2, 0.6, K)), conf)
    out[:, 2] = conf
    # A detector sees neither a point outside the image nor one behind the camera.
    seen = ((clean[:, 0] >= 0) & (clean[:, 0] < camera.width) & (clean[:, 1] >= 0)
            & (clean[:, 1] < camera.height) & (clean[:, 2] > 0))
    drop = rng.random(K) < cfg.drop_prob
    if cfg.occlusion:
        drop |= occluded & (rng.random(K) < cfg.occluded_drop_prob)
    if rng.random() < cfg.swap_prob:
        # Left/right confusion of one limb group (the whole group, as detectors do).
        group = _SWAP_GROUPS[rng.integers(len(_SWAP_GROUPS))]
        for part in group:
            if f"left_{part}" in names and f"right_{part}" in names:
                a, b = names.index(f"left_{part}"), names.index(f"right_{part}")
                out[[a, b]] = out[[b, a]]
                drop[[a, b]] = drop[[b, a]]
                seen[[a, b]] = seen[[b, a]]
    inside = ((out[:, 0] >= 0) & (out[:, 0] < camera.width) & (out[:, 1] >= 0)
              & (out[:, 1] < camera.height))
    out[drop | ~inside | ~seen] = 0.0
    return out


# ---------------------------------------------------------------------------------------------
# Sequences


def _rng(seed: int, *stream) -> np.random.Generator:
    """Independent stream per (seed, purpose...): adding a person never changes another's draw."""
    words = [int(seed) & 0xFFFFFFFF]
    for s in stream:
        words.append(zlib.crc32(str(s).encode()) if not isinstance(s, (int, np.integer)) else int(s) & 0xFFFFFFFF)
    return np.random.default_rng(np.random.SeedSequence(words))


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _person_motion(seq_name: str, action_name: str, person: int, t: np.ndarray, seed: int,
                   cfg: SynthConfig, enter_s: float, entry: np.ndarray | None,
                   final_heading: float):
    """Per-frame world motion of one person.

    Returns (euler (T,24,3) deg, heading (T,) deg, ground xz (T,2) m relative to its slot).
    ``entry`` (2,) xz start offset from the slot for a person who walks in (demo), else None;
    such a person ends up facing ``final_heading`` deg.
    """
    rng = _rng(seed, seq_name, person, "motion")
    action = ACTION_SPECS[action_name]
    if entry is None:
        euler, _ = action_pose(action, t, rng, cfg)
        heading, pos = _path(action, t, rng)
        heading = heading + (rng.uniform(-25, 25) if person > 0 else 0.0)
        return euler, heading, pos
    # Walk in along a straight line, then blend into the standing action and turn.
    walk, _ = action_pose(ACTION_SPECS["Walking"], t, _rng(seed, seq_name, person, "walk"), cfg)
    stay, _ = action_pose(action, t, rng, cfg)
    dur = 3.5
    w = _smoothstep((t - enter_s - dur + 0.5) / 1.0)
    euler = (1 - w)[:, None, None] * walk + w[:, None, None] * stay
    # Walk in at full speed and slow down to a stop (ease-out): the entrant crosses the image
    # border soon after entering the scene.
    u = np.clip((t - enter_s) / dur, 0.0, 1.0)
    pos = ((1 - u) ** 2)[:, None] * entry[None]
    walk_heading = np.degrees(np.arctan2(-entry[0], -entry[1]))
    turn = (final_heading - walk_heading + 180.0) % 360.0 - 180.0     # the short way round
    return euler, walk_heading + w * turn, pos


def make_sequence(name: str, *, people: int = 1, seconds: float | None = None,
                  rate_hz: float = 30.0, layout: str = "body25", seed: int = 0,
                  setting: str = "same-model", view_deg: float | None = None,
                  start_ns: int = 0, config: SynthConfig | None = None,
                  model=None) -> SynthSequence:
    """Generate one sequence (see the module docstring for every field)."""
    import torch
    from mfpm_ros.forward import KeypointForward

    name = canonical_name(name)
    if setting not in SETTINGS:
        raise ValueError(f"unknown setting '{setting}'; choose from {', '.join(SETTINGS)}")
    if people < 1:
        raise ValueError("people must be at least 1")
    if rate_hz <= 0:
        raise ValueError("rate_hz must be positive")
    cfg = config or SynthConfig()
    scene = cfg.scene
    model = model if model is not None else _default_model()
    names = _layout_names(layout)
    seconds = DEFAULT_SECONDS[name] if seconds is None else float(seconds)
    n_frames = max(1, int(round(seconds * rate_hz)))
    t = np.arange(n_frames) / rate_hz
    demo = name == "demo"
    mismatch = setting == "mismatch"
    srng = _rng(seed, name, "scene")
    drawn_view = float(srng.uniform(0, 360))
    view_deg = drawn_view if view_deg is None else float(view_deg)
    focal_factor = srng.uniform(1 - cfg.mismatch.focal_error, 1 + cfg.mismatch.focal_error)

    # One forward for the landmark order the regressor columns use ([24 joints; landmarks]).
    kf_ref = KeypointForward(model)
    lm_names = tuple(kf_ref.landmark_names)
    reg = _regressor(model, layout)                       # (K, 24+L)
    reg25 = _regressor(model, "body25")                   # (25, 24+L)
    lm_joint = _dominant_joint_of_landmarks(model, lm_names)
    head_lm = np.isin(np.array(lm_names), ["nose", "left_eye", "right_eye", "left_ear", "right_ear"])

    # Camera: true intrinsics, and what the fitter is told.
    cam = PinholeCamera(scene.focal_px, scene.focal_px, scene.width / 2.0, scene.height / 2.0,
                        scene.width, scene.height)
    fit_cam = cam
    if mismatch:
        fit_cam = dataclasses.replace(cam, fx=cam.fx * focal_factor, fy=cam.fy * focal_factor)

    # Where people stand (world y up; person 1 starts facing +z at the origin's action centre).
    # Extra camera distance so that everyone stays in view: a walking loop reaches 1.8 m
    # from its centre, side-by-side loops are 3 m apart.
    if demo:
        extent = 1.8
    elif ACTION_SPECS[name].locomotion == "circle":
        extent = 1.8 + 1.6 * (people - 1)
    else:
        extent = 0.6 * (people - 1)
    R_cw, c_w = _camera_pose(srng, scene, view_deg, np.zeros(2), extent)
    across = R_cw[0][[0, 2]] / np.linalg.norm(R_cw[0][[0, 2]])       # image right, on the ground
    toward = -R_cw[2][[0, 2]] / np.linalg.norm(R_cw[2][[0, 2]])      # towards the camera
    slots, enters, entries, actions = [], [], [], []
    for p in range(people):
        if demo:
            actions.append("Walking" if p == 0 else "Chatting")
            if p == 0:
                slots.append(np.zeros(2)); enters.append(0.0); entries.append(None)
            else:
                # Entrants stand to the right of the walking loop, walk in from outside the
                # right image border (truncated keypoints on the way in).
                slots.append((2.3 + 0.9 * (p - 1)) * across + 0.5 * toward)
                enters.append(4.0 + 2.0 * (p - 1))
                entries.append(across * 3.0 + srng.normal(0, 0.2, 2))
        else:
            actions.append(name)
            spacing = scene.person_spacing_m * (2.2 if ACTION_SPECS[name].locomotion == "circle" else 1.0)
            slots.append((p - (people - 1) / 2.0) * spacing * across)
            enters.append(0.0); entries.append(None)
    face_camera = float(np.degrees(np.arctan2(toward[0], toward[1])))

    people_info: list[PersonInfo] = []
    per_person = []
    dtype = model.v_template.dtype
    tb = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=dtype)
    for p in range(people):
        prng = _rng(seed, name, p, "shape")
        betas = np.clip(prng.normal(0.0, cfg.shape_sd, 10), -cfg.shape_clip, cfg.shape_clip)
        euler, heading, pos = _person_motion(
            name, actions[p], p, t, seed, cfg, enters[p], entries[p],
            face_camera + _rng(seed, name, p, "face").uniform(-30, 30))
        R_root = _rot(1, heading) @ euler_to_matrix(euler[:, 0])        # heading, then lean
        body_pose = matrix_to_axis_angle(euler_to_matrix(euler[:, 1:])).reshape(n_frames, 69)
        mrng = _rng(seed, name, p, "mismatch")
        pmodel = _perturbed_model(model, mrng, cfg.mismatch, betas) if mismatch else model
        kf = KeypointForward(pmodel, landmark_names=lm_names) if mismatch else kf_ref
        B = np.repeat(betas[None], n_frames, 0)
        with torch.no_grad():
            out = kf(tb(B), tb(matrix_to_axis_angle(R_root)), tb(body_pose), tb(np.zeros((n_frames, 3))))
        joints = out.joints.double().numpy()              # (T,24,3) world, before placement
        rots = out.rotations.double().numpy()             # (T,24,3,3)
        src = np.concatenate([joints, out.landmarks.double().numpy()], 1)   # (T,24+L,3)
        if mismatch:
            # Keypoints a few cm from where the model's regressor puts them, fixed in the frame
            # of the joint that carries them (a detector's "elbow" is not the model's elbow).
            src_joint = np.concatenate([np.arange(24), lm_joint])
            sd = np.where(np.concatenate([np.zeros(24, bool), head_lm]),
                          cfg.mismatch.head_offset_m, cfg.mismatch.keypoint_offset_m)
            off = mrng.normal(0.0, 1.0, (len(src_joint), 3)) * sd[:, None]
            src = src + np.einsum("tsij,sj->tsi", rots[:, src_joint], off)
        kp_w = np.einsum("ks,tsc->tkc", reg, src)         # (T,K,3) layout keypoints
        j25_w = np.einsum("ks,tsc->tkc", reg25, src)      # (T,25,3) BODY_25 truth
        # Feet on the ground (y = 0) every frame (ankles, toes, heels), then the path.
        ground = j25_w[:, [11, 14, 19, 20, 21, 22, 23, 24], 1].min(axis=1)
        shift_w = np.stack([slots[p][0] + pos[:, 0], -ground, slots[p][1] + pos[:, 1]], 1)
        world_to_cam = lambda x: np.einsum("ij,t...j->t...i", R_cw, x + shift_w[:, None] - c_w)
        # SMPL parameters in the camera frame. Posed points are R_root (x - J0) + J0 + transl
        # with J0 the root joint (fixed by rotation, = joints[:, 0] at transl 0); moving them to
        # the camera gives global_orient R_cw R_root and transl R_cw (J0 + shift - c) - J0.
        J0 = joints[:, 0]
        go_c = matrix_to_axis_angle(np.einsum("ij,tjk->tik", R_cw, R_root))
        transl_c = np.einsum("ij,tj->ti", R_cw, J0 + shift_w - c_w) - J0
        per_person.append(dict(
            kp_c=world_to_cam(kp_w), j25_c=world_to_cam(j25_w),
            smpl=np.concatenate([B, go_c, body_pose, transl_c], 1),
            head_fwd=np.einsum("ij,tj->ti", R_cw, rots[:, HEAD_JOINT, :, 2]),    # model +z
            head_left=np.einsum("ij,tj->ti", R_cw, rots[:, HEAD_JOINT, :, 0]),   # model +x
            kf=kf))
        people_info.append(PersonInfo(str(p + 1), betas, enters[p], actions[p]))

    # Per frame: project, decide self-occlusion, corrupt, keep the people a detector would see.
    frames = []
    K = len(names)
    for i in range(n_frames):
        tids, kps, kpc, j3, sm, hf = [], [], [], [], [], []
        for p, d in enumerate(per_person):
            if t[i] < enters[p] - 1e-9:
                continue
            # One stream per (frame, person): a frame's corruption never depends on who else
            # is in it or on how many frames the sequence has.
            prng = _rng(seed, name, "corruption", setting, layout, i, p)
            pts = d["kp_c"][i]
            uv = cam.project(pts)
            in_front = pts[:, 2] > 0.05
            clean = np.concatenate([np.nan_to_num(uv), in_front[:, None].astype(float)], 1)
            nose = d["j25_c"][i][0]
            occ = (_head_occlusion(names, d["head_fwd"][i], d["head_left"][i], -nose / np.linalg.norm(nose))
                   | _torso_occlusion(uv, pts[:, 2], names))
            det = corrupt(clean, occ, cam, names, prng, cfg.corruption)
            inside = ((clean[:, 0] >= 0) & (clean[:, 0] < cam.width) & (clean[:, 1] >= 0)
                      & (clean[:, 1] < cam.height) & in_front)
            if inside.sum() < scene.min_visible:
                continue
            tids.append(people_info[p].track_id)
            kps.append(det); kpc.append(clean); j3.append(d["j25_c"][i]); sm.append(d["smpl"][i])
            hf.append(d["head_fwd"][i])
        frames.append(SynthFrame(
            index=i, stamp_ns=int(start_ns + round(i * 1e9 / rate_hz)), track_ids=tids,
            keypoints=np.array(kps, dtype=np.float64).reshape(-1, K, 3),
            keypoints_clean=np.array(kpc, dtype=np.float64).reshape(-1, K, 3),
            joints3d=np.array(j3, dtype=np.float64).reshape(-1, 25, 3),
            smpl=np.array(sm, dtype=np.float64).reshape(-1, 85),
            head_forward=np.array(hf, dtype=np.float64).reshape(-1, 3)))
    mesh = {pi.track_id: (d["kf"], d["smpl"]) for pi, d in zip(people_info, per_person)}
    return SynthSequence(name=name, setting=setting, layout=layout, rate_hz=float(rate_hz),
                         seed=int(seed), camera=cam, fit_camera=fit_cam, people=people_info,
                         frames=frames, faces=np.asarray(model.faces, dtype=np.int64), _mesh=mesh)
