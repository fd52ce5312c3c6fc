"""The committed lifter on motion it never saw: frames of the CMU *test* subjects, retargeted
at test time from the BVH files, seen through random cameras with the detector corruption it
was trained with (a fixed seed: the same frames every run)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from mfpm_ros.bench import metrics as M
from mfpm_ros.fitting import FitConfig, Fitter
from mfpm_ros.lifter.training.data import PoseBank, SampleConfig, SampleGenerator
from mfpm_ros.mocap.bvh import read_bvh
from mfpm_ros.mocap.corpus import split_of
from mfpm_ros.mocap.retarget import (RetargetConfig, clip_targets, initial_pose, retarget,
                                     subsample_indices)
from mfpm_ros.mocap.skeletons import release_for
from mfpm_ros.model.body_model import load_body_model
from mfpm_ros.model.forward import KeypointForward
from shared_data import shared_path

# 1 s windows of four test-subject clips: walk, run, punch (subject 02), boxing (13)
WINDOWS = (("02_01", 1.0), ("02_03", 0.5), ("02_05", 2.0), ("13_18", 10.0))
WINDOW_S = 1.0
FRAMES = 24

# Measured with the committed weights (CMU, 10,000 steps) on these 24 frames, 2026-12-16, with
# the shipped open prior: lifter_only 66.9, mfpm from the lifter 68.0 with the 4-iteration cold
# schedule (61.7 with the 18-iteration one it replaced), mfpm from the torso 101.2 mm (the
# 5,000-step weights: 67.6 / 65.4 / 103.4). Bounds: 1.5x.
LIFTER_ONLY_MEASURED_MM = 66.9
MFPM_MEASURED_MM = 68.0


@pytest.fixture(scope="module")
def frames():
    model = load_body_model(dtype=torch.float64)
    orient, pose, clips = [], [], []
    kf = KeypointForward(dataclasses.replace(model, posedirs=None), landmark_names=())
    z = lambda *s: torch.zeros(*s, dtype=torch.float64)  # noqa: E731
    rest = kf(z(1, 10), z(1, 3), z(1, 69), z(1, 3)).joints[0].detach().numpy()
    for c, (name, start_s) in enumerate(WINDOWS):
        assert split_of(int(name[:2])) == "test"
        clip = read_bvh(shared_path(f"cmu/{name}.bvh.xz"))
        release = release_for(clip.skeleton)
        idx = subsample_indices(clip.num_frames, clip.fps, 30.0, release.first_frame_is_rest)
        idx = idx[(idx >= start_s * clip.fps) & (idx < (start_s + WINDOW_S) * clip.fps)]
        result = retarget(clip_targets(clip, release, idx), release.targets, model,
                          RetargetConfig(), frames=idx, forward=kf,
                          init=initial_pose(clip, release, rest, idx))
        orient.append(result.global_orient)
        pose.append(result.body_pose)
        clips.append(np.full(len(idx), c))
    bank = PoseBank(np.concatenate(orient), np.concatenate(pose),
                    np.concatenate([np.full(len(o), int(WINDOWS[c][0][:2])) for c, o in enumerate(orient)]),
                    np.concatenate(clips), tuple(n for n, _ in WINDOWS), ("test",) * len(WINDOWS),
                    source="CMU test subjects, retargeted at test time")
    config = SampleConfig(layouts=(("body25", 1.0),))
    batch = SampleGenerator(bank, model, config, seed=2024).batch(0, 4 * FRAMES)
    keep = np.flatnonzero(batch.valid)[:FRAMES]
    return model, batch, keep


def _camera(batch, i, model):
    from mfpm_ros.geometry import Camera
    fx, fy, cx, cy = batch.intrinsics[i]
    w, h = batch.image_size[i]
    return Camera(fx, fy, cx, cy, w, h)


def _truth(model, batch, i) -> np.ndarray:
    from mfpm_ros.model.keypoints import keypoint_regressor
    kf = KeypointForward(model)
    p = torch.as_tensor(batch.params_camera[i][None])
    out = kf(p[:, :10], p[:, 10:13], p[:, 13:82], p[:, 82:])
    return (keypoint_regressor(model, "body25") @ torch.cat([out.joints, out.landmarks], 1))[0].numpy()


@pytest.mark.shared_data(*(f"cmu/{n}.bvh.xz" for n, _ in WINDOWS))
def test_committed_lifter_on_test_subjects_beats_the_torso_start(frames):
    model, batch, keep = frames
    assert len(keep) == FRAMES
    methods = {"lifter_only": FitConfig.lifter_only(), "mfpm": FitConfig(),
               "mfpm_init_torso": FitConfig(init="torso")}
    errors = {}
    for name, config in methods.items():
        fitter = Fitter(model, config)
        values = []
        for i in keep:
            result = fitter.fit(batch.keypoints[i][None], "body25", _camera(batch, i, model))[0]
            assert result.fitted, result.reason
            values.append(M.pa_mpjpe(result.joints3d, _truth(model, batch, i)))
        errors[name] = float(np.mean(values))
    print("PA-MPJPE mm on the test-subject frames:", errors)
    assert errors["lifter_only"] < 1.5 * LIFTER_ONLY_MEASURED_MM, errors
    assert errors["mfpm"] < 1.5 * MFPM_MEASURED_MM, errors
    assert errors["mfpm"] < errors["mfpm_init_torso"], errors
    assert errors["lifter_only"] < errors["mfpm_init_torso"], errors
