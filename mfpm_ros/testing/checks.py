"""Assertions on what came out of the node: frames in vs out, stamps, accuracy against a bag's
ground truth, latency. Each raises AssertionError with a message that says what was expected,
what came out, and what usually causes the difference."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from mfpm_ros.testing.bags import Played, Recording
from mfpm_ros.testing.node import NodeHandle

# Bounds a broken run only: a node that fits the bag at a fraction of real time still finishes.
DONE_TIMEOUT_S = 600.0
GROUND_TRUTH_TOPIC = "/ground_truth/joints"


def assert_frames(node: NodeHandle, played: Played, outputs: Recording, *,
                  output_topic: str = "/mfpm/joints", every_frame: bool = True,
                  timeout_s: float = DONE_TIMEOUT_S) -> dict[str, int]:
    """The node handled exactly the frames played into it (fitted, or with drop_policy latest
    counted as dropped; more means another publisher reached it) and every output it
    published was recorded; with `every_frame` also one output per frame played (drop_policy
    none, nothing malformed). Waits until the node has handled the last frame. Returns the
    node's counts for this play (frames_in, dropped, rejected)."""
    sent = played.count(node.input_topic)
    if sent == 0:
        raise AssertionError(f"nothing was played on {node.input_topic} (the player published "
                             f"{played.counts or 'nothing'}): is that the node's input topic?")
    try:
        node.wait_diagnostics(lambda _: sum(node.counts()[k] for k in ("frames_in", "dropped")) >= sent,
                              timeout_s, f"the node to handle the {sent} frames played")
    except TimeoutError:
        counts = node.counts()
        raise AssertionError(f"frames in vs out: {sent} frames played on {node.input_topic}, but "
                             f"the node handled only {counts['frames_in'] + counts['dropped']} "
                             f"({counts}); its log:\n{node.log(3000)}") from None
    counts = node.counts()
    handled = counts["frames_in"] + counts["dropped"]
    if handled != sent:
        raise AssertionError(f"frames in vs out: {sent} frames played on {node.input_topic}, but "
                             f"the node received {handled}: another publisher reached it (a ROS "
                             f"domain shared with another run?)")
    published = counts["frames_in"] - counts["rejected"]
    outputs.wait_count(output_topic, published, timeout_s=60.0)
    recorded = outputs.count(output_topic)
    if recorded != published:
        raise AssertionError(f"frames in vs out: the node published {published} on {output_topic} "
                             f"({counts}) but {recorded} were recorded"
                             + (": another node publishes there too?" if recorded > published
                                else ": lost in transport"))
    if every_frame and recorded != sent:
        raise AssertionError(f"frames in vs out: {sent} frames played, {recorded} on "
                             f"{output_topic}: the node dropped {counts['dropped']} (drop_policy "
                             f"latest drops to stay current; use drop_policy none to fit every "
                             f"frame) and rejected {counts['rejected']} as malformed")
    node.baseline = {key: node.baseline[key] + counts[key] for key in node.baseline}
    return counts


def accuracy(outputs: Recording | Path | str, truth_bag: Path | str, *,
             topic: str = "/mfpm/joints", truth_topic: str = GROUND_TRUTH_TOPIC, by: str = "auto"):
    """bags.evaluate.Evaluation of the recorded joints against the bag's ground truth: frames
    paired by stamp, order or time ('auto' picks), people matched in the image."""
    from mfpm_ros.bags.evaluate import evaluate, read_joint_frames
    from mfpm_ros.bags.mcap_io import open_bag

    if truth_topic not in open_bag(truth_bag).topics:
        raise AssertionError(f"{truth_bag} has no {truth_topic} topic: no ground truth to check "
                             f"against (mfpm_make_bag writes one)")
    frames = (outputs.joint_frames(topic) if isinstance(outputs, Recording)
              else read_joint_frames(outputs, topic))
    return evaluate(frames, read_joint_frames(truth_bag, truth_topic), by=by)


def assert_accuracy(outputs: Recording | Path | str, truth_bag: Path | str, *,
                    pa_mpjpe_mm: float | None = None, depth_error: float | None = None,
                    mpjpe_mm: float | None = None, min_matched: float = 0.85, **kwargs):
    """Mean PA-MPJPE (pose after similarity alignment), mean relative pelvis depth error
    |z_fit - z_true| / z_true (absolute position and scale, which the alignment removes) and
    mean MPJPE without alignment at most the given bounds, and at least `min_matched` of the
    ground-truth people fitted. Returns the Evaluation."""
    score = accuracy(outputs, truth_bag, **kwargs)
    failures = []
    if score.people_truth == 0:
        failures.append(f"no ground-truth people paired with the outputs ({score.frames} frames)")
    elif score.matched_fraction < min_matched:
        failures.append(f"only {score.people_matched} of {score.people_truth} ground-truth people "
                        f"({100 * score.matched_fraction:.0f} %, bound {100 * min_matched:.0f} %) "
                        f"have a fitted person at their place in the image")
    if pa_mpjpe_mm is not None and not score.mean_pa_mpjpe_mm <= pa_mpjpe_mm:
        failures.append(f"PA-MPJPE {score.mean_pa_mpjpe_mm:.1f} mm > {pa_mpjpe_mm:g} mm: the "
                        f"fitted poses are wrong (a wrong keypoint_layout, flipped bodies)")
    if depth_error is not None and not score.mean_depth_error <= depth_error:
        direction = "far" if score.depth_bias > 0 else "near"
        failures.append(f"pelvis depth error {100 * score.mean_depth_error:.1f} % > "
                        f"{100 * depth_error:g} %: the people are fitted {100 * abs(score.depth_bias):.0f} % "
                        f"too {direction} on average (fitted people appear {score.image_scale:.2f}x "
                        f"the true size in the image): the node's camera does not match the "
                        f"bag's (focal_length_px, camera_info) or the body scale is wrong")
    if mpjpe_mm is not None and not score.mean_mpjpe_mm <= mpjpe_mm:
        failures.append(f"MPJPE without alignment {score.mean_mpjpe_mm:.0f} mm > {mpjpe_mm:g} mm")
    if failures:
        raise AssertionError("accuracy against " + str(truth_bag) + ": " + "; ".join(failures)
                             + f"\n  measured: {score.text()}")
    return score


def assert_stamps_preserved(played_bag: Path | str, outputs: Recording, *,
                            input_topic: str = "/keypoints", output_topic: str = "/mfpm/joints") -> None:
    """Every output carries the header stamp of an input frame, in the input's order (the
    node never invents or reorders stamps). Only for input types with a header."""
    from mfpm_ros.bags.mcap_io import open_bag
    from mfpm_ros.testing.node import stamp_ns

    bag = open_bag(played_bag)
    stamps = []
    for m in bag.messages([input_topic]):
        header = getattr(m.msg, "header", None) or getattr(m.msg, "image_header", None)
        if header is None:
            raise AssertionError(f"{played_bag}'s {input_topic} ({bag.topics[input_topic].type_name}) "
                                 f"has no header: the node stamps such frames on receipt, so there "
                                 f"is no stamp to preserve (pair by order instead)")
        stamps.append(stamp_ns(header))
    got = [frame.stamp_ns for frame in outputs.joint_frames(output_topic)]
    position = {stamp: i for i, stamp in enumerate(stamps)}
    foreign = [s for s in got if s not in position]
    if foreign:
        raise AssertionError(f"stamps: {len(foreign)} of {len(got)} outputs on {output_topic} carry "
                             f"a stamp no input had (first: {foreign[0]} ns)")
    order = [position[s] for s in got]
    if order != sorted(order):
        raise AssertionError(f"stamps: the outputs on {output_topic} are not in the input's order")


def latency_ms(outputs: Recording, topic: str = "/mfpm/joints") -> dict[str, float]:
    """Receive time minus header stamp of each output, ms: p50, p95, p99, max. For input without
    a header (stamped by the node on receipt) that is node receipt -> fit -> delivered here; for
    stamped input it is only meaningful when the stamps are the live clock."""
    frames = outputs.joint_frames(topic)
    if not frames:
        raise AssertionError(f"no {topic} recorded: no latency to measure")
    lat = np.array([(f.log_time_ns - f.stamp_ns) * 1e-6 for f in frames])
    return {"p50": float(np.percentile(lat, 50)), "p95": float(np.percentile(lat, 95)),
            "p99": float(np.percentile(lat, 99)), "max": float(lat.max())}
