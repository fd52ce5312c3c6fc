"""The committed bags and the tools that write them: bag_io.BagWriter and mfpm_make_bag.

Every committed bag is read back twice, independently: with the `mcap` reader plus
mcap_ros2's decoder, and with `rosbags` (its own MCAP and CDR implementation). Both must
decode every message, agree on counts and times, and see what mfpm_make_bag promises: the
same log time and header stamp for a frame's camera info, keypoints and ground truth.
"""
from __future__ import annotations

import subprocess
import sys
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pytest

from mfpm_ros.bags.mcap_io import BagError, BagWriter, open_bag
from mfpm_ros.bags.make_bag import (TOPIC_CAMERA_INFO, TOPIC_GT_JOINTS, TOPIC_GT_SMPL,
                               TOPIC_KEYPOINTS, make_bag)
from msg_adapters.encoders import YOLO_KEYPOINT_THRESHOLD

REPO = Path(__file__).resolve().parents[1]
BAGS = REPO / "bags"
# Committed bag -> the input type its /keypoints carries.
COMMITTED = {
    "demo.mcap": "float32_multiarray",
    "yolo.mcap": "yolo",
    "hri_skeleton2d.mcap": "hri_skeleton2d",
    "openpose_ros.mcap": "openpose_ros",
    "openpose_ros2.mcap": "openpose_ros2",
}
MAX_BAG_BYTES = 5 * 1024 * 1024
FRAME_TOPICS = (TOPIC_CAMERA_INFO, TOPIC_GT_JOINTS, TOPIC_GT_SMPL)


def _stamp(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _keypoint_stamp(input_type: str, msg) -> int | None:
    if input_type == "float32_multiarray":
        return None                      # no header: the log time is the stamp
    if input_type == "openpose_ros":
        return _stamp(msg.image_header)  # the camera image's stamp, as the adapter reads it
    return _stamp(msg.header)


def read_with_mcap(path: Path):
    """(header profile, {topic: [(log_time, decoded)]}, schemas, channels) via mcap + mcap_ros2."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    messages = defaultdict(list)
    with open(path, "rb") as stream:
        reader = make_reader(stream, validate_crcs=True, decoder_factories=[DecoderFactory()])
        profile = reader.get_header().profile
        summary = reader.get_summary()
        for _schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            messages[channel.topic].append((message.log_time, decoded))
    return profile, messages, summary


def read_with_rosbags(path: Path):
    """{topic: [(log_time, decoded)]} and {topic: msgtype} via rosbags' AnyReader."""
    from rosbags.highlevel import AnyReader

    messages, types = defaultdict(list), {}
    with AnyReader([path]) as reader:
        for connection in reader.connections:
            types[connection.topic] = connection.msgtype
        for connection, timestamp, raw in reader.messages():
            messages[connection.topic].append((timestamp, reader.deserialize(raw, connection.msgtype)))
    return messages, types


@pytest.fixture(scope="module", params=sorted(COMMITTED))
def committed(request):
    path = BAGS / request.param
    assert path.is_file(), f"{path} is missing: make it with the command in bags/README.md"
    return path, COMMITTED[request.param]


def test_committed_bags_are_small_and_documented():
    readme = (BAGS / "README.md").read_text()
    for name in COMMITTED:
        path = BAGS / name
        assert path.is_file(), f"{path} missing"
        assert path.stat().st_size < MAX_BAG_BYTES, f"{name} is {path.stat().st_size} bytes"
        assert name in readme and "mfpm_make_bag" in readme


def test_committed_bag_reads_back_with_mcap(committed):
    from msg_adapters.inputs import message_type_name
    from msg_adapters.schemas import ros2msg_schema

    path, input_type = committed
    profile, messages, summary = read_with_mcap(path)
    assert profile == "ros2"
    assert set(messages) == {TOPIC_CAMERA_INFO, TOPIC_KEYPOINTS, TOPIC_GT_JOINTS, TOPIC_GT_SMPL}
    types = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert types[TOPIC_KEYPOINTS] == message_type_name(input_type)
    for channel in summary.channels.values():
        schema = summary.schemas[channel.schema_id]
        assert channel.message_encoding == "cdr" and schema.encoding == "ros2msg"
        assert "offered_qos_profiles" in channel.metadata
        # The schema is the project's one definition of the type, as rosbag2 would embed it.
        assert schema.data.decode() == ros2msg_schema(schema.name)
    # The summary's counts are the messages actually there.
    counted = Counter({t: len(v) for t, v in messages.items()})
    by_channel = summary.statistics.channel_message_counts
    assert counted == Counter({summary.channels[c].topic: n for c, n in by_channel.items()})

    # One log time per frame, shared by camera info, ground truth and (if present) keypoints.
    frame_times = [t for t, _ in messages[TOPIC_CAMERA_INFO]]
    assert len(frame_times) > 0 and frame_times == sorted(set(frame_times))
    for topic in FRAME_TOPICS:
        assert [t for t, _ in messages[topic]] == frame_times, topic
    for topic in (TOPIC_CAMERA_INFO, TOPIC_GT_JOINTS):
        assert all(_stamp(m.header) == t for t, m in messages[topic]), topic
    keypoint_times = [t for t, _ in messages[TOPIC_KEYPOINTS]]
    assert set(keypoint_times) <= set(frame_times)
    if input_type != "hri_skeleton2d":   # hri: no message while nobody is visible
        assert keypoint_times == frame_times
    for t, m in messages[TOPIC_KEYPOINTS]:
        stamp = _keypoint_stamp(input_type, m)
        assert stamp is None or stamp == t
    # Ground truth: 25 joints and 85 SMPL values per person, the same people in both.
    for (_, joints), (_, smpl) in zip(messages[TOPIC_GT_JOINTS], messages[TOPIC_GT_SMPL]):
        assert len(joints.poses) % 25 == 0
        assert len(smpl.data) == 85 * (len(joints.poses) // 25)
        assert [d.label for d in smpl.layout.dim] == ["person", "param"]


def test_committed_bag_reads_back_with_rosbags(committed):
    path, input_type = committed
    _, by_mcap, summary = read_with_mcap(path)
    by_rosbags, types = read_with_rosbags(path)
    assert types == {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert {t: len(v) for t, v in by_rosbags.items()} == {t: len(v) for t, v in by_mcap.items()}
    for topic in by_mcap:
        assert [t for t, _ in by_rosbags[topic]] == [t for t, _ in by_mcap[topic]], topic
    for (t, joints), (_, ours) in zip(by_rosbags[TOPIC_GT_JOINTS], by_mcap[TOPIC_GT_JOINTS]):
        assert _stamp(joints.header) == t
        theirs = np.array([[p.position.x, p.position.y, p.position.z] for p in joints.poses])
        mine = np.array([[p.position.x, p.position.y, p.position.z] for p in ours.poses])
        assert np.array_equal(theirs.reshape(-1, 3), mine.reshape(-1, 3))
    for (_, theirs), (_, ours) in zip(by_rosbags[TOPIC_CAMERA_INFO], by_mcap[TOPIC_CAMERA_INFO]):
        assert list(theirs.k) == list(ours.k) and theirs.width == ours.width


def test_demo_bag_holds_the_demo():
    """One person walking from the start, a second entering later; ~10 s of BODY_25 at 30 Hz."""
    bag = open_bag(BAGS / "demo.mcap")
    assert bag.topics[TOPIC_KEYPOINTS].type_name == "std_msgs/msg/Float32MultiArray"
    times = [m.log_time_ns for m in bag.messages([TOPIC_KEYPOINTS], decode=None)]
    assert 9.5 <= (times[-1] - times[0]) * 1e-9 <= 10.5
    assert np.allclose(np.diff(times) * 1e-9, 1 / 30, atol=1e-6)
    people = []
    for m in bag.messages([TOPIC_KEYPOINTS]):
        sizes = [d.size for d in m.msg.layout.dim]
        assert sizes[1:] == [25, 3]
        people.append(sizes[0])
    assert people[0] == 1 and max(people) == 2
    first_two = people.index(2)
    assert 0 < first_two < len(people) - 30 and min(people[first_two:]) >= 1


@pytest.mark.parametrize("input_type", ["float32_multiarray", "pose_array", "yolo",
                                        "hri_skeleton2d", "openpose_ros", "openpose_ros2"])
def test_make_bag_messages_carry_the_synth_sequence(tmp_path, input_type):
    """What the adapter reads back from each /keypoints message is the generator's frame."""
    from msg_adapters.inputs import to_frame
    from mfpm_ros.bags.make_bag import check_layout
    from mfpm_ros.bench.synth import make_sequence

    people = 1 if input_type == "hri_skeleton2d" else 2
    out = tmp_path / f"{input_type}.mcap"
    start_ns = 1_000_000_000_123
    make_bag(str(out), sequence="Walking", people=people, seconds=0.5, input_type=input_type,
             seed=3, start_ns=start_ns)
    seq = make_sequence("Walking", people=people, seconds=0.5, layout=check_layout(input_type, None),
                        seed=3, start_ns=start_ns)
    bag = open_bag(out)
    frames = {f.stamp_ns: f for f in seq.frames}
    size = (seq.fit_camera.width, seq.fit_camera.height)
    seen = 0
    for m in bag.messages([TOPIC_KEYPOINTS]):
        frame = frames[m.log_time_ns]
        got = to_frame(input_type, m.msg, image_size=size)
        assert got.stamp_ns in (None, m.log_time_ns)
        want = frame.keypoints.copy()
        if input_type == "yolo":
            want[want[..., 2] < YOLO_KEYPOINT_THRESHOLD] = 0.0     # sparse above the threshold
            assert got.track_ids == frame.track_ids
        # float32 on the wire (Float32MultiArray, Skeleton2D's normalised coordinates).
        assert np.allclose(got.keypoints, want, atol=2e-3, rtol=1e-6)
        seen += 1
    assert seen == len(seq.frames)
    for m in bag.messages([TOPIC_GT_JOINTS]):
        joints = np.array([[p.position.x, p.position.y, p.position.z] for p in m.msg.poses])
        assert np.array_equal(joints.reshape(-1, 25, 3), frames[m.log_time_ns].joints3d)
    for m in bag.messages([TOPIC_GT_SMPL]):
        smpl = np.asarray(m.msg.data, dtype=np.float32).reshape(-1, 85)
        assert np.array_equal(smpl, frames[m.log_time_ns].smpl.astype(np.float32))
    for m in bag.messages([TOPIC_CAMERA_INFO]):
        assert m.msg.k[0] == seq.fit_camera.fx and m.msg.width == seq.fit_camera.width


def test_make_bag_is_reproducible(tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    for path in (a, b):
        make_bag(str(path), sequence="demo", seconds=0.5)
    assert a.read_bytes() == b.read_bytes()


@pytest.mark.parametrize("arguments, problem", [
    (["--input-type", "hri_skeleton2d", "--people", "2"], "one person"),
    (["--input-type", "yolo", "--layout", "body25"], "coco17"),
    (["--input-type", "no_such_type"], "not one of"),
    (["--sequence", "no_such_sequence"], "no_such_sequence"),
])
def test_make_bag_refuses_inconsistent_options(tmp_path, arguments, problem):
    out = tmp_path / "x.mcap"
    command = [sys.executable, "-m", "mfpm_ros.bags.make_bag", "--sequence", "Walking", "--seconds",
               "0.2", "-o", str(out)] + arguments
    done = subprocess.run(command, capture_output=True, text=True, cwd=REPO, timeout=300)
    assert done.returncode == 1, done.stderr
    assert problem in done.stderr and "Traceback" not in done.stderr
    assert list(tmp_path.iterdir()) == []


def test_writer_encodes_objects_dicts_and_bytes_alike(tmp_path):
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float32MultiArray, MultiArrayDimension

    msg = Float32MultiArray(data=[1.0, 2.5, -3.0])
    msg.layout.dim = [MultiArrayDimension(label="person", size=1, stride=3)]
    as_dict = {"layout": {"dim": [{"label": "person", "size": 1, "stride": 3}], "data_offset": 0},
               "data": [1.0, 2.5, -3.0]}
    path = tmp_path / "w.mcap"
    with BagWriter(path) as writer:
        writer.write("/a", msg, 10, "std_msgs/Float32MultiArray")   # short type names accepted
        writer.write("/a", as_dict, 20)
        writer.write("/a", serialize_message(msg), 30)
    with BagWriter(tmp_path / "d.mcap", deterministic=True) as writer:
        writer.write("/a", msg, 10, "std_msgs/msg/Float32MultiArray")
    got = list(open_bag(path).messages())
    assert [m.log_time_ns for m in got] == [10, 20, 30]
    assert all(m.msg == msg and m.type_name == "std_msgs/msg/Float32MultiArray" for m in got)
    # Same bytes, up to rclpy's uninitialised alignment padding (the deterministic writer
    # zeroes it): equal length, equal decoded message.
    assert len({len(m.raw) for m in got}) == 1
    assert list(open_bag(tmp_path / "d.mcap").messages())[0].raw == got[1].raw


def test_writer_leaves_nothing_behind_on_error(tmp_path):
    path = tmp_path / "out.mcap"
    with pytest.raises(RuntimeError):
        with BagWriter(path) as writer:
            writer.write("/a", {"data": [1.0]}, 1, "std_msgs/msg/Float32MultiArray")
            raise RuntimeError("stop")
    assert list(tmp_path.iterdir()) == []
    writer = BagWriter(path)
    writer.write("/a", {"data": [1.0]}, 1, "std_msgs/msg/Float32MultiArray")
    writer.abort()
    assert list(tmp_path.iterdir()) == []
    path.write_bytes(b"previous")
    with pytest.raises(RuntimeError):
        with BagWriter(path) as writer:
            raise RuntimeError("stop")
    assert path.read_bytes() == b"previous"      # an older file is not clobbered by a failure


def test_writer_refuses_a_second_type_on_a_topic(tmp_path):
    with BagWriter(tmp_path / "t.mcap") as writer:
        writer.add_topic("/a", "std_msgs/msg/Float32MultiArray")
        with pytest.raises(ValueError, match="already has type"):
            writer.add_topic("/a", "geometry_msgs/msg/PoseArray")


def test_open_bag_lists_topics_when_one_is_missing():
    bag = open_bag(BAGS / "demo.mcap")
    with pytest.raises(BagError) as error:
        bag.require_topics(["/nope"])
    text = str(error.value)
    assert "/nope" in text and "/keypoints (std_msgs/msg/Float32MultiArray)" in text
    assert str(BAGS / "demo.mcap") in text


def _readme_commands() -> dict[str, list[str]]:
    """bags/README.md's mfpm_make_bag command lines, by the file they write."""
    import shlex

    commands = {}
    for line in (BAGS / "README.md").read_text().splitlines():
        if line.startswith("mfpm_make_bag "):
            words = shlex.split(line)[1:]
            commands[Path(words[words.index("-o") + 1]).name] = words
    return commands


def _numbers(msg) -> np.ndarray:
    """Every number in a decoded message, flattened (field order), for a tolerant comparison."""
    values = []

    def walk(value):
        if hasattr(value, "get_fields_and_field_types"):
            for name in value.get_fields_and_field_types():
                walk(getattr(value, name))
        elif hasattr(value, "__slots__") and not isinstance(value, (str, bytes)):
            for name in value.__slots__:
                walk(getattr(value, name))
        elif isinstance(value, (list, tuple)) or hasattr(value, "tolist"):
            for item in (value.tolist() if hasattr(value, "tolist") else value):
                walk(item)
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            values.append(float(value))
    walk(msg)
    return np.asarray(values)


def test_readme_commands_remake_the_committed_bags(tmp_path):
    """The commands in bags/README.md, run again, give the committed bags: same topics, times
    and structure, numbers equal to float noise (another CPU may round the last bit of a
    torch/BLAS result differently). Fails when the generator changed: rerun the commands."""
    from mfpm_ros.bags.make_bag import main

    commands = _readme_commands()
    assert set(commands) == set(COMMITTED)
    for name, words in commands.items():
        fresh = tmp_path / name
        words = list(words)
        words[words.index("-o") + 1] = str(fresh)
        assert main(words) == 0
        old, new = open_bag(BAGS / name), open_bag(fresh)
        assert {t: i.message_count for t, i in old.topics.items()} == \
               {t: i.message_count for t, i in new.topics.items()}, name
        for a, b in zip(old.messages(), new.messages()):
            assert (a.topic, a.log_time_ns) == (b.topic, b.log_time_ns), name
            x, y = _numbers(a.msg), _numbers(b.msg)
            assert x.shape == y.shape and np.allclose(x, y, rtol=1e-6, atol=1e-4), \
                f"{name} {a.topic} at {a.log_time_ns}: regenerate with bags/README.md's command"
