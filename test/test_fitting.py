"""The MFPM optimiser on the real default model, ground truth from smplx's forward."""
from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

from fit_helpers import (BODY_JOINTS, CAMERA, FRONT_BETAS, FRONT_POSE, WALK_POSE,
                         angle_diff_deg, assert_all_finite, detections, head_yaw_deg,
                         keypoints_3d, person_params)
from mfpm_ros.model.body_model import ModelFileError, load_body_model
from mfpm_ros.fitting import Camera, FitConfig, Fitter, Tracker, TrackerConfig
from mfpm_ros.model.keypoints import LAYOUTS
from mfpm_ros.bench.metrics import facing_error_deg, pa_mpjpe


@pytest.fixture(scope="module")
def model():
    return load_body_model()


@pytest.fixture(scope="module")
def fitter(model):
    return Fitter(model, FitConfig())


# The accuracy bounds on FRONT_POSE (arms out, legs straight, seen from the front) hold with the
# ranges prior, whose pull to a straight standing pose is what settles the leg's depth
# ambiguity in a frontal view. The open prior, learned from CMU motion where knees are rarely
# straight (median knee flexion 30 degrees), bends the legs here [measured on the noise-free
# frame: PA-MPJPE 28 mm with the shipped open prior, 22 mm at a third of its weights; 7 mm with
# ranges]: the optimiser is under test here, the open prior on real motion in test_open_prior.
@pytest.fixture(scope="module")
def ranges_fitter(model):
    return Fitter(model, FitConfig(), pose_prior="ranges")


def test_front_view_noise_free_pa_mpjpe_below_15mm(ranges_fitter):
    fitter = ranges_fitter
    truth = person_params(FRONT_POSE, betas=FRONT_BETAS, distance=3.0)
    result = fitter.fit(detections(truth)[None], "body25", CAMERA)[0]
    assert result.fitted, result.reason
    assert_all_finite(result)
    error = pa_mpjpe(result.joints3d, keypoints_3d(truth), joints=BODY_JOINTS)
    assert error < 15.0, f"PA-MPJPE {error:.1f} mm"
    # the outputs are in the camera optical frame: the body stands upright in front of it
    assert result.joints3d[:, 2].min() > 2.0
    assert result.joints3d[1, 1] < result.joints3d[8, 1] < result.joints3d[11, 1]  # y down
    assert set(result.timing_ms) >= {"torso", "orientation", "body", "head", "total"}
    # from the lifter (the default start) the torso stage runs no iterations
    # (FitConfig.lifter_torso_iterations = 0); the body stage always does
    assert result.iterations["body"] > 0
    assert (result.iterations["torso"] > 0) == (fitter.config.init == "torso")


def test_side_on_flip_is_fixed_by_the_orientation_stage(model):
    # Seen from the side, facing image-left (yaw -90): the torso alone cannot tell which way
    # the body faces; the plain fit takes the positive turn (torso_init: facing image-right),
    # so without the orientation stage it is backwards by construction.
    truth = person_params(WALK_POSE, yaw_deg=-90.0, distance=3.0)
    kp = detections(truth)[None]
    true_joints = keypoints_3d(truth)
    # (from the torso start: the lifter's start faces the right way without the stage)
    with_stage = Fitter(model, FitConfig(init="torso")).fit(kp, "body25", CAMERA)[0]
    without = Fitter(model, FitConfig(init="torso", use_orientation_term=False)).fit(
        kp, "body25", CAMERA)[0]
    assert with_stage.fitted and without.fitted
    assert with_stage.iterations["orientation_candidates"] == 2
    assert without.iterations["orientation_candidates"] == 1
    assert facing_error_deg(with_stage.joints3d, true_joints) < 45.0
    assert facing_error_deg(without.joints3d, true_joints) > 90.0
    # E_o decided it: the rejected orientation's E_o is the higher one
    assert with_stage.energy["orientation"] < with_stage.energy["orientation_other"]


def test_head_turn_needs_the_head_stage(model):
    pose = dict(FRONT_POSE, neck=(0, 15, 0), head=(0, 30, 0))        # head turned ~45 deg
    truth = person_params(pose)
    kp = detections(truth)[None]
    true_yaw = head_yaw_deg(keypoints_3d(truth))
    assert 40.0 < true_yaw < 50.0
    with_head = Fitter(model, FitConfig()).fit(kp, "body25", CAMERA)[0]
    without = Fitter(model, FitConfig(use_head_term=False)).fit(kp, "body25", CAMERA)[0]
    assert angle_diff_deg(head_yaw_deg(with_head.joints3d), true_yaw) < 15.0
    assert angle_diff_deg(head_yaw_deg(without.joints3d), true_yaw) > 15.0
    assert "head" in with_head.iterations and "head" not in without.iterations


def test_bad_detections_never_raise_and_flags_say_why(fitter):
    names = LAYOUTS["body25"]
    good = detections(person_params(FRONT_POSE))
    missing = good.copy()
    missing[[names.index(n) for n in ("left_wrist", "right_knee", "nose", "left_ear")]] = 0.0
    nans = good.copy()
    nans[[names.index("right_elbow"), names.index("left_ankle")], :2] = np.nan
    nans[names.index("left_knee"), 2] = np.nan
    one_arm = np.zeros_like(good)
    for n in ("left_shoulder", "left_elbow", "left_wrist"):
        one_arm[names.index(n)] = good[names.index(n)]
    outside = good.copy()
    outside[:, 0] += 5000.0                       # every point outside the image
    results = fitter.fit(np.stack([missing, nans, one_arm, outside]), "body25", CAMERA)
    assert [r.fitted for r in results] == [True, True, False, False]
    assert "torso" in results[2].reason and "1 of 4" in results[2].reason
    assert "torso" in results[3].reason and "0 of 4" in results[3].reason
    for r in results:
        assert_all_finite(r)
    assert fitter.fit(np.zeros((0, 25, 3)), "body25", CAMERA) == []


def test_ten_people_in_one_batch(ranges_fitter):
    fitter = ranges_fitter
    people = [person_params(FRONT_POSE, x=-1.8 + 0.4 * i, distance=4.5 + 0.3 * (i % 3),
                            yaw_deg=20.0 * (i % 4) - 30.0) for i in range(10)]
    kp = np.stack([detections(p) for p in people])
    results = fitter.fit(kp, "body25", CAMERA)
    assert len(results) == 10 and all(r.fitted for r in results)
    for r, p in zip(results, people):
        assert_all_finite(r)
        assert pa_mpjpe(r.joints3d, keypoints_3d(p), joints=BODY_JOINTS) < 40.0
        assert abs(r.transl[0] - p[82]) < 0.3             # each fit is its own person


def _write_gmm(path, k=8, seed=0, dims=69):
    """A small mixture in SMPLify's gmm_08.pkl layout (a pickled dict of numpy arrays)."""
    rng = np.random.default_rng(seed)
    means = rng.normal(0.0, 0.15, (k, 69))
    covars = np.stack([np.diag(rng.uniform(0.01, 0.05, 69)) for _ in range(k)])[:, :dims, :dims]
    weights = np.full(k, 1.0 / k)
    with open(path, "wb") as fh:
        pickle.dump({"means": means, "covars": covars, "weights": weights}, fh, protocol=2)
    return path


def test_user_gmm_prior_loads_and_changes_the_fit(model, fitter, tmp_path):
    truth = person_params(WALK_POSE, yaw_deg=20.0)
    kp = detections(truth, noise_px=3.0)[None]
    with_gmm = Fitter(model, FitConfig(), gmm_path=str(_write_gmm(tmp_path / "gmm_08.pkl")))
    assert with_gmm.gmm is not None and with_gmm.gmm.means.shape == (8, 69)
    a = fitter.fit(kp, "body25", CAMERA)[0]
    b = with_gmm.fit(kp, "body25", CAMERA)[0]
    assert a.fitted and b.fitted
    assert_all_finite(b)
    assert np.abs(a.body_pose - b.body_pose).max() > 1e-3
    assert b.energy["pose_prior"] != pytest.approx(a.energy["pose_prior"])
    bad = _write_gmm(tmp_path / "bad.pkl", dims=60)
    with pytest.raises(ModelFileError, match="bad.pkl"):
        Fitter(model, FitConfig(), gmm_path=str(bad))


def test_tracker_warm_start_is_cheaper_and_stays_accurate(fitter):
    tracker = Tracker(fitter, TrackerConfig())
    frames = []
    for i in range(6):                     # a slow step sideways while turning a little
        pose = dict(WALK_POSE, left_hip=(-35 + 3 * i, 0, 3), right_knee=(25 + 2 * i, 0, 0))
        frames.append(person_params(pose, yaw_deg=20.0 + 2 * i, x=0.02 * i, distance=3.5))
    results = []
    for i, truth in enumerate(frames):
        kp = detections(truth, noise_px=1.0, seed=i)[None]
        results.append(tracker.step(1_000_000_000 + i * 33_333_333, kp, "body25", CAMERA)[0])
    cold, warm = results[0], results[1:]
    assert "torso" in cold.iterations and cold.track_id is not None
    cold_total = sum(v for k, v in cold.iterations.items() if k != "orientation_candidates")
    for r, truth in zip(warm, frames[1:]):
        assert r.fitted and r.track_id == cold.track_id
        assert "torso" not in r.iterations                # no cold fallback
        assert r.iterations["warm"] <= FitConfig().warm_iterations < cold_total
        assert pa_mpjpe(r.joints3d, keypoints_3d(truth), joints=BODY_JOINTS) < 40.0
    # a stamp going backwards resets the tracks: the next frame is fitted cold
    again = tracker.step(500_000_000, detections(frames[-1])[None], "body25", CAMERA)[0]
    assert "torso" in again.iterations and tracker.resets == 1
    # an unseen track expires after max_age_s
    later = 500_000_000 + int(2e9 * TrackerConfig().max_age_s)
    tracker.step(later - 1, np.zeros((0, 25, 3)), "body25", CAMERA)
    assert not tracker.tracks


def test_stages_with_no_iterations_are_skipped(model):
    """A cold schedule of 0 iterations per stage is the lifted start itself (placed, oriented,
    reported) and counts no iterations; negative counts are refused."""
    config = FitConfig(lifter_body_iterations=(0,), lifter_head_iterations=0,
                       lifter_head_refine_iterations=0)
    truth = person_params(WALK_POSE, yaw_deg=30.0, distance=4.0)
    result = Fitter(model, config).fit(detections(truth, noise_px=1.0)[None], "body25", CAMERA)[0]
    assert result.fitted and result.iterations["body"] == 0 and result.iterations["head"] == 0
    assert_all_finite(result)
    assert pa_mpjpe(result.joints3d, keypoints_3d(truth), joints=BODY_JOINTS) < 100.0
    with pytest.raises(ValueError, match="iteration"):
        FitConfig(lifter_head_refine_iterations=-1)


def test_head_stage_pull_towards_the_lifted_start(model):
    """``lifter_anchor_head_scale`` > 0 keeps the head stage's fit nearer the lifted pose than
    none does (the body stage's pull, carried into the refinement); negative or NaN values
    are refused."""
    truth = person_params(WALK_POSE, yaw_deg=30.0, distance=4.0)
    kp = detections(truth, noise_px=2.0, seed=3)[None]
    off = {}
    for scale in (0.0, 1.0):
        fitter = Fitter(model, FitConfig(lifter_anchor_head_scale=scale))
        result = fitter.fit(kp, "body25", CAMERA)[0]
        assert result.fitted
        lifted = fitter.lifter.lift(kp, "body25", CAMERA).body_pose[0]          # (H,69)
        off[scale] = float(np.abs(lifted - result.body_pose).mean(1).min())
    assert off[1.0] < 0.8 * off[0.0], off
    for bad in (-0.1, float("nan")):
        with pytest.raises(ValueError, match="lifter_anchor_head_scale"):
            FitConfig(lifter_anchor_head_scale=bad)


def test_warm_fit_pull_towards_the_frame_lifted_pose(model):
    """``warm_lifter_pull`` > 0 pulls a warm fit's body pose towards its frame's lifted pose
    (reported as the ``lifter_pull`` energy); 0, or a torso start, lifts nothing; negative or
    NaN values are refused."""
    truth = person_params(WALK_POSE, yaw_deg=30.0, distance=4.0)
    first = detections(truth, noise_px=2.0, seed=3)[None]
    moved = truth.copy()
    moved[13:82] += 0.05                                  # the next frame: every joint turned on
    second = detections(moved, noise_px=2.0, seed=4)[None]
    off = {}
    for pull in (0.0, 1.0):
        fitter = Fitter(model, FitConfig(warm_lifter_pull=pull))
        start = fitter.fit(first, "body25", CAMERA)[0]
        warm = fitter.fit(second, "body25", CAMERA, init=[start])[0]
        assert warm.fitted and "warm" in warm.iterations and "torso" not in warm.iterations
        assert ("lifter_pull" in warm.energy) == (pull > 0)
        lifted = fitter.lifter.lift(second, "body25", CAMERA).body_pose[0]     # (H,69)
        off[pull] = float(np.abs(lifted - warm.body_pose).mean(1).min())
    assert warm.energy["lifter_pull"] > 0.0
    assert off[1.0] < 0.8 * off[0.0], off
    torso = Fitter(model, FitConfig(init="torso", warm_lifter_pull=1.0))
    start = torso.fit(first, "body25", CAMERA)[0]
    assert "lifter_pull" not in torso.fit(second, "body25", CAMERA, init=[start])[0].energy
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="warm_lifter_pull"):
            FitConfig(warm_lifter_pull=bad)


def test_predicted_starts_of_several_tracks_at_once(fitter):
    """The tracker's constant-velocity start of several tracks at once equals each one's
    alone, and moves a rotation about one axis on by gain x its last step."""
    from mfpm_ros.fitting.tracker import predicted
    gain = TrackerConfig().velocity_gain
    tracks = []
    for k, yaw in enumerate((10.0, 40.0, -70.0)):
        tracker = Tracker(fitter, TrackerConfig())
        for i in range(2):
            truth = person_params(WALK_POSE, yaw_deg=yaw + 6.0 * i, x=0.05 * i, distance=4.0)
            tracker.step(i * 33_333_333, detections(truth, seed=k)[None], "body25", CAMERA)
        tracks.append(next(iter(tracker.tracks.values())))
    stamp = 2 * 33_333_333
    together = predicted(tracks, stamp, gain)
    for track, start in zip(tracks, together):
        alone = predicted([track], stamp, gain)[0]
        np.testing.assert_allclose(start.params(), alone.params(), rtol=0, atol=1e-12)
        last, before = track.result, track.previous
        np.testing.assert_allclose(start.transl, last.transl + gain * (last.transl - before.transl))
        assert start.energy["reference_per_point"] == track.reference
    # a rotation about one axis at a constant rate: the start is gain x one step further on
    from scipy.spatial.transform import Rotation
    track = tracks[0]
    import dataclasses
    turn = lambda deg: dataclasses.replace(  # noqa: E731
        track.result, global_orient=Rotation.from_euler("y", deg, degrees=True).as_rotvec())
    track = dataclasses.replace(track, result=turn(20.0), previous=turn(10.0))
    start = predicted([track], track.stamp_ns + (track.stamp_ns - track.previous_stamp_ns), gain)[0]
    angle = Rotation.from_rotvec(start.global_orient).as_euler("yxz", degrees=True)[0]
    assert angle == pytest.approx(20.0 + 10.0 * gain, abs=1e-9)
    # a one-frame change about a turning axis: the linear start is the rotation moved on at
    # its last body-frame velocity, R_last (R_prev^T R_last)^gain, to first order
    rng = np.random.default_rng(4)
    then = Rotation.from_rotvec(rng.normal(size=(24, 3)))
    now = then * Rotation.from_rotvec(rng.normal(size=(24, 3)) * 0.1 / np.sqrt(3.0))   # ~0.1 rad
    exact = now * Rotation.from_rotvec(gain * (then.inv() * now).as_rotvec())
    pose = lambda r: dataclasses.replace(  # noqa: E731
        track.result, global_orient=r.as_rotvec()[0], body_pose=r.as_rotvec()[1:].reshape(-1))
    start = predicted([dataclasses.replace(track, result=pose(now), previous=pose(then))],
                      track.stamp_ns + (track.stamp_ns - track.previous_stamp_ns), gain)[0]
    got = Rotation.from_rotvec(np.concatenate([start.global_orient, start.body_pose]).reshape(24, 3))
    off = np.degrees((exact.inv() * got).magnitude())
    assert off.max() < 2.0 and np.median(off) < 0.5, off     # the extrapolation itself: ~3 degrees
    # a joint whose axis-angle wrapped (179 -> 181 degrees about y, written as -179) keeps its
    # last rotation instead of being thrown round by the jump of the vector
    wrap = lambda deg: dataclasses.replace(  # noqa: E731
        track.result, global_orient=Rotation.from_euler("y", deg, degrees=True).as_rotvec())
    start = predicted([dataclasses.replace(track, result=wrap(181.0), previous=wrap(179.0))],
                      track.stamp_ns + (track.stamp_ns - track.previous_stamp_ns), gain)[0]
    np.testing.assert_allclose(start.global_orient, wrap(181.0).global_orient, atol=1e-12)
    assert predicted([], stamp, gain) == []


def test_tracker_uses_given_track_ids(fitter):
    tracker = Tracker(fitter)
    a = person_params(FRONT_POSE, x=-1.0, distance=4.0)
    b = person_params(FRONT_POSE, x=1.0, distance=4.0)
    kp = np.stack([detections(a), detections(b)])
    first = tracker.step(0, kp, "body25", CAMERA, ["7", "bob"])
    second = tracker.step(33_000_000, kp[::-1], "body25", CAMERA, ["bob", "7"])
    assert first[0].track_id == 7 and second[1].track_id == 7
    assert first[1].track_id == second[0].track_id != 7
    assert all("warm" in r.iterations for r in second)


def test_fit_is_deterministic(fitter):
    kp = detections(person_params(WALK_POSE, yaw_deg=-60.0), noise_px=2.0)[None]
    a = fitter.fit(kp, "body25", CAMERA)[0]
    b = fitter.fit(kp, "body25", CAMERA)[0]
    np.testing.assert_array_equal(a.joints3d, b.joints3d)
    np.testing.assert_array_equal(a.params(), b.params())
    assert a.energy == b.energy


def test_coco_layouts_and_vertices(ranges_fitter, model):
    fitter = ranges_fitter
    truth = person_params(FRONT_POSE, yaw_deg=10.0)
    for layout in ("coco17", "coco18"):
        kp = detections(truth, layout=layout)[None]
        r = fitter.fit(kp, layout, CAMERA, with_vertices=True)[0]
        assert r.fitted, r.reason
        assert pa_mpjpe(r.joints3d, keypoints_3d(truth), joints=BODY_JOINTS[:14]) < 40.0
        assert r.vertices.shape == (model.surface_vertex_count, 3)
        assert np.isfinite(r.vertices).all()
        # the mesh and the joints agree: the mesh surrounds the fitted pelvis
        assert np.linalg.norm(r.vertices.mean(0) - r.joints3d[8]) < 0.3


def test_camera_convention_and_projection():
    cam = Camera.from_image(640, 480, 500.0)
    assert (cam.cx, cam.cy) == (320.0, 240.0)
    points = torch.tensor([[[0.0, 0.0, 2.0], [1.0, -0.5, 2.0]]], dtype=torch.float64)
    uv = cam.project(points)
    np.testing.assert_allclose(uv[0].numpy(), [[320.0, 240.0], [570.0, 115.0]])
    np.testing.assert_allclose(cam.project(points.numpy()), uv.numpy())
    assert Camera.from_image(300, 400).fx == pytest.approx(500.0)   # image diagonal


@pytest.mark.parametrize("optimizer", ["lbfgs", "adam"])
def test_gradient_optimizers_fit_too(model, optimizer):
    """The gradient solvers (kept to compare with LM) differentiate the energy inside the
    fitter's no-autograd region: each must still fit. Measured on this noise-free frontal
    frame with the ranges prior: PA-MPJPE L-BFGS 29 mm, Adam 17 mm (LM 5 mm; the budgets of
    FitConfig leave the gradient solvers short of LM's minimum); bound 45 mm (1.5x)."""
    fitter = Fitter(model, FitConfig(optimizer=optimizer), pose_prior="ranges")
    truth = person_params(FRONT_POSE, betas=FRONT_BETAS, distance=3.0)
    result = fitter.fit(detections(truth)[None], "body25", CAMERA)[0]
    assert result.fitted, result.reason
    error = pa_mpjpe(result.joints3d, keypoints_3d(truth), joints=BODY_JOINTS)
    assert error < 45.0, f"{optimizer}: PA-MPJPE {error:.1f} mm"


def test_reported_energy_is_the_energy_at_the_reported_parameters(fitter):
    """FitResult.energy and joints3d of cold and warm fits equal the stage energy and the
    forward evaluated afresh at the returned parameters (the fitter reuses the solver's last
    evaluation when it has one: it must never report a stale one)."""
    from mfpm_ros.fitting import init as I, stages as S
    from mfpm_ros.fitting.objective import FrameTargets, TermsAt
    truth = person_params(WALK_POSE, distance=4.0)
    frames = [detections(truth, noise_px=2.0, seed=s)[None] for s in range(3)]
    from mfpm_ros.fitting.tracker import predicted
    info = fitter.layout_info("body25")
    tracker = Tracker(fitter, TrackerConfig())
    for k, keypoints in enumerate(frames):
        stamp = k * 33_333_333
        track = next(iter(tracker.tracks.values()), None)
        start = None if track is None else \
            predicted([track], stamp, tracker.config.velocity_gain)[0].params()      # the warm start
        result = tracker.step(stamp, keypoints, "body25", CAMERA, ["1"])[0]
        assert result.fitted, result.reason
        target, weight = fitter._clean(keypoints, CAMERA)
        terms = TermsAt(fitter, info, CAMERA, FrameTargets(torch.as_tensor(target),
                                                           torch.as_tensor(weight)),
                        torch.as_tensor(result.params())[None, None])
        if start is not None and "torso" not in result.iterations:
            lifted = I.lifted_pull(fitter.lifter, start[None], target, weight, CAMERA, "body25")
            pull = (torch.as_tensor(lifted), S.warm_pull_weights(fitter.config))
            energy = S.warm_energy(terms, fitter.config, torch.as_tensor(start)[None], head=True,
                                   pull=pull)
            assert "lifter_pull" in energy.terms()
        else:
            energy = S.final_energy(terms, fitter.config, head=True)
        for name, value in energy.terms().items():
            assert result.energy[name] == pytest.approx(float(value[0, 0]), rel=1e-9, abs=1e-12), name
        assert result.energy["total"] == pytest.approx(float(energy.total()[0, 0]), rel=1e-9)
        # the outputs come from the solver's forward at the solution too: they must be it
        fresh = terms.forward
        joints25 = (fitter._output @ torch.cat([fresh.joints, fresh.landmarks], 1))[0].numpy()
        np.testing.assert_allclose(result.joints3d, joints25, rtol=0, atol=1e-12)
    assert sum("torso" not in r for r in [result.iterations]) == 1      # the last one was warm
