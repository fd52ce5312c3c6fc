"""Arrays -> detector messages: the inverse of msg_adapters.inputs, for bag writers, benchmarks
and tests that play the detector's part (one place that writes each input convention).

Standard types are built as the generated message classes (no rclpy); the third-party detector
types, whose packages may not be installed, as plain dicts that an MCAP writer encodes from the
.msg schema (msg_adapters.schemas).
"""
from __future__ import annotations

import array

import numpy as np

# The optical frame's id (REP-103 `_optical` suffix; msg_adapters.frames puts `camera_link` and
# `world` above it).
CAMERA_FRAME = "camera_optical_frame"
# yolo_ros only sends keypoints whose score passes its threshold (default 0.5).
YOLO_KEYPOINT_THRESHOLD = 0.5


def _stamp(stamp_ns: int) -> dict:
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return {"sec": sec, "nanosec": nanosec}


def _header(stamp_ns: int, frame_id: str):
    from std_msgs.msg import Header
    from builtin_interfaces.msg import Time

    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame_id)


def camera_info_message(camera, stamp_ns: int, frame_id: str = CAMERA_FRAME):
    """sensor_msgs/CameraInfo of a pinhole camera without distortion (any object with fx, fy,
    cx, cy, width, height: mfpm_ros.geometry.Camera)."""
    from sensor_msgs.msg import CameraInfo

    k = [camera.fx, 0.0, camera.cx, 0.0, camera.fy, camera.cy, 0.0, 0.0, 1.0]
    return CameraInfo(header=_header(stamp_ns, frame_id), width=int(camera.width),
                      height=int(camera.height), distortion_model="plumb_bob",
                      d=[0.0] * 5, k=k, r=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                      p=[camera.fx, 0.0, camera.cx, 0.0, 0.0, camera.fy, camera.cy, 0.0,
                         0.0, 0.0, 1.0, 0.0])


def keypoint_message(input_type: str, keypoints: np.ndarray, stamp_ns: int, *,
                     track_ids: list[str] | None = None, frame_id: str = CAMERA_FRAME,
                     image_size: tuple[int, int] = (1280, 720)):
    """One detector message holding `keypoints` (P,K,3: x px, y px, confidence; 0 = missing)
    in the input type's own layout, the way that detector publishes it: the inverse of
    msg_adapters.inputs.to_frame, the one place that writes each convention."""
    keypoints = np.asarray(keypoints, dtype=np.float64)
    people, count = keypoints.shape[:2]
    ids = list(track_ids) if track_ids is not None else [str(i + 1) for i in range(people)]
    if input_type == "float32_multiarray":
        from std_msgs.msg import Float32MultiArray, MultiArrayDimension

        msg = Float32MultiArray()
        msg.layout.dim = [
            MultiArrayDimension(label="person", size=people, stride=people * count * 3),
            MultiArrayDimension(label="keypoint", size=count, stride=count * 3),
            MultiArrayDimension(label="channel", size=3, stride=3)]
        msg.layout.data_offset = 0
        # array('f') is what the generated class stores; building it from bytes skips a
        # Python float per value.
        msg.data = array.array("f", keypoints.astype(np.float32).tobytes())
        return msg
    if input_type == "pose_array":
        from geometry_msgs.msg import Point, Pose, PoseArray

        poses = [Pose(position=Point(x=float(x), y=float(y), z=float(c)))
                 for x, y, c in keypoints.reshape(-1, 3)]
        return PoseArray(header=_header(stamp_ns, frame_id), poses=poses)
    header = {"stamp": _stamp(stamp_ns), "frame_id": frame_id}
    if input_type == "yolo":
        return {"header": header, "detections": [
            _yolo_detection(person, track_id, image_size) for person, track_id in zip(keypoints, ids)]}
    if input_type == "hri_skeleton2d":
        from msg_adapters.inputs import HRI_TO_COCO18

        if people != 1:
            raise ValueError(f"hri_msgs/Skeleton2D holds one person, got {people}")
        width, height = image_size
        person = keypoints[0]
        # Skeleton2D index i is our coco18 point HRI_TO_COCO18[i]; coordinates normalised.
        skeleton = [{"x": float(person[j, 0] / width), "y": float(person[j, 1] / height),
                     "c": float(person[j, 2])} for j in HRI_TO_COCO18]
        return {"header": header, "skeleton": skeleton}
    if input_type == "openpose_ros":
        humans = []
        for person in keypoints:
            visible = person[:, 2] > 0
            box = _box(person)
            humans.append({
                "num_body_key_points_with_non_zero_prob": int(visible.sum()),
                "body_bounding_box": {"x": box[0], "y": box[1], "width": box[2], "height": box[3]},
                # Face and hands are not detected: zero points, as openpose_ros sends them.
                "body_key_points_with_prob": [{"x": float(x), "y": float(y), "prob": float(c)}
                                              for x, y, c in person]})
        # openpose_ros stamps `header` when OpenPose finished and copies the image's header to
        # `image_header`; a bag of synthetic frames has no processing delay.
        return {"header": header, "image_header": header, "num_humans": people,
                "human_list": humans}
    if input_type == "openpose_ros2":
        return {"header": header, "pose_key_points_list": [
            {"pose_key_points": [{"x": float(x), "y": float(y), "score": float(c)}
                                 for x, y, c in person]} for person in keypoints]}
    raise ValueError(f"unknown input type {input_type!r}")


def _box(person: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, width, height) around the visible points (zeros when none is)."""
    visible = person[person[:, 2] > 0]
    if not len(visible):
        return 0.0, 0.0, 0.0, 0.0
    low, high = visible[:, :2].min(axis=0), visible[:, :2].max(axis=0)
    return float(low[0]), float(low[1]), float(high[0] - low[0]), float(high[1] - low[1])


def _yolo_detection(person: np.ndarray, track_id: str, image_size) -> dict:
    """One yolo_msgs/Detection: 1-based keypoint ids, only points above the threshold."""
    x, y, w, h = _box(person)
    kept = [j for j in range(len(person)) if person[j, 2] >= YOLO_KEYPOINT_THRESHOLD]
    score = float(np.mean(person[kept, 2])) if kept else 0.0
    return {
        "class_id": 0, "class_name": "person", "score": score, "id": track_id,
        "bbox": {"center": {"position": {"x": x + w / 2, "y": y + h / 2}, "theta": 0.0},
                 "size": {"x": w, "y": h}},
        "mask": {"height": int(image_size[1]), "width": int(image_size[0]), "data": []},
        "keypoints": {"data": [{"id": j + 1, "point": {"x": float(person[j, 0]), "y": float(person[j, 1])},
                                "score": float(person[j, 2])} for j in kept]},
        "keypoints3d": {"data": [], "frame_id": ""},
    }
