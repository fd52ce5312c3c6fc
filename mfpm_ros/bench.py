"""mfpm_bench: the paper's comparisons (Tables 1-3) repeated on synthetic sequences.

    mfpm_bench [--quick] [--setting same-model|mismatch|both] [--json PATH] [--plots DIR]
               [--seed N] [--actions A,B,...] [--frames N] [--threads N]

For each setting (``same-model``: ground truth from the fitted model; ``mismatch``: bodies,
keypoints and focal length the fitter cannot represent exactly, the headline) and each of the
paper's 11 actions, ``mfpm_ros.synth`` makes short clips at 30 Hz seen from stratified camera
azimuths (front, side, back, other side, then again with jitter). Every ``STRIDE``-th frame is an
evaluation frame; all methods are scored on exactly these frames and keypoints:

* ``smplify``: data term + priors, SMPLify's shoulder-distance flip test (``FitConfig.smplify``)
* ``mfpm_no_head``: plus MFPM's orientation stage (``FitConfig.mfpm_no_head``)
* ``mfpm``: the full method, cold (``FitConfig()``)
* ``mfpm_tracking``: the full method through ``Tracker``, fed every 30 Hz frame of the clip
  (warm starts from the previous frame), scored on the evaluation frames.

Metrics per action and method (``mfpm_ros.metrics``): PA-MPJPE over the 14 joints (mean mm, and
the paper's figure: the sum over the 14 joints), the maximum per-frame sum (Table 1), MPJPE after
pelvis alignment, front/back flip rate (facing off by more than 90 deg), head direction error
(deg), latency per frame (cold and warm p50/p95; wall clock around one ``fit``/``step`` call for
one person; ``warm`` = tracker frames whose warm fit held, ``tracking`` = every tracker frame
after a clip's first, including warm fits that fell back to a cold fit), iterations, fit
failures. Peak resident memory is the process's (one process runs
all methods). Tables go to stdout in the paper's shape (methods as rows, actions as columns);
``--json`` writes everything with run metadata; ``--plots`` writes PNGs (matplotlib Agg).
Progress (tqdm) appears only when stderr is a terminal.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import platform
import resource
import shlex
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from mfpm_ros import metrics as M
from mfpm_ros.synth import ACTIONS, SETTINGS, canonical_name, make_sequence

METHODS: tuple[str, ...] = ("smplify", "mfpm_no_head", "mfpm", "mfpm_tracking")
COLD_METHODS: tuple[str, ...] = ("smplify", "mfpm_no_head", "mfpm")
RATE_HZ = 30.0          # the clips run at camera rate so the tracker sees real frame-to-frame motion
STRIDE = 3              # every 3rd frame is evaluated (10 Hz): cold fits dominate the run time
HEAD_POINTS25 = (0, 15, 16, 17, 18)   # BODY_25 nose, eyes, ears


@dataclass(frozen=True)
class BenchPlan:
    """How much data per action: ``clips`` clips of ``eval_per_clip`` evaluation frames."""
    clips: int
    eval_per_clip: int

    @property
    def frames(self) -> int:
        return self.clips * self.eval_per_clip


# Eight camera azimuths per action (front, back, both sides, then the four diagonals, each
# jittered): views matter more than frames, neighbouring frames of one clip are correlated.
FULL = BenchPlan(clips=8, eval_per_clip=8)        # 64 evaluation frames per action and setting
QUICK = BenchPlan(clips=4, eval_per_clip=2)       # 8 per action: front, back and both sides


def plan_for(frames: int | None, quick: bool) -> BenchPlan:
    base = QUICK if quick else FULL
    if frames is None:
        return base
    frames = max(1, int(frames))
    clips = min(base.clips if frames >= base.clips else frames, frames)
    return BenchPlan(clips=clips, eval_per_clip=int(math.ceil(frames / clips)))


# ---------------------------------------------------------------------------------------------
# Data


@dataclass
class Clip:
    action: str
    setting: str
    view_deg: float
    seq: object                       # synth.SynthSequence
    eval_idx: list[int]               # frame indices scored


def make_clips(action: str, setting: str, plan: BenchPlan, seed: int, layout: str = "body25") -> list[Clip]:
    """Clips of one action: azimuths stratified over the circle so that front, side and back
    views all occur (flips happen side-on and from behind), each with its own seed."""
    rng = np.random.default_rng([seed, ACTIONS.index(action), SETTINGS.index(setting)])
    base = rng.uniform(0, 360)
    clips = []
    n_frames = (plan.eval_per_clip - 1) * STRIDE + 1
    for c in range(plan.clips):
        # Interleave the order front, back, side, other side so that 2 clips already cover
        # front and back.
        view = (base + (0, 180, 90, 270)[c % 4] + (c // 4) * 45 + rng.uniform(-20, 20)) % 360
        seq = make_sequence(action, people=1, seconds=n_frames / RATE_HZ, rate_hz=RATE_HZ,
                            layout=layout, seed=seed * 1000 + c, setting=setting, view_deg=view)
        clips.append(Clip(action, setting, float(view), seq, list(range(0, n_frames, STRIDE))))
    return clips


# ---------------------------------------------------------------------------------------------
# Running the methods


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


def _camera(pc):
    from mfpm_ros.fitting import Camera
    return Camera(fx=pc.fx, fy=pc.fy, cx=pc.cx, cy=pc.cy, width=pc.width, height=pc.height)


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
        cam = _camera(seq.fit_camera)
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
    from mfpm_ros.keypoints import HEAD_POINTS, LAYOUTS
    names = LAYOUTS[layout]
    return int(sum(fr.keypoints[p][names.index(n), 2] > 0 for n in HEAD_POINTS if n in names))


# ---------------------------------------------------------------------------------------------
# Scoring


def _mean(x) -> float | None:
    x = np.asarray(list(x), dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else None


def _max(x) -> float | None:
    x = np.asarray(list(x), dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(x.max()) if x.size else None


def _pct(x, q) -> float | None:
    v = M.percentile(x, q)
    return None if not math.isfinite(v) else v


def _view_angle_deg(gt: np.ndarray) -> np.ndarray:
    """Angle between the true body's facing and the direction to the camera, degrees.
    gt (25,3) -> float or (B,25,3) -> (B,)."""
    g = np.asarray(gt, dtype=np.float64)
    to_cam = -g[..., M.MID_HIP, :] / np.linalg.norm(g[..., M.MID_HIP, :], axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip((M.facing_direction(g) * to_cam).sum(-1), -1, 1)))


def _view_class(gt: np.ndarray) -> str:
    """'front' (< 45 deg), 'side' (45-135 deg) or 'back' (> 135 deg) for one body (25,3)."""
    a = float(_view_angle_deg(gt))
    return "front" if a < 45 else ("side" if a <= 135 else "back")


def score(run: MethodRuns, actions: Sequence[str]) -> dict:
    """Per-action and overall metrics of one method (JSON-ready; None where there is no data)."""
    per = {a: [r for r in run.records if r.action == a] for a in actions}
    out: dict = {k: {} for k in ("pa_mpjpe_mm", "pa_mpjpe_sum14_mm", "max_sum14_mm", "max_pa_mpjpe_mm",
                                 "mpjpe_pelvis_mm", "flip_rate_per_action", "head_err_deg_per_action",
                                 "facing_err_deg_per_action", "frames_per_action",
                                 "fit_failures_per_action", "pa_mpjpe_head_visible_mm")}
    all_pa, all_sum, all_pel, all_flip, all_head, all_face, all_vis = [], [], [], [], [], [], []
    for a in actions:
        rec = [r for r in per[a] if r.fitted]
        out["frames_per_action"][a] = len(per[a])
        out["fit_failures_per_action"][a] = len(per[a]) - len(rec)
        if rec:
            pred = np.stack([r.pred for r in rec])
            gt = np.stack([r.gt for r in rec])
            pa = np.atleast_1d(M.pa_mpjpe(pred, gt))
            sm = np.atleast_1d(M.pa_sum14(pred, gt))
            pel = np.atleast_1d(M.mpjpe_pelvis(pred, gt))
            face = np.atleast_1d(M.facing_error_deg(pred, gt))
            flip = np.atleast_1d(M.is_flip(pred, gt)).astype(float)
            head = np.atleast_1d(M.head_error_deg(pred, gt))
            vis = np.array([r.head_visible for r in rec])
        else:
            vis = np.zeros(0, bool)
            pa = sm = pel = face = flip = head = np.zeros(0)
        out["pa_mpjpe_mm"][a] = _mean(pa)
        out["pa_mpjpe_sum14_mm"][a] = _mean(sm)
        out["max_sum14_mm"][a] = _max(sm)
        out["max_pa_mpjpe_mm"][a] = _max(pa)
        out["mpjpe_pelvis_mm"][a] = _mean(pel)
        # Frames where the detector saw at least 3 of the 5 head points: where a head term
        # can act at all (Table 2's comparison).
        out["pa_mpjpe_head_visible_mm"][a] = _mean(pa[vis]) if vis.any() else None
        all_vis += list(pa[vis])
        out["flip_rate_per_action"][a] = _mean(flip)
        out["head_err_deg_per_action"][a] = _mean(head)
        out["facing_err_deg_per_action"][a] = _mean(face)
        all_pa += list(pa); all_sum += list(sm); all_pel += list(pel)
        all_flip += list(flip); all_head += list(head); all_face += list(face)
    # By viewpoint: the true body's facing relative to the direction to the camera
    # (front < 45 deg <= side <= 135 deg < back), where flips are expected.
    ok = [r for r in run.records if r.fitted]
    out["by_view"] = {}
    if ok:
        pred = np.stack([r.pred for r in ok])
        gt = np.stack([r.gt for r in ok])
        ang = _view_angle_deg(gt)
        cls = np.where(ang < 45, "front", np.where(ang <= 135, "side", "back"))
        pa_all = np.atleast_1d(M.pa_mpjpe(pred, gt))
        flip_all = np.atleast_1d(M.is_flip(pred, gt)).astype(float)
        head_all = np.atleast_1d(M.head_error_deg(pred, gt))
        for v in ("front", "side", "back"):
            sel = cls == v
            out["by_view"][v] = {"frames": int(sel.sum()), "pa_mpjpe_mm": _mean(pa_all[sel]),
                                 "flip_rate": _mean(flip_all[sel]), "head_err_deg": _mean(head_all[sel])}
    # "mean" over frames of all actions (each action has the same number of frames).
    out["pa_mpjpe_mm"]["mean"] = _mean(all_pa)
    out["pa_mpjpe_sum14_mm"]["mean"] = _mean(all_sum)
    out["max_sum14_mm"]["mean"] = _mean(v for k, v in out["max_sum14_mm"].items() if v is not None)
    out["max_pa_mpjpe_mm"]["mean"] = _mean(v for k, v in out["max_pa_mpjpe_mm"].items() if v is not None)
    out["mpjpe_pelvis_mm"]["mean"] = _mean(all_pel)
    out["pa_mpjpe_head_visible_mm"]["mean"] = _mean(all_vis)
    out["flip_rate"] = _mean(all_flip) if all_flip else 0.0
    out["head_err_deg"] = _mean(all_head)
    out["facing_err_deg"] = _mean(all_face)
    out["frames"] = len(run.records)
    out["fit_failures"] = sum(1 for r in run.records if not r.fitted)
    its = [r.iterations for r in run.records]
    out["iterations"] = {"mean": _mean(its), "p50": _pct(its, 50), "max": _max(its)}
    out["latency_ms"] = {"cold_p50": _pct(run.cold_ms, 50), "cold_p95": _pct(run.cold_ms, 95),
                         "warm_p50": _pct(run.warm_ms, 50), "warm_p95": _pct(run.warm_ms, 95),
                         "cold_n": len(run.cold_ms), "warm_n": len(run.warm_ms)}
    if run.tracking_ms:
        out["latency_ms"].update({"tracking_p50": _pct(run.tracking_ms, 50),
                                  "tracking_p95": _pct(run.tracking_ms, 95),
                                  "tracking_n": len(run.tracking_ms)})
        out["warm_fallback_rate"] = run.fallbacks / len(run.tracking_ms)
    return out


def check_targets(settings: dict, actions: Sequence[str]) -> list[dict]:
    """The issue's targets, evaluated on this run (every miss is listed with its figures)."""
    out = []
    for s, block in settings.items():
        ms = block["methods"]
        if not all(k in ms for k in ("smplify", "mfpm")):
            continue
        mf, sp = ms["mfpm"], ms["smplify"]
        worse = [a for a in actions if mf["pa_mpjpe_mm"].get(a) is not None and sp["pa_mpjpe_mm"].get(a) is not None
                 and not mf["pa_mpjpe_mm"][a] < sp["pa_mpjpe_mm"][a]]
        out.append({"setting": s, "target": "mfpm PA-MPJPE < smplify on every action",
                    "pass": not worse,
                    "figures": {a: [mf["pa_mpjpe_mm"][a], sp["pa_mpjpe_mm"][a]] for a in worse}})
        if "mfpm_no_head" in ms:
            nh = ms["mfpm_no_head"]
            # Scored on the frames where the head was detected (>= 3 of 5 head points), per
            # action; actions with no such frame are skipped.
            key = "pa_mpjpe_head_visible_mm"
            head_actions = [a for a in actions if mf[key].get(a) is not None and nh[key].get(a) is not None]
            worse = [a for a in head_actions if not mf[key][a] < nh[key][a]]
            out.append({"setting": s, "target": "mfpm PA-MPJPE < mfpm_no_head where the head is visible",
                        "pass": not worse, "actions": head_actions,
                        "figures": {a: [mf[key][a], nh[key][a]] for a in worse}})
        out.append({"setting": s, "target": "mfpm flip rate < 2 %", "pass": mf["flip_rate"] < 0.02,
                    "figures": {"mfpm": mf["flip_rate"]}})
        if mf["head_err_deg"] is not None and sp["head_err_deg"] is not None:
            out.append({"setting": s, "target": "mfpm head error >= 30 % below smplify",
                        "pass": mf["head_err_deg"] <= 0.7 * sp["head_err_deg"],
                        "figures": {"mfpm": mf["head_err_deg"], "smplify": sp["head_err_deg"],
                                    "reduction": 1 - mf["head_err_deg"] / sp["head_err_deg"]
                                    if sp["head_err_deg"] else None}})
        lat = mf["latency_ms"]
        if lat["cold_p50"] is not None:
            out.append({"setting": s, "target": "cold p50 <= 500 ms (mfpm)",
                        "pass": lat["cold_p50"] <= 500, "figures": {"cold_p50": lat["cold_p50"]}})
        if "mfpm_tracking" in ms and ms["mfpm_tracking"]["latency_ms"]["warm_p50"] is not None:
            w = ms["mfpm_tracking"]["latency_ms"]["warm_p50"]
            out.append({"setting": s, "target": "warm p50 <= 20 ms (mfpm_tracking)",
                        "pass": w <= 20, "figures": {"warm_p50": w}})
    return out


# ---------------------------------------------------------------------------------------------
# Output


def _fmt(v, digits=1) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def markdown_tables(result: dict) -> str:
    lines = []
    actions = result["actions"]
    meta = result.get("meta")
    if meta:
        mc = meta["machine"]
        lines.append(f"Command: `{meta['command']}`  \n"
                     f"Date {meta['date_utc']}; {mc['cpu']}, {mc['affinity_cpus']} CPUs, "
                     f"{mc['memory_gb']} GiB, {mc['platform']}; torch {meta['torch']}, "
                     f"{meta['torch_threads']} thread(s) per fit; {meta['elapsed_s']} s wall, "
                     f"{meta['cpu_s']} s CPU; code {meta['git_commit']} / {meta['source_sha256_16']}.  \n"
                     f"{result['settings'][next(iter(result['settings']))]['frames_per_action']} evaluation "
                     f"frames per action and setting ({meta['rate_hz']:.0f} Hz clips, one frame in "
                     f"{meta['eval_stride']} scored), seed {meta['seed']}; errors over the 14 joints "
                     f"{', '.join(meta['eval_joints'])}.\n")
    for s, block in result["settings"].items():
        ms = block["methods"]
        lines.append(f"## Setting `{s}`\n")
        for key, title, digits in (
                ("pa_mpjpe_mm", "PA-MPJPE, mean over the 14 joints (mm)", 1),
                ("pa_mpjpe_sum14_mm", "PA-MPJPE, sum over the 14 joints (mm; the paper's figure, Table 3)", 0),
                ("max_sum14_mm", "Maximum per-frame error, sum over 14 joints (mm; Table 1)", 0),
                ("pa_mpjpe_head_visible_mm", "PA-MPJPE on frames with the head detected (mm; Table 2)", 1),
                ("mpjpe_pelvis_mm", "MPJPE after pelvis alignment (mm)", 1),
                ("flip_rate_per_action", "Front/back flip rate (%)", 1),
                ("head_err_deg_per_action", "Head direction error (deg)", 1)):
            lines.append(f"**{title}**\n")
            lines.append("| method | " + " | ".join(actions) + " | mean |")
            lines.append("|---" * (len(actions) + 2) + "|")
            for m, d in ms.items():
                vals = d[key]
                scale = 100.0 if key == "flip_rate_per_action" else 1.0
                row = [_fmt(None if vals.get(a) is None else vals[a] * scale, digits) for a in actions]
                if key == "flip_rate_per_action":
                    mean = d["flip_rate"] * 100.0
                elif key == "head_err_deg_per_action":
                    mean = d["head_err_deg"]
                else:
                    mean = vals.get("mean")
                lines.append(f"| {m} | " + " | ".join(row) + f" | {_fmt(mean, digits)} |")
            lines.append("")
        lines.append("**By viewpoint (all actions): PA-MPJPE mm / flip % / head deg (frames)**\n")
        lines.append("| method | front | side | back |")
        lines.append("|---|---|---|---|")
        for m, d in ms.items():
            cells = []
            for v in ("front", "side", "back"):
                b = d.get("by_view", {}).get(v)
                cells.append("-" if not b or not b["frames"] else
                             f"{_fmt(b['pa_mpjpe_mm'])} / {_fmt((b['flip_rate'] or 0) * 100)} / "
                             f"{_fmt(b['head_err_deg'])} ({b['frames']})")
            lines.append(f"| {m} | " + " | ".join(cells) + " |")
        lines.append("")
        lines.append("**Summary**\n")
        lines.append("| method | PA-MPJPE mm | sum14 mm | MPJPE-pelvis mm | flip % | head deg | "
                     "cold p50/p95 ms | warm p50/p95 ms | all tracking frames p50/p95 ms (warm fits "
                     "redone cold) | iterations | failures |")
        lines.append("|---" * 11 + "|")
        for m, d in ms.items():
            lat = d["latency_ms"]
            lines.append(
                f"| {m} | {_fmt(d['pa_mpjpe_mm']['mean'])} | {_fmt(d['pa_mpjpe_sum14_mm']['mean'], 0)} | "
                f"{_fmt(d['mpjpe_pelvis_mm']['mean'])} | {_fmt(d['flip_rate'] * 100)} | {_fmt(d['head_err_deg'])} | "
                f"{_fmt(lat['cold_p50'], 0)}/{_fmt(lat['cold_p95'], 0)} | "
                f"{_fmt(lat['warm_p50'], 1)}/{_fmt(lat['warm_p95'], 1)} | "
                + (f"{_fmt(lat.get('tracking_p50'), 1)}/{_fmt(lat.get('tracking_p95'), 1)} "
                   f"({_fmt(100 * d['warm_fallback_rate'], 0)} %) | " if "warm_fallback_rate" in d else "- | ")
                + f"{_fmt(d['iterations']['mean'], 0)} | {d['fit_failures']}/{d['frames']} |")
        lines.append("")
    if result.get("targets"):
        lines.append("## Targets\n")
        lines.append("| setting | target | pass | figures |")
        lines.append("|---|---|---|---|")
        for t in result["targets"]:
            lines.append(f"| {t['setting']} | {t['target']} | {'yes' if t['pass'] else 'NO'} | "
                         f"{json.dumps(_round(t['figures']))} |")
        lines.append("")
    return "\n".join(lines)


def _round(x, nd=3):
    if isinstance(x, float):
        return round(x, nd)
    if isinstance(x, dict):
        return {k: _round(v, nd) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_round(v, nd) for v in x]
    return x


def _machine() -> dict:
    cpu = platform.processor() or ""
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        mem_gb = round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2 ** 30, 1)
    except (ValueError, OSError):
        mem_gb = None
    return {"platform": platform.platform(), "python": platform.python_version(), "cpu": cpu,
            "cpu_count": os.cpu_count(), "memory_gb": mem_gb,
            "affinity_cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None}


def source_digest() -> str:
    """sha256 (first 16 hex) of the fitter, model and generator sources: which code made a run
    (the repository may have uncommitted changes while it is developed)."""
    import hashlib
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for p in sorted([*root.glob("fitting/*.py"), root / "synth.py", root / "metrics.py",
                     root / "forward.py", root / "keypoints.py", root / "body_model.py", Path(__file__)]):
        if p.exists():
            h.update(p.name.encode()); h.update(p.read_bytes())
    return h.hexdigest()[:16]


def _git_commit() -> str | None:
    import subprocess
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=Path(__file__).resolve().parent, capture_output=True, text=True, timeout=10)
        if out.returncode == 0:
            return out.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return None


def peak_rss_mb() -> float:
    """Peak resident set size of this process (Linux ru_maxrss is in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# ---------------------------------------------------------------------------------------------
# Plots


def write_plots(result: dict, runs: dict, clips: dict, plot_dir: Path, fit_model) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    plot_dir.mkdir(parents=True, exist_ok=True)
    written = []
    actions = result["actions"]
    settings = list(result["settings"])
    # 1. Error per action and method.
    fig, axes = plt.subplots(len(settings), 1, figsize=(max(8, 1.1 * len(actions) + 2), 3.6 * len(settings)),
                             squeeze=False)
    for ax, s in zip(axes[:, 0], settings):
        ms = result["settings"][s]["methods"]
        w = 0.8 / max(1, len(ms))
        for k, (m, d) in enumerate(ms.items()):
            vals = [d["pa_mpjpe_mm"].get(a) or np.nan for a in actions]
            ax.bar(np.arange(len(actions)) + (k - (len(ms) - 1) / 2) * w, vals, w, label=m)
        ax.set_xticks(np.arange(len(actions)))
        ax.set_xticklabels(actions, rotation=20, fontsize=8)
        ax.set_ylabel("PA-MPJPE (mm, 14 joints)")
        ax.set_title(f"{s}: error per action")
        ax.legend(fontsize=7, ncol=len(ms))
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    p = plot_dir / "error_per_action.png"
    fig.savefig(p, dpi=110); plt.close(fig); written.append(str(p))
    # 2. Latency distribution.
    fig, ax = plt.subplots(figsize=(8, 3.8))
    data, labels = [], []
    for s in settings:
        for m, run in runs[s].items():
            if run.cold_ms and m != "mfpm_tracking":
                data.append(run.cold_ms); labels.append(f"{m}\ncold ({s})")
            if m == "mfpm_tracking" and run.warm_ms:
                data.append(run.warm_ms); labels.append(f"tracking\nwarm ({s})")
    if data:
        ax.boxplot(data, showfliers=True)
        ax.set_xticks(range(1, len(labels) + 1))
        ax.set_xticklabels(labels, fontsize=6)
        ax.set_yscale("log")
        ax.set_ylabel("latency per frame, 1 person (ms)")
        ax.axhline(500, color="r", ls="--", lw=0.8); ax.axhline(20, color="g", ls="--", lw=0.8)
        ax.set_title("Fit latency (red: cold target 500 ms, green: warm target 20 ms)")
        ax.grid(axis="y", alpha=0.3, which="both")
    fig.tight_layout()
    p = plot_dir / "latency.png"
    fig.savefig(p, dpi=110); plt.close(fig); written.append(str(p))
    # 3. A sheet of fits.
    p = plot_dir / "fits.png"
    if _fit_sheet(runs, clips, p, fit_model):
        written.append(str(p))
    return written


def _fit_sheet(runs: dict, clips: dict, path: Path, fit_model, n: int = 6) -> bool:
    """2D keypoints over the projected fitted mesh, and a 3D side view, for a few mfpm fits."""
    import matplotlib.pyplot as plt
    import torch
    from mfpm_ros.forward import KeypointForward
    from mfpm_ros.keypoints import BODY25_BONES
    picks = []
    used_actions: set[str] = set()
    for s in runs:
        rec = [r for r in runs[s].get("mfpm", MethodRuns()).records if r.fitted]
        if not rec:
            continue
        # Typical fits, not the best or worst: per view class (front, side, back) the record
        # whose error is nearest the method's median, each from an action not shown yet.
        pa = np.array([M.pa_mpjpe(r.pred, r.gt) for r in rec])
        med = float(np.median(pa))
        cls = [_view_class(r.gt) for r in rec]
        for v in ("front", "side", "back")[: max(1, n // len(runs))]:
            cand = [i for i in range(len(rec)) if cls[i] == v and rec[i].action not in used_actions]
            cand = cand or [i for i in range(len(rec)) if cls[i] == v] or list(range(len(rec)))
            i = min(cand, key=lambda i: abs(pa[i] - med))
            used_actions.add(rec[i].action)
            picks.append((s, rec[i]))
    if not picks:
        return False
    kf = KeypointForward(fit_model)
    fig, axes = plt.subplots(2, len(picks), figsize=(3.4 * len(picks), 6.4), squeeze=False)
    for k, (s, r) in enumerate(picks):
        clip = clips[s][r.action][r.clip]
        seq = clip.seq
        fr = seq.frames[r.frame]
        x = torch.as_tensor(r.params[None], dtype=fit_model.dtype)
        with torch.no_grad():
            v = kf.vertices(x[:, :10], x[:, 10:13], x[:, 13:82], x[:, 82:85])[0].double().numpy()
        cam = seq.fit_camera
        uv = cam.project(v)
        ax = axes[0, k]
        faces = fit_model.faces
        ax.triplot(uv[:, 0], uv[:, 1], faces[::2], color="0.55", lw=0.1, alpha=0.6)
        kp = fr.keypoints[0]
        ok = kp[:, 2] > 0
        for i, j in BODY25_BONES:
            if ok[i] and ok[j]:
                ax.plot(kp[[i, j], 0], kp[[i, j], 1], "-", color="tab:blue", lw=0.8, zorder=2)
        ax.scatter(kp[ok, 0], kp[ok, 1], s=9, c=kp[ok, 2], cmap="autumn_r", vmin=0, vmax=1, zorder=3)
        # Crop to the person (detections and mesh) so the fit is readable.
        pts = np.concatenate([uv, kp[ok, :2]])
        lo, hi = np.nanmin(pts, 0), np.nanmax(pts, 0)
        pad = 0.08 * (hi - lo).max()
        ax.set_xlim(lo[0] - pad, hi[0] + pad); ax.set_ylim(hi[1] + pad, lo[1] - pad)
        ax.set_aspect("equal")
        ax.set_title(f"{s}: {r.action}, view {clip.view_deg:.0f} deg\n"
                     "detections (colour = confidence) over the fitted mesh", fontsize=7)
        ax.set_xticks([]); ax.set_yticks([])
        # 3D side view (camera depth to the right, image up = up): fitted mesh and joints vs
        # the true joints, each centred on its own pelvis (a monocular fit's depth is not
        # what is judged here; a front/back flip shows as mirrored limbs).
        ax = axes[1, k]
        pv = v - r.pred[8]
        gj = r.gt - r.gt[8]
        pj = r.pred - r.pred[8]
        ax.scatter(pv[::5, 2], -pv[::5, 1], s=0.3, c="0.7")
        for i, j in BODY25_BONES:
            ax.plot(gj[[i, j], 2], -gj[[i, j], 1], "-", color="tab:green", lw=1.2)
            ax.plot(pj[[i, j], 2], -pj[[i, j], 1], "--", color="tab:red", lw=1.0)
        ax.plot([], [], "-", color="tab:green", label="truth")
        ax.plot([], [], "--", color="tab:red", label="fit")
        ax.set_aspect("equal"); ax.set_xlabel("depth (m)", fontsize=7)
        ax.set_title(f"side view; PA-MPJPE {M.pa_mpjpe(r.pred, r.gt):.0f} mm, "
                     f"facing err {M.facing_error_deg(r.pred, r.gt):.0f} deg", fontsize=7)
        ax.tick_params(labelsize=6)
        if k == 0:
            ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110); plt.close(fig)
    return True


# ---------------------------------------------------------------------------------------------
# Entry point


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="mfpm_bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help=f"{QUICK.frames} frames per action instead of {FULL.frames}")
    p.add_argument("--setting", choices=("same-model", "mismatch", "both"), default="both")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON here")
    p.add_argument("--plots", metavar="DIR", help="write PNG plots into this folder")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--actions", default=None,
                   help="comma-separated subset of the actions (default: all 11)")
    p.add_argument("--frames", type=int, default=None, help="evaluation frames per action")
    p.add_argument("--methods", default=None, help=f"comma-separated subset of {','.join(METHODS)}")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads for the fits (default: FitConfig.threads, the fitter's own choice)")
    p.add_argument("--markdown", metavar="PATH", help="also write the tables to this file")
    p.add_argument("--verbose", action="store_true",
                   help="one line per action on stderr (for runs without a terminal)")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        actions = list(ACTIONS) if not args.actions else [canonical_name(a) for a in args.actions.split(",") if a.strip()]
        methods = list(METHODS) if not args.methods else [m.strip() for m in args.methods.split(",") if m.strip()]
        bad = [m for m in methods if m not in METHODS]
        if bad or any(a == "demo" for a in actions):
            raise ValueError(f"unknown method(s) {bad}" if bad else "demo is not an action")
    except ValueError as e:
        print(f"mfpm_bench: {e}", file=sys.stderr)
        return 2
    settings = list(SETTINGS) if args.setting == "both" else [args.setting]
    plan = plan_for(args.frames, args.quick)

    import torch
    from mfpm_ros.body_model import load_body_model
    from mfpm_ros.fitting import FitConfig, Fitter, Tracker
    try:
        from mfpm_ros.fitting import TrackerConfig
    except ImportError:      # the tracker's config may live elsewhere
        from mfpm_ros.fitting.config import TrackerConfig
    from tqdm import tqdm

    t_start = time.perf_counter()
    cpu_start = time.process_time()
    fit_model = load_body_model()
    over = {} if args.threads is None else {"threads": max(1, args.threads)}
    configs = {"smplify": FitConfig.smplify(**over), "mfpm_no_head": FitConfig.mfpm_no_head(**over),
               "mfpm": FitConfig(**over), "mfpm_tracking": FitConfig(**over)}
    digest = source_digest()            # the code this run uses, before anything can change
    fitters = {m: Fitter(fit_model, configs[m]) for m in methods}
    tracker_factory = (lambda: Tracker(fitters["mfpm_tracking"], TrackerConfig())) \
        if "mfpm_tracking" in methods else None
    # Warm up (first-call allocations, lazy imports) outside the timings.
    warm_seq = make_sequence("Walking", seconds=2 / RATE_HZ, rate_hz=RATE_HZ, seed=args.seed + 99991)
    for m in methods:
        fitters[m].fit(warm_seq.frames[0].keypoints, warm_seq.layout, _camera(warm_seq.fit_camera))

    total = len(settings) * len(actions) * plan.frames * len(methods)
    bar = tqdm(total=total, file=sys.stderr, disable=not sys.stderr.isatty(), unit="fit",
               desc="mfpm_bench")
    result: dict = {"settings": {}, "actions": actions}
    all_runs: dict = {}
    all_clips: dict = {}
    spent = {"generate": 0.0, "fit": 0.0}
    for s in settings:
        runs = {m: MethodRuns() for m in methods}
        clips_by_action = {}
        head_vis = {}
        for a in actions:
            bar.set_postfix_str(f"{s} {a}")
            t0 = time.perf_counter()
            clips = make_clips(a, s, plan, args.seed)
            t1 = time.perf_counter()
            clips_by_action[a] = clips
            r = run_methods(clips, fitters, tracker_factory, methods, progress=bar)
            spent["generate"] += t1 - t0
            spent["fit"] += time.perf_counter() - t1
            if args.verbose:
                print(f"mfpm_bench: {s} {a}: {time.perf_counter() - t0:.1f} s "
                      f"(total {time.perf_counter() - t_start:.0f} s)", file=sys.stderr, flush=True)
            for m in methods:
                runs[m].records += r[m].records
                runs[m].cold_ms += r[m].cold_ms
                runs[m].warm_ms += r[m].warm_ms
                runs[m].tracking_ms += r[m].tracking_ms
                runs[m].fallbacks += r[m].fallbacks
            ref = r[methods[0]].records
            head_vis[a] = _mean(float(x.head_visible) for x in ref) if ref else None
        result["settings"][s] = {
            "methods": {m: score(runs[m], actions) for m in methods},
            "head_visible_fraction": head_vis,
            "clips_per_action": plan.clips, "eval_frames_per_clip": plan.eval_per_clip,
            "frames_per_action": plan.frames}
        all_runs[s] = runs
        all_clips[s] = clips_by_action
    bar.close()
    result["targets"] = check_targets(result["settings"], actions)
    result["meta"] = {
        "command": " ".join(shlex.quote(a) for a in ["mfpm_bench"] + list(sys.argv[1:] if argv is None else argv)),
        "date_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": _machine(), "torch": torch.__version__, "torch_threads": torch.get_num_threads(),
        "numpy": np.__version__, "seed": args.seed, "quick": bool(args.quick),
        "rate_hz": RATE_HZ, "eval_stride": STRIDE, "model": getattr(fit_model, "name", "?"),
        "layout": "body25", "elapsed_s": round(time.perf_counter() - t_start, 1),
        # CPU time of this process (all threads): less sensitive than wall time to other
        # programs on a shared machine, though spinning worker threads inflate it.
        "cpu_s": round(time.process_time() - cpu_start, 1),
        "load_average_at_end": [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None,
        "peak_rss_mb": round(peak_rss_mb(), 1),
        "git_commit": _git_commit(), "source_sha256_16": digest,
        "fit_threads": getattr(configs["mfpm"], "threads", None),
        "time_s": {k: round(v, 1) for k, v in spent.items()},
        "eval_joints": list(M.EVAL14_NAMES),
        "note": "latencies are wall clock on a shared machine; one process runs all methods"}
    for s in result["settings"]:
        result["settings"][s]["peak_rss_mb"] = result["meta"]["peak_rss_mb"]
    text = markdown_tables(result)
    if args.plots:
        try:
            result["meta"]["plots"] = write_plots(result, all_runs, all_clips, Path(args.plots), fit_model)
        except Exception as e:      # a plot must never lose the numbers
            print(f"mfpm_bench: plots failed: {e!r}", file=sys.stderr)
    print(text)
    print(f"(elapsed {result['meta']['elapsed_s']} s, CPU {result['meta']['cpu_s']} s, peak RSS "
          f"{result['meta']['peak_rss_mb']} MB, {result['meta']['torch_threads']} torch thread(s) per fit, "
          f"{result['meta']['machine']['affinity_cpus']} CPUs available)")
    if args.markdown:
        Path(args.markdown).parent.mkdir(parents=True, exist_ok=True)
        Path(args.markdown).write_text(text + "\n")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=1, allow_nan=False, default=_json_default) + "\n")
    return 0


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


if __name__ == "__main__":
    sys.exit(main())
