"""mfpm_node under abuse, over real DDS with the node as a separate process:
a flood of malformed messages, input far faster than it can fit, stamps that go backwards or
jump, and parameters changed while frames are being fitted.

Three node processes serve the module: `/flood/mfpm` (float32_multiarray, drop_policy none),
`/overload/mfpm` (pose_array, drop_policy latest) and `/abuse/mfpm` (pose_array, drop_policy
none). Bounds are stated where they are asserted.
"""
from __future__ import annotations

import shutil
import statistics
import threading
import time

import pytest

from node_helpers import (all_finite, float32_message, started_nodes,
                          malformed_float32_messages, marker_ids,
                          marker_namespaces, pose_array_message,
                          process_rss_mb, sequence, stamp_ns)
from ros_harness import TestNode, wait_until

pytestmark = pytest.mark.timeout(900)

START_NS = 2_000_000_000_000


@pytest.fixture(scope="module")
def ros(ros_domain):
    node = TestNode(ros_domain, name="mfpm_abuse_test")
    yield node
    node.close()


@pytest.fixture(scope="module")
def nodes(ros, ros_domain):
    from geometry_msgs.msg import PoseArray
    from std_msgs.msg import Float32MultiArray

    specs = {
        "flood": ("/flood", Float32MultiArray, {"drop_policy": "none"}),
        "overload": ("/overload", PoseArray, {"input_type": "pose_array", "drop_policy": "latest"}),
        "abuse": ("/abuse", PoseArray, {"input_type": "pose_array", "drop_policy": "none"}),
    }
    with started_nodes(ros, ros_domain, {key: (*spec, []) for key, spec in specs.items()}) as started:
        yield started


def _pose_frames(count: int, first_stamp: int, period_ns: int = 33_333_333):
    seq = sequence()
    return [pose_array_message(seq.frames[i % len(seq.frames)].keypoints, first_stamp + i * period_ns, "cam")
            for i in range(count)]


# ----------------------------------------------------------------------------------------------

def test_10000_malformed_among_100_good_at_high_rate(nodes):
    """The node survives, fits every good frame (drop_policy none) and counts every reject."""
    node = nodes["flood"]
    seq = sequence()
    kinds = list(malformed_float32_messages().values())
    good = [float32_message(seq.frames[i % len(seq.frames)].keypoints) for i in range(100)]
    before = node.wait_diagnostics(lambda v: True)
    log_before = len(node.process.output())
    node.clear()
    # 100 bad, 1 good, 100 times; paced at about 2000 messages/s so the test's own executor and
    # DDS are not what is measured. Every message must arrive (reliable, deep queues).
    started = time.monotonic()
    sent = 0
    for g in range(100):
        for b in range(100):
            node.publish(kinds[(g * 100 + b) % len(kinds)])
        node.publish(good[g])
        sent += 101
        # Keep to the pace: sleep off whatever is ahead of 2000/s.
        ahead = sent / 2000.0 - (time.monotonic() - started)
        if ahead > 0:
            time.sleep(ahead)
    elapsed_s = time.monotonic() - started
    node.wait_outputs(100, timeout_s=240)
    after = node.wait_diagnostics(
        lambda v: int(v["rejected"]) - int(before["rejected"]) == 10_000
        and int(v["frames_fitted"]) - int(before["frames_fitted"]) == 100,
        timeout_s=120, what="10,000 rejects and 100 fits in /diagnostics")
    time.sleep(1.0)    # anything extra would have arrived by now
    assert len(node.joints) == 100 and all(len(j.poses) == 25 for j in node.joints)
    assert all(all_finite(j) for j in node.joints)
    assert int(after["dropped"]) == int(before["dropped"])
    node.process.assert_running()
    warnings = node.process.output()[log_before:].count("malformed keypoint message rejected")
    # Rate-limited to one per 2 s: a handful, not ten thousand lines.
    assert 1 <= warnings <= 3 + elapsed_s / 2.0 + 120 / 2.0


def test_overload_5x_with_drop_policy_latest(nodes, ros):
    """Input at 5x the fit rate: outputs stay current (newest output younger than two fit
    periods), drops are counted, the node's memory does not grow."""
    from geometry_msgs.msg import PoseArray
    from rclpy.serialization import deserialize_message

    node = nodes["overload"]
    # Arrival times are taken in the subscription callback itself (raw, nothing decoded), so
    # this process's own load does not count as the node's lateness.
    arrivals: list[tuple[float, bytes]] = []
    ros.node.create_subscription(PoseArray, f"{node.fqn}/joints",
                                 lambda raw: arrivals.append((time.monotonic(), raw)), 1000, raw=True)
    # Warm up at a gentle rate, then measure the fit period the node itself reports.
    node.clear()
    warm = _pose_frames(20, START_NS)
    for msg in warm:
        node.publish(msg)
        time.sleep(0.1)
    wait_until(lambda: node.joints and node.joints[-1].header == warm[-1].header, 60,
               "the warm-up's last frame")
    values = node.wait_diagnostics(lambda v: float(v["fit_latency_mean_ms"]) > 0)
    fit_period_s = float(values["fit_latency_mean_ms"]) / 1000.0
    # Quiet now (the last frame is out): the next report holds every count so far.
    time.sleep(1.5)
    before = node.wait_diagnostics(lambda v: int(v["frames_in"]) + int(v["dropped"]) >= 21)
    rss_start_mb = process_rss_mb(node.process.pid)

    period_s = fit_period_s / 5.0
    count = min(3000, max(150, int(8.0 / period_s)))         # about 8 s of overload
    frames = _pose_frames(count, START_NS + 100_000_000_000, period_ns=int(period_s * 1e9))
    published_at: dict[int, float] = {}
    arrivals.clear()
    node.clear()
    started = time.monotonic()
    for i, msg in enumerate(frames):
        published_at[stamp_ns(msg.header)] = time.monotonic()
        node.publish(msg)
        delay = started + (i + 1) * period_s - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    last_stamp = stamp_ns(frames[-1].header)
    wait_until(lambda: node.joints and stamp_ns(node.joints[-1].header) == last_stamp, 60,
               "the newest frame's output")
    rss_end_mb = process_rss_mb(node.process.pid)
    received = [(t, stamp_ns(deserialize_message(raw, PoseArray).header)) for t, raw in list(arrivals)]
    received = [(t, s) for t, s in received if s in published_at]

    # Age of each output when it arrived = arrival - publish time of its input. Under latest a
    # frame waits at most one fit, then is fitted: under two fit periods (plus DDS transit).
    ages = [t - published_at[s] for t, s in received]
    reported = node.wait_diagnostics(lambda v: int(v["frames_in"]) > int(before["frames_in"]))
    fit_p95_s = float(reported["fit_latency_p95_ms"]) / 1000.0
    # Two fit periods (the node's own p95 fit time, so a slower machine is not "late") plus
    # 50 ms for DDS both ways. The median, because on a shared 2-core machine another process
    # can stall this one for a moment; a backlog (what drop_policy none would build here) makes
    # every age grow with the run, so the last quarter's lower quartile must be current too.
    bound_s = 2.0 * max(fit_period_s, fit_p95_s) + 0.05
    assert statistics.median(ages) < bound_s, (statistics.median(ages), bound_s)
    last_quarter = sorted(ages[-max(1, len(ages) // 4):])
    assert last_quarter[len(last_quarter) // 4] < bound_s, (last_quarter, bound_s)
    assert len(received) < count                     # it could not fit them all...
    after = node.wait_diagnostics(
        lambda v: int(v["frames_in"]) - int(before["frames_in"]) == len(received)
        and int(v["frames_in"]) + int(v["dropped"]) - int(before["frames_in"]) - int(before["dropped"]) == count,
        what="diagnostics: frames fitted + dropped = frames sent")
    assert int(after["dropped"]) - int(before["dropped"]) == count - len(received)   # ...it said so
    # No queue can grow with drop_policy latest; allocator noise stays far below this.
    assert rss_end_mb - rss_start_mb < 100.0, (rss_start_mb, rss_end_mb)


def test_stamps_going_backwards_or_jumping(nodes):
    """A bag loop (back to the start), sim time jumping an hour ahead, a step back: every frame
    is fitted with its own stamp, nothing crashes, and the tracks restart at each jump."""
    node = nodes["abuse"]
    t0 = START_NS + 200_000_000_000
    segments = [("forward", t0), ("loop", t0), ("jump ahead", t0 + 3_600_000_000_000),
                ("step back", t0 + 3_590_000_000_000)]
    messages, stamps = [], []
    for _, first in segments:
        for msg in _pose_frames(8, first):
            messages.append(msg)
            stamps.append(stamp_ns(msg.header))
    node.clear()
    for msg in messages:
        node.publish(msg)
        time.sleep(0.02)
    node.wait_outputs(len(messages), timeout_s=120)
    assert [stamp_ns(j.header) for j in node.joints] == stamps
    assert all(len(j.poses) == 25 and all_finite(j) for j in node.joints)
    ids = [marker_ids(m) for m in node.markers]
    assert all(len(i) == 1 for i in ids)
    # Within a segment the track keeps its id; at a jump the tracker starts afresh.
    for s in range(len(segments)):
        segment = ids[8 * s:8 * s + 8]
        assert all(i == segment[0] for i in segment), (segments[s][0], segment)
    for s in range(1, len(segments)):
        assert ids[8 * s] != ids[8 * s - 1], (segments[s][0], ids)
    node.process.assert_running()


def test_parameters_changed_while_fitting(nodes, tmp_path):
    """set_parameters on the model, the head term and the mesh rate while frames stream in:
    each change is applied between two frames (no frame is lost or half-configured), invalid
    values are refused, and a model file that exists but does not load leaves the previous model
    in use."""
    from mfpm_ros.model.body_model import open_model_path

    node = nodes["abuse"]
    model_copy = tmp_path / "copy_of_open_model.npz"
    shutil.copyfile(open_model_path(), model_copy)
    broken = tmp_path / "broken_model.npz"
    broken.write_bytes(b"\x00" * 64)

    frames = _pose_frames(300, START_NS + 300_000_000_000)    # 10 s at 30 Hz
    log_before = len(node.process.output())
    node.clear()
    stop = threading.Event()

    def stream():
        for msg in frames:
            if stop.is_set():
                return
            node.publish(msg)
            time.sleep(1 / 30)

    streamer = threading.Thread(target=stream, daemon=True)
    streamer.start()
    try:
        wait_until(lambda: len(node.joints) >= 10, 60, "fits before the first change")
        changes = [
            {"use_head_term": False}, {"mesh_rate_hz": 2.0}, {"model_path": str(model_copy)},
            {"use_orientation_term": False}, {"use_head_term": True}, {"mesh_rate_hz": 30.0},
            {"use_orientation_term": True},
        ]
        for change in changes:
            [result] = node.set_parameters(**change)
            assert result.successful, (change, result.reason)
            time.sleep(0.3)
        for change in ({"model_path": "/nonexistent.npz"}, {"mesh_rate_hz": -1.0},
                       {"device": "gpu"}, {"use_head_term": "yes"}):
            [result] = node.set_parameters(**change)
            assert not result.successful and result.reason, change
        # Exists, so the cheap check passes; loading it fails in the worker, which keeps the
        # model in use and puts the parameter back.
        [result] = node.set_parameters(model_path=str(broken))
        assert result.successful
        wait_until(lambda: node.get_parameters("model_path")["model_path"] == str(model_copy), 30,
                   "model_path reverted after the broken file")
        streamer.join(30)
        node.wait_outputs(len(frames), timeout_s=180, markers=False)
    finally:
        stop.set()
        streamer.join(5)
    assert [stamp_ns(j.header) for j in node.joints] == [stamp_ns(f.header) for f in frames]
    assert all(len(j.poses) == 25 and all_finite(j) for j in node.joints)
    assert all(all_finite(m) for m in node.last_markers(10))
    log = node.process.output()[log_before:]
    assert log.count("applied between frames") >= len(changes)
    assert "parameter change refused, keeping the previous model" in log and str(broken) in log
    assert "Traceback" not in log

    # The mesh off: every frame sent after the reply is fitted with it off (the change is
    # queued before the reply goes out, and applied before the next frame is fitted).
    [result] = node.set_parameters(publish_mesh=False)
    assert result.successful
    node.clear()
    for msg in _pose_frames(5, START_NS + 400_000_000_000, period_ns=200_000_000):
        node.publish(msg)
    node.wait_outputs(5)
    assert not any("mesh" in marker_namespaces(m) for m in node.markers)
    results = node.set_parameters(publish_mesh=True, model_path="")
    assert all(r.successful for r in results)
    node.process.assert_running()
