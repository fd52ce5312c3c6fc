"""Tracking through a committed bag: the Tracker (warm starts from a constant-velocity
prediction, periodic and doubt-confirmed cold fits) is as accurate as fitting every frame cold,
refits rarely, and matches the accuracy measured before its speed-up.

bags/openpose_ros2.mcap: one person turning on the spot for 4 s at 30 Hz (120 frames, BODY_25,
detector noise, misses, left/right swaps), its CameraInfo and ground-truth joints.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mfpm_ros.bags.evaluate import read_joint_frames
from mfpm_ros.bags.mcap_io import open_bag
from mfpm_ros.bench.metrics import pa_mpjpe
from mfpm_ros.fitting import FitConfig, Fitter, Tracker
from mfpm_ros.geometry import Camera
from mfpm_ros.model.body_model import load_body_model
from msg_adapters.inputs import to_frame

BAG = Path(__file__).resolve().parents[1] / "bags" / "openpose_ros2.mcap"
# Measured on this bag (PA-MPJPE, mean over the frames, 14 evaluation joints): the tracker with
# the settings it had before its speed-up (finite-difference Jacobians, 3 warm iterations, the
# full last velocity, no periodic cold check) 37.7 mm with 3 of 119 frames fitted cold; with
# 2 warm iterations 32.7 mm with 5 (the periodic checks included); with 1 warm iteration
# (half the warm fit's cost), 35.7 mm with 5 (with the default open prior it is the other way
# round: 53.6 -> 50.4 mm); with the 4-iteration cold schedule from the lifter, 37.0 mm
# with 4 (open prior 50.9). Without the warm fits' pull towards each frame's lifted pose
# (FitConfig.warm_lifter_pull 0) tracking must stay no worse than before, and within 2 mm of
# that figure (room for a change of the optimiser, not for a lost track). With the pull (the
# default since 2026-12-22) this bag is tracked at 38.2 mm with 4 cold fits (open prior 50.8
# -> 49.5): the lifter, trained on CMU motion, bends this synthetic straight-legged person a
# little, where on the benchmark's actions and real motion the pull gains 1.5-3 mm (README,
# *Results*); it must stay within 2 mm of 38.2.
TRACKED_BEFORE_MM = 37.7
TRACKED_NOW_MM = {0.0: 37.0, FitConfig.warm_lifter_pull: 38.2}     # off; the default (0.3)
BOUND_MM = 2.0
# The tracker is checked with the ranges pose prior, the prior these figures were measured with.
# The default open prior (learned from CMU motion, whose knees are rarely straight) bends this
# bag's straight-legged person: 53.6 mm tracked and 51.2 mm cold on the same frames (the lifter
# start, measured after the merge of the learned prior and start); README, "Real motion".
POSE_PRIOR = "ranges"
COLD_EVERY = 6                      # frames of the cold comparison (a cold fit per frame is slow)


@pytest.fixture(scope="module")
def bag_frames():
    keypoints, camera = [], None
    for m in open_bag(BAG).messages(["/keypoints", "/camera_info"]):
        if m.topic == "/camera_info":
            camera = Camera.from_camera_info(m.msg)
        else:
            frame = to_frame("openpose_ros2", m.msg)
            keypoints.append((frame.stamp_ns, frame.keypoints, frame.layout, frame.track_ids))
    truth = read_joint_frames(BAG, "/ground_truth/joints")
    assert len(keypoints) == len(truth) == 120 and camera is not None
    return keypoints, truth, camera


@pytest.mark.parametrize("pull", sorted(TRACKED_NOW_MM))
def test_tracking_through_a_committed_bag(bag_frames, pull):
    keypoints, truth, camera = bag_frames
    fitter = Fitter(load_body_model(), FitConfig(warm_lifter_pull=pull), pose_prior=POSE_PRIOR)
    tracker = Tracker(fitter)
    tracked, cold, refits = [], [], 0
    for i, ((stamp, kp, layout, ids), gt) in enumerate(zip(keypoints, truth)):
        result = tracker.step(stamp, kp, layout, camera, ids)
        assert len(result) == 1 and result[0].fitted, i
        tracked.append(pa_mpjpe(result[0].joints3d, gt.joints[0]))
        if i and ("torso" in result[0].iterations or "cold_torso" in result[0].iterations):
            refits += 1
        if i % COLD_EVERY == 0:
            alone = fitter.fit(kp, layout, camera)[0]
            cold.append((pa_mpjpe(alone.joints3d, gt.joints[0]), tracked[-1]))
    mean = float(np.mean(tracked))
    bound = TRACKED_NOW_MM[pull] + BOUND_MM
    if pull == 0.0:
        bound = min(TRACKED_BEFORE_MM, bound)
    assert mean <= bound, f"tracked PA-MPJPE {mean:.1f} mm"
    cold_mean, tracked_there = np.mean(cold, axis=0)
    # fitting every frame alone is no better than tracking, on the frames where both ran
    assert tracked_there <= cold_mean + 1.0, (tracked_there, cold_mean)
    assert refits <= 0.06 * (len(keypoints) - 1), f"{refits} cold fits"       # 5 measured
