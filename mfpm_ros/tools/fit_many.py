"""``mfpm_fit IN...``: many OpenPose frames in one process (the model loaded once).

Inputs become sequences: each directory one (its ``*.json`` files in name order, numbers
compared by value, so ``frame_9`` comes before ``frame_10``), the files named on the command
line one more, in their order. Without ``--track`` every frame is fitted on its own, exactly
as a one-file run fits it (same camera rule, same fitter); with ``--track`` a sequence goes
through ``Tracker`` at ``--fps``: warm starts from the previous frame, a ``track_id`` per
person, and one image size per sequence when it is inferred (from all its frames' keypoints).
The argument parser is fit.py's: one place for both uses.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from pathlib import Path

from mfpm_ros.tools.fit import (PROG, InputError, _camera, _fitter, _log, _person_json,
                                infer_image_size, read_openpose)


def natural_key(path: Path) -> list:
    """Name order with runs of digits compared as numbers."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


def sequences(inputs: list[str]) -> list[list[Path]]:
    """Inputs grouped into sequences (see the module docstring). Raises InputError for a
    directory without JSON files."""
    loose: list[Path] = []
    groups: list[list[Path]] = []
    for item in inputs:
        path = Path(item)
        if path.is_dir():
            files = sorted((f for f in path.iterdir() if f.suffix == ".json" and f.is_file()),
                           key=natural_key)
            if not files:
                raise InputError(f"{path}: directory holds no .json file")
            groups.append(files)
        else:
            loose.append(path)
    return ([loose] if loose else []) + groups


def _output_names(groups: list[list[Path]], out_dir: Path) -> dict[Path, Path]:
    """input -> output file under out_dir (the input's own name). Raises InputError when two
    inputs share a name."""
    names: dict[str, Path] = {}
    for path in (p for group in groups for p in group):
        if path.name in names and names[path.name] != path:
            raise InputError(f"{names[path.name]} and {path} would both be written to "
                             f"{out_dir / path.name}; fit them in separate runs")
        names[path.name] = path
    return {path: out_dir / name for name, path in names.items()}


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.partial")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _progress(total: int):
    if not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="frame", file=sys.stderr, dynamic_ncols=True, leave=False)


def _sequence_camera(args, frames: list, log):
    """--track: one camera for the sequence (an inferred size covers all its frames)."""
    import numpy as np

    usable = [kp for kp in frames if kp is not None and len(kp)]
    if args.width is not None or not usable:
        return _camera(args, usable[0] if usable else np.zeros((0, 25, 3)), Path("sequence"), log)
    stacked = np.concatenate([kp.reshape(-1, 3) for kp in usable])[None]
    size = infer_image_size(stacked)
    args_with_size = argparse.Namespace(**{**vars(args), "width": size[0] if size else None,
                                           "height": size[1] if size else None})
    if size:
        log(f"no --width/--height; assuming a {size[0]:.0f}x{size[1]:.0f} px image from the "
            "keypoints' extent over the sequence (people centred)")
    return _camera(args_with_size, stacked[0], Path("sequence"), log)


def run_many(args) -> int:
    """Exit status: 0, 2 when any input could not be read (after all the others), 1 for an
    unusable model."""
    from mfpm_ros.model.body_model import ModelFileError

    if args.fps is not None and not args.fps > 0:
        raise InputError(f"--fps must be positive (got {args.fps})")
    groups = sequences(args.inputs)
    out_dir = Path(args.output) if args.output else None
    if out_dir is not None:
        if out_dir.exists() and not out_dir.is_dir():
            raise InputError(f"-o {out_dir} is not a directory")
        outputs = _output_names(groups, out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
    try:
        fitter = _fitter(args)
    except ModelFileError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
    said: set[str] = set()

    def log_once(message: str) -> None:     # the camera assumptions, once, not per frame
        key = re.sub(r"^\S+: ", "", message)
        if key not in said:
            said.add(key)
            _log(message)

    total = sum(len(g) for g in groups)
    _log(f"{total} frames in {len(groups)} sequence(s), model {fitter.model.name}"
         + (f", tracked at {args.fps:g} fps" if args.track else ""))
    bar = _progress(total)
    errors = people = fitted = 0
    started = time.perf_counter()
    for group in groups:
        frames: list = []
        for path in group:
            try:
                frames.append(read_openpose(path, args.layout))
            except InputError as exc:
                frames.append(exc)
        tracker = camera = None
        if args.track:
            from mfpm_ros.fitting import Tracker

            tracker = Tracker(fitter)
            camera = _sequence_camera(args, [None if isinstance(f, InputError) else f[0]
                                             for f in frames], log_once)
        for index, (path, frame) in enumerate(zip(group, frames)):
            if isinstance(frame, InputError):
                errors += 1
                _log(f"error: {frame}")
                if out_dir is None:
                    _emit({"file": str(path), "error": str(frame)})
            else:
                keypoints, layout = frame
                if tracker is not None:
                    stamp_ns = round(index * 1e9 / args.fps)
                    results = tracker.step(stamp_ns, keypoints, layout, camera)
                else:
                    cam = _camera(args, keypoints, path, log_once)
                    results = fitter.fit(keypoints, layout, cam) if len(keypoints) else []
                people += len(results)
                fitted += sum(1 for r in results if r.fitted)
                body = {"people": [_person_json(r, tracked=tracker is not None)
                                   for r in results]}
                if out_dir is None:
                    _emit({"file": str(path), **body})
                else:
                    _write_atomic(outputs[path], json.dumps(body, allow_nan=False) + "\n")
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - started
    _log(f"{total} frames ({errors} unreadable), {people} people, {fitted} fitted in "
         f"{wall:.1f} s ({total / wall if wall > 0 else 0.0:.1f} frames/s)"
         + (f" -> {out_dir}" if out_dir is not None else ""))
    return 2 if errors else 0


def _emit(obj: dict) -> None:
    sys.stdout.write(json.dumps(obj, allow_nan=False) + "\n")
    sys.stdout.flush()
