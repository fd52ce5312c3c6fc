"""mfpm_bench end to end on a tiny subset: the JSON keys users and tools read, and the plots."""

import json
import math
import subprocess
import sys

import pytest

from mfpm_ros.bench.plan import METHODS  # lifter_only, smplify, mfpm_no_head, mfpm_init_torso, ...


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    js, plots = out / "r.json", out / "plots"
    # --quick with a subset: one action, two evaluation frames (a front-ish and a back-ish clip).
    cmd = [sys.executable, "-m", "mfpm_ros.bench.cli", "--quick", "--setting", "both",
           "--actions", "Walking", "--frames", "2", "--json", str(js), "--plots", str(plots)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(js.read_text()), proc.stdout, plots


def test_json_has_the_issue_keys(bench_run):
    result, _, _ = bench_run
    assert set(result["settings"]) == {"same-model", "mismatch"}
    for setting, block in result["settings"].items():
        assert set(block["methods"]) == set(METHODS)
        for m, d in block["methods"].items():
            for key in ("pa_mpjpe_mm", "pa_mpjpe_sum14_mm"):
                assert set(d[key]) >= {"Walking", "mean"}, (setting, m, key)
                assert d[key]["Walking"] is not None and d[key]["Walking"] >= 0
            # The paper's figure is the sum over the 14 joints: 14 x the mean per frame.
            assert math.isclose(d["pa_mpjpe_sum14_mm"]["Walking"], 14 * d["pa_mpjpe_mm"]["Walking"],
                                rel_tol=1e-9)
            assert 0.0 <= d["flip_rate"] <= 1.0
            assert isinstance(d["head_err_deg"], float) and 0 <= d["head_err_deg"] <= 180
            assert set(d["latency_ms"]) >= {"cold_p50", "cold_p95", "warm_p50", "warm_p95"}
            assert d["latency_ms"]["cold_p50"] > 0
            assert d["mpjpe_pelvis_mm"]["Walking"] >= 0 and d["max_sum14_mm"]["Walking"] >= 0
            assert d["frames"] == 2
        assert block["methods"]["mfpm_tracking"]["latency_ms"]["warm_p50"] is None or \
            block["methods"]["mfpm_tracking"]["latency_ms"]["warm_p50"] > 0
    meta = result["meta"]
    assert meta["command"].startswith("mfpm_bench") and "--quick" in meta["command"]
    assert meta["torch_threads"] >= 1 and meta["date_utc"] and meta["machine"]["cpu_count"]
    assert meta["peak_rss_mb"] > 0


def test_tables_and_plots(bench_run):
    _, stdout, plots = bench_run
    # Markdown tables in the paper's shape: methods as rows, actions as columns.
    assert "| method | Walking | mean |" in stdout
    for m in METHODS:
        assert f"| {m} |" in stdout
    for name in ("error_per_action.png", "latency.png", "fits.png"):
        p = plots / name
        assert p.exists() and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_arguments_exit_cleanly():
    proc = subprocess.run([sys.executable, "-m", "mfpm_ros.bench.cli", "--actions", "Juggling"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "unknown sequence 'Juggling'" in proc.stderr
    assert "Traceback" not in proc.stderr
