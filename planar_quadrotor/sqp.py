"""Constrained multiple-shooting SQP: a primal-dual interior point on one banded KKT system.

Problem (``N`` steps, ``n`` states, ``m`` controls; :class:`ocp.Problem`)::

    minimize    J(z, u) = sum_{n<N} dz_n'Q_n dz_n + du_n'R_n du_n + dz_N'Q_N dz_N
    subject to  c_n = F(z_n, u_n) - z_{n+1} = 0          (n < N, z_0 given)
                u_min_n <= u_n <= u_max_n                (n < N)
                z_min_n <= z_n <= z_max_n                (1 <= n <= N)

States and controls are all unknowns (multiple shooting), stacked stage by
stage into ``x = [z_0, u_0, z_1, ..., u_{N-1}, z_N]``.  With multipliers
``lam (N, n)`` for the defects and ``zl, zu >= 0`` for the finite lower and
upper bounds, slacks ``s_l = x - l``, ``s_u = u - x``, the barrier problem of
parameter ``mu > 0`` (Fiacco & McCormick; Waechter & Biegler 2006, IPOPT) is::

    minimize  phi_mu(x) = J(x) - mu sum log s_l - mu sum log s_u    subject to  c(x) = 0

and one primal-dual Newton step on its optimality conditions
``grad J + C'lam - zl + zu = 0``, ``c = 0``, ``s_l zl = mu``, ``s_u zu = mu`` is,
after eliminating the bound multipliers,::

    (H + Sigma + delta I) dx + C'lam+ = -(grad J - mu / s_l + mu / s_u),     C dx = -c,
    Sigma = zl / s_l + zu / s_u  (diagonal),
    zl+ = mu / s_l - Sigma_l dx,   zu+ = mu / s_u + Sigma_u dx,

with ``H`` the exact Hessian of the Lagrangian (:meth:`ocp.Problem.stage_qp`
with the multipliers).  The bounds add only the diagonal ``Sigma``, so every
iteration is one factorization of the same banded KKT system as without
bounds, by the Riccati recursion (:class:`kkt.RiccatiKKT`); a failed
factorization means the curvature is not positive on the null space of ``C``
and raises the regularization ``delta`` (by decades from 1e-4, at most 1e10).
The loops over the bounds (``Sigma``, the barrier gradient, the multipliers' steps,
the fraction to the boundary) are compiled too (:mod:`trajectory_kernels`, bit for bit
the NumPy forms they replaced, which ``tests/test_trajectory_kernels.py`` keeps).
State bounds are moved by 1e-8 (``BOUND_RELAX``, as IPOPT's ``bound_relax_factor``):
outward where the controls cannot move the state (the dynamics fix the parts of
``z_1`` that ``u_0`` does not act on, so a bound touching them would leave no
interior: ``z0`` on the ground, ``y_1 = 0``), inward everywhere else, so that
the returned rollout honours the bounds as given (IPOPT relaxes all of them
outward, and its solution may lie 1e-8 outside).

Step size: the fraction-to-boundary rule keeps every iterate strictly inside
the bounds (``tau = max(0.99, 1 - mu)``), for ``x`` and for ``zl, zu``
separately; then a backtracking filter line search (alpha halved, at least
0.01 of the largest step) accepts a trial point when it lowers the constraint
violation ``theta = |c|_1`` or the objective measure ``phi`` enough against the
current point and every filter entry, or, when the point is nearly feasible
and the step is a descent direction (the switching condition), when ``phi``
satisfies Armijo's condition (IPOPT's rules and constants).  The objective
measure is the barrier *Lagrangian* ``phi_mu + lam'c`` rather than IPOPT's
``phi_mu``: the multiplier term lets the steps trade cost against defects
along the multipliers' direction.
A rejected first trial that raised the violation gets up to four second-order
corrections (the same factorization, the trial's defects added to the
linearization).  A blocked line search raises ``delta`` (a shorter, more
gradient-like step); once ``delta`` reaches 1e2 with the defects still open, a
feasibility restoration takes Gauss-Newton steps on the defects alone (inside
the bounds) to a point the filter accepts.

Barrier parameter: monotone, ``mu <- max(mu_min, min(0.2 mu, mu^1.5))`` once the
barrier problem's optimality error is below ``10 mu``; from ``mu = 0.1``.
Without bounds there is no barrier: the method is Newton's method (SQP) on the
equality-constrained problem with the same filter line search.

The phases are the methods of :class:`InteriorPoint`, in IPOPT's shape:
:meth:`~InteriorPoint.optimality_error`, :meth:`~InteriorPoint.update_barrier`,
:meth:`~InteriorPoint.direction`, :meth:`~InteriorPoint.line_search` (with
:meth:`~InteriorPoint.second_order_correction`), :meth:`~InteriorPoint.restore`
and :meth:`~InteriorPoint.accept`; :func:`solve` runs it on a problem (with one
restart for state bounds) and returns the result.

Stopping rules (``reason``):

* ``"converged"``: scaled stationarity (IPOPT's scaling by the multipliers'
  size), defects below ``1e-9``, complementarity below ``TOLERANCE_KKT``; or,
  without bounds, a full unregularized Newton step at a feasible point that
  changed J by less than ``sqrt(tolerance)`` relative (quadratic convergence);
* ``"infeasible: ..."``: the line search cannot lower the constraint violation
  any more although it is not zero (e.g. state bounds the dynamics cannot meet);
* ``"regularization above 1e10"`` (``"infeasible: regularization above 1e10 ..."``
  if the iterate is not feasible); ``"maximum iterations reached"``.
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from typing import NamedTuple, Optional

import numpy as np

from . import compilation, kkt, ocp, trajectory_kernels
from .ocp import IterationRecord, Regularization
from .trajectory_kernels import as_floats

__all__ = ["BOUND_PUSH", "BOUND_RELAX", "CURVATURE_MAX", "DELTA_SWITCH", "ETA_PHI", "FEASIBLE", "GAMMA_PHI",
           "GAMMA_THETA", "KAPPA_EPS", "KAPPA_MU", "KAPPA_SOC", "MAX_RESTORATION", "MAX_SOC", "MIN_STEP_FRACTION",
           "MU_INIT", "RESTORE_AT", "S_PHI", "S_THETA", "THETA_MU", "TOLERANCE_KKT", "Direction", "InteriorPoint",
           "Iterate", "largest_step", "Outcome", "solve", "Trial"]

CURVATURE_MAX = 1e20  # a bound's curvature beyond this fixes the variable anyway
FEASIBLE = 1e-9  # largest defect |F(z_n, u_n) - z_{n+1}| of a converged iterate
TOLERANCE_KKT = 1e-8  # scaled optimality error at which the interior point stops (IPOPT's default tol)
MU_INIT, KAPPA_MU, THETA_MU, KAPPA_EPS = 0.1, 0.2, 1.5, 10.0
BOUND_RELAX = 1e-8  # state bounds are moved by this, inward or outward (relative; IPOPT's bound_relax_factor)
BOUND_PUSH = 1e-2  # the start is moved at least this far inside the bounds (relative, IPOPT's bound_push)
MIN_STEP_FRACTION = 1e-2  # line search: the smallest step, relative to the fraction-to-boundary step
# filter constants (Waechter & Biegler 2006, section 3.1)
GAMMA_THETA, GAMMA_PHI, DELTA_SWITCH, S_THETA, S_PHI, ETA_PHI = 1e-5, 1e-8, 1.0, 1.1, 2.3, 1e-8
RESTORE_AT, MAX_RESTORATION = 1e2, 50  # restoration once the regularization reaches this; its steps at most
MAX_SOC, KAPPA_SOC = 4, 0.99  # second-order corrections per iteration, and the violation decrease they need


@dataclass
class Iterate:
    """The interior point's current point: the stacked unknowns ``x``, the multipliers ``lam (N, n)``
    of the defects and ``zl``, ``zu`` of the finite bounds, and what is known there: ``J``, the defects
    ``c (N, n)``, ``theta = |c|_1``, the Newton subproblem ``qp`` (:class:`ocp.StageQP`, None until
    computed) and the cost's gradient ``grad`` (stacked)."""

    x: np.ndarray
    lam: np.ndarray
    zl: np.ndarray
    zu: np.ndarray
    J: float
    c: np.ndarray
    theta: float
    qp: Optional[ocp.StageQP] = None
    grad: Optional[np.ndarray] = None


class Trial(NamedTuple):
    """A trial point of the line search and its values (``phi``: the filter's objective measure)."""

    x: np.ndarray
    J: float
    c: np.ndarray
    theta: float
    phi: float


class Direction(NamedTuple):
    """A primal-dual search direction from an iterate: the steps of ``x``, ``lam``, ``zl``, ``zu``,
    the largest steps the fraction-to-boundary rule allows for the primal (``alpha_max``) and the
    bound multipliers (``alpha_du``), the barrier gradient ``g_bar`` it was solved for, and the
    filter's objective measure ``phi`` at the iterate with its directional derivative ``slope``."""

    dx: np.ndarray
    dlam: np.ndarray
    dzl: np.ndarray
    dzu: np.ndarray
    alpha_max: float
    alpha_du: float
    g_bar: np.ndarray
    phi: float
    slope: float


class Outcome(NamedTuple):
    """What :meth:`InteriorPoint.run` returns.

    ``u (m, N)`` the controls of the last iterate (inside the control bounds),
    ``costs``, ``history``, ``iterations``, ``converged``, ``reason`` as in the
    result; ``barrier = (D (N+1, n+m), G (N+1, n+m))``: the bounds' diagonal
    curvature ``zl / s_l + zu / s_u`` and the barrier gradient ``-mu / s_l + mu / s_u``
    at the last iterate in stage blocks (None without bounds), for the gains of
    :meth:`ocp.Problem.gains`.
    """

    u: np.ndarray
    costs: list
    history: list
    iterations: int
    converged: bool
    reason: str
    barrier: Optional[tuple]


class InteriorPoint:
    """The primal-dual interior point of the module docstring on one :class:`ocp.Problem`.

    ``run(z (n, N+1), u (m, N), max_iterations)`` iterates from a guess and
    returns an :class:`Outcome`.  ``tolerance``: the relative cost change of the
    unbounded Newton stop (see the module docstring);  ``progress``: an
    :class:`ocp.Progress` called with each iteration's record (the user's callback and
    the printed table), which may stop the run.

    The iteration's state (the barrier parameter ``mu``, the damping ``reg``, the
    ``filter``, the fraction to the boundary ``tau``, the filter's margins
    ``theta_max``, ``theta_min``) is set here and by :meth:`start` from the first
    iterate, so each phase (:meth:`direction`, :meth:`line_search`, :meth:`restore`, ...)
    can be called on a point :meth:`start` made.
    """

    def __init__(self, problem, tolerance=1e-10, progress=None):
        self.problem, self.tolerance = problem, tolerance
        self.progress = ocp.Progress() if progress is None else progress
        N, n, m = problem.N, problem.n, problem.m
        self.N, self.n, self.m, self.stride = N, n, m, n + m
        self.size = n + N * self.stride
        self.system = kkt.RiccatiKKT(N, n, m)
        trajectory_kernels.warm_up_bounds()  # (any model; said on a cold cache)
        lower, upper = self._stacked_bounds()
        self.il, self.iu = np.nonzero(np.isfinite(lower))[0], np.nonzero(np.isfinite(upper))[0]
        self.lower, self.upper = lower, upper
        self.lo_b, self.hi_b = lower[self.il], upper[self.iu]
        self.bounded = self.il.size + self.iu.size > 0
        self.mu_min = TOLERANCE_KKT / 10
        self.mu = MU_INIT if self.bounded else 0.0
        self.tau = max(0.99, 1.0 - self.mu)
        self.reg = Regularization(factor=10.0, floor=1e-4, compounding=False)
        self.filter = []  # (theta, phi) pairs a trial point must improve on
        self.theta_max, self.theta_min = np.inf, 0.0  # set from the first iterate by start()

    # -- layout --
    def _stacked_bounds(self):
        """The bounds of ``x``: each state bound moved by ``BOUND_RELAX`` (relative, at least absolute;
        IPOPT's bound_relax_factor), inward where the controls move that state, outward where they
        cannot (:meth:`_moved_by_controls`: the parts of ``z_1`` that ``u_0`` does not act on, fixed by
        ``z_0``, would leave a bound they touch no interior at all; relaxed, they do, and the barrier's
        curvature stays finite).  Inward, the solution's rollout (which differs from the iterate by its
        defects) lies inside the bounds as given, as a student checks them.  ``z_0`` is given; the
        controls' bounds stay exact."""
        b, N, n = self.problem.bounds, self.N, self.n
        inf = np.inf
        z_lo = np.full((N + 1, n), -inf) if b.z_min is None else b.z_min.T.copy()
        z_hi = np.full((N + 1, n), inf) if b.z_max is None else b.z_max.T.copy()
        z_lo[0], z_hi[0] = -inf, inf
        if b.on_states:
            pair = np.isfinite(z_lo) & np.isfinite(z_hi)
            lo, hi = z_lo[pair], z_hi[pair]
            narrow = np.zeros_like(pair)
            narrow[pair] = hi - lo <= 4 * BOUND_RELAX * np.maximum(1.0, np.maximum(np.abs(lo), np.abs(hi)))
            inward = self._moved_by_controls() & ~narrow  # (a pair this narrow keeps its relaxation)
            for bound, sign in ((z_lo, 1.0), (z_hi, -1.0)):  # inward: the lower bound up, the upper one down
                finite = np.isfinite(bound)
                bound[finite] += np.where(inward[finite], sign, -sign) * BOUND_RELAX * np.maximum(
                    1.0, np.abs(bound[finite]))
        lower = self._stack(z_lo, -inf if b.u_min is None else b.u_min.T)
        upper = self._stack(z_hi, inf if b.u_max is None else b.u_max.T)
        return lower, upper

    def _moved_by_controls(self):
        """``(N+1, n)`` bool: which states the controls move (``z_k[i]`` depends on ``u_0..u_{k-1}``), from the
        pattern of the Jacobians along the rollout of the hover guess (the controls' zero guess for a model
        without ``u_hover``)."""
        p, N, n = self.problem, self.N, self.n
        u = np.zeros((self.m, N)) if p.model.u_hover is None else ocp.hover_guess(N, p.model)
        z, _ = p.rollout(u)
        moved = np.zeros((N + 1, n), dtype=bool)
        if z is None:
            return moved
        A, B = p.model.linearize(z[:, :-1], u)
        reached = np.zeros(n)
        for k in range(N):
            reached = ((np.abs(A[k]) @ reached + np.abs(B[k]).sum(axis=1)) > 0).astype(float)
            moved[k + 1] = reached > 0
            if moved[k + 1].all() and np.diagonal(A[k + 1:], axis1=1, axis2=2).all():
                moved[k + 2:] = True  # each state keeps its own part from step to step: all stay moved
                break
        return moved

    def _stack(self, z_part, u_part):
        """The stacked vector of ``z_part (N+1, n)`` and ``u_part (N, m)`` (either may be a scalar)."""
        X = np.zeros((self.N + 1, self.stride))
        X[:, : self.n], X[:-1, self.n:] = z_part, u_part
        return X.reshape(-1)[: self.size].copy()

    def _stages(self, x):
        """A stacked vector in stage blocks ``(N+1, n+m)`` (a copy, zero padding)."""
        W = np.zeros((self.N + 1, self.stride))
        W.reshape(-1)[: self.size] = x
        return W

    def _trajectory(self, x):
        """``(z (n, N+1), u (m, N))`` of a stacked vector (views of a copy)."""
        W = self._stages(x)
        return W[:, : self.n].T, W[:-1, self.n:].T

    def _flat(self, W):
        """Stage blocks as the stacked vector (a view)."""
        return W.reshape(-1)[: self.size]

    # -- values at a point --
    def evaluate(self, x):
        """``(J, c, theta)`` at x: the cost, the defects and ``theta = |c|_1``; None (a trial to
        reject) if non-finite, or a bound reached in rounding after many fraction-to-boundary steps."""
        if not ((x[self.il] > self.lo_b).all() and (x[self.iu] < self.hi_b).all()):
            return None
        z, u = self._trajectory(x)
        with np.errstate(all="ignore"):
            J, c = self.problem.values(z, u)
        if not (np.isfinite(J) and np.isfinite(c).all()):
            return None
        return J, c, float(np.abs(c).sum())

    def slacks(self, x):
        """``(s_l, s_u)``: the distances to the finite lower and upper bounds."""
        return x[self.il] - self.lo_b, self.hi_b - x[self.iu]

    def barrier_value(self, x, J, mu):
        """``phi_mu = J - mu sum log s_l - mu sum log s_u``."""
        return J - mu * (np.log(x[self.il] - self.lo_b).sum() + np.log(self.hi_b - x[self.iu]).sum())

    def bound_curvature(self, zl, s_l, zu, s_u):
        """The diagonal ``Sigma = zl / s_l + zu / s_u`` (stacked), capped at ``CURVATURE_MAX``: a slack
        shrunk to ~1e-300 by many fraction-to-boundary steps overflows the ratio
        (:func:`trajectory_kernels.bound_curvature`)."""
        sigma = np.zeros(self.size)
        trajectory_kernels.bound_curvature(self.il, self.iu, zl, s_l, zu, s_u, CURVATURE_MAX, sigma)
        return sigma

    def linearize(self, point):
        """The Newton subproblem at ``point`` (the Hessian of the Lagrangian with its multipliers)."""
        z, u = self._trajectory(point.x)
        point.qp = self.problem.stage_qp(z, u, point.lam)
        point.grad = self._flat(point.qp.g).copy()

    # -- the phases --
    def start(self, z, u):
        """The first iterate: ``(z, u)`` with ``z_0`` given, moved at least ``BOUND_PUSH`` inside the
        bounds (relative to the bound and the gap, IPOPT's bound push), unit bound multipliers."""
        x = self._stack(z.T, u.T)
        x[: self.n] = self.problem.z0
        if self.bounded:
            lower, upper = self.lower, self.upper
            gap = upper - lower
            with np.errstate(invalid="ignore"):
                push_l = np.minimum(BOUND_PUSH * np.maximum(1.0, np.abs(lower)), BOUND_PUSH * gap)
                push_u = np.minimum(BOUND_PUSH * np.maximum(1.0, np.abs(upper)), BOUND_PUSH * gap)
            x[self.il] = np.maximum(x[self.il], lower[self.il] + push_l[self.il])
            x[self.iu] = np.minimum(x[self.iu], upper[self.iu] - push_u[self.iu])
        evaluated = self.evaluate(x)
        if evaluated is None:
            raise ValueError("the initial guess (u_init, z_init) gives a non-finite cost or defect")
        point = Iterate(x, np.zeros((self.N, self.n)), np.ones(self.il.size), np.ones(self.iu.size), *evaluated)
        self.theta_max, self.theta_min = 1e4 * max(1.0, point.theta), 1e-4 * max(1.0, point.theta)
        return point

    def optimality_error(self, point):
        """``(stationarity, infeasibility, complementarity)`` at ``point``: IPOPT's scaled optimality
        error of the barrier problem, ``complementarity(target)`` a function of the barrier target."""
        s_l, s_u = self.slacks(point.x)
        lam, zl, zu = point.lam, point.zl, point.zu
        dual = point.grad + self._flat(self.system.transposed_product(point.qp.AB, lam))
        dual[self.il] -= zl
        dual[self.iu] += zu
        dual[: self.n] = 0.0
        count = lam.size + zl.size + zu.size
        s_d = max(100.0, (np.abs(lam).sum() + zl.sum() + zu.sum()) / count) / 100.0
        s_c = max(100.0, (zl.sum() + zu.sum()) / max(zl.size + zu.size, 1)) / 100.0

        def complementarity(target):
            if not self.bounded:
                return 0.0
            return max(np.abs(s_l * zl - target).max(initial=0.0), np.abs(s_u * zu - target).max(initial=0.0)) / s_c

        return np.abs(dual).max() / s_d, np.abs(point.c).max(), complementarity

    def update_barrier(self, stationarity, infeasibility, complementarity):
        """Monotone barrier update: shrink ``mu`` while the barrier problem is solved to ``KAPPA_EPS mu``
        (each new barrier problem starts with an empty filter)."""
        while self.mu > self.mu_min and max(stationarity, infeasibility, complementarity(self.mu)) <= KAPPA_EPS * self.mu:
            self.mu = max(self.mu_min, min(KAPPA_MU * self.mu, self.mu**THETA_MU))
            self.filter = []

    def direction(self, point, refactorize):
        """The primal-dual Newton direction at ``point`` (None if no regularization below 1e10 makes
        the KKT matrix definite on the constraints' null space).  ``refactorize``: the matrix changed
        (a new point, or new bound curvature)."""
        s_l, s_u = self.slacks(point.x)
        if refactorize:
            sigma = self.bound_curvature(point.zl, s_l, point.zu, s_u)
            self.system.set_problem(point.qp.H, point.qp.AB, self._stages(sigma) if self.bounded else None)
        while True:
            try:
                self.system.factorize(self.reg.value)
                break
            except np.linalg.LinAlgError:
                if not self.reg.increase():
                    return None
        mu, il, iu = self.mu, self.il, self.iu
        g_bar = np.empty(self.size)  # the barrier problem's gradient: mu / s taken off, added on the bounds
        trajectory_kernels.barrier_gradient(point.grad, il, iu, s_l, s_u, mu, g_bar)
        W, lam_new = self.system.step(self._stages(g_bar), point.c)
        dx = self._flat(W)
        dlam = lam_new - point.lam
        dzl, dzu, alpha_max, alpha_du = self._bound_steps(point, s_l, s_u, dx)
        phi = self.barrier_value(point.x, point.J, mu)
        # directional derivative of phi (elementwise: a BLAS dot of this length may start threads,
        # which on a busy machine wait for a core longer than the whole iteration takes)
        slope = float(np.sum(g_bar * dx))
        # the filter's objective measure: the barrier Lagrangian phi + lam'c (see the module docstring)
        phi += float(np.sum(point.lam * point.c))
        slope += float(np.sum((dlam - point.lam) * point.c))
        return Direction(dx, dlam, dzl, dzu, alpha_max, alpha_du, g_bar, phi, slope)

    def _bound_steps(self, point, s_l, s_u, dx):
        """``(dzl, dzu, alpha_max, alpha_du)``: the bound multipliers' steps for the primal step ``dx``
        (``mu / s_l - zl - zl / s_l dx_l``, ``mu / s_u - zu + zu / s_u dx_u``), the primal step's and
        the multipliers' largest fraction-to-boundary steps (:func:`trajectory_kernels.bound_steps`)."""
        dzl, dzu = np.empty(self.il.size), np.empty(self.iu.size)
        alpha_max, alpha_du = trajectory_kernels.bound_steps(dx, self.il, self.iu, s_l, s_u, point.zl, point.zu,
                                                             self.mu, self.tau, dzl, dzu)
        return dzl, dzu, alpha_max, alpha_du

    def judge(self, point, d, x_trial, alpha, dlam):
        """``(accepted, f_type, trial)`` of the trial point ``x_trial`` reached with step ``alpha``
        (IPOPT's filter rules: sufficient decrease against the point and the filter, or, if nearly
        feasible and the switching condition holds, Armijo's condition on ``phi``); ``f_type``: an
        Armijo (objective) step, which does not enter the filter."""
        evaluated = self.evaluate(x_trial)
        if evaluated is None:
            return False, False, None
        J, c, theta_t = evaluated
        phi_t = self.barrier_value(x_trial, J, self.mu)
        phi_t += float(np.sum((point.lam + alpha * dlam) * c))
        trial = Trial(x_trial, J, c, theta_t, phi_t)
        noise = 1e-12 * max(1.0, abs(d.phi))  # near the solution phi is flat to rounding
        if not (np.isfinite(phi_t) and theta_t <= self.theta_max and _acceptable(theta_t, phi_t, self.filter, noise)):
            return False, False, trial
        switching = _switching(alpha, d.slope, point.theta)
        armijo = phi_t <= d.phi + ETA_PHI * alpha * d.slope + noise
        if point.theta <= self.theta_min and switching:
            return armijo, True, trial
        accepted = theta_t <= (1 - GAMMA_THETA) * point.theta or phi_t <= d.phi - GAMMA_PHI * point.theta + noise
        return accepted, switching and armijo, trial

    def line_search(self, point, d):
        """The filter line search along ``d``: ``(direction, alpha, trial, f_type)`` of the accepted
        trial (the direction may be a second-order correction), or None if every trial is rejected."""
        alpha = d.alpha_max
        accepted, f_type, trial = self.judge(point, d, point.x + alpha * d.dx, alpha, d.dlam)
        if not accepted and trial is not None and trial.theta >= point.theta:
            corrected = self.second_order_correction(point, d, alpha, trial)
            if corrected is not None:
                return corrected
        while not accepted and alpha >= 2 * MIN_STEP_FRACTION * d.alpha_max:
            alpha *= 0.5
            accepted, f_type, trial = self.judge(point, d, point.x + alpha * d.dx, alpha, d.dlam)
        return (d, alpha, trial, f_type) if accepted else None

    def second_order_correction(self, point, d, alpha, trial):
        """IPOPT's second-order correction of a rejected first trial that raised the violation: the
        same matrix, the trial's defects added to the linearization, so that the step bends with the
        dynamics (up to ``MAX_SOC`` times while the violation falls by ``KAPPA_SOC``).  Returns the
        line search's answer for an accepted correction, else None."""
        s_l, s_u = self.slacks(point.x)
        c_soc, theta_soc = alpha * point.c + trial.c, point.theta
        for _ in range(MAX_SOC):
            W, lam_soc = self.system.step(self._stages(d.g_bar), c_soc)
            dx = self._flat(W)
            a_soc = trajectory_kernels.primal_step(dx, self.il, self.iu, s_l, s_u, self.tau)
            ok, f_soc, p_soc = self.judge(point, d, point.x + a_soc * dx, alpha, d.dlam)
            if ok:
                dzl, dzu, _, alpha_du = self._bound_steps(point, s_l, s_u, dx)
                corrected = d._replace(dx=dx, dlam=lam_soc - point.lam, dzl=dzl, dzu=dzu, alpha_du=alpha_du)
                return corrected, a_soc, p_soc, f_soc
            if p_soc is None or p_soc.theta > KAPPA_SOC * theta_soc:
                return None
            c_soc, theta_soc = a_soc * c_soc + p_soc.c, p_soc.theta
        return None

    def restore(self, point):
        """Feasibility restoration (IPOPT's remedy for a blocked filter): Gauss-Newton steps on the
        defects from ``point``, inside the bounds, to a point with at most 0.9 of the violation that
        the filter accepts.  Returns ``(x, J, c, theta)`` or None."""
        zero = np.zeros((self.N + 1, self.stride, self.stride))
        x, c, theta, start = point.x, point.c, point.theta, point.theta
        for _ in range(MAX_RESTORATION):
            z, u = self._trajectory(x)
            AB = self.problem.stage_qp(z, u).AB
            s_l, s_u = self.slacks(x)
            # proximity to x, and the bounds' curvature keeps the step inside
            weight = 1.0 + self.bound_curvature(point.zl, s_l, point.zu, s_u)
            self.system.set_problem(zero, AB, self._stages(weight))
            try:
                self.system.factorize(0.0)
            except np.linalg.LinAlgError:  # the bounds' curvature (up to 1e20) beside 1 cancels in the recursion
                return None
            W, _ = self.system.step(np.zeros((self.N + 1, self.stride)), c)
            dx = self._flat(W)
            alpha = trajectory_kernels.primal_step(dx, self.il, self.iu, s_l, s_u, 0.99)
            while alpha > 1e-4:
                evaluated = self.evaluate(x + alpha * dx)
                if evaluated is not None and evaluated[2] <= (1 - 1e-4 * alpha) * theta:
                    break
                alpha *= 0.5
            else:
                return None
            x, (J, c, theta) = x + alpha * dx, evaluated
            phi = self.barrier_value(x, J, self.mu) + float(np.sum(point.lam * c))
            if theta <= 0.9 * start and _acceptable(theta, phi, self.filter, 0.0):
                return x, J, c, theta
        return None

    def accept(self, point, d, alpha, trial):
        """The next iterate: the primal and ``lam`` by ``alpha``, the bound multipliers by ``alpha_du``."""
        return Iterate(point.x + alpha * d.dx, point.lam + alpha * d.dlam, point.zl + d.alpha_du * d.dzl,
                       point.zu + d.alpha_du * d.dzu, trial.J, trial.c, trial.theta)

    # -- the loop --
    def run(self, z, u, max_iterations, offset=0):
        """Iterate from the states ``z (n, N+1)`` and controls ``u (m, N)`` (moved inside the bounds
        first) for at most ``max_iterations``; ``offset``: the iterations numbered before this call
        (a restart continues the history's numbering).  Returns an :class:`Outcome`."""
        point = self.start(z, u)
        costs, history = [point.J], []
        reason, converged = "maximum iterations reached", False
        iteration = offset
        moved = True
        while True:
            if moved:
                self.linearize(point)
            stationarity, infeasibility, complementarity = self.optimality_error(point)
            if self.bounded:
                self.update_barrier(stationarity, infeasibility, complementarity)
            if (max(stationarity, complementarity(0.0)) <= TOLERANCE_KKT and infeasibility <= FEASIBLE
                    and (not self.bounded or self.mu <= self.mu_min)):
                reason, converged = "converged", True
                break
            if iteration >= offset + max_iterations:
                break
            iteration += 1
            self.tau = max(0.99, 1.0 - self.mu)
            d = self.direction(point, self.bounded or moved)
            moved = False
            if d is None:
                reason = _regularization_failure(infeasibility)
                break
            found = self.line_search(point, d)
            if found is None:
                history.append(IterationRecord(iteration, point.J, 0.0, -d.slope, 0.0, self.reg.value, infeasibility,
                                               stationarity, self.mu, point.theta))
                if self.progress(history[-1]):
                    reason = ocp.STOPPED
                    break
                if self.reg.value >= RESTORE_AT and infeasibility > FEASIBLE:
                    # the current point enters the filter, then restoration moves to one it accepts
                    self.filter.append(((1 - GAMMA_THETA) * point.theta, d.phi - GAMMA_PHI * point.theta))
                    restored = self.restore(point)
                    if restored is None:
                        reason = ("infeasible: the constraint violation cannot be reduced further (the bounds may be "
                                  "inconsistent with the dynamics)")
                        break
                    x, J, c, theta = restored
                    point = Iterate(x, point.lam, point.zl, point.zu, J, c, theta)
                    self.reg.value, moved = 0.0, True
                    continue
                if not self.reg.increase():
                    reason = _regularization_failure(infeasibility)
                    break
                continue
            d, alpha, trial, f_type = found
            if not f_type:
                self.filter.append(((1 - GAMMA_THETA) * point.theta, d.phi - GAMMA_PHI * point.theta))
            newton = alpha == 1.0 and self.reg.value == 0.0 and not self.bounded
            J_old = point.J
            point = self.accept(point, d, alpha, trial)
            moved = True
            costs.append(point.J)
            defect = np.abs(point.c).max()
            history.append(IterationRecord(iteration, point.J, (d.phi - trial.phi), -alpha * d.slope, alpha,
                                           self.reg.value, defect, stationarity, self.mu, point.theta))
            self.reg.decrease()
            stop = self.progress(history[-1])
            # A full, unregularized Newton step converges quadratically: after a relative change
            # delta the next one is of order delta^2, so delta below sqrt(tolerance) is enough.
            if newton and defect < FEASIBLE and (abs(J_old - point.J) / max(point.J, 1.0)) ** 2 < self.tolerance:
                reason, converged = "converged", True
                break
            if stop:
                reason = ocp.STOPPED
                break
        _, u = self._trajectory(point.x)
        barrier = None
        if self.bounded:  # the bounds' curvature and barrier gradient at the last iterate, for the gains
            s_l, s_u = self.slacks(point.x)
            g = np.zeros(self.size)  # the barrier's part of the gradient alone
            trajectory_kernels.barrier_gradient(g, self.il, self.iu, s_l, s_u, self.mu, g)
            barrier = (self._stages(self.bound_curvature(point.zl, s_l, point.zu, s_u)), self._stages(g))
        return Outcome(u.copy(), costs, history, iteration - offset, converged, reason, barrier)


def solve(problem, u_init, z_init=None, max_iterations=500, tolerance=1e-10, progress=None):
    """The interior point on ``problem`` (an :class:`ocp.Problem`) from ``u_init (m, N)``: an
    :class:`ocp.ILQRResult` with ``method="sqp"``.

    ``z_init (n, N+1)``: the state guess (default :func:`ocp.state_guess`, through the cost's
    waypoints).  The returned ``u`` lies inside its bounds and ``z`` is its rollout; the gains
    come from :meth:`ocp.Problem.gains` with the bounds' barrier at the last iterate. The state bounds hold as
    given, as a student checks them (``(z[2] >= 0).all()``): the interior point keeps its iterates ``BOUND_RELAX``
    inside them wherever the controls move the state (:meth:`InteriorPoint._stacked_bounds`), so the rollout, within
    its defects of the iterate, is inside too; ``J`` is the cost of what is returned. With state bounds, a failed
    first attempt is restarted once from the solution with the control bounds alone (which the interior point's
    bound push lifts inside the state bounds; the attempts share ``max_iterations``, the reason and ``history`` show
    both). The model must declare ``second_order``. ``progress``: an :class:`ocp.Progress` (the callback and the
    printed table).
    """
    progress = ocp.Progress() if progress is None else progress
    if problem.model.second_order is None:
        raise ValueError("method 'sqp' needs a model with second_order (the dynamics' curvature)")
    started = time.perf_counter()
    _compile_meanwhile(problem)
    if z_init is None:
        z_init = ocp.state_guess(problem.cost, problem.z0, problem.N, model=problem.model)
    out = InteriorPoint(problem, tolerance, progress).run(z_init, u_init, max_iterations)
    if (not out.converged and out.reason != ocp.STOPPED and problem.bounds.on_states
            and out.iterations < max_iterations):
        out = _restart(problem, u_init, out, max_iterations, tolerance, progress)
    z, u = problem.rollout(out.u)
    if z is None:
        raise ValueError("the rollout of the solution overflows")
    J = problem.total(z, u)
    elapsed = time.perf_counter() - started

    def gains():
        found = problem.gains(z, u, out.barrier)
        if found is None:
            return np.zeros((problem.N, problem.m, problem.n)), np.zeros((problem.N, problem.m))
        return found.K, found.k

    return ocp.ILQRResult(z, u, gains, J, out.costs, out.iterations, out.converged, out.reason, problem.bounds,
                          elapsed, out.history, "sqp", problem.model)


_LOOKED = []  # whether a solve of this process has looked at the cache (once: the check reads files)


def _compile_meanwhile(problem):
    """The first solve after an install, on two cores: when Numba's cache holds neither the Riccati kernels
    nor the trajectory kernels that a quadrotor's problem needs, the trajectory kernels compile in another
    process (:func:`compilation.in_background`) while this one compiles the Riccati kernels, which it needs
    first; the problem's first use of the trajectory kernels waits for them (said:
    :func:`compilation.first_compilation`).  The solve then takes the longer of the two compilations, not
    their sum.  Returns the process, or None (nothing to overlap, one core, or a background compilation of
    them runs already)."""
    if _LOOKED or (problem.n, problem.m) != kkt.QUADROTOR or \
            trajectory_kernels.declared_parameters(problem.model) is None:
        return None
    _LOOKED.append(True)
    kernels = trajectory_kernels.KERNELS
    if ((os.cpu_count() or 1) < 2 or compilation.running(kernels) or compilation.cached(kkt.QUADROTOR_KERNELS)
            or compilation.cached(kernels)):
        return None
    compilation.LOG.warning("compiling the trajectory kernels with Numba in the background while the Riccati "
                            "kernels compile here (once after an install; then cached)")
    return compilation.in_background("from planar_quadrotor import trajectory_kernels; trajectory_kernels.warm_up()",
                                     kernels)


def _restart(problem, u_init, failed, max_iterations, tolerance, progress):
    """The interior point once more, after a failed first attempt with state bounds: from the
    solution with the control bounds alone (itself from ``u_init`` and the state guess), which the
    interior point's bound push lifts inside the state bounds.  The attempts share the iteration
    budget; the history and the reason keep both."""
    controls_only = ocp.Problem(problem.model, problem.cost, problem.z0, problem.bounds._replace(z_min=None, z_max=None),
                                horizon_length=problem.N)
    if progress.verbose:
        print(f"restart: {failed.reason}; from the solution with the control bounds alone")
    used = failed.iterations
    first = InteriorPoint(controls_only, tolerance, progress).run(
        ocp.state_guess(problem.cost, problem.z0, problem.N, model=problem.model), u_init, max_iterations - used,
        offset=used)
    used += first.iterations
    z, _ = problem.rollout(first.u)
    if z is None:
        return failed
    last = InteriorPoint(problem, tolerance, progress).run(z, first.u, max_iterations - used, offset=used)
    history = failed.history + first.history + last.history
    if last.reason == failed.reason:
        reason = f"{last.reason} (also after a restart from the control-bounded solution)"
    else:
        reason = f"{last.reason} (restarted from the control-bounded solution after: {failed.reason})"
    return last._replace(costs=failed.costs + first.costs + last.costs, history=history,
                         iterations=used + last.iterations, reason=reason)


def _regularization_failure(infeasibility):
    """The reason of a stop at the regularization ceiling: "infeasible: ..." if the iterate still is."""
    if infeasibility > FEASIBLE:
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


def largest_step(s, ds, tau):
    """Largest ``alpha <= 1`` with ``s + alpha ds >= (1 - tau) s`` (fraction to the boundary), for arrays of
    any one shape (:func:`trajectory_kernels.largest_step` of them flattened)."""
    return trajectory_kernels.largest_step(np.ravel(as_floats(s)), np.ravel(as_floats(ds)), float(tau))




def _acceptable(theta, phi, entries, noise):
    """The trial ``(theta, phi)`` improves on every filter entry in violation or in the barrier objective."""
    return all(theta < t or phi < p + noise for t, p in entries)
