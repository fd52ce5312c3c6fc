"""Many inputs per run: mfpm_fit over a directory of OpenPose frames, mfpm_replay over a
directory of bags with a process pool and with Ray; a corrupt bag fails alone, a rerun skips
finished outputs, Ctrl-C leaves nothing partial and no worker behind."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from fit_helpers import FRONT_POSE, WALK_POSE, detections, person_params
from shared_data import shared_path
from test_bag_errors import record_boundaries
from mfpm_ros.bags.make_bag import make_bag
from mfpm_ros.bags.mcap_io import open_bag
from mfpm_ros.bags.replay import replay
from mfpm_ros.tools import fit

REPO = Path(__file__).resolve().parents[1]
LSP = "real/lsp_im1010_openpose.json"
TIMEOUT_S = 600


def _run(module: str, *args, timeout: float = TIMEOUT_S) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *map(str, args)], capture_output=True,
                          text=True, cwd=REPO, timeout=timeout,
                          env=dict(os.environ, PYTHONPATH=str(REPO)))


def _openpose(path: Path, people) -> Path:
    path.write_text(json.dumps({"version": 1.3, "people": [
        {"person_id": [-1], "pose_keypoints_2d": np.asarray(p).reshape(-1).tolist()}
        for p in people]}))
    return path


def _without_timing(people: list[dict]) -> list[dict]:
    """A person's fit without its wall-clock timings (the only field that differs by run)."""
    return [{k: v for k, v in p.items() if k != "timing_ms"} for p in people]


# --------------------------------------------------------------------------- mfpm_fit


@pytest.mark.shared_data(LSP)
def test_fit_directory_gives_one_result_per_frame_as_one_file_runs_do(tmp_path, capsys):
    frames = tmp_path / "frames"
    frames.mkdir()
    shutil.copy(shared_path(LSP), frames / "frame_10_lsp.json")          # real OpenPose output
    _openpose(frames / "frame_2.json", [detections(person_params(FRONT_POSE, x=-0.7)),
                                        detections(person_params(WALK_POSE, x=0.8, yaw_deg=30))])
    _openpose(frames / "frame_9.json", [])
    expected_order = ["frame_2.json", "frame_9.json", "frame_10_lsp.json"]   # numbers by value

    done = _run("mfpm_ros.tools.fit", frames)
    assert done.returncode == 0, done.stderr
    lines = [json.loads(line) for line in done.stdout.splitlines()]
    assert [Path(line["file"]).name for line in lines] == expected_order
    assert [len(line["people"]) for line in lines] == [2, 0, 1]

    out = tmp_path / "out"
    assert fit.main([str(frames), "-o", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(expected_order)
    capsys.readouterr()
    for line in lines:
        path = Path(line["file"])
        assert fit.main([str(path)]) == 0                  # the one-file run, as today
        single = json.loads(capsys.readouterr().out)
        assert list(single) == ["people"]
        written = json.loads((out / path.name).read_text())
        assert list(written) == ["people"]
        assert _without_timing(line["people"]) == _without_timing(single["people"]), path.name
        assert _without_timing(written["people"]) == _without_timing(single["people"]), path.name
    assert lines[2]["people"][0]["fitted"]


def test_fit_track_keeps_track_ids_through_a_sequence(tmp_path):
    frames = tmp_path / "video"
    frames.mkdir()
    for i in range(4):           # two people walking right, 3 cm a frame
        _openpose(frames / f"video_{i:012d}_keypoints.json",
                  [detections(person_params(FRONT_POSE, x=-0.8 + 0.03 * i, distance=3.5)),
                   detections(person_params(WALK_POSE, x=0.9 + 0.03 * i, distance=4.0,
                                            yaw_deg=30.0))])
    done = _run("mfpm_ros.tools.fit", frames, "--track", "--width", 1280, "--height", 720,
                "--fx", 900)
    assert done.returncode == 0, done.stderr
    lines = [json.loads(line) for line in done.stdout.splitlines()]
    assert len(lines) == 4
    ids = [[p["track_id"] for p in line["people"]] for line in lines]
    assert ids[0][0] != ids[0][1] and all(frame_ids == ids[0] for frame_ids in ids), ids
    for line in lines[1:]:       # warm starts from the previous frame (or a warm fit redone cold)
        for person in line["people"]:
            assert person["fitted"]
            assert "warm" in person["iterations"] or any(k.startswith("cold_")
                                                         for k in person["iterations"])
    assert all("warm" not in p["iterations"] for p in lines[0]["people"])    # first frame: cold


# --------------------------------------------------------------------------- mfpm_replay


def _same_file(reference: Path, output: Path) -> None:
    """Byte for byte: serialisation is deterministic and replay keeps wall-clock latencies out
    of /diagnostics, so a worker's output is exactly the one-bag replay's."""
    assert output.read_bytes() == reference.read_bytes(), output


def _bag_names(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


GOOD = ["a.mcap", "robot2/b.mcap", "robot2/c.mcap"]
BAD = "robot3/corrupt.mcap"


@pytest.fixture(scope="module")
def bag_dir(tmp_path_factory):
    """Four small bags in subdirectories, one with a damaged chunk (it opens: the damage shows
    when a worker reads it), and what a one-bag replay (`replay`, what `mfpm_replay IN -o OUT`
    runs) writes for each good one."""
    root = tmp_path_factory.mktemp("fleet")
    bags = root / "bags"
    for i, name in enumerate(GOOD + [BAD]):
        (bags / name).parent.mkdir(parents=True, exist_ok=True)
        make_bag(str(bags / name), sequence="demo", seconds=0.12, seed=i)
    data = bytearray((bags / BAD).read_bytes())
    data[record_boundaries(bytes(data))[1] + 120] ^= 0xFF
    (bags / BAD).write_bytes(bytes(data))
    references = root / "single"
    for name in GOOD:
        replay(str(bags / name), str(references / name))
    return bags, references


def _results(path: Path) -> dict[str, dict]:
    return {row["bag"]: row for row in json.loads(path.read_text())["bags"]}


def test_replay_directory_pool_skip_and_overwrite(bag_dir, tmp_path):
    bags, references = bag_dir
    out = tmp_path / "out"
    done = _run("mfpm_ros.bags.replay", bags, "-o", out, "--jobs", 2, "--json",
                tmp_path / "run1.json")
    assert done.returncode == 1, done.stderr
    assert "Traceback" not in done.stderr
    errors = [line for line in done.stderr.splitlines() if line.startswith("mfpm_replay: error:")]
    assert len(errors) == 1 and str(bags / BAD) in errors[0] and "corrupt" in errors[0], errors
    assert _bag_names(out) == GOOD                      # no output, no temporary file for it
    for name in GOOD:
        _same_file(references / name, out / name)
    rows = _results(tmp_path / "run1.json")
    assert {n: r["result"] for n, r in rows.items()} == {**{n: "ok" for n in GOOD}, BAD: "failed"}
    assert "corrupt" in rows[BAD]["reason"]
    for name in GOOD:
        assert rows[name]["frames"] == open_bag(bags / name).count("/keypoints")
        assert rows[name]["fitted_pct"] == 100.0 and rows[name]["frames_per_s"] > 0
    table = done.stdout.splitlines()
    assert table[0].split() == ["bag", "frames", "people", "fitted", "%", "frames/s", "result"]
    assert any(line.startswith(BAD) and "failed" in line for line in table)

    stamps = {name: (out / name).stat().st_mtime_ns for name in GOOD}
    done = _run("mfpm_ros.bags.replay", bags, "-o", out, "--jobs", 2, "--json",
                tmp_path / "run2.json")
    assert done.returncode == 1, done.stderr              # the corrupt bag still fails
    rows = _results(tmp_path / "run2.json")
    assert {n: rows[n]["result"] for n in GOOD} == {n: "skipped" for n in GOOD}
    assert {name: (out / name).stat().st_mtime_ns for name in GOOD} == stamps

    done = _run("mfpm_ros.bags.replay", bags, "-o", out, "--jobs", 2, "--overwrite", "--json",
                tmp_path / "run3.json")
    assert done.returncode == 1, done.stderr
    rows = _results(tmp_path / "run3.json")
    assert {n: rows[n]["result"] for n in GOOD} == {n: "ok" for n in GOOD}
    for name in GOOD:
        assert (out / name).stat().st_mtime_ns != stamps[name]
        _same_file(references / name, out / name)


def test_replay_on_a_local_ray_instance(bag_dir, tmp_path):
    pytest.importorskip("ray")          # a skip fails this suite: Ray is in the test block
    bags, references = bag_dir
    out = tmp_path / "out"
    done = _run("mfpm_ros.bags.replay", bags, "-o", out, "--ray", "local", "--jobs", 2,
                "--json", "-")
    assert done.returncode == 1, done.stderr
    data = json.loads(done.stdout)
    assert data["total"]["engine"] == "ray" and data["total"]["workers"] == 2
    rows = {row["bag"]: row for row in data["bags"]}
    assert {n: rows[n]["result"] for n in GOOD} == {n: "ok" for n in GOOD}
    assert rows[BAD]["result"] == "failed" and "corrupt" in rows[BAD]["reason"]
    assert _bag_names(out) == GOOD
    for name in GOOD:
        _same_file(references / name, out / name)


def test_sigint_leaves_no_partial_output_and_no_worker(tmp_path):
    bags = tmp_path / "bags"
    bags.mkdir()
    for i in range(3):
        make_bag(str(bags / f"long{i}.mcap"), sequence="demo", seconds=4.0, seed=i)
    out = tmp_path / "out"
    # Ctrl-C's default action for the child, as a terminal gives it: a suite started in the
    # background of a script (`make test &`) inherits SIGINT ignored, and Python keeps that
    proc = subprocess.Popen([sys.executable, "-m", "mfpm_ros.bags.replay", str(bags), "-o",
                             str(out), "--jobs", "2"], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONPATH=str(REPO)),
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 300
        while not list(out.glob(".*.partial")):     # the workers are writing their outputs
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no worker started writing"
            time.sleep(0.1)
        workers = psutil.Process(proc.pid).children(recursive=True)
        assert len(workers) >= 2
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "interrupted" in stderr and "Traceback" not in stderr, stderr
    assert not [p for p in out.rglob("*") if p.name.endswith(".partial")]
    for finished in out.rglob("*.mcap"):           # a bag that finished before Ctrl-C is whole
        open_bag(finished)
    psutil.wait_procs(workers, timeout=10)
    assert not [w for w in workers if w.is_running() and w.status() != psutil.STATUS_ZOMBIE]
