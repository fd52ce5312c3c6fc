"""mfpm_replay: run bags of 2D keypoints through the node's pipeline offline, write the outputs.

    mfpm_replay IN.mcap -o OUT.mcap [--input-topic /keypoints] [--input-type TYPE]
                [--camera-info-topic /camera_info] [--model PATH] [--no-mesh] [--copy-input]
                [--camera-height M [--camera-pitch DEG]] [--with-timing]
    mfpm_replay IN... -o OUT_DIR [--jobs N | --ray ADDRESS] [--overwrite] [--json PATH]

Many inputs (files, directories searched for *.mcap recursively, globs) are replayed in
parallel by mfpm_ros.bags.fleet, each bag by `replay` below, into OUT_DIR under the same
relative paths.

A thin shell around mfpm_ros.ros.pipeline.Pipeline, the object the node runs (same adapters,
tracker, optimiser and message builders): every keypoint and CameraInfo message is fed to it in
log-time order, and what it returns is written as /mfpm/markers, /mfpm/joints, /mfpm/smpl (the
node's ~/ topics under its default name) and /diagnostics, each at its input message's log time
and with the header stamp the pipeline gives it (the input's header stamp; the log time for
headerless Float32MultiArray input, which the node stamps on receipt the same way).

The output carries /tf_static (tf2_msgs/msg/TFMessage) so that viewers can show the people
upright: the input bag's own /tf_static, copied, or when it has none, `camera_link -> <the
outputs' optical frame>` (msg_adapters.frames) plus `world -> camera_link` when
--camera-height (and --camera-pitch) say where the camera is.

By default two replays of one bag write byte-identical files: every message is serialised with
zeroed padding, and /diagnostics leaves out the wall-clock fit latencies (--with-timing puts
them in).

The output appears only when the replay has finished (bag_io.BagWriter writes to a temporary
file): an error or Ctrl-C leaves no partial file. Exit status 0 on success, 1 for an unusable
input bag, model or option (one line on stderr saying what), 130 when interrupted.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mfpm_ros.bags.mcap_io import BagError, BagWriter, normalize_type_name, open_bag
from mfpm_ros.bags.tf_static import write_tf_static
from msg_adapters.frames import TF_STATIC_TOPIC, camera_transforms

NODE_NAMESPACE = "/mfpm"           # the node's ~/ topics: node name "mfpm"
OUTPUT_TOPICS = {
    "markers": (f"{NODE_NAMESPACE}/markers", "visualization_msgs/msg/MarkerArray"),
    "joints": (f"{NODE_NAMESPACE}/joints", "geometry_msgs/msg/PoseArray"),
    "smpl": (f"{NODE_NAMESPACE}/smpl", "std_msgs/msg/Float32MultiArray"),
    "diagnostics": ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray"),
}
# The node publishes /diagnostics once a second of its clock; the replay does the same in log
# time (plus one final message with the totals).
DIAGNOSTICS_PERIOD_NS = 1_000_000_000
MAX_REPORTED_REJECTS = 5
# Fitters kept for `replay(reuse_model=True)`, by pipeline.fitter_key: a worker process that
# replays many bags loads the model and builds the fitter once.
_FITTERS: dict = {}


@dataclass
class ReplaySummary:
    frames: int = 0               # keypoint messages read
    fitted_frames: int = 0        # frames that went through the optimiser
    rejected: int = 0             # malformed messages (AdapterError)
    people: int = 0               # people seen in all frames
    fits: int = 0                 # people fitted
    failures: int = 0             # people not fitted (too few keypoints, ...)
    fit_ms: list = field(default_factory=list)
    wall_s: float = 0.0
    output: str = ""

    @property
    def mean_latency_ms(self) -> float:
        return float(np.mean(self.fit_ms)) if self.fit_ms else 0.0

    @property
    def fps(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else 0.0

    def text(self) -> str:
        p95 = float(np.percentile(self.fit_ms, 95)) if self.fit_ms else 0.0
        return (f"mfpm_replay: {self.frames} frames ({self.rejected} rejected), {self.people} "
                f"people, {self.fits} fits, {self.failures} failures; fit latency mean "
                f"{self.mean_latency_ms:.1f} ms, p95 {p95:.1f} ms; {self.wall_s:.1f} s "
                f"({self.fps:.1f} frames/s) -> {self.output}")


def input_type_for(type_name: str) -> str | None:
    """The pipeline input type whose ROS message type is `type_name` (None if none is)."""
    from msg_adapters.inputs import INPUT_TYPES, message_type_name

    wanted = normalize_type_name(type_name)
    for input_type in INPUT_TYPES:
        if message_type_name(input_type) == wanted:
            return input_type
    return None


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mfpm_replay", description="Fit every keypoint message of "
                                "bags with the node's pipeline and write the outputs to bags.")
    p.add_argument("inputs", nargs="+", metavar="IN",
                   help="input .mcap file; or several, directories (every *.mcap inside, "
                        "recursively) and globs")
    p.add_argument("-o", "--output", required=True,
                   help="output .mcap file for one input file; else a directory (one output per "
                        "input, at its path relative to the directory or glob it came from)")
    p.add_argument("--input-topic", default="/keypoints")
    p.add_argument("--input-type", default=None,
                   help="input adapter (default: from the input topic's message type)")
    p.add_argument("--camera-info-topic", default=None,
                   help="sensor_msgs/CameraInfo topic (default /camera_info, used if the bag has "
                        "it; a topic given here must exist)")
    p.add_argument("--model", default="", help="body model file (default: the open model)")
    p.add_argument("--pose-prior", choices=("open", "ranges"), default="open",
                   help="open = the shipped prior learned from CMU motion capture (default), "
                        "ranges = anatomical range limits and a pull to a neutral pose")
    p.add_argument("--gmm", default="",
                   help="SMPLify's gmm_08.pkl as the pose prior (replaces --pose-prior)")
    p.add_argument("--init", choices=("lifter", "torso"), default="lifter",
                   help="where cold fits start: the learned initial pose (default) or a neutral "
                        "pose placed by the torso")
    p.add_argument("--no-mesh", action="store_true", help="no mesh markers (joints and smpl only)")
    p.add_argument("--mesh-resolution", choices=("display", "full"), default="display",
                   help="mesh markers drawn with the model's display mesh (default; the open "
                        "model's 8000 faces) or its full mesh (24724 faces)")
    p.add_argument("--copy-input", action="store_true",
                   help="also copy every message of the input bag into the output")
    p.add_argument("--camera-height", type=float, default=None, metavar="M",
                   help="for an input bag without /tf_static: the camera's height above the "
                        "ground, to put a world frame under it")
    p.add_argument("--camera-pitch", type=float, default=0.0, metavar="DEG",
                   help="with --camera-height: how far the camera looks below the horizon")
    p.add_argument("--with-timing", action="store_true",
                   help="put the measured fit latencies into /diagnostics (without it, two "
                        "replays of one bag give byte-identical files)")
    many = p.add_argument_group("many inputs")
    many.add_argument("--jobs", type=int, default=None, metavar="N",
                      help="worker processes, each loading the model once and fitting with one "
                           "torch thread (default: the number of cores)")
    many.add_argument("--ray", default=None, metavar="ADDRESS",
                      help="run one Ray task per bag on the cluster at ADDRESS ('auto': the "
                           "running cluster, else a local instance of --jobs CPUs; 'local': a "
                           "new local instance); needs pip install mfpm_ros[ray]")
    many.add_argument("--overwrite", action="store_true",
                      help="replay inputs whose complete output exists (default: skip them)")
    p.add_argument("--json", default=None, metavar="PATH",
                   help="also write the summary (one entry per bag) as JSON to PATH ('-': "
                        "standard output, the table going to standard error)")
    return p


def replay_options(args: argparse.Namespace) -> dict:
    """`replay` keyword arguments from the command line (shared by one and many inputs)."""
    return dict(input_topic=args.input_topic, input_type=args.input_type,
                camera_info_topic=args.camera_info_topic or "/camera_info",
                camera_info_required=args.camera_info_topic is not None, model=args.model,
                mesh=not args.no_mesh, copy_input=args.copy_input, timing=args.with_timing,
                camera_height_m=args.camera_height, camera_pitch_deg=args.camera_pitch,
                pose_prior=args.pose_prior, gmm=args.gmm, init=args.init,
                mesh_resolution=args.mesh_resolution)


def replay(bag_path: str, output: str, *, input_topic: str = "/keypoints",
           input_type: str | None = None, camera_info_topic: str | None = "/camera_info",
           camera_info_required: bool = False, model: str = "", mesh: bool = True,
           copy_input: bool = False, timing: bool = False, camera_height_m: float | None = None,
           camera_pitch_deg: float = 0.0, progress: bool = False,
           on_frame=None, reuse_model: bool = False, pose_prior: str = "open", gmm: str = "",
           init: str = "lifter", mesh_resolution: str = "display") -> ReplaySummary:
    """Replays `bag_path` into `output`. Raises BagError for the input bag, ValueError for a
    bad option, ModelFileError for a bad model; nothing is left at `output` then.

    on_frame: called with no argument after each keypoint message (a progress count).
    reuse_model: keep the fitter in this process for the next bag with the same settings."""
    from msg_adapters.inputs import INPUT_TYPES, AdapterError, message_type_name

    if Path(output).resolve() == Path(bag_path).resolve():
        raise ValueError(f"output {output} is the input bag; choose another file")
    bag = open_bag(bag_path)
    bag.require_topics([input_topic])
    if camera_info_required:
        bag.require_topics([camera_info_topic])
    elif camera_info_topic not in bag.topics:
        camera_info_topic = None
    type_name = bag.topics[input_topic].type_name
    if input_type is None:
        input_type = input_type_for(type_name) if type_name else None
        if input_type is None:
            raise ValueError(f"{bag_path}: {input_topic} has type {type_name or '(none)'}, which "
                             f"no input adapter reads; give --input-type "
                             f"({', '.join(INPUT_TYPES)})")
    elif input_type not in INPUT_TYPES:
        raise ValueError(f"--input-type {input_type} is not one of {', '.join(INPUT_TYPES)}")
    elif type_name and normalize_type_name(type_name) != message_type_name(input_type):
        # Every message would be rejected: say so once, up front.
        raise ValueError(f"--input-type {input_type} reads {message_type_name(input_type)}, but "
                         f"{input_topic} in {bag_path} is {type_name}")

    has_tf = TF_STATIC_TOPIC in bag.topics
    if has_tf and camera_height_m is not None:
        raise ValueError(f"{bag_path} has its own /tf_static, which the output copies; "
                         f"--camera-height is for bags without one")
    if camera_height_m is not None and not (math.isfinite(camera_height_m) and camera_height_m > 0
                                            and math.isfinite(camera_pitch_deg)):
        raise ValueError(f"--camera-height {camera_height_m} must be positive and "
                         f"--camera-pitch {camera_pitch_deg} finite")

    # Imported only now: torch and the model load take seconds, a bad bag is refused at once.
    from mfpm_ros.ros.pipeline import Pipeline, PipelineSettings, fitter_key

    settings = PipelineSettings(input_type=input_type, model_path=model, publish_mesh=mesh,
                                pose_prior=pose_prior, gmm_path=gmm, init=init,
                                mesh_resolution=mesh_resolution)
    settings.validate()
    pipeline = Pipeline(settings, fitter=_FITTERS.get(fitter_key(settings)) if reuse_model
                        else None)
    if reuse_model:
        _FITTERS[fitter_key(settings)] = pipeline.fitter
    summary = ReplaySummary(output=str(output))
    topics = sorted(bag.topics) if copy_input else [input_topic] + (
        [camera_info_topic] if camera_info_topic else []) + ([TF_STATIC_TOPIC] if has_tf else [])
    framed: set[str] = set()      # optical frames given a camera_link above them
    bar = _progress(bag.count(input_topic), progress)
    started = time.perf_counter()
    last_diagnostics_ns = None
    log_ns = 0
    with BagWriter(output) as writer:
        for m in bag.messages(topics):
            log_ns = m.log_time_ns
            if copy_input or m.topic == TF_STATIC_TOPIC:
                writer.write(m.topic, m.raw, m.log_time_ns, m.type_name)
            if m.topic == camera_info_topic:
                try:
                    pipeline.set_camera_info(m.msg)
                except AdapterError as error:
                    print(f"mfpm_replay: camera info at {m.log_time_ns} ignored: {error}",
                          file=sys.stderr)
                continue
            if m.topic != input_topic:
                continue
            summary.frames += 1
            bar.update(1)
            if on_frame is not None:
                on_frame()
            try:
                out = pipeline.process(m.msg, m.log_time_ns)
            except AdapterError as error:
                summary.rejected += 1
                if summary.rejected <= MAX_REPORTED_REJECTS:
                    print(f"mfpm_replay: message at {m.log_time_ns} rejected: {error}",
                          file=sys.stderr)
                continue
            summary.fitted_frames += 1
            summary.people += len(out.results)
            fitted = sum(1 for r in out.results if r.fitted)
            summary.fits += fitted
            summary.failures += len(out.results) - fitted
            summary.fit_ms.append(out.fit_ms)
            if not has_tf and out.frame_id not in framed:
                framed.add(out.frame_id)
                write_tf_static(writer, camera_transforms(
                    out.frame_id, m.log_time_ns, height_m=camera_height_m,
                    pitch_rad=math.radians(camera_pitch_deg)), m.log_time_ns)
            # Joints first, as the node publishes them (ties in log time keep file order).
            for kind, msg in (("joints", out.joints), ("smpl", out.smpl), ("markers", out.markers)):
                _write(writer, kind, msg, m.log_time_ns)
            if last_diagnostics_ns is None or m.log_time_ns - last_diagnostics_ns >= DIAGNOSTICS_PERIOD_NS:
                _write(writer, "diagnostics", pipeline.diagnostics(m.log_time_ns, timing=timing),
                       m.log_time_ns)
                last_diagnostics_ns = m.log_time_ns
        if summary.frames:
            _write(writer, "diagnostics", pipeline.diagnostics(log_ns, timing=timing), log_ns)
    bar.close()
    summary.wall_s = time.perf_counter() - started
    return summary


def _write(writer: BagWriter, kind: str, msg, log_time_ns: int) -> None:
    topic, type_name = OUTPUT_TOPICS[kind]
    writer.write(topic, msg, log_time_ns, type_name)


class _NoBar:
    def update(self, _n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, enabled: bool):
    """A tqdm bar on stderr when it is a terminal (never in logs or pipes)."""
    if not enabled or not sys.stderr.isatty():
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, unit="frame", file=sys.stderr, dynamic_ncols=True, leave=False)


def single_input(inputs: list[str]) -> bool:
    """One input file (or one name that is neither a directory nor a glob): today's one-bag
    replay, OUT being the output file."""
    from mfpm_ros.bags.fleet import is_glob

    if len(inputs) != 1:
        return False
    path = Path(inputs[0])
    return path.is_file() or (not path.is_dir() and not is_glob(inputs[0]))


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if not single_input(args.inputs):
        from mfpm_ros.bags.fleet import main_many

        return main_many(args, replay_options(args))
    bag = args.inputs[0]
    try:
        summary = replay(bag, args.output, **replay_options(args), progress=True)
    except (BagError, ValueError) as error:     # ModelFileError is a ValueError
        print(f"mfpm_replay: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"mfpm_replay: interrupted; {args.output} not written", file=sys.stderr)
        return 130
    print(summary.text(), file=sys.stderr if args.json == "-" else sys.stdout)
    if args.json:
        from mfpm_ros.bags.fleet import BagResult, write_json

        write_json(args.json, [BagResult.from_summary(bag, bag, summary)], engine="single", workers=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
