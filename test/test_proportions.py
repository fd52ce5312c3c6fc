"""The benchmark's `proportions` setting: bodies far from the adult mean, made by Anny itself
(children 1.0-1.5 m, adults with shoulders 25 % narrower or wider and torsos 15 % shorter or
longer for their height), and a short benchmark run over them. Real Anny, real fits.

The bodies are cached in .cache/bench_bodies (made here when missing: Anny's model with its
local changes is built once, about a minute, then read from .cache/anny)."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch


@pytest.fixture(scope="module")
def bodies():
    from mfpm_ros.bench.synth import anny_bodies
    return anny_bodies.load()


def test_bodies_have_the_asked_proportions(bodies):
    from mfpm_ros.bench.synth.anny_bodies import BODIES_PER_GROUP, GROUPS
    assert len(bodies) == len(GROUPS) * BODIES_PER_GROUP
    assert [str(g) for g in bodies.group[:len(GROUPS)]] == list(GROUPS)   # interleaved
    child = bodies.group == "child"
    assert (bodies.height[child] >= 0.98).all() and (bodies.height[child] <= 1.52).all()
    assert np.ptp(bodies.height[child]) > 0.35                           # spread over the range
    assert (bodies.age[child] < 13.5).all()
    adults = ~child
    assert (bodies.age[adults] >= 18).all() and (bodies.height[adults] > 1.40).all()
    for group, key, factor in (("narrow_shoulders", "shoulder_factor", 0.75),
                               ("wide_shoulders", "shoulder_factor", 1.25),
                               ("short_torso", "torso_factor", 0.85),
                               ("long_torso", "torso_factor", 1.15)):
        values = getattr(bodies, key)[bodies.group == group]
        np.testing.assert_allclose(values, factor, atol=0.005, err_msg=group)


def test_bodies_are_outside_the_fitted_models_shape_space(bodies):
    """The benchmark's point: the fitted model's 10 betas reproduce none of these bodies
    exactly (Anny's local changes are not in its shape space), unlike the adults it was built
    from (1.2 mm)."""
    from mfpm_ros.model.body_model import load_body_model

    model = load_body_model(dtype=torch.float64)
    n = model.surface_vertex_count
    sd = model.shapedirs.numpy()[:n]
    fitted = model.v_template.numpy()[None, :n] + np.einsum("vin,bn->bvi", sd, bodies.betas)
    resid = np.linalg.norm(fitted - bodies.vertices[:, :n], axis=-1).mean(axis=1)
    # Measured: mean vertex residual per body 4.4-11.4 mm for the adults of changed
    # proportions (their joints 8-17 mm off on average, up to 64 mm), 1.7-4.1 mm for children.
    changed = bodies.group != "child"
    assert np.median(resid[changed]) > 0.003, resid[changed]


def test_a_sequence_of_a_proportions_body(bodies):
    """make_sequence poses the cached body itself: its 3D ground truth is the body's joints,
    and its smpl betas are the body's nearest model shape."""
    from mfpm_ros.bench.synth import make_sequence

    seq = make_sequence("Walking", seconds=0.2, seed=3, setting="proportions", body=5)
    assert seq.people[0].body == str(bodies.group[5]) == "child"
    np.testing.assert_allclose(seq.people[0].betas, bodies.betas[5])
    joints = seq.frames[0].joints3d[0]                       # BODY_25, metres
    nose_to_ankles = np.linalg.norm(joints[0] - 0.5 * (joints[11] + joints[14]))
    assert 0.75 < nose_to_ankles < 1.35, nose_to_ankles    # a child 1.1 m tall
    assert seq.frames[0].keypoints.shape == (1, 25, 3)
    # the mesh is the body's own: the posed surface is as tall as the child
    v = seq.vertices(0)[0]
    assert len(v) == bodies.vertices.shape[1]


def test_short_proportions_benchmark(tmp_path, bodies):
    js = tmp_path / "p.json"
    cmd = [sys.executable, "-m", "mfpm_ros.bench.cli", "--setting", "proportions",
           "--actions", "Walking", "--frames", "5", "--methods", "mfpm", "--json", str(js)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(js.read_text())
    block = result["settings"]["proportions"]["methods"]["mfpm"]
    assert block["frames"] == 5 and block["pa_mpjpe_mm"]["Walking"] > 0
    # five clips of one action: one body of each group (consecutive cached bodies)
    assert set(block["by_body"]) == {"child", "narrow_shoulders", "wide_shoulders",
                                     "short_torso", "long_torso"}
    for group, entry in block["by_body"].items():
        assert entry["frames"] == 1 and entry["pa_mpjpe_mm"] is not None, group
    assert "**By body" in proc.stdout and "| method | child |" in proc.stdout


# --- the cold start on bodies of other proportions ----------------------------------------------
# Exact keypoints of a child 1.22 m tall (9 years) and of an adult 1.70 m tall whose shoulders
# are 25 % narrow for the height, made by Anny (outside the fitted model's shape space), standing
# straight (fit_helpers.FRONT_POSE), seen from the front and turned 30 degrees. Measured (limb
# PA-MPJPE: BODY_25 without the head points; facing error), front / 30 degrees:
# - the default fit (the lifter's start, the open pose prior): child 26.9 / 33.8 mm, 1.9 / 3.1
#   deg; narrow shoulders 43.9 / 54.5 mm, 1.9 / 5.8 deg. The open prior bends straight legs (CMU
#   knees are rarely straight): with the ranges prior the same start gives 16.0 / 17.9 and
#   32.0 / 19.0 mm.
# - the torso start with the ranges prior (the proportions handling alone): child 17.2 / 16.6
#   mm, 0.0 / 1.7 deg; narrow 22.8 / 19.6 mm, 0.3 / 10.1 deg.
# - the mean-proportions torso start turned the narrow-shouldered body 22-24 degrees away.
# Bounds about 1.5x (the default) and 1.8x (the torso start); the facing bound is the 15.
CHILD, NARROW = 15, 6
COLD_FACING_DEG = 15.0
DEFAULT_BOUNDS_MM = {("child", 0): 40.0, ("child", 30): 50.0, ("narrow", 0): 65.0, ("narrow", 30): 80.0}
TORSO_BOUNDS_MM = {("child", 0): 30.0, ("child", 30): 30.0, ("narrow", 0): 40.0, ("narrow", 30): 40.0}


def _cold_fit(bodies, k, yaw_deg, config, pose_prior="open"):
    from fit_helpers import (BODY_JOINTS, CAMERA, FRONT_POSE, detections, facing_yaw_deg,
                             keypoints_3d, model64, person_params)
    from mfpm_ros.bench.metrics import pa_mpjpe
    from mfpm_ros.fitting import Fitter

    model, _ = model64()
    body = bodies.model_for(model, k)
    truth = person_params(FRONT_POSE, betas=bodies.betas[k], yaw_deg=yaw_deg, distance=3.0)
    result = Fitter(model, config, pose_prior=pose_prior).fit(
        detections(truth, model=body)[None], "body25", CAMERA)[0]
    assert result.fitted, result.reason
    gt = keypoints_3d(truth, model=body)
    facing = abs((facing_yaw_deg(result.joints3d) - facing_yaw_deg(gt) + 180.0) % 360.0 - 180.0)
    return facing, pa_mpjpe(result.joints3d, gt, joints=BODY_JOINTS)


@pytest.mark.parametrize("who,k", [("child", CHILD), ("narrow", NARROW)])
@pytest.mark.parametrize("yaw_deg", [0, 30])
@pytest.mark.parametrize("start", ["default", "torso"])
def test_cold_start_of_a_child_and_narrow_shoulders(bodies, who, k, yaw_deg, start):
    from mfpm_ros.fitting import FitConfig

    assert (str(bodies.group[k]), round(float(bodies.height[k]), 2)) in \
        (("child", 1.22), ("narrow_shoulders", 1.70))
    if start == "default":
        facing, error = _cold_fit(bodies, k, yaw_deg, FitConfig())
        bound = DEFAULT_BOUNDS_MM[who, yaw_deg]
    else:
        facing, error = _cold_fit(bodies, k, yaw_deg, FitConfig(init="torso"), "ranges")
        bound = TORSO_BOUNDS_MM[who, yaw_deg]
    assert facing < COLD_FACING_DEG, f"facing {facing:.1f} deg off"
    assert error < bound, f"limb PA-MPJPE {error:.1f} mm"


def test_mean_proportions_cold_start_turns_narrow_shoulders_away(bodies):
    """The old cold start (the torso start's turn from the mean model's widths, the mean-adult
    shape prior's strength) reads the narrow shoulders of a body facing the camera as a turn:
    the torso-start test above can fail."""
    from mfpm_ros.fitting import FitConfig

    facing, _ = _cold_fit(bodies, NARROW, 0, FitConfig.mean_proportions(init="torso"))
    assert facing > COLD_FACING_DEG, f"facing {facing:.1f} deg off"
