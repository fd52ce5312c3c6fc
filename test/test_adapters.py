"""Input adapters on every supported message type, each built four ways: as a plain object with
the fields (duck typing), as an rclpy message (standard types), decoded from a real MCAP file by
mcap_ros2, and decoded from the same kind of file by rosbags. Third-party messages are written
with the verbatim .msg schemas in msg_adapters/third_party_msgs.

Each test starts from known keypoints (P, K, 3) in our layout order, encodes them the way the
message type's publishers do (1-based sparse ids, normalised coordinates, the hri index order,
...) and checks that the adapter gives the same keypoints back."""
from __future__ import annotations

import io
import pickle
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from geometry_msgs.msg import Point, Pose, PoseArray
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer
from rclpy.serialization import serialize_message
from std_msgs.msg import Float32MultiArray, MultiArrayDimension

from msg_adapters import inputs
from msg_adapters.inputs import (COCO18_NAMES, INPUT_TYPES, LAYOUT_SIZES, AdapterError,
                                 message_class, message_type_name, to_frame)
from msg_adapters.schemas import THIRD_PARTY_DIR, ros2msg_schema

REPO = Path(__file__).resolve().parents[1]
IMAGE_SIZE = (1280.0, 720.0)
YOLO_THRESHOLD = 0.5   # yolo_ros sends only points at or above this score

# ---------------------------------------------------------------------------------------------
# Message sources. Messages are written as nested dicts (what mcap_ros2's writer takes) and
# turned into the object kind under test.


def as_namespace(value):
    """Nested dicts/lists -> SimpleNamespace objects: the plainest duck-typed message."""
    if isinstance(value, dict):
        return SimpleNamespace(**{k: as_namespace(v) for k, v in value.items()})
    if isinstance(value, list):
        return [as_namespace(v) for v in value]
    return value


def mcap_bytes(type_name: str, messages: list) -> bytes:
    """An MCAP file (bytes) with the messages on /keypoints under the full ros2msg schema.
    rclpy messages are stored as their rclpy CDR bytes (the raw path a recorder takes); dicts
    are encoded by mcap_ros2 from the schema text."""
    buffer = io.BytesIO()
    if all(hasattr(type(m), "_TYPE_SUPPORT") for m in messages):
        writer = McapWriter(buffer)
        writer.start(profile="ros2", library="mfpm_ros tests")
        schema_id = writer.register_schema(type_name, "ros2msg", ros2msg_schema(type_name).encode())
        channel_id = writer.register_channel("/keypoints", "cdr", schema_id)
        for i, message in enumerate(messages):
            writer.add_message(channel_id, log_time=i + 1, publish_time=i + 1,
                               data=serialize_message(message))
        writer.finish()
    else:
        writer = Writer(buffer)
        schema = writer.register_msgdef(type_name, ros2msg_schema(type_name))
        for i, message in enumerate(messages):
            writer.write_message("/keypoints", schema, message, log_time=i + 1)
        writer.finish()
    return buffer.getvalue()


def mcap_round_trip(type_name: str, message):
    """The message after a trip through an MCAP file, decoded by mcap_ros2."""
    reader = make_reader(io.BytesIO(mcap_bytes(type_name, [message])),
                         decoder_factories=[DecoderFactory()])
    decoded = [m for _, _, _, m in reader.iter_decoded_messages()]
    assert len(decoded) == 1
    return decoded[0]


def rosbags_round_trip(type_name: str, message, tmp_path: Path):
    """The message after a trip through an MCAP file, decoded by rosbags (independent reader)."""
    from rosbags.highlevel import AnyReader

    path = tmp_path / "round_trip.mcap"
    path.write_bytes(mcap_bytes(type_name, [message]))
    with AnyReader([path]) as reader:
        decoded = [reader.deserialize(raw, connection.msgtype)
                   for connection, _, raw in reader.messages()]
    assert len(decoded) == 1
    return decoded[0]


def header(stamp_ns: int, frame_id: str) -> dict:
    return {"stamp": {"sec": stamp_ns // 10**9, "nanosec": stamp_ns % 10**9}, "frame_id": frame_id}


# ---------------------------------------------------------------------------------------------
# Encoders: keypoints (P, K, 3) in our layout order -> message dict in the type's convention.


def float32_multiarray_dict(keypoints: np.ndarray, *, point_stride=3, person_padding=0,
                            offset=0, labels=("person", "keypoint", "channel")) -> dict:
    people, count, _ = keypoints.shape
    person_stride = count * point_stride + person_padding
    data = np.full(offset + people * person_stride, -7.0)       # padding holds junk on purpose
    for p in range(people):
        for k in range(count):
            start = offset + p * person_stride + k * point_stride
            data[start:start + 3] = keypoints[p, k]
    dims = [{"label": labels[0], "size": people, "stride": people * person_stride},
            {"label": labels[1], "size": count, "stride": person_stride},
            {"label": labels[2], "size": 3, "stride": point_stride}]
    return {"layout": {"dim": dims, "data_offset": offset}, "data": data.tolist()}


def float32_multiarray_rclpy(message: dict) -> Float32MultiArray:
    out = Float32MultiArray()
    out.layout.dim = [MultiArrayDimension(**d) for d in message["layout"]["dim"]]
    out.layout.data_offset = message["layout"]["data_offset"]
    out.data = message["data"]
    return out


def pose_array_dict(keypoints: np.ndarray, stamp_ns: int, frame_id: str) -> dict:
    poses = [{"position": {"x": x, "y": y, "z": c}, "orientation": {"w": 1.0}}
             for x, y, c in keypoints.reshape(-1, 3).tolist()]
    return {"header": header(stamp_ns, frame_id), "poses": poses}


def pose_array_rclpy(message: dict) -> PoseArray:
    stamp = message["header"]["stamp"]
    out = PoseArray()
    out.header.stamp.sec, out.header.stamp.nanosec = stamp["sec"], stamp["nanosec"]
    out.header.frame_id = message["header"]["frame_id"]
    out.poses = [Pose(position=Point(**p["position"])) for p in message["poses"]]
    return out


def yolo_dict(keypoints: np.ndarray, track_ids: list[str], stamp_ns: int, frame_id: str,
              rng: np.random.Generator) -> dict:
    """yolo_ros: 1-based ids, only points with score >= threshold, in any order."""
    detections = []
    for person, track_id in zip(keypoints, track_ids):
        points = [{"id": k + 1, "point": {"x": x, "y": y}, "score": c}
                  for k, (x, y, c) in enumerate(person.tolist()) if c >= YOLO_THRESHOLD]
        points = [points[i] for i in rng.permutation(len(points))]
        detections.append({"class_id": 0, "class_name": "person", "score": 0.9, "id": track_id,
                           "keypoints": {"data": points}})
    return {"header": header(stamp_ns, frame_id), "detections": detections}


def hri_index_names() -> list[str]:
    """hri_msgs/Skeleton2D index -> our keypoint name, read from the message's own constants
    (`uint8 LEFT_EYE = 14`), independently of the adapter's table."""
    text = (THIRD_PARTY_DIR / "hri_msgs" / "Skeleton2D.msg").read_text()
    constants = {int(i): name.lower() for name, i in re.findall(r"^uint8 (\w+) = (\d+)", text, re.M)}
    assert sorted(constants) == list(range(18))
    return [constants[i] for i in range(18)]


def hri_dict(person: np.ndarray, stamp_ns: int, frame_id: str) -> dict:
    """person: (18, 3) in our coco18 order -> Skeleton2D in hri's index order, normalised."""
    width, height = IMAGE_SIZE
    skeleton = []
    for name in hri_index_names():
        x, y, c = person[COCO18_NAMES.index(name)]
        skeleton.append({"x": x / width, "y": y / height, "c": c})
    return {"header": header(stamp_ns, frame_id), "skeleton": skeleton}


def openpose_ros_dict(keypoints: np.ndarray, stamp_ns: int, frame_id: str, *,
                      image_header: bool = True) -> dict:
    """firephinx/openpose_ros: header = processing time, image_header = the camera image's."""
    blank = {"x": 0.0, "y": 0.0, "prob": 0.0}
    humans = [{
        "num_body_key_points_with_non_zero_prob": int((person[:, 2] > 0).sum()),
        "body_key_points_with_prob": [{"x": x, "y": y, "prob": c} for x, y, c in person.tolist()],
        "face_key_points_with_prob": [blank] * 70,
        "right_hand_key_points_with_prob": [blank] * 21,
        "left_hand_key_points_with_prob": [blank] * 21,
    } for person in keypoints]
    processing = header(stamp_ns + 40_000_000, "")
    return {"header": processing if image_header else header(stamp_ns, frame_id),
            "image_header": header(stamp_ns, frame_id) if image_header else header(0, ""),
            "num_humans": len(humans), "human_list": humans}


def openpose_ros2_dict(keypoints: np.ndarray, stamp_ns: int, frame_id: str) -> dict:
    people = [{"pose_key_points": [{"x": x, "y": y, "score": c} for x, y, c in person.tolist()]}
              for person in keypoints]
    return {"header": header(stamp_ns, frame_id), "pose_key_points_list": people}


def random_keypoints(rng: np.random.Generator, people: int, count: int) -> np.ndarray:
    """(P, K, 3) in-image points; confidences span [0, 1] with some exactly 0 (missing)."""
    keypoints = np.empty((people, count, 3))
    keypoints[..., 0] = rng.uniform(0, IMAGE_SIZE[0], (people, count))
    keypoints[..., 1] = rng.uniform(0, IMAGE_SIZE[1], (people, count))
    keypoints[..., 2] = rng.uniform(0, 1, (people, count))
    missing = rng.random((people, count)) < 0.15
    keypoints[missing] = 0.0
    return keypoints


# ---------------------------------------------------------------------------------------------
# One case per input type: (message dict, expected keypoints, layout, stamp, frame, track ids).

STAMP_NS = 1_734_100_000_123_456_789
FRAME = "camera_optical"


def case(input_type: str, seed: int = 0):
    rng = np.random.default_rng(seed)
    if input_type == "float32_multiarray":
        truth = random_keypoints(rng, 2, 25)
        # float32 data: the expected values are the float32 roundings
        return (float32_multiarray_dict(truth), truth.astype(np.float32).astype(float), "body25",
                None, None, None)
    if input_type == "pose_array":
        truth = random_keypoints(rng, 3, 17)
        return pose_array_dict(truth, STAMP_NS, FRAME), truth, "coco17", STAMP_NS, FRAME, None
    if input_type == "yolo":
        truth = random_keypoints(rng, 2, 17)
        expected = truth.copy()
        expected[expected[..., 2] < YOLO_THRESHOLD] = 0.0   # not sent = missing
        return (yolo_dict(truth, ["4", "11"], STAMP_NS, FRAME, rng), expected, "coco17",
                STAMP_NS, FRAME, ["4", "11"])
    if input_type == "hri_skeleton2d":
        truth = random_keypoints(rng, 1, 18)
        return hri_dict(truth[0], STAMP_NS, FRAME), truth, "coco18", STAMP_NS, FRAME, None
    if input_type == "openpose_ros":
        truth = random_keypoints(rng, 2, 25)
        return openpose_ros_dict(truth, STAMP_NS, FRAME), truth, "body25", STAMP_NS, FRAME, None
    if input_type == "openpose_ros2":
        truth = random_keypoints(rng, 2, 25)
        return (openpose_ros2_dict(truth, STAMP_NS, FRAME), truth.astype(np.float32).astype(float),
                "body25", STAMP_NS, FRAME, None)
    raise AssertionError(input_type)


RCLPY_BUILDERS = {"float32_multiarray": float32_multiarray_rclpy, "pose_array": pose_array_rclpy}


def build(input_type: str, message: dict, source: str, tmp_path: Path):
    type_name = message_type_name(input_type)
    if source == "namespace":
        return as_namespace(message)
    if source == "rclpy":
        return RCLPY_BUILDERS[input_type](message)
    # Standard types go into the file as rclpy CDR bytes (as a recorder writes them), the
    # third-party ones are encoded by mcap_ros2 from the vendored schema.
    stored = RCLPY_BUILDERS[input_type](message) if input_type in RCLPY_BUILDERS else message
    if source == "mcap":
        return mcap_round_trip(type_name, stored)
    if source == "rosbags":
        return rosbags_round_trip(type_name, stored, tmp_path)
    raise AssertionError(source)


SOURCES = [(t, s) for t in INPUT_TYPES for s in ("namespace", "rclpy", "mcap", "rosbags")
           if s != "rclpy" or t in RCLPY_BUILDERS]


@pytest.mark.parametrize("input_type,source", SOURCES)
def test_every_input_type_from_every_source(input_type, source, tmp_path):
    message, expected, layout, stamp_ns, frame_id, track_ids = case(input_type)
    frame = to_frame(input_type, build(input_type, message, source, tmp_path), image_size=IMAGE_SIZE)
    assert frame.layout == layout
    assert frame.keypoints.dtype == np.float64
    assert frame.keypoints.shape == expected.shape
    # hri goes through float32 normalised coordinates: ~1e-4 px; the others are exact or
    # float32-rounded on both sides.
    np.testing.assert_allclose(frame.keypoints, expected, rtol=0, atol=1e-3)
    assert frame.stamp_ns == stamp_ns
    assert frame.frame_id == frame_id
    assert frame.track_ids == track_ids


def test_message_type_names_and_classes():
    assert INPUT_TYPES[:5] == ("float32_multiarray", "pose_array", "yolo", "hri_skeleton2d",
                               "openpose_ros")
    for input_type in INPUT_TYPES:
        package, kind, name = message_type_name(input_type).split("/")
        assert kind == "msg"
        # every type we accept has a schema we can write bags with
        assert ros2msg_schema(message_type_name(input_type))
        try:
            cls = message_class(input_type)
        except AdapterError as error:
            # third-party packages are normally not installed; the error says which is missing
            assert error.field == "input_type" and package in str(error)
        else:
            assert cls.__name__ == name
    assert message_class("float32_multiarray") is Float32MultiArray
    assert message_class("pose_array") is PoseArray
    with pytest.raises(AdapterError, match="^input_type: "):
        message_type_name("kinect")
    with pytest.raises(AdapterError, match="^input_type: "):
        to_frame("kinect", None)


# ---------------------------------------------------------------------------------------------
# std_msgs/Float32MultiArray: layout.dim sizes, strides and data_offset.

def test_float32_multiarray_honours_strides_padding_and_offset():
    truth = random_keypoints(np.random.default_rng(1), 3, 18)
    padded = float32_multiarray_dict(truth, point_stride=4, person_padding=5, offset=7)
    for message in (as_namespace(padded), float32_multiarray_rclpy(padded)):
        frame = to_frame("float32_multiarray", message)
        assert frame.layout == "coco18"
        np.testing.assert_allclose(frame.keypoints, truth, atol=1e-4)


def test_float32_multiarray_zero_strides_mean_dense():
    truth = random_keypoints(np.random.default_rng(2), 2, 17)
    message = float32_multiarray_dict(truth)
    for dim in message["layout"]["dim"]:
        dim["stride"] = 0
    frame = to_frame("float32_multiarray", as_namespace(message))
    np.testing.assert_allclose(frame.keypoints, truth, atol=1e-4)


def test_float32_multiarray_nobody_is_an_empty_frame():
    frame = to_frame("float32_multiarray", as_namespace(float32_multiarray_dict(np.zeros((0, 25, 3)))))
    assert frame.keypoints.shape == (0, 25, 3) and frame.layout == "body25"


@pytest.mark.parametrize("change,field", [
    (lambda m: m["layout"]["dim"].pop(), "layout.dim"),
    (lambda m: m["layout"]["dim"].append({"label": "", "size": 1, "stride": 1}), "layout.dim"),
    (lambda m: m["layout"]["dim"][2].update(size=2), "layout.dim[2].size"),
    (lambda m: m["layout"]["dim"][1].update(size=20), "layout.dim[1].size"),
    (lambda m: m["layout"]["dim"][2].update(stride=2), "layout.dim[2].stride"),
    (lambda m: m["layout"]["dim"][1].update(stride=10), "layout.dim[1].stride"),
    (lambda m: m["layout"]["dim"][0].update(label="keypoint"), "layout.dim[0].label"),
    (lambda m: m["layout"].update(data_offset=4), "data"),
    (lambda m: m["data"].pop(), "data"),
    (lambda m: m["data"].extend([0.0] * 75), "data"),
    (lambda m: m["layout"]["dim"][0].update(size=3), "data"),
    (lambda m: m.update(data=["1.5"] * 150), "data"),
    (lambda m: m["layout"].pop("data_offset"), "layout.data_offset"),
    (lambda m: m["layout"]["dim"][1].pop("size"), "layout.dim[1].size"),
    (lambda m: m["layout"]["dim"][0].update(size=-1), "layout.dim[0].size"),
])
def test_float32_multiarray_errors_name_the_field(change, field):
    message = float32_multiarray_dict(random_keypoints(np.random.default_rng(3), 2, 25))
    change(message)
    with pytest.raises(AdapterError) as error:
        to_frame("float32_multiarray", as_namespace(message))
    assert error.value.field == field, str(error.value)
    assert str(error.value).startswith(field + ": ")


@pytest.mark.parametrize("people,count", [(2, 25), (3, 17), (1, 18)])
def test_numpy_element_strides_get_the_expected_strides_in_the_error(people, count):
    """A publisher that copied numpy's element strides (K*3, 3, 1) is told the std_msgs
    convention, dim[i].stride = product of the sizes of dims i..n-1, with its own values."""
    from std_msgs.msg import Float32MultiArray, MultiArrayDimension

    message = Float32MultiArray(data=[0.5] * (people * count * 3))
    message.layout.dim = [MultiArrayDimension(label="person", size=people, stride=count * 3),
                          MultiArrayDimension(label="keypoint", size=count, stride=3),
                          MultiArrayDimension(label="channel", size=3, stride=1)]
    with pytest.raises(AdapterError) as error:
        to_frame("float32_multiarray", message)
    text = str(error.value)
    assert text.startswith("layout.dim[2].stride: 1 is less than the 3 channels")
    assert "product of the sizes of dims i..n-1" in text
    assert (f"dim[0].stride = {people * count * 3}, dim[1].stride = {count * 3}, "
            f"dim[2].stride = 3") in text
    # A person stride too small for the keypoints says the same.
    message.layout.dim[1].stride, message.layout.dim[2].stride = 3, 3
    with pytest.raises(AdapterError, match=rf"dim\[1\].stride = {count * 3}"):
        to_frame("float32_multiarray", message)
    # The values it names are accepted.
    message.layout.dim[0].stride, message.layout.dim[1].stride = people * count * 3, count * 3
    assert to_frame("float32_multiarray", message).keypoints.shape == (people, count, 3)


def test_layout_argument_must_match_the_count():
    message = as_namespace(float32_multiarray_dict(random_keypoints(np.random.default_rng(4), 1, 25)))
    assert to_frame("float32_multiarray", message, layout="body25").layout == "body25"
    assert to_frame("float32_multiarray", message, layout="auto").layout == "body25"
    with pytest.raises(AdapterError, match=r"^layout\.dim\[1\]\.size: .*coco17"):
        to_frame("float32_multiarray", message, layout="coco17")
    with pytest.raises(AdapterError, match="^layout argument: "):
        to_frame("float32_multiarray", message, layout="mpii")


# ---------------------------------------------------------------------------------------------
# geometry_msgs/PoseArray: K inference.

@pytest.mark.parametrize("poses,layout", [(25, "body25"), (50, "body25"), (17, "coco17"),
                                          (34, "coco17"), (18, "coco18"), (36, "coco18")])
def test_pose_array_infers_the_one_layout_that_divides(poses, layout):
    truth = random_keypoints(np.random.default_rng(poses), 1, poses).reshape(-1, LAYOUT_SIZES[layout], 3)
    frame = to_frame("pose_array", pose_array_rclpy(pose_array_dict(truth, STAMP_NS, FRAME)))
    assert frame.layout == layout and frame.keypoints.shape == truth.shape


@pytest.mark.parametrize("poses", [306, 450, 20, 7])   # 306 = 17*18, 450 = 18*25
def test_pose_array_without_a_unique_layout_is_refused(poses):
    truth = random_keypoints(np.random.default_rng(5), 1, poses)
    message = pose_array_rclpy(pose_array_dict(truth, STAMP_NS, FRAME))
    with pytest.raises(AdapterError, match="^poses: .*set the keypoint layout"):
        to_frame("pose_array", message)


def test_pose_array_with_a_layout_argument():
    truth = random_keypoints(np.random.default_rng(6), 17, 18)    # 306 poses: ambiguous alone
    message = pose_array_rclpy(pose_array_dict(truth, STAMP_NS, FRAME))
    frame = to_frame("pose_array", message, layout="coco18")
    np.testing.assert_allclose(frame.keypoints, truth)
    assert to_frame("pose_array", message, layout="coco17").keypoints.shape == (18, 17, 3)
    with pytest.raises(AdapterError, match="^poses: "):
        to_frame("pose_array", message, layout="body25")
    empty = to_frame("pose_array", pose_array_rclpy(pose_array_dict(np.zeros((0, 25, 3)), 1, "c")),
                     layout="coco17")
    assert empty.keypoints.shape == (0, 17, 3) and empty.layout == "coco17"


def test_pose_array_with_nobody_converts_without_a_layout():
    frame = to_frame("pose_array", pose_array_rclpy(pose_array_dict(np.zeros((0, 25, 3)), 9, "c")))
    assert frame.keypoints.shape == (0, 25, 3) and frame.layout == "body25"
    assert (frame.stamp_ns, frame.frame_id) == (9, "c")


# ---------------------------------------------------------------------------------------------
# Third-party types.

def test_yolo_ids_are_one_based_and_sparse():
    message = {"header": header(5, "cam"), "detections": [{"id": "7", "keypoints": {"data": [
        {"id": 1, "point": {"x": 10.0, "y": 20.0}, "score": 0.9},     # nose
        {"id": 17, "point": {"x": 30.0, "y": 40.0}, "score": 0.6},    # right ankle
    ]}}]}
    frame = to_frame("yolo", mcap_round_trip("yolo_msgs/msg/DetectionArray", message))
    assert frame.keypoints.shape == (1, 17, 3)
    np.testing.assert_array_equal(frame.keypoints[0, 0], [10, 20, 0.9])
    np.testing.assert_array_equal(frame.keypoints[0, 16], [30, 40, 0.6])
    assert (frame.keypoints[0, 1:16] == 0).all()


@pytest.mark.parametrize("bad_id", [0, 18, -1])
def test_yolo_keypoint_id_out_of_range(bad_id):
    message = {"header": header(5, "cam"), "detections": [
        {"id": "", "keypoints": {"data": [{"id": 2, "point": {"x": 1.0, "y": 1.0}, "score": 1.0}]}},
        {"id": "", "keypoints": {"data": [{"id": 3, "point": {"x": 1.0, "y": 1.0}, "score": 1.0},
                                          {"id": bad_id, "point": {"x": 1.0, "y": 1.0}, "score": 1.0}]}}]}
    with pytest.raises(AdapterError) as error:
        to_frame("yolo", mcap_round_trip("yolo_msgs/msg/DetectionArray", message))
    assert error.value.field == "detections[1].keypoints.data[1].id"


def test_yolo_duplicate_keypoint_id():
    point = {"id": 5, "point": {"x": 1.0, "y": 1.0}, "score": 1.0}
    message = {"header": header(5, "cam"), "detections": [{"id": "1", "keypoints": {"data": [point, point]}}]}
    with pytest.raises(AdapterError, match=r"^detections\[0\]\.keypoints\.data\[1\]\.id: .*twice"):
        to_frame("yolo", as_namespace(message))


def test_yolo_track_ids_only_when_complete_and_distinct():
    def message(ids, with_points=(True, True)):
        return as_namespace({"header": header(5, "cam"), "detections": [
            {"id": i, "keypoints": {"data": [{"id": 1, "point": {"x": 1.0, "y": 1.0}, "score": 1.0}]
                                    if has else []}} for i, has in zip(ids, with_points)]})
    assert to_frame("yolo", message(["3", "9"])).track_ids == ["3", "9"]
    assert to_frame("yolo", message(["3", ""])).track_ids is None
    assert to_frame("yolo", message(["3", "3"])).track_ids is None
    # a box without keypoints (non-pose model) is dropped, with its id
    frame = to_frame("yolo", message(["3", "9"], with_points=(False, True)))
    assert frame.keypoints.shape == (1, 17, 3) and frame.track_ids == ["9"]
    nobody = to_frame("yolo", as_namespace({"header": header(5, "cam"), "detections": []}))
    assert nobody.keypoints.shape == (0, 17, 3) and nobody.track_ids is None


def test_hri_left_and_right_follow_the_message_constants():
    # The message's own constants say index 14 is LEFT_EYE (OpenPose's listing says REye).
    names = hri_index_names()
    assert names[14:] == ["left_eye", "right_eye", "left_ear", "right_ear"]
    assert tuple(names) == inputs.HRI_SKELETON2D_NAMES
    skeleton = [{"x": 0.0, "y": 0.0, "c": 0.0} for _ in range(18)]
    skeleton[14] = {"x": 0.25, "y": 0.5, "c": 1.0}       # the hri LEFT_EYE slot
    message = {"header": header(5, "cam"), "skeleton": skeleton}
    frame = to_frame("hri_skeleton2d", mcap_round_trip("hri_msgs/msg/Skeleton2D", message),
                     image_size=(640, 480))
    left_eye = frame.keypoints[0, COCO18_NAMES.index("left_eye")]
    np.testing.assert_allclose(left_eye, [160.0, 240.0, 1.0])
    assert frame.keypoints[0, COCO18_NAMES.index("right_eye"), 2] == 0.0


def test_hri_needs_an_image_size():
    message = as_namespace(case("hri_skeleton2d")[0])
    for bad in (None, (0, 480), (640,), ("640", 480), (float("nan"), 480)):
        with pytest.raises(AdapterError, match="^image_size argument: "):
            to_frame("hri_skeleton2d", message, image_size=bad)
    short = {"header": header(5, "cam"), "skeleton": [{"x": 0.0, "y": 0.0, "c": 0.0}] * 17}
    with pytest.raises(AdapterError, match="^skeleton: "):
        to_frame("hri_skeleton2d", as_namespace(short), image_size=IMAGE_SIZE)


def test_openpose_ros_stamp_comes_from_the_image_header():
    truth = random_keypoints(np.random.default_rng(7), 1, 25)
    frame = to_frame("openpose_ros", as_namespace(openpose_ros_dict(truth, STAMP_NS, FRAME)))
    assert (frame.stamp_ns, frame.frame_id) == (STAMP_NS, FRAME)
    # image_header left empty: fall back to header
    fallback = to_frame("openpose_ros", as_namespace(openpose_ros_dict(truth, STAMP_NS, FRAME,
                                                                        image_header=False)))
    assert (fallback.stamp_ns, fallback.frame_id) == (STAMP_NS, FRAME)
    message = openpose_ros_dict(truth, STAMP_NS, FRAME)
    message["human_list"][0]["body_key_points_with_prob"].pop()
    with pytest.raises(AdapterError, match=r"^human_list\[0\]\.body_key_points_with_prob: "):
        to_frame("openpose_ros", as_namespace(message))


def test_openpose_ros2_body25_and_coco18():
    rng = np.random.default_rng(8)
    coco = random_keypoints(rng, 2, 18)
    frame = to_frame("openpose_ros2", as_namespace(openpose_ros2_dict(coco, 1, "c")))
    assert frame.layout == "coco18"
    np.testing.assert_allclose(frame.keypoints, coco)
    mixed = openpose_ros2_dict(random_keypoints(rng, 2, 25), 1, "c")
    mixed["pose_key_points_list"][1]["pose_key_points"].pop()
    with pytest.raises(AdapterError, match=r"^pose_key_points_list\[1\]\.pose_key_points: "):
        to_frame("openpose_ros2", as_namespace(mixed))


# ---------------------------------------------------------------------------------------------
# Sanitising and headers.

def test_unusable_values_become_missing_points_and_confidence_is_clipped():
    truth = random_keypoints(np.random.default_rng(9), 1, 25)
    truth[0, 0] = [np.nan, 10, 0.9]
    truth[0, 1] = [10, np.inf, 0.9]
    truth[0, 2] = [10, 10, np.nan]
    truth[0, 3] = [1e12, 10, 0.9]      # beyond MAX_ABS_PIXEL
    truth[0, 4] = [10, 10, 7.5]
    truth[0, 5] = [10, 10, -2.0]
    truth[0, 6] = [1e6, -1e6, 0.5]     # large but possible: kept
    message = pose_array_rclpy(pose_array_dict(truth, STAMP_NS, FRAME))
    frame = to_frame("pose_array", message)
    kp = frame.keypoints[0]
    assert (kp[:4] == 0).all()
    np.testing.assert_array_equal(kp[4], [10, 10, 1.0])
    np.testing.assert_array_equal(kp[5], [10, 10, 0.0])
    np.testing.assert_array_equal(kp[6], [1e6, -1e6, 0.5])
    np.testing.assert_array_equal(kp[7:], truth[0, 7:])


@pytest.mark.parametrize("stamp,field", [
    ({"sec": 1, "nanosec": 1_000_000_000}, "header.stamp.nanosec"),
    ({"sec": 1, "nanosec": -1}, "header.stamp.nanosec"),
    ({"sec": float("nan"), "nanosec": 0}, "header.stamp.sec"),
    ({"sec": float("inf"), "nanosec": 0}, "header.stamp.sec"),
    ({"sec": 1.5, "nanosec": 0}, "header.stamp.sec"),
    ({"sec": 2**31, "nanosec": 0}, "header.stamp.sec"),
    ({"sec": "1", "nanosec": 0}, "header.stamp.sec"),
    ({"nanosec": 0}, "header.stamp.sec"),
])
def test_bad_stamps_are_errors(stamp, field):
    message = pose_array_dict(np.zeros((1, 25, 3)), 0, "cam")
    message["header"]["stamp"] = stamp
    with pytest.raises(AdapterError) as error:
        to_frame("pose_array", as_namespace(message))
    assert error.value.field == field


def test_integral_float_stamp_is_accepted():
    message = pose_array_dict(np.zeros((1, 25, 3)), 0, "cam")
    message["header"]["stamp"] = {"sec": 3.0, "nanosec": 5}
    assert to_frame("pose_array", as_namespace(message)).stamp_ns == 3_000_000_005


def test_adapter_error_forms():
    error = AdapterError("poses[3].position.x", "expected a number")
    assert str(error) == "poses[3].position.x: expected a number" and isinstance(error, ValueError)
    single = AdapterError("CameraInfo.k: expected 9 values, got 4")   # a CameraInfoError's text
    assert single.field == "CameraInfo.k"
    copy = pickle.loads(pickle.dumps(error))
    assert (copy.field, copy.problem, str(copy)) == (error.field, error.problem, str(error))


# ---------------------------------------------------------------------------------------------
# Independence and agreement with the rest of the project.

def test_msg_adapters_imports_neither_rclpy_nor_torch():
    for path in (REPO / "msg_adapters").rglob("*.py"):
        assert not re.search(r"^\s*(from|import)\s+(rclpy|torch)\b", path.read_text(), re.M), path
    code = ("import sys, msg_adapters, msg_adapters.inputs, msg_adapters.outputs, msg_adapters.schemas;"
            "bad = [m for m in ('rclpy', 'torch') if m in sys.modules];"
            "sys.exit(f'imported {bad}' if bad else 0)")
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr + result.stdout


def test_layouts_agree_with_mfpm_ros_keypoints():
    keypoints = pytest.importorskip("mfpm_ros.model.keypoints")
    assert {name: len(names) for name, names in keypoints.LAYOUTS.items()
            if name in LAYOUT_SIZES} == LAYOUT_SIZES
    assert tuple(keypoints.LAYOUTS["coco18"]) == COCO18_NAMES
    for name in inputs.HRI_SKELETON2D_NAMES:
        assert name in keypoints.LAYOUTS["coco18"]
    # the marker skeleton (kept in msg_adapters to stay free of torch) is the project's skeleton
    from msg_adapters.outputs import BODY25_BONES
    assert set(BODY25_BONES) == set(keypoints.BODY25_BONES)
