"""``python -m mfpm_ros.bench.fit_timing --bench``: cold and warm latency of the MFPM fitter.

Cold: independent fits of ``--repeats`` frames of a synthetic walking person (mfpm_ros.bench.synth,
detector noise on). Warm: the same person through a Tracker, frame after frame at 30 Hz (the
first, cold, frame not counted). Prints p50/p95 per fit, iterations per stage and PA-MPJPE.
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch


def bench(threads: int = 2, repeats: int = 20, people: int = 1, action: str = "Walking",
          model_path: str | None = None, seed: int = 3, config_changes: dict | None = None
          ) -> dict:
    from mfpm_ros.bench import synth
    from mfpm_ros.model.body_model import load_body_model
    from mfpm_ros.bench.metrics import pa_mpjpe
    from mfpm_ros.fitting.config import FitConfig, TrackerConfig
    from mfpm_ros.fitting.fitter import Fitter
    from mfpm_ros.fitting.tracker import Tracker

    torch.set_num_threads(threads)
    model = load_body_model(model_path)
    fitter = Fitter(model, FitConfig(**(config_changes or {})))
    seq = synth.make_sequence(action, people=people, seconds=(repeats + 1) / 30.0 + 0.1,
                              rate_hz=30.0, seed=seed)
    camera = seq.fit_camera
    frames = [f for f in seq.frames if len(f.keypoints) == people][:repeats + 1]
    fitter.fit(frames[0].keypoints, seq.layout, camera)          # first call builds caches
    cold_ms, cold_err, cold_iters = [], [], []
    for frame in frames[1:]:
        start = time.perf_counter()
        results = fitter.fit(frame.keypoints, seq.layout, camera)
        cold_ms.append((time.perf_counter() - start) * 1e3)
        cold_iters.append(results[0].iterations)
        cold_err += [pa_mpjpe(r.joints3d, j) for r, j in zip(results, frame.joints3d) if r.fitted]
    tracker = Tracker(fitter, TrackerConfig())
    warm_ms, warm_err, warm_iters, fallbacks = [], [], [], 0
    for k, frame in enumerate(frames):
        start = time.perf_counter()
        results = tracker.step(frame.stamp_ns, frame.keypoints, seq.layout, camera,
                               frame.track_ids)
        elapsed = (time.perf_counter() - start) * 1e3
        if k == 0:
            continue
        warm_ms.append(elapsed)
        warm_iters.append(results[0].iterations)
        fallbacks += sum("torso" in r.iterations or "cold_torso" in r.iterations
                         for r in results)
        warm_err += [pa_mpjpe(r.joints3d, j) for r, j in zip(results, frame.joints3d) if r.fitted]

    def stages(rows):
        """Median iterations per stage over the fits that ran the stage."""
        keys = sorted({k for r in rows for k in r})
        return {k: float(np.median([r[k] for r in rows if k in r])) for k in keys
                if sum(k in r for r in rows) * 2 >= len(rows)}

    return {
        "threads": threads, "fit_threads": fitter.config.threads,
        "optimizer": fitter.config.optimizer, "people": people, "frames": len(cold_ms), "action": action,
        "cold_p50_ms": float(np.percentile(cold_ms, 50)), "cold_p95_ms": float(np.percentile(cold_ms, 95)),
        "warm_p50_ms": float(np.percentile(warm_ms, 50)), "warm_p95_ms": float(np.percentile(warm_ms, 95)),
        "cold_iterations": stages(cold_iters), "warm_iterations": stages(warm_iters),
        "warm_cold_fallbacks": fallbacks,
        "cold_pa_mpjpe_mm": float(np.mean(cold_err)), "warm_pa_mpjpe_mm": float(np.mean(warm_err)),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mfpm_ros.bench.fit_timing",
                                     description="Latency of the MFPM fitter.")
    parser.add_argument("--bench", action="store_true", help="time cold and warm fits")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--people", type=int, default=1)
    parser.add_argument("--action", default="Walking")
    parser.add_argument("--model", default=None, help="body model file (default: open model)")
    parser.add_argument("--fit-threads", type=int, default=None,
                        help="FitConfig.threads (default 1; 0 = use the process's setting)")
    parser.add_argument("--optimizer", choices=("lm", "lbfgs", "adam"), default=None)
    args = parser.parse_args(argv)
    if not args.bench:
        parser.print_help()
        return 0
    changes = {}
    if args.fit_threads is not None:
        changes["threads"] = args.fit_threads or None
    if args.optimizer:
        changes["optimizer"] = args.optimizer
    r = bench(args.threads, args.repeats, args.people, args.action, args.model,
              config_changes=changes)
    print(f"MFPM fitter, {r['people']} person(s), {r['action']}, torch {torch.__version__}, "
          f"{r['threads']} torch thread(s) (fit: {r['fit_threads'] or r['threads']}), "
          f"optimizer {r['optimizer']}, {r['frames']} frames")
    print(f"cold: p50 {r['cold_p50_ms']:.1f} ms  p95 {r['cold_p95_ms']:.1f} ms  "
          f"iterations {r['cold_iterations']}  PA-MPJPE {r['cold_pa_mpjpe_mm']:.1f} mm")
    print(f"warm: p50 {r['warm_p50_ms']:.1f} ms  p95 {r['warm_p95_ms']:.1f} ms  "
          f"iterations {r['warm_iterations']}  PA-MPJPE {r['warm_pa_mpjpe_mm']:.1f} mm  "
          f"cold fallbacks {r['warm_cold_fallbacks']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
