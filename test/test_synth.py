"""The synthetic sequence generator: determinism, projection, layouts, ground truth, corruption."""

import dataclasses

import numpy as np
import pytest
import torch

from mfpm_ros.bench import metrics as M
from mfpm_ros.bench import synth as S
from mfpm_ros.bench.synth import bodies
from mfpm_ros.geometry.rotations import euler_to_matrix
from mfpm_ros.model.skeleton import SMPL_JOINT_NAMES


def _seq(name="Walking", **kw):
    kw.setdefault("seconds", 0.5)
    kw.setdefault("rate_hz", 10.0)
    return S.make_sequence(name, **kw)


def test_deterministic_for_a_seed():
    a = _seq(seed=3, setting="mismatch")
    b = _seq(seed=3, setting="mismatch")
    c = _seq(seed=4, setting="mismatch")
    assert len(a) == len(b) == 5
    for fa, fb in zip(a.frames, b.frames):
        assert fa.track_ids == fb.track_ids and fa.stamp_ns == fb.stamp_ns
        np.testing.assert_array_equal(fa.keypoints, fb.keypoints)
        np.testing.assert_array_equal(fa.joints3d, fb.joints3d)
        np.testing.assert_array_equal(fa.smpl, fb.smpl)
    assert a.fit_camera == b.fit_camera
    assert not np.allclose(a.frames[0].joints3d, c.frames[0].joints3d)


def test_projection_matches_a_hand_computed_pinhole():
    seq = _seq("Boxing", seed=1)          # same-model, BODY_25: keypoints are the true joints
    cam = seq.camera
    assert (cam.width, cam.height) == (1280, 720) and cam.cx == 640.0 and cam.cy == 360.0
    for fr in seq.frames:
        X, Y, Z = fr.joints3d[0].T
        u = cam.fx * X / Z + cam.cx
        v = cam.fy * Y / Z + cam.cy
        np.testing.assert_allclose(fr.keypoints_clean[0, :, 0], u, atol=1e-9)
        np.testing.assert_allclose(fr.keypoints_clean[0, :, 1], v, atol=1e-9)
        assert (Z > 1.0).all()
    # The intrinsic matrix says the same.
    p = seq.camera.K @ seq.frames[0].joints3d[0].T
    np.testing.assert_allclose((p[:2] / p[2]).T, seq.frames[0].keypoints_clean[0, :, :2], atol=1e-9)


@pytest.mark.parametrize("layout,K", [("body25", 25), ("coco17", 17), ("coco18", 18)])
def test_layouts_have_the_right_count(layout, K):
    from mfpm_ros.model.keypoints import LAYOUTS
    seq = _seq("Chatting", seed=2, layout=layout, seconds=0.2)
    fr = seq.frames[0]
    assert fr.keypoints.shape == (1, K, 3) == fr.keypoints_clean.shape
    assert fr.joints3d.shape == (1, 25, 3) and fr.smpl.shape == (1, 85)
    assert len(LAYOUTS[layout]) == K
    # Every layout sees the same body: its nose equals BODY_25's nose projection.
    nose = LAYOUTS[layout].index("nose")
    uv = seq.camera.project(fr.joints3d[0, 0])
    np.testing.assert_allclose(fr.keypoints_clean[0, nose, :2], uv, atol=1e-6)


def test_smpl_params_reproduce_the_joints_in_the_camera_frame():
    from mfpm_ros.model.forward import KeypointForward
    from mfpm_ros.model.keypoints import keypoint_regressor
    model = bodies._default_model()
    kf = KeypointForward(model)
    reg = keypoint_regressor(model, "body25").double()
    seq = _seq("Crouch", seed=5, seconds=0.3)
    x = torch.as_tensor(np.concatenate([f.smpl for f in seq.frames]), dtype=torch.float64)
    with torch.no_grad():
        out = kf(x[:, :10], x[:, 10:13], x[:, 13:82], x[:, 82:])
    j25 = torch.einsum("ks,bsc->bkc", reg, torch.cat([out.joints, out.landmarks], 1)).numpy()
    np.testing.assert_allclose(j25, np.concatenate([f.joints3d for f in seq.frames]), atol=1e-6)


def test_views_front_side_back():
    # Camera in front: the body faces the camera (-z in the optical frame); behind: away.
    front = _seq("Working", seed=0, view_deg=0.0, seconds=0.2).frames[0]
    back = _seq("Working", seed=0, view_deg=180.0, seconds=0.2).frames[0]
    side = _seq("Working", seed=0, view_deg=90.0, seconds=0.2).frames[0]
    assert M.facing_direction(front.joints3d[0])[2] < -0.7
    assert M.facing_direction(back.joints3d[0])[2] > 0.7
    assert abs(M.facing_direction(side.joints3d[0])[2]) < 0.5
    # From behind the face is hidden: the nose is reported missing.
    assert back.keypoints[0, 0, 2] == 0.0 and front.keypoints[0, 0, 2] > 0.0


def test_corruption_statistics():
    seq = _seq("Chatting", seed=7, seconds=3.0, view_deg=20.0)
    det = np.concatenate([f.keypoints for f in seq.frames])        # (T,1,25,3)
    clean = np.concatenate([f.keypoints_clean for f in seq.frames])
    conf = det[..., 2]
    assert ((conf >= 0) & (conf <= 1)).all()
    missing = conf == 0
    assert (det[missing][:, :2] == 0).all()                          # OpenPose's (0, 0, 0)
    assert 0.01 < missing.mean() < 0.4
    # Noise: 5 px at 1000 px height -> 3.6 px at 720 px, inflated for hard points.
    res = (det[..., :2] - clean[..., :2])[~missing]
    small = np.abs(res) < 50                                         # not swaps or outliers
    sd = res[small.all(1)].std()
    assert 2.5 < sd < 9.0
    # No noise without corruption; only points outside the image are missing then.
    off = dataclasses.replace(S.SynthConfig(), corruption=S.CorruptionConfig(enabled=False))
    q = S.make_sequence("Chatting", seed=7, seconds=0.5, rate_hz=10, view_deg=20.0, config=off)
    for f in q.frames:
        ok = f.keypoints[..., 2] > 0
        np.testing.assert_array_equal(f.keypoints[ok], f.keypoints_clean[ok])


def test_truncation_at_the_image_border():
    seq = S.make_sequence("demo", people=2, seconds=10.0, rate_hz=2.0, seed=0)
    cam = seq.camera
    seen_two = False
    for f in seq.frames:
        assert f.track_ids[:1] == ["1"]
        if len(f.track_ids) == 2:
            seen_two = True
            assert f.stamp_ns >= 4e9                                  # person 2 enters at 4 s
        c = f.keypoints_clean
        outside = (c[..., 0] < 0) | (c[..., 0] >= cam.width) | (c[..., 1] < 0) | (c[..., 1] >= cam.height)
        assert (f.keypoints[outside] == 0).all()
    assert seen_two


def test_leave_person_two_walks_out_and_the_camera_pose_is_known():
    seq = S.make_sequence("leave", people=2, rate_hz=10.0, seed=0)
    people = [len(f.track_ids) for f in seq.frames]
    assert people[0] == 2 and people[-1] == 1
    gone = people.index(1)
    assert set(people[gone:]) == {1} and seq.frames[-1].track_ids == ["1"]
    assert 1.0 < seq.frames[gone].stamp_ns * 1e-9 < 2.5
    # The camera pose maps the camera-frame truth back onto the ground (y = 0, y up).
    R, c = seq.camera_rotation, seq.camera_centre
    for f in seq.frames:
        world = f.joints3d @ R + c          # R is world -> camera: p_world = R^T p_cam + c
        feet = world[:, [11, 14, 19, 20, 21, 22, 23, 24], 1]
        assert np.allclose(feet.min(axis=1), 0.0, atol=1e-6)
    assert seq.camera_height_m == pytest.approx(c[1])
    forward = R[2]
    assert seq.camera_pitch_rad == pytest.approx(np.arcsin(-forward[1]))
    assert abs(R[0, 1]) < 1e-12                   # image x stays horizontal: no roll


def test_mismatch_is_not_representable_and_focal_differs():
    a = _seq("Walking", seed=9, setting="same-model")
    b = _seq("Walking", seed=9, setting="mismatch")
    assert a.fit_camera == a.camera
    assert b.fit_camera.fx != b.camera.fx and abs(b.fit_camera.fx / b.camera.fx - 1) <= 0.15
    # Same person and motion, different body: a few cm apart, shape-wise (after alignment).
    err = M.pa_mpjpe(b.frames[0].joints3d[0], a.frames[0].joints3d[0], joints=None)
    assert 5.0 < err < 80.0


def test_motions_are_smooth_and_in_range():
    cfg = S.SynthConfig()
    t = np.arange(0, 4.0, 1 / 30)
    for name in S.ACTIONS:
        euler, _ = S.action_pose(S.ACTION_SPECS[name], t, np.random.default_rng(0), cfg)
        for j in range(1, 24):
            r = S.joint_range(SMPL_JOINT_NAMES[j])
            assert (euler[:, j] >= r[:, 0] - 1e-9).all() and (euler[:, j] <= r[:, 1] + 1e-9).all()
        # At 30 Hz no joint angle jumps by more than 30 deg per frame (900 deg/s: a running
        # knee peaks near that).
        assert np.abs(np.diff(euler[:, 1:], axis=0)).max() < 30.0, name


def test_joint_angles_use_the_xyz_euler_convention_and_splines_pass_their_knots():
    # The keyframes' anatomical angles mean R = Rx(a) Ry(b) Rz(c) (intrinsic XYZ), written
    # out here by hand, independently of scipy.
    def about(axis, deg):
        c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        m = np.eye(3)
        m[i, i] = m[j, j] = c
        m[i, j], m[j, i] = -s, s
        return m

    rng = np.random.default_rng(0)
    for a, b, c in rng.uniform(-170, 170, (20, 3)):
        np.testing.assert_allclose(euler_to_matrix(np.array([a, b, c])),
                                   about(0, a) @ about(1, b) @ about(2, c), atol=1e-12)
    # Catmull-Rom passes through its knots and is periodic when asked.
    knots = np.array([0.0, 0.3, 0.6])
    vals = np.array([[0.0], [1.0], [-1.0]])
    np.testing.assert_allclose(S.catmull_rom(knots, vals, knots, period=1.0), vals, atol=1e-12)
    np.testing.assert_allclose(S.catmull_rom(knots, vals, knots + 1.0, period=1.0), vals, atol=1e-12)
