"""mfpm_make_bag: a ROS 2 MCAP bag of synthetic 2D keypoints with 3D ground truth.

    mfpm_make_bag --sequence NAME [--people N] [--seconds S] [--rate HZ] [--input-type TYPE]
                  [--layout L] [--seed N] -o FILE.mcap

The sequence comes from mfpm_ros.synth.make_sequence, the generator the benchmark uses (one
generator, not two). Per frame, all with the same log time and header stamp (the frame's
stamp), in this order:

    /camera_info          sensor_msgs/CameraInfo   the intrinsics the fitter is to use
    /keypoints            the --input-type's message (see keypoint_message)
    /ground_truth/joints  geometry_msgs/PoseArray  P*25 BODY_25 joints, metres, camera optical
                                                   frame, person-major, identity orientations
    /ground_truth/smpl    std_msgs/Float32MultiArray  85 values per person, laid out as ~/smpl

Camera info comes first so that a player (or the node) has the intrinsics before the frame.
hri_msgs/Skeleton2D holds one person, so an hri_skeleton2d bag has one person and no
/keypoints message in a frame where that person is not visible (as a ROS4HRI detector does).
Standard types are built as rclpy message classes; the third-party detector types, whose
packages cannot be installed here, as plain dicts that bag_io encodes from the .msg schema.
"""
from __future__ import annotations

import argparse
import sys
from types import SimpleNamespace

import numpy as np

from mfpm_ros.bag_io import BagError, BagWriter

# The input types' natural keypoint layouts (those with a fixed layout accept only it).
NATURAL_LAYOUT = {"float32_multiarray": "body25", "pose_array": "body25", "yolo": "coco17",
                  "hri_skeleton2d": "coco18", "openpose_ros": "body25", "openpose_ros2": "body25"}
FIXED_LAYOUT = {"yolo": "coco17", "hri_skeleton2d": "coco18", "openpose_ros": "body25"}
# yolo_ros only sends keypoints whose score passes its threshold (default 0.5).
YOLO_KEYPOINT_THRESHOLD = 0.5
CAMERA_FRAME = "camera"
# Frame 0's stamp: a fixed wall-clock-like time (2023-11-14T22:13:20Z), so bags are
# byte-for-byte reproducible and look like recordings.
DEFAULT_START_NS = 1_700_000_000_000_000_000

TOPIC_CAMERA_INFO = "/camera_info"
TOPIC_KEYPOINTS = "/keypoints"
TOPIC_GT_JOINTS = "/ground_truth/joints"
TOPIC_GT_SMPL = "/ground_truth/smpl"


def _stamp(stamp_ns: int) -> dict:
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return {"sec": sec, "nanosec": nanosec}


def _header(stamp_ns: int, frame_id: str):
    from std_msgs.msg import Header
    from builtin_interfaces.msg import Time

    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame_id)


def camera_info_message(camera, stamp_ns: int, frame_id: str = CAMERA_FRAME):
    """sensor_msgs/CameraInfo of a pinhole camera without distortion (synth.PinholeCamera)."""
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
    in the input type's own layout, the way that detector publishes it. The conventions are
    the ones msg_adapters.inputs reads (see its docstrings); they are built here, not there,
    because msg_adapters only reads messages."""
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
        msg.data = keypoints.astype(np.float32).reshape(-1).tolist()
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


def ground_truth_messages(frame, stamp_ns: int, frame_id: str = CAMERA_FRAME):
    """(PoseArray, Float32MultiArray) of a synth frame's true joints and SMPL parameters, built
    by the same builders as the node's ~/joints and ~/smpl so the layouts are identical."""
    from msg_adapters.outputs import build_joints, build_smpl

    identity = np.broadcast_to(np.eye(3), (25, 3, 3))
    people = [SimpleNamespace(fitted=True, joints3d=joints, joint_rotations=identity,
                              betas=smpl[:10], global_orient=smpl[10:13], body_pose=smpl[13:82],
                              transl=smpl[82:85], vertices=None, track_id=None)
              for joints, smpl in zip(frame.joints3d, frame.smpl)]
    return build_joints(people, stamp_ns, frame_id), build_smpl(people)


def check_layout(input_type: str, layout: str | None) -> str:
    if layout is None:
        return NATURAL_LAYOUT[input_type]
    fixed = FIXED_LAYOUT.get(input_type)
    if fixed is not None and layout != fixed:
        raise ValueError(f"--input-type {input_type} carries {fixed} keypoints, not {layout}")
    return layout


def make_bag(output: str, *, sequence: str, people: int | None = None, seconds: float | None = None,
             rate_hz: float = 30.0, input_type: str = "float32_multiarray", layout: str | None = None,
             seed: int = 0, setting: str = "same-model", view_deg: float | None = None,
             start_ns: int = DEFAULT_START_NS) -> dict:
    """Writes the bag; returns counts per topic. ValueError for inconsistent options."""
    from msg_adapters.inputs import INPUT_TYPES, message_type_name
    from mfpm_ros.synth import make_sequence

    if input_type not in INPUT_TYPES:
        raise ValueError(f"--input-type {input_type} is not one of {', '.join(INPUT_TYPES)}")
    layout = check_layout(input_type, layout)
    if people is None:
        people = 2 if sequence.lower() == "demo" and input_type != "hri_skeleton2d" else 1
    if input_type == "hri_skeleton2d" and people != 1:
        raise ValueError("hri_msgs/Skeleton2D carries one person per message: use --people 1")
    seq = make_sequence(sequence, people=people, seconds=seconds, rate_hz=rate_hz, layout=layout,
                        seed=seed, setting=setting, view_deg=view_deg, start_ns=start_ns)
    image_size = (seq.fit_camera.width, seq.fit_camera.height)
    keypoint_type = message_type_name(input_type)
    counts = {TOPIC_CAMERA_INFO: 0, TOPIC_KEYPOINTS: 0, TOPIC_GT_JOINTS: 0, TOPIC_GT_SMPL: 0}
    with BagWriter(output, deterministic=True) as bag:
        # Register the topics up front so every bag lists all four, even if a topic stays empty.
        bag.add_topic(TOPIC_CAMERA_INFO, "sensor_msgs/msg/CameraInfo")
        bag.add_topic(TOPIC_KEYPOINTS, keypoint_type)
        bag.add_topic(TOPIC_GT_JOINTS, "geometry_msgs/msg/PoseArray")
        bag.add_topic(TOPIC_GT_SMPL, "std_msgs/msg/Float32MultiArray")
        for frame in seq.frames:
            t = frame.stamp_ns
            bag.write(TOPIC_CAMERA_INFO, camera_info_message(seq.fit_camera, t), t)
            if input_type != "hri_skeleton2d" or len(frame.track_ids) == 1:
                bag.write(TOPIC_KEYPOINTS, keypoint_message(
                    input_type, frame.keypoints, t, track_ids=frame.track_ids,
                    image_size=image_size), t)
                counts[TOPIC_KEYPOINTS] += 1
            joints, smpl = ground_truth_messages(frame, t)
            bag.write(TOPIC_GT_JOINTS, joints, t)
            bag.write(TOPIC_GT_SMPL, smpl, t)
            counts[TOPIC_CAMERA_INFO] += 1
            counts[TOPIC_GT_JOINTS] += 1
            counts[TOPIC_GT_SMPL] += 1
    return counts


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mfpm_make_bag", description="Write a ROS 2 MCAP bag of a "
                                "synthetic keypoint sequence with its 3D ground truth.")
    p.add_argument("--sequence", required=True,
                   help="'demo' or one of the benchmark's actions (e.g. Walking, turn_right)")
    p.add_argument("--people", type=int, default=None,
                   help="people (default: 2 for demo, else 1; hri_skeleton2d: 1)")
    p.add_argument("--seconds", type=float, default=None, help="length (default: the sequence's)")
    p.add_argument("--rate", type=float, default=30.0, help="frames per second (default 30)")
    p.add_argument("--input-type", default="float32_multiarray",
                   help="message type of /keypoints (default float32_multiarray)")
    p.add_argument("--layout", default=None, choices=("body25", "coco17", "coco18"),
                   help="keypoint layout (default: the input type's own)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--setting", default="same-model", choices=("same-model", "mismatch"),
                   help="synthetic bodies from the fitted model, or ones it cannot represent")
    p.add_argument("--view-deg", type=float, default=None,
                   help="camera azimuth from person 1's facing (default: drawn from the seed)")
    p.add_argument("-o", "--output", required=True, help="output .mcap file")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        counts = make_bag(args.output, sequence=args.sequence, people=args.people,
                          seconds=args.seconds, rate_hz=args.rate, input_type=args.input_type,
                          layout=args.layout, seed=args.seed, setting=args.setting,
                          view_deg=args.view_deg)
    except (ValueError, BagError) as error:
        print(f"mfpm_make_bag: error: {error}", file=sys.stderr)
        return 1
    detail = ", ".join(f"{topic} {n}" for topic, n in counts.items())
    print(f"mfpm_make_bag: wrote {args.output} ({detail})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
