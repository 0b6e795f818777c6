"""Iterative LQR (iLQR) for the planar quadrotor, or any discrete model.

Problem (``N`` steps, ``n`` states, ``m`` controls)::

    minimize_u  J = sum_{n<N} (z_n - zref_n)'Q_n (z_n - zref_n) + (u_n - uref_n)'R_n (u_n - uref_n)
                    + (z_N - zref_N)'Q_N (z_N - zref_N)                       (no factor 1/2)
    subject to  z_{n+1} = F(z_n, u_n),   z_0 given,   optionally u_min <= u_n <= u_max.

Algorithm (Tassa, Erez & Todorov 2012), one iteration:

1. linearize ``F`` along the current trajectory (``A_n, B_n``) and take the
   gradient ``q, r`` and Hessian ``2Q, 2R`` of the cost;
2. one Riccati backward pass, :func:`lqr.finite_horizon_lqr`, with ``mu I``
   added to ``Quu`` (a failed Cholesky raises ``mu`` and repeats the pass);
   it returns ``du_n = K_n dz_n + k_n`` and the expected reduction
   ``-(alpha d1 + alpha^2 d2)``;
3. line search on the true nonlinear rollout with feedback,
   ``u_n = u_n + alpha k_n + K_n (z_new_n - z_n)``, ``alpha = 1, 1/2, ...``
   while ``alpha >= 0.01``; a step is accepted when the actual reduction is at
   least ``1e-4`` times the expected one.  Success lowers ``mu``, failure (or
   a rollout that overflows) raises it.

Stopping rules (``result.reason`` says which):

* ``"cost change below tolerance"``: an accepted step lowered J by less than
  ``tolerance * J`` (converged);
* ``"expected reduction below tolerance"``: the model predicts less than
  ``tolerance * J`` (the gradient vanishes; converged);
* ``"regularization above 1e10"``: no descent step could be found;
* ``"maximum iterations reached"``.

The Hessian of the dynamics is dropped (Gauss-Newton), as in the course: it
keeps ``Quu`` positive definite far from the optimum.  (Adding the dynamics'
curvature, ``quadrotor.second_order_terms``, contracted with the adjoint was
tried: from the hover guess it needs more iterations, not fewer, on both
benchmark problems, so there is one step computation only.)

Control bounds (``u_min``, ``u_max``) are handled as in control-limited DDP
(Tassa, Mansard & Todorov 2014): each backward step solves a small box QP for
``k_n`` by projected Newton, the rows of ``K_n`` of clamped controls are set
to zero, and the forward pass clamps.

Sign convention: ``u = u_n + K_n (z - z_n)`` around the solution (``policy``).
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, NamedTuple, Optional

import numpy as np

import lqr
import quadrotor

SPEC_PATH = Path(__file__).with_name("ocp_spec.json")


# ---------------------------------------------------------------------------
# model
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Model:
    """A discrete model for :func:`solve`.

    step(z (n,), u (m,)) -> (n,)                    next state, no input checks
    linearize(z (n, N), u (m, N)) -> A (N, n, n), B (N, n, m)
    """

    step: Callable
    linearize: Callable


QUADROTOR = Model(quadrotor.step, quadrotor.get_linearization)


def linear_model(A, B):
    """The time-invariant linear model ``z+ = A z + B u`` (for tests and examples)."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)

    def linearize(z, u):
        N = z.shape[1]
        return np.broadcast_to(A, (N,) + A.shape), np.broadcast_to(B, (N,) + B.shape)

    return Model(lambda z, u: A @ z + B @ u, linearize)


# ---------------------------------------------------------------------------
# cost
# ---------------------------------------------------------------------------
class QuadraticApproximation(NamedTuple):
    """Gradients and Hessians of J along a trajectory (time-major).

    ``q (N+1, n) = dJ/dz_n``, ``Q (N+1, n, n) = d2J/dz_n2``, ``r (N, m) = dJ/du_n``,
    ``R (N, m, m) = d2J/du_n2``.  For this cost the Hessians are ``2 Q_n`` and
    ``2 R_n`` exactly (the cost *is* quadratic; what is approximated in iLQR
    is the dynamics).
    """

    q: np.ndarray
    Q: np.ndarray
    r: np.ndarray
    R: np.ndarray


def _numbers(value, name):
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be an array of numbers: {exc}") from None


class QuadraticCost:
    """``J = sum_{n<N} dz_n'Q_n dz_n + du_n'R_n du_n + dz_N'Q_N dz_N`` with
    ``dz = z - z_ref``, ``du = u - u_ref`` (no factor 1/2).

    Parameters
    ----------
    z_ref : (n,) or (n, N+1)
    Q : (n, n) or (N+1, n, n), symmetric PSD; ``Q[N]`` is the terminal weight.
    u_ref : (m,) or (m, N)
    R : (m, m) or (N, m, m), symmetric PD.

    A constant argument applies at every step.  ``horizon_length`` is the
    ``N`` of the time-varying arguments (``None`` if all are constant).
    """

    def __init__(self, z_ref, Q, u_ref, R):
        z_ref = _numbers(z_ref, "z_ref")
        u_ref = _numbers(u_ref, "u_ref")
        n = z_ref.shape[0] if z_ref.ndim else 0
        m = u_ref.shape[0] if u_ref.ndim else 0
        horizons = {}
        self.z_ref = self._arg(z_ref, "z_ref", [(n,), (n, None)], horizons, -1, 1)
        self.Q = self._arg(Q, "Q", [(n, n), (None, n, n)], horizons, 0, 1)
        self.u_ref = self._arg(u_ref, "u_ref", [(m,), (m, None)], horizons, -1, 0)
        self.R = self._arg(R, "R", [(m, m), (None, m, m)], horizons, 0, 0)
        if len(set(horizons.values())) > 1:
            raise ValueError(f"time-varying arguments disagree on the horizon N: {horizons}")
        self.horizon_length = next(iter(horizons.values()), None)
        self.n, self.m = n, m
        lqr._check_psd(self.Q, "Q", definite=False)
        lqr._check_psd(self.R, "R", definite=True)
        self._cache = {}

    @staticmethod
    def _arg(value, name, shapes, horizons, axis, extra):
        arr = _numbers(value, name)
        for shape in shapes:
            if arr.ndim == len(shape) and all(s is None or s == a for s, a in zip(shape, arr.shape)):
                arr = quadrotor.as_array(arr, name, shape)
                if None in shape:
                    horizons[name] = arr.shape[axis] - extra
                return arr
        fmt = " or ".join(str(tuple("N" if s is None else s for s in sh)) for sh in shapes)
        raise ValueError(f"{name} must have shape {fmt}, got {arr.shape}")

    def expanded(self, N):
        """Time-major views ``(zref (N+1, n), Q (N+1, n, n), uref (N, m), R (N, m, m))``."""
        if self.horizon_length is not None and N != self.horizon_length:
            raise ValueError(f"the cost is defined for horizon_length {self.horizon_length}, got {N}")
        if N not in self._cache:
            zr = self.z_ref.T if self.z_ref.ndim == 2 else self.z_ref
            ur = self.u_ref.T if self.u_ref.ndim == 2 else self.u_ref
            self._cache[N] = (
                np.ascontiguousarray(np.broadcast_to(zr, (N + 1, self.n))),
                np.ascontiguousarray(np.broadcast_to(self.Q, (N + 1, self.n, self.n))),
                np.ascontiguousarray(np.broadcast_to(ur, (N, self.m))),
                np.ascontiguousarray(np.broadcast_to(self.R, (N, self.m, self.m))),
            )
        return self._cache[N]

    def _deviations(self, z, u):
        z = quadrotor.as_array(z, "z", (self.n, None))
        u = quadrotor.as_array(u, "u", (self.m, z.shape[1] - 1))
        zr, Q, ur, R = self.expanded(u.shape[1])
        return z.T - zr, Q, u.T - ur, R

    def total(self, z, u):
        """J for ``z (n, N+1)``, ``u (m, N)``."""
        dz, Q, du, R = self._deviations(z, u)
        return self._total(dz, Q, du, R)

    @staticmethod
    def _total(dz, Q, du, R):
        return float(np.einsum("ni,nij,nj->", dz, Q, dz) + np.einsum("ni,nij,nj->", du, R, du))

    def quadratic_approximation(self, z, u):
        """Exact second-order expansion of J along ``z (n, N+1)``, ``u (m, N)``.

        ``J(z + dz, u + du) = J + sum q_n'dz_n + r_n'du_n + 1/2 dz_n'Q_n dz_n + 1/2 du_n'R_n du_n``.
        """
        dz, Q, du, R = self._deviations(z, u)
        return QuadraticApproximation(2 * np.einsum("nij,nj->ni", Q, dz), 2 * Q, 2 * np.einsum("nij,nj->ni", R, du), 2 * R)

    # names of the course's graded functions
    def compute_cost(self, z, u, horizon_length):
        """J of the trajectory (course name); ``horizon_length`` must equal ``u.shape[1]``."""
        self._check_horizon(u, horizon_length)
        return self.total(z, u)

    def get_quadratic_approximation_cost(self, z, u, horizon_length):
        """:meth:`quadratic_approximation` (course name)."""
        self._check_horizon(u, horizon_length)
        return self.quadratic_approximation(z, u)

    @staticmethod
    def _check_horizon(u, horizon_length):
        if np.shape(u)[-1] != horizon_length:
            raise ValueError(f"horizon_length {horizon_length} does not match u with {np.shape(u)[-1]} steps")


def hover_guess(horizon_length):
    """Initial guess ``u (2, N)``: hover thrust at every step."""
    return np.tile(quadrotor.U_HOVER[:, None], (1, horizon_length))


# ---------------------------------------------------------------------------
# benchmark tasks
# ---------------------------------------------------------------------------
def load_spec(path=SPEC_PATH):
    """The benchmark problems (``ocp_spec.json``, shipped beside this module)."""
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def cost_from_spec(name, spec=None):
    """:class:`QuadraticCost` of problem ``name`` (``"vertical"`` or ``"flip"``) of the spec."""
    spec = load_spec() if spec is None else spec
    if name not in spec["problems"]:
        raise ValueError(f"unknown problem {name!r}; the spec has {sorted(spec['problems'])}")
    pb = spec["problems"][name]
    N, n_wp = spec["N"], spec["n_waypoint"]
    z_ref = np.tile(np.asarray(pb["zref_run"], float)[:, None], (1, N + 1))
    z_ref[4] += pb["theta_ramp"] * np.arange(N + 1)
    z_ref[:, n_wp] = pb["z_wp"]
    z_ref[:, N] = pb["z_N"]
    Q = np.tile(np.diag(pb["Q_run"]), (N + 1, 1, 1))
    Q[n_wp] = np.diag(pb["Q_wp"])
    Q[N] = np.diag(pb["Q_N"])
    return QuadraticCost(z_ref, Q, np.asarray(spec["model"]["u_hover"], float), np.diag(pb["R"]))


# Closed-loop behaviour of ``solve(...).policy`` (fixed time-varying gains around
# the optimal trajectory) under ``simulate(..., disturbance=True)``, seeds 0-19:
#   vertical: waypoint (t = 5 s) position error median 0.001 m, worst 0.034 m;
#             final position error median 0.043 m, worst 0.15 m.
#   flip:     waypoint error median 0.004 m, worst 0.009 m; final error median
#             0.034 m, worst 0.16 m; largest deviation from the plan 1.9 m in x.
# The policy absorbs pushes but does not re-plan: a push late in the horizon
# leaves an error the fixed gains only partly correct, and the plan asks for
# negative thrust (min(u) = -3.05 N vertical, -3.36 N flip), which real rotors
# cannot give (see ``u_min``/``u_max``).


def vertical_pose_cost():
    """Vertical pose: (x, y, theta) = (3, 3, pi/2) at t = 5 s, at rest at the origin at t = 10 s.

    Running weights 0.1 on positions and angle, 0.01 on velocities, towards
    the origin; 1e5 on x, y, theta at n = 500; 1e4 on the whole state at
    n = N = 1000; R = 0.1 I around hover thrust.
    """
    return cost_from_spec("vertical")


def flip_cost():
    """Full flip: (1.5, 3, pi) at t = 5 s, upright at rest at (3, 0, 2 pi) at t = 10 s.

    The running reference for theta ramps from 0 to 2 pi (weight 1) so the
    robot turns *through* the flip instead of back; velocities are weighted
    0.1, positions not at all between the waypoints; 1e4 on x, y, theta at
    n = 500 and on the whole state at n = 1000; R = 0.1 I around hover.
    """
    return cost_from_spec("flip")


# ---------------------------------------------------------------------------
# solver
# ---------------------------------------------------------------------------
class IterationRecord(NamedTuple):
    """One row of the verbose table: ``alpha == 0`` marks a rejected step."""

    iteration: int
    cost: float
    actual: float
    expected: float
    alpha: float
    regularization: float


@dataclass
class ILQRResult:
    """Outcome of :func:`solve`.

    z (n, N+1), u (m, N): the trajectory;  K (N, m, n), k (N, m): gains of the
    last backward pass, taken around ``(z, u)``;  cost: J(z, u);  costs: J
    after the initial rollout and after every accepted iteration;
    iterations: backward passes done;  converged, reason: why it stopped.
    cost_iterations: the iteration number of each entry of ``costs``.
    history: one :class:`IterationRecord` per backward pass that reached the line search.
    """

    z: np.ndarray
    u: np.ndarray
    K: np.ndarray
    k: np.ndarray
    cost: float
    costs: list
    iterations: int
    converged: bool
    reason: str
    u_min: Optional[np.ndarray] = None
    u_max: Optional[np.ndarray] = None
    solve_time: float = 0.0
    history: list = field(default_factory=list, repr=False)

    @property
    def cost_iterations(self):
        return [0] + [rec.iteration for rec in self.history if rec.alpha > 0]

    def policy(self, z, i):
        """Feedback law ``u_i + K_i (z - z_i)`` (clamped to the bounds), a ``simulate`` controller."""
        u = self.u[:, i] + self.K[i] @ (np.asarray(z, dtype=float) - self.z[:, i])
        if self.u_min is not None:
            u = np.clip(u, self.u_min, self.u_max)
        return u


_MU_MIN, _MU_MAX, _MU_FACTOR = 1e-6, 1e10, 1.6
_ACCEPT = 1e-4
_ALPHAS = tuple(0.5**j for j in range(7))  # 1 ... 1/64, all >= 0.01


class _Regularization:
    """Tassa's schedule: compounding growth by 1.6, shrink after success, floor 1e-6 (below: 0)."""

    def __init__(self, mu=0.0):
        self.mu, self.delta = mu, 1.0

    def increase(self):
        self.delta = max(self.delta * _MU_FACTOR, _MU_FACTOR)
        self.mu = max(self.mu * self.delta, _MU_MIN)
        return self.mu <= _MU_MAX

    def decrease(self):
        self.delta = min(self.delta / _MU_FACTOR, 1 / _MU_FACTOR)
        self.mu = self.mu * self.delta if self.mu * self.delta > _MU_MIN else 0.0


def _bounds(u_min, u_max, m):
    if u_min is None and u_max is None:
        return None, None
    lo = np.broadcast_to(np.asarray(-np.inf if u_min is None else u_min, dtype=float), (m,)).copy()
    hi = np.broadcast_to(np.asarray(np.inf if u_max is None else u_max, dtype=float), (m,)).copy()
    if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo >= hi):
        raise ValueError(f"u_min must be below u_max elementwise, got u_min={lo}, u_max={hi}")
    return lo, hi


def _forward(step, z0, Z, U, K, k, alpha, lo, hi):
    """Closed-loop rollout ``u = U + alpha k + K (z_new - Z)``; time-major; None on overflow."""
    N = U.shape[0]
    Zn = np.empty_like(Z)
    Un = np.empty_like(U)
    Zn[0] = x = z0
    dU = U + alpha * k
    with np.errstate(over="raise", invalid="raise"):
        try:
            for i in range(N):
                ui = dU[i] + K[i] @ (x - Z[i])
                if lo is not None:
                    ui = np.minimum(np.maximum(ui, lo), hi)
                Un[i] = ui
                Zn[i + 1] = x = step(x, ui)
        except (FloatingPointError, ValueError, OverflowError):
            return None, None
    if not np.isfinite(Zn).all():
        return None, None
    return Zn, Un


def _adjoint(A, q):
    """Costates ``lam_n = q_n + A_n' lam_{n+1}`` (``lam_N = q_N``): dJ/dz along the rollout."""
    lam = np.empty_like(q)
    lam[-1] = q[-1]
    for i in range(A.shape[0] - 1, -1, -1):
        lam[i] = q[i] + A[i].T @ lam[i + 1]
    return lam


def solve(z0, u_init, cost, model=QUADROTOR, max_iterations=500, tolerance=1e-10, verbose=False,
          u_min=None, u_max=None):
    """Minimize ``cost`` over the controls by iterative LQR (see the module docstring).

    Parameters
    ----------
    z0 : (n,) initial state.
    u_init : (m, N) initial guess (e.g. :func:`hover_guess`).
    cost : QuadraticCost
    model : Model, default the quadrotor's Euler step and its exact Jacobians.
    max_iterations : int, backward passes at most.
    tolerance : float, relative cost change (and expected reduction) to stop at.
    verbose : bool, print one table row per iteration.
    u_min, u_max : None, scalar or (m,), control bounds (control-limited DDP).

    Returns
    -------
    ILQRResult
    """
    if not isinstance(cost, QuadraticCost):
        raise ValueError(f"cost must be a QuadraticCost, got {type(cost).__name__}")
    n, m = cost.n, cost.m
    z0 = quadrotor.as_array(z0, "z0", (n,))
    U = quadrotor.as_array(u_init, "u_init", (m, None)).T.copy()
    N = U.shape[0]
    if N < 1:
        raise ValueError("u_init must have at least one step")
    zr, Qc, ur, Rc = cost.expanded(N)
    if not (isinstance(max_iterations, (int, np.integer)) and max_iterations >= 0):
        raise ValueError(f"max_iterations must be a non-negative integer, got {max_iterations!r}")
    if not (np.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance must be a positive number, got {tolerance}")
    lo, hi = _bounds(u_min, u_max, m)
    if lo is not None:
        U = np.clip(U, lo, hi)

    started = time.perf_counter()
    Z, U = _forward(model.step, z0, np.zeros((N + 1, n)), U, np.zeros((N, m, n)), np.zeros((N, m)), 0.0, None, None)
    if Z is None:
        raise ValueError("the rollout of u_init overflows: give a better initial guess")

    def total(Zt, Ut):
        return QuadraticCost._total(Zt - zr, Qc, Ut - ur, Rc)

    def backward(reg):
        A, B = model.linearize(Z[:-1].T, U.T)
        if not (np.isfinite(A).all() and np.isfinite(B).all()):
            raise ValueError("model.linearize returned non-finite Jacobians along the trajectory")
        qz = 2 * np.einsum("nij,nj->ni", Qc, Z - zr)
        ru = 2 * np.einsum("nij,nj->ni", Rc, U - ur)
        k_lo = k_hi = None
        if lo is not None:
            k_lo, k_hi = lo - U, hi - U
        while True:
            try:
                return lqr.finite_horizon_lqr(A, B, 2 * Qc, 2 * Rc, q=qz, r=ru, regularization=reg.mu,
                                              k_lower=k_lo, k_upper=k_hi, check=False)
            except lqr.NotPositiveDefiniteError:
                if not reg.increase():
                    return None

    J = total(Z, U)
    if not np.isfinite(J):
        raise ValueError("the cost of the rollout of u_init is not finite: give a better initial guess")
    costs = [J]
    history = []
    reg = _Regularization()
    reason, converged = "maximum iterations reached", False
    if verbose:
        print(f"{'iter':>4} {'cost':>14} {'actual':>11} {'expected':>11} {'alpha':>8} {'reg':>8}")
        print(f"{0:>4} {J:14.6f}")
    sol, at_current = None, False
    iteration = 0
    while iteration < max_iterations:
        iteration += 1
        sol = backward(reg)
        at_current = True
        if sol is None:
            reason = "regularization above 1e10"
            break
        d1, d2 = sol.expected
        if -(d1 + d2) < tolerance * max(J, 1.0) and reg.mu == 0.0:
            reason, converged = "expected reduction below tolerance", True
            if verbose:
                print(f"{iteration:>4} {J:14.6f} {'-':>11} {-(d1 + d2):11.3e} {'-':>8} {reg.mu:8.1e}")
            break
        accepted = False
        for alpha in _ALPHAS:
            Zn, Un = _forward(model.step, z0, Z, U, sol.K, sol.k, alpha, lo, hi)
            if Zn is None:
                continue
            Jn = total(Zn, Un)
            expected = -(alpha * d1 + alpha**2 * d2)
            actual = J - Jn
            if actual > 0 and actual >= _ACCEPT * expected:
                accepted = True
                break
        if not accepted:
            history.append(IterationRecord(iteration, J, 0.0, -(d1 + d2), 0.0, reg.mu))
            if verbose:
                print(f"{iteration:>4} {J:14.6f} {'rejected':>11} {-(d1 + d2):11.3e} {'-':>8} {reg.mu:8.1e}")
            if not reg.increase():
                reason = "regularization above 1e10"
                break
            continue
        Z, U, J_old, J = Zn, Un, J, Jn
        at_current = False
        costs.append(J)
        history.append(IterationRecord(iteration, J, actual, expected, alpha, reg.mu))
        if verbose:
            print(f"{iteration:>4} {J:14.6f} {actual:11.3e} {expected:11.3e} {alpha:8.4f} {reg.mu:8.1e}")
        reg.decrease()
        if actual < tolerance * max(J, 1.0):
            reason, converged = "cost change below tolerance", True
            break
    if not at_current:
        reg_final = _Regularization(reg.mu)
        sol = backward(reg_final) or sol
    elapsed = time.perf_counter() - started
    if verbose:
        print(f"stopped after {iteration} iterations ({elapsed:.2f} s): {reason}; J = {J:.6f}")
    K = np.zeros((N, m, n)) if sol is None else sol.K
    k = np.zeros((N, m)) if sol is None else sol.k
    return ILQRResult(Z.T.copy(), U.T.copy(), K, k, J, costs, iteration, converged, reason,
                      lo, hi, elapsed, history)


