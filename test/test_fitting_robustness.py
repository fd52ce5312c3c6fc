"""Hostile but valid input to the optimiser: every output is finite or the person is reported as
not fitted, never a NaN in any field; and where the input still determines the body, the fit is
the one the clean input gives.

Bounds are about twice the value measured here (the fitter of 2026-12-16, 1 torch thread),
stated beside each."""
from __future__ import annotations

import numpy as np
import pytest

from fit_helpers import (BODY_JOINTS, CAMERA, FRONT_POSE, WALK_POSE, assert_all_finite, detections,
                         keypoints_3d, person_params)
from mfpm_ros.bench.metrics import pa_mpjpe
from mfpm_ros.model.body_model import load_body_model
from mfpm_ros.fitting import Camera, FitConfig, Fitter, Tracker
from mfpm_ros.model.keypoints import LAYOUTS

NAMES = LAYOUTS["body25"]


@pytest.fixture(scope="module")
def fitter():
    return Fitter(load_body_model(), FitConfig())


@pytest.fixture(scope="module")
def front(fitter):
    """The FRONT_POSE person 3 m away, its clean keypoints and their fit."""
    truth = person_params(FRONT_POSE)
    keypoints = detections(truth)
    return truth, keypoints, fitter.fit(keypoints[None], "body25", CAMERA)[0]


def _check(results, expect_people):
    assert len(results) == expect_people
    for r in results:
        assert_all_finite(r)
        assert r.fitted or r.reason
    return results


def test_collinear_points(fitter):
    k = len(NAMES)
    vertical = np.zeros((k, 3))
    vertical[:, 0] = 640.0
    vertical[:, 1] = np.linspace(100.0, 600.0, k)
    vertical[:, 2] = 0.9
    diagonal = vertical.copy()
    diagonal[:, 0] = np.linspace(300.0, 900.0, k)
    same_point = vertical.copy()
    same_point[:, :2] = (640.0, 360.0)
    results = _check(fitter.fit(np.stack([vertical, diagonal, same_point]), "body25", CAMERA), 3)
    assert not results[2].fitted and "degenerate" in results[2].reason


def test_ten_pixel_person(fitter):
    kp = detections(person_params(FRONT_POSE, distance=3.0))
    centre = kp[:, :2].mean(0)
    height = np.ptp(kp[:, 1])
    tiny = kp.copy()
    tiny[:, :2] = (kp[:, :2] - centre) * (10.0 / height) + centre
    result = _check(fitter.fit(tiny[None], "body25", CAMERA), 1)[0]
    assert result.fitted, result.reason
    # As far away as a body 10 px tall is: 3 m x (its height in px) / 10. Measured 123 m of
    # 148 m (17 % near); bound 35 %.
    implied_m = 3.0 * height / 10.0
    assert abs(result.transl[2] - implied_m) < 0.35 * implied_m, (result.transl, implied_m)


def test_person_cut_by_the_border(fitter):
    """Keypoints beyond the image are what a detector cannot see: they are ignored exactly like
    missing ones, and the visible body is fitted; clamped to the edge they are wrong data, still
    a finite fit. With too few torso points left the person is not fitted, with the reason."""
    truth = person_params(WALK_POSE, x=1.95, distance=3.0, yaw_deg=30.0)
    kp = detections(truth)
    outside = kp[:, 0] >= CAMERA.width
    assert 5 <= outside.sum() < 15                     # a hand, a leg, the face cut
    cut = kp.copy()
    cut[outside] = 0.0                                 # the detector's "missing"
    clipped = kp.copy()
    clipped[:, 0] = np.minimum(clipped[:, 0], CAMERA.width - 1)  # or clamped to the edge
    beyond, missing, clamped = _check(fitter.fit(np.stack([kp, cut, clipped]), "body25", CAMERA), 3)
    assert beyond.fitted and missing.fitted and clamped.fitted
    np.testing.assert_allclose(beyond.joints3d, missing.joints3d, atol=1e-9)
    visible = [i for i in BODY_JOINTS if not outside[i]]
    true_joints = keypoints_3d(truth)
    # Measured: PA-MPJPE of the visible joints 31.5 mm, pelvis depth 0.7 % far (the torso start,
    # the ranges prior); the pelvis 1.9 % near with the lifter's start and the open prior.
    assert pa_mpjpe(missing.joints3d, true_joints, joints=visible) < 65.0
    assert abs(missing.joints3d[8, 2] / true_joints[8, 2] - 1) < 0.04
    # Further out only two torso points are in view: not fitted, and it says why.
    far_out = detections(person_params(WALK_POSE, x=2.1, distance=3.0, yaw_deg=30.0))
    far_out[far_out[:, 0] >= CAMERA.width] = 0.0
    [result] = _check(fitter.fit(far_out[None], "body25", CAMERA), 1)
    assert not result.fitted and "torso" in result.reason


def test_coordinates_of_a_million_pixels():
    # A body this small in its image leans on the pose prior: the bounds hold with the ranges
    # prior's pull to a straight standing pose; the open prior, learned from motion with bent
    # knees, bends FRONT_POSE's straight legs [measured with a build of it: the pelvis 29 % too near].
    fitter = Fitter(load_body_model(), FitConfig(), pose_prior="ranges")
    truth = person_params(FRONT_POSE)
    kp = detections(truth)
    plain = fitter.fit(kp[None], "body25", CAMERA)[0]
    true_joints = keypoints_3d(truth)
    huge = kp.copy()
    huge[:, :2] += 1e6
    results = _check(fitter.fit(huge[None], "body25", CAMERA), 1)
    assert not results[0].fitted                     # outside the 1280x720 image: ignored
    # The same pixels scaled by 1000 in a camera 1000x larger (focal length and image): the same
    # problem in other units, so the same fit (measured: equal to 2e-10 m).
    scaled = kp.copy()
    scaled[:, :2] *= 1e3                            # a person a million pixels tall
    wide = Camera(fx=9e5, fy=9e5, cx=6.4e5, cy=3.6e5, width=1.28e6, height=7.2e5)
    [result] = _check(fitter.fit(scaled[None], "body25", wide), 1)
    np.testing.assert_allclose(result.joints3d, plain.joints3d, atol=1e-6)
    # The person 10^6 px from the origin of a 2.1e6 px image around them: fitted at the right
    # place and depth. Not as well as in a 720 px image: the data term is weighed relative to the
    # image height, so a body that fills 0.02 % of the image leans on the priors. Measured:
    # PA-MPJPE 87 mm (5 mm in the 720 px image), pelvis depth 3.5 % near.
    big = Camera(fx=900.0, fy=900.0, cx=1e6 + 640.0, cy=1e6 + 360.0, width=2.1e6, height=2.1e6)
    [result] = _check(fitter.fit(huge[None], "body25", big), 1)
    assert result.fitted, result.reason
    assert abs(result.joints3d[8, 2] / true_joints[8, 2] - 1) < 0.07
    assert np.linalg.norm(result.joints3d[8, :2] - true_joints[8, :2]) < 0.1
    assert pa_mpjpe(result.joints3d, true_joints, joints=BODY_JOINTS) < 175.0


def test_all_confidences_tiny(fitter):
    kp = detections(person_params(WALK_POSE, yaw_deg=40.0))
    kp[:, 2] = 1e-6
    _check(fitter.fit(kp[None], "body25", CAMERA), 1)
    lenient = Fitter(fitter.model, FitConfig(min_confidence=0.0))
    result = _check(lenient.fit(kp[None], "body25", CAMERA), 1)[0]
    assert result.fitted                          # weak but consistent data still fit


def test_garbage_values_everywhere(fitter, front):
    _, clean, plain = front
    rng = np.random.default_rng(7)
    kp = np.stack([clean] * 6)
    kp[0] = np.inf
    kp[1, :, 2] = -1.0                                # negative confidences
    kp[2, :, 2] = 7.0                                 # > 1
    kp[3] = rng.uniform(-1e9, 1e9, kp[3].shape)
    kp[4, ::2] = np.nan
    kp[5, :, :2] = rng.uniform(0, 720, (len(NAMES), 2))   # points all over the image
    results = _check(fitter.fit(kp, "body25", CAMERA), 6)
    # Nothing usable (inf, no positive confidence, points far outside the image, every other
    # point NaN: two torso points left): not fitted, each saying why.
    for i in (0, 1, 3, 4):
        assert not results[i].fitted and results[i].reason, i
    # Confidences above 1 are confidence 1: the clean fit exactly.
    assert results[2].fitted
    np.testing.assert_allclose(results[2].joints3d, plain.joints3d, atol=1e-9)
    # Random points are a (nonsense) person: a finite fit; nothing else can be said.
    assert results[5].fitted


def test_bad_camera_and_bad_warm_start(fitter, front):
    _, clean, cold = front
    kp = clean[None]
    nan_camera = Camera(fx=float("nan"), fy=900.0, cx=640.0, cy=360.0, width=1280, height=720)
    results = _check(fitter.fit(kp, "body25", nan_camera), 1)
    assert not results[0].fitted and "camera" in results[0].reason
    # A corrupted previous fit is not used: the result is the cold fit (a warm start from the
    # good previous fit is a different, warm fit, so this tells the two apart).
    poisoned = fitter.fit(kp, "body25", CAMERA)[0]
    poisoned.body_pose[:] = np.nan
    [ignored] = _check(fitter.fit(kp, "body25", CAMERA, init=[poisoned]), 1)
    assert "warm" not in ignored.iterations, ignored.iterations
    np.testing.assert_allclose(ignored.joints3d, cold.joints3d, atol=1e-9)
    [warm] = _check(fitter.fit(kp, "body25", CAMERA, init=[cold]), 1)
    assert "warm" in warm.iterations
    tracker = Tracker(fitter)
    for stamp in (0, 10**18, -5, 3):                  # jumps and stamps going backwards
        _check(tracker.step(stamp, kp, "body25", CAMERA), 1)
