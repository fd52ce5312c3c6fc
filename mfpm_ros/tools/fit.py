"""``mfpm_fit FRAME.json``: fit the body model to every person of one OpenPose JSON frame.

``mfpm_fit IN... [-o DIR] [--track]``: many files and directories (every ``*.json`` directly
inside, in name order, numbers by value) in one process, the model loaded once: one JSON
object per input, as JSON Lines on standard output (``{"file": PATH, "people": [...]}``) or
with ``-o DIR`` one file per input under its own name holding what a one-file run prints.
``--track`` fits each directory (and the files named on the command line, in their order) as
a video sequence at ``--fps`` through the tracker the node uses: warm starts from the previous
frame and a ``track_id`` per person. A file that cannot be read gives ``{"file": PATH,
"error": ...}`` (no file under ``-o``), the others go on, and the exit status is 2 at the end.

Reads OpenPose's per-frame output (``{"people": [{"pose_keypoints_2d": [x, y, c, ...]}]}``),
fits all people in one batch and prints ONE JSON object on standard output::

    {"people": [{"fitted": true, "reason": "", "betas": [10], "global_orient": [3],
                 "body_pose": [69], "transl": [3], "joints3d": [[x, y, z] x 25],
                 "energy": {term: value}, "timing_ms": {stage: ms},
                 "iterations": {stage: n}}, ...]}

``joints3d`` are BODY_25 keypoints in metres in the camera optical frame (x right, y down,
z forward); ``global_orient``/``transl`` are in that frame too (see mfpm_ros/fitting/camera.py).
Logs go to standard error. A malformed file, a keypoint list whose length fits no layout, or an
unusable model/GMM file gives one error line naming the file and exit status 2 (input) or 1
(model), never a traceback.

Without ``--width/--height`` the image size is inferred from the keypoints (people assumed
centred: width = min x + max x, height = min y + max y, at least the extent) and said so.
Without ``--fx`` the focal length is the image diagonal (Camera.from_image).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

PROG = "mfpm_fit"


class InputError(Exception):
    """Bad input file or arguments: one line, exit 2."""


def _log(message: str) -> None:
    print(f"{PROG}: {message}", file=sys.stderr)


def read_openpose(path: Path, layout: str | None) -> tuple[np.ndarray, str]:
    """OpenPose JSON -> (keypoints (P,K,3) float64, layout). Raises InputError naming the file."""
    from mfpm_ros.files import input_file_problem
    from mfpm_ros.model.keypoints import LAYOUTS, layout_for_count

    problem = input_file_problem(path, "JSON file")
    if problem:
        raise InputError(f"{path}: {problem}")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not valid JSON (not UTF-8 text)") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno} column "
                         f"{exc.colno})") from None
    except RecursionError:
        raise InputError(f"{path}: not valid JSON (nested too deeply)") from None
    if not isinstance(data, dict) or not isinstance(data.get("people"), list):
        raise InputError(f"{path}: not an OpenPose frame (expected an object with a 'people' "
                         "list)")
    flat = []
    for i, person in enumerate(data["people"]):
        values = person.get("pose_keypoints_2d") if isinstance(person, dict) else None
        if not isinstance(values, list):
            raise InputError(f"{path}: people[{i}] has no 'pose_keypoints_2d' list")
        row = []
        for v in values:
            if v is None:
                row.append(math.nan)
            elif isinstance(v, (int, float)) and not isinstance(v, bool):
                row.append(float(v))
            else:
                raise InputError(f"{path}: people[{i}].pose_keypoints_2d holds a non-number "
                                 f"({json.dumps(v)[:40]})")
        flat.append(row)
    sizes = {len(r) for r in flat if r}
    known = ", ".join(f"{name} = {3 * len(names)}" for name, names in LAYOUTS.items())
    if layout is not None:
        want = 3 * len(LAYOUTS[layout])
        bad = [i for i, r in enumerate(flat) if r and len(r) != want]
        if bad:
            raise InputError(f"{path}: people[{bad[0]}].pose_keypoints_2d has {len(flat[bad[0]])} "
                             f"values; layout {layout} needs {want}")
    elif sizes:
        if len(sizes) > 1:
            raise InputError(f"{path}: people have keypoint lists of different lengths "
                             f"({sorted(sizes)})")
        size = sizes.pop()
        layout = layout_for_count(size // 3) if size % 3 == 0 else None
        if layout is None:
            raise InputError(f"{path}: pose_keypoints_2d has {size} values, which fits no "
                             f"keypoint layout ({known})")
    else:
        layout = layout or "body25"
    k = len(LAYOUTS[layout])
    keypoints = np.zeros((len(flat), k, 3))
    for i, row in enumerate(flat):
        if row:
            keypoints[i] = np.asarray(row, dtype=np.float64).reshape(k, 3)
    return keypoints, layout


def infer_image_size(keypoints: np.ndarray) -> tuple[float, float] | None:
    """Image size from the keypoints' extent, people assumed centred; None if nothing usable."""
    pts = keypoints.reshape(-1, 3)
    ok = np.isfinite(pts).all(1) & (pts[:, 2] > 0) & (pts[:, 0] >= 0) & (pts[:, 1] >= 0)
    if not ok.any():
        return None
    lo, hi = pts[ok, :2].min(0), pts[ok, :2].max(0)
    size = np.maximum(lo + hi, hi * 1.02 + 1.0)
    return float(math.ceil(size[0])), float(math.ceil(size[1]))


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Fit the MFPM body model to the people "
                                "of OpenPose JSON frames; prints one JSON object per frame.")
    p.add_argument("inputs", nargs="+", metavar="IN",
                   help="OpenPose per-frame JSON file(s), or directories of them (OpenPose's "
                        "--write_json output)")
    p.add_argument("-o", "--output", default=None, metavar="DIR",
                   help="write one JSON file per input into DIR (same file name) instead of "
                        "JSON Lines on standard output")
    p.add_argument("--track", action="store_true",
                   help="fit each directory as a video sequence through the tracker (warm "
                        "starts, a track_id per person)")
    p.add_argument("--fps", type=float, default=30.0,
                   help="frame rate of a --track sequence (default 30)")
    p.add_argument("--layout", choices=("body25", "coco17", "coco18"), default=None,
                   help="keypoint layout (default: from the keypoint count)")
    p.add_argument("--width", type=float, help="image width, px")
    p.add_argument("--height", type=float, help="image height, px")
    p.add_argument("--fx", type=float, help="focal length x, px (default: image diagonal)")
    p.add_argument("--fy", type=float, help="focal length y, px (default: fx)")
    p.add_argument("--cx", type=float, help="principal point x, px (default: image centre)")
    p.add_argument("--cy", type=float, help="principal point y, px (default: image centre)")
    p.add_argument("--model", default=None, help="body model file (default: the open model)")
    p.add_argument("--pose-prior", choices=("open", "ranges"), default="open",
                   help="open = the shipped prior learned from CMU motion capture (default), "
                        "ranges = anatomical range limits and a pull to a neutral pose")
    p.add_argument("--gmm", default=None,
                   help="SMPLify's gmm_08.pkl as the pose prior (replaces --pose-prior)")
    p.add_argument("--no-head", action="store_true", help="skip the head stage (E_H)")
    p.add_argument("--no-orientation", action="store_true",
                   help="skip the orientation (flip) stage (E_o)")
    p.add_argument("--init", choices=("lifter", "torso"), default="lifter",
                   help="where the fit starts: the learned initial pose (default) or a neutral "
                        "pose placed by the torso")
    return p


def _camera(args, keypoints: np.ndarray, path: Path, log=_log):
    from mfpm_ros.geometry import Camera

    for name in ("width", "height", "fx", "fy", "cx", "cy"):
        value = getattr(args, name)
        if value is not None and (not math.isfinite(value) or
                                  (name in ("width", "height", "fx", "fy") and value <= 0)):
            raise InputError(f"--{name} must be a finite positive number (got {value})")
    if (args.width is None) != (args.height is None):
        raise InputError("give both --width and --height, or neither")
    if args.width is None:
        size = infer_image_size(keypoints)
        if size is None:
            size = (1.0, 1.0)
        else:
            log(f"{path}: no --width/--height; assuming a {size[0]:.0f}x{size[1]:.0f} px image "
                "from the keypoints' extent (people centred)")
        width, height = size
    else:
        width, height = args.width, args.height
    camera = Camera.from_image(width, height, args.fx)
    if args.fx is None and args.fy is None:
        log(f"no --fx; assuming a focal length of {camera.fx:.0f} px (the image diagonal)")
    given = {name: getattr(args, name) for name in ("fy", "cx", "cy") if getattr(args, name) is not None}
    return dataclasses.replace(camera, **given)


def _person_json(result, tracked: bool = False) -> dict:
    """One person's JSON object; tracked: with the tracker's ``track_id`` (None if not fitted)."""
    def arr(a):
        return np.asarray(a, dtype=np.float64).round(7).tolist()

    track = {"track_id": result.track_id} if tracked else {}
    return {**track,
        "fitted": bool(result.fitted), "reason": result.reason,
        "betas": arr(result.betas), "global_orient": arr(result.global_orient),
        "body_pose": arr(result.body_pose), "transl": arr(result.transl),
        "joints3d": arr(result.joints3d),
        "energy": {k: float(v) for k, v in result.energy.items() if math.isfinite(v)},
        "timing_ms": {k: round(float(v), 3) for k, v in result.timing_ms.items()},
        "iterations": {k: int(v) for k, v in result.iterations.items()},
    }


def _fitter(args):
    """The Fitter the options ask for; ModelFileError names a bad model or GMM file."""
    from mfpm_ros.model.body_model import load_body_model
    from mfpm_ros.fitting import FitConfig, Fitter

    model = load_body_model(args.model)
    return Fitter(model, FitConfig(use_head_term=not args.no_head,
                                   use_orientation_term=not args.no_orientation,
                                   init=args.init),
                  gmm_path=args.gmm, pose_prior=args.pose_prior)


def run(argv=None) -> int:
    args = _parser().parse_args(argv)
    if len(args.inputs) > 1 or Path(args.inputs[0]).is_dir() or args.output or args.track:
        from mfpm_ros.tools.fit_many import run_many

        return run_many(args)
    path = Path(args.inputs[0])
    keypoints, layout = read_openpose(path, args.layout)
    camera = _camera(args, keypoints, path)
    from mfpm_ros.model.body_model import ModelFileError

    try:
        fitter = _fitter(args)
    except ModelFileError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
    model = fitter.model
    _log(f"{path}: {len(keypoints)} people, layout {layout}, image {camera.width:.0f}x"
         f"{camera.height:.0f} px, focal {camera.fx:.0f} px, model {model.name}")
    results = fitter.fit(keypoints, layout, camera) if len(keypoints) else []
    for i, r in enumerate(results):
        status = "fitted" if r.fitted else f"not fitted: {r.reason}"
        _log(f"person {i}: {status} ({r.timing_ms.get('total', 0.0):.0f} ms)")
    out = {"people": [_person_json(r) for r in results]}
    sys.stdout.write(json.dumps(out, allow_nan=False) + "\n")
    sys.stdout.flush()
    return 0


def main(argv=None) -> int:
    """Console entry point: never a traceback for bad input or model files."""
    try:
        code = run(argv)
    except InputError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        code = 2
    except KeyboardInterrupt:
        code = 130
    except SystemExit as exc:          # argparse: usage errors (exit 2) and --help (0)
        code = exc.code if isinstance(exc.code, int) else 2
    except Exception as exc:  # noqa: BLE001 - one line, not a traceback, for anything else
        frame = (argv or sys.argv[1:])[:1]
        where = f"{frame[0]}: " if frame else ""
        print(f"{PROG}: error: {where}internal error ({type(exc).__name__}: {exc})",
              file=sys.stderr)
        code = 3
    return code


if __name__ == "__main__":
    sys.exit(main())
