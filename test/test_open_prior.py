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
    with pytest.raises(ModelFileError, match=r"object\.npz: not a plain array file"):
        Pr.load_gmm(obj)
    (tmp_path / "junk.npz").write_bytes(b"not a zip file at all")
    with pytest.raises(ModelFileError, match=r"junk\.npz: not a readable \.npz"):
        Pr.load_gmm(tmp_path / "junk.npz")
    with pytest.raises(ModelFileError, match=r"absent\.npz: no such GMM file"):
        Pr.load_gmm(tmp_path / "absent.npz")
