"""The shape population stored with a body model: who the betas describe, as a Gaussian mixture.

The open model's betas are principal components of a population of all ages (children, adults,
elderly people; see ``open_model_build``), so a unit Gaussian around beta = 0 is not its prior:
a 1.2 m child lies many standard deviations from the adult mean along the first component, and
people of one age vary along far fewer directions than the whole population does. The model
file therefore carries the population's own distribution, one Gaussian per age band:

    p(beta) = sum_c weights[c] N(beta; means[c], covariances[c])

with ``age_bands[c] = (from, to)`` years. The fitter's shape prior E_beta is that mixture's
negative log-density (``fitting.priors``); the benchmark and anything that trains over the
model's people draw bodies of given ages from it (:meth:`ShapePopulation.sample`).

Files without it (SMPL's own, older open models) get ``None``: their betas are unit-variance
PCA coefficients of one adult population, for which the unit Gaussian is the right prior.

Stored as the npz arrays ``shape_prior_means`` (C, NB), ``shape_prior_covariances``
(C, NB, NB), ``shape_prior_weights`` (C,) and ``shape_prior_age_bands`` (C, 2).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ARRAY_NAMES = ("shape_prior_means", "shape_prior_covariances", "shape_prior_weights",
               "shape_prior_age_bands")
ADULT_AGES = (18.0, 65.0)   # the adult population of the benchmark's "random adult shapes"


@dataclass(frozen=True, eq=False)
class ShapePopulation:
    """A Gaussian mixture over betas, one component per age band (see module docstring)."""
    means: np.ndarray          # (C, NB)
    covariances: np.ndarray    # (C, NB, NB) symmetric positive definite
    weights: np.ndarray        # (C,) > 0, sum 1: each band's share of the population
    age_bands: np.ndarray      # (C, 2) years, [from, to)

    @property
    def num_betas(self) -> int:
        return int(self.means.shape[1])

    def truncated(self, num_betas: int) -> "ShapePopulation":
        """The marginal over the first ``num_betas`` betas (exact for a Gaussian mixture)."""
        k = min(num_betas, self.num_betas)
        return ShapePopulation(self.means[:, :k].copy(), self.covariances[:, :k, :k].copy(),
                               self.weights.copy(), self.age_bands.copy())

    def bands_within(self, ages: tuple[float, float]) -> np.ndarray:
        """(c,) indices of the components whose age band lies inside ``ages`` = (from, to)."""
        lo, hi = ages
        inside = (self.age_bands[:, 0] >= lo - 1e-9) & (self.age_bands[:, 1] <= hi + 1e-9)
        return np.nonzero(inside)[0]

    def sample(self, rng: np.random.Generator, n: int, ages: tuple[float, float] | None = None,
               clip_sd: float | None = None, spread: float = 1.0) -> np.ndarray:
        """(n, NB) betas of random people aged ``ages`` (None: the whole population).

        A band is drawn by its share, then ``mean + L z`` with ``L L^T`` the band's covariance
        and ``z ~ N(0, spread^2)``, clipped to +-``clip_sd`` per coordinate when given (in the
        band's own standard deviations, so a clipped draw stays near its band)."""
        bands = np.arange(len(self.weights)) if ages is None else self.bands_within(ages)
        if len(bands) == 0:
            raise ValueError(f"no age band of the shape population lies within {ages}")
        share = self.weights[bands] / self.weights[bands].sum()
        chosen = bands[rng.choice(len(bands), size=n, p=share)]
        z = spread * rng.standard_normal((n, self.num_betas))
        if clip_sd is not None:
            z = np.clip(z, -clip_sd, clip_sd)
        chol = np.linalg.cholesky(self.covariances)                     # (C, NB, NB)
        return self.means[chosen] + np.einsum("nij,nj->ni", chol[chosen], z)

    def arrays(self) -> dict[str, np.ndarray]:
        """The npz arrays (see module docstring)."""
        return dict(zip(ARRAY_NAMES, (self.means, self.covariances, self.weights,
                                      self.age_bands)))


def population_problem(arrays: dict) -> str | None:
    """What is wrong with a file's shape-population arrays (None: nothing, or none present).

    ``arrays``: the file's arrays; either none of :data:`ARRAY_NAMES` or all of them."""
    present = [k for k in ARRAY_NAMES if k in arrays]
    if not present:
        return None
    if len(present) != len(ARRAY_NAMES):
        missing = [k for k in ARRAY_NAMES if k not in arrays]
        return f"has {present[0]!r} but not {', '.join(repr(k) for k in missing)}"
    values = {}
    for key in ARRAY_NAMES:
        value = arrays[key]
        if not isinstance(value, np.ndarray) or value.dtype.kind != "f":
            return f"{key!r} is not a floating-point array"
        if not np.isfinite(value).all():
            return f"{key!r} contains NaN or infinite values"
        values[key] = value
    means, covs, weights, bands = (values[k] for k in ARRAY_NAMES)
    if means.ndim != 2 or means.shape[0] < 1:
        return f"'shape_prior_means' has shape {means.shape}, expected (C, NB)"
    c, nb = means.shape
    if covs.shape != (c, nb, nb):
        return f"'shape_prior_covariances' has shape {covs.shape}, expected ({c}, {nb}, {nb})"
    if weights.shape != (c,) or (weights <= 0).any():
        return f"'shape_prior_weights' must be {c} positive numbers"
    if bands.shape != (c, 2) or (bands[:, 1] <= bands[:, 0]).any():
        return f"'shape_prior_age_bands' must be ({c}, 2) intervals (from < to)"
    if not np.allclose(covs, covs.transpose(0, 2, 1), atol=1e-6 * max(1.0, np.abs(covs).max())):
        return "'shape_prior_covariances' are not symmetric"
    try:
        np.linalg.cholesky(covs.astype(np.float64))
    except np.linalg.LinAlgError:
        return "a 'shape_prior_covariances' matrix is not positive definite"
    return None


def population_from_arrays(arrays: dict, num_betas: int) -> ShapePopulation | None:
    """The file's population over its first ``num_betas`` betas, or None when it has none.
    Call :func:`population_problem` first (this assumes valid arrays)."""
    if ARRAY_NAMES[0] not in arrays:
        return None
    means, covs, weights, bands = (np.asarray(arrays[k], dtype=np.float64) for k in ARRAY_NAMES)
    covs = 0.5 * (covs + covs.transpose(0, 2, 1))
    full = ShapePopulation(means, covs, weights / weights.sum(), bands)
    return full.truncated(num_betas)
