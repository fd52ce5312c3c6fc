"""mfpm_fit, run as a real subprocess: OpenPose JSON in, one JSON object out."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from shared_data import shared_path
from fit_helpers import BODY_JOINTS, FRONT_POSE, WALK_POSE, detections, keypoints_3d, person_params
from mfpm_ros.bench.metrics import pa_mpjpe

ROOT = Path(__file__).resolve().parents[1]
LSP = "real/lsp_im1010_openpose.json"     # under ../shared (see shared_data.py)
KEYS = {"fitted", "reason", "betas", "global_orient", "body_pose", "transl", "joints3d", "energy",
        "timing_ms"}


def run_cli(*args, timeout=180):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "mfpm_ros.tools.fit", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, env=env, cwd=ROOT)


def openpose_json(path: Path, people) -> Path:
    path.write_text(json.dumps({"version": 1.3, "people": [
        {"person_id": [-1], "pose_keypoints_2d": np.asarray(p).reshape(-1).tolist(),
         "face_keypoints_2d": [], "hand_left_keypoints_2d": []} for p in people]}))
    return path


def test_fits_a_generated_frame(tmp_path):
    truths = [person_params(FRONT_POSE, x=-0.8, distance=3.5),
              person_params(WALK_POSE, x=0.9, distance=4.0, yaw_deg=30.0)]
    frame = openpose_json(tmp_path / "frame_000000_keypoints.json", [detections(t) for t in truths])
    proc = run_cli(frame, "--width", 1280, "--height", 720, "--fx", 900, "--fy", 900)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)                     # stdout is exactly one JSON object
    assert list(out) == ["people"] and len(out["people"]) == 2
    for person, truth in zip(out["people"], truths):
        assert KEYS <= set(person) and person["fitted"] and person["reason"] == ""
        assert len(person["betas"]) == 10 and len(person["body_pose"]) == 69
        assert np.asarray(person["joints3d"]).shape == (25, 3)
        assert {"joints", "head", "orientation", "total"} <= set(person["energy"])
        assert {"torso", "body", "head", "total"} <= set(person["timing_ms"])
        error = pa_mpjpe(np.asarray(person["joints3d"]), keypoints_3d(truth), joints=BODY_JOINTS)
        assert error < 40.0
    assert "Traceback" not in proc.stderr


def test_ablation_flags_and_inferred_image_size(tmp_path):
    kp = detections(person_params(FRONT_POSE, distance=3.0))
    frame = openpose_json(tmp_path / "f.json", [kp])
    proc = run_cli(frame, "--no-head", "--no-orientation", "--layout", "body25")
    assert proc.returncode == 0, proc.stderr
    person = json.loads(proc.stdout)["people"][0]
    assert person["fitted"], person["reason"]
    assert person["timing_ms"].get("head", 0.0) == 0.0, person["timing_ms"]   # no head stage ran
    assert "assuming a" in proc.stderr and "image" in proc.stderr      # said on stderr


def test_coco17_frame_and_zero_people(tmp_path):
    kp = detections(person_params(FRONT_POSE), layout="coco17")
    proc = run_cli(openpose_json(tmp_path / "coco.json", [kp]), "--width", 1280, "--height", 720)
    assert proc.returncode == 0, proc.stderr
    assert "coco17" in proc.stderr and json.loads(proc.stdout)["people"][0]["fitted"]
    proc = run_cli(openpose_json(tmp_path / "empty.json", []))
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == {"people": []}


@pytest.mark.shared_data(LSP)
def test_real_openpose_output():
    proc = run_cli(shared_path(LSP))
    assert proc.returncode == 0, proc.stderr
    person = json.loads(proc.stdout)["people"][0]
    assert person["fitted"]
    # a good 2D fit of a real detection: mean error a few pixels in a 153 x 192 px photo
    assert person["energy"]["mean_reproj_px"] < 4.0
    joints = np.asarray(person["joints3d"])
    assert np.isfinite(joints).all() and (joints[:, 2] > 0).all()
    # a runner in mid-stride: the thighs are well apart in 3D
    right, left = joints[10] - joints[9], joints[13] - joints[12]
    cos = right @ left / np.linalg.norm(right) / np.linalg.norm(left)
    assert np.degrees(np.arccos(cos)) > 30.0


@pytest.mark.parametrize("content, expect", [
    ("this is not json {", "not valid JSON"),
    (json.dumps({"people": [{"pose_keypoints_2d": [1.0] * 60}]}), "fits no keypoint layout"),
    (json.dumps({"frames": []}), "'people' list"),
    (json.dumps({"people": [{"pose_keypoints_2d": ["a", 2, 3]}]}), "non-number"),
    (json.dumps([1, 2, 3]), "'people' list"),
])
def test_malformed_input_gives_one_error_line(tmp_path, content, expect):
    frame = tmp_path / "bad.json"
    frame.write_text(content)
    proc = run_cli(frame)
    assert proc.returncode != 0 and proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    assert str(frame) in lines[0] and expect in lines[0]


def test_unusable_model_and_missing_file(tmp_path):
    frame = openpose_json(tmp_path / "f.json", [detections(person_params(FRONT_POSE))])
    broken = tmp_path / "model.npz"
    broken.write_bytes(b"PK\x03\x04 truncated")
    for proc, name in ((run_cli(frame, "--model", broken), broken),
                       (run_cli(tmp_path / "nope.json"), tmp_path / "nope.json"),
                       (run_cli(frame, "--gmm", tmp_path / "gmm_08.pkl"), tmp_path / "gmm_08.pkl")):
        assert proc.returncode != 0 and proc.stdout == ""
        lines = proc.stderr.strip().splitlines()
        assert lines and str(name) in lines[-1] and "Traceback" not in proc.stderr
        assert sum("error" in line for line in lines) == 1


@pytest.mark.parametrize("means_shape, problem", [((8, 60), "means"), ((0, 69), "means")])
def test_gmm_file_of_the_wrong_size(tmp_path, means_shape, problem):
    """A GMM pickle in SMPLify's layout but of the wrong size: one error naming the file."""
    import pickle

    k = max(means_shape[0], 1)
    gmm = tmp_path / "gmm_08.pkl"
    gmm.write_bytes(pickle.dumps({"means": np.zeros(means_shape),
                                  "covars": np.tile(np.eye(69), (k, 1, 1)),
                                  "weights": np.full(k, 1.0 / k)}, protocol=2))
    frame = openpose_json(tmp_path / "f.json", [detections(person_params(FRONT_POSE))])
    proc = run_cli(frame, "--gmm", gmm)
    assert proc.returncode != 0 and proc.stdout == "" and "Traceback" not in proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert str(gmm) in last and problem in last and "shape" in last
