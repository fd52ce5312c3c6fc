"""2D keypoint messages -> KeypointFrame, read by field name.

The adapters touch only attributes, so they work the same on rclpy message objects, on the
dynamic classes `mcap_ros2.decoder` builds from a bag's schema, and on any object with the same
field names. Third-party message packages (yolo_msgs, hri_msgs, openpose_ros_msgs,
openpose_ros2_msgs) are never imported here; `message_class` imports one only when a caller asks
for the class (the node needs it to subscribe).

Everything a message can get wrong ends as an `AdapterError` whose text starts with the path of
the offending field (`detections[2].keypoints.data[5].id: ...`); no other exception leaves
`to_frame`. Values that are readable but unusable are sanitised instead of rejected, because a
detector emitting one bad point should not cost the whole frame:
- a point with a non-finite x, y or confidence, or a coordinate beyond +-MAX_ABS_PIXEL, becomes
  a missing point (x = y = confidence = 0);
- confidences are clipped to [0, 1].
"""
from __future__ import annotations

import importlib
import math
import numbers
from dataclasses import dataclass

import numpy as np

# Keypoint counts of the layouts the fitter knows. The names of each layout's points live in
# mfpm_ros/keypoints.py; only the counts are repeated here so msg_adapters needs no torch.
LAYOUT_SIZES: dict[str, int] = {"body25": 25, "coco17": 17, "coco18": 18}

# Our coco18 order: OpenPose's COCO-18 output order (OpenPose doc/output.md), so OpenPose
# detectors' arrays need no reordering. Must equal mfpm_ros.model.keypoints.LAYOUTS['coco18']
# (test_adapters checks it when that module exists).
COCO18_NAMES: tuple[str, ...] = (
    "nose", "neck",
    "right_shoulder", "right_elbow", "right_wrist",
    "left_shoulder", "left_elbow", "left_wrist",
    "right_hip", "right_knee", "right_ankle",
    "left_hip", "left_knee", "left_ankle",
    "right_eye", "left_eye", "right_ear", "left_ear",
)

# hri_msgs/Skeleton2D index -> name, taken from the constants in the message definition itself
# (third_party_msgs/hri_msgs/Skeleton2D.msg): 14 LEFT_EYE, 15 RIGHT_EYE, 16 LEFT_EAR,
# 17 RIGHT_EAR. OpenPose's own listing swaps eyes and ears (14 REye, 15 LEye, 16 REar, 17 LEar);
# we trust the message's constants because they are what ros4hri publishers index by, and map
# by name into our coco18 order, so the two conventions cannot be confused.
HRI_SKELETON2D_NAMES: tuple[str, ...] = (
    "nose", "neck",
    "right_shoulder", "right_elbow", "right_wrist",
    "left_shoulder", "left_elbow", "left_wrist",
    "right_hip", "right_knee", "right_ankle",
    "left_hip", "left_knee", "left_ankle",
    "left_eye", "right_eye", "left_ear", "right_ear",
)
# HRI_TO_COCO18[i] = our coco18 index of hri skeleton point i.
HRI_TO_COCO18: tuple[int, ...] = tuple(COCO18_NAMES.index(name) for name in HRI_SKELETON2D_NAMES)

# No camera has 1e8 pixels across; such a value is garbage, and its square (1e16) still fits
# float32, so the fitter can never overflow on a coordinate that passed here. 1e6 px stays valid
# (the optimiser's own robustness tests use it).
MAX_ABS_PIXEL = 1e8

INPUT_TYPES: tuple[str, ...] = (
    "float32_multiarray", "pose_array", "yolo", "hri_skeleton2d", "openpose_ros", "openpose_ros2",
)

_MESSAGE_TYPES: dict[str, str] = {
    "float32_multiarray": "std_msgs/msg/Float32MultiArray",
    "pose_array": "geometry_msgs/msg/PoseArray",
    "yolo": "yolo_msgs/msg/DetectionArray",
    "hri_skeleton2d": "hri_msgs/msg/Skeleton2D",
    "openpose_ros": "openpose_ros_msgs/msg/OpenPoseHumanList",
    "openpose_ros2": "openpose_ros2_msgs/msg/PoseKeyPointsList",
}

# Labels a Float32MultiArray publisher may put in layout.dim; only used to catch a transposed
# layout (a known label in the wrong place). Empty or other labels are accepted.
_DIM_LABELS = ("person", "keypoint", "channel")


class AdapterError(ValueError):
    """A keypoint message that cannot be converted; the text starts with the field's path.

    `AdapterError(field, problem)` formats "field: problem"; `AdapterError(text)` keeps the text
    and takes the part before the first ': ' as the field. `.field` and `.problem` hold the two.
    """

    def __init__(self, field: str, problem: str | None = None):
        if problem is None:
            text = str(field)
            field, _, problem = text.partition(": ")
        else:
            text = f"{field}: {problem}"
        super().__init__(text)
        self.field = field
        self.problem = problem

    def __reduce__(self):
        return (AdapterError, (self.field, self.problem))


@dataclass
class KeypointFrame:
    """One message's keypoints.

    stamp_ns: header stamp in ns, None when the message has no header (Float32MultiArray:
        the caller stamps it on receipt).
    frame_id: header frame id, None without a header.
    keypoints: (P, K, 3) float64: x px, y px, confidence in [0, 1] (0 = missing); all finite.
    layout: 'body25' | 'coco17' | 'coco18', K = LAYOUT_SIZES[layout].
    track_ids: one string per person from the detector's tracker, or None when it gave none.
    """

    stamp_ns: int | None
    frame_id: str | None
    keypoints: np.ndarray
    layout: str
    track_ids: list[str] | None


def message_type_name(input_type: str) -> str:
    """'yolo' -> 'yolo_msgs/msg/DetectionArray' (the ROS type name to subscribe to / record)."""
    try:
        return _MESSAGE_TYPES[input_type]
    except (KeyError, TypeError):
        raise AdapterError("input_type", f"{input_type!r} is not one of {', '.join(INPUT_TYPES)}") from None


def message_class(input_type: str) -> type:
    """The installed message class for an input type (imports the package only now).

    Raises AdapterError naming input_type when the message package is not installed, which is the
    normal case for third-party types outside a ROS workspace that builds them.
    """
    package, _, name = message_type_name(input_type).split("/")
    try:
        module = importlib.import_module(f"{package}.msg")
        return getattr(module, name)
    except (ImportError, AttributeError) as error:
        raise AdapterError("input_type", f"{input_type!r} needs the {package} message package, "
                                         f"which is not importable here ({error})") from None


def to_frame(input_type: str, msg, *, layout: str | None = None,
             image_size: tuple[float, float] | None = None) -> KeypointFrame:
    """Converts one keypoint message.

    input_type: one of INPUT_TYPES.
    layout: the keypoint layout for messages that do not define one (float32_multiarray,
        pose_array): a layout name, or None / '' / 'auto' to infer it from the keypoint count.
        Messages that define their layout (yolo: coco17, hri_skeleton2d: coco18, openpose_ros:
        body25, openpose_ros2: by count) ignore it, so one node setting fits every input (an
        unknown name is still refused).
    image_size: (width, height) in pixels; needed by hri_skeleton2d, whose coordinates are
        normalised to [0, 1]; ignored by the others.
    Raises AdapterError (field path first) for anything malformed, and nothing else.
    """
    adapter = _ADAPTERS.get(input_type) if isinstance(input_type, str) else None
    if adapter is None:
        raise AdapterError("input_type", f"{input_type!r} is not one of {', '.join(INPUT_TYPES)}")
    requested = _requested_layout(layout)
    try:
        return adapter(msg, requested, image_size)
    except AdapterError:
        raise
    except (AttributeError, TypeError, ValueError, IndexError, KeyError, OverflowError) as error:
        # A backstop: the readers below name the field; this only catches a message shaped so
        # oddly that a helper was bypassed, and still reports rather than crashes.
        raise AdapterError("message", f"unreadable {input_type} message "
                                      f"({type(error).__name__}: {error})") from None


# ---------------------------------------------------------------------------------------------
# Field readers. `path` pieces are strings (attribute names) or ints (indices), formatted only
# when an error is raised, so the happy path pays no string formatting.

def _path(parts: tuple) -> str:
    text = ""
    for part in parts:
        if isinstance(part, int):
            text += f"[{part}]"
        else:
            text += f".{part}" if text else part
    return text


def _attr(obj, name: str, *parent):
    try:
        return getattr(obj, name)
    except AttributeError:
        raise AdapterError(_path(parent + (name,)), "missing field") from None


def _sequence(value, *path):
    """A list-like field (list, tuple, array); strings and mappings are not sequences here."""
    if isinstance(value, (str, bytes, bytearray, dict)) or not hasattr(value, "__getitem__"):
        raise AdapterError(_path(path), f"expected a sequence, got {type(value).__name__}")
    try:
        len(value)
    except TypeError:
        raise AdapterError(_path(path), f"expected a sequence, got {type(value).__name__}") from None
    return value


def _real(value, *path) -> float:
    """A float field; NaN/inf pass (the caller sanitises them), non-numbers do not."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise AdapterError(_path(path), f"expected a number, got {type(value).__name__}")
    try:
        return float(value)
    except (OverflowError, TypeError, ValueError):
        raise AdapterError(_path(path), f"number out of range ({value!r})") from None


def _integer(value, low: int, high: int, *path) -> int:
    """An integer field in [low, high]; an integral float is accepted (duck-typed sources), a
    non-finite or fractional one is not."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise AdapterError(_path(path), f"expected an integer, got {type(value).__name__}")
    if not isinstance(value, numbers.Integral):
        number = float(value)
        if not math.isfinite(number):
            raise AdapterError(_path(path), f"not finite ({number})")
        if not number.is_integer():
            raise AdapterError(_path(path), f"not an integer ({number})")
    integer = int(value)
    if not low <= integer <= high:
        raise AdapterError(_path(path), f"{integer} is outside [{low}, {high}]")
    return integer


def _text(value, *path) -> str:
    if not isinstance(value, str):
        raise AdapterError(_path(path), f"expected a string, got {type(value).__name__}")
    return value


def _number_array(value, *path) -> np.ndarray:
    """A primitive array field (array.array from rclpy, list from mcap) -> (N,) float64."""
    if isinstance(value, (str, bytes, bytearray, dict)):
        raise AdapterError(_path(path), f"expected an array of numbers, got {type(value).__name__}")
    try:
        array = np.asarray(value)
    except (TypeError, ValueError, OverflowError) as error:
        raise AdapterError(_path(path), f"not an array of numbers ({error})") from None
    # Checking the kind (instead of forcing dtype=float) keeps strings and None out: numpy would
    # happily turn '1.5' into 1.5 and None into NaN.
    if array.ndim != 1 or array.dtype.kind not in "biuf":
        raise AdapterError(_path(path), f"expected a flat array of numbers "
                                        f"(got {array.ndim}-d, dtype {array.dtype})")
    return array.astype(np.float64)


def _header(header, *path) -> tuple[int, str]:
    """std_msgs/Header -> (stamp ns, frame id)."""
    stamp = _attr(header, "stamp", *path)
    sec = _integer(_attr(stamp, "sec", *path, "stamp"), -2**31, 2**31 - 1, *path, "stamp", "sec")
    nanosec = _integer(_attr(stamp, "nanosec", *path, "stamp"), 0, 999_999_999,
                       *path, "stamp", "nanosec")
    frame_id = _text(_attr(header, "frame_id", *path), *path, "frame_id")
    return sec * 1_000_000_000 + nanosec, frame_id


def _requested_layout(layout) -> str | None:
    if layout is None or (isinstance(layout, str) and layout in ("", "auto")):
        return None
    if not isinstance(layout, str) or layout not in LAYOUT_SIZES:
        raise AdapterError("layout argument",
                           f"{layout!r} is not one of auto, {', '.join(LAYOUT_SIZES)}")
    return layout


def _layout_for_count(count: int, requested: str | None, *path) -> str:
    """The layout of `count` keypoints per person: the requested one (which must match), else
    the one layout of that size."""
    if requested is not None:
        if LAYOUT_SIZES[requested] != count:
            raise AdapterError(_path(path), f"{count} keypoints per person, but layout "
                                            f"{requested} has {LAYOUT_SIZES[requested]}")
        return requested
    for name, size in LAYOUT_SIZES.items():
        if size == count:
            return name
    raise AdapterError(_path(path), f"{count} keypoints per person matches no layout "
                                    f"({', '.join(f'{n}={s}' for n, s in LAYOUT_SIZES.items())})")


def _sanitise(keypoints: np.ndarray) -> np.ndarray:
    """(P, K, 3) -> the same array, every point finite with confidence in [0, 1]."""
    # abs(NaN) <= bound is False, so one test covers NaN, inf and absurd coordinates.
    usable = np.isfinite(keypoints[..., 2]) & (np.abs(keypoints[..., :2]) <= MAX_ABS_PIXEL).all(axis=-1)
    keypoints[~usable] = 0.0
    np.clip(keypoints[..., 2], 0.0, 1.0, out=keypoints[..., 2])
    return keypoints


# ---------------------------------------------------------------------------------------------
# One reader per message type: (msg, requested layout or None, image size or None) -> frame.

def _stride_convention(sizes: list[int]) -> str:
    """What std_msgs/MultiArrayLayout means by a stride, with the values for these sizes: a
    publisher that copied numpy's element strides (e.g. 75, 3, 1) sees what to send instead."""
    expected = [math.prod(sizes[i:]) for i in range(len(sizes))]
    listed = ", ".join(f"dim[{i}].stride = {value}" for i, value in enumerate(expected))
    shape = " x ".join(str(size) for size in sizes)
    return (f"std_msgs/MultiArrayLayout strides are dim[i].stride = the product of the sizes of "
            f"dims i..n-1 (not numpy's per-element strides): for {shape} send {listed} "
            f"(or dim[1].stride = dim[2].stride = 0 for densely packed data)")


def _from_float32_multiarray(msg, requested, _image_size) -> KeypointFrame:
    """std_msgs/Float32MultiArray, layout.dim = (person P, keypoint K, channel 3).

    Addressing follows std_msgs/MultiArrayLayout: value (p, k, c) is at
    data_offset + dim[1].stride * p + dim[2].stride * k + c. dim[0].stride (the total size by
    that convention) is not needed for addressing and not checked. dim[1].stride and
    dim[2].stride both 0 (publishers that only fill sizes) mean densely packed.
    """
    array_layout = _attr(msg, "layout")
    dims = _sequence(_attr(array_layout, "dim", "layout"), "layout", "dim")
    if len(dims) != 3:
        raise AdapterError("layout.dim", f"expected 3 dimensions (person, keypoint, channel), "
                                         f"got {len(dims)}")
    sizes, strides = [], []
    for i, dim in enumerate(dims):
        sizes.append(_integer(_attr(dim, "size", "layout", "dim", i), 0, 2**32 - 1,
                              "layout", "dim", i, "size"))
        strides.append(_integer(_attr(dim, "stride", "layout", "dim", i), 0, 2**32 - 1,
                                "layout", "dim", i, "stride"))
        label = _text(_attr(dim, "label", "layout", "dim", i), "layout", "dim", i, "label")
        if label in _DIM_LABELS and label != _DIM_LABELS[i]:
            raise AdapterError(f"layout.dim[{i}].label", f"'{label}' in position {i}; expected "
                                                         f"the order {', '.join(_DIM_LABELS)}")
    people, count, channels = sizes
    if channels != 3:
        raise AdapterError("layout.dim[2].size", f"expected 3 channels (x, y, confidence), got {channels}")
    layout = _layout_for_count(count, requested, "layout", "dim", 1, "size")
    offset = _integer(_attr(array_layout, "data_offset", "layout"), 0, 2**32 - 1,
                      "layout", "data_offset")

    if strides[1] == 0 and strides[2] == 0:
        person_stride, point_stride = count * 3, 3
    else:
        person_stride, point_stride = strides[1], strides[2]
        if point_stride < 3:
            raise AdapterError("layout.dim[2].stride", f"{point_stride} is less than the 3 "
                                                       f"channels; {_stride_convention(sizes)}")
        if person_stride < count * point_stride:
            raise AdapterError("layout.dim[1].stride", f"{person_stride} is less than "
                                                       f"{count} keypoints x stride {point_stride}; "
                                                       f"{_stride_convention(sizes)}")

    data = _number_array(_attr(msg, "data"), "data")
    # Python ints: no overflow however large the declared sizes are. The data must reach the
    # last value addressed and must not run past the last person's block (that would mean the
    # declared layout is not the layout of the data).
    needed = offset + (people - 1) * person_stride + (count - 1) * point_stride + 3 if people else 0
    allowed = offset + people * person_stride
    if len(data) < needed:
        raise AdapterError("data", f"{len(data)} values, but layout.dim and data_offset "
                                   f"address {needed}")
    if len(data) > max(allowed, needed):
        raise AdapterError("data", f"{len(data)} values, more than the {max(allowed, needed)} "
                                   f"that layout.dim and data_offset describe")
    if people == 0:
        keypoints = np.zeros((0, count, 3))
    else:
        index = (offset + np.arange(people)[:, None, None] * person_stride
                 + np.arange(count)[None, :, None] * point_stride + np.arange(3)[None, None, :])
        keypoints = data[index]
    return KeypointFrame(None, None, _sanitise(keypoints), layout, None)


def _from_pose_array(msg, requested, _image_size) -> KeypointFrame:
    """geometry_msgs/PoseArray: P*K poses, person-major; position.x/.y pixels, .z confidence.

    K comes from `layout` if given (len(poses) must be a multiple of it). Otherwise K is the one
    layout size among 25, 17, 18 that divides len(poses); when none or several divide it (e.g.
    306 = 18 x 17 = 17 x 18, 450 = 25 x 18 = 18 x 25) the layout cannot be inferred and the
    message is refused: set the layout. No poses at all is a frame with nobody in it (a detector
    that sees no one publishes that): it converts, with layout body25 when none was given, since
    with no points the layout means nothing, and refusing it would count every empty frame as
    malformed and keep stale bodies on screen.
    """
    stamp_ns, frame_id = _header(_attr(msg, "header"), "header")
    poses = _sequence(_attr(msg, "poses"), "poses")
    total = len(poses)
    if requested is not None:
        count = LAYOUT_SIZES[requested]
        if total % count:
            raise AdapterError("poses", f"{total} poses is not a whole number of {requested} "
                                        f"people ({count} keypoints each)")
        layout = requested
    elif total == 0:
        layout, count = "body25", LAYOUT_SIZES["body25"]
    else:
        fitting = [name for name, size in LAYOUT_SIZES.items() if total % size == 0]
        if len(fitting) != 1:
            why = "none" if not fitting else " and ".join(fitting)
            raise AdapterError("poses", f"{total} poses: layout cannot be inferred ({why} of "
                                        f"{', '.join(f'{n}={s}' for n, s in LAYOUT_SIZES.items())} "
                                        f"divides it); set the keypoint layout")
        layout = fitting[0]
        count = LAYOUT_SIZES[layout]
    values = np.empty((total, 3))
    for i, pose in enumerate(poses):
        position = _attr(pose, "position", "poses", i)
        values[i, 0] = _real(_attr(position, "x", "poses", i, "position"), "poses", i, "position", "x")
        values[i, 1] = _real(_attr(position, "y", "poses", i, "position"), "poses", i, "position", "y")
        values[i, 2] = _real(_attr(position, "z", "poses", i, "position"), "poses", i, "position", "z")
    keypoints = values.reshape(total // count, count, 3)
    return KeypointFrame(stamp_ns, frame_id, _sanitise(keypoints), layout, None)


def _from_yolo(msg, _requested, _image_size) -> KeypointFrame:
    """yolo_msgs/DetectionArray (yolo_ros): COCO-17 in ultralytics order, KeyPoint2D.id is
    1-based, and only points above the detector's threshold are sent, so absent ids are missing
    points. Detection.id is the tracker's id ('' when tracking is off).

    A detection without keypoints (a box from a non-pose model) has nothing to fit and is left
    out. track_ids is None unless every kept detection has a distinct non-empty id: a partial or
    duplicated set would mislead the tracker, which then associates by itself.
    """
    count = LAYOUT_SIZES["coco17"]
    stamp_ns, frame_id = _header(_attr(msg, "header"), "header")
    detections = _sequence(_attr(msg, "detections"), "detections")
    people, ids = [], []
    for i, detection in enumerate(detections):
        track_id = _text(_attr(detection, "id", "detections", i), "detections", i, "id")
        points = _sequence(_attr(_attr(detection, "keypoints", "detections", i), "data",
                                 "detections", i, "keypoints"), "detections", i, "keypoints", "data")
        if len(points) == 0:
            continue
        person = np.zeros((count, 3))
        seen = [False] * count
        for j, point in enumerate(points):
            where = ("detections", i, "keypoints", "data", j)
            number = _integer(_attr(point, "id", *where), 1, count, *where, "id")
            if seen[number - 1]:
                raise AdapterError(_path(where + ("id",)), f"keypoint id {number} appears twice")
            seen[number - 1] = True
            xy = _attr(point, "point", *where)
            person[number - 1, 0] = _real(_attr(xy, "x", *where, "point"), *where, "point", "x")
            person[number - 1, 1] = _real(_attr(xy, "y", *where, "point"), *where, "point", "y")
            person[number - 1, 2] = _real(_attr(point, "score", *where), *where, "score")
        people.append(person)
        ids.append(track_id)
    keypoints = np.stack(people) if people else np.zeros((0, count, 3))
    track_ids = ids if ids and all(ids) and len(set(ids)) == len(ids) else None
    return KeypointFrame(stamp_ns, frame_id, _sanitise(keypoints), "coco17", track_ids)


def _image_size(image_size) -> tuple[float, float]:
    if image_size is None:
        raise AdapterError("image_size argument", "needed: hri_msgs/Skeleton2D coordinates are "
                                                  "normalised to [0, 1]")
    try:
        width, height = image_size
    except (TypeError, ValueError):
        raise AdapterError("image_size argument", f"expected (width, height), got {image_size!r}") from None
    width = _real(width, "image_size argument")
    height = _real(height, "image_size argument")
    if not (math.isfinite(width) and math.isfinite(height) and width > 0 and height > 0):
        raise AdapterError("image_size argument", f"must be finite and positive, got ({width}, {height})")
    return width, height


def _from_hri_skeleton2d(msg, _requested, image_size) -> KeypointFrame:
    """hri_msgs/Skeleton2D: one person, 18 points in the message's own index order (see
    HRI_SKELETON2D_NAMES), x, y normalised to [0, 1] -> pixels with image_size, c confidence.
    The body id is in the topic name (/humans/bodies/<id>/skeleton2d), not in the message, so
    track_ids is None."""
    width, height = _image_size(image_size)
    stamp_ns, frame_id = _header(_attr(msg, "header"), "header")
    skeleton = _sequence(_attr(msg, "skeleton"), "skeleton")
    if len(skeleton) != len(HRI_SKELETON2D_NAMES):
        raise AdapterError("skeleton", f"expected {len(HRI_SKELETON2D_NAMES)} points, got {len(skeleton)}")
    keypoints = np.zeros((1, LAYOUT_SIZES["coco18"], 3))
    for i, point in enumerate(skeleton):
        ours = HRI_TO_COCO18[i]
        keypoints[0, ours, 0] = _real(_attr(point, "x", "skeleton", i), "skeleton", i, "x") * width
        keypoints[0, ours, 1] = _real(_attr(point, "y", "skeleton", i), "skeleton", i, "y") * height
        keypoints[0, ours, 2] = _real(_attr(point, "c", "skeleton", i), "skeleton", i, "c")
    return KeypointFrame(stamp_ns, frame_id, _sanitise(keypoints), "coco18", None)


def _from_openpose_ros(msg, _requested, _image_size) -> KeypointFrame:
    """openpose_ros_msgs/OpenPoseHumanList (firephinx/openpose_ros): BODY_25 points in
    human_list[].body_key_points_with_prob, prob 0 = missing.

    The stamp and frame come from image_header: openpose_ros fills it with the camera image's
    header, while header.stamp is the time OpenPose finished (ros::Time::now()). When
    image_header is unset (zero stamp, empty frame) header is used. num_humans is redundant with
    the list and not trusted.
    """
    count = LAYOUT_SIZES["body25"]
    image_stamp, image_frame = _header(_attr(msg, "image_header"), "image_header")
    if image_stamp != 0 or image_frame:
        stamp_ns, frame_id = image_stamp, image_frame
    else:
        stamp_ns, frame_id = _header(_attr(msg, "header"), "header")
    humans = _sequence(_attr(msg, "human_list"), "human_list")
    keypoints = np.zeros((len(humans), count, 3))
    for i, human in enumerate(humans):
        where = ("human_list", i, "body_key_points_with_prob")
        points = _sequence(_attr(human, "body_key_points_with_prob", "human_list", i), *where)
        if len(points) != count:
            raise AdapterError(_path(where), f"expected {count} BODY_25 points, got {len(points)}")
        for j, point in enumerate(points):
            keypoints[i, j, 0] = _real(_attr(point, "x", *where, j), *where, j, "x")
            keypoints[i, j, 1] = _real(_attr(point, "y", *where, j), *where, j, "y")
            keypoints[i, j, 2] = _real(_attr(point, "prob", *where, j), *where, j, "prob")
    return KeypointFrame(stamp_ns, frame_id, _sanitise(keypoints), "body25", None)


def _from_openpose_ros2(msg, _requested, _image_size) -> KeypointFrame:
    """openpose_ros2_msgs/PoseKeyPointsList (Rits openpose_ros2): one PoseKeyPoints per person,
    in OpenPose's output order: 25 points = BODY_25 (OpenPose's default model), 18 = OpenPose
    COCO, which is our coco18 order. Every person must have the same count."""
    stamp_ns, frame_id = _header(_attr(msg, "header"), "header")
    people = _sequence(_attr(msg, "pose_key_points_list"), "pose_key_points_list")
    layout, rows = "body25", []
    for i, person in enumerate(people):
        where = ("pose_key_points_list", i, "pose_key_points")
        points = _sequence(_attr(person, "pose_key_points", "pose_key_points_list", i), *where)
        if i == 0:
            if len(points) not in (LAYOUT_SIZES["body25"], LAYOUT_SIZES["coco18"]):
                raise AdapterError(_path(where), f"{len(points)} points: expected 25 (BODY_25) or "
                                                 f"18 (OpenPose COCO)")
            layout = "body25" if len(points) == LAYOUT_SIZES["body25"] else "coco18"
        elif len(points) != LAYOUT_SIZES[layout]:
            raise AdapterError(_path(where), f"{len(points)} points, but person 0 has "
                                             f"{LAYOUT_SIZES[layout]}")
        row = np.empty((len(points), 3))
        for j, point in enumerate(points):
            row[j, 0] = _real(_attr(point, "x", *where, j), *where, j, "x")
            row[j, 1] = _real(_attr(point, "y", *where, j), *where, j, "y")
            row[j, 2] = _real(_attr(point, "score", *where, j), *where, j, "score")
        rows.append(row)
    keypoints = np.stack(rows) if rows else np.zeros((0, LAYOUT_SIZES[layout], 3))
    return KeypointFrame(stamp_ns, frame_id, _sanitise(keypoints), layout, None)


_ADAPTERS = {
    "float32_multiarray": _from_float32_multiarray,
    "pose_array": _from_pose_array,
    "yolo": _from_yolo,
    "hri_skeleton2d": _from_hri_skeleton2d,
    "openpose_ros": _from_openpose_ros,
    "openpose_ros2": _from_openpose_ros2,
}
