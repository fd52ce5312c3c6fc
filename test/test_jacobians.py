"""The solver's exact Jacobians equal finite differences (float64), and the Levenberg-Marquardt
solver reaches the minimum scipy.optimize.least_squares reaches.

Central differences with step 1e-6 have a truncation error ~1e-12 relative to the curvature
and a rounding error ~1e-10 relative to the residuals, so agreement to 1e-6 of the Jacobian's
largest entry is a tight test: a wrong sign, a missing chain term or a dropped pose-corrective
derivative is off by O(1).
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from fit_helpers import CAMERA, WALK_POSE, detections, model64, person_params
from mfpm_ros.fitting import FitConfig, Fitter
from mfpm_ros.fitting import priors as Pr
from mfpm_ros.fitting import stages as S
from mfpm_ros.fitting.objective import NUM_PARAMS, TRANSL, FrameTargets, Objective
from mfpm_ros.fitting.solver import levenberg_marquardt
from mfpm_ros.geometry import Camera
from mfpm_ros.model.forward import KeypointForward

TOLERANCE = 1e-6          # of the largest |entry| of the Jacobian


def _central_difference(fun, x: torch.Tensor, step: float = 1e-6) -> torch.Tensor:
    """fun: (S, n) -> (S, M); x (n,) -> (M, n)."""
    n = x.shape[0]
    plus = x.repeat(n, 1) + step * torch.eye(n, dtype=x.dtype)
    minus = x.repeat(n, 1) - step * torch.eye(n, dtype=x.dtype)
    return ((fun(plus) - fun(minus)) / (2 * step)).T


def _assert_close(exact: torch.Tensor, numeric: torch.Tensor, what: str) -> None:
    scale = float(numeric.abs().max())
    error = float((exact - numeric).abs().max())
    assert error <= TOLERANCE * max(scale, 1.0), f"{what}: max error {error:.3g} (scale {scale:.3g})"


def _random_params(generator: torch.Generator, batch: int) -> torch.Tensor:
    p = torch.zeros(batch, NUM_PARAMS, dtype=torch.float64)
    p[:, :10] = torch.randn(batch, 10, generator=generator, dtype=torch.float64)
    p[:, 10:82] = 0.4 * torch.randn(batch, 72, generator=generator, dtype=torch.float64)
    p[:, 82:] = torch.tensor([0.1, -0.2, 3.5]) + 0.2 * torch.randn(batch, 3, generator=generator,
                                                                   dtype=torch.float64)
    return p


def _with_pose_correctives(model, seed: int = 0):
    """The open model (which has none) with random pose-corrective blend shapes, so the
    landmarks' derivative through the pose feature is checked too."""
    generator = torch.Generator().manual_seed(seed)
    posedirs = 2e-3 * torch.randn(207, model.num_vertices * 3, generator=generator,
                                  dtype=model.dtype)
    return dataclasses.replace(model, posedirs=posedirs)


@pytest.mark.parametrize("correctives", [False, True])
def test_kinematic_jacobian_equals_autograd(correctives):
    model = model64()[0]
    if correctives:
        model = _with_pose_correctives(model)
    forward = KeypointForward(model)
    p = _random_params(torch.Generator().manual_seed(1), 3)
    out, joints_jac, landmarks_jac = forward.jacobian(p[:, :10], p[:, 10:13], p[:, 13:82], p[:, 82:])
    plain = forward(p[:, :10], p[:, 10:13], p[:, 13:82], p[:, 82:])
    torch.testing.assert_close(out.joints, plain.joints, rtol=0, atol=1e-12)
    torch.testing.assert_close(out.landmarks, plain.landmarks, rtol=0, atol=1e-12)
    for b in range(3):
        def points(x):
            o = forward(x[None, :10], x[None, 10:13], x[None, 13:82], x[None, 82:])
            return torch.cat([o.joints, o.landmarks], 1)[0]
        reference = torch.autograd.functional.jacobian(points, p[b])          # (24+L,3,85)
        exact = torch.cat([joints_jac[b], landmarks_jac[b]], 0)
        _assert_close(exact, reference, f"person {b}")


def _stage_objectives(fitter: Fitter, info, camera: Camera, targets: FrameTargets,
                      base: torch.Tensor, config: FitConfig):
    """(name, Objective) for every stage's energy with its free parameters."""
    body = info.body_free
    everything = torch.unique(torch.cat([info.body_free, info.head_free]))
    torso = torch.as_tensor(list(range(10, 13)) + list(range(82, 85)))
    depth = base[:, TRANSL.start + 2] * 1.1
    previous = base + 0.05
    yield "torso", Objective(fitter, info, camera, targets, base, torso,
                             lambda t: S.torso_energy(t, config, depth))
    for step in range(len(config.pose_prior_weights)):
        yield f"body step {step}", Objective(fitter, info, camera, targets, base, body,
                                             lambda t, s=step: S.body_energy(t, config, s))
    yield "head", Objective(fitter, info, camera, targets, base, info.head_free,
                            lambda t: S.head_energy(t, config))
    yield "final", Objective(fitter, info, camera, targets, base, everything,
                             lambda t: S.final_energy(t, config, head=True))
    lifted = (base - 0.08, S.warm_pull_weights(config))         # the pull to a frame's lift
    yield "warm", Objective(fitter, info, camera, targets, base, everything,
                            lambda t: S.warm_energy(t, config, previous, head=True, pull=lifted))
    yield "everything", Objective(fitter, info, camera, targets, base, torch.arange(NUM_PARAMS),
                                  lambda t: S.warm_energy(t, config, previous, head=True,
                                                          pull=lifted))


def _check_objectives(fitter, layout, camera, seed):
    generator = torch.Generator().manual_seed(seed)
    info = fitter.layout_info(layout)
    truth = _random_params(generator, 2)
    base = truth + 0.1 * torch.randn(truth.shape, generator=generator, dtype=torch.float64)
    kp = np.stack([detections(p.numpy(), layout, camera, noise_px=8.0, seed=seed + i)
                   for i, p in enumerate(truth)])
    kp[0, 3, 2] = 0.0                                   # a missing point
    kp[1, :, 2] = np.linspace(0.3, 1.0, kp.shape[1])     # varied confidences
    target, weight = fitter._clean(kp, camera)
    targets = FrameTargets(torch.as_tensor(target), torch.as_tensor(weight))
    checked = 0
    for name, objective in _stage_objectives(fitter, info, camera, targets, base, fitter.config):
        x = base[:, objective.free]
        r, jac = objective.jacobian(x, None)
        assert torch.isfinite(jac).all(), name
        for b in range(2):
            idx = torch.as_tensor([b])
            numeric = _central_difference(lambda xs: objective(xs.unsqueeze(1), idx)[:, 0], x[b])
            torch.testing.assert_close(r[b], objective(x[b:b + 1].unsqueeze(0), idx)[0, 0])
            _assert_close(jac[b], numeric, f"{layout} {name} person {b}")
            checked += 1
    return checked


@pytest.mark.parametrize("layout", ["body25", "coco17"])
def test_every_stage_jacobian_equals_finite_differences(layout):
    fitter = Fitter(model64()[0], FitConfig())
    camera = Camera(fx=950.0, fy=1010.0, cx=600.0, cy=380.0, width=1280, height=760)
    assert _check_objectives(fitter, layout, camera, seed=3) == 2 * 9


def test_jacobians_with_the_mixture_prior_correctives_and_penalty_ranges():
    """SMPLify's GMM as the pose prior, a model with pose correctives, and L-BFGS's settings
    (the range limits as a penalty term, which LM replaces by bounds)."""
    generator = torch.Generator().manual_seed(5)
    k = 3
    factor = torch.randn(k, 69, 69, generator=generator, dtype=torch.float64) * 0.1
    covars = factor @ factor.transpose(1, 2) + 0.05 * torch.eye(69, dtype=torch.float64)
    fitter = Fitter(_with_pose_correctives(model64()[0]), FitConfig(optimizer="lbfgs"))
    fitter.gmm = Pr.GMMPrior("random", 0.2 * torch.randn(k, 69, generator=generator, dtype=torch.float64),
                             torch.linalg.cholesky(torch.linalg.inv(covars)),
                             torch.tensor([0.0, 0.3, 1.1], dtype=torch.float64))
    camera = Camera.from_image(640, 480, 600.0)
    assert _check_objectives(fitter, "body25", camera, seed=8) == 2 * 9
    # and the range penalty, which only the gradient solvers use, with the built-in prior
    fitter.gmm = None
    info = fitter.layout_info("body25")
    p = _random_params(generator, 1) * 3.0               # far outside the ranges
    free = torch.arange(NUM_PARAMS)
    targets = FrameTargets(torch.zeros(1, 25, 2, dtype=torch.float64),
                           torch.zeros(1, 25, dtype=torch.float64))
    objective = Objective(fitter, info, camera, targets, p, free,
                          lambda t: t.E_range(300.0) + t.E_theta(4.78))
    r, jac = objective.jacobian(p, None)
    assert float(r.abs().max()) > 0
    numeric = _central_difference(lambda xs: objective(xs.unsqueeze(1), None)[:, 0], p[0])
    _assert_close(jac[0], numeric, "range penalty")


def test_kept_jacobian_columns_follow_a_changed_prior():
    """The fitter keeps each free set's Jacobian columns, with the mixture priors' Jacobians in
    them, between evaluations: a pose prior swapped, or a shape prior remade by a new config,
    must not be differentiated with the old one's."""
    generator = torch.Generator().manual_seed(11)
    fitter = Fitter(model64()[0], FitConfig())
    camera = Camera.from_image(640, 480, 600.0)
    info = fitter.layout_info("body25")
    p = _random_params(generator, 1)
    free = torch.unique(torch.cat([info.body_free, info.head_free]))
    targets = FrameTargets(torch.zeros(1, 25, 2, dtype=torch.float64),
                           torch.zeros(1, 25, dtype=torch.float64))

    def check(what: str) -> None:
        objective = Objective(fitter, info, camera, targets, p, free,
                              lambda t: t.E_theta(4.78) + t.E_beta(5.0))
        x = p[:, free]
        _, jac = objective.jacobian(x, None)
        numeric = _central_difference(lambda xs: objective(xs.unsqueeze(1), None)[:, 0], x[0])
        _assert_close(jac[0], numeric, what)

    check("the open priors")
    covars = 0.05 * torch.eye(69, dtype=torch.float64).expand(2, 69, 69)
    fitter.gmm = Pr.GMMPrior("random", 0.3 * torch.randn(2, 69, generator=generator,
                                                         dtype=torch.float64),
                             torch.linalg.cholesky(torch.linalg.inv(covars)),
                             torch.tensor([0.0, 0.4], dtype=torch.float64))
    check("a swapped pose prior")
    fitter.config = dataclasses.replace(fitter.config, shape_prior_strength=7.0,
                                        shape_prior_floor_sd=0.3)
    check("a remade shape prior")


def test_lm_reaches_the_least_squares_minimum_of_scipy():
    """A small fitting problem (one person's torso pose and the body of a noisy frame): the
    projected LM of solver.py and scipy.optimize.least_squares (trust-region reflective with
    our exact Jacobian) end at the same cost and parameters."""
    from scipy.optimize import least_squares

    fitter = Fitter(model64()[0], FitConfig(jacobian="exact"))
    info = fitter.layout_info("body25")
    truth = person_params(WALK_POSE, yaw_deg=35.0, distance=4.0)
    kp = detections(truth, noise_px=3.0, seed=4)[None]
    target, weight = fitter._clean(kp, CAMERA)
    targets = FrameTargets(torch.as_tensor(target), torch.as_tensor(weight))
    base = torch.as_tensor(truth)[None].clone()
    base[0, 13:82] *= 0.8                                # start off the truth
    base[0, 82:] += torch.tensor([0.05, -0.05, 0.3], dtype=torch.float64)
    free = info.body_free
    objective = Objective(fitter, info, CAMERA, targets, base, free,
                          lambda t: S.body_energy(t, fitter.config, 3))
    x0 = base[:, free]
    x, cost, used = levenberg_marquardt(objective, x0, 200, rel_tol=1e-12,
                                        linearise=objective.normal_equations)

    def fun(v):
        return objective(torch.as_tensor(v)[None, None], None)[0, 0].numpy()

    def jac(v):
        return objective.jacobian(torch.as_tensor(v)[None], None)[1][0].numpy()

    reference = least_squares(fun, x0[0].numpy(), jac=jac, method="trf", xtol=1e-14, ftol=1e-14,
                              gtol=1e-12, max_nfev=2000)
    assert reference.success
    scipy_cost = 2.0 * reference.cost                  # scipy reports half the squared norm
    assert float(cost[0]) == pytest.approx(scipy_cost, rel=1e-7)
    np.testing.assert_allclose(x[0].numpy(), reference.x, atol=2e-4)
    assert float(cost[0]) < 0.5 * float((objective(x0[None], None) ** 2).sum())  # it did move


def test_normal_equations_leave_out_only_zero_blocks():
    """What LM takes (Objective.normal_equations: the cost, J^T r and J^T J, computed without
    the interpenetration block when no sphere pair overlaps) equals the products of the full
    residual vector and Jacobian, for people whose spheres overlap and people whose do not; and
    the overlapping pairs' Jacobian equals finite differences."""
    from mfpm_ros.fitting.energy import ZeroJacobian

    fitter = Fitter(model64()[0], FitConfig())
    info = fitter.layout_info("body25")
    generator = torch.Generator().manual_seed(7)
    people = _random_params(generator, 40)
    people[:, 13:82] *= 4.0                           # wild poses: some of them self-intersect
    joints = fitter.forward(people[:, :10], people[:, 10:13], people[:, 13:82], people[:, 82:]).joints
    overlap = (Pr.interpenetration_residuals(joints, people[:, :10], fitter.spheres, 1.0) > 0).any(-1)
    chosen = torch.cat([overlap.nonzero()[:1, 0], (~overlap).nonzero()[:1, 0]])
    assert len(chosen) == 2, "the seed gives one person of each kind"
    base = people[chosen]
    kp = np.stack([detections(p.numpy(), "body25", CAMERA, noise_px=4.0, seed=i)
                   for i, p in enumerate(base)])
    target, weight = fitter._clean(kp, CAMERA)
    targets = FrameTargets(torch.as_tensor(target), torch.as_tensor(weight))
    config = fitter.config
    for people_idx, zero_block in ((torch.as_tensor([0]), False), (torch.as_tensor([1]), True),
                                   (None, False)):
        objective = Objective(fitter, info, CAMERA, targets, base, info.body_free,
                              lambda t: S.body_energy(t, config, 3))
        x = base[:, info.body_free] if people_idx is None else base[people_idx][:, info.body_free]
        r, jac = objective.jacobian(x, people_idx)
        cost, gradient, normal = objective.normal_equations(x, people_idx)
        torch.testing.assert_close(cost, (r * r).sum(-1), rtol=1e-13, atol=0.0)
        torch.testing.assert_close(gradient, (jac.transpose(1, 2) @ r.unsqueeze(-1)).squeeze(-1))
        torch.testing.assert_close(normal, jac.transpose(1, 2) @ jac)
        if people_idx is not None:
            terms = objective._linearised(x, people_idx)
            assert isinstance(terms.jacobians["interpenetration"], ZeroJacobian) == zero_block
            block = terms.blocks["interpenetration"][0, 0]
            assert bool((block > 0).any()) != zero_block
            if not zero_block:
                numeric = _central_difference(
                    lambda xs: objective(xs.unsqueeze(1), people_idx)[:, 0], x[0])
                _assert_close(jac[0], numeric, "overlapping spheres")
