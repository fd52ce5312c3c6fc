"""The retargeted corpus: every clip of a BVH folder on the body model, as one array file.

``retarget_corpus(bvh_dir, out_path)`` reads each clip (:mod:`.bvh`), maps its joints
(:mod:`.skeletons`), subsamples it, retargets it (:mod:`.retarget`), drops the clips whose
residual says the retargeting failed, and writes one ``.npz`` (no pickle):

per clip (C):
    ``clips`` (C,) str "SS_TT", ``clip_subject`` (C,) int, ``clip_split`` (C,) "train"|"test",
    ``clip_group`` (C,) activity group, ``clip_release`` (C,) rig table used,
    ``clip_description`` (C,) CMU index text, ``clip_start`` (C+1,) first row of each clip,
    ``betas`` (C,10), ``residual_mean_mm`` / ``residual_p95_mm`` (C,) over all targets and
    frames, ``limb_mean_mm`` / ``limb_p95_mm`` (C,) over the 12 limb joint centres;
per frame (N), float32, the mocap's world frame (metres, y up):
    ``frame_clip`` (N,) row of the clip, ``frame_source`` (N,) frame index in the BVH file,
    ``global_orient`` (N,3), ``body_pose`` (N,69), ``transl`` (N,3) (SMPL axis-angle),
    ``joints`` (N,24,3) the fitted model's joints, ``keypoints3d`` (N,25,3) BODY_25 ground
    truth: the 12 limb joints are the mocap's own joint centres, neck and mid-hip their
    mid-points (as OpenPose defines them), and the face (nose, eyes, ears) and foot (toes,
    heels) points, which mocap does not have, the retargeted model's surface landmarks, posed;
    ``frame_error_mm`` (N,) mean target residual of the frame;
scalars: ``rate_hz``, ``version``, ``model`` (body model name), ``dropped`` (clips left out,
with the reason, "SS_TT: why").

``load_corpus(path)`` reads it back (``allow_pickle=False``) as a dict of arrays.
"""
from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch

from ..model.body_model import OPEN_MODEL, load_body_model
from ..model.forward import KeypointForward
from .bvh import BVHError, read_bvh
from .corpus import ClipInfo, find_clips
from .retarget import (RetargetConfig, clip_targets, initial_pose, residual_stats, retarget,
                       subsample_indices)
from .skeletons import LIMB_JOINTS, release_for

__all__ = ["CORPUS_VERSION", "DROP_LIMB_P95_MM", "DROP_MEAN_MM", "retarget_corpus",
           "load_corpus", "default_corpus_path", "body25_ground_truth"]

CORPUS_VERSION = 1
# A clip is dropped when its retargeting residual is this large [measured over the 155 clips:
# converged fits stay below 15 mm mean / 30 mm limb p95; above, a limb is in the wrong basin]
DROP_MEAN_MM = 20.0
DROP_LIMB_P95_MM = 40.0


def default_corpus_path() -> Path:
    """``out/mocap/cmu_retargeted.npz`` under the repository root."""
    return Path(__file__).resolve().parents[2] / "out" / "mocap" / "cmu_retargeted.npz"


def body25_ground_truth(targets_xyz: np.ndarray, targets, landmarks: np.ndarray,
                        landmark_names) -> np.ndarray:
    """(T,25,3) BODY_25 points: limb joints from the mocap targets, neck / mid-hip their
    mid-points, face and feet from the model's landmarks (T,L,3) (module docstring)."""
    from ..model.keypoints import KEYPOINT_SOURCES, LAYOUTS
    names = LAYOUTS["body25"]
    limb = {t.smpl: m for m, t in enumerate(targets) if t.kind == "joint" and t.smpl in LIMB_JOINTS}
    lm = {n: i for i, n in enumerate(landmark_names)}
    out = np.zeros((targets_xyz.shape[0], 25, 3))
    for k, name in enumerate(names):
        for source, weight in KEYPOINT_SOURCES[name]:
            if source in limb:
                out[:, k] += weight * targets_xyz[:, limb[source]]
            else:
                out[:, k] += weight * landmarks[:, lm[source]]
    return out


def _retarget_one(info: ClipInfo, model, kf_fit, kf_full, rest_joints, config, scale):
    clip = read_bvh(info.path)
    release = release_for(clip.skeleton)
    if release is None:
        raise BVHError(f"{info.path}: unknown rig (root {clip.skeleton.names[0]!r}, joints "
                       f"{', '.join(clip.skeleton.joint_names[:8])}, ...): no mapping table")
    frames = subsample_indices(clip.num_frames, clip.fps, config.rate_hz,
                               release.first_frame_is_rest)
    X = clip_targets(clip, release, frames, scale)
    init = initial_pose(clip, release, rest_joints, frames)
    result = retarget(X, release.targets, model, config, frames=frames, forward=kf_fit, init=init)
    p = torch.as_tensor(result.params(), dtype=torch.float64)
    with torch.no_grad():
        out = kf_full(p[:, :10], p[:, 10:13], p[:, 13:82], p[:, 82:85])
    gt = body25_ground_truth(X, release.targets, out.landmarks.numpy(), kf_full.landmark_names)
    return release, result, out.joints.numpy(), gt


def _cache_key(info: ClipInfo, config: RetargetConfig, scale) -> str:
    """A clip's cache name: the file (name, size, mtime), the body model file, the settings and
    the corpus version."""
    import hashlib

    from ..model.body_model import open_model_path
    st, model = info.path.stat(), open_model_path().stat()
    text = repr((info.path.name, st.st_size, int(st.st_mtime), model.st_size,
                 int(model.st_mtime), config, scale, CORPUS_VERSION))
    return f"{info.clip}-{hashlib.sha256(text.encode()).hexdigest()[:12]}.npz"


class _Worker:
    """Retargets clips in one process (the models are built once per process); with a cache
    folder, each clip's result is kept there and reused by a later run with the same file and
    settings (a long run that stopped resumes)."""

    def __init__(self, config: RetargetConfig, scale, cache_dir=None):
        torch.set_num_threads(1)
        self.config, self.scale = config, scale
        self.cache_dir = Path(cache_dir) if cache_dir else None
        self.model = load_body_model(dtype=torch.float64)
        # joints and rotations only: pose correctives move vertices, never joints
        self.kf_fit = KeypointForward(dataclasses.replace(self.model, posedirs=None),
                                      landmark_names=())
        self.kf_full = KeypointForward(self.model)
        z = lambda *s: torch.zeros(*s, dtype=torch.float64)  # noqa: E731
        with torch.no_grad():
            self.rest_joints = self.kf_fit(z(1, 10), z(1, 3), z(1, 69), z(1, 3)).joints[0].numpy()

    def __call__(self, info: ClipInfo):
        cpu = time.process_time()
        cached = self.cache_dir / _cache_key(info, self.config, self.scale) \
            if self.cache_dir else None
        if cached is not None and cached.exists():
            return info, _load_cached(cached), "", float(np.load(cached)["cpu_seconds"])
        try:
            out = _retarget_one(info, self.model, self.kf_fit, self.kf_full, self.rest_joints,
                                self.config, self.scale)
        except BVHError as e:
            return info, None, str(e), 0.0
        spent = time.process_time() - cpu
        if cached is not None:
            release, r, joints, gt = out
            cached.parent.mkdir(parents=True, exist_ok=True)
            tmp = cached.with_suffix(".tmp.npz")
            np.savez(tmp, release=release.name, betas=r.betas, global_orient=r.global_orient,
                     body_pose=r.body_pose, transl=r.transl, offsets=r.offsets,
                     errors_m=r.errors_m, frames=r.frames, seconds=r.seconds, joints=joints,
                     gt=gt, cpu_seconds=spent)
            tmp.replace(cached)
        return info, out, "", spent


def _load_cached(path: Path):
    from .retarget import RetargetResult
    from .skeletons import RELEASES
    with np.load(path, allow_pickle=False) as d:
        release = RELEASES[str(d["release"])]
        result = RetargetResult(
            betas=d["betas"], global_orient=d["global_orient"], body_pose=d["body_pose"],
            transl=d["transl"], offsets=d["offsets"], errors_m=d["errors_m"],
            targets=release.targets, frames=d["frames"], seconds=float(d["seconds"]))
        return release, result, d["joints"], d["gt"]


_WORKER: _Worker | None = None


def _pool_init(config, scale, cache_dir):
    global _WORKER
    _WORKER = _Worker(config, scale, cache_dir)


def _pool_run(info):
    return _WORKER(info)


def retarget_corpus(bvh_dir=None, out_path=None, *, config: RetargetConfig = RetargetConfig(),
                    scale: float | None = None, clips: list[str] | None = None, jobs: int = 1,
                    cache_dir=None, log=print) -> dict:
    """Retarget every clip (or the named ``clips``) of ``bvh_dir`` and write ``out_path``
    (default :func:`default_corpus_path`), ``jobs`` clips at a time (one process and one
    torch thread each; ``cache_dir``: keep and reuse each clip's result there). Returns the report (also written next to it as ``<name>.json``): per
    clip the residuals, frames, wall and CPU seconds, and the dropped clips."""
    infos = find_clips(bvh_dir)
    if clips:
        wanted = set(clips)
        infos = [c for c in infos if c.clip in wanted]
    out_path = Path(out_path) if out_path is not None else default_corpus_path()
    started, cpu_total = time.perf_counter(), 0.0
    if jobs > 1:
        import multiprocessing
        pool = multiprocessing.get_context("spawn").Pool(jobs, _pool_init,
                                                         (config, scale, cache_dir))
        results = pool.imap(_pool_run, infos)
    else:
        pool, worker = None, _Worker(config, scale, cache_dir)
        results = map(worker, infos)
    kept, report, dropped = [], {}, []
    for n, (info, out, error, cpu) in enumerate(results, 1):
        cpu_total += cpu
        if out is None:
            dropped.append(f"{info.clip}: {error}")
            log(f"[{n}/{len(infos)}] {info.clip}: not read: {error}")
            continue
        release, result, joints, gt = out
        stats = residual_stats(result)
        stats["release"] = release.name
        stats["cpu_seconds"] = round(cpu, 2)
        report[info.clip] = stats
        bad = stats["mean_mm"] > DROP_MEAN_MM or stats["limb_p95_mm"] > DROP_LIMB_P95_MM
        log(f"[{n}/{len(infos)}] {info.clip} {release.name}: {stats['frames']} frames, "
            f"residual mean {stats['mean_mm']:.1f} mm p95 {stats['p95_mm']:.1f} mm, limbs "
            f"{stats['limb_mean_mm']:.1f} / {stats['limb_p95_mm']:.1f} mm, "
            f"{stats['seconds']:.1f} s ({cpu:.1f} s CPU)" + ("  DROPPED" if bad else ""))
        if bad:
            dropped.append(f"{info.clip}: residual mean {stats['mean_mm']:.1f} mm, limb p95 "
                           f"{stats['limb_p95_mm']:.1f} mm")
            continue
        kept.append((info, release, result, joints, gt))
    if pool is not None:
        pool.close()
        pool.join()
    if not kept:
        raise RuntimeError("no clip was retargeted")
    f32 = lambda a: np.asarray(a, dtype=np.float32)  # noqa: E731
    counts = [len(r.frames) for _, _, r, _, _ in kept]
    arrays = {
        "version": np.int64(CORPUS_VERSION), "rate_hz": np.float64(config.rate_hz),
        "model": np.str_(OPEN_MODEL),
        "dropped": np.array(dropped, dtype=np.str_),
        "clips": np.array([i.clip for i, *_ in kept]),
        "clip_subject": np.array([i.subject for i, *_ in kept], dtype=np.int64),
        "clip_split": np.array([i.split for i, *_ in kept]),
        "clip_group": np.array([i.group for i, *_ in kept]),
        "clip_release": np.array([r.name for _, r, *_ in kept]),
        "clip_description": np.array([i.description for i, *_ in kept]),
        "clip_start": np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        "betas": f32([r.betas for _, _, r, _, _ in kept]),
        "residual_mean_mm": f32([report[i.clip]["mean_mm"] for i, *_ in kept]),
        "residual_p95_mm": f32([report[i.clip]["p95_mm"] for i, *_ in kept]),
        "limb_mean_mm": f32([report[i.clip]["limb_mean_mm"] for i, *_ in kept]),
        "limb_p95_mm": f32([report[i.clip]["limb_p95_mm"] for i, *_ in kept]),
        "frame_clip": np.repeat(np.arange(len(kept)), counts).astype(np.int32),
        "frame_source": np.concatenate([r.frames for _, _, r, _, _ in kept]).astype(np.int32),
        "global_orient": f32(np.concatenate([r.global_orient for _, _, r, _, _ in kept])),
        "body_pose": f32(np.concatenate([r.body_pose for _, _, r, _, _ in kept])),
        "transl": f32(np.concatenate([r.transl for _, _, r, _, _ in kept])),
        "joints": f32(np.concatenate([j for *_, j, _ in kept])),
        "keypoints3d": f32(np.concatenate([g for *_, g in kept])),
        "frame_error_mm": f32(np.concatenate([r.errors_m.mean(1) * 1000 for _, _, r, _, _ in kept])),
    }
    out_path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out_path, **arrays)
    summary = {"clips": report, "dropped": dropped, "kept": len(kept), "read": len(infos),
               "frames": int(sum(counts)), "seconds": round(time.perf_counter() - started, 1),
               "cpu_seconds": round(cpu_total, 1), "jobs": jobs,
               "rate_hz": config.rate_hz, "path": str(out_path)}
    out_path.with_suffix(".json").write_text(json.dumps(summary, indent=1) + "\n")
    return summary


def load_corpus(path=None) -> dict[str, np.ndarray]:
    """The arrays of a retargeted corpus file (default :func:`default_corpus_path`)."""
    path = Path(path) if path is not None else default_corpus_path()
    if not path.exists():
        raise FileNotFoundError(f"{path}: no retargeted corpus (make pose-prior writes it)")
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}
