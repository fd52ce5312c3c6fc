"""`make demo`: the main job, end to end over DDS.

Starts mfpm_node (the shipped open body model) on a private ROS domain, plays bags/demo.mcap into
it with mfpm_play, records the node's outputs to out/demo.mcap with mfpm_record, stops
everything, then prints a summary (frames in and out, output rate, latency, PA-MPJPE against the
bag's ground truth) and draws out/demo.png: one 3D panel per moment, the shaded fitted mesh
on the ground of `world` (from the recording's /tf_static), the true skeleton, and what the
detector saw. It ends by saying how to open the recording in Foxglove with
docs/foxglove_layout.json (display frame `world`).

    python -m mfpm_ros.tools.demo [--bag bags/demo.mcap] [--out out]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from mfpm_ros.bags.evaluate import evaluate, match_people, pair_indices, read_joint_frames
from mfpm_ros.bags.mcap_io import BagError, open_bag
from mfpm_ros.ros.processes import (NODE_OUTPUTS, LiveRun, LiveRunError, find_bag, node_command,
                               play_command, published_counts, record_command)

START_TIMEOUT_S = 180.0
FOXGLOVE_LAYOUT = Path(__file__).resolve().parents[2] / "docs" / "foxglove_layout.json"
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
        # The bag's /tf_static goes into the recording by file: without tf2_msgs (the PyPI
        # wheels) it can be neither played nor recorded over DDS.
        recorder = run.start("record", record_command(recorded, "--topics", *NODE_OUTPUTS,
                                                      *stop_after, "--stop-when-idle", "10",
                                                      "--tf-static-from", str(bag)))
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


def summary(bag: Path, recorded: Path, published: dict) -> tuple[str, object]:
    outputs = read_joint_frames(recorded, "/mfpm/joints")
    truth = read_joint_frames(bag, "/ground_truth/joints")
    lat = latency_ms(recorded)
    span_s = (outputs[-1].log_time_ns - outputs[0].log_time_ns) * 1e-9 if len(outputs) > 1 else 0.0
    rate = (len(outputs) - 1) / span_s if span_s > 0 else 0.0
    # Every frame answered: paired by order; some lost in transport: by time since the start
    # (the node stamps the headerless input on receipt).
    score = evaluate(outputs, truth, by="auto")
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


def _meshes(raw: bytes) -> tuple[list[int], dict[int, np.ndarray], str]:
    """From one MarkerArray: the people's marker ids in /mfpm/joints' person order (both come
    from one fit), the TRIANGLE_LIST triangles (F,3,3) of each one's mesh, the frame id."""
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import Marker, MarkerArray

    msg = deserialize_message(raw, MarkerArray)
    meshes = {marker.id: np.array([[p.x, p.y, p.z] for p in marker.points]).reshape(-1, 3, 3)
              for marker in msg.markers
              if marker.ns == "mesh" and marker.type == Marker.TRIANGLE_LIST
              and marker.action == Marker.ADD}
    people = [marker.id for marker in msg.markers
              if marker.ns == "joints" and marker.action == Marker.ADD]
    frame = next((marker.header.frame_id for marker in msg.markers), "")
    return people, meshes, frame


def draw_sheet(bag: Path, recorded: Path, path: Path) -> None:
    """SHEET_FRAMES moments of the run (each one with a mesh), drawn in the recorded bag's
    world frame (its /tf_static) by the benchmark's figure function."""
    from mfpm_ros.bags.tf_static import static_transforms
    from mfpm_ros.bench.figure import Moment, PersonView, draw_moments
    from msg_adapters.frames import chain
    from msg_adapters.outputs import track_colour

    camera = next(open_bag(bag).messages(["/camera_info"])).msg
    intrinsics = (camera.k[0], camera.k[4], camera.k[2], camera.k[5], camera.width, camera.height)
    keypoints = _keypoint_frames(bag)
    outputs = read_joint_frames(recorded, "/mfpm/joints")
    truth = read_joint_frames(bag, "/ground_truth/joints")
    transforms = static_transforms(open_bag(recorded))
    mesh_frames = _mesh_frames(recorded)
    source_index = dict(pair_indices(outputs, truth, "auto"))
    # Frames spread evenly over the run, each one that carries a mesh.
    candidates = sorted(mesh_frames) or list(range(len(outputs)))
    picks = [candidates[int(round(i))] for i in np.linspace(0, len(candidates) - 1, SHEET_FRAMES)]
    moments = []
    for index in picks:
        ids, meshes, frame_id = _meshes(mesh_frames[index]) if index in mesh_frames else ([], {}, "")
        world = chain(transforms, "world", frame_id or "camera_optical_frame")
        if world is None:
            raise BagError(recorded, f"its /tf_static does not connect world to {frame_id!r}")
        source = source_index.get(index)
        fitted = outputs[index].joints
        true = truth[source].joints if source is not None else np.zeros((0, 25, 3))
        matched = dict(match_people(fitted, true))
        people = []
        for person, body in enumerate(fitted):
            ident = ids[person] if person < len(ids) else person
            people.append(PersonView(joints=body, colour=track_colour(ident, person),
                                     triangles=meshes.get(ident),
                                     truth=true[matched[person]] if person in matched else None))
        # Time in the bag (the recorded receive times include the node's queue).
        t = (truth[source].stamp_ns - truth[0].stamp_ns) * 1e-9 if source is not None else 0.0
        moments.append(Moment(title=f"t = {t:.1f} s (output frame {index})",
                              world_from_camera=world, people=people,
                              keypoints=list(keypoints[source]) if source is not None else [],
                              intrinsics=intrinsics))
    draw_moments(moments, path, title=f"mfpm_node on {bag.name}")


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
    print(f"  foxglove:   open {recorded} (File > Open local file), then Layouts > Import from "
          f"file: {FOXGLOVE_LAYOUT} (3D panel in frame world, markers, joints, fit latency)")
    print(f"  total time: {time.monotonic() - started:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
