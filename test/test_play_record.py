"""mfpm_play and mfpm_record over real DDS, in separate processes, and the whole offline-vs-live
loop: play -> mfpm_node -> record gives the frames mfpm_replay gives.

Each test waits for events (a line in a child's log, a process exiting once it has recorded
the expected counts), never for a fixed time; the timeouts only bound a broken run.
"""
from __future__ import annotations

import signal
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from mfpm_ros.bags.evaluate import read_joint_frames
from mfpm_ros.bags.mcap_io import open_bag
from mfpm_ros.bags.make_bag import make_bag
from mfpm_ros.testing import RosProcess, wait_until

REPO = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
BAGS = REPO / "bags"
# Bounds for a broken run only (model import and load on 2 busy cores, discovery).
START_TIMEOUT_S = 180.0
RUN_TIMEOUT_S = 300.0


def play(bag: Path, *args: str) -> list[str]:
    return [PYTHON, "-m", "mfpm_ros.bags.play_record", "play", str(bag), *args]


def record(out: Path, *args: str) -> list[str]:
    return [PYTHON, "-m", "mfpm_ros.bags.play_record", "record", str(out), *args]


def log(process) -> str:
    """A child's output, also after RosProcess.stop() (which closes its log handle)."""
    return process.log_path.read_text(errors="replace")


def wait_for_line(process, text: str, timeout_s: float = START_TIMEOUT_S) -> None:
    def seen() -> bool:
        if text in process.output():
            return True
        process.check()
        return False
    wait_until(seen, timeout_s, f"'{text}' from {process.command[3:5]}", poll_s=0.1)


def wait_exit(process, timeout_s: float = RUN_TIMEOUT_S) -> int:
    try:
        return process.process.wait(timeout_s)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"{process.command} still running after {timeout_s} s:\n"
                             f"{process.output()[-3000:]}") from None


@pytest.fixture(scope="module")
def short_bag(tmp_path_factory) -> Path:
    """3 s of the demo sequence (90 frames, one person)."""
    path = tmp_path_factory.mktemp("bags") / "demo3s.mcap"
    make_bag(str(path), sequence="demo", seconds=3.0)
    return path


def _raw_by_topic(path: Path) -> dict[str, list[bytes]]:
    raw = defaultdict(list)
    for m in open_bag(path).messages(decode=None):
        raw[m.topic].append(m.raw)
    return raw


def test_play_then_record_keeps_every_byte(short_bag, tmp_path, ros_process):
    """The recorder writes exactly the bytes the player sent, with the types' schemas."""
    from msg_adapters.schemas import ros2msg_schema
    from rosbags.highlevel import AnyReader

    bag = open_bag(short_bag)
    out = tmp_path / "recorded.mcap"
    # /tf_static's tf2_msgs is not installed with the PyPI wheels: it cannot go over DDS, and
    # comes into the recording from the file instead (as make demo does it).
    topics = sorted(t for t in bag.topics if t != "/tf_static")
    stop_after = [f"--stop-after={t}={bag.count(t)}" for t in topics]
    recorder = ros_process(record(out, "--topics", *topics, *stop_after,
                                  "--tf-static-from", str(short_bag)))
    player = ros_process(play(short_bag, "--rate", "4", "--wait-for-subscribers", "--topics", *topics))
    assert wait_exit(recorder) == 0, recorder.output()
    assert wait_exit(player) == 0, player.output()
    assert "published 360 messages" in player.output()

    # DDS carries the serialized payload padded with zeros to a multiple of 4 bytes, and a raw
    # subscription (like rosbag2's) hands over the padded payload: the bytes sent, then padding.
    sent = {t: [raw + b"\0" * (-len(raw) % 4) for raw in v] for t, v in _raw_by_topic(short_bag).items()}
    sent["/tf_static"] = _raw_by_topic(short_bag)["/tf_static"]      # copied, not sent
    assert _raw_by_topic(out) == sent
    recorded = open_bag(out)
    for topic, info in bag.topics.items():
        assert recorded.topics[topic].type_name == info.type_name
        assert recorded.schemas[info.type_name] == ros2msg_schema(info.type_name)
    with AnyReader([out]) as reader:
        count = sum(1 for c, _, raw in reader.messages() if reader.deserialize(raw, c.msgtype))
    assert count == bag.message_count


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_record_and_play_stop_cleanly_on_signals(short_bag, tmp_path, ros_process, ros_endpoint, sig):
    """Stopped mid-stream, the recorder still closes a complete, readable bag."""
    from sensor_msgs.msg import CameraInfo

    out = tmp_path / "stopped.mcap"
    heard = ros_endpoint.collect("/camera_info", CameraInfo)
    recorder = ros_process(record(out, "--topics", "/camera_info"))
    player = ros_process(play(short_bag, "--loop", "--topics", "/camera_info"))
    wait_for_line(recorder, "recording /camera_info")
    wait_for_line(recorder, "first message on /camera_info")
    wait_until(lambda: len(heard) >= 10, RUN_TIMEOUT_S, "camera_info to flow")
    assert recorder.stop(sig) == 0, log(recorder)
    assert player.stop(sig) == 0, log(player)
    assert f"stopped by {signal.Signals(sig).name}" in log(player)
    bag = open_bag(out)
    assert bag.count("/camera_info") > 0
    assert list(tmp_path.iterdir()) == [out]       # no temporary file left


def test_record_killed_leaves_no_partial_bag(tmp_path, ros_domain):
    out = tmp_path / "killed.mcap"
    # Our own RosProcess, not the ros_process fixture: its teardown cannot report a child that
    # died of SIGKILL (it reads the closed log).
    with RosProcess(record(out, "--topics", "/nothing"), ros_domain) as recorder:
        wait_until(lambda: any(tmp_path.iterdir()), START_TIMEOUT_S, "the recorder's temporary file")
        recorder.process.kill()
        recorder.process.wait(30)
    assert not out.exists()


def test_play_skips_types_that_are_not_installed(ros_process, ros_domain):
    """yolo_msgs cannot be installed here: its topic is skipped with a message, and asking for
    it alone is an error."""
    yolo = BAGS / "yolo.mcap"
    with RosProcess(play(yolo, "--topics", "/keypoints"), ros_domain) as alone:  # exits 1 (see above)
        assert wait_exit(alone) == 1
    text = log(alone)
    assert "skipping /keypoints: its type yolo_msgs/msg/DetectionArray is not installed" in text
    assert "nothing to play" in text and "Traceback" not in text
    rest = ros_process(play(yolo, "--rate", "50"))
    assert wait_exit(rest) == 0, rest.output()
    assert "skipping /keypoints" in rest.output() and "published 360 messages" in rest.output()


def test_play_node_record_reproduces_the_replay(tmp_path, mfpm_node, record, play_bag):
    """bag -> mfpm_play -> mfpm_node (drop_policy none) -> recorded over DDS gives, frame for
    frame, what mfpm_replay writes offline: the same pipeline, the same stamps (a stamped
    pose_array bag), the same people, the same 3D joints. Through mfpm_ros.testing's fixtures,
    the harness users get."""
    from mfpm_ros.testing import assert_frames, assert_stamps_preserved

    bag = tmp_path / "walk.mcap"
    make_bag(str(bag), sequence="demo", seconds=3.0, input_type="pose_array")
    replayed = tmp_path / "replay.mcap"
    done = subprocess.run([PYTHON, "-m", "mfpm_ros.bags.replay", str(bag), "-o", str(replayed),
                           "--no-mesh"], capture_output=True, text=True, cwd=REPO, timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stderr
    offline = {f.stamp_ns: f.joints for f in read_joint_frames(replayed, "/mfpm/joints")}
    frames = open_bag(bag).count("/keypoints")
    assert len(offline) == frames

    # The bag's camera as the node's parameter too, so that a frame fitted before the first
    # CameraInfo arrives is fitted as the replay fits it.
    node = mfpm_node(input_type="pose_array", drop_policy="none", focal_length_px=900.0,
                     publish_mesh=False)
    outputs = record(["/mfpm/joints", "/mfpm/smpl"])
    played = play_bag(bag, topics=["/camera_info", "/keypoints"], rate=2.0)
    assert_frames(node, played, outputs)
    assert_stamps_preserved(bag, outputs)
    live = outputs.joint_frames()
    assert [f.stamp_ns for f in live] == sorted(offline)
    for frame in live:
        assert frame.joints.shape == offline[frame.stamp_ns].shape, frame.stamp_ns
        # One pipeline, fed the same messages in the same order: the same fits, to float32
        # rounding of the published positions.
        np.testing.assert_allclose(frame.joints, offline[frame.stamp_ns], atol=1e-4)
    assert outputs.count("/mfpm/smpl") == frames
