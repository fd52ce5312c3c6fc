"""`make demo`: the main job, end to end over DDS.

Starts mfpm_node (the shipped open body model) on a private ROS domain, plays bags/demo.mcap into
it with mfpm_play, records the node's outputs to out/demo.mcap with mfpm_record, stops
everything, then prints a summary (frames in and out, output rate, latency, PA-MPJPE against the
bag's ground truth) and draws out/demo.png: a sheet of frames with the 2D keypoints over the
projected fitted mesh, and a 3D view of the fitted and true joints.

    python -m mfpm_ros.tools.demo [--bag bags/demo.mcap] [--out out]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from mfpm_ros.bench import metrics
from mfpm_ros.bags.evaluate import evaluate, match_people, pair_indices, read_joint_frames
from mfpm_ros.bags.mcap_io import BagError, open_bag
from mfpm_ros.ros.processes import (NODE_OUTPUTS, LiveRun, LiveRunError, find_bag, node_command,
                               play_command, published_counts, record_command)

START_TIMEOUT_S = 180.0
SHEET_FRAMES = 4


def run_live(bag: Path, out_dir: Path) -> tuple[Path, dict, float]:
    """play -> node -> record; returns (recorded bag, published counts, node start seconds)."""
    source = open_bag(bag)
    frames = source.count("/keypoints")
    camera = next(source.messages(["/camera_info"])).msg
    recorded = out_dir / "demo.mcap"
    started = time.monotonic()
    with LiveRun(out_dir / "logs") as run:
        # drop_policy none: every frame is fitted, so the outputs pair with the ground truth by
        # order. The focal length matches the bag's CameraInfo for a frame fitted before the
        # first CameraInfo is in.
        node = run.start("node", node_command({"drop_policy": "none",
                                               "focal_length_px": float(camera.k[0])}))
        # The recorder stops once every frame's joints, smpl and markers are in, or 10 s after
        # the last one if DDS lost some (the summary then shows fewer frames out than in).
        stop_after = [f"--stop-after={topic}={frames}" for topic in NODE_OUTPUTS[:3]]
        recorder = run.start("record", record_command(recorded, "--topics", *NODE_OUTPUTS,
                                                      *stop_after, "--stop-when-idle", "10"))
        for topic in NODE_OUTPUTS:
            recorder.wait_for(f"recording {topic}", START_TIMEOUT_S)
        ready_s = time.monotonic() - started
        print(f"mfpm_demo: node ready after {ready_s:.1f} s; playing {bag.name} "
              f"({frames} frames)", flush=True)
        player = run.start("play", play_command(bag, "--topics", "/camera_info", "/keypoints",
                                                "--wait-for-subscribers"))
        duration_s = (source.end_ns - source.start_ns) * 1e-9
        recorder.wait(max(600.0, 20 * duration_s))   # bounds a broken run only
        player.wait(60.0)
        published = published_counts(player.output())
        node.check()
    return recorded, published, ready_s


def latency_ms(recorded: Path) -> np.ndarray:
    """Recorder receive time minus header stamp of each /mfpm/joints (node receipt stamp)."""
    return np.array([(m.log_time_ns - (m.msg.header.stamp.sec * 1_000_000_000
                                       + m.msg.header.stamp.nanosec)) * 1e-6
                     for m in open_bag(recorded).messages(["/mfpm/joints"])])


def node_diagnostics(recorded: Path) -> dict[str, str]:
    last = {}
    for m in open_bag(recorded).messages(["/diagnostics"]):
        last = {kv.key: kv.value for status in m.msg.status for kv in status.values}
    return last


def pairing(outputs, truth) -> str:
    """Every frame answered: pair outputs with the truth by order; some lost in transport: by
    time since the start (the node stamps the headerless input on receipt)."""
    return "order" if len(outputs) == len(truth) else "time"


def summary(bag: Path, recorded: Path, published: dict) -> tuple[str, object]:
    outputs = read_joint_frames(recorded, "/mfpm/joints")
    truth = read_joint_frames(bag, "/ground_truth/joints")
    lat = latency_ms(recorded)
    span_s = (outputs[-1].log_time_ns - outputs[0].log_time_ns) * 1e-9 if len(outputs) > 1 else 0.0
    rate = (len(outputs) - 1) / span_s if span_s > 0 else 0.0
    score = evaluate(outputs, truth, by=pairing(outputs, truth))
    diagnostics = node_diagnostics(recorded)
    lines = [
        f"frames in:  {published.get('/keypoints', 0)} published to /keypoints "
        f"(node's last 1 Hz /diagnostics: {diagnostics.get('frames_fitted', '?')} fitted, "
        f"{diagnostics.get('dropped', '?')} dropped, {diagnostics.get('rejected', '?')} rejected)",
        f"frames out: {len(outputs)} on /mfpm/joints at {rate:.1f} Hz",
        f"latency:    node receipt -> joints delivered p50 {np.percentile(lat, 50):.1f} ms, "
        f"p95 {np.percentile(lat, 95):.1f} ms; fit mean "
        f"{float(diagnostics.get('fit_latency_mean_ms', 'nan')):.1f} ms",
        f"accuracy:   {score.text()}",
        f"recorded:   {recorded}",
    ]
    return "\n".join(lines), score


# --------------------------------------------------------------------------- the picture

def _keypoint_frames(bag: Path) -> list[np.ndarray]:
    """The /keypoints of each frame as (P,25,3), via the node's own adapter."""
    from msg_adapters.inputs import to_frame

    return [to_frame("float32_multiarray", m.msg).keypoints for m in open_bag(bag).messages(["/keypoints"])]


def _mesh_frames(recorded: Path) -> dict[int, bytes]:
    """Output frame index -> raw MarkerArray, for the frames that carry a mesh (the node sends
    it at mesh_rate_hz). A byte search, so no mesh is decoded before it is picked."""
    return {index: m.raw for index, m in
            enumerate(open_bag(recorded).messages(["/mfpm/markers"], decode=None))
            if b"mesh" in m.raw}


def _meshes(raw: bytes) -> list[np.ndarray]:
    """The TRIANGLE_LIST points (3F,3) of each person's mesh marker in one MarkerArray."""
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import Marker, MarkerArray

    msg = deserialize_message(raw, MarkerArray)
    return [np.array([[p.x, p.y, p.z] for p in marker.points]) for marker in msg.markers
            if marker.ns == "mesh" and marker.type == Marker.TRIANGLE_LIST]


def draw_sheet(bag: Path, recorded: Path, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    from msg_adapters.outputs import BODY25_BONES

    camera = next(open_bag(bag).messages(["/camera_info"])).msg
    fx, fy, cx, cy = camera.k[0], camera.k[4], camera.k[2], camera.k[5]
    keypoints = _keypoint_frames(bag)
    outputs = read_joint_frames(recorded, "/mfpm/joints")
    truth = read_joint_frames(bag, "/ground_truth/joints")
    mesh_frames = _mesh_frames(recorded)
    source_index = dict(pair_indices(outputs, truth, pairing(outputs, truth)))
    # Frames spread evenly over the run, each one that carries a mesh.
    candidates = sorted(mesh_frames)
    if not candidates:
        candidates = list(range(len(outputs)))
    picks = [candidates[int(round(i))] for i in np.linspace(0, len(candidates) - 1, SHEET_FRAMES)]
    colours = plt.get_cmap("tab10")
    fig = plt.figure(figsize=(4.2 * len(picks), 6.8), dpi=100)
    for column, index in enumerate(picks):
        ax = fig.add_subplot(2, len(picks), column + 1)
        ax.set_xlim(0, camera.width)
        ax.set_ylim(camera.height, 0)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        for person, triangles in enumerate(_meshes(mesh_frames[index]) if index in mesh_frames else []):
            z = np.maximum(triangles[:, 2], 1e-3)
            uv = np.stack([fx * triangles[:, 0] / z + cx, fy * triangles[:, 1] / z + cy], 1)
            ax.add_collection(PolyCollection(uv.reshape(-1, 3, 2), facecolor=colours(person),
                                             edgecolor="none", alpha=0.25))
        source = source_index.get(index)
        if source is not None:
            for person, points in enumerate(keypoints[source]):
                seen = points[:, 2] > 0
                for a, b in BODY25_BONES:
                    if seen[a] and seen[b]:
                        ax.plot(points[[a, b], 0], points[[a, b], 1], "-", color="k", lw=1)
                ax.scatter(points[seen, 0], points[seen, 1], s=6, color="k", zorder=3)
        # Time in the bag (the recorded receive times include the node's queue).
        t = (truth[source].stamp_ns - truth[0].stamp_ns) * 1e-9 if source is not None else 0.0
        ax.set_title(f"frame {index} (t = {t:.1f} s): keypoints over fitted mesh", fontsize=8)

        ax3 = fig.add_subplot(2, len(picks), len(picks) + column + 1, projection="3d")
        fitted = outputs[index].joints
        true = truth[source].joints if source is not None else np.zeros((0, 25, 3))
        matched = dict(match_people(fitted, true))
        drawn = []
        for person, body in enumerate(fitted):
            bodies = [(body, "-")]
            if person in matched:
                # The truth moved onto the fit's pelvis: a monocular fit's depth error would
                # otherwise pull the two apart and hide the pose difference.
                other = true[matched[person]]
                bodies.append((other - other[metrics.MID_HIP] + body[metrics.MID_HIP], ":"))
            for joints, style in bodies:
                drawn.append(joints)
                # Camera optical frame (x right, y down, z forward), drawn with up = -y.
                for a, b in BODY25_BONES:
                    ax3.plot(joints[[a, b], 0], joints[[a, b], 2], -joints[[a, b], 1], style,
                             color=colours(person), lw=1.2)
        if drawn:
            points = np.concatenate(drawn)[:, [0, 2, 1]] * [1, 1, -1]
            centre = (points.max(axis=0) + points.min(axis=0)) / 2
            radius = (points.max(axis=0) - points.min(axis=0)).max() / 2 + 0.05
            ax3.set_xlim(centre[0] - radius, centre[0] + radius)
            ax3.set_ylim(centre[1] - radius, centre[1] + radius)
            ax3.set_zlim(centre[2] - radius, centre[2] + radius)
            ax3.set_box_aspect((1, 1, 1))
        ax3.set_xlabel("x (m)", fontsize=7)
        ax3.set_ylabel("z (m)", fontsize=7)
        ax3.set_zlabel("up (m)", fontsize=7)
        ax3.tick_params(labelsize=6)
        ax3.view_init(elev=15, azim=-60)
        ax3.set_title("3D: fitted (solid), truth at the fit's pelvis (dotted)", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mfpm_demo", description="Play bags/demo.mcap into mfpm_node "
                                "over DDS, record its outputs, summarise and draw them.")
    p.add_argument("--bag", default=None, help="input bag (default: the committed demo.mcap)")
    p.add_argument("--out", default="out", help="output directory (default: out)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    bag = Path(args.bag) if args.bag else find_bag("demo.mcap")
    out_dir = Path(args.out)
    started = time.monotonic()
    try:
        recorded, published, _ = run_live(bag, out_dir)
        text, _score = summary(bag, recorded, published)
        sheet = out_dir / "demo.png"
        draw_sheet(bag, recorded, sheet)
    except (BagError, LiveRunError) as error:
        print(f"mfpm_demo: error: {error}", file=sys.stderr)
        return 1
    print("mfpm_demo summary\n" + "\n".join(f"  {line}" for line in text.splitlines()))
    print(f"  picture:    {sheet}")
    print(f"  total time: {time.monotonic() - started:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
