"""Property-based tests of every input adapter.

For random messages of every input type, with random sizes and layouts, NaN/inf, negative or >1
confidences, huge coordinates, keypoint counts matching no layout, empty arrays, missing or extra
layout.dim entries and fields replaced by values of the wrong kind, `to_frame` either
- converts, and then the keypoints are finite float64 (P, K, 3) with K the layout's size and
  confidences in [0, 1], or
- raises AdapterError whose text starts with the path of a field of that message type
  (or of the layout / image_size argument).
Nothing else may escape. Messages whose fields have valid types are also sent through a real
MCAP file (and, for standard types, built as rclpy messages): every source must give the same
outcome as the plain duck-typed object.
"""
from __future__ import annotations

import copy
import math
import re

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from msg_adapters.inputs import LAYOUT_SIZES, AdapterError, KeypointFrame, message_type_name, to_frame
from test_adapters import (as_namespace, float32_multiarray_rclpy, mcap_round_trip,
                           pose_array_rclpy)

FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
ROUND_TRIP = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# Top-level fields each message type has; an error must name a path under one of them.
TOP_FIELDS = {
    "float32_multiarray": {"layout", "data"},
    "pose_array": {"header", "poses"},
    "yolo": {"header", "detections"},
    "hri_skeleton2d": {"header", "skeleton"},
    "openpose_ros": {"header", "image_header", "human_list"},
    "openpose_ros2": {"header", "pose_key_points_list"},
}
ARGUMENTS = {"layout argument", "image_size argument"}
PATH = re.compile(r"^[a-z_]+(\[\d+\]|\.[a-z_]+)*$")


def check(input_type: str, message, **arguments) -> tuple:
    """The property. Returns a comparable outcome: ('error', field) or ('frame', ...)."""
    try:
        frame = to_frame(input_type, message, **arguments)
    except AdapterError as error:
        field = error.field
        assert str(error).startswith(f"{field}: ") and error.problem, str(error)
        if field not in ARGUMENTS:
            assert PATH.match(field), str(error)
            root = re.match(r"[a-z_]+", field).group(0)
            assert root in TOP_FIELDS[input_type], str(error)
        # --hypothesis-show-statistics lists how often each field was blamed
        event(f"error {re.sub(r'[0-9]+', 'N', field)}")
        return ("error", field)
    assert isinstance(frame, KeypointFrame)
    keypoints = frame.keypoints
    event(f"converted {frame.layout}, {'some' if len(keypoints) else 'no'} people")
    assert isinstance(keypoints, np.ndarray) and keypoints.dtype == np.float64
    assert keypoints.ndim == 3 and keypoints.shape[1:] == (LAYOUT_SIZES[frame.layout], 3)
    assert np.isfinite(keypoints).all()
    assert ((keypoints[..., 2] >= 0) & (keypoints[..., 2] <= 1)).all()
    assert frame.stamp_ns is None or isinstance(frame.stamp_ns, int)
    assert frame.frame_id is None or isinstance(frame.frame_id, str)
    if frame.track_ids is not None:
        assert len(frame.track_ids) == len(keypoints)
        assert all(isinstance(t, str) and t for t in frame.track_ids)
    return ("frame", frame.layout, frame.stamp_ns, frame.frame_id, frame.track_ids,
            keypoints.tobytes())


# ---------------------------------------------------------------------------------------------
# Value strategies.

# Any float, NaN and +-inf included; "wide" covers float64-only magnitudes.
wide_floats = st.floats(allow_nan=True, allow_infinity=True)
f32_floats = st.floats(allow_nan=True, allow_infinity=True, width=32)
confidences = st.one_of(st.floats(-2, 3), st.sampled_from([0.0, 1.0, -0.0, 1e-6, math.nan, math.inf]))
pixels = st.one_of(st.floats(-100, 4000), wide_floats, st.sampled_from([1e6, -1e6, 1e9, 1e30]))
pixels32 = st.one_of(st.floats(-128, 4096, width=32), f32_floats)
hostile = st.one_of(st.none(), st.text(max_size=3), st.booleans(), st.integers(-2**70, 2**70),
                    st.lists(st.integers(0, 3), max_size=2), st.builds(dict), wide_floats)


def mostly(usual, unusual, unusual_percent: int = 20):
    """`usual` most of the time, `unusual` about unusual_percent % of draws, so that most
    messages get far enough to reach the conversion code and some are hostile at each step."""
    # 0, the value hypothesis shrinks towards, is a usual draw: failures shrink to plain messages
    return st.integers(0, 99).flatmap(lambda roll: unusual if roll >= 100 - unusual_percent else usual)


layouts = mostly(st.sampled_from([None, "auto", "body25", "coco17", "coco18"]),
                 st.sampled_from(["", "mpii", 25, None]), 10)
counts = mostly(st.sampled_from([17, 18, 25]), st.integers(0, 30))


def stamps(valid_only: bool = False):
    """Header dicts; with valid_only the values fit builtin_interfaces/Time's types (so they can
    be encoded into an MCAP), though they may still be out of the adapter's range."""
    sec = st.integers(-2**31, 2**31 - 1)
    nanosec = mostly(st.integers(0, 999_999_999), st.integers(0, 2**32 - 1), 10)
    frame_id = st.text(max_size=8)
    if not valid_only:
        sec = mostly(sec, st.one_of(st.integers(-2**40, 2**40), wide_floats, hostile), 5)
        nanosec = mostly(nanosec, st.one_of(st.integers(-5, 2**33), wide_floats, hostile), 5)
        frame_id = mostly(frame_id, hostile, 5)
    return st.fixed_dictionaries({"stamp": st.fixed_dictionaries({"sec": sec, "nanosec": nanosec}),
                                  "frame_id": frame_id})


@st.composite
def corrupted(draw, message: dict):
    """The message with one randomly chosen field (at any depth) replaced by a hostile value or
    removed; {} becomes an object without any of the expected fields."""
    message = copy.deepcopy(message)   # never mutate a value hypothesis may replay
    paths = []

    def walk(node, path):
        if isinstance(node, dict):
            for key, value in node.items():
                paths.append(path + (key,))
                walk(value, path + (key,))
        elif isinstance(node, list):
            for i, value in enumerate(node[:4]):
                paths.append(path + (i,))
                walk(value, path + (i,))

    walk(message, ())
    if not paths:
        return message
    path = draw(st.sampled_from(paths))
    parent = message
    for key in path[:-1]:
        parent = parent[key]
    if isinstance(parent, dict) and draw(st.booleans()):
        del parent[path[-1]]
    else:
        parent[path[-1]] = draw(hostile)
    return message


def maybe_corrupted(message_strategy):
    """Mostly well-typed messages, about 30 % with one field corrupted."""
    return message_strategy.flatmap(
        lambda m: mostly(st.just(m), corrupted(m), 30))


# ---------------------------------------------------------------------------------------------
# Message strategies (nested dicts, field names of the real types).

@st.composite
def float32_multiarrays(draw, valid_only: bool = False):
    people = draw(st.integers(0, 3))
    count = draw(counts)
    channels = draw(mostly(st.just(3), st.sampled_from([0, 2, 4]), 10))
    point_stride = draw(st.sampled_from(["dense", "padded", "zero", "random"]))
    if point_stride == "dense":
        strides = [people * count * channels, count * channels, channels]
    elif point_stride == "padded":
        extra = draw(st.integers(1, 3))
        strides = [people * count * (channels + extra), count * (channels + extra), channels + extra]
    elif point_stride == "zero":
        strides = [0, 0, 0]
    else:
        strides = [draw(st.integers(0, 200)) for _ in range(3)]
    labels = draw(mostly(st.sampled_from([("person", "keypoint", "channel"), ("", "", "")]),
                         st.sampled_from([("keypoint", "person", "channel"), ("a", "b", "c")]), 10))
    dims = [{"label": label, "size": size, "stride": stride}
            for label, size, stride in zip(labels, [people, count, channels], strides)]
    # missing or extra layout.dim entries
    shape_change = draw(mostly(st.just("keep"), st.sampled_from(["drop", "extra", "none"]), 15))
    if shape_change == "drop":
        dims.pop(draw(st.integers(0, 2)))
    elif shape_change == "extra":
        dims.append({"label": "extra", "size": draw(st.integers(0, 4)), "stride": draw(st.integers(0, 4))})
    elif shape_change == "none":
        dims = []
    offset = draw(mostly(st.just(0), st.sampled_from([1, 5]), 30))
    needed = offset + max(people, 0) * max(strides[1], count * channels)
    length = draw(mostly(st.just(needed), st.sampled_from([max(needed - 1, 0), needed + 1, 0]), 15))
    values = st.one_of(pixels32, confidences.map(lambda c: float(np.float32(c))))
    data = draw(st.lists(values, min_size=length, max_size=length))
    return {"layout": {"dim": dims, "data_offset": offset}, "data": data}


@st.composite
def pose_arrays(draw, valid_only: bool = False):
    total = draw(mostly(st.sampled_from([17, 18, 25, 34, 36, 50, 75]),
                        st.one_of(st.sampled_from([0, 306, 450]), st.integers(0, 60)), 30))
    values = draw(st.lists(st.tuples(pixels, pixels, confidences), min_size=total, max_size=total))
    poses = [{"position": {"x": x, "y": y, "z": c}, "orientation": {"w": 1.0}} for x, y, c in values]
    return {"header": draw(stamps(valid_only)), "poses": poses}


@st.composite
def yolo_arrays(draw, valid_only: bool = False):
    detections = []
    for _ in range(draw(st.integers(0, 3))):
        # yolo_ros sends each id at most once, in any order; sometimes add a bad or repeated id
        ids = draw(st.lists(st.integers(1, 17), unique=True, max_size=17))
        if ids and draw(st.integers(0, 9)) == 0:
            ids.insert(draw(st.integers(0, len(ids))),
                       draw(st.one_of(st.sampled_from(ids), st.integers(-2, 20))))
        points = [{"id": number, "point": {"x": draw(pixels), "y": draw(pixels)},
                   "score": draw(confidences)} for number in ids]
        detections.append({"id": draw(st.sampled_from(["", "1", "2", "person-7"])),
                           "keypoints": {"data": points}})
    return {"header": draw(stamps(valid_only)), "detections": detections}


@st.composite
def hri_skeletons(draw, valid_only: bool = False):
    size = draw(mostly(st.just(18), st.sampled_from([0, 17, 19]), 10))
    normalised = st.one_of(st.floats(-0.25, 1.25, width=32), f32_floats)
    skeleton = [{"x": draw(normalised), "y": draw(normalised),
                 "c": draw(confidences.map(lambda c: float(np.float32(c))))} for _ in range(size)]
    return {"header": draw(stamps(valid_only)), "skeleton": skeleton}


@st.composite
def openpose_ros_lists(draw, valid_only: bool = False):
    humans = []
    for _ in range(draw(st.integers(0, 3))):
        size = draw(mostly(st.just(25), st.sampled_from([0, 24, 26]), 10))
        humans.append({"body_key_points_with_prob": [
            {"x": draw(pixels), "y": draw(pixels), "prob": draw(confidences)} for _ in range(size)]})
    return {"header": draw(stamps(valid_only)), "image_header": draw(stamps(valid_only)),
            "num_humans": draw(st.integers(0, 5)), "human_list": humans}


@st.composite
def openpose_ros2_lists(draw, valid_only: bool = False):
    people = []
    for _ in range(draw(st.integers(0, 3))):
        size = draw(mostly(st.sampled_from([25, 18]), st.sampled_from([0, 17]), 10))
        people.append({"pose_key_points": [
            {"x": draw(pixels32), "y": draw(pixels32),
             "score": draw(confidences.map(lambda c: float(np.float32(c))))} for _ in range(size)]})
    return {"header": draw(stamps(valid_only)), "pose_key_points_list": people}


image_sizes = mostly(st.tuples(st.floats(1, 8000), st.floats(1, 8000)),
                     st.one_of(st.none(), st.tuples(wide_floats, wide_floats), hostile), 15)


# ---------------------------------------------------------------------------------------------
# Properties on duck-typed objects (any value, any structure).

@FUZZ
@given(maybe_corrupted(float32_multiarrays()), layouts)
def test_float32_multiarray(message, layout):
    check("float32_multiarray", as_namespace(message), layout=layout)


@FUZZ
@given(maybe_corrupted(pose_arrays()), layouts)
def test_pose_array(message, layout):
    check("pose_array", as_namespace(message), layout=layout)


@FUZZ
@given(maybe_corrupted(yolo_arrays()), layouts)
def test_yolo(message, layout):
    check("yolo", as_namespace(message), layout=layout)


@FUZZ
@given(maybe_corrupted(hri_skeletons()), image_sizes)
def test_hri_skeleton2d(message, image_size):
    check("hri_skeleton2d", as_namespace(message), image_size=image_size)


@FUZZ
@given(maybe_corrupted(openpose_ros_lists()))
def test_openpose_ros(message):
    check("openpose_ros", as_namespace(message))


@FUZZ
@given(maybe_corrupted(openpose_ros2_lists()))
def test_openpose_ros2(message):
    check("openpose_ros2", as_namespace(message))


@FUZZ
@given(st.sampled_from(["float32_multiarray", "pose_array", "yolo", "hri_skeleton2d",
                        "openpose_ros", "openpose_ros2"]), hostile)
def test_not_a_message_at_all(input_type, message):
    check(input_type, message, image_size=(640, 480))


# ---------------------------------------------------------------------------------------------
# The same outcome from every source: plain object, MCAP round trip, rclpy message.

def same_outcome_from_every_source(input_type: str, message: dict, rclpy_builder=None, **arguments):
    expected = check(input_type, as_namespace(message), **arguments)
    decoded = mcap_round_trip(message_type_name(input_type), message)
    assert check(input_type, decoded, **arguments) == expected
    if rclpy_builder is not None:
        assert check(input_type, rclpy_builder(message), **arguments) == expected


def _valid_multiarray(message: dict) -> bool:
    """Only sizes/strides that fit uint32 and dims that exist can be encoded."""
    return all(0 <= d["size"] < 2**32 and 0 <= d["stride"] < 2**32 for d in message["layout"]["dim"])


@ROUND_TRIP
@given(float32_multiarrays(valid_only=True).filter(_valid_multiarray), layouts)
def test_float32_multiarray_sources_agree(message, layout):
    same_outcome_from_every_source("float32_multiarray", message, float32_multiarray_rclpy,
                                   layout=layout)


@ROUND_TRIP
@given(pose_arrays(valid_only=True), layouts)
def test_pose_array_sources_agree(message, layout):
    same_outcome_from_every_source("pose_array", message, pose_array_rclpy, layout=layout)


@ROUND_TRIP
@given(yolo_arrays(valid_only=True))
def test_yolo_sources_agree(message):
    same_outcome_from_every_source("yolo", message)


@ROUND_TRIP
@given(hri_skeletons(valid_only=True).filter(lambda m: len(m["skeleton"]) == 18))
def test_hri_skeleton2d_sources_agree(message):
    # skeleton is a fixed array of 18 in the schema: other lengths cannot be encoded
    same_outcome_from_every_source("hri_skeleton2d", message, image_size=(1920, 1080))


@ROUND_TRIP
@given(openpose_ros_lists(valid_only=True).filter(
    lambda m: all(len(h["body_key_points_with_prob"]) == 25 for h in m["human_list"])))
def test_openpose_ros_sources_agree(message):
    blank = {"x": 0.0, "y": 0.0, "prob": 0.0}
    for human in message["human_list"]:   # fixed-size arrays the adapter does not read
        human.update(face_key_points_with_prob=[blank] * 70,
                     right_hand_key_points_with_prob=[blank] * 21,
                     left_hand_key_points_with_prob=[blank] * 21)
    same_outcome_from_every_source("openpose_ros", message)


@ROUND_TRIP
@given(openpose_ros2_lists(valid_only=True))
def test_openpose_ros2_sources_agree(message):
    same_outcome_from_every_source("openpose_ros2", message)
