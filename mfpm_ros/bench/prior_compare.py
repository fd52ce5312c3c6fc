"""Compare pose priors and their annealed weights by the benchmark, all in one run.

    python -m mfpm_ros.bench.prior_compare [--corpus PATH] [--out DIR]
        [--clips 4] [--per-clip 2] [--settings real-motion,same-model,mismatch] [--methods mfpm,mfpm_tracking]
        [--candidates 8:full,16:full,8:diag,8:full:frac=0.5,8:full:reg=0.01,...]
        [--weights x1,x0.5,404/404/57.4/4.78,...] [--no-reference]

A candidate ``K:covariance[:key=value...]`` is a prior fitted to the retargeted train clips
(``mfpm_ros.mocap.prior_build``) and written to ``DIR/prior_<spec>.npz``; keys: ``frac``
(keep every round(1/frac)-th train clip: the data-amount comparison), ``reg`` (the variance
floor, rad^2), ``wide`` (joints left out of the mixture, '+'-separated, e.g. ``neck+head``).
Each candidate runs with each weight set of ``--weights`` (``xF``: the config's annealed
weights for the open prior times F; ``a/b/c/d``: those four). The ranges prior runs once as
the reference. Every variant fits exactly the same clips and frames (made once), the variants
taking turns clip by clip so that a change in the machine's load touches all alike.

The table (stdout, ``DIR/compare.md``, ``DIR/compare.json``) gives per variant and setting
the PA-MPJPE of each method (real-motion: 12 limb joints, and the worst activity group;
synthetic: the 14 joints), mfpm's flips and head error, cold p50 latency, and the prior's
held-out log-likelihood. :func:`compare` is the same as a function (variants of any
``FitConfig`` change, used for the studies in the README).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from mfpm_ros.bench.plan import BenchPlan, make_clips


@dataclass
class Variant:
    """One fitter set-up: ``pose_prior`` 'open' (with ``gmm_path``: that mixture file) or
    'ranges', and FitConfig fields to change (``config``)."""
    name: str
    pose_prior: str = "open"
    gmm_path: str | None = None
    config: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)        # reported with the row (log-likelihood, ...)


def _candidate(spec: str) -> tuple[str, dict]:
    """'8:full:reg=0.01:wide=neck+head' -> (file stem, build_prior options)."""
    parts = spec.split(":")
    options = {"n_components": int(parts[0]),
               "covariance_type": parts[1] if len(parts) > 1 and "=" not in parts[1] else "full"}
    for part in parts[1:]:
        if "=" not in part:
            continue
        key, value = part.split("=", 1)
        if key == "frac":
            options["clip_fraction"] = float(value)
        elif key == "reg":
            options["reg_covar"] = float(value)
        elif key == "wide":
            options["wide_joints"] = tuple(value.split("+"))
        else:
            raise ValueError(f"candidate {spec!r}: unknown option {key!r} (frac, reg, wide)")
    stem = "prior_" + spec.replace(":", "_").replace("=", "").replace("+", "-")
    return stem, options


def _weights(spec: str, base: tuple[float, ...]) -> tuple[float, ...]:
    if spec.startswith("x"):
        return tuple(w * float(spec[1:]) for w in base)
    values = tuple(float(x) for x in spec.split("/"))
    if len(values) != len(base):
        raise ValueError(f"weights {spec!r}: {len(base)} values expected")
    return values


def compare(variants: Sequence[Variant], settings: Sequence[str], plan: BenchPlan,
            methods: Sequence[str] = ("mfpm",), seed: int = 0, corpus: str | None = None,
            log=print) -> dict:
    """Run ``methods`` of every variant on the same clips of ``settings``; returns
    ``{variant: {setting: {method: scores}}}`` (``mfpm_ros.bench.score.score``'s dicts)."""
    import torch

    from mfpm_ros.bench import metrics as M
    from mfpm_ros.bench.real_motion import LIMB12, SETTING as REAL, load_real_motion, \
        make_real_clips
    from mfpm_ros.bench.run import MethodRuns, run_methods
    from mfpm_ros.bench.score import score
    from mfpm_ros.bench.synth import ACTIONS
    from mfpm_ros.fitting import FitConfig, Fitter, Tracker
    from mfpm_ros.fitting.config import TrackerConfig
    from mfpm_ros.model.body_model import load_body_model

    torch.set_num_threads(1)
    real = load_real_motion(corpus) if REAL in settings else None
    model = load_body_model()
    presets = {"lifter_only": FitConfig.lifter_only, "smplify": FitConfig.smplify,
               "mfpm_no_head": FitConfig.mfpm_no_head, "mfpm": FitConfig,
               "mfpm_init_torso": lambda: FitConfig(init="torso"), "mfpm_tracking": FitConfig}
    fitters = {}
    for v in variants:
        for m in methods:
            cfg = presets[m]()
            fitters[v.name, m] = Fitter(model, cfg.replace(**v.config) if v.config else cfg,
                                        pose_prior=v.pose_prior, gmm_path=v.gmm_path)
    out = {v.name: {} for v in variants}
    started = time.perf_counter()
    for s in settings:
        columns = real.groups if s == REAL else list(ACTIONS)
        runs = {v.name: {m: MethodRuns() for m in methods} for v in variants}
        for column in columns:
            clips = (make_real_clips(real, column, plan, seed) if s == REAL
                     else make_clips(column, s, plan, seed))
            for c in range(len(clips)):
                for v in variants:
                    f = {m: fitters[v.name, m] for m in methods}
                    tracker = (lambda f=f: Tracker(f["mfpm_tracking"], TrackerConfig())) \
                        if "mfpm_tracking" in methods else None
                    r = run_methods(clips[c:c + 1], f, tracker, methods)
                    for m in methods:
                        for rec in r[m].records:
                            rec.clip = c
                        dst = runs[v.name][m]
                        dst.records += r[m].records
                        dst.cold_ms += r[m].cold_ms
                        dst.warm_ms += r[m].warm_ms
                        dst.tracking_ms += r[m].tracking_ms
                        dst.fallbacks += r[m].fallbacks
            log(f"prior_compare: {s} {column} done ({time.perf_counter() - started:.0f} s, "
                f"load {os.getloadavg()[0]:.1f})")
        joints = LIMB12 if s == REAL else M.EVAL14
        for v in variants:
            out[v.name][s] = {m: score(runs[v.name][m], columns, joints) for m in methods}
            out[v.name][s]["columns"] = columns
    return out


def table(results: dict, variants: Sequence[Variant], settings: Sequence[str],
          methods: Sequence[str]) -> str:
    """Markdown: one row per variant, per setting each method's PA-MPJPE and mfpm's flips
    and head error (real-motion: also its worst group)."""
    head = ["variant"]
    for s in settings:
        head += [f"{s} {m} mm" for m in methods] + [f"{s} flips %", f"{s} head deg"]
        if s == "real-motion":
            head.append("real-motion worst group")
    head += ["cold p50 ms", "held-out log-lik"]
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for v in variants:
        row = [v.name]
        cold = []
        for s in settings:
            d = results[v.name][s]
            first = d[methods[0]]
            row += [f"{d[m]['pa_mpjpe_mm']['mean']:.1f}" for m in methods]
            row += [f"{100 * first['flip_rate']:.1f}", f"{first['head_err_deg']:.1f}"]
            if s == "real-motion":
                pa = first["pa_mpjpe_mm"]
                worst = max(d["columns"], key=lambda c: pa[c] or 0)
                row.append(f"{worst} {pa[worst]:.1f}")
            if first["latency_ms"]["cold_p50"] is not None:
                cold.append(first["latency_ms"]["cold_p50"])
        row.append(f"{sum(cold) / len(cold):.0f}" if cold else "-")
        ll = v.info.get("test_loglik")
        row.append("-" if ll is None else f"{ll:.1f}")
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mfpm_ros.bench.prior_compare",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--corpus", default=None)
    p.add_argument("--clips", type=int, default=4,
                   help="clips (camera views) per action/group (default 4, as --quick)")
    p.add_argument("--per-clip", type=int, default=2,
                   help="evaluation frames per clip, 3 camera frames apart (default 2)")
    p.add_argument("--out", default="out/mocap/prior_compare")
    p.add_argument("--settings", default="real-motion,same-model,mismatch")
    p.add_argument("--candidates", default="8:full,16:full,8:diag,32:diag")
    p.add_argument("--weights", default="x1", help="weight sets, comma-separated (module doc)")
    p.add_argument("--methods", default="mfpm,mfpm_tracking")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-reference", action="store_true", help="skip the ranges prior's run")
    args = p.parse_args(argv)

    from mfpm_ros.fitting.config import FitConfig
    from mfpm_ros.mocap.dataset import load_corpus
    from mfpm_ros.mocap.prior_build import build_prior
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    corpus = load_corpus(args.corpus)
    base = FitConfig().for_prior("open").pose_prior_weights
    variants = [] if args.no_reference else [Variant("ranges", pose_prior="ranges")]
    for spec in [c for c in args.candidates.split(",") if c]:
        stem, options = _candidate(spec)
        path = out / f"{stem}.npz"
        arrays = build_prior(corpus, path, seed=args.seed, **options)
        info = {"test_loglik": float(arrays["test_loglik"]), "frames": int(arrays["frames"]),
                "train_clips": len(arrays["train_clips"])}
        for w in args.weights.split(","):
            weights = _weights(w, base)
            variants.append(Variant(f"{spec} {w}", gmm_path=str(path),
                                    config={"pose_prior_weights": weights,
                                            "open_prior_weights": weights}, info=info))
    settings = args.settings.split(",")
    methods = args.methods.split(",")
    results = compare(variants, settings, BenchPlan(args.clips, args.per_clip), methods, args.seed, args.corpus,
                      log=lambda m: print(m, file=sys.stderr, flush=True))
    text = table(results, variants, settings, methods)
    print(text)
    (out / "compare.md").write_text(text + f"\n\n(load average at the end: "
                                    f"{os.getloadavg()[0]:.1f})\n")
    (out / "compare.json").write_text(json.dumps(
        {"variants": [vars(v) for v in variants], "results": results}, indent=1,
        default=lambda o: o.item() if hasattr(o, "item") else str(o)) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
