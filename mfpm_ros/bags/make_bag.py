"""mfpm_make_bag: a ROS 2 MCAP bag of synthetic 2D keypoints with 3D ground truth.

    mfpm_make_bag --sequence NAME [--people N] [--seconds S] [--rate HZ] [--input-type TYPE]
                  [--layout L] [--seed N] -o FILE.mcap

The sequence comes from mfpm_ros.bench.synth.make_sequence, the generator the benchmark uses (one
generator, not two). Per frame, all with the same log time and header stamp (the frame's
stamp), in this order:

    /camera_info          sensor_msgs/CameraInfo   the intrinsics the fitter is to use
    /keypoints            the --input-type's message (msg_adapters.encoders.keypoint_message)
    /ground_truth/joints  geometry_msgs/PoseArray  P*25 BODY_25 joints, metres, camera optical
                                                   frame, person-major, identity orientations
    /ground_truth/smpl    std_msgs/Float32MultiArray  85 values per person, laid out as ~/smpl

Before the first frame, at its log time, one /tf_static (tf2_msgs/msg/TFMessage):
`world -> camera_link -> camera_optical_frame` with the synthetic camera's height and pitch
(msg_adapters.frames), so a viewer with display frame `world` shows the people standing on
its grid. Every header carries the optical frame `camera_optical_frame`.

Camera info comes first so that a player (or the node) has the intrinsics before the frame.
hri_msgs/Skeleton2D holds one person, so an hri_skeleton2d bag has one person and no
/keypoints message in a frame where that person is not visible (as a ROS4HRI detector does).
"""
from __future__ import annotations

import argparse
import sys
from types import SimpleNamespace

import numpy as np

from mfpm_ros.bags.mcap_io import BagError, BagWriter
from mfpm_ros.bags.tf_static import write_tf_static
from msg_adapters.encoders import CAMERA_FRAME, camera_info_message, keypoint_message
from msg_adapters.frames import camera_transforms

# The input types' natural keypoint layouts (those with a fixed layout accept only it).
NATURAL_LAYOUT = {"float32_multiarray": "body25", "pose_array": "body25", "yolo": "coco17",
                  "hri_skeleton2d": "coco18", "openpose_ros": "body25", "openpose_ros2": "body25"}
FIXED_LAYOUT = {"yolo": "coco17", "hri_skeleton2d": "coco18", "openpose_ros": "body25"}
# Frame 0's stamp: a fixed wall-clock-like time (2023-11-14T22:13:20Z), so bags are
# byte-for-byte reproducible and look like recordings.
DEFAULT_START_NS = 1_700_000_000_000_000_000

TOPIC_CAMERA_INFO = "/camera_info"
TOPIC_KEYPOINTS = "/keypoints"
TOPIC_GT_JOINTS = "/ground_truth/joints"
TOPIC_GT_SMPL = "/ground_truth/smpl"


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
    from mfpm_ros.bench.synth import make_sequence

    if input_type not in INPUT_TYPES:
        raise ValueError(f"--input-type {input_type} is not one of {', '.join(INPUT_TYPES)}")
    layout = check_layout(input_type, layout)
    if people is None:
        people = 2 if sequence.lower() in ("demo", "leave") and input_type != "hri_skeleton2d" else 1
    if input_type == "hri_skeleton2d" and people != 1:
        raise ValueError("hri_msgs/Skeleton2D carries one person per message: use --people 1")
    seq = make_sequence(sequence, people=people, seconds=seconds, rate_hz=rate_hz, layout=layout,
                        seed=seed, setting=setting, view_deg=view_deg, start_ns=start_ns)
    image_size = (seq.fit_camera.width, seq.fit_camera.height)
    keypoint_type = message_type_name(input_type)
    counts = {TOPIC_CAMERA_INFO: 0, TOPIC_KEYPOINTS: 0, TOPIC_GT_JOINTS: 0, TOPIC_GT_SMPL: 0}
    with BagWriter(output) as bag:
        # Register the topics up front so every bag lists all four, even if a topic stays empty.
        bag.add_topic(TOPIC_CAMERA_INFO, "sensor_msgs/msg/CameraInfo")
        bag.add_topic(TOPIC_KEYPOINTS, keypoint_type)
        bag.add_topic(TOPIC_GT_JOINTS, "geometry_msgs/msg/PoseArray")
        bag.add_topic(TOPIC_GT_SMPL, "std_msgs/msg/Float32MultiArray")
        write_tf_static(bag, camera_transforms(CAMERA_FRAME, start_ns, height_m=seq.camera_height_m,
                                               pitch_rad=seq.camera_pitch_rad), start_ns)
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
                   help="'demo', 'leave' or one of the benchmark's actions (e.g. Walking, "
                        "turn_right)")
    p.add_argument("--people", type=int, default=None,
                   help="people (default: 2 for demo and leave, else 1; hri_skeleton2d: 1)")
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
