"""Retargeting real CMU clips onto the body model, and rebuilding the prior from a few clips."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from mfpm_ros.mocap.bvh import read_bvh
from mfpm_ros.mocap.corpus import activity_group, split_of
from mfpm_ros.mocap.retarget import (RetargetConfig, clip_targets, initial_pose, residual_stats,
                                     retarget, subsample_indices)
from mfpm_ros.mocap.skeletons import release_for
from mfpm_ros.model.body_model import load_body_model
from mfpm_ros.model.forward import KeypointForward
from mfpm_ros.model.skeleton import SMPL_JOINT_NAMES
from shared_data import shared_path


@pytest.fixture(scope="module")
def model():
    return load_body_model(dtype=torch.float64)


def _retarget(clip_name: str, model, seconds: float, start_s: float = 0.0):
    clip = read_bvh(shared_path(f"cmu/{clip_name}.bvh.xz"))
    release = release_for(clip.skeleton)
    frames = subsample_indices(clip.num_frames, clip.fps, 30.0, release.first_frame_is_rest)
    frames = frames[(frames >= start_s * clip.fps) & (frames < (start_s + seconds) * clip.fps)]
    X = clip_targets(clip, release, frames)
    kf = KeypointForward(dataclasses.replace(model, posedirs=None), landmark_names=())
    z = lambda *s: torch.zeros(*s, dtype=torch.float64)  # noqa: E731
    rest = kf(z(1, 10), z(1, 3), z(1, 69), z(1, 3)).joints[0].detach().numpy()
    init = initial_pose(clip, release, rest, frames)
    return release, retarget(X, release.targets, model, RetargetConfig(), frames=frames,
                             forward=kf, init=init)


# Bounds measured on these windows with the default RetargetConfig (01_01 over the full corpus
# run: 6 mm mean, 15 mm p95): about twice the measured values, so a regression of the fit (a
# limb in the wrong basin costs 50-100 mm) fails while run-to-run float noise does not.
@pytest.mark.shared_data("cmu/02_01.bvh.xz", "cmu/14_04.bvh.xz")
@pytest.mark.parametrize("name, mean_mm, p95_mm", [("02_01", 12.0, 25.0), ("14_04", 14.0, 30.0)])
def test_short_real_clip_retargets_below_bound(model, name, mean_mm, p95_mm):
    release, result = _retarget(name, model, seconds=2.0, start_s=0.5)
    stats = residual_stats(result)
    assert stats["frames"] == 60
    assert stats["mean_mm"] < mean_mm and stats["limb_p95_mm"] < p95_mm, stats
    # one shape per clip, a plausible body: the mocap subject's height, within the model's
    # shape space
    assert np.abs(result.betas).max() < 5.0
    # the hands (no finger capture) stay at rest; every other joint moved, except a leaf joint
    # the rig has no segment for (the Daz release has no toes: its feet stay at rest)
    assert np.allclose(result.body_pose[:, 63:], 0.0)
    moved = np.abs(result.body_pose[:, :63]).max(0).reshape(21, 3).max(1) > 0.0
    seen = {t.smpl for t in release.targets}
    unseen_leaves = {n for n in ("left_foot", "right_foot", "head") if n not in seen}
    for j, joint in enumerate(SMPL_JOINT_NAMES[1:22]):
        assert moved[j] == (joint not in unseen_leaves), (joint, moved[j])


def test_activity_groups_and_split():
    assert activity_group("playground - climb, sit, dangle legs, jump down") == "climb"
    assert activity_group("sit on stepstool, stand up") == "sit/stand"
    assert activity_group("jumping jacks, side twists, squats, jog") == "other"
    assert activity_group("forward jump") == "jump"
    assert activity_group("basketball - forward dribble") == "sport"
    assert activity_group("drink soda") == "everyday"
    assert activity_group("navigate - walk forward, backward, sideways") == "walk"
    assert split_of(2) == split_of(13) == "test"
    assert all(split_of(s) == "train" for s in (1, 3, 5, 6, 7, 8, 9, 10, 11, 12, 14))
    # subjects of the whole database beyond the corpus: fixed, about one in five held out
    far = [split_of(s) for s in range(15, 145)]
    assert far == [split_of(s) for s in range(15, 145)]
    assert 0.1 < far.count("test") / len(far) < 0.35


@pytest.mark.shared_data("cmu/07_01.bvh.xz", "cmu/06_02.bvh.xz", "cmu/09_01.bvh.xz",
                         "cmu/02_05.bvh.xz")
def test_prior_rebuilt_from_a_few_clips_beats_the_neutral_pose_on_held_out_motion(model):
    """The prior builder on three short train windows (walk, dribble, run): the held-out
    test-subject motion (punching) is more likely under it than under the ranges prior's own
    Gaussian around its neutral pose, and a pose and its mirror image score alike."""
    from mfpm_ros.fitting import priors as Pr
    from mfpm_ros.fitting.config import FitConfig
    from mfpm_ros.mocap.prior_build import _mean_loglik, fit_prior, max_mixture_energy, \
        mirror_body_pose
    train = np.concatenate([_retarget(n, model, seconds=2.0)[1].body_pose
                            for n in ("07_01", "06_02", "09_01")])
    held_out = _retarget("02_05", model, seconds=2.0, start_s=1.0)[1].body_pose
    arrays = fit_prior(train, n_components=2, covariance_type="diag")
    lo, hi = Pr.range_limits_rad()
    sigma = np.maximum(FitConfig().neutral_sigma_range_fraction * (hi - lo), 0.05)
    neutral = {"means": Pr.neutral_pose_rad()[None], "covars": np.diag(sigma ** 2)[None],
               "weights": np.ones(1)}
    assert _mean_loglik(held_out, arrays) > _mean_loglik(held_out, neutral) + 20.0
    e = max_mixture_energy(held_out, arrays["means"], arrays["covars"], arrays["weights"])
    e_mirror = max_mixture_energy(mirror_body_pose(held_out), arrays["means"], arrays["covars"],
                                  arrays["weights"])
    assert np.allclose(e, e_mirror, rtol=1e-9, atol=1e-9)
