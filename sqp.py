"""Multiple-shooting SQP for :func:`ilqr.solve` (``method="sqp"``)."""
from __future__ import annotations

import numpy as np

import kkt
from ocp import _ACCEPT, _ALPHAS, _MU_MAX, IterationRecord, _Regularization


_FEASIBLE = 1e-9  # largest defect |F(z_n, u_n) - z_{n+1}| of a converged multiple-shooting iterate


def _sqp(problem, Z, U, max_iterations):
    """Newton iterations on the multiple-shooting problem (states and controls both unknowns).

    Each step solves the QP of the Lagrangian's exact Hessian (cost Hessian plus
    the dynamics' curvature weighted by the multipliers) with the linearized
    defects ``c_n = F(z_n, u_n) - z_{n+1}`` as one banded system
    (:class:`kkt.BandedKKT`); a failed Cholesky factorization means the
    curvature is not positive on the constraints' null space and raises the
    regularization ``mu`` (by decades from 1e-4: each retry costs a
    factorization).  Globalization: backtracking (alpha = 1, 1/2, ... >= 0.01)
    on the augmented-Lagrangian merit ``J + lam'c + rho/2 |c|^2``, ``rho``
    raised so that the step is a descent direction; a change within rounding
    (1e-12 relative) counts as no increase, since near the solution the merit
    is flat while J and ``lam'c`` trade places.

    Converged when the defects are below ``1e-9`` and either the predicted
    change is below ``tolerance`` (relative) or a full unregularized Newton
    step changed J by less than ``sqrt(tolerance)`` (relative; Newton's
    quadratic convergence makes the next change smaller than ``tolerance``).
    """
    N, n, m = problem.N, problem.n, problem.m
    model = problem.model
    system = kkt.BandedKKT(N, n, m)
    width = 2 * n + m
    jac = np.zeros((N, n, width))
    jac[:, :, n + m:] = -np.eye(n)
    hess_cost = np.zeros((N, width, width))
    hess_cost[:, :n, :n] = 2 * problem.Q[:N]
    hess_cost[:, n:n + m, n:n + m] = 2 * problem.R
    hess_cost[-1, n + m:, n + m:] += 2 * problem.Q[N]

    def defects(Zt, Ut):
        with np.errstate(all="ignore"):
            return model.step_batch(Zt[:-1].T, Ut.T).T - Zt[1:]

    c = defects(Z, U)
    J = problem.total(Z, U)
    if not (np.isfinite(J) and np.isfinite(c).all()):
        raise ValueError("the initial guess (u_init, z_init) gives a non-finite cost or defect")
    lam = np.zeros((N, n))
    rho = 1.0
    reg = _Regularization(factor=10.0, floor=1e-4, compounding=False)
    costs, history = [J], []
    reason, converged = "maximum iterations reached", False
    problem.row(f"{'iter':>4} {'cost':>14} {'defect':>9} {'expected':>11} {'alpha':>8} {'reg':>8}")
    problem.row(f"{0:>4} {J:14.6f} {np.abs(c).max():9.2e}")
    iteration = 0
    moved = True  # the iterate changed: expand the problem anew (a rejected step only raises mu)
    while iteration < max_iterations:
        iteration += 1
        if moved:
            A, B = problem.linearize(Z, U)
            jac[:, :, :n], jac[:, :, n:n + m] = A, B
            qz, ru = problem.gradients(Z, U)
            grad = np.zeros((N, width))
            grad[:, :n], grad[:, n:n + m] = qz[:N], ru
            grad[-1, n + m:] += qz[N]
            Fzz, Fuz, Fuu = model.second_order(Z[:-1].T, U.T, lam)
            hess = hess_cost.copy()
            hess[:, :n, :n] += Fzz
            hess[:, n:n + m, :n] += Fuz
            hess[:, :n, n:n + m] += np.swapaxes(Fuz, 1, 2)
            hess[:, n:n + m, n:n + m] += Fuu
            system.set_problem(hess, jac)
            moved = False
        while True:
            try:
                system.factorize(reg.mu)
                break
            except np.linalg.LinAlgError:
                if not reg.increase():
                    break
        if reg.mu > _MU_MAX:
            reason = "regularization above 1e10"
            break
        # far from feasibility an inexact Newton step is as good: one refinement sweep
        w, lam_qp = system.step(grad, c, refinements=1 if np.abs(c).max() > 1e-3 else None)
        dZ, dU = system.split(w)
        local = system.local(w)
        g_dw = float(np.sum(grad * local))
        curvature = float(np.sum(local * (hess @ local[:, :, None])[:, :, 0]))
        expected = -(g_dw + 0.5 * curvature)
        infeasibility = np.abs(c).max()
        if infeasibility < _FEASIBLE and problem.small(abs(expected), J) and problem.small(abs(g_dw), J):
            reason, converged = "expected reduction below tolerance", True
            problem.row(f"{iteration:>4} {J:14.6f} {infeasibility:9.2e} {expected:11.3e} {'-':>8} {reg.mu:8.1e}")
            break
        dlam = lam_qp - lam
        c2 = float(np.sum(c * c))
        slope = g_dw - float(np.sum(lam * c)) + float(np.sum(c * dlam))
        target = -0.5 * max(curvature, 0.0)
        if c2 > 0 and slope - rho * c2 > target:
            rho = max(2 * rho, (slope - target) / c2)
        slope -= rho * c2
        merit = J + float(np.sum(lam * c)) + 0.5 * rho * c2
        noise = 1e-12 * max(1.0, abs(merit))  # near the solution the merit is flat to rounding
        accepted = False
        for alpha in _ALPHAS:
            Zn, Un, ln = Z + alpha * dZ, U + alpha * dU, lam + alpha * dlam
            cn = defects(Zn, Un)
            Jn = problem.total(Zn, Un)
            if not (np.isfinite(Jn) and np.isfinite(cn).all()):
                continue
            merit_new = Jn + float(np.sum(ln * cn)) + 0.5 * rho * float(np.sum(cn * cn))
            if merit_new <= merit + _ACCEPT * alpha * slope + noise:
                accepted = True
                break
        if not accepted:
            history.append(IterationRecord(iteration, J, 0.0, expected, 0.0, reg.mu))
            problem.row(f"{iteration:>4} {J:14.6f} {infeasibility:9.2e} {expected:11.3e} {'rejected':>8} {reg.mu:8.1e}")
            if not reg.increase():
                reason = "regularization above 1e10"
                break
            continue
        Z, U, lam, c, J_old, J = Zn, Un, ln, cn, J, Jn
        moved = True
        costs.append(J)
        history.append(IterationRecord(iteration, J, J_old - J, expected, alpha, reg.mu))
        problem.row(f"{iteration:>4} {J:14.6f} {np.abs(c).max():9.2e} {expected:11.3e} {alpha:8.4f} {reg.mu:8.1e}")
        newton = alpha == 1.0 and reg.mu == 0.0 and np.abs(c).max() < _FEASIBLE
        reg.decrease()
        # A full, unregularized step converges quadratically: after a relative change
        # delta the next one is of order delta^2, so delta below sqrt(tolerance) is enough.
        if newton and (abs(J_old - J) / max(J, 1.0)) ** 2 < problem.tolerance:
            reason, converged = "cost change below tolerance", True
            break
    return U, costs, history, iteration, converged, reason

