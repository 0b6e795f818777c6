"""Constrained multiple-shooting SQP: a primal-dual interior point on one banded KKT system.

Problem (``N`` steps, ``n`` states, ``m`` controls; :mod:`ocp`)::

    minimize    J(z, u) = sum_{n<N} dz_n'Q_n dz_n + du_n'R_n du_n + dz_N'Q_N dz_N
    subject to  c_n = F(z_n, u_n) - z_{n+1} = 0          (n < N, z_0 given)
                u_min_n <= u_n <= u_max_n                (n < N)
                z_min_n <= z_n <= z_max_n                (1 <= n <= N)

States and controls are all unknowns (multiple shooting), stacked stage by
stage into ``x`` as in :mod:`kkt`.  With multipliers ``lam (N, n)`` for the
defects and ``zl, zu >= 0`` for the finite lower and upper bounds, slacks
``s_l = x - l``, ``s_u = u - x``, the barrier problem of parameter ``mu > 0``
(Fiacco & McCormick; Waechter & Biegler 2006, IPOPT) is::

    minimize  phi_mu(x) = J(x) - mu sum log s_l - mu sum log s_u    subject to  c(x) = 0

and one primal-dual Newton step on its optimality conditions
``grad J + C'lam - zl + zu = 0``, ``c = 0``, ``s_l zl = mu``, ``s_u zu = mu`` is,
after eliminating the bound multipliers,::

    (H + Sigma + delta I) dx + C'lam+ = -(grad J - mu / s_l + mu / s_u),     C dx = -c,
    Sigma = zl / s_l + zu / s_u  (diagonal),
    zl+ = mu / s_l - Sigma_l dx,   zu+ = mu / s_u + Sigma_u dx,

with ``H`` the exact Hessian of the Lagrangian (the cost's plus the dynamics'
curvature weighted by ``lam``).  The bounds add only the diagonal ``Sigma``,
so every iteration is one factorization of the same banded KKT system as
without bounds, by the Riccati recursion (:class:`kkt.RiccatiKKT`); a failed
factorization means the curvature is not positive on the null space of ``C``
and raises the regularization ``delta`` (by decades from 1e-4, at most 1e10).
State bounds are relaxed by 1e-8 (IPOPT's ``bound_relax_factor``): the dynamics
fix the parts of ``z_1`` that ``u_0`` does not move, so a bound touching them
leaves no interior (``z0`` on the ground: ``y_1 = 0``).

Step size: the fraction-to-boundary rule keeps every iterate strictly inside
the bounds (``tau = max(0.99, 1 - mu)``), for ``x`` and for ``zl, zu``
separately; then a backtracking filter line search (alpha halved, at least
0.01 of the largest step) accepts a trial point when it lowers the constraint
violation ``theta = |c|_1`` or the objective measure ``phi`` enough against the
current point and every filter entry, or, when the point is nearly feasible
and the step is a descent direction (the switching condition), when ``phi``
satisfies Armijo's condition (IPOPT's rules and constants).  The objective
measure is the barrier *Lagrangian* ``phi_mu + lam'c`` rather than IPOPT's
``phi_mu``: measured on the spec problems, the multiplier term lets the steps
trade cost against defects along the multipliers' direction (the free flip
takes 14 iterations instead of 29).  A rejected first trial that raised the
violation gets up to four second-order corrections (the same factorization,
the trial's defects added to the linearization).  A blocked line search raises
``delta`` (a shorter, more gradient-like step); once ``delta`` reaches 1e2 with
the defects still open, a feasibility restoration takes Gauss-Newton steps on
the defects alone (inside the bounds) to a point the filter accepts.

Barrier parameter: monotone, ``mu <- max(mu_min, min(0.2 mu, mu^1.5))`` once the
barrier problem's optimality error is below ``10 mu``; from ``mu = 0.1``.
Without bounds there is no barrier: the method is Newton's method (SQP) on the
equality-constrained problem with the same filter line search.

Stopping rules (``reason``):

* ``"converged"``: scaled stationarity (IPOPT's scaling by the multipliers'
  size), defects below ``1e-9``, complementarity below ``tolerance_kkt``; or,
  without bounds, a full unregularized Newton step at a feasible point that
  changed J by less than ``sqrt(tolerance)`` (quadratic convergence);
* ``"infeasible: ..."``: the line search cannot lower the constraint violation
  any more although it is not zero (e.g. state bounds the dynamics cannot meet);
* ``"regularization above 1e10"`` (``"infeasible: regularization above 1e10 ..."``
  if the iterate is not feasible); ``"maximum iterations reached"``.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

import kkt
from ocp import _MU_MAX, IterationRecord, _Regularization

CURVATURE_MAX = 1e20  # a bound's curvature beyond this fixes the variable anyway
_FEASIBLE = 1e-9  # largest defect |F(z_n, u_n) - z_{n+1}| of a converged iterate
TOLERANCE_KKT = 1e-8  # scaled optimality error at which the interior point stops (IPOPT's default tol)
MU_INIT, KAPPA_MU, THETA_MU, KAPPA_EPS = 0.1, 0.2, 1.5, 10.0
BOUND_RELAX = 1e-8  # state bounds are relaxed by this (relative; IPOPT's bound_relax_factor)
BOUND_PUSH = 1e-2  # the start is moved at least this far inside the bounds (relative, IPOPT's bound_push)
ALPHA_MIN = 1e-2  # line search: the smallest step, relative to the fraction-to-boundary step
# filter constants (Waechter & Biegler 2006, section 3.1)
GAMMA_THETA, GAMMA_PHI, DELTA_SWITCH, S_THETA, S_PHI, ETA_PHI = 1e-5, 1e-8, 1.0, 1.1, 2.3, 1e-8
RESTORE_AT, MAX_RESTORATION = 1e2, 50  # restoration once the regularization reaches this; its steps at most
MAX_SOC, KAPPA_SOC = 4, 0.99  # second-order corrections per iteration, and the violation decrease they need


class Outcome(NamedTuple):
    """What :func:`interior_point` returns to :func:`ilqr.solve`.

    ``U (N, m)`` the controls of the last iterate (inside the control bounds),
    ``costs``, ``history``, ``iterations``, ``converged``, ``reason`` as in the
    result; ``sigma_z (N+1, n)``, ``sigma_u (N, m)`` the bounds' diagonal
    curvature ``zl / s_l + zu / s_u`` and ``grad_z``, ``grad_u`` the barrier
    gradients ``-mu / s_l + mu / s_u`` at the last iterate (zero without
    bounds), for the gains of the final Riccati pass.
    """

    U: np.ndarray
    costs: list
    history: list
    iterations: int
    converged: bool
    reason: str
    sigma_z: np.ndarray
    sigma_u: np.ndarray
    grad_z: np.ndarray
    grad_u: np.ndarray


def interior_point(problem, Z, U, max_iterations, offset=0):
    """Primal-dual interior point from the states ``Z (N+1, n)`` and controls ``U (N, m)``.

    ``problem`` is an :class:`ocp._Problem`, with control bounds ``lo, hi (N, m)``
    and state bounds ``z_lo, z_hi (N+1, n)`` (None where unbounded).  The start is
    moved inside the bounds first.  ``offset``: the iterations numbered before this call (a
    restart continues the history's numbering).  Returns an :class:`Outcome`.
    """
    N, n, m = problem.N, problem.n, problem.m
    model = problem.model
    stride = n + m
    inf = np.inf
    z_lo = np.full((N + 1, n), -inf) if problem.z_lo is None else problem.z_lo.copy()
    z_hi = np.full((N + 1, n), inf) if problem.z_hi is None else problem.z_hi.copy()
    z_lo[0], z_hi[0] = -inf, inf  # z_0 is given
    # IPOPT's bound_relax_factor, for the states: the dynamics fix the parts of z_1 that u_0 does
    # not move (with z0 on the ground, y_1 = 0 exactly), so a state bound can leave no interior
    # at all; relaxed by 1e-8 (relative, at least absolute) it does, and the barrier's curvature
    # stays finite.  The controls are free unknowns: their bounds stay exact.
    for bound, sign in ((z_lo, -1.0), (z_hi, 1.0)):
        finite = np.isfinite(bound)
        bound[finite] += sign * BOUND_RELAX * np.maximum(1.0, np.abs(bound[finite]))
    system = kkt.RiccatiKKT(N, n, m)
    size = system.size
    stacked, split = system.stack, system.split
    lower = stacked(z_lo, -inf if problem.lo is None else problem.lo)
    upper = stacked(z_hi, inf if problem.hi is None else problem.hi)
    il, iu = np.nonzero(np.isfinite(lower))[0], np.nonzero(np.isfinite(upper))[0]
    lo_b, hi_b = lower[il], upper[iu]
    bounded = il.size + iu.size > 0

    x = stacked(Z, U)
    x[:n] = problem.z0
    if bounded:  # IPOPT's bound push: at least BOUND_PUSH inside, relative to the bound and the gap
        gap = upper - lower
        with np.errstate(invalid="ignore"):
            push_l = np.minimum(BOUND_PUSH * np.maximum(1.0, np.abs(lower)), BOUND_PUSH * gap)
            push_u = np.minimum(BOUND_PUSH * np.maximum(1.0, np.abs(upper)), BOUND_PUSH * gap)
        x[il] = np.maximum(x[il], lower[il] + push_l[il])
        x[iu] = np.minimum(x[iu], upper[iu] - push_u[iu])
    zl, zu = np.ones(il.size), np.ones(iu.size)
    mu = MU_INIT if bounded else 0.0
    mu_min = TOLERANCE_KKT / 10

    # the cost's Hessian blocks of [z_n, u_n] (the terminal one in the last), and [A_n, B_n]
    hess_cost = np.zeros((N + 1, stride, stride))
    hess_cost[:, :n, :n] = 2 * problem.Q
    hess_cost[:N, n:, n:] = 2 * problem.R
    hess = hess_cost.copy()
    jac = np.zeros((N, n, stride))

    def gradient(Zt, Ut):
        return stacked(*problem.gradients(Zt, Ut))

    def evaluate(x):
        """J, the defects c (N, n) and theta = |c|_1 at x (non-finite, or a bound reached in
        rounding after many fraction-to-boundary steps: None, a trial to reject)."""
        if not ((x[il] > lo_b).all() and (x[iu] < hi_b).all()):
            return None
        Zt, Ut = split(x)
        with np.errstate(all="ignore"):
            c = model.step_batch(Zt[:-1].T, Ut.T).T - Zt[1:]
            J = problem.total(Zt, Ut)
        if not (np.isfinite(J) and np.isfinite(c).all()):
            return None
        return J, c, float(np.abs(c).sum())

    def bound_curvature(zl, s_l, zu, s_u):
        """The diagonal ``zl / s_l + zu / s_u`` (Sigma), capped at ``CURVATURE_MAX``: a slack
        shrunk to ~1e-300 by many fraction-to-boundary steps overflows the ratio."""
        sigma = np.zeros(size)
        with np.errstate(over="ignore", divide="ignore"):
            sigma[il] += np.minimum(zl / s_l, CURVATURE_MAX)
            sigma[iu] += np.minimum(zu / s_u, CURVATURE_MAX)
        return sigma

    def barrier(x, J):
        return J - mu * (np.log(x[il] - lo_b).sum() + np.log(hi_b - x[iu]).sum())

    def restore(x, c, theta, zl, zu):
        """Gauss-Newton steps on the defects from x, inside the bounds: ``(x, (J, c, theta))`` of a
        point with at most 0.9 of the violation that the filter accepts, or None."""
        zero = np.zeros((N + 1, stride, stride))
        start = theta
        for _ in range(MAX_RESTORATION):
            Zt, Ut = split(x)
            A, B = problem.linearize(Zt, Ut)
            jac[:, :, :n], jac[:, :, n:] = A, B
            s_l, s_u = x[il] - lo_b, hi_b - x[iu]
            # proximity to x, and the bounds' curvature keeps the step inside
            weight = 1.0 + bound_curvature(zl, s_l, zu, s_u)
            system.set_problem(zero, jac, weight)
            system.factorize(0.0)
            dx, _ = system.step(np.zeros(size), c)
            alpha = min(_largest_step(s_l, dx[il], 0.99), _largest_step(s_u, -dx[iu], 0.99))
            while alpha > 1e-4:
                point = evaluate(x + alpha * dx)
                if point is not None and point[2] <= (1 - 1e-4 * alpha) * theta:
                    break
                alpha *= 0.5
            else:
                return None
            x, (J, c, theta) = x + alpha * dx, point
            phi = barrier(x, J) + float(np.sum(lam * c))
            if theta <= 0.9 * start and _acceptable(theta, phi, filter_entries, 0.0):
                return x, (J, c, theta)
        return None

    evaluated = evaluate(x)
    if evaluated is None:
        raise ValueError("the initial guess (u_init, z_init) gives a non-finite cost or defect")
    J, c, theta = evaluated
    lam = np.zeros((N, n))
    reg = _Regularization(factor=10.0, floor=1e-4, compounding=False)
    theta_max, theta_min = 1e4 * max(1.0, theta), 1e-4 * max(1.0, theta)
    filter_entries = []  # (theta, phi) pairs a trial point must improve on
    costs, history = [J], []
    reason, converged = "maximum iterations reached", False
    problem.row(f"{'iter':>4} {'cost':>14} {'inf_pr':>9} {'inf_du':>9} {'lg(mu)':>6} {'alpha':>8} "
                f"{'alpha_du':>8} {'reg':>8}")
    iteration = offset
    moved = True
    sigma = np.zeros(size)
    while True:
        Zt, Ut = split(x)
        if moved:
            A, B = problem.linearize(Zt, Ut)
            jac[:, :, :n], jac[:, :, n:] = A, B
            grad = gradient(Zt, Ut)
        s_l, s_u = x[il] - lo_b, hi_b - x[iu]
        # optimality error of the barrier problem (IPOPT's E_mu, scaled by the multipliers' size)
        dual = grad + system.transposed_product(jac, lam)
        dual[il] -= zl
        dual[iu] += zu
        dual[:n] = 0.0
        count = lam.size + zl.size + zu.size
        s_d = max(100.0, (np.abs(lam).sum() + zl.sum() + zu.sum()) / count) / 100.0
        s_c = max(100.0, (zl.sum() + zu.sum()) / max(zl.size + zu.size, 1)) / 100.0
        stationarity = np.abs(dual).max() / s_d
        infeasibility = np.abs(c).max()

        def complementarity(target):
            if not bounded:
                return 0.0
            return max(np.abs(s_l * zl - target).max(initial=0.0), np.abs(s_u * zu - target).max(initial=0.0)) / s_c

        if bounded:
            while mu > mu_min and max(stationarity, infeasibility, complementarity(mu)) <= KAPPA_EPS * mu:
                mu = max(mu_min, min(KAPPA_MU * mu, mu**THETA_MU))
                filter_entries = []  # a new barrier problem
        if (max(stationarity, complementarity(0.0)) <= TOLERANCE_KKT and infeasibility <= _FEASIBLE
                and (not bounded or mu <= mu_min)):
            reason, converged = "converged", True
            break
        if iteration >= offset + max_iterations:
            break
        iteration += 1

        if moved:
            Fzz, Fuz, Fuu = model.second_order(Zt[:-1].T, Ut.T, lam)
            hess[:N] = hess_cost[:N]
            hess[:N, :n, :n] += Fzz
            hess[:N, n:, :n] += Fuz
            hess[:N, :n, n:] += np.swapaxes(Fuz, 1, 2)
            hess[:N, n:, n:] += Fuu
        if bounded or moved:
            sigma = bound_curvature(zl, s_l, zu, s_u)
            system.set_problem(hess, jac, sigma if bounded else None)
        moved = False
        while True:
            try:
                system.factorize(reg.mu)
                break
            except np.linalg.LinAlgError:
                if not reg.increase():
                    break
        if reg.mu > _MU_MAX:
            reason = _regularization_failure(infeasibility)
            break
        g_bar = grad.copy()
        g_bar[il] -= mu / s_l
        g_bar[iu] += mu / s_u
        dx, lam_new = system.step(g_bar, c)
        dlam = lam_new - lam
        dzl = mu / s_l - zl - zl / s_l * dx[il]
        dzu = mu / s_u - zu + zu / s_u * dx[iu]
        tau = max(0.99, 1.0 - mu)
        alpha_max = min(_largest_step(s_l, dx[il], tau), _largest_step(s_u, -dx[iu], tau))
        alpha_du = min(_largest_step(zl, dzl, tau), _largest_step(zu, dzu, tau))

        phi = barrier(x, J)
        # directional derivative of phi (elementwise: a BLAS dot of this length may start threads,
        # which on a busy machine wait for a core longer than the whole iteration takes)
        slope = float(np.sum(g_bar * dx))
        # the filter's objective measure: the barrier Lagrangian phi + lam'c (see the module docstring)
        phi += float(np.sum(lam * c))
        slope += float(np.sum((dlam - lam) * c))
        noise = 1e-12 * max(1.0, abs(phi))  # near the solution phi is flat to rounding

        def judge(trial, alpha):
            """``(accepted, f_type, (J, c, theta, phi))`` of a trial point reached with step ``alpha``."""
            evaluated = evaluate(trial)
            if evaluated is None:
                return False, False, None
            phi_t = barrier(trial, evaluated[0])
            phi_t += float(np.sum((lam + alpha * dlam) * evaluated[1]))
            theta_t = evaluated[2]
            if not (np.isfinite(phi_t) and theta_t <= theta_max and _acceptable(theta_t, phi_t, filter_entries, noise)):
                return False, False, evaluated + (phi_t,)
            switching = _switching(alpha, slope, theta)
            armijo = phi_t <= phi + ETA_PHI * alpha * slope + noise
            if theta <= theta_min and switching:
                return armijo, True, evaluated + (phi_t,)
            accepted = theta_t <= (1 - GAMMA_THETA) * theta or phi_t <= phi - GAMMA_PHI * theta + noise
            return accepted, switching and armijo, evaluated + (phi_t,)

        alpha = alpha_max
        accepted, f_type, point = judge(x + alpha * dx, alpha)
        if not accepted and point is not None and point[2] >= theta:
            # second-order correction (IPOPT): the same matrix, the defect of the trial point
            # added to the linearization, so that the step bends with the dynamics
            c_soc, theta_soc = alpha * c + point[1], theta
            for _ in range(MAX_SOC):
                dx_soc, lam_soc = system.step(g_bar, c_soc)
                a_soc = min(_largest_step(s_l, dx_soc[il], tau), _largest_step(s_u, -dx_soc[iu], tau))
                ok, f_soc, p_soc = judge(x + a_soc * dx_soc, alpha)
                if ok:
                    accepted, f_type, point, alpha, dx, dlam = True, f_soc, p_soc, a_soc, dx_soc, lam_soc - lam
                    dzl = mu / s_l - zl - zl / s_l * dx[il]
                    dzu = mu / s_u - zu + zu / s_u * dx[iu]
                    alpha_du = min(_largest_step(zl, dzl, tau), _largest_step(zu, dzu, tau))
                    break
                if p_soc is None or p_soc[2] > KAPPA_SOC * theta_soc:
                    break
                c_soc, theta_soc = a_soc * c_soc + p_soc[1], p_soc[2]
        while not accepted and alpha >= 2 * ALPHA_MIN * alpha_max:
            alpha *= 0.5
            accepted, f_type, point = judge(x + alpha * dx, alpha)
        if not accepted:
            history.append(IterationRecord(iteration, J, 0.0, -slope, 0.0, reg.mu, infeasibility,
                                           stationarity, mu))
            problem.row(f"{iteration:>4} {J:14.6f} {infeasibility:9.2e} {stationarity:9.2e} {_lg(mu):>6} "
                        f"{'rejected':>8} {'-':>8} {reg.mu:8.1e}")
            if reg.mu >= RESTORE_AT and infeasibility > _FEASIBLE:
                # feasibility restoration (IPOPT's remedy for a blocked filter): the current
                # point enters the filter and Gauss-Newton steps on the defects alone move
                # to a point the filter accepts
                filter_entries.append(((1 - GAMMA_THETA) * theta, phi - GAMMA_PHI * theta))
                restored = restore(x, c, theta, zl, zu)
                if restored is None:
                    reason = ("infeasible: the constraint violation cannot be reduced further (the bounds may be "
                              "inconsistent with the dynamics)")
                    break
                x, (J, c, theta) = restored
                problem.row(f"{'':>4} {J:14.6f} {np.abs(c).max():9.2e} {'restored':>9}")
                reg.mu, moved = 0.0, True
                continue
            if not reg.increase():
                reason = _regularization_failure(infeasibility)
                break
            continue
        if not f_type:
            filter_entries.append(((1 - GAMMA_THETA) * theta, phi - GAMMA_PHI * theta))
        newton = alpha == 1.0 and reg.mu == 0.0 and not bounded
        x, lam = x + alpha * dx, lam + alpha * dlam
        zl, zu = zl + alpha_du * dzl, zu + alpha_du * dzu
        J_old, (J, c, theta, phi_t) = J, point
        moved = True
        costs.append(J)
        history.append(IterationRecord(iteration, J, (phi - phi_t), -alpha * slope, alpha,
                                       reg.mu, np.abs(c).max(), stationarity, mu))
        problem.row(f"{iteration:>4} {J:14.6f} {np.abs(c).max():9.2e} {stationarity:9.2e} {_lg(mu):>6} "
                    f"{alpha:8.4f} {alpha_du:8.4f} {reg.mu:8.1e}")
        reg.decrease()
        # A full, unregularized Newton step converges quadratically: after a relative change
        # delta the next one is of order delta^2, so delta below sqrt(tolerance) is enough.
        if newton and np.abs(c).max() < _FEASIBLE and (abs(J_old - J) / max(J, 1.0)) ** 2 < problem.tolerance:
            reason, converged = "converged", True
            break

    _, U = split(x)
    sigma, g = np.zeros(size), np.zeros(size)
    if bounded:  # the bounds' curvature and barrier gradient at the last iterate, for the gains
        s_l, s_u = x[il] - lo_b, hi_b - x[iu]
        sigma = bound_curvature(zl, s_l, zu, s_u)
        g[il] -= mu / s_l
        g[iu] += mu / s_u
    sig_z, sig_u = split(sigma)
    g_z, g_u = split(g)
    return Outcome(U.copy(), costs, history, iteration - offset, converged, reason, sig_z.copy(), sig_u.copy(),
                   g_z.copy(), g_u.copy())


def _regularization_failure(infeasibility):
    """The reason of a stop at the regularization ceiling: "infeasible: ..." if the iterate still is."""
    if infeasibility > _FEASIBLE:
        return (f"infeasible: regularization above 1e10 with the constraint violation at {infeasibility:.1e} "
                "(the bounds may be inconsistent with the dynamics)")
    return "regularization above 1e10"


def _switching(alpha, slope, theta):
    """IPOPT's switching condition ``alpha (-slope)^s_phi > delta theta^s_theta``, in logarithms
    (a steep slope far from feasibility overflows the powers)."""
    if slope >= 0:
        return False
    if theta <= 0:
        return True
    return math.log(alpha) + S_PHI * math.log(-slope) > math.log(DELTA_SWITCH) + S_THETA * math.log(theta)


def _largest_step(s, ds, tau):
    """Largest ``alpha <= 1`` with ``s + alpha ds >= (1 - tau) s`` (fraction to the boundary)."""
    shrinking = ds < 0
    if not shrinking.any():
        return 1.0
    return float(min(1.0, (-tau * s[shrinking] / ds[shrinking]).min()))


def _acceptable(theta, phi, entries, noise):
    """The trial ``(theta, phi)`` improves on every filter entry in violation or in the barrier objective."""
    return all(theta < t or phi < p + noise for t, p in entries)


def _lg(mu):
    return f"{np.log10(mu):6.1f}" if mu > 0 else "-"
