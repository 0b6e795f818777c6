"""The optimal control problem every solver of this project shares.

Problem (``N`` steps, ``n`` states, ``m`` controls)::

    minimize_u  J = sum_{n<N} (z_n - zref_n)'Q_n (z_n - zref_n) + (u_n - uref_n)'R_n (u_n - uref_n)
                    + (z_N - zref_N)'Q_N (z_N - zref_N)                       (no factor 1/2)
    subject to  z_{n+1} = F(z_n, u_n),   z_0 given,
                u_min <= u_n <= u_max (n < N),   z_min <= z_n <= z_max (1 <= n <= N), optionally.

This module holds what the solvers (:mod:`ilqr`, :mod:`sqp`) and the
receding-horizon controller (:mod:`mpc`) have in common: the discrete
:class:`Model`, the :class:`QuadraticCost`, initial guesses, the result
type and its iteration record, the bound checks, the regularization schedule
and line-search constants, the closed-loop rollout, and :class:`Problem`
(the data of one solve, its derivatives and the Riccati pass around a
trajectory).

Sign convention: ``u = u_n + K_n (z - z_n)`` around a solution (``policy``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, NamedTuple, Optional

import numpy as np

import lqr
import quadrotor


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


#: The course robot (``quadrotor.model()``): the module's step, Jacobians, batch step and
#: curvature with the course constants; ``quadrotor.model(mass=...)`` gives another robot.
QUADROTOR = quadrotor.model()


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
        # two contractions: numpy's three-operand einsum takes twice as long (measured, N = 1000)
        return float(np.einsum("ni,ni->", dz, np.einsum("nij,nj->ni", Q, dz))
                     + np.einsum("ni,ni->", du, np.einsum("nij,nj->ni", R, du)))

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


def hover_guess(horizon_length, model=None):
    """Initial guess ``u (2, N)``: hover thrust at every step.

    ``model``: None (the course robot, ``quadrotor.U_HOVER``) or a model with
    ``u_hover (m,)`` such as ``quadrotor.model(...)``, whose hover thrust is
    used (then the guess is ``(m, N)``).
    """
    N = quadrotor.as_count(horizon_length, "horizon_length", 0)
    if model is None:
        u_hover = quadrotor.U_HOVER
    else:
        if not hasattr(model, "u_hover"):
            raise ValueError(f"model must have u_hover (e.g. quadrotor.model(...)), got {type(model).__name__}")
        u_hover = quadrotor.as_array(model.u_hover, "model.u_hover", (None,))
    return np.tile(u_hover[:, None], (1, N))


def state_guess(cost, z0, horizon_length, dt=None, model=None):
    """States ``(n, N+1)`` interpolated through the cost's waypoints, for multiple shooting.

    The knots are ``z0`` at n = 0, ``z_ref`` at every step whose weight
    ``trace(Q_n)`` exceeds ten times the median (the waypoints; ``N`` always
    counts as one).  Positions and angles (even state indices: x, y, theta)
    are interpolated linearly in time between the knots; velocities (odd
    indices) are their forward differences (the last one repeated), so the
    guess is consistent in its kinematics and only its dynamics are off.  Made for the quadrotor's state
    layout; for other models pass ``z_init`` to :func:`solve`.

    The differences are divided by the time step: ``dt`` if given, else
    ``model.dt`` if the model has one (``quadrotor.model(...)``), else the
    course's ``quadrotor.DELTA_T``.  A ``dt`` that disagrees with ``model.dt``
    raises ``ValueError``.
    """
    N = horizon_length
    model_dt = getattr(model, "dt", None)
    if dt is None:
        dt = quadrotor.DELTA_T if model_dt is None else model_dt
    dt = quadrotor.as_positive(dt, "dt")
    if model_dt is not None and dt != model_dt:
        raise ValueError(f"dt ({dt}) disagrees with model.dt ({model_dt})")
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
            Z[:-1, j + 1] = np.diff(Z[:, j]) / dt
            Z[-1, j + 1] = Z[-2, j + 1]
    Z[0] = z0
    return Z.T



# ---------------------------------------------------------------------------
# result, schedules and shared numerics
# ---------------------------------------------------------------------------
class IterationRecord(NamedTuple):
    """One row of the verbose table: ``alpha == 0`` marks a rejected step.

    ``cost``: J at the iterate after the step;  ``actual``/``expected``: the
    reduction of the merit (iLQR: J) and its model prediction;  ``alpha``: the
    step size;  ``regularization``: the damping ``mu`` of the step;
    ``violation``: constraint violation of the iterate, the largest dynamics
    defect ``|F(z_n, u_n) - z_{n+1}|`` or bound violation;  ``stationarity``:
    the scaled KKT residual (the gradient of the Lagrangian; NaN where not
    computed);  ``barrier``: the barrier parameter (0 without bounds).
    """

    iteration: int
    cost: float
    actual: float
    expected: float
    alpha: float
    regularization: float
    violation: float = 0.0
    stationarity: float = float("nan")
    barrier: float = 0.0


@dataclass
class ILQRResult:
    """Outcome of :func:`solve`.

    z (n, N+1), u (m, N): the trajectory;  K (N, m, n), k (N, m): gains of the
    last backward pass, taken around ``(z, u)`` (computed on first use of ``K``,
    ``k`` or ``policy`` where the solver did not need them: one Riccati pass,
    about 9 ms at N = 1000);  cost: J(z, u);  costs: J
    after the initial rollout and after every accepted iteration;
    iterations: backward passes (or Newton steps) done;  converged, reason: why it stopped;
    method: ``"ilqr"`` or ``"sqp"``.  (With ``"sqp"`` the iterates are not
    dynamically consistent until convergence, so ``costs`` need not decrease.)
    cost_iterations: the iteration number of each entry of ``costs``.
    history: one :class:`IterationRecord` per backward pass that reached the line search.
    """

    z: np.ndarray
    u: np.ndarray
    gains: Callable = field(repr=False)  # () -> (K, k)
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
    def K(self):
        return self._gains()[0]

    @property
    def k(self):
        return self._gains()[1]

    def _gains(self):
        if self._cached_gains is None:
            self._cached_gains = self.gains()
        return self._cached_gains

    def __getstate__(self):
        """Pickled with its gains computed (the lazy closure does not pickle), e.g. for a process pool."""
        K, k = self._gains()
        state = dict(self.__dict__)
        state["gains"] = _Gains(K, k)
        return state

    @property
    def cost_iterations(self):
        return [0] + [rec.iteration for rec in self.history if rec.alpha > 0]

    def __post_init__(self):
        self._zt, self._ut = self.z.T.copy(), self.u.T.copy()  # time-major rows for the policy
        self._cached_gains = None

    def policy(self, z, i):
        """Feedback law ``u_i + K_i (z - z_i)`` (clamped to the bounds), a ``simulate`` controller."""
        u = self._ut[i] + self.K[i] @ (np.asarray(z, dtype=float) - self._zt[i])
        if self.u_min is not None:
            u = np.minimum(np.maximum(u, self.u_min[i]), self.u_max[i])
        return u


_MU_MIN, _MU_MAX, _MU_FACTOR = 1e-6, 1e10, 1.6


class _Gains(NamedTuple):
    """Computed gains as the ``gains`` callable of a result."""

    K: np.ndarray
    k: np.ndarray

    def __call__(self):
        return self.K, self.k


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


def box(lower, upper, count, steps, names=("u_min", "u_max")):
    """Per-step bounds ``(lo, hi)``, each ``(steps, count)`` time-major, or ``(None, None)`` if unbounded.

    Each of ``lower``/``upper`` is None (unbounded), a scalar, a per-component
    array ``(count,)`` or a per-step array ``(count, steps)``; ``-inf``/``inf``
    mean unbounded.  Raises ``ValueError`` naming the argument for a wrong
    shape, NaN, or ``lower >= upper`` anywhere (an interior point needs room
    between the bounds).
    """
    if lower is None and upper is None:
        return None, None
    arrays = []
    for value, name, default in ((lower, names[0], -np.inf), (upper, names[1], np.inf)):
        arr = _numbers(default if value is None else value, name)
        if arr.ndim == 0 or arr.shape == (count,):
            arr = np.broadcast_to(arr, (steps, count))
        elif arr.shape == (count, steps):
            arr = arr.T
        else:
            raise ValueError(f"{name} must be a scalar or have shape ({count},) or ({count}, {steps}), "
                             f"got {arr.shape}")
        if np.isnan(arr).any():
            raise ValueError(f"{name} contains NaN")
        arrays.append(np.ascontiguousarray(arr, dtype=float))
    lo, hi = arrays
    bad = np.argwhere(~(lo < hi))
    if bad.size:
        step, i = bad[0]
        raise ValueError(f"{names[0]} must be below {names[1]} everywhere, got {lo[step, i]} >= {hi[step, i]} "
                         f"(component {i}, step {step})")
    if np.all(lo == -np.inf) and np.all(hi == np.inf):
        return None, None
    return lo, hi


def _forward(step, z0, Z, U, K=None, k=None, alpha=0.0, lo=None, hi=None):
    """Rollout from ``z0`` with ``u = U + alpha k + K (z_new - Z)``, clipped to ``lo..hi`` if given
    (without ``K``: the open loop ``u = U + alpha k``, ``Z`` unused); time-major, ``(Zn, Un)`` or
    ``(None, None)`` on overflow."""
    N = U.shape[0]
    Zn = np.empty((N + 1, np.size(z0)))
    Un = np.empty_like(U)
    Zn[0] = x = z0
    dU = U if k is None else U + alpha * k
    with np.errstate(over="raise", invalid="raise"):
        try:
            for i in range(N):
                ui = dU[i] if K is None else dU[i] + K[i] @ (x - Z[i])
                if lo is not None:
                    ui = np.minimum(np.maximum(ui, lo[i]), hi[i])
                Un[i] = ui
                Zn[i + 1] = x = step(x, ui)
        except (FloatingPointError, ValueError, OverflowError):
            return None, None
    if not np.isfinite(Zn).all():
        return None, None
    return Zn, Un


def _open_loop(step, z0, U):
    """Rollout of the controls ``U (N, m)`` from ``z0``: ``(Z (N+1, n), U)``, or ``(None, None)`` on overflow."""
    return _forward(step, z0, None, U)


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

    def __init__(self, z0, cost, N, model, lo, hi, tolerance, verbose, z_lo=None, z_hi=None):
        self.z0, self.model, self.lo, self.hi, self.z_lo, self.z_hi = z0, model, lo, hi, z_lo, z_hi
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

    def backward(self, Z, U, reg, barrier=None):
        """The Riccati pass of :func:`lqr.finite_horizon_lqr` around ``(Z, U)``; None if ``mu`` explodes.

        Control bounds enter as in control-limited DDP (box QP on ``k``), unless
        ``barrier = (sigma_z (N+1, n), sigma_u (N, m), g_z, g_u)`` is given: the
        interior point's bound curvature and barrier gradient, added to the
        cost's (so clamped controls get near-zero gains by the barrier's weight).
        """
        A, B = self.linearize(Z, U)
        qz, ru = self.gradients(Z, U)
        Qh, Rh = 2 * self.Q, 2 * self.R
        k_lo = k_hi = None
        if barrier is not None:
            sigma_z, sigma_u, g_z, g_u = barrier
            Qh, Rh = Qh.copy(), Rh.copy()
            Qh[:, np.arange(self.n), np.arange(self.n)] += sigma_z
            Rh[:, np.arange(self.m), np.arange(self.m)] += sigma_u
            qz, ru = qz + g_z, ru + g_u
        elif self.lo is not None:
            k_lo, k_hi = self.lo - U, self.hi - U
        while True:
            try:
                return lqr.finite_horizon_lqr(A, B, Qh, Rh, q=qz, r=ru, regularization=reg.mu,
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


def plot_history(result, fig=None):
    """Cost, constraint violation and step size against the iteration, for a solve's ``result.history``.

    One panel each: J of the iterate, the constraint violation (largest
    dynamics defect or bound violation; zero is drawn at the floor of the log
    axis) with the barrier parameter where there is one, and the step size
    alpha (rejected steps at 0).  ``result``: an :class:`ILQRResult` (or its
    ``history``, a list of :class:`IterationRecord`).  Returns the Figure.
    """
    from matplotlib.figure import Figure

    history = getattr(result, "history", result)
    if not history:
        raise ValueError("result has no iteration history to plot (max_iterations=0?)")
    its = np.array([rec.iteration for rec in history])
    cost = np.array([rec.cost for rec in history])
    violation = np.array([rec.violation for rec in history])
    barrier = np.array([rec.barrier for rec in history])
    alpha = np.array([rec.alpha for rec in history])
    fig = Figure(figsize=(11, 3.4), layout="constrained") if fig is None else fig
    fig.clear()
    ax_j, ax_v, ax_a = fig.subplots(1, 3)
    ax_j.plot(its, cost, ".-")
    ax_j.set(xlabel="iteration", ylabel="J (cost units)", title="cost")
    if np.all(cost > 0) and cost.max() > 10 * cost.min():
        ax_j.set_yscale("log")
    floor = 1e-16
    ax_v.semilogy(its, np.maximum(violation, floor), ".-", label="constraint violation")
    if np.any(barrier > 0):
        ax_v.semilogy(its, np.maximum(barrier, floor), "--", label="barrier parameter mu")
    ax_v.set(xlabel="iteration", ylabel="violation [m, m/s, rad, N]", title="constraint violation")
    ax_v.legend(fontsize="small")
    ax_a.plot(its, alpha, "o", ms=4)
    ax_a.set(xlabel="iteration", ylabel="alpha (step fraction)", title="step size", ylim=(-0.05, 1.05))
    for ax in (ax_j, ax_v, ax_a):
        ax.grid(True, which="both", alpha=0.3)
    return fig
