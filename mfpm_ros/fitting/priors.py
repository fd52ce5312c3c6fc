"""The priors E_p of the paper's eq. 6 (all from SMPLify), as residual functions over tensors.

* angle prior E_a: SMPLify's exponential penalty on elbows and knees bending backwards;
* pose prior E_theta: a Gaussian max-mixture in SMPLify's form (:func:`load_gmm`): by default the
  shipped open prior (``mfpm_ros/data/open_pose_prior.npz``, learned from CMU motion capture by
  ``make pose-prior``), or SMPLify's own ``gmm_08.pkl`` when the user supplies it; or, with
  ``pose_prior='ranges'``, the built-in prior that needs no data: per-joint anatomical range
  limits (:data:`JOINT_RANGES_DEG`) plus a weak pull to a relaxed neutral pose;
* interpenetration E_sp: spheres along the torso and limbs whose radii come from the model's
  surface and follow the shape (:class:`SphereSet`); overlap of non-adjacent parts is penalised;
* shape prior E_beta: the negative log-density of the model's own population (a Gaussian per age
  band, :func:`population_prior`) when its file has one, else SMPLify's ``|beta|^2``.

Pose vectors are SMPL's ``body_pose`` (69 = 23 joints x axis-angle), joint j at ``3*(j-1)``.
SMPL's rest frames are aligned with the body: x = the body's left, y = up, z = forward.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from mfpm_ros import DATA_DIR
from mfpm_ros.files import input_file_problem
from mfpm_ros.model.body_model import SMPL_JOINT_NAMES, BodyModel, ModelFileError
from mfpm_ros.model.npz_file import read_npz
from mfpm_ros.model.safe_pickle import safe_load_pickle

NUM_BODY_POSE = 69

# --- angle prior [SMPLify] ------------------------------------------------------------------
# SMPLify (and SPIN's `angle_prior`): exp(sign * theta) at body_pose[[52, 55, 9, 12]] with signs
# (+1, -1, -1, -1): left elbow y, right elbow y, left knee x, right knee x. A knee flexes with
# +x (the shank swings back), a left elbow with -y (the forearm swings forward); the penalised
# direction is the unnatural one.
ANGLE_PRIOR_INDEX = (52, 55, 9, 12)
ANGLE_PRIOR_SIGN = (1.0, -1.0, -1.0, -1.0)


def angle_prior_residuals(body_pose: Tensor, weight: float, derivative: bool = False):
    """(..., 69) -> (..., 4): ``weight * exp(sign * theta)``; energy ``weight^2 sum exp(...)^2``.
    ``derivative``: also d r_i / d theta at ANGLE_PRIOR_INDEX[i], (..., 4)."""
    index = torch.as_tensor(ANGLE_PRIOR_INDEX, device=body_pose.device)
    sign = body_pose.new_tensor(ANGLE_PRIOR_SIGN)
    residuals = weight * torch.exp(body_pose.index_select(-1, index) * sign)
    return (residuals, residuals * sign) if derivative else residuals


# --- built-in pose prior: anatomical ranges + neutral pull ------------------------------------
# Normal active ranges of motion of adults from the American Academy of Orthopaedic Surgeons'
# tables (AAOS, "Joint Motion: Method of Measuring and Recording", 1965; reprinted in Greene &
# Heckman, "The Clinical Measurement of Joint Motion", AAOS 1994) and Norkin & White ("Measurement
# of Joint Motion: A Guide to Goniometry", 5th ed., 2016): hip flexion 120 / extension 30 /
# abduction 45 / adduction 30 / rotation 45 each way; knee flexion 135; ankle dorsiflexion 20 /
# plantarflexion 50 / inversion 35 / eversion 15; thoracolumbar flexion 80 / extension 25 /
# lateral flexion 35 / rotation 45; cervical flexion 45 / extension 45 / lateral flexion 45 /
# rotation 60-80; shoulder flexion 180 / extension 60 / abduction 180 / horizontal adduction 135
# / internal 70 / external rotation 90; elbow flexion 150, pronation 80 / supination 80; wrist
# flexion 80 / extension 70 / radial 20 / ulnar deviation 30; sternoclavicular elevation 45.
# Ranges shared by several SMPL joints (spine1-3; neck + head; collar + shoulder) are split
# between them. The limits below are boxes on the axis-angle components (x, y, z) of the left
# joint in degrees, with a small margin, since axis-angle components are Euler angles only
# approximately; the right side is the mirror image (x, -y, -z).
JOINT_RANGES_DEG: dict[str, tuple[tuple[float, float], ...]] = {
    # hip: -x flexes (thigh forward), +z abducts the left thigh, y rotates it about its axis
    "left_hip": ((-125, 35), (-50, 50), (-35, 50)),
    # knee: +x flexes; ~10 deg of hyperextension; little rotation
    "left_knee": ((-10, 145), (-20, 20), (-10, 10)),
    # ankle: -x dorsiflexes (toes up); -z inverts the left sole
    "left_ankle": ((-25, 55), (-25, 25), (-35, 20)),
    "left_foot": ((-40, 30), (-10, 10), (-10, 10)),
    # thoracolumbar range split over three joints; +x flexes (bends forward)
    "spine1": ((-15, 35), (-20, 20), (-15, 15)),
    "spine2": ((-15, 35), (-20, 20), (-15, 15)),
    "spine3": ((-15, 35), (-20, 20), (-15, 15)),
    # cervical range split over neck and head; y turns the head
    "neck": ((-30, 30), (-45, 45), (-25, 25)),
    "head": ((-30, 30), (-45, 45), (-25, 25)),
    # sternoclavicular: +z elevates the left collar, -y protracts it
    "left_collar": ((-15, 15), (-20, 15), (-10, 30)),
    # glenohumeral, from the T-pose: -z lowers the left arm (hanging = -90), -y swings it forward
    "left_shoulder": ((-90, 90), (-135, 45), (-100, 90)),
    # elbow: -y flexes the left forearm; x is pro/supination about the forearm
    "left_elbow": ((-90, 90), (-150, 10), (-15, 15)),
    # wrist: -z flexes (palm down in the T-pose), -y deviates towards the thumb
    "left_wrist": ((-30, 30), (-20, 30), (-80, 70)),
    "left_hand": ((-20, 20), (-20, 20), (-20, 20)),
}

# The relaxed standing pose the neutral pull aims at (axis-angle degrees, left side; mirrored):
# arms hanging about 25 degrees from the body, elbows and knees slightly bent. SMPL's own rest
# pose is the T-pose, which people rarely hold; pulling to it would lift the arms.
NEUTRAL_POSE_DEG: dict[str, tuple[float, float, float]] = {
    "left_shoulder": (0.0, 0.0, -65.0),
    "left_elbow": (0.0, -15.0, 0.0),
    "left_knee": (5.0, 0.0, 0.0),
}


def _mirror_name(name: str) -> str | None:
    return "left_" + name[6:] if name.startswith("right_") else None


def _per_joint_table(table: dict, default) -> np.ndarray:
    """dict of left/central joints -> (23, ...) array over SMPL's body joints (1..23), right
    side mirrored: axis-angle (x, y, z) -> (x, -y, -z)."""
    rows = []
    for name in SMPL_JOINT_NAMES[1:]:
        left = _mirror_name(name)
        if name in table:
            rows.append(np.asarray(table[name], dtype=np.float64))
        elif left is not None and left in table:
            value = np.asarray(table[left], dtype=np.float64).copy()
            if value.ndim == 2:                               # (lo, hi) per axis
                value[1:] = -value[1:, ::-1]
            else:
                value[1:] = -value[1:]
            rows.append(value)
        else:
            rows.append(np.asarray(default, dtype=np.float64))
    return np.stack(rows)


def range_limits_rad() -> tuple[np.ndarray, np.ndarray]:
    """(lo (69,), hi (69,)) radians for body_pose, from :data:`JOINT_RANGES_DEG`."""
    table = _per_joint_table(JOINT_RANGES_DEG, ((-180, 180),) * 3)   # (23,3,2)
    rad = np.radians(table)
    return rad[..., 0].reshape(-1), rad[..., 1].reshape(-1)


def neutral_pose_rad() -> np.ndarray:
    """(69,) the relaxed neutral body_pose (radians)."""
    return np.radians(_per_joint_table(NEUTRAL_POSE_DEG, (0.0, 0.0, 0.0))).reshape(-1)


def range_residuals(body_pose: Tensor, lo: Tensor, hi: Tensor, weight: float,
                    derivative: bool = False):
    """(..., 69) -> (..., 69): ``weight * (relu(theta - hi) + relu(lo - theta))`` (radians);
    zero inside the range, so it never biases a plausible pose. ``derivative``: also the
    diagonal of its Jacobian (..., 69)."""
    residuals = weight * (torch.relu(body_pose - hi) + torch.relu(lo - body_pose))
    if not derivative:
        return residuals
    return residuals, weight * ((body_pose > hi).to(body_pose.dtype) - (body_pose < lo).to(body_pose.dtype))


def neutral_residuals(body_pose: Tensor, neutral: Tensor, weight: float, sigma_rad,
                      robust: float = 0.0, derivative: bool = False):
    """(..., 69) -> (..., 69): ``weight * sqrt(0.5) * (theta - neutral) / sigma`` -- the weak
    pull to a neutral pose, a single wide Gaussian in SMPLify's 0.5 * Mahalanobis form.
    sigma_rad: a float or (69,) per component. ``robust`` > 0 makes it a Geman-McClure pull in
    units of sigma (``u c / sqrt(c^2 + u^2)``): the same near neutral, but a pose far from
    neutral (a deep squat) is not pulled back harder the further it is. ``derivative``: also
    the diagonal of its Jacobian (..., 69): ``k / sigma`` or, robust, ``k c^3 / (sigma (c^2 +
    u^2)^(3/2))``."""
    k = weight * math.sqrt(0.5)
    u = (body_pose - neutral) / sigma_rad
    if robust > 0:
        shrink = robust * torch.rsqrt(robust * robust + u * u)
        residuals = k * u * shrink
        return (residuals, k * shrink ** 3 / sigma_rad) if derivative else residuals
    residuals = k * u
    return (residuals, (k / sigma_rad) * torch.ones_like(u)) if derivative else residuals


# --- SMPLify's Gaussian mixture pose prior ----------------------------------------------------

@dataclass(frozen=True)
class GMMPrior:
    """SMPLify's max-mixture: energy ``min_k 0.5 (theta - mu_k)^T P_k (theta - mu_k) + c_k``.

    means (K,69), chol (K,69,69) with ``P_k = chol_k chol_k^T`` (P = inverse covariance),
    const (K,) = ``-log w_k + 0.5 log det Sigma_k`` minus its minimum over k (SMPLify's
    normalised mixture weights, SPIN's ``nll_weights``; constants common to all components,
    such as (2 pi)^(69/2), do not change which component is best and are dropped).
    """
    path: str
    means: Tensor
    chol: Tensor
    const: Tensor

    def to(self, dtype, device) -> "GMMPrior":
        return GMMPrior(self.path, self.means.to(dtype=dtype, device=device),
                        self.chol.to(dtype=dtype, device=device),
                        self.const.to(dtype=dtype, device=device))

    @cached_property
    def whitening(self) -> tuple[Tensor, Tensor]:
        """(D, K*D) the K matrices ``chol_k`` side by side and (K, D) the means whitened,
        ``mu_k chol_k``: component k's whitened offset ``(theta - mu_k) chol_k`` is block k of
        ``theta @ stacked`` minus row k, one matrix product for all K components where a batched
        product makes K small ones [measured on the 2-core EPYC, one person: 36 us against
        80-120 us for the einsum of K products]."""
        k, d, _ = self.chol.shape
        return (self.chol.permute(1, 0, 2).reshape(d, k * d),
                (self.means.unsqueeze(1) @ self.chol).squeeze(1))


OPEN_POSE_PRIOR = DATA_DIR / "open_pose_prior.npz"
POSE_PRIORS = ("open", "ranges")     # the choices of the pose_prior parameter / --pose-prior


def pose_prior_path(pose_prior: str, gmm_path: str | Path | None = None) -> Path | None:
    """The mixture file a fitter uses: ``gmm_path`` when given (SMPLify's ``gmm_08.pkl`` or any
    file in its layout), else the shipped open prior for ``pose_prior='open'``, else None
    (``'ranges'``: the built-in ranges + neutral prior). Raises ValueError for another name."""
    if pose_prior not in POSE_PRIORS:
        raise ValueError(f"pose_prior must be one of {', '.join(POSE_PRIORS)}, not {pose_prior!r}")
    if gmm_path:
        return Path(gmm_path)
    return OPEN_POSE_PRIOR if pose_prior == "open" else None


def load_gmm(path: str | Path) -> GMMPrior:
    """Load a pose mixture in SMPLify's ``gmm_08.pkl`` layout: ``means`` (K,69), ``covars``
    (K,69,69), ``weights`` (K,), from a ``.pkl`` (SMPLify's file, through the restricted
    unpickler) or a ``.npz`` (the open prior, read without pickle).

    Raises :class:`ModelFileError` naming the file and the problem (unsafe or corrupt file,
    missing key, wrong shape, non-finite values, covariance not positive definite).
    """
    path = Path(path).expanduser()
    if path.suffix == ".npz":        # read_npz checks the file itself
        data = read_npz(path, kind="GMM file", what="mixture arrays")
    else:
        problem = input_file_problem(path, "GMM file")
        if problem:
            raise ModelFileError(f"{path}: {problem}")
        data = safe_load_pickle(path)
    if not isinstance(data, dict):
        raise ModelFileError(f"{path}: a GMM file holds a dict of arrays, not {type(data).__name__}")
    missing = [k for k in ("means", "covars", "weights") if k not in data]
    if missing:
        raise ModelFileError(f"{path}: GMM file lacks {', '.join(missing)} (SMPLify's "
                             "gmm_08.pkl layout: means (K,69), covars (K,69,69), weights (K,))")
    arrays = {}
    for key in ("means", "covars", "weights"):
        value = data[key]
        if not isinstance(value, np.ndarray) or value.dtype.kind not in "fiu":
            raise ModelFileError(f"{path}: GMM {key!r} is not a numeric array")
        value = value.astype(np.float64)
        if not np.isfinite(value).all():
            raise ModelFileError(f"{path}: GMM {key!r} contains NaN or infinite values")
        arrays[key] = value
    means, covars, weights = arrays["means"], arrays["covars"], arrays["weights"].reshape(-1)
    if means.ndim != 2 or means.shape[1] != NUM_BODY_POSE or means.shape[0] < 1:
        raise ModelFileError(f"{path}: GMM 'means' has shape {means.shape}, expected (K, 69)")
    k = means.shape[0]
    if covars.shape != (k, NUM_BODY_POSE, NUM_BODY_POSE):
        raise ModelFileError(f"{path}: GMM 'covars' has shape {covars.shape}, expected "
                             f"({k}, 69, 69)")
    if weights.shape != (k,):
        raise ModelFileError(f"{path}: GMM 'weights' has shape {weights.shape}, expected ({k},)")
    if (weights <= 0).any():
        raise ModelFileError(f"{path}: GMM 'weights' must be positive")
    try:
        return gaussian_mixture(str(path), means, covars, weights)
    except np.linalg.LinAlgError:
        raise ModelFileError(f"{path}: a GMM covariance is not positive definite") from None


def gaussian_mixture(source: str, means: np.ndarray, covars: np.ndarray, weights: np.ndarray
                     ) -> GMMPrior:
    """The :class:`GMMPrior` of a Gaussian mixture: means (K,D), covariances (K,D,D), weights
    (K,) > 0. Raises ``np.linalg.LinAlgError`` when a covariance is not positive definite."""
    covars = 0.5 * (covars + covars.transpose(0, 2, 1))
    precisions = np.linalg.inv(covars)
    chol = np.linalg.cholesky(0.5 * (precisions + precisions.transpose(0, 2, 1)))
    sign, logdet = np.linalg.slogdet(covars)
    if (sign <= 0).any() or not np.isfinite(chol).all():
        raise np.linalg.LinAlgError("covariance not positive definite")
    const = -np.log(weights / weights.sum()) + 0.5 * logdet
    const = const - const.min()              # >= 0, so it can be a residual's square
    as_t = lambda a: torch.as_tensor(a, dtype=torch.float64)  # noqa: E731
    return GMMPrior(source, as_t(means), as_t(chol), as_t(const))


def gmm_residuals(body_pose: Tensor, gmm: GMMPrior, weight: float, with_best: bool = False):
    """Max-mixture residuals of the best component k per sample (SMPLify's
    ``MaxMixtureCompleteWrapper``): body_pose (..., D) -> (..., D + 1) =
    ``[weight sqrt(0.5) chol_k^T (theta - mu_k), weight sqrt(c_k)]``, so the energy is
    ``weight^2 (0.5 Mahalanobis_k + c_k)`` with ``c_k >= 0`` (see :class:`GMMPrior`).
    ``with_best``: the pair (residuals, k (...,)), k giving the Jacobian (..., D + 1, D), the
    best component's (piecewise constant): ``gmm_jacobian_scale(weight) * gmm_jacobians(gmm)[k]``
    (the fitter keeps those per component in its Jacobian columns, ``objective.FreeColumns``)."""
    stacked, whitened_means = gmm.whitening
    k, d = whitened_means.shape
    whitened = (body_pose @ stacked).unflatten(-1, (k, d)) - whitened_means  # (...,K,D)
    energy = 0.5 * (whitened * whitened).sum(-1) + gmm.const              # (...,K)
    best = energy.argmin(-1)                                               # (...)
    # gather and plain indexing: take_along_dim costs twice as much on these small tensors
    chosen = whitened.gather(-2, best[..., None, None].expand(*best.shape, 1, d)).squeeze(-2)
    const = gmm.const[best].unsqueeze(-1)                                  # (...,1)
    residuals = weight * torch.cat([math.sqrt(0.5) * chosen, const.sqrt()], dim=-1)
    return (residuals, best) if with_best else residuals


def gmm_jacobian_scale(weight: float) -> float:
    """The factor of :func:`gmm_jacobians` in the Jacobian of :func:`gmm_residuals`."""
    return weight * math.sqrt(0.5)


def gmm_jacobians(gmm: GMMPrior) -> Tensor:
    """(K, D + 1, D): ``[chol_k^T; 0]``, the Jacobian of component k's residuals divided by
    ``weight sqrt(0.5)`` (the constant's row does not move)."""
    chol_t = gmm.chol.transpose(-1, -2)
    return torch.cat([chol_t, chol_t.new_zeros(chol_t.shape[0], 1, chol_t.shape[-1])], dim=-2)


# --- shape prior ------------------------------------------------------------------------------

def population_prior(model: BodyModel, floor_sd: float = 0.0,
                     strength: float = 1.0) -> GMMPrior | None:
    """The shape prior of a model whose file carries its population (the open model: a
    Gaussian per age band over its betas, see ``mfpm_ros.model.population``); None when it
    has none (SMPL files: unit-variance adult PCA betas, whose prior is the unit Gaussian).

    ``floor_sd``: every band's covariance plus ``floor_sd^2 I``. The bands are fitted to
    Anny's sampler, which varies five phenotype sliders at a given age, so each band is nearly
    flat in the other directions of the 10 (standard deviations down to 0.03); real bodies, and
    detectors placing their keypoints differently, vary there too.
    ``strength``: the whole negative log-density times this (covariances divided by it, the
    components' constants multiplied), i.e. E_beta's weights times ``strength`` for this prior
    only; the unit Gaussian of SMPL files keeps SMPLify's weights."""
    pop = model.shape_population
    if pop is None:
        return None
    covariances = (pop.covariances + floor_sd ** 2 * np.eye(pop.num_betas)) / strength
    prior = gaussian_mixture(f"{model.name} shape population", pop.means, covariances,
                             pop.weights)
    return replace(prior, const=prior.const * strength)


def shape_residuals(betas: Tensor, weight: float, prior: GMMPrior | None = None,
                    with_best: bool = False):
    """E_beta. Without a population: (..., NB) -> (..., NB) ``weight * beta`` [SMPLify: betas
    are unit-variance PCA coefficients of one adult population, energy ``weight^2 |beta|^2``].
    With one: the mixture's negative log-density on the same scale, ``weight^2 (Mahalanobis_k
    + 2 c_k)`` of the best component k, (..., NB + 1); for a single unit Gaussian at 0 that is
    exactly SMPLify's term, so SMPLify's annealed weights keep their meaning: a person as far
    from the people of their own age as one adult sd is from the adult mean costs the same.
    Without a population the Jacobian is ``weight`` times the identity; with one,
    ``with_best`` gives (residuals, best component) as :func:`gmm_residuals` does, with the
    mixture weight :func:`shape_mixture_weight`."""
    if prior is None:
        return weight * betas
    return gmm_residuals(betas, prior, shape_mixture_weight(weight), with_best=with_best)


def shape_mixture_weight(weight: float) -> float:
    """The mixture weight of :func:`shape_residuals` with a population: E_beta's weight on
    SMPLify's scale, where the energy carries no 0.5."""
    return weight * math.sqrt(2.0)


# --- interpenetration ---------------------------------------------------------------------------

@dataclass(frozen=True)
class SphereSet:
    """Spheres along the bones of the body for the interpenetration term.

    centres = ``interp @ joints``: interp (S,24) places each sphere at a fixed fraction along a
    bone of the posed skeleton. radius(beta) = ``radius0 + radius_dirs @ beta`` (S,), fitted to
    the model's surface around that point (see :func:`build_spheres`). pairs (P,2): sphere
    pairs on non-adjacent parts that do not touch in the rest pose.
    """
    interp: Tensor        # (S,24)
    radius0: Tensor       # (S,)
    radius_dirs: Tensor   # (S,NB)
    pairs: Tensor         # (P,2) long
    part_of: tuple[str, ...]

    @cached_property
    def pair_index(self) -> Tensor:
        """(P,) index of each pair in a flattened (S,S) matrix."""
        return self.pairs[:, 0] * len(self.part_of) + self.pairs[:, 1]

    @cached_property
    def pair_sum(self) -> Tensor:
        """(S,P) with ones at (i,p) and (j,p): ``radius @ pair_sum`` = r_i + r_j per pair."""
        m = torch.zeros(len(self.part_of), len(self.pairs), dtype=self.radius0.dtype,
                        device=self.radius0.device)
        cols = torch.arange(len(self.pairs), device=m.device)
        m[self.pairs[:, 0], cols] = 1.0
        m[self.pairs[:, 1], cols] += 1.0
        return m

    def to(self, dtype, device) -> "SphereSet":
        return SphereSet(self.interp.to(dtype=dtype, device=device),
                         self.radius0.to(dtype=dtype, device=device),
                         self.radius_dirs.to(dtype=dtype, device=device),
                         self.pairs.to(device=device), self.part_of)


# (part, joint a, joint b, fractions along a->b, joints whose skin the radius is measured on)
_J = {n: i for i, n in enumerate(SMPL_JOINT_NAMES)}
_PARTS = [
    ("torso", "pelvis", "spine1", (0.0,), ("pelvis",)),
    ("torso", "spine1", "spine2", (0.0,), ("spine1",)),
    ("torso", "spine2", "spine3", (0.0,), ("spine2",)),
    ("torso", "spine3", "neck", (0.0, 0.35, 0.7), ("spine3",)),
    ("head", "neck", "head", (1.6,), ("head",)),
]
for _side in ("left", "right"):
    _PARTS += [
        (f"{_side}_upper_arm", f"{_side}_shoulder", f"{_side}_elbow", (0.35, 0.75),
         (f"{_side}_shoulder",)),
        (f"{_side}_forearm", f"{_side}_elbow", f"{_side}_wrist", (0.25, 0.75),
         (f"{_side}_elbow",)),
        (f"{_side}_hand", f"{_side}_wrist", f"{_side}_hand", (1.0,),
         (f"{_side}_wrist", f"{_side}_hand")),
        (f"{_side}_thigh", f"{_side}_hip", f"{_side}_knee", (0.25, 0.5, 0.75), (f"{_side}_hip",)),
        (f"{_side}_shin", f"{_side}_knee", f"{_side}_ankle", (0.25, 0.5, 0.75),
         (f"{_side}_knee",)),
    ]
# Parts joined at a joint may overlap there; their spheres are never compared.
_ADJACENT = {("torso", "head")}
for _side in ("left", "right"):
    _ADJACENT |= {("torso", f"{_side}_upper_arm"), ("torso", f"{_side}_thigh"),
                  (f"{_side}_upper_arm", f"{_side}_forearm"), (f"{_side}_forearm", f"{_side}_hand"),
                  (f"{_side}_thigh", f"{_side}_shin")}


def _relevant(a: str, b: str) -> bool:
    """Pairs of parts that can actually collide in a pose within the ranges: a forearm or hand
    against anything, a leg against the other leg, a shin against the torso. (Head vs shin and
    the like are left out: a pair costs work in every solver evaluation.)"""
    ends = ("forearm", "hand")
    if any(a.endswith(e) or b.endswith(e) for e in ends):
        return True
    legs = ("thigh", "shin")
    if any(a.endswith(x) for x in legs) and any(b.endswith(x) for x in legs):
        return a.split("_")[0] != b.split("_")[0]
    return {a, b} in ({"torso", "left_shin"}, {"torso", "right_shin"})


# Lower quantile of the surface's distance from the bone axis: a sphere inscribed in an
# elliptical cross-section (the torso is wider than deep) rather than one bulging out of it, so
# the penalty fires on clear penetration only [measured on the default model].
RADIUS_QUANTILE = 0.25


def _radii(vertices: np.ndarray, joints: np.ndarray, owner: np.ndarray) -> list[float]:
    """Radius of each sphere of _PARTS for one shaped rest mesh. vertices (V,3), joints
    (24,3), owner (V,) index of the joint with the largest skinning weight."""
    out = []
    for _, a, b, fractions, skin in _PARTS:
        pa, pb = joints[_J[a]], joints[_J[b]]
        axis = pb - pa
        length = max(np.linalg.norm(axis), 1e-6)
        axis = axis / length
        mask = np.isin(owner, [_J[s] for s in skin])
        pts = vertices[mask]
        spacing = length * (0.5 / max(len(fractions), 1) + 0.15)
        for t in fractions:
            centre = pa + t * (pb - pa)
            rel = pts - centre
            along = rel @ axis
            radial = np.linalg.norm(rel - along[:, None] * axis, axis=1)
            near = np.abs(along) <= spacing
            if near.sum() < 8:                   # thin slab: use the nearest part vertices
                order = np.argsort(np.linalg.norm(rel, axis=1))[:32]
                near = np.zeros(len(pts), bool)
                near[order] = True
            out.append(float(np.quantile(radial[near], RADIUS_QUANTILE)) if near.any() else 0.02)
    return out


def build_spheres(model: BodyModel) -> SphereSet:
    """Spheres of the model, radii linear in beta (central differences at beta = +-1)."""
    v_template = model.v_template.detach().double().cpu().numpy()
    shapedirs = model.shapedirs.detach().double().cpu().numpy()             # (V,3,NB)
    j_reg = model.J_regressor.detach().double().cpu().numpy()
    weights = model.lbs_weights.detach().double().cpu().numpy()
    surface = model.surface_vertex_count if model.surface_vertex_count > 0 else len(v_template)
    owner = np.argmax(weights, axis=1)
    owner[surface:] = -1                                                    # helper vertices

    def radii(betas: np.ndarray) -> np.ndarray:
        verts = v_template + shapedirs @ betas
        return np.asarray(_radii(verts, j_reg @ verts, owner))

    nb = model.num_betas
    radius0 = radii(np.zeros(nb))
    dirs = np.stack([(radii(np.eye(nb)[k]) - radii(-np.eye(nb)[k])) / 2.0 for k in range(nb)], 1)

    interp, part_of = [], []
    for part, a, b, fractions, _ in _PARTS:
        for t in fractions:
            row = np.zeros(len(SMPL_JOINT_NAMES))
            row[_J[a]] += 1.0 - t
            row[_J[b]] += t
            interp.append(row)
            part_of.append(part)
    interp = np.stack(interp)
    rest_joints = j_reg @ v_template
    centres = interp @ rest_joints
    pairs = []
    for i in range(len(part_of)):
        for j in range(i + 1, len(part_of)):
            pi, pj = part_of[i], part_of[j]
            if pi == pj or (pi, pj) in _ADJACENT or (pj, pi) in _ADJACENT or not _relevant(pi, pj):
                continue
            if np.linalg.norm(centres[i] - centres[j]) < radius0[i] + radius0[j]:
                continue                         # touching at rest: treated as adjacent
            pairs.append((i, j))
    t = lambda a: torch.as_tensor(a, dtype=torch.float64)  # noqa: E731
    return SphereSet(t(interp), t(np.maximum(radius0, 0.005)), t(dirs),
                     torch.as_tensor(np.asarray(pairs, dtype=np.int64).reshape(-1, 2)),
                     tuple(part_of))


def interpenetration_residuals(joints: Tensor, betas: Tensor, spheres: SphereSet, weight: float,
                               d_joints: Tensor | None = None, d_betas: Tensor | None = None):
    """E_sp: joints (..., 24, 3) posed, betas (..., NB) -> (..., P) = ``weight * relu(r_i + r_j -
    |c_i - c_j|)`` (metres of overlap) over the sphere pairs.

    Distances come from the Gram matrix of the S centres (one batched matmul) rather than from
    P gathered differences: the solver evaluates thousands of rows at once, and the (rows, P, 3)
    difference tensor cost more than everything else in an iteration [measured].

    With ``d_joints`` (..., 24, 3, n) and ``d_betas`` (NB, n) (the derivatives of the joints and
    betas by n parameters) also the Jacobian (..., P, n): ``weight (d reach - u . (dc_i -
    dc_j))`` on overlapping pairs, u the unit vector between the centres; None when no pair
    overlaps (residuals and Jacobian are then zero: the usual case)."""
    lead = joints.shape[:-2]
    flat = joints.reshape(-1, joints.shape[-2], 3)                          # (N,24,3)
    centres = spheres.interp @ flat                                         # (N,S,3)
    squared = (centres * centres).sum(-1)                                   # (N,S)
    gram = (centres @ centres.transpose(1, 2)).flatten(1)                   # (N,S*S)
    d2 = squared @ spheres.pair_sum - 2.0 * gram.index_select(1, spheres.pair_index)
    distance = torch.sqrt(d2.clamp(min=1e-12))                              # (N,P)
    radius = spheres.radius0 + betas.reshape(-1, betas.shape[-1]) @ spheres.radius_dirs.T
    reach = radius.clamp(min=0.005) @ spheres.pair_sum                      # (N,P) r_i + r_j
    residuals = (weight * torch.relu(reach - distance)).view(*lead, -1)
    if d_joints is None:
        return residuals
    n = d_joints.shape[-1]
    active = reach > distance
    if not bool(active.any()):               # the usual case: nothing overlaps
        return residuals, None
    d_centres = (spheres.interp @ d_joints.reshape(-1, 24, 3 * n)).view(-1, len(spheres.part_of), 3, n)
    first, second = spheres.pairs[:, 0], spheres.pairs[:, 1]
    between = centres[:, first] - centres[:, second]                        # (N,P,3)
    d_between = d_centres[:, first] - d_centres[:, second]                  # (N,P,3,n)
    d_distance = (between.unsqueeze(-1) * d_between).sum(-2) / distance.unsqueeze(-1)
    grows = (radius > 0.005).to(radius.dtype)                               # (N,S): not clamped
    d_radius = grows.unsqueeze(-1) * (spheres.radius_dirs @ d_betas)        # (N,S,n)
    d_reach = d_radius[:, first] + d_radius[:, second]
    active = active.to(radius.dtype).unsqueeze(-1)
    return residuals, (weight * active * (d_reach - d_distance)).view(*lead, -1, n)
