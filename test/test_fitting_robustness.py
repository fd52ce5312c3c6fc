"""Hostile but valid input to the optimiser: every output is finite or the
person is reported as not fitted; never a NaN in any field."""
from __future__ import annotations

import numpy as np
import pytest

from fit_helpers import CAMERA, FRONT_POSE, WALK_POSE, assert_all_finite, detections, person_params
from mfpm_ros.model.body_model import load_body_model
from mfpm_ros.fitting import Camera, FitConfig, Fitter, Tracker
from mfpm_ros.model.keypoints import LAYOUTS

NAMES = LAYOUTS["body25"]


@pytest.fixture(scope="module")
def fitter():
    return Fitter(load_body_model(), FitConfig())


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
    if result.fitted:
        assert result.transl[2] > 20.0           # far away, not nonsense


def test_person_cut_by_the_border(fitter):
    truth = person_params(WALK_POSE, x=2.1, distance=3.0, yaw_deg=30.0)
    kp = detections(truth)
    assert (kp[:, 0] >= CAMERA.width).any() and (kp[:, 0] < CAMERA.width).any()
    cut = kp.copy()
    cut[cut[:, 0] >= CAMERA.width] = 0.0             # the detector's "missing"
    clipped = kp.copy()
    clipped[:, 0] = np.minimum(clipped[:, 0], CAMERA.width - 1)  # or clamped to the edge
    _check(fitter.fit(np.stack([kp, cut, clipped]), "body25", CAMERA), 3)


def test_coordinates_of_a_million_pixels(fitter):
    kp = detections(person_params(FRONT_POSE))
    huge = kp.copy()
    huge[:, :2] += 1e6
    results = _check(fitter.fit(huge[None], "body25", CAMERA), 1)
    assert not results[0].fitted                     # outside the 1280x720 image: ignored
    # the same person in a camera whose image really is that large
    big = Camera(fx=900.0, fy=900.0, cx=1e6 + 640.0, cy=1e6 + 360.0, width=2.1e6, height=2.1e6)
    _check(fitter.fit(huge[None], "body25", big), 1)
    scaled = kp.copy()
    scaled[:, :2] *= 1e3                            # a person a million pixels tall
    wide = Camera(fx=9e5, fy=9e5, cx=6.4e5, cy=3.6e5, width=1.28e6, height=7.2e5)
    _check(fitter.fit(scaled[None], "body25", wide), 1)


def test_all_confidences_tiny(fitter):
    kp = detections(person_params(WALK_POSE, yaw_deg=40.0))
    kp[:, 2] = 1e-6
    _check(fitter.fit(kp[None], "body25", CAMERA), 1)
    lenient = Fitter(fitter.model, FitConfig(min_confidence=0.0))
    result = _check(lenient.fit(kp[None], "body25", CAMERA), 1)[0]
    assert result.fitted                          # weak but consistent data still fit


def test_garbage_values_everywhere(fitter):
    rng = np.random.default_rng(7)
    kp = np.stack([detections(person_params(FRONT_POSE))] * 6)
    kp[0] = np.inf
    kp[1, :, 2] = -1.0                                # negative confidences
    kp[2, :, 2] = 7.0                                 # > 1
    kp[3] = rng.uniform(-1e9, 1e9, kp[3].shape)
    kp[4, ::2] = np.nan
    kp[5, :, :2] = rng.uniform(0, 720, (len(NAMES), 2))   # points all over the image
    _check(fitter.fit(kp, "body25", CAMERA), 6)


def test_bad_camera_and_bad_warm_start(fitter):
    kp = detections(person_params(FRONT_POSE))[None]
    nan_camera = Camera(fx=float("nan"), fy=900.0, cx=640.0, cy=360.0, width=1280, height=720)
    results = _check(fitter.fit(kp, "body25", nan_camera), 1)
    assert not results[0].fitted and "camera" in results[0].reason
    poisoned = fitter.fit(kp, "body25", CAMERA)[0]
    poisoned.body_pose[:] = np.nan                     # a corrupted previous fit is not used
    _check(fitter.fit(kp, "body25", CAMERA, init=[poisoned]), 1)
    tracker = Tracker(fitter)
    for stamp in (0, 10**18, -5, 3):                  # jumps and stamps going backwards
        _check(tracker.step(stamp, kp, "body25", CAMERA), 1)
