"""A one-minute mfpm_soak: play (looped demo bag) -> mfpm_node -> record over DDS.

The node must keep up without losing frames it was given, stay current, and not grow: its
resident memory at the end may exceed the value after the warm-up by at most
RSS_GROWTH_BOUND_MB. (The 30-minute figures are in the README; `make soak` runs it.)
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MINUTES = 1.0
# Growth allowed between the end of the warm-up (20 % of the run: model, torch kernels and the
# first fits have allocated by then) and the end. A leak of one keypoint message (~0.5 kB) or
# one fit result per frame would be ~1-5 MB per minute at 30 Hz and is not caught here; the
# bound catches a leak of meshes (~2 MB each at 10 Hz: 1 GB per minute) or of queued frames.
RSS_GROWTH_BOUND_MB = 64.0


def test_soak_one_minute(tmp_path):
    out = tmp_path / "soak"
    figures = tmp_path / "soak.json"
    done = subprocess.run([sys.executable, "-m", "mfpm_ros.bags.soak", "--minutes", str(MINUTES),
                           "--out", str(out), "--json", str(figures)],
                          capture_output=True, text=True, cwd=REPO, timeout=600)
    assert done.returncode == 0, done.stderr + done.stdout
    print(done.stdout)
    result = json.loads(figures.read_text())
    # Every published frame reached the node, and every one was fitted or counted as dropped
    # (drop_policy latest keeps the node current when it cannot fit them all).
    assert result["frames_in"] > 0
    assert result["node_frames_in"] + result["node_dropped"] == result["frames_in"]
    assert result["frames_out"] == result["node_frames_in"]
    assert result["node_rejected"] == 0
    assert result["rss_growth_mb"] <= RSS_GROWTH_BOUND_MB, result["rss_samples_mb"]
