"""``python -m mfpm_ros.lifter.timing``: how long one lift takes (the packaged weights, one
thread), for 1 and 10 people with all BODY_25 points seen. Prints the median and the 90th
percentile over ``--repeats`` lifts after a warm-up, as wall time and as this process's CPU
time (the figure that holds on a shared machine: the CPU time one core needs)."""
from __future__ import annotations

import argparse
import time
from typing import Sequence

import numpy as np
import torch

from .lifter import Lifter


class _Camera:
    fx = fy = 1000.0
    cx, cy = 640.0, 360.0


def time_lift(lifter: Lifter, people: int, repeats: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    keypoints = np.concatenate([rng.uniform((440, 160), (840, 560), (people, 25, 2)),
                                np.ones((people, 25, 1))], axis=2)
    for _ in range(10):
        lifter.lift(keypoints, "body25", _Camera())
    ms, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        lifter.lift(keypoints, "body25", _Camera())
        cpu.append(1000.0 * (time.process_time() - c))
        ms.append(1000.0 * (time.perf_counter() - t))
    return {"people": people, "p50_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)),
            "cpu_mean_ms": float(np.mean(cpu))}


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mfpm_ros.lifter.timing", description=__doc__.split("\n")[0])
    p.add_argument("--repeats", type=int, default=200)
    p.add_argument("--weights", default=None, help="weights file (default: the packaged one)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    lifter = Lifter(args.weights)
    for people in (1, 10):
        r = time_lift(lifter, people, args.repeats)
        print(f"lift of {people:2d} people: wall p50 {r['p50_ms']:.2f} ms, p90 {r['p90_ms']:.2f} ms; "
              f"CPU {r['cpu_mean_ms']:.2f} ms per lift (one thread)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
