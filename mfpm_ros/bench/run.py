"""Running the methods on the clips: one record per scored person-frame, plus latencies."""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from mfpm_ros.bench.plan import Clip


@dataclass
class Record:
    """One scored person-frame of one method."""
    action: str
    clip: int
    frame: int
    fitted: bool
    pred: np.ndarray | None          # (25,3)
    gt: np.ndarray                   # (25,3)
    latency_ms: float
    warm: bool
    iterations: int
    head_visible: bool
    params: np.ndarray | None = None  # (85,) for the fit sheet


@dataclass
class MethodRuns:
    records: list[Record] = field(default_factory=list)
    cold_ms: list[float] = field(default_factory=list)
    warm_ms: list[float] = field(default_factory=list)        # pure warm fits (tracking)
    tracking_ms: list[float] = field(default_factory=list)    # all frames after a clip's first
    fallbacks: int = 0                                        # warm fits redone cold


def _params(r) -> np.ndarray:
    return np.concatenate([np.ravel(r.betas)[:10], np.ravel(r.global_orient),
                           np.ravel(r.body_pose), np.ravel(r.transl)]).astype(np.float64)


def _iterations(r) -> int:
    it = getattr(r, "iterations", None) or {}
    # Optimiser iterations over all stages ('orientation_candidates' counts bodies, not steps).
    return int(sum(int(v) for k, v in it.items() if "candidate" not in k))


def _is_warm(r) -> bool | None:
    """Whether a tracker result was a pure warm fit (True), a cold fit or a warm fit that fell
    back to a cold one (False: the fitter reports a 'torso' stage), or unknown (None)."""
    keys = set(getattr(r, "timing_ms", None) or {}) | set(getattr(r, "iterations", None) or {})
    if "torso" in keys:
        return False
    if "warm" in keys:
        return True
    return None


def run_methods(clips: list[Clip], fitters: dict, tracker_factory, methods: Sequence[str],
                progress=None) -> dict[str, MethodRuns]:
    """Fit every evaluation frame with every method; returns per-method records."""
    runs = {m: MethodRuns() for m in methods}
    for ci, clip in enumerate(clips):
        seq = clip.seq
        cam = seq.fit_camera
        layout = seq.layout
        evals = set(clip.eval_idx)
        for m in methods:
            if m == "mfpm_tracking":
                continue
            for i in clip.eval_idx:
                fr = seq.frames[i]
                if len(fr.track_ids) == 0:
                    continue
                t0 = time.perf_counter()
                res = fitters[m].fit(fr.keypoints, layout, cam)
                dt = (time.perf_counter() - t0) * 1000.0
                # Latency of calls that fitted the person (a refused person returns at once;
                # failures are counted separately).
                if res and res[0].fitted:
                    runs[m].cold_ms.append(dt)
                _record(runs[m], clip, ci, i, fr, res, dt, warm=False)
                if progress is not None:
                    progress.update(1)
        if "mfpm_tracking" in methods:
            tracker = tracker_factory()
            first = True
            for i, fr in enumerate(seq.frames):
                if len(fr.track_ids) == 0:
                    continue
                t0 = time.perf_counter()
                res = tracker.step(fr.stamp_ns, fr.keypoints, layout, cam, list(fr.track_ids))
                dt = (time.perf_counter() - t0) * 1000.0
                flag = _is_warm(res[0]) if res else None
                warm = (not first) if flag is None else flag
                tr = runs["mfpm_tracking"]
                if not (res and res[0].fitted):
                    first = False
                    if i in evals:
                        _record(tr, clip, ci, i, fr, res, dt, warm=warm)
                        if progress is not None:
                            progress.update(1)
                    continue
                (tr.warm_ms if warm else tr.cold_ms).append(dt)
                if not first:
                    # Every frame after the first is a tracking frame, whether its warm fit
                    # held or fell back to a cold fit.
                    tr.tracking_ms.append(dt)
                    tr.fallbacks += int(not warm)
                first = False
                if i in evals:
                    _record(runs["mfpm_tracking"], clip, ci, i, fr, res, dt, warm=warm)
                    if progress is not None:
                        progress.update(1)
    return runs


def _record(run: MethodRuns, clip: Clip, ci: int, i: int, fr, res, dt: float, warm: bool) -> None:
    # One person per benchmark frame; the latency of the call is the person's latency.
    for p in range(len(fr.track_ids)):
        r = res[p] if p < len(res) else None
        ok = bool(r is not None and r.fitted and np.isfinite(np.asarray(r.joints3d)).all())
        head_vis = _head_conf(fr, clip.seq.layout, p) >= 3     # 3 of the 5 head points seen
        run.records.append(Record(
            action=clip.action, clip=ci, frame=i, fitted=ok,
            pred=np.asarray(r.joints3d, dtype=np.float64) if ok else None,
            gt=fr.joints3d[p], latency_ms=dt, warm=warm,
            iterations=_iterations(r) if r is not None else 0, head_visible=bool(head_vis),
            params=_params(r) if ok else None))


def _head_conf(fr, layout: str, p: int) -> int:
    """How many of the five head points the detector reported for person p."""
    from mfpm_ros.model.keypoints import HEAD_POINTS, LAYOUTS
    names = LAYOUTS[layout]
    return int(sum(fr.keypoints[p][names.index(n), 2] > 0 for n in HEAD_POINTS if n in names))
