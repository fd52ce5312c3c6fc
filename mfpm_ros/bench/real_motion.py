"""The ``real-motion`` benchmark setting: CMU motion capture of the held-out test subjects, seen
through the benchmark's cameras and detector.

Source: the retargeted corpus (``mfpm_ros.mocap.dataset``; ``make pose-prior`` writes it), the
clips of the test subjects only (``mfpm_ros.mocap.corpus.split_of``: the shipped prior never saw
them). Columns are the activity groups present in the test split (walk, jump, climb, sit/stand,
sport, everyday, other). Per group, ``plan.clips`` windows of ``(eval_per_clip - 1) * STRIDE + 1``
frames at 30 Hz are cut from the group's clips (clip and start drawn with the seed), each seen
from the stratified azimuths of the synthetic settings (front, back, both sides, then the
diagonals, jittered), relative to the person's facing at the window's start, at the synthetic
scene's distances and heights (the camera's ground is the window's lowest foot point, so a
person on a ladder stays in view), with the same detector corruption
(``mfpm_ros.bench.synth.corruption``).

Ground truth (BODY_25, camera frame): the 12 limb joints are the **mocap's own joint centres**
(neck and mid-hip their mid-points), not the retargeted model's; the face (nose, eyes, ears) and
foot (toes, heels) points, which motion capture does not record, are the **retargeted model's
surface landmarks, posed**, and the face's self-occlusion follows the retargeted head. The
setting's PA-MPJPE is over the 12 limb joints (``LIMB12``); the paper's sum is over the usual 14
(the neck, and the nose from the retargeted model).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mfpm_ros.bench import metrics as M
from mfpm_ros.bench.plan import RATE_HZ, STRIDE, BenchPlan, Clip
from mfpm_ros.bench.synth import SynthConfig, SynthFrame, SynthSequence
from mfpm_ros.bench.synth.bodies import _layout_names
from mfpm_ros.bench.synth.corruption import detect
from mfpm_ros.bench.synth.sequence import _camera_pose, _rng
from mfpm_ros.geometry import Camera

SETTING = "real-motion"
#: the 12 limb joints (BODY_25 indices): the mocap's joint centres
LIMB12: tuple[int, ...] = (M.R_ANKLE, M.R_KNEE, M.R_HIP, M.L_HIP, M.L_KNEE, M.L_ANKLE,
                           M.R_WRIST, M.R_ELBOW, M.R_SHOULDER, M.L_SHOULDER, M.L_ELBOW, M.L_WRIST)
FEET25 = (11, 14, 19, 20, 21, 22, 23, 24)     # ankles, toes, heels
#: the corpus splits the setting can show: the benchmark's held-out subjects, or the train
#: subjects for tuning without looking at them (``mfpm_ros.mocap.corpus.split_of``)
SPLITS: tuple[str, ...] = ("test", "train")


@dataclass
class RealMotionData:
    """One split of the retargeted corpus (the test subjects unless asked otherwise), with what
    the camera/detector stage needs."""
    corpus: dict
    clips: list[int]                  # corpus rows of the split's clips
    groups: list[str]                 # columns: the activity groups present, in GROUPS order
    head_rot: np.ndarray              # (N,3,3) world rotation of the retargeted head

    def clips_of(self, group: str) -> list[int]:
        return [c for c in self.clips if str(self.corpus["clip_group"][c]) == group]


def load_real_motion(path=None, split: str = "test") -> RealMotionData:
    """Read the retargeted corpus (default ``out/mocap/cmu_retargeted.npz``) and prepare the
    clips of one split: ``test`` (the benchmark) or ``train`` (tuning without the test
    subjects). Raises FileNotFoundError with the command that writes it."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {', '.join(SPLITS)}, not {split!r}")
    import torch

    from mfpm_ros.mocap.corpus import GROUPS
    from mfpm_ros.mocap.dataset import load_corpus
    from mfpm_ros.model.body_model import load_body_model
    from mfpm_ros.model.forward import KeypointForward
    from mfpm_ros.model.skeleton import JOINT_INDEX
    corpus = load_corpus(path)
    clips = [i for i, s in enumerate(corpus["clip_split"]) if str(s) == split]
    if not clips:
        raise FileNotFoundError(f"the retargeted corpus has no clips of the {split} subjects")
    groups = [g for g in GROUPS if any(str(corpus["clip_group"][c]) == g for c in clips)]
    model = load_body_model(dtype=torch.float64)
    kf = KeypointForward(model, landmark_names=())
    betas = corpus["betas"][corpus["frame_clip"]].astype(np.float64)
    head = np.zeros((len(betas), 3, 3))
    with torch.no_grad():
        for a in range(0, len(betas), 4096):
            b = slice(a, a + 4096)
            t = lambda k: torch.as_tensor(corpus[k][b], dtype=torch.float64)  # noqa: E731
            out = kf(torch.as_tensor(betas[b]), t("global_orient"), t("body_pose"), t("transl"))
            head[b] = out.rotations[:, JOINT_INDEX["head"]].numpy()
    return RealMotionData(corpus, clips, groups, head)


def _facing_azimuth_deg(j25: np.ndarray) -> float:
    """Azimuth (deg, from +z towards +x) of the torso's facing in a y-up world."""
    f = M.facing_direction(j25)
    return float(np.degrees(np.arctan2(f[0], f[2])))


def make_real_clips(data: RealMotionData, group: str, plan: BenchPlan, seed: int,
                    layout: str = "body25", config: SynthConfig | None = None) -> list[Clip]:
    """The benchmark clips of one activity group (module docstring)."""
    cfg = config or SynthConfig()
    scene = cfg.scene
    corpus = data.corpus
    names = _layout_names(layout)
    from mfpm_ros.model.keypoints import LAYOUTS
    pick = [LAYOUTS["body25"].index(n) for n in names]
    rng = np.random.default_rng([seed, 7919, data.groups.index(group)])
    base = rng.uniform(0, 360)
    n_frames = (plan.eval_per_clip - 1) * STRIDE + 1
    candidates = data.clips_of(group)
    # windows go round the group's clips, longest first, so a group of one long clip still gets
    # windows from all of it
    candidates.sort(key=lambda c: -(corpus["clip_start"][c + 1] - corpus["clip_start"][c]))
    out = []
    for w in range(plan.clips):
        c = candidates[w % len(candidates)]
        start, stop = int(corpus["clip_start"][c]), int(corpus["clip_start"][c + 1])
        first = start + int(rng.integers(0, max(1, stop - start - n_frames + 1)))
        rows = np.arange(first, min(stop, first + n_frames))
        view = (base + (0, 180, 90, 270)[w % 4] + (w // 4) * 45 + rng.uniform(-20, 20)) % 360
        j25 = corpus["keypoints3d"][rows].astype(np.float64)          # (t,25,3) world, y up
        ground = j25[:, FEET25, 1].min()
        j25 = j25 - np.array([0.0, ground, 0.0])
        pelvis = j25[:, M.MID_HIP]
        centre = pelvis[:, [0, 2]].mean(0)
        extent = float(np.linalg.norm(pelvis[:, [0, 2]] - centre, axis=1).max())
        srng = _rng(seed, SETTING, group, w, "camera")
        # azimuth measured from the person's facing: view 0 = the camera in front
        R_cw, c_w = _camera_pose(srng, scene, view + _facing_azimuth_deg(j25[0]), centre, extent)
        cam_pts = np.einsum("ij,tkj->tki", R_cw, j25 - c_w)            # (t,25,3)
        fwd = np.einsum("ij,tj->ti", R_cw, data.head_rot[rows][:, :, 2])
        left = np.einsum("ij,tj->ti", R_cw, data.head_rot[rows][:, :, 0])
        camera = Camera(scene.focal_px, scene.focal_px, scene.width / 2.0, scene.height / 2.0,
                        scene.width, scene.height)
        frames = []
        for i in range(len(rows)):
            prng = _rng(seed, SETTING, group, w, "corruption", layout, i)
            seen = detect(cam_pts[i][pick], cam_pts[i][M.NOSE], fwd[i], left[i], camera, names,
                          prng, cfg.corruption, scene.min_visible)
            ok = seen is not None
            det, clean = seen if ok else (np.zeros((len(names), 3)),) * 2
            frames.append(SynthFrame(
                index=i, stamp_ns=int(round(i * 1e9 / RATE_HZ)), track_ids=["1"] if ok else [],
                keypoints=det[None] if ok else np.zeros((0, len(names), 3)),
                keypoints_clean=clean[None] if ok else np.zeros((0, len(names), 3)),
                joints3d=cam_pts[i][None] if ok else np.zeros((0, 25, 3)),
                smpl=np.zeros((1 if ok else 0, 85)),
                head_forward=fwd[i][None] if ok else np.zeros((0, 3))))
        clip_name = str(corpus["clips"][c])
        seq = SynthSequence(name=f"{clip_name}@{rows[0] - start}", setting=SETTING, layout=layout,
                            rate_hz=RATE_HZ, seed=seed, camera=camera, fit_camera=camera,
                            people=[], frames=frames, faces=np.zeros((0, 3), dtype=np.int64))
        out.append(Clip(group, SETTING, float(view), seq, list(range(0, len(rows), STRIDE))))
    return out
