"""Metrics: Procrustes, PA-MPJPE, the paper's sum, flips and head direction (plain numpy)."""

import numpy as np
import pytest

from mfpm_ros.bench import metrics as M


def _rot(axis, deg):
    """Rotation matrix (3,3) about a unit axis (Rodrigues), independent of the code under test."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    t = np.radians(deg)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * k @ k


def _skeleton():
    """A plausible BODY_25 skeleton facing +z (body's left = +x, up = +y), metres. (25,3)."""
    j = np.zeros((25, 3))
    j[M.MID_HIP] = [0, 0, 0]
    j[M.NECK] = [0, 0.5, 0]
    j[M.NOSE] = [0, 0.65, 0.1]
    j[M.L_SHOULDER], j[M.R_SHOULDER] = [0.18, 0.48, 0], [-0.18, 0.48, 0]
    j[M.L_ELBOW], j[M.R_ELBOW] = [0.2, 0.2, 0.02], [-0.2, 0.2, 0.02]
    j[M.L_WRIST], j[M.R_WRIST] = [0.22, -0.05, 0.1], [-0.22, -0.05, 0.1]
    j[M.L_HIP], j[M.R_HIP] = [0.1, -0.05, 0], [-0.1, -0.05, 0]
    j[M.L_KNEE], j[M.R_KNEE] = [0.11, -0.45, 0.05], [-0.11, -0.45, 0.02]
    j[M.L_ANKLE], j[M.R_ANKLE] = [0.12, -0.85, 0], [-0.12, -0.85, -0.01]
    j[M.L_EYE], j[M.R_EYE] = [0.03, 0.65, 0.08], [-0.03, 0.65, 0.08]
    j[M.L_EAR], j[M.R_EAR] = [0.07, 0.65, 0.0], [-0.07, 0.65, 0.0]
    j[19:] = np.array([[0.12, -0.9, 0.15], [0.16, -0.9, 0.13], [0.12, -0.9, -0.05],
                       [-0.12, -0.9, 0.15], [-0.16, -0.9, 0.13], [-0.12, -0.9, -0.05]])
    return j


def test_eval14_are_the_documented_joints():
    assert len(M.EVAL14) == 14 == len(set(M.EVAL14)) == len(M.EVAL14_NAMES)
    # Every limb joint of BODY_25 (shoulders..ankles except MidHip), the neck and the nose.
    assert set(M.EVAL14) == {0, 1, 2, 3, 4, 5, 6, 7, 9, 10, 11, 12, 13, 14}


def test_pa_mpjpe_zero_for_similarity_copy():
    gt = _skeleton()
    copy = 2.7 * gt @ _rot([0.3, 1, -0.2], 73).T + np.array([1.0, -2.0, 5.0])
    assert M.pa_mpjpe(copy, gt) == pytest.approx(0.0, abs=1e-6)
    assert M.pa_sum14(copy, gt) == pytest.approx(0.0, abs=1e-5)
    # Batched form gives the same per body.
    b = M.pa_mpjpe(np.stack([copy, gt]), np.stack([gt, gt]))
    assert b.shape == (2,) and np.allclose(b, 0.0, atol=1e-6)
    # But pelvis-aligned MPJPE sees the rotation and scale.
    assert M.mpjpe_pelvis(copy, gt) > 100.0


def test_pa_mpjpe_hand_computed_small_example():
    # Square (+-1, +-1, 0); the prediction lifts the corners in a saddle pattern by
    # +h, -h, +h, -h. By hand: the centroid stays 0; the cross-covariance sum g p^T equals
    # sum g g^T = diag(4, 4, 0) because sum s_i g_i = 0, so R = I; the scale is
    # trace / sum |p|^2 = 8 / (8 + 4 h^2) = 2 / (2 + h^2). Every corner then has the error
    # |g - s p| = sqrt(2 (1 - s)^2 + (s h)^2).
    gt = np.array([[1, 1, 0], [-1, 1, 0], [-1, -1, 0], [1, -1, 0]], float)
    h = 0.1
    pred = gt + h * np.array([1, -1, 1, -1])[:, None] * np.array([0, 0, 1.0])
    _, (s, r, t) = M.procrustes_align(pred, gt, return_transform=True)
    s_hand = 2 / (2 + h ** 2)
    assert np.allclose(r[0], np.eye(3), atol=1e-12) and s[0] == pytest.approx(s_hand)
    expected_mm = np.sqrt(2 * (1 - s_hand) ** 2 + (s_hand * h) ** 2) * 1000.0
    assert expected_mm == pytest.approx(99.75, abs=0.01)   # the number, worked out once
    assert M.pa_mpjpe(pred, gt, joints=None) == pytest.approx(expected_mm, rel=1e-9)
    assert M.pa_sum14(pred, gt, joints=None) == pytest.approx(4 * expected_mm, rel=1e-9)


def test_pa_never_mirrors():
    gt = _skeleton()
    mirrored = gt * np.array([-1.0, 1.0, 1.0])       # a reflection is not a rigid motion
    assert M.pa_mpjpe(mirrored, gt) > 5.0
    _, (s, r, t) = M.procrustes_align(mirrored, gt, return_transform=True)
    assert np.linalg.det(r[0]) == pytest.approx(1.0)


def test_mpjpe_pelvis_hand_computed():
    gt = _skeleton()
    pred = gt + np.array([3.0, 0.0, 0.0])            # translation only: zero
    assert M.mpjpe_pelvis(pred, gt) == pytest.approx(0.0, abs=1e-9)
    pred = gt.copy()
    pred[M.L_WRIST] += [0, 0, 0.14]                  # one of 14 joints off by 140 mm
    assert M.mpjpe_pelvis(pred, gt) == pytest.approx(10.0)


def test_facing_and_flip():
    gt = _skeleton()
    assert np.allclose(M.facing_direction(gt), [0, 0, 1], atol=1e-9)
    turned = gt @ _rot([0, 1, 0], 180).T + np.array([0, 0, 3.0])
    assert M.facing_error_deg(turned, gt) == pytest.approx(180.0, abs=1e-6)
    assert M.is_flip(turned, gt)
    slight = gt @ _rot([0, 1, 0], 30).T
    assert M.facing_error_deg(slight, gt) == pytest.approx(30.0, abs=1e-6)
    assert not M.is_flip(slight, gt)
    flags = M.is_flip(np.stack([turned, slight, gt]), np.stack([gt, gt, gt]))
    assert flags.tolist() == [True, False, False]
    # PA-MPJPE alone hides a pure turn: the reason the flip metric exists.
    assert M.pa_mpjpe(turned, gt) == pytest.approx(0.0, abs=1e-6)


def test_head_direction_independent_of_torso():
    gt = _skeleton()
    assert np.allclose(M.head_direction(gt), [0, 0, 1], atol=1e-9)
    # Turn only the head points by 40 deg about the neck's vertical axis.
    pred = gt.copy()
    head = [M.NOSE, M.L_EYE, M.R_EYE, M.L_EAR, M.R_EAR]
    pred[head] = (gt[head] - gt[M.NECK]) @ _rot([0, 1, 0], 40).T + gt[M.NECK]
    assert M.head_error_deg(pred, gt) == pytest.approx(40.0, abs=1e-6)
    assert M.facing_error_deg(pred, gt) == pytest.approx(0.0, abs=1e-9)
    # NaN ears fall back to the eyes.
    pred[[M.L_EAR, M.R_EAR]] = np.nan
    assert M.head_error_deg(pred, gt) == pytest.approx(40.0, abs=1e-6)


def test_nan_propagates_and_percentile():
    gt = _skeleton()
    bad = gt.copy()
    bad[M.R_KNEE] = np.nan
    assert np.isnan(M.pa_mpjpe(bad, gt))
    assert M.percentile([1.0, np.nan, 3.0], 50) == 2.0
    assert np.isnan(M.percentile([], 50))
