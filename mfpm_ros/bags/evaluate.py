"""Scores a bag of fitted joints (/mfpm/joints) against a bag's ground truth
(/ground_truth/joints, as mfpm_make_bag writes it), with mfpm_ros.bench.metrics.

Used by the demo, the replay tests and mfpm_ros.testing. Frames are paired either by header
stamp (an offline replay keeps the input's stamps) or by order (the live node stamps headerless
input on receipt, so over DDS only the order survives; with drop_policy none every input frame
has exactly one output). People within a frame are paired by their projected image positions,
which, unlike 3D distance, do not suffer from a monocular fit's depth error.

Three figures per matched person: PA-MPJPE (after similarity alignment: the pose, blind to
scale and position), MPJPE without any alignment (camera frame: pose, scale and position), and
the relative pelvis depth error (z_fit - z_true) / z_true, which a wrong focal length or a
wrong body scale shows at once and Procrustes alignment hides.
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


def match_people(pred: np.ndarray, truth: np.ndarray, image_scale: float = 1.0
                 ) -> list[tuple[int, int]]:
    """Greedy one-to-one pairs (pred index, truth index), closest in the image first.
    `image_scale`: how much larger the fits appear than the truth in normalised image
    coordinates (1 when the fitter had the bag's camera; see `image_scale`)."""
    if not len(pred) or not len(truth):
        return []
    a, b = _image_coords(pred), _image_coords(truth) * image_scale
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


def image_scale(pairs) -> float:
    """How much larger fitted people appear than the true ones in normalised image coordinates
    (x/z, y/z): the ratio of their image sizes, median over the frame pairs with one person on
    each side. 1 when the fitter used the bag's camera; a fitter told f = 450 px for a 900 px
    camera places its people at twice the true x/z, and matching by image position must undo
    that or a wrong focal length would show as "nobody matched" instead of as a depth error."""
    ratios = []
    for out, truth in pairs:
        if len(out.joints) == 1 and len(truth.joints) == 1:
            a, b = _image_coords(out.joints)[0], _image_coords(truth.joints)[0]
            size_a = np.nanmean(np.linalg.norm(a - np.nanmean(a, axis=0), axis=-1))
            size_b = np.nanmean(np.linalg.norm(b - np.nanmean(b, axis=0), axis=-1))
            if np.isfinite(size_a) and np.isfinite(size_b) and size_b > 0:
                ratios.append(size_a / size_b)
    return float(np.median(ratios)) if ratios else 1.0


@dataclass
class Evaluation:
    frames: int = 0                 # frame pairs compared
    people_truth: int = 0           # ground-truth people in them
    people_matched: int = 0
    pa_mpjpe_mm: list = field(default_factory=list)        # per matched person
    mpjpe_mm: list = field(default_factory=list)           # per matched person, no alignment
    depth_error: list = field(default_factory=list)        # per matched person: pelvis (z_fit - z_true) / z_true
    image_scale: float = 1.0                               # see image_scale()

    @property
    def mean_pa_mpjpe_mm(self) -> float:
        return float(np.mean(self.pa_mpjpe_mm)) if self.pa_mpjpe_mm else float("nan")

    @property
    def mean_mpjpe_mm(self) -> float:
        return float(np.mean(self.mpjpe_mm)) if self.mpjpe_mm else float("nan")

    @property
    def mean_depth_error(self) -> float:
        """Mean of |z_fit - z_true| / z_true of the pelvis (0.05 = 5 %)."""
        return float(np.mean(np.abs(self.depth_error))) if self.depth_error else float("nan")

    @property
    def depth_bias(self) -> float:
        """Mean signed pelvis depth error: > 0 fits too far away, < 0 too near."""
        return float(np.mean(self.depth_error)) if self.depth_error else float("nan")

    @property
    def matched_fraction(self) -> float:
        return self.people_matched / self.people_truth if self.people_truth else 0.0

    def text(self) -> str:
        p95 = float(np.percentile(self.pa_mpjpe_mm, 95)) if self.pa_mpjpe_mm else float("nan")
        return (f"PA-MPJPE {self.mean_pa_mpjpe_mm:.1f} mm mean, {p95:.1f} mm p95; pelvis depth "
                f"error {100 * self.mean_depth_error:.1f} % mean ({100 * self.depth_bias:+.1f} % "
                f"bias), MPJPE without alignment {self.mean_mpjpe_mm:.0f} mm; over "
                f"{self.people_matched} of {self.people_truth} ground-truth people "
                f"({self.frames} frames)")


def pair_indices(outputs: list[JointFrame], truths: list[JointFrame], by: str) -> list[tuple[int, int]]:
    """[(output index, truth index)] by 'stamp' (equal header stamps), 'order' (i-th with i-th)
    or 'time' (equal time since the first frame, to within half a frame: for a live run that
    lost outputs, where a player sent the frames at their recorded timing and the node stamped
    them on receipt; assumes the first frame was not lost); 'auto': by stamp when every output
    stamp is a truth stamp, else by order when the counts agree, else by time."""
    if by == "auto":
        stamps = {t.stamp_ns for t in truths}
        by = ("stamp" if outputs and all(o.stamp_ns in stamps for o in outputs)
              else "order" if len(outputs) == len(truths) else "time")
    if by == "order":
        if len(outputs) != len(truths):
            raise ValueError(f"{len(outputs)} output frames but {len(truths)} ground-truth frames: "
                             f"cannot pair them by order")
        return [(i, i) for i in range(len(outputs))]
    if by == "stamp":
        index = {t.stamp_ns: k for k, t in enumerate(truths)}
        return [(i, index[o.stamp_ns]) for i, o in enumerate(outputs) if o.stamp_ns in index]
    if by != "time":
        raise ValueError(f"pair frames by 'stamp', 'order', 'time' or 'auto', not {by!r}")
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
    pairs = pair_frames(outputs, truths, by)
    result = Evaluation(image_scale=image_scale(pairs))
    for out, truth in pairs:
        result.frames += 1
        result.people_truth += len(truth.joints)
        for i, j in match_people(out.joints, truth.joints, result.image_scale):
            fitted, true = out.joints[i], truth.joints[j]
            result.people_matched += 1
            result.pa_mpjpe_mm.append(float(metrics.pa_mpjpe(fitted, true)))
            result.mpjpe_mm.append(float(metrics.mpjpe(fitted, true)))
            pelvis = metrics.MID_HIP
            result.depth_error.append(float((fitted[pelvis, 2] - true[pelvis, 2]) / true[pelvis, 2]))
    return result


def evaluate_bags(output_bag, truth_bag, *, by: str = "stamp", output_topic: str = "/mfpm/joints",
                  truth_topic: str = "/ground_truth/joints") -> Evaluation:
    return evaluate(read_joint_frames(output_bag, output_topic),
                    read_joint_frames(truth_bag, truth_topic), by=by)
