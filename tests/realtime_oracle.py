"""The readable NumPy form of the real-time controller: the oracle the compiled one is tested against.

:class:`RealTimeController` is the algorithm of :class:`realtime.RealTimeController` written with
NumPy, call for call: the filter's methods (:class:`estimator.ExtendedKalmanFilter`), the window's
Gauss-Newton step (:class:`WindowStep`: :meth:`ocp.Problem.stage_qp` of the window, on the NumPy form
of the model (:func:`numpy_model.numpy_form`), :class:`kkt.RiccatiKKT`, :func:`numpy_model.largest_step`), the
barriers' terms (:func:`constraint_terms`, :func:`check_terms`).  It takes the same arguments as the
compiled controller and has the same records, so a test builds both from one case (:func:`controllers`)
and compares them kernel by kernel and flight by flight (``tests/test_realtime_kernels.py``,
``benchmarks/realtime.py``).  It runs any model with ``step`` and ``get_linearization``, not only a
quadrotor.
"""
from __future__ import annotations

import collections
import time

import numba
import numpy as np

from planar_quadrotor import estimator, kkt, mpc, realtime
from planar_quadrotor.checks import as_array
from planar_quadrotor.ocp import Problem

from numpy_model import largest_step, numpy_form

__all__ = ["check_terms", "constraint_terms", "controllers", "from_python", "polish", "RealTimeController",
           "WindowStep"]


def constraint_terms(constraints, start, U, Zs):
    """The gradients and curvatures (the Hessians are diagonal) of the :class:`mpc.Constraints` ``constraints``'
    barriers at the controls ``U (L, m)`` of steps ``start..start+L-1`` and the states ``Zs (L, n)`` of steps
    ``start+1..start+L`` (stage-first): ``(g_u, h_u, g_z, h_z)``, None where there are no bounds."""
    L = U.shape[0]
    g_u = h_u = g_z = h_z = None
    if constraints.u_min is not None:
        s_l, s_u = U - constraints.u_min[:, start:start + L].T, constraints.u_max[:, start:start + L].T - U
        g_u = constraints.barrier_weight * (1.0 / s_u - 1.0 / s_l)
        h_u = constraints.barrier_weight * (1.0 / s_l**2 + 1.0 / s_u**2)
    if constraints.z_min is not None:
        g_z, h_z = np.zeros(Zs.shape), np.zeros(Zs.shape)
        for bound, sign in ((constraints.z_min[:, start + 1:start + 1 + L].T, 1.0),
                            (constraints.z_max[:, start + 1:start + 1 + L].T, -1.0)):
            finite = np.isfinite(bound)
            if finite.any():
                d1, d2 = _relaxed_log(np.where(finite, sign * (Zs - bound), 1.0), constraints.relaxation)
                g_z += np.where(finite, constraints.soft_weight * sign * d1, 0.0)
                h_z += np.where(finite, constraints.soft_weight * d2, 0.0)
    return g_u, h_u, g_z, h_z


def _relaxed_log(s, delta):
    """First and second derivative of the relaxed barrier ``B(s)`` (elementwise)."""
    inside = s >= delta
    safe = np.where(inside, s, delta)
    d1 = np.where(inside, -1.0 / safe, (s - 2 * delta) / delta**2)
    d2 = np.where(inside, 1.0 / safe**2, 1.0 / delta**2)
    return d1, d2


def check_terms(barrier, z):
    """``(gradient (n,), Hessian (n, n))`` of the :class:`mpc.CheckBarrier` ``barrier`` at the state ``z (n,)``."""
    w, e = barrier.weight, z - barrier.target
    g, H = np.zeros(barrier.n), np.zeros((barrier.n, barrier.n))
    s = 1.0 - (e[0] ** 2 + e[2] ** 2) / barrier.radius**2  # the position disc
    d1, d2 = (float(v[0]) for v in _relaxed_log(np.array([s]), barrier.delta))
    ds = np.array([-2 * e[0], -2 * e[2]]) / barrier.radius**2
    xy = np.array([0, 2])
    g[xy] += w * d1 * ds
    H[np.ix_(xy, xy)] += w * (d2 * np.outer(ds, ds) - d1 * 2.0 / barrier.radius**2 * np.eye(2))
    for j, tol in barrier.sides:  # both sides of the angle (and the velocities)
        d1, d2 = _relaxed_log(np.array([1.0 - e[j] / tol, 1.0 + e[j] / tol]), barrier.delta)
        g[j] += w * (d1[1] - d1[0]) / tol
        H[j, j] += w * (d2[0] + d2[1]) / tol**2
    return g, H


class WindowStep:
    """One Gauss-Newton step of the fixed-barrier problem on the window of steps ``[start, start + L)``.

    Unknowns: the controls and the states after the first (multiple shooting, the
    measured state fixed); running cost from the task (:meth:`ocp.Problem.stage_qp`
    of the window without multipliers), the terminal term at the window's end the
    task's own (at ``N``) or the reference's cost-to-go, plus the barriers' diagonal
    curvature and gradient.  The step is one Riccati solve (:class:`kkt.RiccatiKKT`)
    of this positive definite system (no regularization loop, a fixed cost per call),
    taken in full, shortened only by the fraction-to-boundary rule for the controls.
    """

    def __init__(self, problem, constraints, lengths=(), checks=()):
        self.problem, self.constraints = problem, constraints
        self.checks = list(checks)  # CheckBarrier terms on single steps' states
        self.n, self.m, self.N = problem.n, problem.m, problem.N
        # the Riccati systems of every window length, built before the first call (offline)
        self._systems = {L: kkt.RiccatiKKT(L, self.n, self.m) for L in lengths}

    def step(self, start, Z, U, terminal, model=None):
        """Step from the window iterate ``Z (L+1, n)`` (``Z[0]`` the current state), ``U (L, m)``
        (stage-first); returns the new pair.

        ``terminal = (H (n, n), z_t (n,), g_t (n,))``: the end term's Hessian and its gradient
        ``g_t + H (z - z_t)``;  ``model``: the model to predict with (default the problem's; the
        controller passes its filter's, with the estimated model error).
        """
        n, c = self.n, self.constraints
        L = U.shape[0]
        stop = start + L
        system = self._systems.get(L)
        if system is None:
            system = self._systems[L] = kkt.RiccatiKKT(L, n, self.m)
        model = numpy_form(self.problem.model if model is None else model)
        qp = self.problem.window(start, stop, model=model).stage_qp(Z.T, U.T)
        H_t, z_t, g_t = terminal
        qp.H[L, :n, :n] = H_t
        qp.g[L, :n] = g_t + H_t @ (Z[-1] - z_t)
        for check in self.checks:  # the success checks' boxes inside the window (the current state excluded)
            k = check.step - start
            if 0 < k <= L:
                g_k, H_k = check_terms(check, Z[k])
                qp.g[k, :n] += g_k
                qp.H[k, :n, :n] += H_k
        D = np.zeros(system.shape)
        g_u, h_u, g_z, h_z = constraint_terms(c, start, U, Z[1:])
        if g_u is not None:
            qp.g[:L, n:] += g_u
            D[:L, n:] += h_u
        if g_z is not None:
            if stop < self.N:  # the cost-to-go that ends the window already holds the bound at its end
                g_z[-1], h_z[-1] = 0.0, 0.0
            qp.g[1:, :n] += g_z
            D[1:, :n] += h_z
        system.set_problem(qp.H, qp.AB, D)
        system.factorize(0.0)
        W, _ = system.step(qp.g, qp.c)
        dZ, dU = W[:, :n], W[:L, n:]
        self.largest_control_step = np.abs(dU).max()  # the full step's (before the fraction to the boundary)
        alpha = 1.0
        if c.u_min is not None:  # fraction to the boundary: the controls stay strictly inside their bounds
            alpha = min(largest_step(U - c.u_min[:, start:stop].T, dU, 0.995),
                        largest_step(c.u_max[:, start:stop].T - U, -dU, 0.995))
        return Z + alpha * dZ, U + alpha * dU


class RealTimeController:
    """Real-time iteration MPC ``controller(y, i) -> u`` (built by :func:`mpc_controller`).

    Every call does a fixed amount of work:

    1. **estimate**: the extended Kalman filter (:class:`estimator.ExtendedKalmanFilter`)
       predicts with the control that acted over the last step and updates with the
       measurement ``y`` of step ``i`` (exact when ``measurement_std`` is None; NaN
       components are missing otherwise); its disturbance states estimate the model
       error (for a quadrotor the plant's mass, inertia and rotor 2's share);
    2. **delay**: it predicts the estimate forward through the ``delay_steps`` controls
       already sent, to the step ``j = i + delay_steps`` the new control will act at;
    3. **plan**: shifts the previous window solution, puts the predicted state in front,
       takes the settings' ``iterations`` Newton steps (``push_iterations`` in the calls after
       a push) of the window problem from step ``j`` with the filter's model
       (:class:`WindowStep`), fewer once a full step changes no control by ``step_tolerance``
       (converged), and returns the window's first control.

    No call waits for a line search or a regularization loop, so no call costs more
    than its steps.  A window that fails (a non-finite step)
    falls back on the reference's feedback law, inside the thrust limits.

    Attributes
    ----------
    reference : the offline :class:`Reference`;  window_step : the :class:`WindowStep`;
    kalman_filter : the :class:`estimator.ExtendedKalmanFilter` (``.filter``);  delay_steps : int;
    settings : the :class:`RealTimeSettings`;  horizon_length : steps per window;
    call_times, cpu_times : list of float, wall and thread CPU seconds of every call;
    newton_steps : list of int, the Newton steps each call took;
    estimates, estimate_std, disturbances : ``(6, calls)``, ``(6, calls)``, ``(p, calls)``,
    the filter's state estimate (of step ``i``), its standard deviation and the
    disturbance estimate after every call;  prediction_model : the model the windows
    predict with (the filter's).  ``reset()`` forgets the window, the filter's estimates,
    the commands in flight and the records (to start another run).  ``window_start``, ``window_Z``,
    ``window_U``: the window solution kept for the next call (None: none; a test may poison it).
    """

    def __init__(self, cost, model, constraints, reference, kalman_filter, *, horizon_length, delay_steps=0,
                 checks=(), settings=mpc.DEFAULT_SETTINGS):
        self.cost, self.model, self.constraints = cost, model, constraints
        self.reference, self.horizon_length, self.settings = reference, horizon_length, settings
        self.filter, self.delay_steps = kalman_filter, delay_steps
        N = cost.horizon_length
        self._ref_z, self._ref_u = reference.z.T.copy(), reference.u.T.copy()  # stage-first rows
        self._hover = np.asarray(model.u_hover if model.u_hover is not None else self._ref_u[0], dtype=float)
        self.window_step = WindowStep(Problem(model, cost, np.zeros(cost.n)), constraints,
                                      range(1, min(horizon_length, N) + 1), checks)
        self.reset()

    def reset(self):
        """Forget the window solution, the filter's estimates, the commands in flight and the records."""
        self.window_start, self.window_Z, self.window_U = None, None, None
        self._next = None  # the step of the next call, once the first has come
        self._in_flight = collections.deque(self._hover.copy() for _ in range(self.delay_steps))
        self._acting = None  # the control acting at the step of the last call
        self._boost = 0  # calls left with the settings' push_iterations
        self.filter.reset()
        self.prediction_model = self.model
        self.call_times, self.cpu_times, self.newton_steps = [], [], []
        self._records = []

    @property
    def estimates(self):
        """The filter's state estimates ``(6, calls)`` (of the step of each call)."""
        return np.array([r[0] for r in self._records]).reshape(-1, self.cost.n).T

    @property
    def estimate_std(self):
        """Their standard deviations ``(6, calls)``."""
        return np.array([r[1] for r in self._records]).reshape(-1, self.cost.n).T

    @property
    def disturbances(self):
        """The disturbance estimates ``(p, calls)`` (``(k_T, k_R, k_2)`` for a quadrotor)."""
        return np.array([r[2] for r in self._records]).reshape(len(self._records), -1).T

    def terminal(self, stop):
        """The end term ``(H, z_t, g_t)`` of a window ending at ``stop``: the task's terminal cost at N,
        else the reference's cost-to-go."""
        if stop == self.cost.horizon_length:
            return realtime.task_terminal(self.cost)
        ref = self.reference
        return 2 * ref.P[stop], self._ref_z[stop], 2 * ref.p[stop]

    def __call__(self, y, i):
        started, cpu = time.perf_counter(), time.thread_time()
        N = self.cost.horizon_length
        i = realtime.step_index(i, N)
        y = self._measurement(y)
        z = self._estimate(y, i)
        j = i + self.delay_steps  # the step the control returned now acts at
        if j < N:
            u = self._plan(z, j)
        else:  # it would act after the task's end: keep the last command
            u = (self._in_flight[-1] if self._in_flight else self._acting).copy()
        self._in_flight.append(u)
        self._acting = self._in_flight.popleft()
        self._next = i + 1
        f = self.filter
        self._records.append((f.estimate, f.state_std, f.disturbance))
        self.cpu_times.append(time.thread_time() - cpu)
        self.call_times.append(time.perf_counter() - started)
        return u

    def _measurement(self, y):
        """``y`` checked: finite and (6,) with exact measurements, NaN allowed (missing) with noisy ones."""
        if self.filter.exact:
            return as_array(y, "z", (self.cost.n,))
        y = np.asarray(y, dtype=float)
        if y.shape != (self.cost.n,) or np.isinf(y).any():
            raise ValueError(f"z must be a measurement of shape ({self.cost.n},) (NaN: missing), got {y!r}")
        return y

    def _estimate(self, y, i):
        """Filter the measurement ``y`` of step ``i``; the estimate forecast to step ``i + delay_steps``."""
        f = self.filter
        if self._next == i:
            f.predict(self._acting)  # the control that acted over step i - 1
        elif self._next is not None:
            raise ValueError(f"i = {i} does not follow the last call ({self._next - 1}): a controller follows one "
                             "run forward in time; call reset() or build a new one")
        else:  # the first call: the filter starts at this measurement (the reference where it is missing)
            f.reset(np.where(np.isnan(y), self._ref_z[i], y))
        pushes = f.pushes
        f.update(y)
        if f.pushes > pushes:  # a push: the next calls take more Newton steps to re-plan the landing
            self._boost = self.settings.push_calls
        self.prediction_model = f.prediction_model()
        return f.forecast_through(self._in_flight)

    def _plan(self, z, j):
        """The first control of the window from step ``j`` with the state ``z`` in front."""
        N = self.cost.horizon_length
        stop = min(j + self.horizon_length, N)
        ref_z, ref_u = self._ref_z, self._ref_u
        if self.window_start is None or not self.window_start <= j < self.window_start + self.window_U.shape[0]:
            Z, U = ref_z[j:stop + 1].copy(), ref_u[j:stop].copy()  # (re)start from the reference
        else:
            k = j - self.window_start  # shift by the elapsed steps; the tail comes from the reference
            old_stop = self.window_start + self.window_U.shape[0]
            Z = np.concatenate([self.window_Z[k:], ref_z[old_stop + 1:stop + 1]])
            U = np.concatenate([self.window_U[k:], ref_u[old_stop:stop]])  # the reference is inside the bounds
        Z[0] = z
        terminal = self.terminal(stop)
        iterations = self.settings.iterations
        if self._boost:
            self._boost -= 1
            if any(j < check.step <= stop for check in self.window_step.checks):  # a stiff box in this window
                iterations = max(iterations, self.settings.push_iterations)
        self.newton_steps.append(iterations)
        try:
            with np.errstate(all="raise"):
                for step in range(iterations):
                    Z, U = self.window_step.step(j, Z, U, terminal, self.prediction_model)
                    if step + 1 < iterations and self.window_step.largest_control_step < self.settings.step_tolerance:
                        self.newton_steps[-1] = step + 1  # converged
                        break
            ok = np.isfinite(U).all() and np.isfinite(Z).all()
        except (np.linalg.LinAlgError, FloatingPointError, ValueError):
            ok = False
        if ok:
            self.window_start, self.window_Z, self.window_U = j, Z, U
            return U[0].copy()
        # never crash in flight: fall back on the reference's feedback law and restart
        fallback = ref_u[j] + self.reference.K[j] @ (z - ref_z[j])
        self.window_start = None
        return self.constraints.inside(fallback[:, None], j)[:, 0]


def controllers(cost, u_min=None, u_max=None, z_min=None, z_max=None, model=None, horizon_length=100,
                measurement_std=None, delay_steps=0, checks=None, reference=None, z0=None, settings=None):
    """The compiled controller of :func:`mpc.mpc_controller` with these arguments and this oracle on the
    same case (one reference, one set of checks, a filter each): ``(oracle, compiled)``."""
    settings = mpc.DEFAULT_SETTINGS if settings is None else settings
    if reference is None:
        reference = mpc.reference_plan(cost, z0, model, u_min, u_max, z_min, z_max, settings)
    compiled = mpc.mpc_controller(cost, u_min, u_max, z_min, z_max, model, horizon_length, measurement_std,
                                  delay_steps, checks, reference, z0, settings)
    kalman_filter = estimator.ExtendedKalmanFilter(compiled.model, 0.0 if measurement_std is None else measurement_std,
                                                   disturbance="auto" if settings.adapt else None)
    oracle = RealTimeController(cost, compiled.model, compiled.constraints, reference, kalman_filter,
                                horizon_length=compiled.horizon_length, delay_steps=compiled.delay_steps,
                                checks=compiled.checks, settings=settings)
    return oracle, compiled


def polish(cost, model, constraints, z, u, max_steps):
    """:func:`realtime.polish` with NumPy: the barrier problem over the whole horizon by up to ``max_steps``
    :class:`WindowStep` s from ``z (n, N+1)``, ``u (m, N)``, the rollout and the barriers' terms there:
    ``(z, u, G, D)``."""
    N, n, m = cost.horizon_length, cost.n, cost.m
    problem = Problem(numpy_form(model), cost, z[:, 0])
    newton = WindowStep(problem, constraints)
    Z, U = z.T.copy(), u.T.copy()
    terminal = realtime.task_terminal(cost)
    for _ in range(max_steps):
        Zn, Un = newton.step(0, Z, U, terminal)
        change = np.abs(Un - U).max()
        Z, U = Zn, Un
        if change < 1e-9 * max(1.0, np.abs(U).max()):
            break
    z, u = problem.rollout(U.T)
    g_u, h_u, g_z, h_z = constraint_terms(constraints, 0, u.T, z[:, 1:].T)
    G, D = np.zeros((N + 1, n + m)), np.zeros((N + 1, n + m))
    if g_u is not None:
        G[:N, n:], D[:N, n:] = g_u, h_u
    if g_z is not None:
        G[1:, :n], D[1:, :n] = g_z, h_z
    return z, u, G, D


def from_python(kernel):
    """``kernel`` (one of :mod:`realtime`'s, compiled without a Python wrapper) made callable from Python
    through a compiled caller."""

    @numba.njit
    def call(*arguments):
        return kernel(*arguments)

    return call
