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

from bag_helpers import read_rosbags

REPO = Path(__file__).resolve().parents[1]
BAGS = REPO / "bags"
# Committed bag -> the input type its /keypoints carries.
COMMITTED = {
    "demo.mcap": "float32_multiarray",
    "leave.mcap": "float32_multiarray",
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
    messages, types, _ = read_rosbags(path)
    return {topic: [(t, msg) for t, msg, _ in entries] for topic, entries in messages.items()}, types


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
    assert set(messages) == {TOPIC_CAMERA_INFO, TOPIC_KEYPOINTS, TOPIC_GT_JOINTS, TOPIC_GT_SMPL,
                             "/tf_static"}
    # /tf_static first, once, at the first frame's time, latched like a static broadcaster's.
    [(tf_time, tf_message)] = messages["/tf_static"]
    assert tf_time == messages[TOPIC_CAMERA_INFO][0][0]
    assert [t.child_frame_id for t in tf_message.transforms] == ["camera_link", "camera_optical_frame"]
    tf_channel = next(c for c in summary.channels.values() if c.topic == "/tf_static")
    assert "durability: transient_local" in tf_channel.metadata["offered_qos_profiles"]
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


# BODY_25 from a posed SMPL-format body, written out here rather than taken from the package's
# keypoint maps: OpenPose's limb points are SMPL joints of the same name, its neck and mid-hip
# the midpoints of the shoulders and of the hips, the face and foot points surface landmarks.
SMPL_JOINTS = ("pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
               "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
               "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
               "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hand", "right_hand")
MIDPOINTS = {"neck": ("left_shoulder", "right_shoulder"), "mid_hip": ("left_hip", "right_hip")}


def _body25_from_smplx(model, layer, smpl: np.ndarray) -> np.ndarray:
    """(P,85) SMPL parameters -> (P,25,3) BODY_25 joints by smplx's own SMPL forward."""
    import torch

    from mfpm_ros.model.keypoints import LAYOUTS

    p = torch.as_tensor(smpl, dtype=torch.float64)
    with torch.no_grad():
        out = layer(betas=p[:, :10], global_orient=p[:, 10:13], body_pose=p[:, 13:82],
                    transl=p[:, 82:85])
    joints, vertices = out.joints[:, :24].numpy(), out.vertices.numpy()
    points = []
    for name in LAYOUTS["body25"]:
        if name in MIDPOINTS:
            a, b = (SMPL_JOINTS.index(n) for n in MIDPOINTS[name])
            points.append((joints[:, a] + joints[:, b]) / 2)
        elif name in SMPL_JOINTS:
            points.append(joints[:, SMPL_JOINTS.index(name)])
        else:
            ids, weights = model.landmarks[name]
            points.append(np.einsum("pvc,v->pc", vertices[:, np.asarray(ids)], np.asarray(weights)))
    return np.stack(points, axis=1)


@pytest.fixture(scope="module")
def smplx_open_model():
    import torch

    from mfpm_ros.model.body_model import load_body_model

    model = load_body_model(dtype=torch.float64)
    return model, model.smplx_layer()


def _check_ground_truth(path: Path, input_type: str, model, layer) -> None:
    """The bag's /ground_truth/joints are what its /ground_truth/smpl give under plain smplx,
    and its /keypoints are those joints projected with its /camera_info (plus the detector-like
    noise mfpm_make_bag adds: 5 px at 720 px, outliers, misses, left/right swaps)."""
    from msg_adapters.inputs import to_frame
    from mfpm_ros.model.keypoints import LAYOUTS

    bag = open_bag(path)
    truth = {m.log_time_ns: m.msg for m in bag.messages([TOPIC_GT_JOINTS])}
    smpl = {m.log_time_ns: m.msg for m in bag.messages([TOPIC_GT_SMPL])}
    camera = {m.log_time_ns: m.msg for m in bag.messages([TOPIC_CAMERA_INFO])}
    assert set(truth) == set(smpl) == set(camera) and truth
    times = sorted(truth)
    params = [np.asarray(smpl[t].data, dtype=np.float64).reshape(-1, 85) for t in times]
    recorded = np.concatenate([np.array([[q.position.x, q.position.y, q.position.z]
                                         for q in truth[t].poses]).reshape(-1, 25, 3) for t in times])
    # All people of all frames through smplx at once.
    recomputed = _body25_from_smplx(model, layer, np.concatenate(params))
    # The parameters travel as float32: their rounding moves a joint by micrometres.
    np.testing.assert_allclose(recorded, recomputed, atol=2e-5)
    first = dict(zip(times, np.cumsum([0] + [len(p) for p in params[:-1]])))
    count = {t: len(p) for t, p in zip(times, params)}
    errors, radial = [], []
    for m in bag.messages([TOPIC_KEYPOINTS]):
        t = m.log_time_ns
        if not count[t]:
            continue
        people = recomputed[first[t]:first[t] + count[t]]
        k = np.asarray(camera[t].k).reshape(3, 3)
        frame = to_frame(input_type, m.msg, image_size=(camera[t].width, camera[t].height))
        rows = [LAYOUTS["body25"].index(n) for n in LAYOUTS[frame.layout]]
        projected = np.einsum("ij,pkj->pki", k, people[:, rows])
        uv = projected[..., :2] / projected[..., 2:]
        # Each detected person is one of the true people (yolo/hri may carry fewer people).
        centre = k[:2, 2]
        for person in frame.keypoints:
            seen = person[:, 2] > 0
            distance = [np.median(np.linalg.norm(person[seen, :2] - p[seen], axis=-1)) for p in uv]
            errors.append(min(distance))
            # How far from the principal point each keypoint is against where the camera puts
            # it: a focal length that is not the keypoints' camera scales all of these alike.
            true = uv[int(np.argmin(distance))]
            far = seen & (np.linalg.norm(true - centre, axis=-1) > 60.0)
            radial += list(np.linalg.norm(person[far, :2] - centre, axis=-1)
                           / np.linalg.norm(true[far] - centre, axis=-1))
    assert errors and radial
    # Median over the people of their median keypoint-to-projection distance: measured 4.1-4.6
    # px on these bags (Gaussian noise of 5 px at 720 px); a wrong camera, person order or
    # joint map gives tens to hundreds.
    assert np.median(errors) < 9.0, np.percentile(errors, [50, 90, 100])
    # The keypoints' scale about the principal point against the projection's: measured within
    # 0.5 % of 1 (the worst: 0.5 s of one person near the centre); a CameraInfo 5 % off the
    # camera that made the keypoints gives 5 %, which the distances above hide in the noise.
    assert abs(np.median(radial) - 1) < 0.01, np.median(radial)


@pytest.mark.parametrize("input_type", ["float32_multiarray", "pose_array", "yolo",
                                        "hri_skeleton2d", "openpose_ros", "openpose_ros2"])
def test_make_bag_ground_truth_recomputed_with_smplx(tmp_path, input_type, smplx_open_model):
    people = 1 if input_type == "hri_skeleton2d" else 2
    out = tmp_path / f"{input_type}.mcap"
    make_bag(str(out), sequence="Walking", people=people, seconds=0.5, input_type=input_type,
             seed=3, start_ns=1_000_000_000_123)
    _check_ground_truth(out, input_type, *smplx_open_model)


def test_committed_bags_ground_truth_recomputed_with_smplx(committed, smplx_open_model):
    path, input_type = committed
    _check_ground_truth(path, input_type, *smplx_open_model)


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
    got = list(open_bag(path).messages())
    assert [m.log_time_ns for m in got] == [10, 20, 30]
    assert all(m.msg == msg and m.type_name == "std_msgs/msg/Float32MultiArray" for m in got)
    # The object and the dict give the same bytes (padding zeroed by both encoders); rclpy's
    # bytes, stored as given, have the same length and decode to the same message.
    assert got[0].raw == got[1].raw
    assert len({len(m.raw) for m in got}) == 1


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


def _numbers(msg, texts: list | None = None) -> np.ndarray:
    """Every number in a decoded message, flattened (field order), for a tolerant comparison;
    its strings (frame ids, labels) go to `texts`, to be compared exactly."""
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
        elif isinstance(value, str) and texts is not None:
            texts.append(value)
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
            texts_a, texts_b = [], []
            x, y = _numbers(a.msg, texts_a), _numbers(b.msg, texts_b)
            assert x.size > 0 and texts_a == texts_b, f"{name} {a.topic} at {a.log_time_ns}"
            assert x.shape == y.shape and np.allclose(x, y, rtol=1e-6, atol=1e-4), \
                f"{name} {a.topic} at {a.log_time_ns}: regenerate with bags/README.md's command"
