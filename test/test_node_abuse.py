"""mfpm_node under abuse, over real DDS with the node as a separate process:
a flood of malformed messages, input far faster than it can fit, stamps that go backwards or
jump, and parameters changed while frames are being fitted.

Three node processes serve the module: `/flood/mfpm` (float32_multiarray, drop_policy none),
`/overload/mfpm` (pose_array, drop_policy latest) and `/abuse/mfpm` (pose_array, drop_policy
none). Bounds are stated where they are asserted.
"""
from __future__ import annotations

import contextlib
import shutil
import threading
import time

import numpy as np
import pytest

from mfpm_ros.testing import wait_until
from node_helpers import (MARKER_ADD, all_finite, float32_message, joints_array, malformed_float32_messages,
                          marker_ids, marker_namespaces, pose_array_message, process_rss_mb,
                          sequence, stamp_ns, started_nodes)

pytestmark = pytest.mark.timeout(900)

START_NS = 2_000_000_000_000
# Resident memory growth of the overload node over ~8 s at 5x its fit rate (drop_policy latest):
# measured +3.2 MB (666.6 -> 669.8 MB, 150 frames sent, 47 fitted); +3.1 MB twice alone and
# +8.06 MB in a clean clone's `make test`, with the other test worker on the second core (the
# executor takes the frames later, so more of them wait in DDS's history at once, and the
# allocator keeps the pages). What the bound guards against is a queue that keeps the frames it
# should drop: the overload sends 3000 frames of about 8.8 KB each as Python messages (measured
# with tracemalloc), so such a queue would grow by about 24 MB. The bound sits between the two.
RSS_BOUND_MB = 12.0


@pytest.fixture(scope="module")
def ros(ros_endpoint):
    return ros_endpoint


@pytest.fixture(scope="module")
def nodes(ros_endpoint):
    specs = {
        "flood": ("/flood", "float32_multiarray", {"drop_policy": "none"}),
        "overload": ("/overload", "pose_array", {"input_type": "pose_array", "drop_policy": "latest"}),
        "abuse": ("/abuse", "pose_array", {"input_type": "pose_array", "drop_policy": "none"}),
    }
    with started_nodes(ros_endpoint, {key: (*spec, []) for key, spec in specs.items()}) as started:
        yield started


@contextlib.contextmanager
def streaming(node, frames, rate_hz: float = 30.0):
    """Publishes `frames` to the node at `rate_hz` from a thread while the block runs (the
    thread is yielded: join it to wait for the last frame); stopped at the end of the block."""
    stop = threading.Event()

    def stream():
        for msg in frames:
            if stop.is_set():
                return
            node.publish(msg)
            time.sleep(1 / rate_hz)

    streamer = threading.Thread(target=stream, daemon=True)
    streamer.start()
    try:
        yield streamer
    finally:
        stop.set()
        streamer.join(5)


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
    # every frame's joints and parameters; markers keep a short history on purpose
    # (node.MARKER_DEPTH), so a slow subscriber may miss some of a burst (seen once: 98 of 100)
    node.wait_outputs(100, timeout_s=240, markers=False)
    after = node.wait_diagnostics(
        lambda v: int(v["rejected"]) - int(before["rejected"]) == 10_000
        and int(v["frames_fitted"]) - int(before["frames_fitted"]) == 100,
        timeout_s=120, what="10,000 rejects and 100 fits in /diagnostics")
    time.sleep(1.0)    # anything extra would have arrived by now
    assert len(node.joints) == 100 and all(len(j.poses) == 25 for j in node.joints)
    assert all(all_finite(j) for j in node.joints)
    assert int(after["dropped"]) == int(before["dropped"])
    node.process.check()
    warnings = node.process.output()[log_before:].count("malformed keypoint message rejected")
    # Rate-limited to one per 2 s: a handful, not ten thousand lines.
    assert 1 <= warnings <= 3 + elapsed_s / 2.0 + 120 / 2.0


def test_overload_5x_with_drop_policy_latest(nodes, ros):
    """Input at 5x the fit rate: the node fits the newest frame and drops the ones it had no
    time for, so it never builds a backlog. Checked in frames, not seconds: the outputs are a
    subsequence of the inputs, in order, ending with the last one; once the last frame is sent
    at most the frame being fitted and the newest one are left to come out; every skipped
    frame is counted as dropped; the node's memory does not grow."""
    node = nodes["overload"]
    # Warm up at a gentle rate, then take the fit period the node itself reports: it paces
    # the overload (5x faster than that), it is not asserted.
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

    # The warm-up's mean includes its cold fits, so warm fits can be several times faster than
    # it says; 2 ms between frames caps the rate at 500 Hz, above any warm fit's rate here.
    period_s = min(fit_period_s / 5.0, 0.002)
    count = min(3000, max(150, int(8.0 / period_s)))         # about 6-8 s of overload
    frames = _pose_frames(count, START_NS + 100_000_000_000, period_ns=int(period_s * 1e9))
    node.clear()
    started = time.monotonic()
    for i, msg in enumerate(frames):
        node.publish(msg)
        delay = started + (i + 1) * period_s - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    last_stamp = stamp_ns(frames[-1].header)
    wait_until(lambda: node.joints and stamp_ns(node.joints[-1].header) == last_stamp, 60,
               "the newest frame's output")
    rss_end_mb = process_rss_mb(node.process.pid)

    index = {stamp_ns(msg.header): i for i, msg in enumerate(frames)}
    answered = [index[stamp_ns(j.header)] for j in node.joints]
    assert answered == sorted(set(answered)) and answered[-1] == count - 1
    assert len(answered) < count                     # it could not fit them all...
    # No backlog, counted in frames: each fit takes the newest frame, so consecutive outputs skip
    # the frames that came in during a fit (about 4 at 5x); a queue drained in order (drop_policy
    # none) answers adjacent frames. Counting the outputs still to come once the last frame was
    # sent measured this process's own receive lag on a loaded machine, not the node's queue.
    gaps = np.diff(answered)
    adjacent = int(np.sum(gaps == 1))
    assert adjacent <= len(gaps) // 2, (adjacent, len(gaps), answered[-12:])
    assert np.median(gaps) >= 2, answered[-12:]
    after = node.wait_diagnostics(
        lambda v: int(v["frames_in"]) - int(before["frames_in"]) == len(answered)
        and int(v["frames_in"]) + int(v["dropped"]) - int(before["frames_in"]) - int(before["dropped"]) == count,
        what="diagnostics: frames fitted + dropped = frames sent")
    assert int(after["dropped"]) - int(before["dropped"]) == count - len(answered)   # ...it said so
    # No queue can grow with drop_policy latest.
    assert rss_end_mb - rss_start_mb < RSS_BOUND_MB, (rss_start_mb, rss_end_mb)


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
    node.process.check()


def test_parameters_changed_while_fitting(nodes, tmp_path):
    """set_parameters on the model, the head term and the mesh rate while frames stream in:
    no frame is lost and each change is logged as applied (that no frame is fitted with a
    change half applied, the next test shows), invalid values are refused, and a model file
    that exists but does not load leaves the previous model in use."""
    from mfpm_ros.model.body_model import open_model_path

    node = nodes["abuse"]
    model_copy = tmp_path / "copy_of_open_model.npz"
    shutil.copyfile(open_model_path(), model_copy)
    broken = tmp_path / "broken_model.npz"
    broken.write_bytes(b"\x00" * 64)

    frames = _pose_frames(300, START_NS + 300_000_000_000)    # 10 s at 30 Hz
    initial = node.get_parameters("use_head_term", "mesh_rate_hz", "model_path", "use_orientation_term",
                                  "warm_lifter_pull")
    log_before = len(node.process.output())
    node.clear()
    with streaming(node, frames) as streamer:
        wait_until(lambda: len(node.joints) >= 10, 60, "fits before the first change")
        changes = [
            {"use_head_term": False}, {"mesh_rate_hz": 2.0}, {"model_path": str(model_copy)},
            {"use_orientation_term": False}, {"use_head_term": True}, {"mesh_rate_hz": 30.0},
            {"use_orientation_term": True}, {"warm_lifter_pull": 0.0}, {"warm_lifter_pull": 0.3},
        ]
        for change in changes:
            [result] = node.set_parameters(**change)
            assert result.successful, (change, result.reason)
            time.sleep(0.3)
        for change in ({"model_path": "/nonexistent.npz"}, {"mesh_rate_hz": -1.0},
                       {"device": "gpu"}, {"use_head_term": "yes"}, {"warm_lifter_pull": -0.5}):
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
    assert [stamp_ns(j.header) for j in node.joints] == [stamp_ns(f.header) for f in frames]
    assert all(len(j.poses) == 25 and all_finite(j) for j in node.joints)
    assert all(all_finite(m) for m in node.last_markers(10))
    log = node.process.output()[log_before:]
    # Changes that arrive while a frame is being fitted (or the model is loading) are applied
    # together before the next frame, a superseded one not at all: each setting ends at its last
    # value, and the log says so.
    applied = " ".join(line for line in log.splitlines() if "applied between frames" in line)
    final = {name: value for change in changes for name, value in change.items()}
    assert node.get_parameters(*final) == final
    for name, value in final.items():
        if value != initial[name]:
            assert f"{name}={value!r}" in applied, (name, applied)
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
    node.process.check()


def test_a_set_of_changes_is_applied_between_two_frames(nodes):
    """set_parameters_atomically with several settings while two-person frames stream in: every
    output frame shows either all the old settings or all the new ones (never some of each),
    and once a frame shows the new ones no later frame shows the old: each request switches
    the outputs once, between two frames. The settings are seen in every frame: max_people (how
    many people come out), marker_lifetime_s (each marker's lifetime), focal_length_px (how far
    away the people are: twice the focal length, twice the depth)."""
    node = nodes["abuse"]
    old = {"max_people": 2, "marker_lifetime_s": 0.5, "focal_length_px": 900.0}
    new = {"max_people": 1, "marker_lifetime_s": 1.5, "focal_length_px": 1800.0}
    assert node.set_parameters_atomically(**old, publish_mesh=False).successful
    seq = sequence(people=2, view_deg=0.0)
    frames = [pose_array_message(seq.frames[i % len(seq.frames)].keypoints,
                                 START_NS + 500_000_000_000 + 33_333_333 * i, "cam")
              for i in range(150)]
    node.clear()
    requests = 0
    try:
        with streaming(node, frames) as streamer:
            for target in (new, old, new, old):
                previous = len(node.joints)
                wait_until(lambda: len(node.joints) >= previous + 8, 120, "frames between the changes")
                result = node.set_parameters_atomically(**target)
                assert result.successful, result.reason
                requests += 1
            streamer.join(60)
            node.wait_outputs(len(frames), timeout_s=180)
    finally:
        node.set_parameters_atomically(**old, publish_mesh=True)

    reference_depth = float(np.mean(joints_array(node.joints[0])[:, 8, 2]))

    def state(joints, markers) -> str:
        """'old', 'new', or which settings were which, for one output frame."""
        lifetimes = {round(m.lifetime.sec + m.lifetime.nanosec * 1e-9, 3) for m in markers.markers
                     if m.action == MARKER_ADD}
        depth = float(np.mean(joints_array(joints)[:, 8, 2]))
        looks = {"people": {2: "old", 1: "new"}.get(len(joints.poses) // 25, "?"),
                 "lifetime": {(0.5,): "old", (1.5,): "new"}.get(tuple(sorted(lifetimes)), "?"),
                 "depth": "new" if depth > 1.5 * reference_depth else "old"}
        kinds = set(looks.values())
        return kinds.pop() if len(kinds) == 1 and "?" not in kinds else f"mixed {looks}"

    states = [state(j, m) for j, m in zip(node.joints, node.markers)]
    mixed = [(i, s) for i, s in enumerate(states) if s.startswith("mixed")]
    assert not mixed, mixed[:5]
    switches = sum(a != b for a, b in zip(states, states[1:]))
    assert states[0] == "old" and switches == requests, states
