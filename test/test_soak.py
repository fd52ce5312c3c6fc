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
# first fits have allocated by then) and the end: about twice the largest growth measured on
# the 2-core machine (one minute: +2 MB at load 4-7, +7.5 MB (671 -> 679 MB) at load 14 with
# fewer fits; 30 minutes: +3.9 MB). A leak of one mesh per fitted frame (~1.4 MB, ~20 fits/s)
# would add hundreds of MB a minute; one keypoint message per frame (~0.5 kB at 30 Hz) ~1 MB
# is below this.
RSS_GROWTH_BOUND_MB = 16.0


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
