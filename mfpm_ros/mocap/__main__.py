"""``python -m mfpm_ros.mocap {retarget,prior}``: rebuild the retargeted CMU corpus and the open
pose prior from a folder of BVH files (``make pose-prior`` runs both)."""
from __future__ import annotations

import argparse
import sys
from typing import Sequence

# The shipped prior's form, chosen by the real-motion benchmark (python -m
# mfpm_ros.bench.prior_compare): see README "Real motion and the open pose prior"
DEFAULT_COMPONENTS = 8
DEFAULT_COVARIANCE = "full"
# The toe joints are left out of the mixture (a wide 0.5 rad Gaussian each, like the hands): the
# Daz-friendly release has no toe segment, so in 57 of the 155 clips the retargeting holds the
# feet at rest and the mixture would learn a needle there that fights the foot keypoints
# [measured, 0.3 x SMPLify's weights, no variance floor, toes out vs in: real-motion 81.0 vs
# 80.5 mm, flips 0.0 vs 1.8 %, same-model 74.7 vs 75.5 mm, mismatch 80.4 vs 83.7 mm].
DEFAULT_WIDE_JOINTS = ("foot",)


def _default_cache(output):
    from pathlib import Path

    from .dataset import default_corpus_path
    return (Path(output) if output else default_corpus_path()).parent / "clips"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mfpm_ros.mocap", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    rt = sub.add_parser("retarget", help="retarget every clip onto the body model")
    rt.add_argument("--bvh-dir", default=None,
                    help="folder of SS_TT.bvh[.xz] clips (default: $CMU_BVH_DIR, else "
                         "../shared/mocap/cmu next to the repository)")
    rt.add_argument("--bvh-scale", type=float, default=None,
                    help="metres per BVH unit (default: from the rig's mapping table)")
    rt.add_argument("--rate", type=float, default=None, help="frames per second kept (default 30)")
    rt.add_argument("--clips", default=None, help="comma-separated subset, e.g. 02_01,13_11")
    rt.add_argument("--jobs", type=int, default=1, help="clips retargeted at once (processes)")
    rt.add_argument("-o", "--output", default=None,
                    help="output .npz (default out/mocap/cmu_retargeted.npz)")
    rt.add_argument("--cache", default=None,
                    help="folder keeping each clip's result, reused by a later run with the "
                         "same files and settings (default: <output folder>/clips)")
    pr = sub.add_parser("prior", help="fit the open pose prior to the retargeted train clips")
    pr.add_argument("--corpus", default=None,
                    help="retargeted corpus (default out/mocap/cmu_retargeted.npz)")
    pr.add_argument("-o", "--output", default=None,
                    help="prior file (default mfpm_ros/data/open_pose_prior.npz)")
    pr.add_argument("--components", type=int, default=DEFAULT_COMPONENTS,
                    help=f"mixture components (default {DEFAULT_COMPONENTS})")
    pr.add_argument("--covariance", choices=("full", "diag"), default=DEFAULT_COVARIANCE)
    pr.add_argument("--fraction", type=float, default=1.0,
                    help="use every round(1/fraction)-th train clip (data-amount studies)")
    pr.add_argument("--reg-covar", type=float, default=None,
                    help="variance floor added to every direction, rad^2 (default: fit_prior's, 0.01)")
    pr.add_argument("--wide-joints", default=",".join(DEFAULT_WIDE_JOINTS),
                    help="SMPL joints left out of the mixture, comma-separated ('foot' = both "
                         f"feet; default {','.join(DEFAULT_WIDE_JOINTS)}; '' for none)")
    args = parser.parse_args(argv)
    if args.command == "prior":
        from mfpm_ros.fitting.priors import OPEN_POSE_PRIOR
        from .dataset import load_corpus
        from .prior_build import build_prior
        try:
            corpus = load_corpus(args.corpus)
        except FileNotFoundError as e:
            print(f"mfpm_ros.mocap: {e}", file=sys.stderr)
            return 1
        out = args.output or OPEN_POSE_PRIOR
        arrays = build_prior(corpus, out, n_components=args.components,
                             covariance_type=args.covariance, clip_fraction=args.fraction,
                             wide_joints=tuple(j for j in args.wide_joints.split(",") if j),
                             **({} if args.reg_covar is None else {"reg_covar": args.reg_covar}))
        print(f"{out}: {len(arrays['weights'])} components ({args.covariance}), "
              f"{int(arrays['frames'])} train frames of {len(arrays['train_clips'])} clips "
              f"(mirrored x2); mean log-likelihood train {float(arrays['train_loglik']):.1f}, "
              f"held-out test {float(arrays['test_loglik']):.1f}")
        return 0
    if args.command == "retarget":
        from .bvh import BVHError
        from .dataset import retarget_corpus
        from .retarget import RetargetConfig
        config = RetargetConfig() if args.rate is None else RetargetConfig(rate_hz=args.rate)
        try:
            summary = retarget_corpus(args.bvh_dir, args.output, config=config,
                                      scale=args.bvh_scale,
                                      clips=args.clips.split(",") if args.clips else None,
                                      jobs=max(1, args.jobs),
                                      cache_dir=args.cache or _default_cache(args.output),
                                      log=lambda m: print(m, flush=True))
        except (FileNotFoundError, BVHError, RuntimeError) as e:
            print(f"mfpm_ros.mocap: {e}", file=sys.stderr)
            return 1
        print(f"{summary['kept']} of {summary['read']} clips kept, {summary['frames']} frames, "
              f"{summary['seconds']} s ({summary['cpu_seconds']} s CPU) -> {summary['path']}")
        for d in summary["dropped"]:
            print(f"  dropped {d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
