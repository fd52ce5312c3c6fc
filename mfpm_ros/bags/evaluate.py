"""Scores a bag of fitted joints (/mfpm/joints) against a bag's ground truth
(/ground_truth/joints, as mfpm_make_bag writes it), with mfpm_ros.bench.metrics.

Used by the demo and the replay tests. Frames are paired either by header stamp (an offline
replay keeps the input's stamps) or by order (the live node stamps headerless input on
receipt, so over DDS only the order survives; with drop_policy none every input frame has
exactly one output). People within a frame are paired by their projected image positions,
which, unlike 3D distance, do not suffer from a monocular fit's depth error.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mfpm_ros.bench import metrics
from mfpm_ros.bags.mcap_io import open_bag

JOINTS = 25
# People whose projected 14 evaluation joints are on average further apart than this (in
# normalised image units, x/z and y/z: 0.1 is ~90 px at a 900 px focal length) are not the same
# person.
MATCH_LIMIT = 0.1


@dataclass
class JointFrame:
    stamp_ns: int            # header stamp
    log_time_ns: int         # when it was logged / received
    joints: np.ndarray       # (P,25,3) metres, camera optical frame


def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def read_joint_frames(path, topic: str) -> list[JointFrame]:
    """Every PoseArray of `topic` as (P,25,3) joints, in log-time order."""
    frames = []
    for m in open_bag(path).messages([topic]):
        xyz = np.array([[p.position.x, p.position.y, p.position.z] for p in m.msg.poses],
                       dtype=np.float64).reshape(-1, JOINTS, 3)
        frames.append(JointFrame(_stamp_ns(m.msg.header), m.log_time_ns, xyz))
    return frames


def _image_coords(joints: np.ndarray) -> np.ndarray:
    """(P,25,3) -> (P,14,2) x/z, y/z of the evaluation joints."""
    sel = joints[:, list(metrics.EVAL14)]
    z = np.where(np.abs(sel[..., 2]) > 1e-6, sel[..., 2], np.nan)
    return sel[..., :2] / z[..., None]


def match_people(pred: np.ndarray, truth: np.ndarray) -> list[tuple[int, int]]:
    """Greedy one-to-one pairs (pred index, truth index), closest in the image first."""
    if not len(pred) or not len(truth):
        return []
    a, b = _image_coords(pred), _image_coords(truth)
    cost = np.nanmean(np.linalg.norm(a[:, None] - b[None], axis=-1), axis=-1)   # (P,G)
    pairs, used_p, used_g = [], set(), set()
    for flat in np.argsort(cost, axis=None):
        i, j = np.unravel_index(flat, cost.shape)
        if i in used_p or j in used_g or not cost[i, j] <= MATCH_LIMIT:
            continue
        pairs.append((int(i), int(j)))
        used_p.add(i)
        used_g.add(j)
    return pairs


@dataclass
class Evaluation:
    frames: int = 0                 # frame pairs compared
    people_truth: int = 0           # ground-truth people in them
    people_matched: int = 0
    pa_mpjpe_mm: list = field(default_factory=list)   # per matched person

    @property
    def mean_pa_mpjpe_mm(self) -> float:
        return float(np.mean(self.pa_mpjpe_mm)) if self.pa_mpjpe_mm else float("nan")

    @property
    def matched_fraction(self) -> float:
        return self.people_matched / self.people_truth if self.people_truth else 0.0

    def text(self) -> str:
        p95 = float(np.percentile(self.pa_mpjpe_mm, 95)) if self.pa_mpjpe_mm else float("nan")
        return (f"PA-MPJPE {self.mean_pa_mpjpe_mm:.1f} mm mean, {p95:.1f} mm p95 over "
                f"{self.people_matched} of {self.people_truth} ground-truth people "
                f"({self.frames} frames)")


def pair_indices(outputs: list[JointFrame], truths: list[JointFrame], by: str) -> list[tuple[int, int]]:
    """[(output index, truth index)] by 'stamp' (equal header stamps), 'order' (i-th with i-th)
    or 'time' (equal time since the first frame, to within half a frame: for a live run that
    lost outputs, where a player sent the frames at their recorded timing and the node stamped
    them on receipt; assumes the first frame was not lost)."""
    if by == "order":
        if len(outputs) != len(truths):
            raise ValueError(f"{len(outputs)} output frames but {len(truths)} ground-truth frames: "
                             f"cannot pair them by order")
        return [(i, i) for i in range(len(outputs))]
    if by == "stamp":
        index = {t.stamp_ns: k for k, t in enumerate(truths)}
        return [(i, index[o.stamp_ns]) for i, o in enumerate(outputs) if o.stamp_ns in index]
    if by != "time":
        raise ValueError(f"pair frames by 'stamp', 'order' or 'time', not {by!r}")
    if not outputs or not truths:
        return []
    truth_t = np.array([t.stamp_ns - truths[0].stamp_ns for t in truths], dtype=np.float64)
    half = 0.5 * float(np.median(np.diff(truth_t))) if len(truths) > 1 else np.inf
    pairs = []
    for i, out in enumerate(outputs):
        since = out.stamp_ns - outputs[0].stamp_ns
        k = int(np.argmin(np.abs(truth_t - since)))
        if abs(truth_t[k] - since) <= half:
            pairs.append((i, k))
    return pairs


def pair_frames(outputs: list[JointFrame], truths: list[JointFrame], by: str):
    """[(output, truth)] paired as `pair_indices` says."""
    return [(outputs[i], truths[k]) for i, k in pair_indices(outputs, truths, by)]


def evaluate(outputs: list[JointFrame], truths: list[JointFrame], *, by: str = "stamp") -> Evaluation:
    result = Evaluation()
    for out, truth in pair_frames(outputs, truths, by):
        result.frames += 1
        result.people_truth += len(truth.joints)
        for i, j in match_people(out.joints, truth.joints):
            result.people_matched += 1
            result.pa_mpjpe_mm.append(float(metrics.pa_mpjpe(out.joints[i], truth.joints[j])))
    return result


def evaluate_bags(output_bag, truth_bag, *, by: str = "stamp", output_topic: str = "/mfpm/joints",
                  truth_topic: str = "/ground_truth/joints") -> Evaluation:
    return evaluate(read_joint_frames(output_bag, output_topic),
                    read_joint_frames(truth_bag, truth_topic), by=by)
