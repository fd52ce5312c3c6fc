"""The shipped open pose prior: loads through the same restricted path as SMPLify's gmm_08.pkl,
is mirror-symmetric, was trained on train subjects only; bad prior files give one error naming
the file."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from mfpm_ros.fitting import priors as Pr
from mfpm_ros.mocap.corpus import split_of
from mfpm_ros.mocap.prior_build import PRIOR_VERSION, mirror_body_pose
from mfpm_ros.model.body_model import ModelFileError


def _prior_arrays():
    with np.load(Pr.OPEN_POSE_PRIOR, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def test_open_prior_loads_through_the_gmm_path():
    gmm = Pr.load_gmm(Pr.OPEN_POSE_PRIOR)
    arrays = _prior_arrays()
    k = len(arrays["weights"])
    assert gmm.means.shape == (k, 69) and gmm.chol.shape == (k, 69, 69)
    assert int(arrays["version"]) == PRIOR_VERSION
    assert np.isclose(arrays["weights"].sum(), 1.0)
    clips = [str(c) for c in arrays["train_clips"]]
    assert len(clips) >= 50
    # trained on the train subjects only: the benchmark's test subjects never seen
    assert all(split_of(int(c.split("_")[0])) == "train" for c in clips)
    assert "CMU" in str(arrays["source"])
    # the default of every fitter
    assert Pr.pose_prior_path("open") == Pr.OPEN_POSE_PRIOR
    assert Pr.pose_prior_path("ranges") is None
    with pytest.raises(ValueError, match="pose_prior"):
        Pr.pose_prior_path("smplify")


def test_open_prior_is_mirror_symmetric():
    gmm = Pr.load_gmm(Pr.OPEN_POSE_PRIOR)
    arrays = _prior_arrays()
    rng = np.random.default_rng(0)
    # poses drawn from the mixture itself, and a few far from every component
    comp = rng.choice(len(arrays["weights"]), 64, p=arrays["weights"])
    poses = np.stack([rng.multivariate_normal(arrays["means"][c], arrays["covars"][c])
                      for c in comp])
    poses = np.concatenate([poses, rng.normal(0, 0.6, (16, 69))])
    energy = lambda p: (Pr.gmm_residuals(torch.as_tensor(p), gmm, 1.0) ** 2).sum(-1).numpy()  # noqa: E731
    assert np.allclose(energy(poses), energy(mirror_body_pose(poses)), rtol=1e-6, atol=1e-6)
    # and mirroring is what it claims: left and right swap, twice is the identity
    assert np.allclose(mirror_body_pose(mirror_body_pose(poses)), poses)
    p = np.zeros(69)
    p[3 * 0:3] = [0.5, 0.2, 0.1]                          # left hip (joint 1)
    m = mirror_body_pose(p)
    assert np.allclose(m[3:6], [0.5, -0.2, -0.1]) and np.allclose(m[:3], 0)


def test_mixture_residuals_match_smplify_energy_for_any_batch_shape():
    """The fitter's max-mixture residuals against SMPLify's energy computed independently
    from the covariances (numpy): the same best component and the same energy up to the one
    constant the fitter drops, whatever the leading batch dimensions."""
    from mfpm_ros.mocap.prior_build import max_mixture_energy
    gmm = Pr.load_gmm(Pr.OPEN_POSE_PRIOR)
    arrays = _prior_arrays()
    rng = np.random.default_rng(1)
    poses = np.concatenate([arrays["means"][rng.integers(0, len(arrays["weights"]), 20)]
                            + rng.normal(0, 0.2, (20, 69)), rng.normal(0, 0.8, (4, 69))])
    expected = max_mixture_energy(poses, arrays["means"], arrays["covars"], arrays["weights"])
    prec = np.linalg.inv(arrays["covars"])
    d = poses[:, None] - arrays["means"][None]
    _, logdet = np.linalg.slogdet(arrays["covars"])
    expected_best = (0.5 * np.einsum("nki,kij,nkj->nk", d, prec, d) + 0.5 * logdet
                     - np.log(arrays["weights"])).argmin(1)
    for shape in [(24,), (4, 6), (2, 3, 4)]:
        batch = torch.as_tensor(poses.reshape(*shape, 69))
        residuals, best = Pr.gmm_residuals(batch, gmm, 2.0, with_best=True)
        assert residuals.shape == (*shape, 70) and best.shape == shape
        energy = (residuals ** 2).sum(-1).reshape(-1).numpy() / 4.0          # weight 2 squared
        offset = energy - expected
        assert np.ptp(offset) < 1e-8 * max(1.0, np.abs(expected).max())
        assert np.array_equal(best.reshape(-1).numpy(), expected_best)
    assert torch.equal(Pr.gmm_residuals(torch.as_tensor(poses), gmm, 2.0),
                       Pr.gmm_residuals(torch.as_tensor(poses), gmm, 2.0, with_best=True)[0])


def _write(path, **arrays):
    np.savez(path, **arrays)
    return path


def test_bad_prior_files_name_the_file(tmp_path):
    good = _prior_arrays()
    base = {k: good[k] for k in ("means", "covars", "weights")}
    cases = {
        "shape.npz": ({**base, "means": base["means"][:, :60]}, r"'means' has shape"),
        "covshape.npz": ({**base, "covars": base["covars"][:, :69, :68]}, r"'covars' has shape"),
        "nan.npz": ({**base, "covars": np.where(np.eye(69, dtype=bool), np.nan, base["covars"])},
                    r"NaN or infinite"),
        "notpd.npz": ({**base, "covars": base["covars"] - 2.0 * np.eye(69) *
                       np.abs(base["covars"]).max()}, r"not positive definite"),
        "weights.npz": ({**base, "weights": -base["weights"]}, r"'weights' must be positive"),
        "missing.npz": ({"means": base["means"]}, r"lacks covars, weights"),
    }
    for name, (arrays, message) in cases.items():
        path = _write(tmp_path / name, **arrays)
        with pytest.raises(ModelFileError, match=rf"{name}: .*{message}"):
            Pr.load_gmm(path)
    obj = tmp_path / "object.npz"
    np.savez(obj, means=np.array([{"x": 1}], dtype=object), covars=base["covars"],
             weights=base["weights"])
    with pytest.raises(ModelFileError, match=r"object\.npz: array 'means' is a pickled Python object; refused"):
        Pr.load_gmm(obj)
    (tmp_path / "junk.npz").write_bytes(b"not a zip file at all")
    with pytest.raises(ModelFileError, match=r"junk\.npz: not a readable \.npz"):
        Pr.load_gmm(tmp_path / "junk.npz")
    with pytest.raises(ModelFileError, match=r"absent\.npz: no such GMM file"):
        Pr.load_gmm(tmp_path / "absent.npz")


def _depth_case_keypoints(model, yaw_deg: float = 0.0):
    """A noise-free frame of held-out test subject 02 (CMU 02_02, frame 57: walking, the right
    hip flexed about 30 degrees, the left forearm pointing forward), retargeted onto the body
    model and seen from 4 m in front, the person turned by ``yaw_deg`` about the vertical:
    body25 keypoints (25,3) px, the true joints (25,3) in the camera frame, the camera."""
    import dataclasses

    from mfpm_ros.fitting import Camera
    from mfpm_ros.mocap.bvh import read_bvh
    from mfpm_ros.mocap.retarget import (RetargetConfig, clip_targets, initial_pose, retarget,
                                         subsample_indices)
    from mfpm_ros.mocap.skeletons import release_for
    from mfpm_ros.model.forward import KeypointForward
    from mfpm_ros.model.keypoints import keypoint_regressor
    from shared_data import shared_path
    clip = read_bvh(shared_path("cmu/02_02.bvh.xz"))
    release = release_for(clip.skeleton)
    frames = subsample_indices(clip.num_frames, clip.fps, 30.0, True)
    frames = frames[(frames >= 29) & (frames < 89)]              # 0.5 s around frame 57
    kf = KeypointForward(dataclasses.replace(model, posedirs=None), landmark_names=())
    z = lambda *s: torch.zeros(*s, dtype=torch.float64)  # noqa: E731
    rest = kf(z(1, 10), z(1, 3), z(1, 69), z(1, 3)).joints[0].detach().numpy()
    result = retarget(clip_targets(clip, release, frames), release.targets, model,
                      RetargetConfig(), frames=frames, forward=kf,
                      init=initial_pose(clip, release, rest, frames))
    i = int(np.flatnonzero(frames == 57)[0])
    p = torch.as_tensor(result.params()[i:i + 1])
    full = KeypointForward(model)
    with torch.no_grad():
        out = full(p[:, :10], p[:, 10:13], p[:, 13:82], torch.zeros(1, 3, dtype=torch.float64))
    reg = keypoint_regressor(model, "body25").double()
    world = (reg @ torch.cat([out.joints, out.landmarks], 1))[0].numpy()     # (25,3), y up
    # the camera 4 m in front of the person (along the torso's facing), at pelvis height
    from mfpm_ros.bench.metrics import facing_direction
    f = facing_direction(world) * np.array([1.0, 0.0, 1.0])
    z = -f / np.linalg.norm(f)                           # optical axis: towards the person
    x = np.cross(z, [0.0, 1.0, 0.0])                     # image right
    R = np.stack([x, np.cross(z, x), z])                 # rows: x right, y down, z forward
    a = np.radians(yaw_deg)
    turn = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    cam_pts = (world - world[8]) @ R.T @ turn.T + np.array([0.0, 0.0, 4.0])
    camera = Camera.from_image(1280, 720, 900.0)
    uv = np.stack([900.0 * cam_pts[:, 0] / cam_pts[:, 2] + 640.0,
                   900.0 * cam_pts[:, 1] / cam_pts[:, 2] + 360.0], 1)
    return np.concatenate([uv, np.ones((25, 1))], 1), cam_pts, camera


@pytest.mark.shared_data("cmu/02_02.bvh.xz")
def test_depth_ambiguity_resolved_by_the_open_prior_not_by_ranges():
    """Noise-free, seen from 35 degrees off the front, a forward-flexed hip and a forearm
    pointing at the camera project almost like a straight leg and a forearm bent back: the
    ranges prior bends the forearm back (measured: the wrist 11 cm behind the elbow; at 20 and
    50 degrees 16 and 8 cm), the open prior puts both limbs on the right side (knee 16 cm,
    wrist 19 cm in front)."""
    from mfpm_ros.fitting import FitConfig, Fitter
    from mfpm_ros.model.body_model import load_body_model
    model = load_body_model(dtype=torch.float64)
    keypoints, truth, camera = _depth_case_keypoints(model, yaw_deg=-35.0)
    R_HIP, R_KNEE, L_ELBOW, L_WRIST = 9, 10, 6, 7
    # the truth: the knee and the wrist 15+ cm nearer the camera than the hip and the elbow
    assert truth[R_HIP, 2] - truth[R_KNEE, 2] > 0.15
    assert truth[L_ELBOW, 2] - truth[L_WRIST, 2] > 0.15

    def depth_gaps(prior: str, init: str):
        fit = Fitter(model, FitConfig(init=init), pose_prior=prior).fit(keypoints[None], "body25",
                                                                       camera)[0]
        j = fit.joints3d
        return j[R_HIP, 2] - j[R_KNEE, 2], j[L_ELBOW, 2] - j[L_WRIST, 2]

    # From the torso start the prior alone decides the limbs' depth.
    knee, wrist = depth_gaps("open", "torso")
    assert knee > 0.05 and wrist > 0.05, (knee, wrist)
    _, wrist_r = depth_gaps("ranges", "torso")
    assert wrist_r < 0.0, wrist_r                  # the forearm bent backwards
    # The default start (the lifter, trained on the same motion) gets both limbs right too.
    knee, wrist = depth_gaps("open", "lifter")
    assert knee > 0.05 and wrist > 0.05, (knee, wrist)
