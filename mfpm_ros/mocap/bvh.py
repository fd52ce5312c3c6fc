"""A small BVH reader with forward kinematics over all frames at once (numpy).

Why not a library: ``bvhio`` (the maintained BVH package on PyPI) builds a PyGLM transform
object per joint and evaluates poses frame by frame, aims at "integrity, not performance" in
its own words, brings two dependencies (PyGLM, spatial-transform) and reports parse problems
without the line. Retargeting a whole motion database needs every frame of every clip as one
array, and a user who points the tools at a damaged file needs the file and the line. The
format is small (a joint tree with offsets and channel lists, then one line of numbers per
frame), so it is read here in about 200 lines.

``read_bvh(path) -> BVHClip``: ``.bvh`` as text, ``.bvh.xz`` / ``.bvh.gz`` / ``.bvh.bz2``
decompressed in memory. Any problem raises :class:`BVHError` naming the file and the line.

Conventions (the usual BVH ones, as MotionBuilder and the CMU conversions write them):
``OFFSET`` is a joint's position in its parent's frame at rest; rotation channels are Euler
angles in degrees applied in the order listed (intrinsic: ``R = R_first @ R_second @ R_third``);
position channels are added to the offset. End Sites become points named
``<parent>_End`` (several End Sites under one joint: ``_End``, ``_End2``, ...).
"""
from __future__ import annotations

import bz2
import gzip
import lzma
import re
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from ..files import input_file_problem

__all__ = ["BVHError", "BVHSkeleton", "BVHClip", "read_bvh", "parse_bvh", "euler_matrices"]

_CHANNELS = {"xposition", "yposition", "zposition", "xrotation", "yrotation", "zrotation"}


class BVHError(ValueError):
    """A BVH file that cannot be read: the message names the file and the line."""


@dataclass(frozen=True)
class BVHSkeleton:
    """The joint tree of a BVH file, End Sites included, parents before children.

    names (J,), parents (J,) with -1 for the root, offsets (J,3) in file units,
    is_end (J,) bool, channels: per joint the channel names (empty for End Sites),
    channel_start (J,) index of a joint's first channel in a motion row.
    """
    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    is_end: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    channel_start: np.ndarray

    @property
    def num_channels(self) -> int:
        return int(sum(len(c) for c in self.channels))

    @cached_property
    def index(self) -> dict[str, int]:
        return {n: i for i, n in enumerate(self.names)}

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the real joints (End Sites left out)."""
        return tuple(n for n, e in zip(self.names, self.is_end) if not e)

    def signature(self) -> tuple:
        """Names, tree and channel layout: equal for two files of one rig."""
        return tuple((n, int(p), c) for n, p, c in zip(self.names, self.parents, self.channels))


@dataclass(frozen=True)
class BVHClip:
    """One BVH file: its skeleton, frame time (s) and motion (F, C) in file units/degrees."""
    path: str
    skeleton: BVHSkeleton
    frame_time: float
    motion: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def forward_kinematics(self, frames=None, scale: float = 1.0
                           ) -> tuple[np.ndarray, np.ndarray]:
        """World positions (F, J, 3) (file units times ``scale``) and world rotations
        (F, J, 3, 3) of every joint and End Site, for ``frames`` (an index array or slice;
        default all). An End Site takes its parent's rotation."""
        sk = self.skeleton
        motion = self.motion if frames is None else self.motion[frames]
        n = motion.shape[0]
        J = len(sk.names)
        pos = np.zeros((n, J, 3))
        rot = np.zeros((n, J, 3, 3))
        for j in range(J):
            local_t = np.broadcast_to(sk.offsets[j], (n, 3)).copy()
            local_r = None
            rot_axes, rot_cols = [], []
            for k, name in enumerate(sk.channels[j]):
                column = motion[:, sk.channel_start[j] + k]
                axis = "xyz".index(name[0].lower())
                if name.lower().endswith("position"):
                    local_t[:, axis] += column
                else:
                    rot_axes.append(axis)
                    rot_cols.append(column)
            if rot_axes:
                local_r = euler_matrices(np.stack(rot_cols, -1), rot_axes)
            p = sk.parents[j]
            if p < 0:
                pos[:, j] = local_t
                rot[:, j] = np.eye(3) if local_r is None else local_r
            else:
                pos[:, j] = pos[:, p] + np.einsum("fij,fj->fi", rot[:, p], local_t)
                rot[:, j] = rot[:, p] if local_r is None else rot[:, p] @ local_r
        return pos * scale, rot


def euler_matrices(degrees: np.ndarray, axes) -> np.ndarray:
    """(F, k) Euler angles in degrees about ``axes`` (k axis ids, 0=x 1=y 2=z, applied in
    that order, intrinsic) -> (F, 3, 3) rotation matrices ``R_axes[0] @ R_axes[1] @ ...``."""
    t = np.radians(degrees)
    c, s = np.cos(t), np.sin(t)
    out = None
    for k, axis in enumerate(axes):
        m = np.zeros((t.shape[0], 3, 3))
        i, j = [(1, 2), (2, 0), (0, 1)][axis]     # the plane the axis rotates
        m[:, axis, axis] = 1.0
        m[:, i, i] = c[:, k]
        m[:, j, j] = c[:, k]
        m[:, i, j] = -s[:, k]
        m[:, j, i] = s[:, k]
        out = m if out is None else out @ m
    return out


def _read_text(path: Path) -> str:
    problem = input_file_problem(path, "BVH file")
    if problem:
        raise BVHError(f"{path}: {problem}")
    opener = {".xz": lzma.open, ".gz": gzip.open, ".bz2": bz2.open}.get(path.suffix, open)
    try:
        with opener(path, "rb") as f:
            raw = f.read()
    except (OSError, EOFError, lzma.LZMAError) as e:
        raise BVHError(f"{path}: cannot decompress ({e}); truncated or not a "
                       f"{path.suffix} file?") from None
    try:
        return raw.decode("ascii")
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise BVHError(f"{path}: line {line}: not a text file (byte {raw[e.start]:#04x})") from None


def read_bvh(path) -> BVHClip:
    """Read a BVH file (optionally xz/gzip/bz2-compressed); see the module docstring."""
    path = Path(path)
    return parse_bvh(_read_text(path), str(path))


def parse_bvh(text: str, name: str = "<bvh>") -> BVHClip:
    """Parse BVH text; errors name ``name`` and the 1-based line."""
    lines = text.splitlines()

    def fail(line_no: int, message: str):
        raise BVHError(f"{name}: line {line_no}: {message}")

    # (token, line) stream of the header; braces may share a line with other tokens
    def tokens():
        for no, line in enumerate(lines, 1):
            for tok in line.replace("{", " { ").replace("}", " } ").split():
                yield tok, no
                if tok.upper() == "MOTION":
                    return

    stream = tokens()
    last_line = [0]

    def take(what: str) -> str:
        try:
            tok, no = next(stream)
        except StopIteration:
            fail(len(lines), f"file ends inside the header, expected {what} "
                             "(truncated file?)")
        last_line[0] = no
        return tok

    def number(what: str) -> float:
        tok = take(what)
        try:
            return float(tok)
        except ValueError:
            fail(last_line[0], f"expected {what}, found {tok!r}")

    if take("HIERARCHY").upper() != "HIERARCHY":
        fail(last_line[0], "a BVH file starts with HIERARCHY")
    names, parents, offsets, is_end, channels = [], [], [], [], []
    stack: list[int] = []
    end_count: dict[int, int] = {}
    n_channels = 0
    starts = []
    tok = take("ROOT")
    if tok.upper() != "ROOT":
        fail(last_line[0], f"expected ROOT, found {tok!r}")
    kind = "ROOT"
    while True:
        # a joint (or End Site) header has been read as `kind`; now its name and block
        parent = stack[-1] if stack else -1
        if kind == "End":
            if take("Site") != "Site":
                fail(last_line[0], "expected 'End Site'")
            end_count[parent] = end_count.get(parent, 0) + 1
            suffix = "_End" if end_count[parent] == 1 else f"_End{end_count[parent]}"
            joint_name = names[parent] + suffix
        else:
            joint_name = take("a joint name")
            if joint_name in ("{", "}"):
                fail(last_line[0], f"{kind} without a name")
        if joint_name in names:
            fail(last_line[0], f"joint name {joint_name!r} used twice")
        if take("'{'") != "{":
            fail(last_line[0], f"expected '{{' after {kind} {joint_name}")
        index = len(names)
        names.append(joint_name)
        parents.append(parent)
        is_end.append(kind == "End")
        channels.append(())
        starts.append(n_channels)
        if take("OFFSET").upper() != "OFFSET":
            fail(last_line[0], f"expected OFFSET in {joint_name}")
        offsets.append([number("an OFFSET value") for _ in range(3)])
        if kind != "End":
            if take("CHANNELS").upper() != "CHANNELS":
                fail(last_line[0], f"expected CHANNELS in {joint_name}")
            count_tok = take("a channel count")
            if not count_tok.isdigit():
                fail(last_line[0], f"expected a channel count, found {count_tok!r}")
            chans = tuple(take("a channel name") for _ in range(int(count_tok)))
            bad = [c for c in chans if c.lower() not in _CHANNELS]
            if bad:
                fail(last_line[0], f"unknown channel {bad[0]!r} in {joint_name}")
            channels[index] = chans
            n_channels += len(chans)
        stack.append(index)
        # children, or the closing brace(s)
        while True:
            tok = take("JOINT, End Site or '}'")
            if tok == "}":
                stack.pop()
                if not stack:
                    break
                continue
            if tok.upper() == "JOINT" and not is_end[stack[-1]]:
                kind = "JOINT"
                break
            if tok == "End" and not is_end[stack[-1]]:
                kind = "End"
                break
            fail(last_line[0], f"unexpected {tok!r} in {names[stack[-1]]}")
        if not stack:
            break
    tok = take("MOTION")
    if tok.upper() != "MOTION":
        fail(last_line[0], f"expected MOTION after the hierarchy, found {tok!r}")
    motion_line = last_line[0]       # 1-based line of MOTION

    # MOTION: "Frames: N", "Frame Time: t", then N rows of n_channels numbers
    body = [(no, ln) for no, ln in enumerate(lines[motion_line:], motion_line + 1) if ln.strip()]
    if len(body) < 2:
        fail(len(lines), "file ends before 'Frames:' and 'Frame Time:' (truncated file?)")
    (frames_no, frames_ln), (time_no, time_ln) = body[0], body[1]
    m = re.fullmatch(r"\s*Frames:\s*(\d+)\s*", frames_ln)
    if not m:
        fail(frames_no, f"expected 'Frames: <count>', found {frames_ln.strip()[:40]!r}")
    n_frames = int(m.group(1))
    m = re.fullmatch(r"\s*Frame\s+Time:\s*([0-9.eE+-]+)\s*", time_ln)
    if not m:
        fail(time_no, f"expected 'Frame Time: <seconds>', found {time_ln.strip()[:40]!r}")
    try:
        frame_time = float(m.group(1))
    except ValueError:
        fail(time_no, f"bad frame time {m.group(1)!r}")
    if not frame_time > 0:
        fail(time_no, "Frame Time must be positive")
    rows = body[2:n_frames + 2]
    split = [ln.split() for _, ln in rows]
    for (no, _), values in zip(rows, split):
        if len(values) != n_channels:
            fail(no, f"expected {n_channels} values, found {len(values)}"
                 + (" (truncated file?)" if no == len(lines) else ""))
    if len(rows) < n_frames:
        fail(rows[-1][0] if rows else time_no,
             f"motion ends after {len(rows)} of {n_frames} frames (truncated file?)")
    if len(body) > n_frames + 2:
        fail(body[n_frames + 2][0], f"more motion lines than 'Frames: {n_frames}'")
    try:
        motion = np.array(split, dtype=np.float64).reshape(n_frames, n_channels)
    except ValueError:
        for (no, _), values in zip(rows, split):
            for v in values:
                try:
                    float(v)
                except ValueError:
                    fail(no, f"not a number: {v[:20]!r}")
        raise
    bad = ~np.isfinite(motion).all(axis=1)
    if bad.any():
        fail(rows[int(np.argmax(bad))][0], "non-finite value (nan or inf)")
    skeleton = BVHSkeleton(tuple(names), np.asarray(parents), np.asarray(offsets, dtype=np.float64),
                           np.asarray(is_end), tuple(channels), np.asarray(starts))
    return BVHClip(name, skeleton, frame_time, motion)
