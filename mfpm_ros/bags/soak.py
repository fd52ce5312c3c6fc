"""mfpm_soak: play -> mfpm_node -> record for M minutes; frames, drops, latency and memory.

    mfpm_soak --minutes M [--bag bags/demo.mcap] [--rate 1] [--drop-policy latest|none]
              [--out out/soak] [--json PATH]

bags/demo.mcap is played in a loop (`mfpm_play --loop`) into mfpm_node on a private ROS domain;
`mfpm_record` records /mfpm/joints and /diagnostics. At the end it prints:
- frames in (published by the player) and out (recorded /mfpm/joints), and the node's own
  frames_in / dropped / rejected counters from its last /diagnostics;
- latency p50/p95/p99 of each output: recorder receive time minus the output's header stamp
  (the node stamps headerless input on receipt, so this is node receipt -> fit -> publish ->
  delivered; the player-to-node hop, well under a millisecond on one machine, is not in it);
- the node's resident memory (psutil) at the start (after the warm-up) and the end, and the
  peak, sampled every few seconds.
Not part of `make test`; test/test_soak.py runs a one-minute version.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mfpm_ros.bags.mcap_io import BagError, open_bag
from mfpm_ros.ros.processes import (LiveRun, LiveRunError, find_bag, node_command, play_command,
                               published_counts, record_command)

SAMPLE_PERIOD_S = 5.0
START_TIMEOUT_S = 180.0


@dataclass
class SoakResult:
    minutes: float
    drop_policy: str
    frames_in: int = 0              # /keypoints published by the player
    frames_out: int = 0             # /mfpm/joints recorded
    node_frames_in: int = 0         # the node's counters (last /diagnostics): frames processed,
    node_dropped: int = 0           # frames skipped to stay current (drop_policy latest),
    node_rejected: int = 0          # malformed frames
    latency_ms: dict = field(default_factory=dict)      # p50, p95, p99, max
    rss_mb: dict = field(default_factory=dict)          # start (after warm-up), end, peak
    rss_samples_mb: list = field(default_factory=list)  # [(seconds, MB)]
    warmup_s: float = 0.0

    @property
    def rss_growth_mb(self) -> float:
        return self.rss_mb.get("end", 0.0) - self.rss_mb.get("start", 0.0)

    def text(self) -> str:
        lat = self.latency_ms
        return "\n".join([
            f"mfpm_soak: {self.minutes:g} min, drop_policy {self.drop_policy}",
            f"  frames in {self.frames_in}, out {self.frames_out}; the node processed "
            f"{self.node_frames_in}, dropped {self.node_dropped}, rejected {self.node_rejected}",
            f"  latency (node receipt -> output delivered) p50 {lat.get('p50', float('nan')):.1f} ms, "
            f"p95 {lat.get('p95', float('nan')):.1f} ms, p99 {lat.get('p99', float('nan')):.1f} ms, "
            f"max {lat.get('max', float('nan')):.1f} ms",
            f"  node resident memory: start {self.rss_mb.get('start', 0):.0f} MB (after "
            f"{self.warmup_s:.0f} s warm-up), end {self.rss_mb.get('end', 0):.0f} MB, peak "
            f"{self.rss_mb.get('peak', 0):.0f} MB (growth {self.rss_growth_mb:+.1f} MB)",
        ])


def _diagnostic_values(msg) -> dict[str, str]:
    return {kv.key: kv.value for status in msg.status for kv in status.values}


def _int(values: dict, key: str) -> int:
    try:
        return int(float(values.get(key, "0")))
    except ValueError:
        return 0


def analyse(recorded: Path, result: SoakResult) -> None:
    latencies, last_diagnostics = [], {}
    bag = open_bag(recorded)
    for m in bag.messages([t for t in ("/mfpm/joints", "/diagnostics") if t in bag.topics]):
        stamp = m.msg.header.stamp.sec * 1_000_000_000 + m.msg.header.stamp.nanosec
        if m.topic == "/mfpm/joints":
            latencies.append((m.log_time_ns - stamp) * 1e-6)
        else:
            last_diagnostics = _diagnostic_values(m.msg)
    result.frames_out = len(latencies)
    if latencies:
        lat = np.asarray(latencies)
        result.latency_ms = {"p50": float(np.percentile(lat, 50)), "p95": float(np.percentile(lat, 95)),
                             "p99": float(np.percentile(lat, 99)), "max": float(lat.max())}
    result.node_frames_in = _int(last_diagnostics, "frames_in")
    result.node_dropped = _int(last_diagnostics, "dropped")
    result.node_rejected = _int(last_diagnostics, "rejected")


def soak(minutes: float, *, bag: Path, out_dir: Path, rate: float = 1.0,
         drop_policy: str = "latest", warmup_s: float | None = None) -> SoakResult:
    import psutil

    duration_s = minutes * 60.0
    warmup_s = min(30.0, 0.2 * duration_s) if warmup_s is None else warmup_s
    result = SoakResult(minutes=minutes, drop_policy=drop_policy, warmup_s=warmup_s)
    camera = next(open_bag(bag).messages(["/camera_info"])).msg
    recorded = out_dir / "soak.mcap"
    with LiveRun(out_dir / "logs") as run:
        node = run.start("node", node_command({"drop_policy": drop_policy,
                                               "focal_length_px": float(camera.k[0])}))
        recorder = run.start("record", record_command(recorded, "--topics", "/mfpm/joints",
                                                      "/diagnostics"))
        recorder.wait_for("recording /mfpm/joints", START_TIMEOUT_S)
        recorder.wait_for("recording /diagnostics", START_TIMEOUT_S)
        player = run.start("play", play_command(bag, "--loop", "--rate", str(rate), "--topics",
                                                "/camera_info", "/keypoints",
                                                "--wait-for-subscribers"))
        process = psutil.Process(node.pid)
        started = time.monotonic()
        next_report = 60.0
        while (elapsed := time.monotonic() - started) < duration_s:
            for child in (node, recorder, player):
                child.check()
            rss = process.memory_info().rss / 2**20
            result.rss_samples_mb.append((round(elapsed, 1), round(rss, 1)))
            if elapsed >= next_report:
                print(f"mfpm_soak: {elapsed / 60:.0f} of {minutes:g} min, node {rss:.0f} MB",
                      file=sys.stderr, flush=True)
                next_report += 60.0
            time.sleep(min(SAMPLE_PERIOD_S, max(0.1, duration_s - elapsed)))
        result.rss_samples_mb.append((round(time.monotonic() - started, 1),
                                      round(process.memory_info().rss / 2**20, 1)))
        player.stop()
        result.frames_in = published_counts(player.output()).get("/keypoints", 0)
        # Let the node finish the frame it holds and publish one more /diagnostics (1 Hz).
        time.sleep(2.5)
        recorder.stop()
        node.stop()
    after = [mb for t, mb in result.rss_samples_mb if t >= warmup_s] or [result.rss_samples_mb[-1][1]]
    result.rss_mb = {"start": after[0], "end": result.rss_samples_mb[-1][1],
                     "peak": max(mb for _, mb in result.rss_samples_mb)}
    analyse(recorded, result)
    return result


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mfpm_soak", description="Soak test: play -> node -> record "
                                "for M minutes, then frames, drops, latency and memory.")
    p.add_argument("--minutes", type=float, required=True)
    p.add_argument("--bag", default=None, help="bag to loop (default: the committed demo.mcap)")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    p.add_argument("--drop-policy", default="latest", choices=("latest", "none"))
    p.add_argument("--warmup-s", type=float, default=None,
                   help="memory 'start' is taken after this (default: 20%% of the run, at most 30 s)")
    p.add_argument("--out", default="out/soak", help="directory for soak.mcap and the logs")
    p.add_argument("--json", default=None, help="also write the figures as JSON here")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if not args.minutes > 0:
        print("mfpm_soak: error: --minutes must be positive", file=sys.stderr)
        return 2
    bag = Path(args.bag) if args.bag else find_bag("demo.mcap")
    try:
        result = soak(args.minutes, bag=bag, out_dir=Path(args.out), rate=args.rate,
                      drop_policy=args.drop_policy, warmup_s=args.warmup_s)
    except (BagError, LiveRunError) as error:
        print(f"mfpm_soak: error: {error}", file=sys.stderr)
        return 1
    print(result.text())
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(asdict(result) | {"rss_growth_mb": result.rss_growth_mb},
                                              indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
