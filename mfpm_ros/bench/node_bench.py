"""mfpm_node_bench (`make node-bench`): mfpm_node end to end through DDS.

    python -m mfpm_ros.bench.node_bench [--people 1] [--minutes 5] [--rate 30] [--cores 2]
                                        [--json FILE]

Starts mfpm_node as a separate process (drop_policy none, mesh at 10 Hz) on a private
localhost-only ROS domain, publishes synthetic keypoints of ``--people`` people walking side by
side (mfpm_ros.bench.synth, with detector noise) and listens to ~/joints and ~/markers. Prints
(no pass/fail):

1. capacity: the highest rate the node sustains with drop_policy none, measured with a few
   frames in flight (a new frame is published whenever one comes back, so no queue builds up);
2. steady run at --rate for --minutes: output rate, latency from publish to the ~/joints
   message arriving here (p50/p95/p99/max), the mesh rate, and the node's resident memory
   (psutil) sampled over time.

Targets (2 cores, mesh at 10 Hz, 30 Hz in, drop_policy none, 5 minutes): 30 Hz out with no
growing queue; latency node receipt -> ~/joints p50 <= 20 ms for one person, p50 <= 40 ms and
p95 <= 100 ms for two; RSS <= 1.5 GB. With --cores N (default 2) the node and this script are
pinned to N CPUs so a bigger machine reports 2-core figures. ``make node-bench`` runs one and
two people.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

# A marker array this big carries a mesh (joints and skeleton alone are ~10 KB).
MESH_BYTES = 100_000
WINDOW = 3                      # frames in flight during the capacity phase


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mfpm_node_bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--people", type=int, default=1, help="people in every frame (default 1)")
    p.add_argument("--minutes", type=float, default=5.0, help="length of the steady run (default 5)")
    p.add_argument("--rate", type=float, default=30.0,
                   help="input rate of the steady run, Hz (default 30)")
    p.add_argument("--capacity-seconds", type=float, default=20.0,
                   help="length of the capacity phase (default 20 s; 0 skips it)")
    p.add_argument("--cores", type=int, default=2, help="CPUs to pin node and bench to (0 = no pinning)")
    p.add_argument("--input-type", default="float32_multiarray",
                   choices=("float32_multiarray", "pose_array"))
    p.add_argument("--mesh-rate", type=float, default=10.0, help="mesh_rate_hz (default 10)")
    p.add_argument("--rss-every", type=float, default=30.0, help="seconds between memory samples")
    p.add_argument("--node-param", action="append", default=[], metavar="NAME:=VALUE",
                   help="another node parameter (repeatable), e.g. warm_lifter_pull:=0")
    p.add_argument("--json", help="also write the figures to this file")
    return p


class Bench:
    def __init__(self, args: argparse.Namespace) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from mfpm_ros.bench.synth import make_sequence

        self.args = args
        self.domain = 150 + os.getpid() % 80          # away from the tests' 1..101
        os.environ.update(ROS_DOMAIN_ID=str(self.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        os.environ.pop("ROS_LOCALHOST_ONLY", None)
        seq = make_sequence("Walking", people=args.people, seconds=10.0, rate_hz=30.0, seed=5,
                            view_deg=30.0)
        # every frame with all of them in view (a walking loop can leave the image briefly)
        self.keypoints = [f.keypoints for f in seq.frames if len(f.keypoints) == args.people]
        if not self.keypoints:
            raise RuntimeError(f"no frame of the synthetic walk shows all {args.people} people")

        self.log = tempfile.NamedTemporaryFile(prefix="mfpm_node_bench_", suffix=".log", delete=False)
        command = [sys.executable, "-m", "mfpm_ros.ros.node", "--ros-args",
                   "-p", "drop_policy:=none", "-p", f"input_type:={args.input_type}",
                   "-p", "publish_mesh:=true", "-p", f"mesh_rate_hz:={float(args.mesh_rate)}",
                   "-p", f"focal_length_px:={float(seq.fit_camera.fx)}",
                   "-p", f"image_width:={seq.fit_camera.width}",
                   "-p", f"image_height:={seq.fit_camera.height}"]
        for param in args.node_param:
            if ":=" not in param:
                raise SystemExit(f"mfpm_node_bench: --node-param wants NAME:=VALUE, not {param!r}")
            command += ["-p", param]
        self.node_process = subprocess.Popen(command, stdout=self.log, stderr=subprocess.STDOUT,
                                             stdin=subprocess.DEVNULL, env=dict(os.environ),
                                             start_new_session=True)
        if args.cores:
            cpus = sorted(os.sched_getaffinity(0))[:args.cores]
            os.sched_setaffinity(0, cpus)
            os.sched_setaffinity(self.node_process.pid, cpus)
            self.cpus = cpus
        else:
            self.cpus = sorted(os.sched_getaffinity(0))

        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=self.domain)
        self.ros = rclpy.create_node("mfpm_node_bench", context=self.context)
        self.arrivals: list[float] = []          # monotonic arrival time of each ~/joints
        self.arrival_wall_ns: list[int] = []     # the same on the wall clock (the node's clock)
        self.raw_joints: list[bytes] = []
        self.mesh_arrivals: list[float] = []
        self._lock = threading.Lock()
        self._arrived = threading.Condition(self._lock)   # notified on every ~/joints
        from geometry_msgs.msg import PoseArray
        from std_msgs.msg import Float32MultiArray
        from visualization_msgs.msg import MarkerArray

        self.msg_type = Float32MultiArray if args.input_type == "float32_multiarray" else PoseArray
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        # Raw subscriptions: this process only needs arrival times (and sizes), and decoding
        # meshes in Python would steal the node's CPU time on a 2-core machine.
        self.ros.create_subscription(PoseArray, "/mfpm/joints", self._on_joints, reliable, raw=True)
        self.ros.create_subscription(MarkerArray, "/mfpm/markers", self._on_markers, reliable,
                                     raw=True)
        from diagnostic_msgs.msg import DiagnosticArray
        self.node_report: dict[str, str] = {}
        self.ros.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)
        self.publisher = self.ros.create_publisher(self.msg_type, "/keypoints", reliable)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.ros)
        self._stop = threading.Event()
        self._spinner = threading.Thread(target=self._spin, daemon=True)
        self._spinner.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def _on_joints(self, raw: bytes) -> None:
        with self._arrived:
            self.arrivals.append(time.monotonic())
            self.arrival_wall_ns.append(time.time_ns())
            self.raw_joints.append(raw)       # decoded after the run (the header stamp)
            self._arrived.notify_all()

    def _on_diagnostics(self, msg) -> None:
        self.node_report = {kv.key: kv.value for status in msg.status for kv in status.values}

    def _on_markers(self, raw: bytes) -> None:
        if len(raw) > MESH_BYTES:
            with self._lock:
                self.mesh_arrivals.append(time.monotonic())

    def message(self, index: int):
        """Frame `index` of the loop, as the node's input type, stamped now."""
        keypoints = self.keypoints[index % len(self.keypoints)]
        from msg_adapters.encoders import keypoint_message

        input_type = "float32_multiarray" if self.msg_type.__name__ == "Float32MultiArray" else "pose_array"
        return keypoint_message(input_type, keypoints, self.ros.get_clock().now().nanoseconds)

    def wait(self, predicate, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if self.node_process.poll() is not None:
                raise RuntimeError(f"mfpm_node exited ({self.node_process.returncode}); "
                                   f"log: {self.log.name}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"timed out waiting for {what}; node log: {self.log.name}")
            time.sleep(0.05)

    def received(self) -> int:
        with self._lock:
            return len(self.arrivals)

    def rss_mb(self) -> float:
        import psutil

        return psutil.Process(self.node_process.pid).memory_info().rss / 2**20

    # -- phases --------------------------------------------------------------------------------

    def start(self) -> None:
        self.wait(lambda: self.ros.count_publishers("/mfpm/joints") > 0, 300, "the node to start")
        self.wait(lambda: self.publisher.get_subscription_count() > 0, 60, "the node's subscription")
        time.sleep(1.0)                                   # let every endpoint match
        sent = self.received()
        for i in range(30):                               # warm-up: first fits, allocator
            self.publisher.publish(self.message(i))
            time.sleep(0.05)
        self.wait(lambda: self.received() >= sent + 30, 120, "the warm-up frames")

    def capacity(self, seconds: float) -> float:
        """Frames per second with WINDOW frames in flight (no backlog can form)."""
        first, sent = self.received(), 0
        started = time.monotonic()
        while time.monotonic() - started < seconds:
            # Sleep on the arrival condition, not in a polling loop: on 2 cores a busy bench
            # would steal the node's CPU and measure itself.
            with self._arrived:
                self._arrived.wait_for(lambda: sent - (len(self.arrivals) - first) < WINDOW, 5.0)
            self.publisher.publish(self.message(sent))
            sent += 1
        self.wait(lambda: self.received() >= first + sent, 60, "the capacity phase's frames")
        return (self.received() - first) / (time.monotonic() - started)

    def steady(self, rate_hz: float, minutes: float) -> dict:
        first = self.received()
        published: list[float] = []
        published_wall_ns: list[int] = []
        rss: list[tuple[float, float]] = [(0.0, self.rss_mb())]
        period = 1.0 / rate_hz
        count = int(round(minutes * 60.0 * rate_hz))
        started = time.monotonic()
        next_rss = started + self.args.rss_every
        for i in range(count):
            # Build first, then stamp: latency counts from the publish call.
            msg = self.message(i)
            published.append(time.monotonic())
            published_wall_ns.append(time.time_ns())
            self.publisher.publish(msg)
            now = time.monotonic()
            if now >= next_rss:
                rss.append((now - started, self.rss_mb()))
                next_rss += self.args.rss_every
            delay = started + (i + 1) * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        publish_end = time.monotonic()
        # A node slower than the input has a backlog to work off: wait for it at the rate it
        # has been delivering (plus two minutes), so its latency is measured, not a timeout.
        delivered = max(self.received() - first, 1)
        backlog_s = (count - delivered) * (publish_end - started) / delivered
        self.wait(lambda: self.received() >= first + count, 120 + 1.2 * backlog_s,
                  "the steady run's frames")
        rss.append((time.monotonic() - started, self.rss_mb()))
        time.sleep(1.5)                                   # one more /diagnostics report
        report = dict(self.node_report)
        with self._lock:
            arrivals = self.arrivals[first:first + count]
            arrival_wall_ns = self.arrival_wall_ns[first:first + count]
            raws = self.raw_joints[first:first + count]
            meshes = [t for t in self.mesh_arrivals if started <= t]
        # drop_policy none, reliable: output k answers input k.
        latency_ms = (np.asarray(arrivals) - np.asarray(published)) * 1e3
        # The split: a float32_multiarray frame is stamped when the node takes it, so
        # publish -> receipt is DDS in and the wait for the executor, receipt -> arrival the
        # node's queue, fit and DDS out (node and bench share the wall clock).
        from geometry_msgs.msg import PoseArray
        from rclpy.serialization import deserialize_message
        receipt_ns = []
        for raw in raws:
            stamp = deserialize_message(raw, PoseArray).header.stamp
            receipt_ns.append(stamp.sec * 1_000_000_000 + stamp.nanosec)
        to_node_ms = (np.asarray(receipt_ns) - np.asarray(published_wall_ns)) / 1e6
        in_node_ms = (np.asarray(arrival_wall_ns) - np.asarray(receipt_ns)) / 1e6
        duration = arrivals[-1] - published[0]
        return {
            "input_rate_hz": count / (publish_end - started),
            "output_rate_hz": (count - 1) / (arrivals[-1] - arrivals[0]) if count > 1 else 0.0,
            "frames": count,
            "latency_ms": {q: float(np.percentile(latency_ms, v)) for q, v in
                           (("p50", 50), ("p95", 95), ("p99", 99), ("max", 100))},
            "publish_to_receipt_ms": {q: float(np.percentile(to_node_ms, v)) for q, v in
                                      (("p50", 50), ("p95", 95), ("max", 100))},
            "receipt_to_joints_ms": {q: float(np.percentile(in_node_ms, v)) for q, v in
                                     (("p50", 50), ("p95", 95), ("max", 100))},
            "latency_last_minute_p50_ms": float(np.percentile(
                latency_ms[np.asarray(published) >= publish_end - 60.0], 50)),
            "receipt_to_joints_first_minute_p50_ms": float(np.percentile(
                in_node_ms[np.asarray(published) < started + 60.0], 50)),
            "receipt_to_joints_last_minute_p50_ms": float(np.percentile(
                in_node_ms[np.asarray(published) >= publish_end - 60.0], 50)),
            "mesh_rate_hz": len(meshes) / duration if duration > 0 else 0.0,
            "rss_mb": rss,
            # The node's own figures (its fit time per frame, recent frames; drops must be 0).
            "node_fit_ms": {"mean": report.get("fit_latency_mean_ms"),
                            "p95": report.get("fit_latency_p95_ms")},
            "node_dropped": report.get("dropped"),
        }

    def close(self) -> int:
        import rclpy

        if self.node_process.poll() is None:
            self.node_process.send_signal(signal.SIGINT)
            try:
                self.node_process.wait(20)
            except subprocess.TimeoutExpired:
                self.node_process.kill()
        self._stop.set()                   # the spinner first: rcl must not be torn down under it
        self._spinner.join(5.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.ros.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.log.close()
        return self.node_process.wait()


def _report(results: dict) -> str:
    steady = results["steady"]
    lat = steady["latency_ms"]
    lines = [
        f"mfpm_node bench: {results['cpus']} CPU(s) {results['cpu_list']}, "
        f"{results['people']} {'person' if results['people'] == 1 else 'people'}, "
        f"input {results['input_type']}, drop_policy none, mesh_rate_hz {results['mesh_rate_hz']}",
    ]
    if results.get("capacity_hz") is not None:
        lines.append(f"  capacity (sustained, {WINDOW} frames in flight): {results['capacity_hz']:.1f} Hz"
                     f"   target >= 30 Hz")
    lines += [
        f"  steady run: {steady['frames']} frames at {steady['input_rate_hz']:.1f} Hz in, "
        f"{steady['output_rate_hz']:.1f} Hz out, mesh {steady['mesh_rate_hz']:.1f} Hz",
        f"  latency publish -> ~/joints: p50 {lat['p50']:.1f} ms, p95 {lat['p95']:.1f} ms, "
        f"p99 {lat['p99']:.1f} ms, max {lat['max']:.1f} ms"
        f"  (last minute p50 {steady['latency_last_minute_p50_ms']:.1f} ms)",
        "  of which publish -> node receipt: p50 {p50:.1f} p95 {p95:.1f} max {max:.1f} ms".format(
            **steady["publish_to_receipt_ms"]) if results["input_type"] == "float32_multiarray" else
        "  (split needs float32_multiarray input)",
        "           receipt -> ~/joints here: p50 {p50:.1f} p95 {p95:.1f} max {max:.1f} ms".format(
            **steady["receipt_to_joints_ms"]) + ("   target p50 <= 20 ms" if results["people"] == 1
                                                 else "   target p50 <= 40 ms, p95 <= 100 ms")
        if results["input_type"] == "float32_multiarray" else "",
        f"  queue: node receipt -> ~/joints p50 in the first minute "
        f"{steady['receipt_to_joints_first_minute_p50_ms']:.1f} ms, last minute "
        f"{steady['receipt_to_joints_last_minute_p50_ms']:.1f} ms (a growing queue shows as a rise)",
        "  node resident memory (MB) over time (s): " + ", ".join(
            f"{t:.0f}s {mb:.0f}" for t, mb in steady["rss_mb"]),
        f"  node's own report: fit mean {steady['node_fit_ms']['mean']} ms, p95 "
        f"{steady['node_fit_ms']['p95']} ms (last frames), dropped {steady['node_dropped']}",
        f"  RSS at the end {steady['rss_mb'][-1][1]:.0f} MB   target <= 1536 MB after 5 minutes",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    bench = Bench(args)
    code = 1
    try:
        bench.start()
        capacity = bench.capacity(args.capacity_seconds) if args.capacity_seconds > 0 else None
        steady = bench.steady(args.rate, args.minutes)
        results = {"cpus": len(bench.cpus), "cpu_list": bench.cpus, "input_type": args.input_type,
                   "people": args.people,
                   "mesh_rate_hz": args.mesh_rate, "capacity_hz": capacity, "steady": steady,
                   "minutes": args.minutes, "node_params": list(args.node_param)}
        print(_report(results))
        if args.json:
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            Path(args.json).write_text(json.dumps(results, indent=2))
        code = 0
    except KeyboardInterrupt:
        code = 130
    except RuntimeError as error:
        print(f"mfpm_node_bench: {error}", file=sys.stderr)
    finally:
        exit_code = bench.close()
        if exit_code != 0:
            print(f"mfpm_node_bench: the node exited with {exit_code}; log: {bench.log.name}",
                  file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
