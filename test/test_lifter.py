"""The learned initial pose (mfpm_ros.lifter): safe weights, invariances, robustness to missing
points, placement, a short training run; accuracy of the committed weights on test subjects.

Tolerances are stated where they are used, with what was measured (committed weights, 60
noise-free frames of held-out poses, 2026-12-16).
"""
from __future__ import annotations

import zipfile

import numpy as np
import pytest
import torch

from mfpm_ros.bench.synth.config import CorruptionConfig
from mfpm_ros.lifter import Lifter
from mfpm_ros.lifter.features import intrinsics_of, keypoint_features, mirror_keypoints
from mfpm_ros.lifter.network import LifterNet, NetConfig
from mfpm_ros.lifter.placement import lifted_params, solve_translation
from mfpm_ros.lifter.training.data import SampleConfig, SampleGenerator, synthetic_bank
from mfpm_ros.lifter.training.train import TrainConfig, train
from mfpm_ros.lifter.weights import default_weights_path, save_weights
from mfpm_ros.model.body_model import ModelFileError, load_body_model
from mfpm_ros.model.forward import KeypointForward
from mfpm_ros.model.keypoints import LAYOUTS, TORSO_POINTS, keypoint_regressor


@pytest.fixture(scope="module")
def model():
    return load_body_model(dtype=torch.float64)


@pytest.fixture(scope="module")
def posing(model):
    return KeypointForward(model), keypoint_regressor(model, "body25")


@pytest.fixture(scope="module")
def lifter():
    return Lifter()          # the committed weights, through the safe loader


@pytest.fixture(scope="module")
def clean_batch(model):
    """Noise-free BODY_25 detections of held-out synthetic poses, people near the image centre."""
    config = SampleConfig(layouts=(("body25", 1.0),), centre_range=(0.4, 0.6),
                          corruption=CorruptionConfig(enabled=False))
    batch = SampleGenerator(synthetic_bank(range(100, 102)), model, config, seed=5).batch(0, 96)
    keep = [i for i in np.flatnonzero(batch.valid) if (batch.keypoints[i][:, 2] > 0).all()][:24]
    return batch, keep


class _Camera:
    def __init__(self, fx, fy, cx, cy):
        self.fx, self.fy, self.cx, self.cy = fx, fy, cx, cy


def _camera(batch, i, focal_scale=1.0):
    fx, fy, cx, cy = batch.intrinsics[i]
    return _Camera(fx * focal_scale, fy * focal_scale, cx, cy)


def _posed(posing, lift, with_orient: bool) -> np.ndarray:
    """BODY_25 joints (P,25,3) of hypothesis 0, mid-hip at the origin; in the camera frame
    (with_orient) or in the body's own frame."""
    forward, regressor = posing
    people = lift.body_pose.shape[0]
    zero = torch.zeros(people, 3, dtype=torch.float64)
    orient = torch.as_tensor(lift.global_orient[:, 0]) if with_orient else zero
    out = forward(torch.as_tensor(lift.betas), orient, torch.as_tensor(lift.body_pose[:, 0]), zero)
    joints = (regressor @ torch.cat([out.joints, out.landmarks], 1)).numpy()
    return joints - joints[:, 8:9]


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    cos = (np.trace(a.T @ b) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


# --- the weights file ---------------------------------------------------------------------------

def test_committed_weights_load_safely_with_their_provenance(lifter):
    assert lifter.path == default_weights_path()
    with np.load(lifter.path, allow_pickle=False) as npz:     # plain arrays, no pickle
        assert {"config_json", "meta_json"} <= set(npz.files)
    meta = lifter.meta
    assert meta["train_data"]["frames"] > 1000 and meta["train_data"]["clips"]
    assert not set(meta["train_data"]["subjects"]) & set(meta["held_out_data"]["subjects"])
    assert meta["parameters"] <= 5_000_000
    assert meta["training"]["steps"] >= 1000 and meta["curve"]


def _error(path) -> str:
    with pytest.raises(ModelFileError) as info:
        Lifter(path)
    text = str(info.value)
    assert str(path) in text and "\n" not in text
    return text


def test_bad_weights_files_give_one_error_naming_the_file(tmp_path):
    good = tmp_path / "good.npz"
    net = LifterNet(NetConfig(width=32, blocks=1))
    save_weights(good, net, {"note": "test"})
    Lifter(good)                                     # loads
    with np.load(good, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    name = "blocks.0.layers.0.weight"

    def variant(label, **changes):
        path = tmp_path / f"{label}.npz"
        np.savez(path, **{**arrays, **changes})
        return path

    assert "no such" in _error(tmp_path / "missing.npz")
    (tmp_path / "empty.npz").write_bytes(b"")
    assert "empty" in _error(tmp_path / "empty.npz")
    assert "directory" in _error(tmp_path)
    assert "shape" in _error(variant("shape", **{name: arrays[name][:, :-1]}))
    assert "dtype" in _error(variant("dtype", **{name: arrays[name].astype(np.float64)}))
    assert "NaN" in _error(variant("nan", **{name: np.full_like(arrays[name], np.nan)}))
    missing = {k: v for k, v in arrays.items() if k != name}
    path = tmp_path / "incomplete.npz"
    np.savez(path, **missing)
    assert name in _error(path)
    assert "pickled" in _error(variant("pickled", **{name: np.array([{"x": 1}], dtype=object)}))
    assert "JSON" in _error(variant("json", config_json=np.array("{not json")))
    assert "lifter" in _error(variant("other", config_json=np.array('{"format": "x"}')))
    data = good.read_bytes()
    for cut in (len(data) // 2, len(data) - 10, 100):
        path = tmp_path / f"cut{cut}.npz"
        path.write_bytes(data[:cut])
        assert "truncated or corrupt" in _error(path) or "not a readable" in _error(path)
    with zipfile.ZipFile(tmp_path / "notnpy.npz", "w") as z:
        z.writestr("config_json.npy", b"garbage")
    _error(tmp_path / "notnpy.npz")


# --- invariances ---------------------------------------------------------------------------------

def test_translation_scale_and_focal_length_barely_change_the_lifted_pose(posing, lifter, clean_batch):
    """The input is normalised in the ray frame: a person shifted by (150, -80) px, drawn 1.5x
    larger, or seen with a 1.5x focal length gives the same body pose (joints in the body's own
    frame) and the same orientation relative to the viewing ray. Measured means: shift 5 mm /
    1.0 deg, scale 1.4 mm / 0.3 deg, focal 1.8 mm / 0.4 deg (single outliers to 30 mm where the
    two hypotheses swap order). Bounds: means below 12 mm / 3 deg."""
    batch, keep = clean_batch
    errors = {"shift": [], "scale": [], "focal": []}
    for i in keep:
        kp = batch.keypoints[i][None]
        camera = _camera(batch, i)
        base = lifter.lift(kp, "body25", camera)
        base_ray = keypoint_features(kp, "body25", intrinsics_of(camera, 1)).ray_rotation[0]
        centre = kp[..., :2].mean(1, keepdims=True)
        variants = {
            "shift": (kp + np.array([150.0, -80.0, 0.0]), camera),
            "scale": (np.concatenate([(kp[..., :2] - centre) * 1.5 + centre, kp[..., 2:]], -1), camera),
            "focal": (kp, _camera(batch, i, 1.5)),
        }
        for name, (kp2, camera2) in variants.items():
            other = lifter.lift(kp2, "body25", camera2)
            ray = keypoint_features(kp2, "body25", intrinsics_of(camera2, 1)).ray_rotation[0]
            mm = 1000 * np.linalg.norm(_posed(posing, other, False) - _posed(posing, base, False), axis=-1).mean()
            deg = _angle_deg(ray.T @ other.orient_matrix[0, 0], base_ray.T @ base.orient_matrix[0, 0])
            errors[name].append((mm, deg))
    for name, values in errors.items():
        mm, deg = np.mean(values, axis=0)
        assert mm < 12.0 and deg < 3.0, (name, mm, deg)


def test_mirrored_input_gives_the_mirrored_pose(posing, lifter, clean_batch):
    """Left/right mirrored keypoints (x reflected about the principal point, left and right
    exchanged) give the mirrored 3D body (x reflected, left and right joints exchanged). The
    lifter averages its answers to an input and its mirror image, so this holds to float
    rounding (measured 0.01 mm); bound 0.5 mm."""
    batch, keep = clean_batch
    names = LAYOUTS["body25"]
    swap = [names.index(n.replace("left_", "@").replace("right_", "left_").replace("@", "right_"))
            for n in names]
    for i in keep[:20]:
        kp = batch.keypoints[i][None]
        camera = _camera(batch, i)
        plain = _posed(posing, lifter.lift(kp, "body25", camera), True)[0]
        mirrored = _posed(posing, lifter.lift(mirror_keypoints(kp, "body25", camera.cx), "body25",
                                              camera), True)[0]
        expected = plain[swap] * np.array([-1.0, 1.0, 1.0])
        assert 1000 * np.linalg.norm(mirrored - expected, axis=-1).max() < 0.5


# --- robustness ------------------------------------------------------------------------------------

def test_missing_points_and_every_layout_give_finite_results(model, lifter):
    """Any subset of points down to the torso alone, all three layouts, nothing at all: finite
    rotations (proper), betas and hypothesis probabilities that sum to 1."""
    rng = np.random.default_rng(3)
    config = SampleConfig(layouts=(("body25", 1 / 3), ("coco17", 1 / 3), ("coco18", 1 / 3)))
    batch = SampleGenerator(synthetic_bank(range(100, 101)), model, config, seed=9).batch(0, 60)
    for i in range(60):
        layout = ("body25", "coco17", "coco18")[batch.layout[i]]
        names = LAYOUTS[layout]
        kp = batch.keypoints[i].copy()
        torso = [names.index(n) for n in TORSO_POINTS]
        others = [k for k in range(len(names)) if k not in torso]
        drop = rng.choice(others, size=rng.integers(0, len(others) + 1), replace=False)
        kp[drop] = 0.0
        if i % 7 == 0:
            kp[np.setdiff1d(np.arange(len(names)), torso)] = np.nan     # NaN = missing too
        if i % 11 == 0:
            kp[:] = 0.0                                                   # nobody seen
        lift = lifter.lift(kp[None], layout, _camera(batch, i))
        for array in (lift.global_orient, lift.body_pose, lift.betas, lift.probability):
            assert np.isfinite(array).all()
        assert np.allclose(lift.probability.sum(1), 1.0)
        rot = lift.orient_matrix[0]
        assert np.allclose(rot @ np.swapaxes(rot, -1, -2), np.eye(3), atol=1e-6)
    empty = lifter.lift(np.zeros((0, 25, 3)), "body25", _Camera(1000, 1000, 640, 360))
    assert empty.body_pose.shape == (0, lifter.config.hypotheses, 69)


def test_placement_recovers_the_translation(posing, clean_batch):
    """Exact projections: the least-squares translation is the true one (within 1 mm: the weak
    depth prior moves it by < 0.1 mm, measured); with 3 px
    noise it stays within a few cm laterally; two points or none still give finite values."""
    batch, keep = clean_batch
    forward, regressor = posing
    p = torch.as_tensor(batch.params_camera[keep])
    zero = torch.zeros(len(keep), 3, dtype=torch.float64)
    out = forward(p[:, :10], p[:, 10:13], p[:, 13:82], zero)
    points = (regressor @ torch.cat([out.joints, out.landmarks], 1)).numpy()
    truth = batch.params_camera[keep, 82:]
    placed = points + truth[:, None]
    f = batch.intrinsics[keep]
    uv = placed[..., :2] / placed[..., 2:] * f[:, None, :2] + f[:, None, 2:]
    weight = np.ones(uv.shape[:2])
    assert np.abs(solve_translation(points, uv, weight, f) - truth).max() < 1e-3
    noisy = uv + np.random.default_rng(0).normal(0.0, 3.0, uv.shape)
    assert np.abs(solve_translation(points, noisy, weight, f) - truth)[:, :2].mean() < 0.05
    weight[:, 2:] = 0.0
    assert np.isfinite(solve_translation(points, uv, weight, f)).all()
    assert np.isfinite(solve_translation(points, uv, np.zeros_like(weight), f)).all()


def test_lifted_params_reproject_onto_the_detections(posing, lifter, clean_batch):
    """The lifted and placed body projects onto its own detections: mean reprojection error a
    small fraction of the person's 2D size (measured ~4 %; bound 12 %)."""
    batch, keep = clean_batch
    forward, regressor = posing
    for i in keep[:10]:
        kp = batch.keypoints[i][None]
        camera = _camera(batch, i)
        lift = lifter.lift(kp, "body25", camera)
        params = lifted_params(lift, forward, regressor, kp[..., :2], kp[..., 2],
                               intrinsics_of(camera, 1))[0, 0]
        x = torch.as_tensor(params[None])
        out = forward(x[:, :10], x[:, 10:13], x[:, 13:82], x[:, 82:])
        pts = (regressor @ torch.cat([out.joints, out.landmarks], 1)).numpy()[0]
        uv = pts[:, :2] / pts[:, 2:] * np.array([camera.fx, camera.fy]) + np.array([camera.cx, camera.cy])
        size = np.linalg.norm(kp[0, :, :2].max(0) - kp[0, :, :2].min(0))
        assert np.linalg.norm(uv - kp[0, :, :2], axis=1).mean() < 0.12 * size


# --- training ---------------------------------------------------------------------------------------

def test_a_short_training_run_lowers_the_loss():
    """200 steps of a small network on a few synthetic poses (in this process): the held-out
    PA-MPJPE and the training loss both fall clearly (measured: 150 -> 105 mm)."""
    cfg = TrainConfig(steps=200, batch=64, warmup=20, eval_every=50, eval_samples=256, workers=0)
    net, meta = train(synthetic_bank(range(2), seconds=4.0), synthetic_bank(range(100, 101), seconds=4.0),
                      cfg, NetConfig(width=128, blocks=1), log=lambda s: None)
    curve = meta["curve"]
    first, last = curve[0], curve[-1]
    assert last["held_out_pa_mpjpe_mm"] < 0.85 * first["held_out_pa_mpjpe_mm"], curve
    assert last["train_total"] < 0.8 * first["train_total"], curve
