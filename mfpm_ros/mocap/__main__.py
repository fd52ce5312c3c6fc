"""``python -m mfpm_ros.mocap {retarget,prior}``: rebuild the retargeted CMU corpus and the open
pose prior from a folder of BVH files (``make pose-prior`` runs both)."""
from __future__ import annotations

import argparse
import sys
from typing import Sequence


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
    args = parser.parse_args(argv)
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
