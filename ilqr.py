"""Iterative LQR (iLQR) and its relatives for the planar quadrotor, or any discrete model.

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
keeps ``Quu`` positive definite far from the optimum, but it leaves a slow,
linear tail (174 iterations on the flip from the hover guess).

Two step computations, one problem (``method``):

* ``method="ilqr"``: the algorithm above, the course's, from the rollout of ``u_init``.
* ``method="sqp"``: Newton's method on the same problem by multiple shooting
  (:func:`_sqp`): states and controls are both unknowns, started from
  states interpolated through the cost's waypoints (:func:`state_guess`)
  with the dynamics as equality constraints whose gaps close as it goes;
  the Hessian is that of the Lagrangian (the cost's plus the dynamics'
  curvature, ``quadrotor.second_order_terms``, weighted by the multipliers);
  each step is one banded Cholesky solve over the whole horizon
  (:mod:`kkt`), vectorized, instead of a per-step Python loop.  Quadratic
  convergence near the optimum: 17 iterations on the flip, 7 on the vertical
  pose, each about 4 ms at N = 1000.
* ``method="auto"`` (default): ``"sqp"`` without bounds when the model provides the
  batch step and second derivatives, else ``"ilqr"``.

Why this default: on this problem the exact Hessian only pays off together
with multiple shooting from a guess through the waypoints (single-shooting DDP
with the exact Hessian from hover took more iterations than Gauss-Newton), and
a Riccati pass written as a Python loop costs ~12 ms at N = 1000, three times a
whole banded Newton step.  Both methods share the cost, its derivatives, the model,
the line-search schedule (alpha from 1, halved, >= 0.01), the stopping rules
(relative ``tolerance`` on the cost change or the predicted change) and the
result: ``z`` is the rollout of ``u`` and ``K, k`` come from one Riccati pass
of :func:`lqr.finite_horizon_lqr` around it, so ``policy`` is the same.

Control bounds (``u_min``, ``u_max``) are handled as in control-limited DDP
(Tassa, Mansard & Todorov 2014): each backward step solves a small box QP for
``k_n`` by projected Newton, the rows of ``K_n`` of clamped controls are set
to zero, and the forward pass clamps.

Receding-horizon control (:func:`mpc_controller`) re-solves windows of the
cost (:meth:`QuadraticCost.window`) with a few iLQR iterations, warm-started
from the shifted previous plan; :func:`robustness_study` runs any controller
over disturbance seeds and reports success rates and error statistics.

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

import kkt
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
    step_batch(z (n, N), u (m, N)) -> (n, N)        all steps at once (for ``method="sqp"``)
    second_order(z (n, N), u (m, N), lam (N, n)) -> Fzz (N, n, n), Fuz (N, m, n), Fuu (N, m, m)
        Hessians of ``lam_n . F(z_n, u_n)`` (for ``method="sqp"``)
    """

    step: Callable
    linearize: Callable
    step_batch: Optional[Callable] = None
    second_order: Optional[Callable] = None


QUADROTOR = Model(quadrotor.step, quadrotor.get_linearization, quadrotor.next_states, quadrotor.second_order_terms)


def linear_model(A, B):
    """The time-invariant linear model ``z+ = A z + B u`` (for tests and examples)."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)

    def linearize(z, u):
        N = z.shape[1]
        return np.broadcast_to(A, (N,) + A.shape), np.broadcast_to(B, (N,) + B.shape)

    def second_order(z, u, lam):
        N = z.shape[1]
        n, m = B.shape
        return np.zeros((N, n, n)), np.zeros((N, m, n)), np.zeros((N, m, m))

    def step(z, u):
        return A @ z + B @ u

    return Model(step, linearize, step, second_order)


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

    def window(self, start, stop):
        """The cost restricted to the steps ``start..stop``, re-indexed from 0 (for MPC).

        ``z_ref``/``Q`` are taken at ``start..stop`` inclusive and ``u_ref``/``R``
        at ``start..stop-1``, so the window has ``stop - start`` steps and its
        terminal weight is ``Q[stop]``: the running weight of step ``stop``
        (a receding-horizon window ends with whatever the full cost asks at that
        step), the true terminal weight ``Q_N`` when ``stop == N``.  So
        ``window(0, N)`` is the same cost, and for ``start < s < stop``
        ``window(start, stop) = window(start, s) + window(s, stop) - (the state
        term at s)``.  Constant arguments stay constant (they do not fix a
        horizon); if all are constant, any ``0 <= start < stop`` is allowed.

        Raises ``ValueError`` naming ``start`` or ``stop`` unless they are
        integers with ``0 <= start < stop <= N``.
        """
        for name, value in (("start", start), ("stop", stop)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ValueError(f"{name} must be an integer, got {value!r}")
        start, stop = int(start), int(stop)
        if start < 0:
            raise ValueError(f"start must be >= 0, got {start}")
        if stop <= start:
            raise ValueError(f"stop must be greater than start ({start}), got {stop}")
        if self.horizon_length is not None and stop > self.horizon_length:
            raise ValueError(f"stop must be <= the cost's horizon_length {self.horizon_length}, got {stop}")
        z_ref = self.z_ref[:, start:stop + 1] if self.z_ref.ndim == 2 else self.z_ref
        Q = self.Q[start:stop + 1] if self.Q.ndim == 3 else self.Q
        u_ref = self.u_ref[:, start:stop] if self.u_ref.ndim == 2 else self.u_ref
        R = self.R[start:stop] if self.R.ndim == 3 else self.R
        return QuadraticCost(z_ref, Q, u_ref, R)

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


def state_guess(cost, z0, horizon_length):
    """States ``(n, N+1)`` interpolated through the cost's waypoints, for multiple shooting.

    The knots are ``z0`` at n = 0, ``z_ref`` at every step whose weight
    ``trace(Q_n)`` exceeds ten times the median (the waypoints; ``N`` always
    counts as one).  Positions and angles (even state indices: x, y, theta)
    are interpolated linearly in time between the knots; velocities (odd
    indices) are their forward differences (the last one repeated), so the
    guess is consistent in its kinematics and only its dynamics are off.  Made for the quadrotor's state
    layout; for other models pass ``z_init`` to :func:`solve`.
    """
    N = horizon_length
    zr, Q, _, _ = cost.expanded(N)
    weight = np.einsum("nii->n", Q)
    knots = np.concatenate([[0], np.nonzero(weight[1:N] > 10 * np.median(weight))[0] + 1, [N]])
    values = zr[knots]
    values[0] = z0
    Z = np.empty((N + 1, cost.n))
    steps = np.arange(N + 1)
    for j in range(0, cost.n, 2):
        Z[:, j] = np.interp(steps, knots, values[:, j])
        if j + 1 < cost.n:
            Z[:-1, j + 1] = np.diff(Z[:, j]) / quadrotor.DELTA_T
            Z[-1, j + 1] = Z[-2, j + 1]
    Z[0] = z0
    return Z.T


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
    iterations: backward passes (or Newton steps) done;  converged, reason: why it stopped;
    method: ``"ilqr"`` or ``"sqp"``.  (With ``"sqp"`` the iterates are not
    dynamically consistent until convergence, so ``costs`` need not decrease.)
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
    method: str = "ilqr"

    @property
    def cost_iterations(self):
        return [0] + [rec.iteration for rec in self.history if rec.alpha > 0]

    def __post_init__(self):
        self._zt, self._ut = self.z.T.copy(), self.u.T.copy()  # time-major rows for the policy

    def policy(self, z, i):
        """Feedback law ``u_i + K_i (z - z_i)`` (clamped to the bounds), a ``simulate`` controller."""
        u = self._ut[i] + self.K[i] @ (np.asarray(z, dtype=float) - self._zt[i])
        if self.u_min is not None:
            u = np.minimum(np.maximum(u, self.u_min), self.u_max)
        return u


_MU_MIN, _MU_MAX, _MU_FACTOR = 1e-6, 1e10, 1.6
_ACCEPT = 1e-4
_ALPHAS = tuple(0.5**j for j in range(7))  # 1 ... 1/64, all >= 0.01


class _Regularization:
    """Levenberg-Marquardt damping ``mu``.

    Default: Tassa's schedule for iLQR, compounding growth by 1.6, shrink after
    success, floor 1e-6 (below: 0).  ``compounding=False`` multiplies and
    divides by ``factor`` (SQP: a failed Cholesky factorization costs a whole
    banded factorization, so ``mu`` jumps by decades).
    """

    def __init__(self, mu=0.0, factor=_MU_FACTOR, floor=_MU_MIN, compounding=True):
        self.mu, self.delta = mu, 1.0
        self.factor, self.floor, self.compounding = factor, floor, compounding

    def increase(self):
        if self.compounding:
            self.delta = max(self.delta * self.factor, self.factor)
        else:
            self.delta = self.factor
        self.mu = max(self.mu * self.delta, self.floor)
        return self.mu <= _MU_MAX

    def decrease(self):
        if self.compounding:
            self.delta = min(self.delta / self.factor, 1 / self.factor)
        else:
            self.delta = 1 / self.factor
        self.mu = self.mu * self.delta if self.mu * self.delta > self.floor else 0.0


def _bounds(u_min, u_max, m):
    if u_min is None and u_max is None:
        return None, None
    lo = np.broadcast_to(np.asarray(-np.inf if u_min is None else u_min, dtype=float), (m,)).copy()
    hi = np.broadcast_to(np.asarray(np.inf if u_max is None else u_max, dtype=float), (m,)).copy()
    if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo >= hi):
        raise ValueError(f"u_min must be below u_max elementwise, got u_min={lo}, u_max={hi}")
    if np.all(lo == -np.inf) and np.all(hi == np.inf):
        return None, None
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


def _open_loop(step, z0, U):
    """Rollout of the controls ``U (N, m)`` from ``z0``: ``(Z (N+1, n), U)``, or ``(None, None)`` on overflow."""
    N, m = U.shape
    n = np.size(z0)
    return _forward(step, z0, np.zeros((N + 1, n)), U, np.zeros((N, m, n)), np.zeros((N, m)), 0.0, None, None)


def cost_gradient(z0, u, cost, model=QUADROTOR):
    """Gradient of the rollout cost ``u -> J(rollout(z0, u), u)`` by the adjoint recursion.

    With the costates ``lam_N = q_N``, ``lam_n = q_n + A_n' lam_{n+1}`` (``q, r``
    the cost's gradients along the rollout): ``dJ/du_n = r_n + B_n' lam_{n+1}``
    and ``dJ/dz_0 = lam_0``.  Returns ``(du (m, N), dz0 (n,))``; at a bounded
    optimum the projection of ``du`` onto the box vanishes.
    """
    n, m = cost.n, cost.m
    z0 = quadrotor.as_array(z0, "z0", (n,))
    U = quadrotor.as_array(u, "u", (m, None)).T.copy()
    N = U.shape[0]
    Z, _ = _open_loop(model.step, z0, U)
    if Z is None:
        raise ValueError("the rollout of u overflows")
    problem = _Problem(z0, cost, N, model, None, None, 1.0, False)
    A, B = problem.linearize(Z, U)
    q, r = problem.gradients(Z, U)
    lam = np.empty_like(q)
    lam[-1] = q[-1]
    for i in range(N - 1, -1, -1):
        lam[i] = q[i] + A[i].T @ lam[i + 1]
    return (r + np.einsum("nij,ni->nj", B, lam[1:])).T, lam[0]


class _Problem:
    """What both step computations share: the data, the cost, the Riccati pass, the stopping rules."""

    def __init__(self, z0, cost, N, model, lo, hi, tolerance, verbose):
        self.z0, self.model, self.lo, self.hi = z0, model, lo, hi
        self.zr, self.Q, self.ur, self.R = cost.expanded(N)
        self.N, self.n, self.m = N, cost.n, cost.m
        self.tolerance, self.verbose = tolerance, verbose
        self._linearized = (None, None, None)  # (Z, U, (A, B)) of the last call

    def total(self, Z, U):
        return QuadraticCost._total(Z - self.zr, self.Q, U - self.ur, self.R)

    def gradients(self, Z, U):
        return (2 * np.einsum("nij,nj->ni", self.Q, Z - self.zr), 2 * np.einsum("nij,nj->ni", self.R, U - self.ur))

    def linearize(self, Z, U):
        """``A (N, n, n)``, ``B (N, n, m)`` along ``(Z, U)``; the last result is reused while the solver
        stays at the same iterate (a rejected step), since iterates are new arrays, never changed in place."""
        Z_last, U_last, AB = self._linearized
        if Z is Z_last and U is U_last:
            return AB
        A, B = self.model.linearize(Z[:-1].T, U.T)
        if not (np.isfinite(A).all() and np.isfinite(B).all()):
            raise ValueError("model.linearize returned non-finite Jacobians along the trajectory")
        self._linearized = (Z, U, (A, B))
        return A, B

    def backward(self, Z, U, reg):
        """The Riccati pass of :func:`lqr.finite_horizon_lqr` around ``(Z, U)``; None if ``mu`` explodes."""
        A, B = self.linearize(Z, U)
        qz, ru = self.gradients(Z, U)
        k_lo = k_hi = None
        if self.lo is not None:
            k_lo, k_hi = self.lo - U, self.hi - U
        while True:
            try:
                return lqr.finite_horizon_lqr(A, B, 2 * self.Q, 2 * self.R, q=qz, r=ru, regularization=reg.mu,
                                              k_lower=k_lo, k_upper=k_hi, check=False)
            except lqr.NotPositiveDefiniteError:
                if not reg.increase():
                    return None

    def small(self, change, J):
        """The shared stopping test: a change below ``tolerance`` relative to J."""
        return change < self.tolerance * max(J, 1.0)

    def row(self, *cells):
        if self.verbose:
            print(" ".join(cells))


def solve(z0, u_init, cost, model=QUADROTOR, max_iterations=500, tolerance=1e-10, verbose=False,
          u_min=None, u_max=None, method="auto", z_init=None):
    """Minimize ``cost`` over the controls (see the module docstring).

    Parameters
    ----------
    z0 : (n,) initial state.
    u_init : (m, N) initial guess of the controls (e.g. :func:`hover_guess`).
    cost : QuadraticCost
    model : Model, default the quadrotor's Euler step and its exact derivatives.
    max_iterations : int, iterations (backward passes or Newton steps) at most.
    tolerance : float, relative cost change (and expected reduction) to stop at.
    verbose : bool, print one table row per iteration.
    u_min, u_max : None, scalar or (m,), control bounds (control-limited DDP, ``method="ilqr"``).
    method : ``"ilqr"`` (the course's algorithm), ``"sqp"`` (the same Newton problem by
        multiple shooting, one banded solve per step) or ``"auto"`` (default: ``"sqp"``
        when the problem has no bounds and the model provides ``step_batch`` and
        ``second_order``, else ``"ilqr"``; with bounds and such a model, ``"sqp"`` first
        solves the unbounded problem and its optimum, clipped, starts the bounded
        ``"ilqr"``, and ``iterations`` counts both).
    z_init : (n, N+1), optional state guess for ``"sqp"``; default :func:`state_guess`
        (through the cost's waypoints).  ``"ilqr"`` always starts from the rollout of ``u_init``.

    Returns
    -------
    ILQRResult
        For both methods ``z`` is the rollout of ``u`` from ``z0`` and ``K, k`` come from one
        Riccati pass around it, so ``policy`` behaves the same.
    """
    if not isinstance(cost, QuadraticCost):
        raise ValueError(f"cost must be a QuadraticCost, got {type(cost).__name__}")
    n, m = cost.n, cost.m
    z0 = quadrotor.as_array(z0, "z0", (n,))
    U = quadrotor.as_array(u_init, "u_init", (m, None)).T.copy()
    N = U.shape[0]
    if N < 1:
        raise ValueError("u_init must have at least one step")
    cost.expanded(N)
    max_iterations = quadrotor.as_count(max_iterations, "max_iterations", 0)
    if not (np.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance must be a positive number, got {tolerance}")
    lo, hi = _bounds(u_min, u_max, m)
    sqp_ready = model.step_batch is not None and model.second_order is not None
    if method not in ("auto", "ilqr", "sqp"):
        raise ValueError(f"method must be 'auto', 'ilqr' or 'sqp', got {method!r}")
    if method == "sqp" and (lo is not None or not sqp_ready):
        raise ValueError("method 'sqp' needs a problem without bounds and a model with step_batch and second_order")
    started = time.perf_counter()
    warm_iterations = 0
    if method == "auto" and lo is not None and sqp_ready and z_init is None:
        # Continuation: the unbounded optimum, clipped to the box, starts the bounded
        # iLQR.  From the hover guess control-limited iLQR stalls in a poor local
        # optimum on the flip (J = 6775.6 against 3310.9 from here, the optimum
        # IPOPT finds from a guess through the waypoints).
        free = solve(z0, U.T, cost, model, max_iterations, tolerance, method="sqp")
        U, warm_iterations = free.u.T.copy(), free.iterations
    if method == "auto":
        method = "ilqr" if lo is not None or not sqp_ready else "sqp"
    if lo is not None:
        U = np.clip(U, lo, hi)
    problem = _Problem(z0, cost, N, model, lo, hi, tolerance, verbose)

    if method == "sqp":
        Z = state_guess(cost, z0, N).T if z_init is None else quadrotor.as_array(z_init, "z_init", (n, N + 1)).T
        Z = Z.copy()
        Z[0] = z0
        U, costs, history, iteration, converged, reason = _sqp(problem, Z, U, max_iterations)
        Z, U = _open_loop(model.step, z0, U)
        if Z is None:
            raise ValueError("the rollout of the solution overflows")
        sol = None
    else:
        Z, U, costs, history, iteration, converged, reason, sol = _ilqr(problem, U, max_iterations)
    iteration += warm_iterations
    J = problem.total(Z, U)
    if sol is None:
        sol = problem.backward(Z, U, _Regularization())
    elapsed = time.perf_counter() - started
    if verbose:
        print(f"stopped after {iteration} iterations ({elapsed:.3f} s): {reason}; J = {J:.6f}")
    K = np.zeros((N, m, n)) if sol is None else sol.K
    k = np.zeros((N, m)) if sol is None else sol.k
    return ILQRResult(Z.T.copy(), U.T.copy(), K, k, J, costs, iteration, converged, reason,
                      lo, hi, elapsed, history, method)


def _ilqr(problem, U, max_iterations):
    """iLQR iterations from the rollout of ``U``: returns the trajectory, the history and why it stopped."""
    N, n, m = problem.N, problem.n, problem.m
    step, lo, hi = problem.model.step, problem.lo, problem.hi
    Z, U = _open_loop(step, problem.z0, U)
    if Z is None:
        raise ValueError("the rollout of u_init overflows: give a better initial guess")
    J = problem.total(Z, U)
    if not np.isfinite(J):
        raise ValueError("the cost of the rollout of u_init is not finite: give a better initial guess")
    costs, history = [J], []
    reg = _Regularization()
    reason, converged = "maximum iterations reached", False
    problem.row(f"{'iter':>4} {'cost':>14} {'actual':>11} {'expected':>11} {'alpha':>8} {'reg':>8}")
    problem.row(f"{0:>4} {J:14.6f}")
    sol, at_current = None, False
    iteration = 0
    while iteration < max_iterations:
        iteration += 1
        sol = problem.backward(Z, U, reg)
        at_current = True
        if sol is None:
            reason = "regularization above 1e10"
            break
        d1, d2 = sol.expected
        if problem.small(-(d1 + d2), J) and reg.mu == 0.0:
            reason, converged = "expected reduction below tolerance", True
            problem.row(f"{iteration:>4} {J:14.6f} {'-':>11} {-(d1 + d2):11.3e} {'-':>8} {reg.mu:8.1e}")
            break
        accepted = False
        for alpha in _ALPHAS:
            Zn, Un = _forward(step, problem.z0, Z, U, sol.K, sol.k, alpha, lo, hi)
            if Zn is None:
                continue
            Jn = problem.total(Zn, Un)
            expected = -(alpha * d1 + alpha**2 * d2)
            actual = J - Jn
            if actual > 0 and actual >= _ACCEPT * expected:
                accepted = True
                break
        if not accepted:
            history.append(IterationRecord(iteration, J, 0.0, -(d1 + d2), 0.0, reg.mu))
            problem.row(f"{iteration:>4} {J:14.6f} {'rejected':>11} {-(d1 + d2):11.3e} {'-':>8} {reg.mu:8.1e}")
            if not reg.increase():
                reason = "regularization above 1e10"
                break
            continue
        Z, U, J = Zn, Un, Jn
        at_current = False
        costs.append(J)
        history.append(IterationRecord(iteration, J, actual, expected, alpha, reg.mu))
        problem.row(f"{iteration:>4} {J:14.6f} {actual:11.3e} {expected:11.3e} {alpha:8.4f} {reg.mu:8.1e}")
        reg.decrease()
        if problem.small(actual, J):
            reason, converged = "cost change below tolerance", True
            break
    return Z, U, costs, history, iteration, converged, reason, (sol if at_current else None)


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


# ---------------------------------------------------------------------------
# receding-horizon control
# ---------------------------------------------------------------------------
def shift_controls(u, steps, length, fill=None):
    """Warm start of a re-plan: the controls ``u (m, L)`` advanced by ``steps``, as ``(m, length)``.

    Returns ``u[:, steps:steps + length]``, padded at the tail with ``fill``
    (default ``quadrotor.U_HOVER``) where the old plan runs out.  Hover is the
    neutral guess: the robot's own equilibrium thrust, the same guess the
    offline solve starts from, and no random values enter the loop.
    """
    u = quadrotor.as_array(u, "u", (None, None))
    steps = quadrotor.as_count(steps, "steps", 0)
    length = quadrotor.as_count(length, "length", 1)
    fill = quadrotor.U_HOVER if fill is None else fill
    fill = quadrotor.as_array(fill, "fill", (u.shape[0],))
    out = np.empty((u.shape[0], length))
    kept = u[:, steps:steps + length]
    out[:, :kept.shape[1]] = kept
    out[:, kept.shape[1]:] = fill[:, None]
    return out


def _closed_loop_guess(step, z, plan, steps, length, lo, hi):
    """Controls ``(m, length)`` and states ``(n, length+1)`` of the previous plan's feedback law
    run from the measured state ``z``.

    ``u_n = u_{steps+n} + K_{steps+n} (z_n - z_{steps+n})`` along the model,
    past the end of the plan hover thrust without feedback (the controls of
    :func:`shift_controls`, gains padded with zeros), clamped to ``lo, hi``.
    Replaying the shifted controls open loop from a pushed state drifts away
    within a second or two (Part 4 of the notebook: hundreds of metres over
    10 s), a start iLQR cannot repair in one or two iterations; the feedback
    rollout is the trajectory the fixed-gain policy would fly from here, so
    the re-plan starts from the fixed-gain behaviour and can only improve on
    it (iLQR accepts descent steps only).  Falls back to the open-loop shift
    if the rollout overflows.
    """
    U = shift_controls(plan.u, steps, length).T
    kept = max(0, min(length, plan.u.shape[1] - steps))
    n, m = np.size(z), U.shape[1]
    Zp = np.zeros((length + 1, n))
    Kp = np.zeros((length, m, n))
    Zp[:kept], Kp[:kept] = plan.z[:, steps:steps + kept].T, plan.K[steps:steps + kept]
    Z, U = _forward(step, np.array(z, dtype=float), Zp, U, Kp, np.zeros((length, m)), 0.0, lo, hi)
    if Z is None:
        return shift_controls(plan.u, steps, length), None
    return U.T.copy(), Z.T.copy()


class MPCController:
    """Receding-horizon iLQR controller ``controller(z, i) -> u`` for :func:`quadrotor.simulate`.

    Built by :func:`mpc_controller` (see there for the parameters).  State
    kept per instance, nothing shared between instances:

    * ``plan``: the last :class:`ILQRResult` (indices relative to ``plan_start``);
    * ``plan_start``: the step of the cost at which it was solved;
    * ``solve_times``: seconds spent in every call (re-plan or not), in call order;
    * ``replan_steps``: the steps at which a solve ran; ``iterations``: its backward passes.

    ``reset()`` forgets the plan and the timings (to start another run).
    """

    def __init__(self, cost, horizon, replan_every, max_iterations, u_init, first_iterations, solve_options):
        self.cost = cost
        self.horizon = horizon
        self.replan_every = replan_every
        self.max_iterations = max_iterations
        self.first_iterations = first_iterations
        self.u_init = None if u_init is None else u_init.copy()
        self.solve_options = dict(solve_options)
        # A given plan is refined by iLQR from its own rollout; without one the default
        # solve (an unbounded warm start first, with bounds) builds the first plan.
        self.first_method = self.solve_options.pop("method", "ilqr" if u_init is not None else None)
        self.replan_method = "ilqr" if self.first_method is None else self.first_method
        self._model = self.solve_options.get("model", QUADROTOR)
        self._lo, self._hi = _bounds(self.solve_options.get("u_min"), self.solve_options.get("u_max"), cost.m)
        self.reset()

    def reset(self):
        """Forget the plan and the statistics."""
        self.plan = None
        self.plan_start = None
        self.solve_times = []
        self.replan_steps = []
        self.iterations = []

    def _stop(self, i):
        N = self.cost.horizon_length
        if self.horizon is None:
            return N
        return i + self.horizon if N is None else min(i + self.horizon, N)

    def __call__(self, z, i):
        started = time.perf_counter()
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
            raise ValueError(f"i must be an integer step index, got {i!r}")
        i = int(i)
        N = self.cost.horizon_length
        if i < 0 or (N is not None and i >= N):
            raise ValueError(f"i = {i} is outside the cost's horizon 0..{'inf' if N is None else N - 1}")
        z = quadrotor.as_array(z, "z", (self.cost.n,))
        if self.plan is not None and i < self.plan_start:
            raise ValueError(f"i = {i} is before the current plan's start {self.plan_start}: a controller "
                             "follows one run forward in time; call reset() or build a new one with mpc_controller")
        if self.plan is None:
            stop = self._stop(i)
            if self.u_init is None:
                guess, states = hover_guess(stop - i), None
            else:
                guess = shift_controls(self.u_init, i, stop - i)
                states = _rollout(self._model.step, z, guess)
            self._solve(z, i, stop, guess, states, self.first_iterations, self.first_method)
        elif i - self.plan_start >= self.replan_every:
            stop = self._stop(i)
            guess, states = _closed_loop_guess(self._model.step, z, self.plan, i - self.plan_start, stop - i,
                                               self._lo, self._hi)
            self._solve(z, i, stop, guess, states, self.max_iterations, self.replan_method)
        u = self.plan.policy(z, i - self.plan_start)
        self.solve_times.append(time.perf_counter() - started)
        return u

    def _solve(self, z, i, stop, guess, states, iterations, method):
        options = dict(self.solve_options, max_iterations=iterations, z_init=states)
        if method is not None:
            options["method"] = method
        self.plan = solve(z, guess, self.cost.window(i, stop), **options)
        self.plan_start = i
        self.replan_steps.append(i)
        self.iterations.append(self.plan.iterations)


def _rollout(step, z0, u):
    """States ``(n, L+1)`` of the controls ``u (m, L)`` from ``z0``; None if they overflow."""
    Z, _ = _open_loop(step, np.array(z0, dtype=float), u.T.copy())
    return None if Z is None else Z.T.copy()


def mpc_controller(cost, horizon=None, replan_every=1, max_iterations=1, u_init=None, first_iterations=500,
                   **solve_options):
    """A fresh receding-horizon (MPC) iLQR controller ``controller(z, i)`` for :func:`quadrotor.simulate`.

    ``i`` indexes the cost's (time-varying) reference.  The controller

    1. on its first call, at step ``i``, solves the window ``[i, stop)`` of
       ``cost`` (:meth:`QuadraticCost.window`) from the measured ``z``,
       starting from ``u_init`` (advanced to step ``i``, padded with hover)
       or, without it, from the hover guess, with up to ``first_iterations``
       iterations (default: to convergence);
    2. every ``replan_every`` steps re-solves the window ``[i, stop)`` from
       the measured state with at most ``max_iterations`` iLQR iterations,
       warm-started by the previous plan shifted by the elapsed steps (run
       with its feedback gains from the measured state, the tail padded with
       hover thrust: :func:`shift_controls`, :func:`_closed_loop_guess`);
    3. at every step applies the current plan's feedback law
       ``u_n + K_n (z - z_n)`` (clamped to ``u_min``/``u_max`` if given).

    ``stop = min(i + horizon, N)``; ``horizon=None`` means to the end of the
    cost (shrinking horizon).  The flip needs the latter, or a horizon that
    reaches the waypoint and the final state: a window's terminal weight is
    the cost's running weight at ``stop``, which for the flip does not look
    at the position at all, so a short window cannot see where to go.

    Why few iterations per re-plan: the previous plan is already optimal
    except for what the pushes changed since, so one Gauss-Newton step from
    the shifted plan recovers most of the improvement (a re-plan is then the
    feedback rollout of the warm start, the solver's own rollout of it, two
    backward passes -- the step, and the gains around the new plan -- and a
    line search: ~50 us per step of the window in Python), while
    ``replan_every > 1`` spreads that cost over several control steps, during
    which the plan's own gains correct the error.

    Solver: re-plans use ``method="ilqr"`` (its rollout is the feedback warm
    start, and each accepted step lowers the cost, so a capped re-plan is
    never worse than flying the old gains); the first solve uses
    :func:`solve`'s default method, from the rollout of ``u_init`` if given.
    A ``method`` in ``solve_options`` applies to every solve.

    Parameters
    ----------
    cost : QuadraticCost.  With only constant arguments (no horizon) ``horizon`` is required.
    horizon : None or int >= 1, steps per window.
    replan_every : int >= 1, control steps between re-plans (at most ``horizon``).
    max_iterations : int >= 0, iLQR iterations per re-plan (0: re-linearize only,
        i.e. new gains around the feedback rollout of the old plan).
    u_init : None or (m, L), controls indexed like the cost (e.g. an offline
        solution), the first warm start; missing steps are hover.
    first_iterations : int >= 0, iterations of the first solve.
    **solve_options : passed to :func:`solve` (``model``, ``tolerance``, ``u_min``, ``u_max``, ...).

    Returns
    -------
    MPCController, with ``solve_times``, ``replan_steps``, ``iterations``, ``plan``.

    Raises
    ------
    ValueError
        Bad ``cost``, ``horizon``, ``replan_every``, ``max_iterations``,
        ``first_iterations``, ``u_init`` or bounds, or ``z0``/``z_init`` among
        the solve options; when called, ``i`` outside ``0..N-1`` (or before
        the current plan).
    """
    if not isinstance(cost, QuadraticCost):
        raise ValueError(f"cost must be a QuadraticCost, got {type(cost).__name__}")
    if horizon is None:
        if cost.horizon_length is None:
            raise ValueError("horizon must be given for a cost without a horizon (all arguments constant)")
    else:
        horizon = quadrotor.as_count(horizon, "horizon", 1)
    replan_every = quadrotor.as_count(replan_every, "replan_every", 1)
    if horizon is not None and replan_every > horizon:
        raise ValueError(f"replan_every ({replan_every}) must not exceed horizon ({horizon}): "
                         "the plan would run out between re-plans")
    max_iterations = quadrotor.as_count(max_iterations, "max_iterations", 0)
    first_iterations = quadrotor.as_count(first_iterations, "first_iterations", 0)
    for key in ("z0", "z_init"):
        if key in solve_options:
            raise ValueError(f"{key} is not a solve option of mpc_controller (the controller sets it)")
    if u_init is not None:
        u_init = quadrotor.as_array(u_init, "u_init", (cost.m, None))
    _bounds(solve_options.get("u_min"), solve_options.get("u_max"), cost.m)  # fail early
    return MPCController(cost, horizon, replan_every, max_iterations, u_init, first_iterations, solve_options)


# ---------------------------------------------------------------------------
# robustness study
# ---------------------------------------------------------------------------
class SuccessCheck(NamedTuple):
    """A success criterion at one step of a run.

    ``step``: index into the simulated states;  ``target (6,)``;  the run
    passes when the distance in (x, y) is at most ``position_tol`` (m),
    ``|theta - theta_target|`` at most ``angle_tol`` (rad, not wrapped: the
    flip must end at 2 pi, turned once) and, unless ``velocity_tol`` is None,
    each of ``|vx - vx_target|``, ``|vy - vy_target|`` (m/s) and
    ``|omega - omega_target|`` (rad/s) at most ``velocity_tol``.
    """

    name: str
    step: int
    target: np.ndarray
    position_tol: float
    angle_tol: float
    velocity_tol: Optional[float] = None


def task_checks(cost, waypoints=None, position_tol=0.1, angle_tol=0.1, velocity_tol=0.1):
    """Success checks of a benchmark task, read from its cost.

    One check ``"waypoint"`` (``"waypoint <n>"`` if several) per waypoint step
    (default: the spec's ``n_waypoint``, 500) against ``z_ref[:, n]``, on
    position and angle only (the tasks put no weight on the velocities
    there), and ``"final"`` at ``N`` against ``z_ref[:, N]``, on position,
    angle and velocities.  Tolerances default to 10 cm, 0.1 rad, 0.1 m/s and rad/s.
    """
    if not isinstance(cost, QuadraticCost) or cost.horizon_length is None or cost.z_ref.ndim != 2:
        raise ValueError("cost must be a QuadraticCost with a time-varying z_ref (a task with a horizon)")
    N = cost.horizon_length
    waypoints = [load_spec()["n_waypoint"]] if waypoints is None else list(waypoints)
    for n in waypoints:
        if quadrotor.as_count(n, "waypoints", 0) >= N:
            raise ValueError(f"waypoints must lie in 0..{N - 1}, got {n}")
    for name, tol in (("position_tol", position_tol), ("angle_tol", angle_tol), ("velocity_tol", velocity_tol)):
        if not (isinstance(tol, (int, float, np.floating, np.integer)) and not isinstance(tol, bool)
                and np.isfinite(tol) and tol > 0):
            raise ValueError(f"{name} must be a positive number, got {tol!r}")
    checks = [SuccessCheck("waypoint" if len(waypoints) == 1 else f"waypoint {n}", int(n),
                           cost.z_ref[:, n].copy(), float(position_tol), float(angle_tol), None)
              for n in waypoints]
    checks.append(SuccessCheck("final", N, cost.z_ref[:, N].copy(), float(position_tol), float(angle_tol),
                               float(velocity_tol)))
    return checks


def _statistics(values):
    """``median``, ``p90`` (numpy's default linear interpolation) and ``max`` of a sample."""
    values = np.asarray(values, dtype=float)
    return {"median": float(np.median(values)), "p90": float(np.percentile(values, 90)),
            "max": float(values.max())}


@dataclass
class RobustnessResult:
    """Outcome of :func:`robustness_study`; arrays have one entry per seed.

    ``success``: every check passed;  ``passed[name]``: that check passed;
    ``errors[name]``: dict of ``position`` (m), ``angle`` (rad) and, where
    checked, ``velocity`` (largest of the three, m/s or rad/s) errors;
    ``step_times``: seconds per control step, every call of every run
    (``(seeds, N)``);  ``u_min``/``u_max``: the smallest and largest thrust
    of each run (N);  ``replans``: re-plans per run (None for a controller
    without ``replan_steps``);  ``trajectories``: ``(t, z, u)`` of every run
    if the study kept them, else None.
    """

    seeds: list
    checks: list
    success: np.ndarray
    passed: dict
    errors: dict
    step_times: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    replans: Optional[np.ndarray] = None
    trajectories: Optional[list] = field(default=None, repr=False)

    @property
    def success_rate(self):
        return float(np.mean(self.success))

    @property
    def error_statistics(self):
        """``{check: {metric: {"median", "p90", "max"}}}``."""
        return {name: {metric: _statistics(v) for metric, v in errs.items()} for name, errs in self.errors.items()}

    @property
    def mean_step_time(self):
        """Seconds per control step: all time spent in the controller / all control steps."""
        return float(self.step_times.mean())

    @property
    def worst_step_time(self):
        """Seconds of the slowest single controller call."""
        return float(self.step_times.max())

    def summary(self):
        """JSON-ready dict of the rates, error statistics and timings (ms)."""
        out = {
            "seeds": len(self.seeds),
            "success_rate": self.success_rate,
            "passed": {name: float(np.mean(p)) for name, p in self.passed.items()},
            "failed_seeds": [int(s) for s, ok in zip(self.seeds, self.success) if not ok],
            "errors": self.error_statistics,
            "mean_ms_per_step": 1e3 * self.mean_step_time,
            "worst_ms_per_call": 1e3 * self.worst_step_time,
            "thrust_range_N": [float(self.u_min.min()), float(self.u_max.max())],
        }
        if self.replans is not None:
            out["mean_replans_per_run"] = float(np.mean(self.replans))
        return out


def robustness_study(make_controller, seeds, checks, z0=None, horizon_length=None, disturbance=True,
                     keep_trajectories=False):
    """Run a controller over many disturbance seeds and score it against ``checks``.

    For each seed ``s``: ``quadrotor.simulate(z0, make_controller(), N,
    disturbance=disturbance, seed=s)`` with a fresh controller (a stateful
    MPC controller must not carry one run's plan into the next), every call
    timed; then each :class:`SuccessCheck` is evaluated on the states.

    Parameters
    ----------
    make_controller : callable ``() -> controller(z, i)``.
    seeds : iterable of ints (at least one).
    checks : list of :class:`SuccessCheck` (e.g. :func:`task_checks`).
    z0 : (6,), default the origin at rest.
    horizon_length : int, default the largest check step.
    disturbance : bool, passed to ``simulate`` (False: every seed gives the same run).
    keep_trajectories : bool, keep ``(t, z, u)`` of every run in ``result.trajectories``.

    Returns
    -------
    RobustnessResult
    """
    if not callable(make_controller):
        raise ValueError("make_controller must be callable as make_controller() -> controller(z, i)")
    seeds = list(seeds)
    if not seeds:
        raise ValueError("seeds must contain at least one seed")
    checks = list(checks)
    if not checks or not all(isinstance(c, SuccessCheck) for c in checks):
        raise ValueError("checks must be a non-empty list of SuccessCheck")
    z0 = np.zeros(quadrotor.NUMBER_STATES) if z0 is None else quadrotor.as_array(z0, "z0", (quadrotor.NUMBER_STATES,))
    for c in checks:
        quadrotor.as_count(c.step, f"step of check {c.name!r}", 0)
    N = quadrotor.as_count(max(c.step for c in checks) if horizon_length is None else horizon_length,
                           "horizon_length", 1)
    if any(not 0 <= c.step <= N for c in checks):
        raise ValueError(f"every check step must lie in 0..horizon_length ({N})")
    if len({c.name for c in checks}) != len(checks):
        raise ValueError("check names must be distinct")
    checks = [c._replace(target=quadrotor.as_array(c.target, f"target of check {c.name!r}", (quadrotor.NUMBER_STATES,)))
              for c in checks]

    errors = {c.name: {"position": [], "angle": []} | ({} if c.velocity_tol is None else {"velocity": []})
              for c in checks}
    passed = {c.name: [] for c in checks}
    times, lows, highs, replans, trajectories = [], [], [], [], []
    for seed in seeds:
        controller = make_controller()
        if not callable(controller):
            raise ValueError("make_controller() must return a callable controller(z, i)")
        run_times = []

        def timed(z, i, controller=controller, run_times=run_times):
            started = time.perf_counter()
            u = controller(z, i)
            run_times.append(time.perf_counter() - started)
            return u

        t, z, u = quadrotor.simulate(z0, timed, N, disturbance=disturbance, seed=seed)
        if keep_trajectories:
            trajectories.append((t, z, u))
        times.append(run_times)
        lows.append(u.min())
        highs.append(u.max())
        steps = getattr(controller, "replan_steps", None)
        replans.append(None if steps is None else len(steps))
        for c in checks:
            zn = z[:, c.step]
            e_pos = math.hypot(zn[0] - c.target[0], zn[2] - c.target[2])
            e_ang = abs(zn[4] - c.target[4])
            ok = e_pos <= c.position_tol and e_ang <= c.angle_tol
            errors[c.name]["position"].append(e_pos)
            errors[c.name]["angle"].append(e_ang)
            if c.velocity_tol is not None:
                e_vel = float(np.abs(zn[1::2] - c.target[1::2]).max())
                errors[c.name]["velocity"].append(e_vel)
                ok = ok and e_vel <= c.velocity_tol
            passed[c.name].append(ok)
    passed = {name: np.array(p, dtype=bool) for name, p in passed.items()}
    success = np.logical_and.reduce([passed[c.name] for c in checks])
    errors = {name: {k: np.array(v) for k, v in errs.items()} for name, errs in errors.items()}
    return RobustnessResult(seeds, checks, success, passed, errors, np.array(times), np.array(lows),
                            np.array(highs), None if None in replans else np.array(replans),
                            trajectories if keep_trajectories else None)
