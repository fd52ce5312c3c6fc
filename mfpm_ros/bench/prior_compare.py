"""Compare candidate open pose priors by the real-motion benchmark.

    python -m mfpm_ros.bench.prior_compare [--corpus PATH] [--frames N] [--out DIR]
        [--candidates 8:full,16:full,32:full,8:diag,...] [--methods mfpm]

Each candidate ``K:covariance[:fraction]`` is fitted to the retargeted train clips
(``mfpm_ros.mocap.prior_build``; ``fraction`` < 1 keeps every round(1/fraction)-th train
clip) and written to ``DIR/prior_<K>_<cov>[_<fraction>].npz``; then ``mfpm_bench --setting
real-motion --gmm <file>`` runs the given methods with it (plus one run of the ranges prior as
the reference). The table (Markdown, also ``DIR/compare.md`` and ``DIR/compare.json``) lists
per candidate the overall PA-MPJPE (12 limb joints), the worst activity group, flips, head
error, cold latency and the held-out log-likelihood.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence


def _parse(spec: str) -> tuple[int, str, float]:
    parts = spec.split(":")
    return int(parts[0]), parts[1] if len(parts) > 1 else "full", \
        float(parts[2]) if len(parts) > 2 else 1.0


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mfpm_ros.bench.prior_compare",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--corpus", default=None)
    p.add_argument("--frames", type=int, default=16, help="evaluation frames per group")
    p.add_argument("--out", default="out/mocap/prior_compare")
    p.add_argument("--candidates", default="8:full,16:full,32:full,8:diag,32:diag")
    p.add_argument("--methods", default="mfpm")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-reference", action="store_true",
                   help="skip the ranges prior's run (when a full benchmark run has it)")
    p.add_argument("--weight-scales", default="",
                   help="also run the first candidate with SMPLify's annealed pose prior weights "
                        "times each of these factors, e.g. 0.5,2")
    args = p.parse_args(argv)

    from mfpm_ros.bench import cli
    from mfpm_ros.mocap.dataset import load_corpus
    from mfpm_ros.mocap.prior_build import build_prior
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    corpus = load_corpus(args.corpus)
    rows = []
    bench_args = ["--setting", "real-motion", "--frames", str(args.frames), "--methods",
                  args.methods, "--seed", str(args.seed)]
    if args.corpus:
        bench_args += ["--corpus", args.corpus]
    runs = [] if args.no_reference else [("ranges", None, None)]
    for spec in args.candidates.split(","):
        k, cov, frac = _parse(spec)
        name = f"prior_{k}_{cov}" + ("" if frac == 1.0 else f"_{frac:g}")
        path = out / f"{name}.npz"
        arrays = build_prior(corpus, path, n_components=k, covariance_type=cov,
                             clip_fraction=frac, seed=args.seed)
        runs.append((name, path, arrays))
    from mfpm_ros.fitting.config import FitConfig
    smplify = FitConfig().pose_prior_weights
    scaled = []
    for f in [float(x) for x in args.weight_scales.split(",") if x.strip()]:
        name, path, arrays = next(r for r in runs if r[1] is not None)
        scaled.append((f"{name}_w{f:g}", path, arrays,
                       ",".join(f"{w * f:g}" for w in smplify)))
    for name, path, arrays, *weights in runs + scaled:
        js = out / f"{name}.json"
        extra = ["--pose-prior", "ranges"] if path is None else \
            ["--pose-prior", "open", "--gmm", str(path)]
        if weights:
            extra += ["--open-prior-weights", weights[0]]
        code = cli.main(bench_args + extra + ["--json", str(js)])
        if code:
            return code
        result = json.loads(js.read_text())
        block = result["settings"]["real-motion"]
        d = block["methods"][args.methods.split(",")[0]]
        worst = max(block["columns"], key=lambda c: d["pa_mpjpe_mm"][c] or 0)
        rows.append({
            "prior": name, "pa_mpjpe_mm": d["pa_mpjpe_mm"]["mean"],
            "per_group": {c: d["pa_mpjpe_mm"][c] for c in block["columns"]},
            "worst_group": [worst, d["pa_mpjpe_mm"][worst]], "flip_rate": d["flip_rate"],
            "head_err_deg": d["head_err_deg"], "cold_p50_ms": d["latency_ms"]["cold_p50"],
            "train_frames": None if arrays is None else int(arrays["frames"]),
            "train_clips": None if arrays is None else len(arrays["train_clips"]),
            "test_loglik": None if arrays is None else float(arrays["test_loglik"])})
    lines = ["| prior | PA-MPJPE mm (12 limb joints) | worst group | flips % | head deg | "
             "cold p50 ms | train frames (clips) | held-out log-lik |", "|---" * 8 + "|"]
    for r in rows:
        lines.append(
            f"| {r['prior']} | {r['pa_mpjpe_mm']:.1f} | {r['worst_group'][0]} "
            f"{r['worst_group'][1]:.1f} | {100 * r['flip_rate']:.1f} | {r['head_err_deg']:.1f} | "
            f"{r['cold_p50_ms']:.0f} | "
            + ("-" if r["train_frames"] is None else f"{r['train_frames']} ({r['train_clips']})")
            + " | " + ("-" if r["test_loglik"] is None else f"{r['test_loglik']:.1f}") + " |")
    text = "\n".join(lines)
    print(text)
    (out / "compare.md").write_text(text + "\n")
    (out / "compare.json").write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
