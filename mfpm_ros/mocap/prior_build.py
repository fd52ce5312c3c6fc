"""Learn the open pose prior: a Gaussian mixture over SMPL's ``body_pose`` in SMPLify's form.

From the retargeted corpus (:mod:`.dataset`), the frames of the **train** subjects only
(:func:`.corpus.split_of`), every ``stride``-th frame (10 Hz from 30 Hz: neighbouring frames
add little), each also mirrored left/right (:func:`mirror_body_pose`) so the prior is
symmetric, are fitted with scikit-learn's ``GaussianMixture`` (EM from k-means, fixed seed,
deterministic). scikit-learn is needed here only, at build time: the node reads the result,
a plain ``.npz``, through the same loader as SMPLify's ``gmm_08.pkl``
(``mfpm_ros.fitting.priors.load_gmm``), and evaluates it as SMPLify does (the max-mixture
negative log-likelihood).

The mixture is fitted over the 21 body joints; SMPL's two hand joints (the fingers as one
block, held at rest in the retargeting because no clip captures fingers) get an independent
Gaussian of ``hand_sd_rad`` around rest in every component, so the file has SMPLify's 69
dimensions.

File layout (``allow_pickle=False``): ``means (K,69)``, ``covars (K,69,69)``, ``weights (K,)``
(gmm_08.pkl's names), ``version``, ``covariance_type``, ``train_clips``, ``frames``,
``mirrored``, ``hand_sd_rad``, ``reg_covar``, ``wide_joints`` / ``wide_sd_rad`` (joints left
out of the mixture, if any), ``source``, ``train_loglik`` /
``test_loglik`` (mean per-frame log-likelihood of the train / held-out test frames).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..model.skeleton import SMPL_JOINT_NAMES, mirrored_joint

__all__ = ["PRIOR_VERSION", "mirror_body_pose", "training_poses", "fit_prior", "save_prior",
           "build_prior", "max_mixture_energy"]

PRIOR_VERSION = 1
SOURCE = ("CMU Graphics Lab Motion Capture Database (mocap.cs.cmu.edu), cgspeed BVH "
          "conversions by Bruce Hahne, retargeted to the open body model")
BODY_DIMS = 63                  # joints 1..21; 22/23 are the hands
_MIRROR = [SMPL_JOINT_NAMES.index(mirrored_joint(n)) for n in SMPL_JOINT_NAMES]


def mirror_body_pose(body_pose: np.ndarray) -> np.ndarray:
    """(..., 69) -> (..., 69): the pose of the body reflected in its sagittal plane. Left and
    right joints swap, and each axis-angle (x, y, z) becomes (x, -y, -z) (x = the body's
    left, the reflected axis)."""
    p = np.asarray(body_pose).reshape(*np.shape(body_pose)[:-1], 23, 3)
    swapped = p[..., [j - 1 for j in _MIRROR[1:]], :]
    return (swapped * np.array([1.0, -1.0, -1.0])).reshape(np.shape(body_pose))


def training_poses(corpus: dict, split: str = "train", stride: int = 3,
                   clips: list[str] | None = None, max_frame_error_mm: float = 30.0
                   ) -> tuple[np.ndarray, list[str]]:
    """(poses (N,69), clip names) of ``split``'s clips in the corpus (or the named ``clips``),
    every ``stride``-th frame of each, frames whose retargeting residual exceeds
    ``max_frame_error_mm`` left out."""
    names = [str(c) for c in corpus["clips"]]
    chosen = [i for i, c in enumerate(names)
              if (clips is None and str(corpus["clip_split"][i]) == split)
              or (clips is not None and c in clips)]
    start = corpus["clip_start"]
    rows = []
    for i in chosen:
        r = np.arange(start[i], start[i + 1])[::stride]
        r = r[corpus["frame_error_mm"][r] <= max_frame_error_mm]
        rows.append(r)
    rows = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
    return corpus["body_pose"][rows].astype(np.float64), [names[i] for i in chosen]


def _dims_of(joints) -> np.ndarray:
    """body_pose indices (of the 63 body dimensions) of the named joints; a name without a
    side ('wrist') means both."""
    out = []
    for j, name in enumerate(SMPL_JOINT_NAMES[1:22]):
        if name in joints or name.split("_", 1)[-1] in joints:
            out += [3 * j, 3 * j + 1, 3 * j + 2]
    return np.asarray(out, dtype=np.int64)


def fit_prior(poses: np.ndarray, n_components: int = 8, covariance_type: str = "full",
              seed: int = 0, hand_sd_rad: float = 0.2, reg_covar: float = 1e-2,
              mirror: bool = True, wide_joints=(), wide_sd_rad: float = 0.5
              ) -> dict[str, np.ndarray]:
    """Fit the mixture to ``poses (N,69)`` (mirrored copies added when ``mirror``); returns
    the arrays of the prior file (module docstring) without the bookkeeping entries.

    ``reg_covar`` (rad^2) is added to every variance, inside EM (scikit-learn's
    ``reg_covar``): the floor of every direction's variance [measured: 0.01 (a 5.7 degree sd)
    against 0.001: real-motion 86.0 vs 90.8 mm, same-model 71.3 vs 75.0 mm (mfpm, 0.3 x SMPLify's
    weights, 8 frames per group/action): retargeted poses are smooth and regularised, so
    without a floor a full covariance is a needle in directions real people do use].
    ``wide_joints``: joints left out of the mixture (names, 'wrist' = both wrists): in every
    component an independent Gaussian of ``wide_sd_rad`` about the data's mean, like the hands."""
    from sklearn.mixture import GaussianMixture
    data = np.concatenate([poses, mirror_body_pose(poses)]) if mirror else poses
    wide = _dims_of(wide_joints)
    body = np.setdiff1d(np.arange(BODY_DIMS), wide)
    gmm = GaussianMixture(n_components=n_components, covariance_type=covariance_type,
                          reg_covar=reg_covar, max_iter=500, tol=1e-4, n_init=1,
                          init_params="kmeans", random_state=seed)
    gmm.fit(data[:, body])
    K = n_components
    if covariance_type == "full":
        body_cov = gmm.covariances_
    elif covariance_type == "diag":
        body_cov = np.stack([np.diag(c) for c in gmm.covariances_])
    else:
        raise ValueError(f"covariance_type must be 'full' or 'diag', not {covariance_type!r}")
    means = np.zeros((K, 69))
    means[:, body] = gmm.means_
    means[:, wide] = data[:, wide].mean(0)
    covars = np.zeros((K, 69, 69))
    covars[np.ix_(range(K), body, body)] = body_cov
    covars[:, wide, wide] = wide_sd_rad ** 2
    covars[:, BODY_DIMS:, BODY_DIMS:] = np.eye(69 - BODY_DIMS) * hand_sd_rad ** 2
    if mirror:
        means, covars, weights = _symmetrise(means, covars, gmm.weights_)
    else:
        weights = gmm.weights_
    return {"means": means, "covars": covars, "weights": weights / weights.sum(),
            "covariance_type": np.str_(covariance_type), "hand_sd_rad": np.float64(hand_sd_rad),
            "reg_covar": np.float64(reg_covar), "mirrored": np.bool_(mirror),
            "wide_joints": np.array(sorted(wide_joints), dtype=np.str_),
            "wide_sd_rad": np.float64(wide_sd_rad)}


def _mirror_matrix() -> np.ndarray:
    """(69,69) linear map of :func:`mirror_body_pose`."""
    return mirror_body_pose(np.eye(69)).T


def _symmetrise(means, covars, weights):
    """EM on mirrored data gives a mixture that is symmetric only up to its convergence: each
    component has a near mirror image among the others (or is its own). Match every component k
    to the component j whose mirror image is closest (an assignment, so the matching is one to
    one) and, where the matching pairs components up (j's partner is k), replace both by the
    average of one and the other's mirror image: the file is then exactly symmetric with the
    same K. Should the matching not pair up, the mirrored copies are added at half weight
    instead (2K components)."""
    from scipy.optimize import linear_sum_assignment
    M = _mirror_matrix()
    m_means = means @ M.T
    m_covars = np.einsum("ij,kjl,ml->kim", M, covars, M)
    cost = np.linalg.norm(means[:, None] - m_means[None], axis=-1)     # (k, j): k vs mirror j
    _, partner = linear_sum_assignment(cost)
    if np.all(partner[partner] == np.arange(len(means))):
        sym_means = 0.5 * (means + m_means[partner])
        sym_covars = 0.5 * (covars + m_covars[partner])
        # the average of a covariance and its partner's mirror is symmetric positive definite;
        # the means' spread adds the part of each that the other does not share
        d = means - m_means[partner]
        sym_covars = sym_covars + 0.25 * np.einsum("ki,kj->kij", d, d)
        return sym_means, sym_covars, 0.5 * (weights + weights[partner])
    return (np.concatenate([means, m_means]), np.concatenate([covars, m_covars]),
            np.concatenate([weights, weights]) / 2)


def max_mixture_energy(poses: np.ndarray, means, covars, weights) -> np.ndarray:
    """SMPLify's max-mixture energy ``min_k 0.5 d^T Sigma_k^-1 d + 0.5 log det Sigma_k
    - log w_k`` of each pose (N,69) -> (N,) (the normalising constant common to all
    components dropped): the fitter's value, in numpy, for checks."""
    prec = np.linalg.inv(covars)
    _, logdet = np.linalg.slogdet(covars)
    d = poses[:, None, :] - means[None]
    maha = np.einsum("nki,kij,nkj->nk", d, prec, d)
    return (0.5 * maha + 0.5 * logdet - np.log(weights)).min(axis=1)


def _mean_loglik(poses: np.ndarray, arrays: dict) -> float:
    """Mean log-likelihood per frame of the mixture (all 69 dimensions)."""
    from scipy.special import logsumexp
    means, covars, weights = arrays["means"], arrays["covars"], arrays["weights"]
    prec = np.linalg.inv(covars)
    _, logdet = np.linalg.slogdet(covars)
    d = poses[:, None, :] - means[None]
    maha = np.einsum("nki,kij,nkj->nk", d, prec, d)
    log_p = -0.5 * (maha + logdet + 69 * np.log(2 * np.pi)) + np.log(weights)
    return float(logsumexp(log_p, axis=1).mean())


def save_prior(path, arrays: dict) -> Path:
    """Write a prior file (``np.savez``, no pickle)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays)
    return path


def build_prior(corpus: dict, out_path, *, n_components: int = 8, covariance_type: str = "full",
                clip_fraction: float = 1.0, stride: int = 3, seed: int = 0, **fit_options
                ) -> dict:
    """Fit the prior on the corpus's train clips (``clip_fraction`` < 1: every
    round(1/fraction)-th train clip, for the data-amount comparison) and write it.
    ``fit_options``: :func:`fit_prior`'s (``reg_covar``, ``wide_joints``, ...)."""
    _, train = training_poses(corpus, "train", stride)
    if clip_fraction < 1.0:
        train = train[::max(1, int(round(1.0 / clip_fraction)))]
    poses, train = training_poses(corpus, stride=stride, clips=train)
    test_poses, _ = training_poses(corpus, "test", stride)
    arrays = fit_prior(poses, n_components, covariance_type, seed, **fit_options)
    arrays.update({
        "version": np.int64(PRIOR_VERSION), "train_clips": np.array(train),
        "frames": np.int64(len(poses)), "source": np.str_(SOURCE),
        "train_loglik": np.float64(_mean_loglik(poses, arrays)),
        "test_loglik": np.float64(_mean_loglik(test_poses, arrays)) if len(test_poses)
        else np.float64(np.nan)})
    save_prior(out_path, arrays)
    return arrays
