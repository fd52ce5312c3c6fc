"""Batched least-squares solvers: Levenberg-Marquardt (default), L-BFGS and Adam.

Why Levenberg-Marquardt: every MFPM term is a sum of squared residuals (SMPLify's chumpy
objectives were residual vectors too, and the paper minimised them with Chumpy's dogleg, a
trust-region Gauss-Newton method of the same family). Gauss-Newton steps converge in a handful
of iterations where gradient methods need tens, and on a CPU the cost of an iteration is set by
per-operation overhead, not arithmetic (a 24-joint forward + backward is ~4 ms on 2 cores,
mostly op dispatch; batching is nearly free). The Jacobian is the caller's exact one
(``linearise=``, as the normal equations: the kinematic chain's closed-form derivatives and
each term's own, the default, FitConfig.jacobian) or forward finite differences of *one* batched evaluation of all
``n + 1`` perturbed parameter vectors of every person (float64, so the truncation error ~1e-6
of the step is far below what the fit needs), kept for measurement and as the reference.
Measured on this model (2 cores): one LM iteration ~1.5 ms for one person against ~3 ms for one
L-BFGS evaluation (forward + backward + line search), and LM needs about a third as many.

Every person has its own damping, acceptance and convergence test: a person that converged
stops moving while the others continue, so a result does not depend on who else is in the
batch. ``fun(X, idx)`` maps parameter samples X (S, Ba, n) of the people ``idx`` (Ba,) (None =
all) to residuals (S, Ba, M).
"""
from __future__ import annotations

from typing import Callable

import torch
from torch import Tensor

ResidualFn = Callable[[Tensor, "Tensor | None"], Tensor]
NormalFn = Callable[[Tensor, "Tensor | None"], "tuple[Tensor, Tensor, Tensor]"]

FD_STEP = 1e-6            # relative forward-difference step (float64)
MAX_DAMPING = 1e10        # a person whose damping passes this is stuck: stop it
MIN_DAMPING = 1e-6
REJECT_FACTOR = 4.0


def finite_difference_jacobian(fun: ResidualFn, x: Tensor, idx: Tensor | None
                               ) -> tuple[Tensor, Tensor]:
    """x (Ba,n) -> r (Ba,M), J (Ba,M,n) by forward differences in one batched call."""
    n = x.shape[1]
    step = FD_STEP * x.abs().clamp(min=1.0)                                  # (Ba,n)
    samples = x.unsqueeze(0).repeat(n + 1, 1, 1)                             # (n+1,Ba,n)
    diagonal = torch.arange(n, device=x.device)
    samples[1 + diagonal, :, diagonal] += step.T
    out = fun(samples, idx)                                                  # (n+1,Ba,M)
    r = out[0]
    jac = (out[1:] - r) / step.T.unsqueeze(-1)                               # (n,Ba,M)
    return r, jac.permute(1, 2, 0)


def normal_products(r: Tensor, jac: Tensor) -> tuple[Tensor, Tensor]:
    """r (..., M), J (..., M, n) -> J^T r (..., n), J^T J (..., n, n)."""
    transposed = jac.transpose(-1, -2)
    return (transposed @ r.unsqueeze(-1)).squeeze(-1), transposed @ jac


def normal_equations(r: Tensor, jac: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """r (Ba,M), J (Ba,M,n) -> cost (Ba,), J^T r (Ba,n), J^T J (Ba,n,n)."""
    return ((r * r).sum(-1), *normal_products(r, jac))


def levenberg_marquardt(fun: ResidualFn, x0: Tensor, iterations: int, *,
                        damping: float | Tensor = 1e-3, rel_tol: float = 1e-5,
                        max_step: Tensor | None = None, lower: Tensor | None = None,
                        upper: Tensor | None = None, return_damping: bool = False,
                        linearise: NormalFn | None = None):
    """Minimise ``|fun(x)|^2`` per person. x0 (B,n) float64.

    ``linearise(x (Ba,n), idx) -> (cost (Ba,), J^T r (Ba,n), J^T J (Ba,n,n))``: the cost and
    the normal equations of the residuals r and their exact Jacobian J (all the solver needs of
    J, and cheaper to carry: n x n instead of M x n, and a caller can leave out the rows whose
    derivative is zero); None takes forward differences of ``fun``
    (:func:`finite_difference_jacobian`).

    ``damping``: Marquardt's lambda (scalar or (B,) per person, e.g. carried over from the
    previous annealing step). ``max_step`` (n,): largest change of each parameter per step; a
    longer Gauss-Newton step is shortened as a whole (a crude trust region: the range limits and
    the interpenetration term are flat inside and steep outside, so an unbounded step through
    them is mostly rejected and wastes an iteration). ``lower``/``upper`` (n,): box bounds;
    every iterate is projected into the box (projected Levenberg-Marquardt), which is how the
    anatomical range limits act: a Gauss-Newton model cannot see a penalty that is zero inside
    the range, so a penalty alone lets steps fly through the limit and be rejected.
    Returns (x (B,n), cost (B,), iterations used (B,) long[, damping (B,)]). Non-finite trial
    points are rejected like uphill ones, so a NaN never enters the state.
    """
    if linearise is None:
        linearise = lambda x_, idx_: normal_equations(*finite_difference_jacobian(fun, x_, idx_))  # noqa: E731
    x = x0.clone()
    batch, n = x.shape
    lo = None if lower is None else lower.to(x.dtype).view(1, -1)
    hi = None if upper is None else upper.to(x.dtype).view(1, -1)
    if lo is not None:
        x = torch.maximum(torch.minimum(x, hi), lo)
    used = torch.zeros(batch, dtype=torch.long)
    mu = torch.as_tensor(damping, dtype=x.dtype).expand(batch).clone() if torch.is_tensor(damping) \
        else torch.full((batch,), float(damping), dtype=x.dtype)
    if n == 0 or iterations <= 0:
        r = fun(x.unsqueeze(0), None)[0]
        out = (x, (r * r).sum(-1), used)
        return (*out, mu) if return_damping else out
    cost, grad, jtj = linearise(x, None)
    # a sum is non-finite when any entry is (inf - inf is NaN too): one reduction, not a mask
    bad = ~torch.isfinite(cost) | ~torch.isfinite(jtj.sum((1, 2)))
    cost = torch.where(bad, torch.full_like(cost, float("inf")), cost)
    nu = torch.full((batch,), REJECT_FACTOR, dtype=x.dtype)
    active = ~bad                      # a person whose start is not finite is not moved
    limit = None if max_step is None else max_step.to(x.dtype).view(1, -1)
    for iteration in range(iterations):
        idx = active.nonzero().squeeze(1)
        if idx.numel() == 0:
            break
        everyone = idx.numel() == batch
        sel = None if everyone else idx
        ha, ga, xa, mua, old = (jtj, grad, x, mu, cost) if everyone else \
            (jtj[idx], grad[idx], x[idx], mu[idx], cost[idx])
        diag = ha.diagonal(dim1=1, dim2=2)
        # Marquardt's scaling: damping relative to each parameter's own curvature, plus a
        # floor so a parameter the residuals do not see (zero column) stays put.
        floor = diag.amax(-1, keepdim=True).clamp(min=1e-12).mul_(1e-9).add_(1e-12)
        damped = ha.clone()
        damped.diagonal(dim1=1, dim2=2).addcmul_(mua.view(-1, 1), diag + floor)
        chol, info = torch.linalg.cholesky_ex(damped)
        delta = torch.cholesky_solve(ga.unsqueeze(-1), chol).squeeze(-1).neg_()
        delta = torch.where((info == 0).unsqueeze(-1) & torch.isfinite(delta), delta, 0.0)
        if limit is not None:
            shrink = (limit / delta.abs().clamp(min=1e-30)).amin(-1, keepdim=True).clamp(max=1.0)
            delta = delta * shrink
        x_try = xa + delta
        if lo is not None:
            x_try = torch.maximum(torch.minimum(x_try, hi), lo)
            delta = x_try - xa
        last = iteration == iterations - 1
        if last:
            # the last trial needs no Jacobian: nothing will step from it
            r_try = fun(x_try.unsqueeze(0), sel)[0]
            cost_try = (r_try * r_try).sum(-1)
        else:
            cost_try, grad_try, jtj_try = linearise(x_try, sel)
        ok = cost_try < old                                                   # NaN < x is False
        if not last:
            ok &= torch.isfinite(jtj_try.sum((1, 2)))
        # gain ratio (actual / predicted decrease) drives Nielsen's damping update; the model's
        # decrease -(2 delta.J^T r + |J delta|^2), with |J delta|^2 = delta^T (J^T J) delta
        step = delta.unsqueeze(-1)
        predicted = -(2.0 * (delta * ga).sum(-1) + (step.transpose(1, 2) @ ha @ step).view(-1))
        rho = (old - cost_try) / predicted.clamp(min=1e-30)
        relax = (2.0 * rho.clamp(max=1.0) - 1.0).pow_(3).neg_().add_(1.0).clamp_(min=1.0 / 3.0)
        nua = nu if everyone else nu[idx]
        mu_new = torch.where(ok, (mua * relax).clamp(min=MIN_DAMPING), mua * nua)
        nu_new = torch.where(ok, REJECT_FACTOR, nua * 2.0)
        x_new = torch.where(ok.view(-1, 1), x_try, xa)
        grad_new = ga if last else torch.where(ok.view(-1, 1), grad_try, ga)
        jtj_new = ha if last else torch.where(ok.view(-1, 1, 1), jtj_try, ha)
        cost_new = torch.where(ok, cost_try, old)
        done = (ok & ((old - cost_try) < rel_tol * old.clamp(min=1e-30))) | (mu_new > MAX_DAMPING) \
            | (cost_new <= 1e-20)
        if everyone:
            x, grad, jtj, cost, mu, nu = x_new, grad_new, jtj_new, cost_new, mu_new, nu_new
            used += 1
            active = ~done
        else:
            x[idx], grad[idx], jtj[idx], cost[idx], mu[idx], nu[idx] = \
                x_new, grad_new, jtj_new, cost_new, mu_new, nu_new
            used[idx] += 1
            active[idx[done]] = False
    return (x, cost, used, mu) if return_damping else (x, cost, used)


def gradient_solve(fun: ResidualFn, x0: Tensor, iterations: int, *, method: str = "lbfgs",
                   lr: float = 0.02) -> tuple[Tensor, Tensor, Tensor]:
    """L-BFGS (strong Wolfe line search) or Adam on the summed energy of all people, as
    SMPLify's PyTorch ports do; kept for measurement against LM (``FitConfig.optimizer``).
    Returns like :func:`levenberg_marquardt` (iterations = function evaluations)."""
    x = x0.clone().requires_grad_(True)
    evaluations = [0]

    def energy() -> Tensor:
        # the fitter runs under no_grad (LM needs no autograd); these solvers do
        with torch.enable_grad():
            r = fun(x.unsqueeze(0), None)[0]
            evaluations[0] += 1
            return (r * r).sum()

    if method == "lbfgs":
        opt = torch.optim.LBFGS([x], lr=1.0, max_iter=iterations, line_search_fn="strong_wolfe",
                                tolerance_change=1e-9, tolerance_grad=1e-9, history_size=20)

        def closure():
            opt.zero_grad()
            e = energy()
            e.backward()
            return e

        opt.step(closure)
    else:
        opt = torch.optim.Adam([x], lr=lr)
        for _ in range(iterations):
            opt.zero_grad()
            energy().backward()
            opt.step()
    x = x.detach()
    with torch.no_grad():
        r = fun(x.unsqueeze(0), None)[0]
        cost = (r * r).sum(-1)
    bad = ~torch.isfinite(cost)
    if bad.any():
        x[bad] = x0[bad]
        cost = torch.where(bad, torch.full_like(cost, float("inf")), cost)
    return x, cost, torch.full((x.shape[0],), evaluations[0], dtype=torch.long)
