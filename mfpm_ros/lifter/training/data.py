"""Training and evaluation samples for the lifter, generated on the fly from a bank of poses.

A :class:`PoseBank` holds body poses (SMPL ``global_orient`` in a y-up world and ``body_pose``)
with the subject and clip of each: the retargeted CMU motion (``mocap_bank``) or, for a quick
run without the corpus, the benchmark's keyframed actions (``synthetic_bank``). For each sample
(:func:`make_batch`, deterministic for a seed and batch index):

* a pose from the bank, mirrored left/right with probability 1/2 (motion capture is not
  symmetric; a mirrored person is as plausible as the original);
* a shape ``betas`` from the body model's shape prior, its whole population (children
  included) where the model file has one (:func:`sample_betas`);
* a camera all round the person: azimuth uniform over 360 degrees, elevation -10..40 degrees,
  distance 2-10 m, focal length 500-2000 px (log-uniform), one of four common image sizes,
  the principal point within 3 % of the image centre, the person's centre anywhere in the
  middle 70 % of the image (so truncation by the border occurs), a few degrees of roll;
* the posed model's keypoints in BODY_25, COCO-17 or COCO-18 (1/2, 1/4, 1/4), projected, and
  corrupted by the benchmark's detector model (``bench.synth.corrupt``: noise growing with a
  point's difficulty, confidences that track the error, outliers, misses, self-occlusion of the
  face and of limbs behind the torso, left/right swaps, truncation by the image border), with
  the noise level and miss rate drawn per sample around the benchmark's defaults;
* the targets in the lifter's ray frame (``features``): orientation, joint rotations, betas,
  and the model's 24 joints and 11 landmarks relative to the pelvis.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import torch

from mfpm_ros.bench.synth.config import CorruptionConfig, SynthConfig
from mfpm_ros.bench.synth.corruption import corrupt_batch, head_occlusion, torso_occlusion
from mfpm_ros.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from mfpm_ros.model.body_model import BodyModel
from mfpm_ros.model.forward import KeypointForward
from mfpm_ros.model.keypoints import LAYOUTS, TORSO_POINTS, keypoint_regressor
from mfpm_ros.model.skeleton import JOINT_INDEX, SMPL_JOINT_NAMES, mirrored_joint

from ..features import FEATURES, keypoint_features

__all__ = ["PoseBank", "SampleConfig", "Batch", "synthetic_bank", "mocap_bank", "mirror_pose",
           "sample_betas", "SampleGenerator"]

HEAD = JOINT_INDEX["head"]
_MIRROR_JOINTS = np.array([SMPL_JOINT_NAMES.index(mirrored_joint(n)) for n in SMPL_JOINT_NAMES])


@dataclass
class PoseBank:
    """N poses: ``global_orient (N,3)`` axis-angle in a y-up world, ``body_pose (N,69)``;
    ``subject (N,)``, ``clip (N,)`` index into ``clips`` (names), ``groups`` per clip."""
    global_orient: np.ndarray
    body_pose: np.ndarray
    subject: np.ndarray
    clip: np.ndarray
    clips: tuple[str, ...]
    groups: tuple[str, ...]
    source: str

    def __len__(self) -> int:
        return len(self.body_pose)

    def select(self, keep: np.ndarray) -> "PoseBank":
        return dataclasses.replace(self, global_orient=self.global_orient[keep],
                                   body_pose=self.body_pose[keep], subject=self.subject[keep],
                                   clip=self.clip[keep])

    def summary(self) -> dict:
        """JSON-ready: source, subjects, clip names, frame count."""
        used = sorted(set(int(c) for c in self.clip))
        return {"source": self.source, "frames": len(self),
                "subjects": sorted(set(int(s) for s in self.subject)),
                "clips": [self.clips[c] for c in used]}


def mirror_pose(global_orient: np.ndarray, body_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The left/right mirror image of SMPL poses (N,3), (N,69): joints exchanged with their
    counterparts and each rotation reflected through the body's sagittal plane (x = 0 in SMPL's
    frames: axis-angle (x, y, z) -> (x, -y, -z))."""
    flip = np.array([1.0, -1.0, -1.0])
    pose = np.concatenate([global_orient, body_pose], 1).reshape(-1, 24, 3)[:, _MIRROR_JOINTS]
    pose = pose * flip
    return pose[:, 0].copy(), pose[:, 1:].reshape(-1, 69).copy()


def synthetic_bank(subjects=range(24), seconds: float = 12.0, rate_hz: float = 10.0,
                   seed: int = 0) -> PoseBank:
    """Poses of the benchmark's eleven keyframed actions; each "subject" is one random
    variation (tempo, amplitude, personal offsets, wobble, head turns) of every action. Only for
    runs without the motion-capture corpus: the benchmark's own actions."""
    from mfpm_ros.bench.synth.actions import ACTION_SPECS, ACTIONS
    from mfpm_ros.bench.synth.motion import action_pose
    from mfpm_ros.geometry.rotations import euler_to_matrix

    t = np.arange(int(seconds * rate_hz)) / rate_hz
    cfg = SynthConfig()
    orient, pose, subject, clip, names = [], [], [], [], []
    for s in subjects:
        for a, action in enumerate(ACTIONS):
            rng = np.random.default_rng([seed, int(s), a])
            euler, _ = action_pose(ACTION_SPECS[action], t, rng, cfg)
            orient.append(matrix_to_axis_angle(euler_to_matrix(euler[:, 0])))
            pose.append(matrix_to_axis_angle(euler_to_matrix(euler[:, 1:])).reshape(len(t), 69))
            subject.append(np.full(len(t), int(s)))
            clip.append(np.full(len(t), len(names)))
            names.append(f"synth_{int(s):02d}_{action}")
    return PoseBank(np.concatenate(orient), np.concatenate(pose), np.concatenate(subject),
                    np.concatenate(clip), tuple(names), tuple(n.split("_", 2)[2] for n in names),
                    source="synthetic keyframed actions (mfpm_ros.bench.synth)")


def mocap_bank(split: str, corpus=None) -> PoseBank:
    """The poses of one split (``"train"`` or ``"test"``, by subject: the corpus's
    ``clip_split``, i.e. ``mfpm_ros.mocap.corpus.split_of``) of the retargeted CMU corpus
    (``mfpm_ros.mocap.dataset``; default ``out/mocap/cmu_retargeted.npz``, which
    ``make pose-prior`` writes). ``corpus``: a path or the already loaded arrays."""
    from mfpm_ros.mocap.dataset import load_corpus
    arrays = corpus if isinstance(corpus, dict) else load_corpus(corpus)
    split_of_clip = np.asarray(arrays["clip_split"]).astype(str)
    keep_clip = split_of_clip == split
    frame_clip = np.asarray(arrays["frame_clip"]).astype(np.int64)
    keep = keep_clip[frame_clip]
    clips = tuple(str(c) for c in np.asarray(arrays["clips"]))
    subjects = np.asarray(arrays["clip_subject"]).astype(np.int64)
    return PoseBank(
        global_orient=np.asarray(arrays["global_orient"], dtype=np.float64)[keep],
        body_pose=np.asarray(arrays["body_pose"], dtype=np.float64)[keep],
        subject=subjects[frame_clip[keep]], clip=frame_clip[keep], clips=clips,
        groups=tuple(str(g) for g in np.asarray(arrays["clip_group"])),
        source=f"CMU motion capture retargeted onto the open body model ({split} subjects)")


def sample_betas(model: BodyModel, rng: np.random.Generator, n: int,
                 clip_sd: float = 2.5) -> np.ndarray:
    """(n, NB) shapes from the body model's own shape prior: its population (children to the
    elderly, each age band's Gaussian by its share of the population) when the model file has
    one, else unit-variance PCA components (SMPL's and the first open model's convention),
    N(0, 1); both clipped at +-``clip_sd`` standard deviations, as the benchmark draws them."""
    population = getattr(model, "shape_population", None)
    if population is not None:
        return population.sample(rng, n, ages=None, clip_sd=clip_sd)
    return np.clip(rng.normal(0.0, 1.0, (n, model.num_betas)), -clip_sd, clip_sd)


@dataclass(frozen=True)
class SampleConfig:
    layouts: tuple[tuple[str, float], ...] = (("body25", 0.5), ("coco17", 0.25), ("coco18", 0.25))
    azimuth_deg: tuple[float, float] = (0.0, 360.0)
    elevation_deg: tuple[float, float] = (-10.0, 40.0)
    distance_m: tuple[float, float] = (2.0, 10.0)
    focal_px: tuple[float, float] = (500.0, 2000.0)          # log-uniform
    image_sizes: tuple[tuple[int, int], ...] = ((640, 480), (1280, 720), (1920, 1080), (1440, 1080))
    principal_jitter: float = 0.03                           # of the image size
    centre_range: tuple[float, float] = (0.15, 0.85)         # person's centre, fraction of size
    roll_sd_deg: float = 3.0
    noise_px: tuple[float, float] = (1.0, 9.0)               # at 1000 px image height
    drop_prob: tuple[float, float] = (0.0, 0.08)
    mirror_prob: float = 0.5
    corruption: CorruptionConfig = field(default_factory=CorruptionConfig)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        return d


@dataclass
class Batch:
    """One batch (B samples). Network input and targets (ray frame) plus what evaluation needs."""
    features: np.ndarray        # (B, FEATURES) float32
    ray_rotation: np.ndarray    # (B,3,3) ray -> camera
    visible: np.ndarray         # (B,25)
    orient: np.ndarray          # (B,3,3) true global orientation, ray frame
    pose: np.ndarray            # (B,23,3,3) true joint rotations
    betas: np.ndarray           # (B,NB)
    points: np.ndarray          # (B,24+L,3) true joints + landmarks, ray frame, pelvis at 0
    valid: np.ndarray           # (B,) torso usable (3 of 4 torso points, a shoulder and a hip)
    layout: np.ndarray          # (B,) index into LAYOUT order of SampleConfig.layouts
    keypoints: list             # B arrays (K,3) px, in the sample's layout
    intrinsics: np.ndarray      # (B,4) fx, fy, cx, cy
    image_size: np.ndarray      # (B,2) width, height
    params_camera: np.ndarray   # (B,85) true betas, global_orient, body_pose, transl (camera frame)

    def tensors(self) -> dict[str, torch.Tensor]:
        return {k: torch.from_numpy(np.ascontiguousarray(getattr(self, k))).float()
                for k in ("features", "orient", "pose", "betas", "points", "valid")}


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(B,3), (B,3) -> world->camera rotations (B,3,3), rows = image right, down, forward."""
    z = target - eye
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], 1)


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(B,3) unit a, b -> (B,3,3) smallest rotation with R a = b (a, b never opposite here)."""
    v = np.cross(a, b)
    c = (a * b).sum(1)
    k = np.zeros((len(a), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return np.eye(3) + k + (k @ k) / (1.0 + c)[:, None, None]


class SampleGenerator:
    """Makes :class:`Batch` es from a pose bank on one body model (float32 forward)."""

    def __init__(self, bank: PoseBank, model: BodyModel, config: SampleConfig = SampleConfig(),
                 seed: int = 0):
        self.bank, self.config, self.seed = bank, config, int(seed)
        self.model = model
        model32 = dataclasses.replace(model, **{
            f.name: getattr(model, f.name).float() for f in dataclasses.fields(model)
            if isinstance(getattr(model, f.name), torch.Tensor)
            and getattr(model, f.name).is_floating_point()})
        self.forward = KeypointForward(model32)
        self.layouts = tuple(name for name, _ in config.layouts)
        weights = np.array([w for _, w in config.layouts])
        self.layout_p = weights / weights.sum()
        self.regressors = {n: keypoint_regressor(model32, n, self.forward.landmark_names).numpy()
                           .astype(np.float64) for n in self.layouts}
        self.nose = 24 + self.forward.landmark_names.index("nose")
        self.torso = {n: [LAYOUTS[n].index(p) for p in TORSO_POINTS] for n in self.layouts}

    def batch(self, index: int, size: int) -> Batch:
        """Batch number ``index`` (the same for the same seed, index and size)."""
        rng = np.random.default_rng([self.seed, int(index)])
        return self.make(rng.integers(len(self.bank), size=size), rng)

    def make(self, rows: np.ndarray, rng: np.random.Generator) -> Batch:
        cfg, bank = self.config, self.bank
        size = len(rows)
        orient, pose = bank.global_orient[rows].copy(), bank.body_pose[rows].copy()
        flip = rng.random(size) < cfg.mirror_prob
        if flip.any():
            orient[flip], pose[flip] = mirror_pose(orient[flip], pose[flip])
        betas = sample_betas(self.model, rng, size)
        with torch.no_grad():
            out = self.forward(torch.as_tensor(betas, dtype=torch.float32),
                               torch.as_tensor(orient, dtype=torch.float32),
                               torch.as_tensor(pose, dtype=torch.float32),
                               torch.zeros(size, 3))
        joints = out.joints.double().numpy()
        points = np.concatenate([joints, out.landmarks.double().numpy()], 1)   # (B,35,3) world
        head_rot = out.rotations[:, HEAD].double().numpy()

        # camera
        centre = joints.mean(1)
        az = np.radians(rng.uniform(*cfg.azimuth_deg, size))
        el = np.radians(rng.uniform(*cfg.elevation_deg, size))
        dist = rng.uniform(*cfg.distance_m, size)
        eye = centre + dist[:, None] * np.stack([np.cos(el) * np.sin(az), np.sin(el),
                                                 np.cos(el) * np.cos(az)], 1)
        R = _look_at(eye, centre)
        sizes = np.array(cfg.image_sizes, dtype=np.float64)[rng.integers(len(cfg.image_sizes), size=size)]
        focal = np.exp(rng.uniform(*np.log(cfg.focal_px), size))
        pp = sizes / 2 * (1 + rng.uniform(-cfg.principal_jitter, cfg.principal_jitter, (size, 2)) * 2)
        intr = np.stack([focal, focal, pp[:, 0], pp[:, 1]], 1)
        want = sizes * rng.uniform(*cfg.centre_range, (size, 2))
        bearing = np.concatenate([(want - pp) / focal[:, None], np.ones((size, 1))], 1)
        bearing /= np.linalg.norm(bearing, axis=1, keepdims=True)
        roll = np.radians(rng.normal(0.0, cfg.roll_sd_deg, size))
        c, s = np.cos(roll), np.sin(roll)
        R_roll = np.zeros((size, 3, 3))
        R_roll[:, 0, 0], R_roll[:, 0, 1], R_roll[:, 1, 0], R_roll[:, 1, 1] = c, -s, s, c
        R_roll[:, 2, 2] = 1.0
        R = _rotation_between(np.tile([0.0, 0.0, 1.0], (size, 1)), bearing) @ R_roll @ R
        cam = np.einsum("bij,bkj->bki", R, points - eye[:, None])                 # (B,35,3)
        orient_cam = R @ axis_angle_to_matrix(orient)
        head_cam = R @ head_rot

        # keypoints per layout, corrupted
        layout = rng.choice(len(self.layouts), size=size, p=self.layout_p)
        noise = rng.uniform(*cfg.noise_px, size)
        drop = rng.uniform(*cfg.drop_prob, size)
        nose = cam[:, self.nose]
        to_cam = -nose / np.linalg.norm(nose, axis=1, keepdims=True)
        keypoints: list = [None] * size
        valid = np.zeros(size, bool)
        features = np.zeros((size, FEATURES), np.float32)
        ray = np.zeros((size, 3, 3))
        visible = np.zeros((size, 25), bool)
        for i, name in enumerate(self.layouts):
            sel = np.flatnonzero(layout == i)
            if not len(sel):
                continue
            names = LAYOUTS[name]
            kp3 = np.einsum("ks,bsc->bkc", self.regressors[name], cam[sel])
            uv = kp3[..., :2] / kp3[..., 2:3] * focal[sel, None, None] + pp[sel, None]
            clean = np.concatenate([uv, np.ones(uv.shape[:2] + (1,))], -1)
            occluded = (head_occlusion(names, head_cam[sel, :, 2], head_cam[sel, :, 0], to_cam[sel])
                        | torso_occlusion(uv, kp3[..., 2], names))
            det = corrupt_batch(clean, occluded, sizes[sel], names, rng, cfg.corruption,
                                noise_px=noise[sel], drop_prob=drop[sel])
            seen = det[:, self.torso[name], 2] > 0
            valid[sel] = (seen.sum(1) >= 3) & seen[:, :2].any(1) & seen[:, 2:].any(1)
            for k, b in enumerate(sel):
                keypoints[b] = det[k]
            f = keypoint_features(det, name, intr[sel])
            features[sel], ray[sel], visible[sel] = f.vector, f.ray_rotation, f.visible
        ray_t = np.transpose(ray, (0, 2, 1))
        root = cam[:, :1]
        # posed points are R (x - J0) + J0 + transl, J0 the rest pelvis (= joints[:, 0] here)
        transl = cam[:, 0] - joints[:, 0]
        params = np.concatenate([betas, matrix_to_axis_angle(orient_cam), pose, transl], 1)
        return Batch(
            features=features, ray_rotation=ray, visible=visible,
            orient=ray_t @ orient_cam,
            pose=axis_angle_to_matrix(pose.reshape(size, 23, 3)),
            betas=betas, points=np.einsum("bij,bkj->bki", ray_t, cam - root),
            valid=valid, layout=layout, keypoints=keypoints, intrinsics=intr, image_size=sizes,
            params_camera=params)
