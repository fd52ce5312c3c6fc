"""``python -m mfpm_ros.bench.bag_open --gb 1``: how long `open_bag` takes on a large bag.

Writes a bag of about ``--gb`` GB to a temporary directory (30 Hz frames: a 100 kB
sensor_msgs/CompressedImage of incompressible bytes, as a JPEG camera stream stores, and a
keypoint message), then times, interleaved in this one process, `open_bag` (the summary only)
and `open_bag(full_check=True)` (every record from the first to the last byte, chunk CRCs
included: what opening cost before the summary was used), and deletes the bag.
"""
from __future__ import annotations

import argparse
import os
import struct
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mfpm_ros.bags.mcap_io import BagWriter, open_bag

IMAGE_BYTES = 100_000
RATE_HZ = 30


def _compressed_image_cdr(stamp_ns: int, payload: bytes) -> bytes:
    """sensor_msgs/CompressedImage as CDR: header (stamp, frame_id), format, data."""
    def string(text: str) -> bytes:
        raw = text.encode() + b"\0"
        return struct.pack("<I", len(raw)) + raw

    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    body = struct.pack("<iI", sec, nsec) + string("camera")
    body += b"\0" * (-len(body) % 4) + string("jpeg")
    body += b"\0" * (-len(body) % 4) + struct.pack("<I", len(payload)) + payload
    return b"\x00\x01\x00\x00" + body


def write_large_bag(path: Path, gigabytes: float, seed: int = 0) -> int:
    """Writes the bag; returns its message count."""
    rng = np.random.default_rng(seed)
    frames = int(gigabytes * 1e9 / IMAGE_BYTES)
    keypoints = {"layout": {"dim": [{"label": "person", "size": 1, "stride": 75},
                                    {"label": "keypoint", "size": 25, "stride": 3},
                                    {"label": "xyc", "size": 3, "stride": 1}],
                            "data_offset": 0},
                 "data": [0.5] * 75}
    start_ns = 1_700_000_000_000_000_000
    with BagWriter(path) as writer:
        for i in range(frames):
            stamp = start_ns + i * 1_000_000_000 // RATE_HZ
            writer.write("/camera/image/compressed",
                         _compressed_image_cdr(stamp, rng.bytes(IMAGE_BYTES)), stamp,
                         "sensor_msgs/msg/CompressedImage")
            writer.write("/keypoints", keypoints, stamp, "std_msgs/msg/Float32MultiArray")
        return writer.message_count


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mfpm_bag_open_bench", description=__doc__.splitlines()[0])
    p.add_argument("--gb", type=float, default=1.0, help="bag size in GB (default 1)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--dir", default=None, help="where to write the bag (default: a temp dir)")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(dir=args.dir, prefix="mfpm_bag_open_") as tmp:
        path = Path(tmp) / "large.mcap"
        started = time.perf_counter()
        count = write_large_bag(path, args.gb)
        size = path.stat().st_size
        print(f"wrote {path}: {size / 1e9:.2f} GB, {count} messages in "
              f"{time.perf_counter() - started:.0f} s", flush=True)
        times: dict[str, list[float]] = {"summary": [], "full_check": []}
        for _ in range(args.repeats):
            for name, full in (("full_check", True), ("summary", False)):
                t0 = time.perf_counter()
                bag = open_bag(path, full_check=full)
                times[name].append(time.perf_counter() - t0)
                assert bag.message_count == count
        for name, values in times.items():
            print(f"open_bag {name:>10}: median {np.median(values) * 1e3:9.1f} ms "
                  f"(runs: {', '.join(f'{v * 1e3:.1f}' for v in values)} ms)")
        print(f"load average: {' '.join(Path('/proc/loadavg').read_text().split()[:3])}"
              if os.path.exists("/proc/loadavg") else "")
    return 0


if __name__ == "__main__":
    sys.exit(main())
