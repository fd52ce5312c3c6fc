"""mfpm_replay: the node's pipeline over a bag, offline.

On a shortened demo bag (made by mfpm_make_bag from the same generator): one output per input
frame, at the input's log time and with its stamp, accurate against the bag's ground truth, and
readable by rosbags. Each committed third-party bag replays with its --input-type.
"""
from __future__ import annotations

import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from mfpm_ros.bags.evaluate import evaluate, read_joint_frames
from mfpm_ros.bags.mcap_io import open_bag
from mfpm_ros.bags.make_bag import make_bag

REPO = Path(__file__).resolve().parents[1]
BAGS = REPO / "bags"
TIMEOUT_S = 600

# Accuracy bounds per bag, about twice the value measured here (2 cores, same-model sequences,
# the fitter of 2026-12-16; mean over the matched people, the 14 evaluation joints):
#   PA-MPJPE, the pose after similarity alignment (blind to scale and position);
#   pelvis depth error |z_fit - z_true| / z_true, the absolute position and scale: a wrong focal
#   length or a body of the wrong size shows here and nowhere in PA-MPJPE;
#   MPJPE without alignment, both together (mostly the depth error: 3 % of 6 m is 18 cm).
# bag: (PA-MPJPE mm, depth error, MPJPE mm) bounds      measured
BOUNDS = {
    "demo7s": (80.0, 0.07, 430.0),              # 38.5 mm, 3.4 % (+3.0 % bias), 214 mm
    "yolo.mcap": (105.0, 0.04, 330.0),          # 52.3 mm, 1.9 % (+0.0 %), 163 mm
    "hri_skeleton2d.mcap": (85.0, 0.19, 680.0),  # 42.7 mm, 9.4 % (+9.4 %), 338 mm
    "openpose_ros.mcap": (95.0, 0.12, 710.0),   # 47.1 mm, 6.0 % (-5.4 %), 356 mm
    "openpose_ros2.mcap": (65.0, 0.07, 350.0),  # 31.6 mm, 3.3 % (+3.3 %), 174 mm
}
# Share of ground-truth people fitted: the misses are people entering at the image border with
# too few torso points.
MIN_MATCHED = 0.85


def assert_accurate(score, bag: str) -> None:
    pa, depth, absolute = BOUNDS[bag]
    assert score.matched_fraction >= MIN_MATCHED, score.text()
    assert score.mean_pa_mpjpe_mm <= pa, score.text()
    assert score.mean_depth_error <= depth, score.text()
    assert score.mean_mpjpe_mm <= absolute, score.text()


def run_replay(bag: Path, out: Path, *args: str) -> subprocess.CompletedProcess:
    done = subprocess.run([sys.executable, "-m", "mfpm_ros.bags.replay", str(bag), "-o", str(out), *args],
                          capture_output=True, text=True, cwd=REPO, timeout=TIMEOUT_S)
    assert done.returncode == 0, done.stderr
    return done


@pytest.fixture(scope="module")
def demo_replay(tmp_path_factory):
    """7 s of the demo (the second person walks in at the end), replayed."""
    where = tmp_path_factory.mktemp("replay")
    bag, out = where / "demo7s.mcap", where / "fit.mcap"
    make_bag(str(bag), sequence="demo", seconds=7.0)
    done = run_replay(bag, out)
    return bag, out, done.stdout


def test_one_output_per_frame_with_the_input_times(demo_replay):
    bag, out, _ = demo_replay
    inputs = [m.log_time_ns for m in open_bag(bag).messages(["/keypoints"], decode=None)]
    result = open_bag(out)
    for topic in ("/mfpm/joints", "/mfpm/smpl", "/mfpm/markers"):
        assert [m.log_time_ns for m in result.messages([topic], decode=None)] == inputs, topic
    joints = read_joint_frames(out, "/mfpm/joints")
    # Float32MultiArray has no header: the replay stamps a frame with its log time, as the
    # node stamps it on receipt.
    assert [f.stamp_ns for f in joints] == inputs
    assert {m.msg.header.frame_id for m in result.messages(["/mfpm/joints"])} == {"camera_optical_frame"}
    # /diagnostics once a second of log time, plus the totals at the end.
    diagnostics = list(result.messages(["/diagnostics"]))
    assert len(diagnostics) >= 7
    last = {kv.key: kv.value for s in diagnostics[-1].msg.status for kv in s.values}
    assert int(last["frames_in"]) == len(inputs)


def test_accuracy_against_the_ground_truth(demo_replay):
    bag, out, _ = demo_replay
    score = evaluate(read_joint_frames(out, "/mfpm/joints"),
                     read_joint_frames(bag, "/ground_truth/joints"), by="stamp")
    assert score.frames == open_bag(bag).count("/keypoints")
    assert_accurate(score, "demo7s")
    # Both people were fitted at some point (the second enters near the end).
    people = Counter(len(f.joints) for f in read_joint_frames(out, "/mfpm/joints"))
    assert people[2] > 0


def test_a_wrong_focal_length_shows_in_depth_not_in_pa_mpjpe(demo_replay, tmp_path):
    """The same 7 s with a CameraInfo whose focal length is 1.5x the true one (a wrong
    calibration): the people are fitted 1.5x too far away, which PA-MPJPE (after similarity
    alignment) cannot see and the depth check does."""
    from mfpm_ros.bags.mcap_io import BagWriter

    bag, _, _ = demo_replay
    miscalibrated, out = tmp_path / "miscalibrated.mcap", tmp_path / "fit.mcap"
    with BagWriter(miscalibrated) as writer:
        for m in open_bag(bag).messages():
            if m.topic == "/camera_info":
                k = list(m.msg.k)
                k[0], k[4] = 1.5 * k[0], 1.5 * k[4]
                m.msg.k = k
                writer.write(m.topic, m.msg, m.log_time_ns, m.type_name)
            else:
                writer.write(m.topic, m.raw, m.log_time_ns, m.type_name)
    run_replay(miscalibrated, out, "--no-mesh")
    score = evaluate(read_joint_frames(out, "/mfpm/joints"),
                     read_joint_frames(bag, "/ground_truth/joints"), by="stamp")
    pa, depth, absolute = BOUNDS["demo7s"]
    assert score.matched_fraction >= MIN_MATCHED, score.text()
    assert score.mean_pa_mpjpe_mm <= pa, score.text()
    assert score.depth_bias == pytest.approx(0.5, abs=0.1), score.text()
    assert score.mean_depth_error > depth and score.mean_mpjpe_mm > absolute, score.text()


def test_output_reads_with_rosbags(demo_replay):
    from rosbags.highlevel import AnyReader

    _, out, _ = demo_replay
    counts, meshes = Counter(), 0
    with AnyReader([out]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for connection, _, raw in reader.messages():
            counts[connection.topic] += 1
            # rosbags decodes a mesh (~74k geometry_msgs/Point) in pure Python: every fourth
            # mesh is enough to show they decode, every other message is decoded.
            if b"mesh" in raw:
                meshes += 1
                if meshes % 4 != 1:
                    continue
            msg = reader.deserialize(raw, connection.msgtype)
            if connection.topic == "/mfpm/joints":
                assert len(msg.poses) % 25 == 0
    assert meshes > 0
    assert types == {"/mfpm/joints": "geometry_msgs/msg/PoseArray",
                     "/mfpm/smpl": "std_msgs/msg/Float32MultiArray",
                     "/mfpm/markers": "visualization_msgs/msg/MarkerArray",
                     "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
                     "/tf_static": "tf2_msgs/msg/TFMessage"}     # copied from the input bag
    assert counts == Counter({t: i.message_count for t, i in open_bag(out).topics.items()})


def test_summary_line(demo_replay):
    bag, _, stdout = demo_replay
    frames = open_bag(bag).count("/keypoints")
    line = stdout.strip().splitlines()[-1]
    assert line.startswith(f"mfpm_replay: {frames} frames")
    for word in ("people", "fits", "failures", "latency mean"):
        assert word in line


def test_copy_input_and_no_mesh(tmp_path):
    bag, out = tmp_path / "short.mcap", tmp_path / "out.mcap"
    make_bag(str(bag), sequence="Walking", seconds=1.0)
    run_replay(bag, out, "--copy-input", "--no-mesh")
    source, result = open_bag(bag), open_bag(out)
    for topic in source.topics:
        assert ([m.raw for m in result.messages([topic], decode=None)]
                == [m.raw for m in source.messages([topic], decode=None)]), topic
    namespaces = {marker.ns for m in result.messages(["/mfpm/markers"]) for marker in m.msg.markers}
    assert "mesh" not in namespaces and "joints" in namespaces


def _header_stamp(input_type: str, msg) -> int:
    header = msg.image_header if input_type == "openpose_ros" else msg.header
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


@pytest.mark.parametrize("name, input_type", [
    ("yolo.mcap", "yolo"),                      # COCO-17, sparse 1-based ids
    ("hri_skeleton2d.mcap", "hri_skeleton2d"),  # COCO-18, normalised coordinates
    ("openpose_ros.mcap", "openpose_ros"),      # BODY_25
    ("openpose_ros2.mcap", "openpose_ros2"),    # BODY_25
])
def test_third_party_bags_replay(tmp_path, name, input_type):
    bag, out = BAGS / name, tmp_path / "fit.mcap"
    run_replay(bag, out, "--input-type", input_type, "--no-mesh")
    stamps = [_header_stamp(input_type, m.msg) for m in open_bag(bag).messages(["/keypoints"])]
    joints = read_joint_frames(out, "/mfpm/joints")
    assert [f.stamp_ns for f in joints] == stamps
    score = evaluate(joints, read_joint_frames(bag, "/ground_truth/joints"), by="stamp")
    assert_accurate(score, name)


def test_input_type_comes_from_the_topic_type(tmp_path):
    bag, out = tmp_path / "yolo.mcap", tmp_path / "fit.mcap"
    make_bag(str(bag), sequence="Walking", seconds=0.5, input_type="yolo")
    run_replay(bag, out, "--no-mesh")
    assert open_bag(out).count("/mfpm/joints") == open_bag(bag).count("/keypoints")
