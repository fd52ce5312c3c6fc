"""mfpm_bench: the paper's comparisons (Tables 1-3) repeated on synthetic sequences.

    mfpm_bench [--quick] [--setting same-model|mismatch|proportions|real-motion|both|all]
               [--json PATH] [--plots DIR] [--seed N] [--actions A,B,...] [--frames N] [--threads N]
               [--pose-prior open|ranges|both] [--gmm PATH] [--corpus PATH] [--init lifter|torso]
               [--real-motion-subjects test|train]

For each setting (``same-model``: ground truth from the fitted model; ``mismatch``: bodies,
keypoints and focal length the fitter cannot represent exactly, the headline; ``proportions``:
bodies far from the adult mean made by Anny itself, children 1.0-1.5 m and adults with
shoulders 25 % narrower or wider and torsos 15 % shorter or longer, reported per body group;
``real-motion``: CMU motion capture of held-out subjects, see ``mfpm_ros.bench.real_motion``)
and each of the paper's 11 actions (real-motion: each activity group), ``mfpm_ros.bench.synth``
makes short clips at 30 Hz seen from stratified camera azimuths (front, side, back, other side,
then again with jitter). ``both`` = same-model and mismatch, ``all`` = all four. Every
``STRIDE``-th frame is an
evaluation frame; all methods are scored on exactly these frames and keypoints:

* ``smplify``: data term + priors, SMPLify's shoulder-distance flip test (``FitConfig.smplify``)
* ``mfpm_no_head``: plus MFPM's orientation stage (``FitConfig.mfpm_no_head``)
* ``mfpm``: the full method, cold (``FitConfig()``)
* ``mfpm_tracking``: the full method through ``Tracker``, fed every 30 Hz frame of the clip
  (warm starts from the previous frame), scored on the evaluation frames.

Pose prior (``--pose-prior``): ``open`` (the shipped mixture learned from CMU motion capture,
the fitter's default), ``ranges`` (the built-in range + neutral prior) or ``both``. By default
the synthetic settings run ``open`` and ``real-motion`` runs both; a setting that runs several
priors reports ``methods.<method>.<prior>`` in the JSON and rows ``<method> (<prior>)`` in the
tables. ``--gmm PATH`` replaces the open prior's file (SMPLify's ``gmm_08.pkl`` or a candidate
prior being compared).

Metrics per action and method (``mfpm_ros.bench.metrics``): PA-MPJPE over the 14 joints (mean mm, and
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
import os
import shlex
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from mfpm_ros.bench import metrics as M
from mfpm_ros.bench.plan import FULL, METHODS, QUICK, RATE_HZ, STRIDE, make_clips, plan_for
from mfpm_ros.bench.plots import write_plots
from mfpm_ros.bench.report import _git_commit, _machine, markdown_tables, peak_rss_mb, source_digest
from mfpm_ros.bench.run import MethodRuns, run_methods
from mfpm_ros.bench.score import _mean, check_targets, score
from mfpm_ros.bench.real_motion import LIMB12, SETTING as REAL, SPLITS, make_real_clips
from mfpm_ros.bench.synth import ACTIONS, SETTINGS, canonical_name, make_sequence

# whose motion the real-motion setting shows, per --real-motion-subjects
REAL_SUBJECTS = {"test": "Held-out CMU test subjects",
                 "train": "CMU train subjects (a tuning run: the pose prior and the lifter were "
                          "trained on them)"}
REAL_NOTE = (" (real motion capture). PA-MPJPE over the 12 limb joints, "
             "scored against the mocap's own joint centres; the face and foot points (detections "
             "and the nose of the 14-joint sum) come from the retargeted body model's posed "
             "landmarks, since motion capture does not record them. Columns are activity groups.")


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="mfpm_bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help=f"{QUICK.frames} frames per action instead of {FULL.frames}")
    p.add_argument("--setting", choices=(*SETTINGS, REAL, "both", "all"),
                   default="both",
                   help="both = same-model and mismatch; all = every setting, proportions and real-motion too")
    p.add_argument("--pose-prior", choices=("open", "ranges", "both"), default=None,
                   help="pose prior of the fits (default: open; real-motion runs both)")
    p.add_argument("--gmm", metavar="PATH", default=None,
                   help="a mixture file in gmm_08.pkl's layout instead of the shipped open prior")
    p.add_argument("--open-prior-weights", metavar="W,W,W,W", default=None,
                   help="annealed pose prior weights with the open prior (default: the config's)")
    p.add_argument("--corpus", metavar="PATH", default=None,
                   help="retargeted CMU corpus for real-motion (default out/mocap/cmu_retargeted.npz)")
    p.add_argument("--real-motion-subjects", choices=SPLITS, default="test",
                   help="whose clips the real-motion setting shows: the held-out test subjects "
                        "(the benchmark) or the train subjects (for tuning the fitter without "
                        "looking at the test subjects; the prior and the lifter were trained on "
                        "them, so the figures flatter both)")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON here")
    p.add_argument("--plots", metavar="DIR", help="write PNG plots into this folder")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--actions", default=None,
                   help="comma-separated subset of the actions (default: all 11)")
    p.add_argument("--frames", type=int, default=None, help="evaluation frames per action")
    p.add_argument("--methods", default=None, help=f"comma-separated subset of {','.join(METHODS)}")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads for the fits (default: FitConfig.threads, the fitter's own choice)")
    p.add_argument("--jacobian", choices=("exact", "finite_difference"), default=None,
                   help="FitConfig.jacobian for every method (default: FitConfig's)")
    p.add_argument("--init", choices=("lifter", "torso"), default="lifter",
                   help="where the methods' cold fits start (mfpm_init_torso always from the "
                        "torso; left out with --init torso, where it is mfpm)")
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
        if args.init == "torso":
            methods = [m for m in methods if m != "mfpm_init_torso"]
    except ValueError as e:
        print(f"mfpm_bench: {e}", file=sys.stderr)
        return 2
    settings = {"both": ["same-model", "mismatch"], "all": list(SETTINGS) + [REAL]}.get(
        args.setting, [args.setting])
    plan = plan_for(args.frames, args.quick)

    def priors_for(setting: str) -> list[str]:
        if args.pose_prior == "both" or (args.pose_prior is None and setting == REAL):
            return ["open", "ranges"]
        return [args.pose_prior or "open"]

    import torch
    from mfpm_ros.model.body_model import load_body_model
    from mfpm_ros.model.safe_pickle import ModelFileError
    from mfpm_ros.fitting import FitConfig, Fitter, Tracker
    try:
        from mfpm_ros.fitting import TrackerConfig
    except ImportError:      # the tracker's config may live elsewhere
        from mfpm_ros.fitting.config import TrackerConfig
    from tqdm import tqdm

    real = None
    if REAL in settings:
        from mfpm_ros.bench.real_motion import load_real_motion
        try:
            real = load_real_motion(args.corpus, split=args.real_motion_subjects)
        except FileNotFoundError as e:
            print(f"mfpm_bench: {e}", file=sys.stderr)
            return 2

    t_start = time.perf_counter()
    cpu_start = time.process_time()
    fit_model = load_body_model()
    over = {"init": args.init, **({} if args.threads is None else {"threads": max(1, args.threads)})}
    if args.jacobian is not None:
        over["jacobian"] = args.jacobian
    configs = {"smplify": FitConfig.smplify(**over), "mfpm_no_head": FitConfig.mfpm_no_head(**over),
               "mfpm": FitConfig(**over), "mfpm_tracking": FitConfig(**over),
               "mfpm_init_torso": FitConfig(**{**over, "init": "torso"}),
               "lifter_only": FitConfig.lifter_only(**{k: v for k, v in over.items() if k != "init"})}
    digest = source_digest()            # the code this run uses, before anything can change
    all_priors = sorted({p for s in settings for p in priors_for(s)}, key=["open", "ranges"].index)
    try:
        gmm_weights = {}
        if args.open_prior_weights:
            w = tuple(float(x) for x in args.open_prior_weights.split(","))
            gmm_weights = {"pose_prior_weights": w, "open_prior_weights": w}
        fitters = {(m, p): Fitter(fit_model, configs[m].replace(**gmm_weights) if p == "open"
                                  else configs[m], pose_prior=p,
                                  gmm_path=args.gmm if p == "open" else None)
                   for m in methods for p in all_priors}
    except ModelFileError as e:
        print(f"mfpm_bench: {e}", file=sys.stderr)
        return 2
    # Warm up (first-call allocations, lazy imports) outside the timings.
    warm_seq = make_sequence("Walking", seconds=2 / RATE_HZ, rate_hz=RATE_HZ, seed=args.seed + 99991)
    for f in fitters.values():
        f.fit(warm_seq.frames[0].keypoints, warm_seq.layout, warm_seq.fit_camera)

    columns_of = {s: (real.groups if s == REAL else actions) for s in settings}
    total = sum(len(columns_of[s]) * plan.frames * len(methods) * len(priors_for(s))
                for s in settings)
    bar = tqdm(total=total, file=sys.stderr, disable=not sys.stderr.isatty(), unit="fit",
               desc="mfpm_bench")
    result: dict = {"settings": {}, "actions": actions}
    all_runs: dict = {}
    all_clips: dict = {}
    spent = {"generate": 0.0, "fit": 0.0}
    for s in settings:
        priors = priors_for(s)
        label = (lambda m, p: m) if len(priors) == 1 else (lambda m, p: f"{m} ({p})")
        runs = {label(m, p): MethodRuns() for m in methods for p in priors}
        clips_by_action = {}
        head_vis = {}
        for a in columns_of[s]:
            bar.set_postfix_str(f"{s} {a}")
            t0 = time.perf_counter()
            clips = (make_real_clips(real, a, plan, args.seed) if s == REAL
                     else make_clips(a, s, plan, args.seed))
            t1 = time.perf_counter()
            clips_by_action[a] = clips
            for p in priors:
                fit_p = {m: fitters[(m, p)] for m in methods}
                tracker_factory = (lambda f=fit_p: Tracker(f["mfpm_tracking"], TrackerConfig())) \
                    if "mfpm_tracking" in methods else None
                r = run_methods(clips, fit_p, tracker_factory, methods, progress=bar)
                for m in methods:
                    k = label(m, p)
                    runs[k].records += r[m].records
                    runs[k].cold_ms += r[m].cold_ms
                    runs[k].warm_ms += r[m].warm_ms
                    runs[k].tracking_ms += r[m].tracking_ms
                    runs[k].fallbacks += r[m].fallbacks
                ref = r[methods[0]].records
                head_vis[a] = _mean(float(x.head_visible) for x in ref) if ref else None
            spent["generate"] += t1 - t0
            spent["fit"] += time.perf_counter() - t1
            if args.verbose:
                print(f"mfpm_bench: {s} {a}: {time.perf_counter() - t0:.1f} s "
                      f"(total {time.perf_counter() - t_start:.0f} s)", file=sys.stderr, flush=True)
        pa_joints = LIMB12 if s == REAL else M.EVAL14
        scores = {}
        for m in methods:
            per = {p: score(runs[label(m, p)], columns_of[s], pa_joints) for p in priors}
            scores[m] = per[priors[0]] if len(priors) == 1 else per
        result["settings"][s] = {
            "methods": scores, "columns": list(columns_of[s]),
            "pose_priors": priors,
            "pa_joints": "12 limb joints" if s == REAL else "14 joints",
            "head_visible_fraction": head_vis,
            "clips_per_action": plan.clips, "eval_frames_per_clip": plan.eval_per_clip,
            "frames_per_action": plan.frames}
        if s == REAL:
            result["settings"][s]["note"] = REAL_SUBJECTS[args.real_motion_subjects] + REAL_NOTE
            result["settings"][s]["subjects"] = args.real_motion_subjects
            result["settings"][s][f"{args.real_motion_subjects}_clips"] = [
                str(real.corpus["clips"][c]) for c in real.clips]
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
        "layout": "body25", "init": args.init, "elapsed_s": round(time.perf_counter() - t_start, 1),
        # CPU time of this process (all threads): less sensitive than wall time to other
        # programs on a shared machine, though spinning worker threads inflate it.
        "cpu_s": round(time.process_time() - cpu_start, 1),
        "load_average_at_end": [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None,
        "peak_rss_mb": round(peak_rss_mb(), 1),
        "git_commit": _git_commit(), "source_sha256_16": digest,
        "fit_threads": getattr(configs["mfpm"], "threads", None),
        "gmm": args.gmm, "open_prior_weights": args.open_prior_weights,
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
