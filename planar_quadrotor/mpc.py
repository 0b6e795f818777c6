"""Receding-horizon (MPC) control of the planar quadrotor, inside its limits and in real time.

:func:`mpc_controller` builds the controller ``controller(y, i) -> u`` for
:func:`quadrotor.simulate`: **real-time iteration** (Diehl, Bock & Schloeder
2005) on a fixed window of ``H`` steps.  Each call

1. filters the measurement ``y`` of step ``i`` with an extended Kalman filter
   (:class:`estimator.ExtendedKalmanFilter`) whose disturbance states estimate
   the model error (offset-free MPC: for the quadrotor the plant's mass,
   inertia and rotor 2's share of thrust), predicting with the thrust that
   actually acted;
2. predicts the estimate over the actuation delay through the controls already
   sent, to the step ``j = i + delay_steps`` the new control acts at;
3. shifts the previous window solution by the elapsed steps, puts that state in
   front and takes a few (default 3, more after a push) Newton steps of the window
   problem

    minimize   sum_{n=j}^{j+H-1} l_n(z_n, u_n) + V_{j+H}(z_{j+H})
               - mu sum log(u - u_min) - mu sum log(u_max - u)        (hard thrust limits)
               + w sum B(z - z_min) + w sum B(z_max - z)               (soft state bounds)
               + w_c sum_checks B(check box)                          (soft task checks)
    subject to z_{n+1} = F_d(z_n, u_n),   z_j the predicted state,

where ``l_n`` is the task's running cost, ``V`` the offline plan's cost-to-go
(one Riccati pass; the task's own terminal cost once the window reaches N),
``mu`` the controls' barrier weight, ``w`` the states' (soft) barrier weight,
``B`` the relaxed log barrier (finite everywhere, so a bound crossed by a push
never makes the problem infeasible), ``w_c`` the weight of the success checks'
boxes (:class:`CheckBarrier`) and ``F_d`` the model with the estimated
disturbance.  The step is one Riccati solve of the Gauss-Newton KKT system
(:meth:`ocp.Problem.stage_qp` of the window, :class:`kkt.RiccatiKKT`),
shortened only by the fraction-to-boundary rule, so every call costs about
the same.  The offline part, :func:`reference_plan`, solves the task with the
bounds as hard constraints (:func:`sqp.solve`, keeping a reserve of thrust)
and then the same barrier problem over the whole horizon.

The previous, re-planning iLQR controller (not real-time) is
``replanning.replanning_controller``.

Sign convention of the fallback law: ``u = u_n + K_n (z - z_n)`` around the reference.
"""
from __future__ import annotations

import collections
import dataclasses
import time
from typing import NamedTuple, Optional

import numpy as np

from . import compilation, estimator, kkt, quadrotor, realtime, sqp
from .checks import as_array, as_count, as_positive
from .ocp import Bounds, Problem, QuadraticCost, box, hover_guess, model_for

__all__ = ["DEFAULT_SETTINGS", "POLISH_STEPS", "CheckBarrier", "Constraints", "mpc_controller", "RealTimeController",
           "RealTimeSettings", "Reference", "reference_plan", "WindowStep"]

#: Full-horizon Newton steps that polish the offline plan into the controller's barrier problem (at most).
POLISH_STEPS = 40


@dataclasses.dataclass(frozen=True)
class RealTimeSettings:
    """The real-time controller's tuning, checked when made; the defaults are what
    ``benchmarks/robustness.py`` measures.  Give one to :func:`mpc_controller` and
    :func:`reference_plan` (``settings=RealTimeSettings(iterations=5)``, or
    ``settings.replace(...)`` of another).

    Newton steps:

    * ``iterations`` (int >= 1): per call;
    * ``push_iterations`` (int >= 1), ``push_calls`` (int >= 0): after a push the filter
      detects, those of the next ``push_calls`` calls whose window holds a check's step take
      ``push_iterations`` steps instead (``push_calls=0``: never).  A barrier on a check's box
      is stiff: three steps per call can leave a landing short of the box that a converged
      window meets; more steps after a push close much of that gap (and keep a heavier, noisily
      measured robot off the ground).  Each such call costs about ``push_iterations /
      iterations`` times a normal one.

    Barriers (:class:`Constraints`, :class:`CheckBarrier`):

    * ``barrier_weight`` (> 0): the controls' log barrier;
    * ``soft_weight`` (> 0), ``relaxation`` (> 0): the states' relaxed barrier and where it
      turns quadratic.  It rewards height at every step, so a heavy one keeps the flip high
      until late and lands it hard;
    * ``check_weight`` (> 0), ``check_margin`` (0 < margin <= 1), ``check_relaxation`` (> 0):
      each success check's box, keeping ``check_margin`` of each tolerance, turning quadratic
      at ``check_relaxation`` of the scaled slack.

    The filter and the plan:

    * ``adapt`` (bool): estimate the model error in flight as the filter's disturbance states
      (for a ``quadrotor.model``: the plant's mass, inertia and rotor 2's share; for other
      models an offset on the controls) and predict with it;
    * ``reserve`` (0 <= reserve < 1): the share of the thrust range between the reference
      control (hover) and each limit that the offline plan leaves unused, for the pushes (the
      controller itself may use the whole range).
    """

    iterations: int = 3
    push_iterations: int = 10
    push_calls: int = 10
    barrier_weight: float = 1e-2
    soft_weight: float = 0.3
    relaxation: float = 0.01
    check_weight: float = 10.0
    check_margin: float = 0.9
    check_relaxation: float = 0.05
    adapt: bool = True
    reserve: float = 0.3

    def __post_init__(self):
        for name, minimum in (("iterations", 1), ("push_iterations", 1), ("push_calls", 0)):
            object.__setattr__(self, name, as_count(getattr(self, name), name, minimum))
        for name in ("barrier_weight", "soft_weight", "relaxation", "check_weight", "check_relaxation"):
            object.__setattr__(self, name, as_positive(getattr(self, name), name))
        if not as_positive(self.check_margin, "check_margin") <= 1.0:
            raise ValueError(f"check_margin must lie in (0, 1], got {self.check_margin!r}")
        if not 0.0 <= as_positive(self.reserve, "reserve", allow_zero=True) < 1.0:
            raise ValueError(f"reserve must lie in [0, 1), got {self.reserve!r}")
        if not isinstance(self.adapt, (bool, np.bool_)):
            raise ValueError(f"adapt must be True or False, got {self.adapt!r}")

    def replace(self, **changes):
        """A copy with ``changes`` (checked; an unknown name raises ``TypeError``)."""
        return dataclasses.replace(self, **changes)


DEFAULT_SETTINGS = RealTimeSettings()


class Reference(NamedTuple):
    """The offline plan a real-time controller tracks (indexed like the cost).

    ``z (n, N+1)``, ``u (m, N)``: the solution of the fixed-barrier problem
    (below), strictly inside the control bounds;  ``P (N+1, n, n)``, ``p (N+1, n)``:
    its cost-to-go ``V_n(z) ~ V_n + (z - z_n)'P_n (z - z_n) + 2 p_n'(z - z_n)``
    (one Riccati pass with the barriers' curvature, :meth:`ocp.Problem.gains`);
    ``K (N, m, n)``: the gains of that pass (the fallback policy);  ``plan``: the
    hard-constrained :func:`sqp.solve` result it started from;  ``seconds``: the offline time.
    """

    z: np.ndarray
    u: np.ndarray
    P: np.ndarray
    p: np.ndarray
    K: np.ndarray
    plan: object
    seconds: float


class Constraints(NamedTuple):
    """The constraints of the real-time problem, state-first (None where unbounded).

    Controls: hard, ``u_min < u < u_max`` (``(m, N)``), the log barrier
    ``-barrier_weight (log(u - u_min) + log(u_max - u))`` and the fraction-to-boundary
    rule keep every iterate strictly inside.  States: soft, ``z_min <= z <= z_max``
    (``(n, N+1)``) at steps 1..N through the relaxed log barrier ``soft_weight * B(s)``
    of the slack ``s`` (``B = -log s`` for ``s >= relaxation``, its quadratic
    continuation below: finite everywhere, so a state pushed across a bound is
    pulled back, never makes the problem infeasible).
    """

    u_min: Optional[np.ndarray]
    u_max: Optional[np.ndarray]
    z_min: Optional[np.ndarray]
    z_max: Optional[np.ndarray]
    barrier_weight: float
    soft_weight: float
    relaxation: float

    def inside(self, u, start=0):
        """The controls ``u (m, L)`` of steps ``start..`` moved strictly inside their bounds (by
        0.05 N or 1 % of the range, whichever is less), where a barrier is finite."""
        if self.u_min is None:
            return u
        lo, hi = self.u_min[:, start:start + u.shape[1]], self.u_max[:, start:start + u.shape[1]]
        margin = np.minimum(0.05, 0.01 * (hi - lo))
        return np.clip(u, lo + margin, hi - margin)

    def terms(self, start, U, Zs):
        """Gradients and curvatures (the Hessians are diagonal) of the barriers at the controls
        ``U (L, m)`` of steps ``start..start+L-1`` and the states ``Zs (L, n)`` of steps
        ``start+1..start+L`` (stage-first): ``(g_u, h_u, g_z, h_z)``, None where there are no bounds."""
        L = U.shape[0]
        g_u = h_u = g_z = h_z = None
        if self.u_min is not None:
            s_l, s_u = U - self.u_min[:, start:start + L].T, self.u_max[:, start:start + L].T - U
            g_u = self.barrier_weight * (1.0 / s_u - 1.0 / s_l)
            h_u = self.barrier_weight * (1.0 / s_l**2 + 1.0 / s_u**2)
        if self.z_min is not None:
            g_z, h_z = np.zeros(Zs.shape), np.zeros(Zs.shape)
            for bound, sign in ((self.z_min[:, start + 1:start + 1 + L].T, 1.0),
                                (self.z_max[:, start + 1:start + 1 + L].T, -1.0)):
                finite = np.isfinite(bound)
                if finite.any():
                    d1, d2 = _relaxed_log(np.where(finite, sign * (Zs - bound), 1.0), self.relaxation)
                    g_z += np.where(finite, self.soft_weight * sign * d1, 0.0)
                    h_z += np.where(finite, self.soft_weight * d2, 0.0)
        return g_u, h_u, g_z, h_z


def _relaxed_log(s, delta):
    """First and second derivative of the relaxed barrier ``B(s)`` (elementwise)."""
    inside = s >= delta
    safe = np.where(inside, s, delta)
    d1 = np.where(inside, -1.0 / safe, (s - 2 * delta) / delta**2)
    d2 = np.where(inside, 1.0 / safe**2, 1.0 / delta**2)
    return d1, d2


class CheckBarrier:
    """A relaxed log barrier on the tolerance box of a success check, on the state at the check's step.

    The task's quadratic terminal cost trades an error on one component against the others; a
    success check is a box: ``|(x, y) - target| <= r``, ``|theta - target| <= a`` and, where
    checked, each velocity within ``v``.  With the scaled slacks ``s = 1 - (d / (margin r))^2``
    for the position disc and ``s = 1 -+ e / (margin tol)`` for each side of the other
    components, the barrier is ``weight * sum B(s)`` (``B`` the relaxed barrier of
    :class:`Constraints`, relaxation ``delta``): inside ``margin`` of each tolerance it is
    mild, outside the box finite and steep, so the controller steers into the box without
    the problem ever becoming infeasible.  :meth:`terms` gives its exact gradient and Hessian
    (positive semidefinite: ``B`` is convex and decreasing, the slacks concave).

    ``check``: a :class:`study.SuccessCheck` (``step``, ``target (n,)``, ``position_tol``,
    ``angle_tol``, ``velocity_tol`` or None).
    """

    def __init__(self, check, weight, margin, delta, n):
        self.step = int(check.step)
        self.target = np.asarray(check.target, dtype=float)
        self.weight, self.delta, self.n = float(weight), float(delta), n
        self.radius = margin * float(check.position_tol)
        self.sides = [(4, margin * float(check.angle_tol))]
        if check.velocity_tol is not None:
            self.sides += [(j, margin * float(check.velocity_tol)) for j in (1, 3, 5)]

    def terms(self, z):
        """``(gradient (n,), Hessian (n, n))`` of the barrier at the state ``z (n,)``."""
        w, e = self.weight, z - self.target
        g, H = np.zeros(self.n), np.zeros((self.n, self.n))
        s = 1.0 - (e[0] ** 2 + e[2] ** 2) / self.radius**2  # the position disc
        d1, d2 = (float(v[0]) for v in _relaxed_log(np.array([s]), self.delta))
        ds = np.array([-2 * e[0], -2 * e[2]]) / self.radius**2
        xy = np.array([0, 2])
        g[xy] += w * d1 * ds
        H[np.ix_(xy, xy)] += w * (d2 * np.outer(ds, ds) - d1 * 2.0 / self.radius**2 * np.eye(2))
        for j, tol in self.sides:  # both sides of the angle (and the velocities)
            d1, d2 = _relaxed_log(np.array([1.0 - e[j] / tol, 1.0 + e[j] / tol]), self.delta)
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
        model = self.problem.model if model is None else model
        qp = self.problem.window(start, stop, model=model).stage_qp(Z.T, U.T)
        H_t, z_t, g_t = terminal
        qp.H[L, :n, :n] = H_t
        qp.g[L, :n] = g_t + H_t @ (Z[-1] - z_t)
        for check in self.checks:  # the success checks' boxes inside the window (the current state excluded)
            k = check.step - start
            if 0 < k <= L:
                g_k, H_k = check.terms(Z[k])
                qp.g[k, :n] += g_k
                qp.H[k, :n, :n] += H_k
        D = np.zeros(system.shape)
        g_u, h_u, g_z, h_z = c.terms(start, U, Z[1:])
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
        alpha = 1.0
        if c.u_min is not None:  # fraction to the boundary: the controls stay strictly inside their bounds
            alpha = min(sqp.largest_step(U - c.u_min[:, start:stop].T, dU, 0.995),
                        sqp.largest_step(c.u_max[:, start:stop].T - U, -dU, 0.995))
        return Z + alpha * dZ, U + alpha * dU

    def task_terminal(self):
        """The window end term at ``N``: the task's own terminal cost, ``(2 Q_N, z_ref_N, 0)``."""
        cost = self.problem.cost
        z_ref = cost.z_ref[:, self.N] if cost.z_ref.ndim == 2 else cost.z_ref
        return 2 * cost.Q_N, z_ref, np.zeros(self.n)


def reference_plan(cost, z0=None, model=None, u_min=None, u_max=None, z_min=None, z_max=None, settings=None):
    """The offline part of :func:`mpc_controller`: the plan, and the cost-to-go the windows end with.

    1. :func:`sqp.solve` with the bounds as hard constraints, from the hover guess, keeping the
       settings' ``reserve`` of thrust for the pushes;
    2. the fixed-barrier problem the controller solves on line (the barriers of ``settings``,
       a :class:`RealTimeSettings`), from that plan moved inside its control bounds, by up to
       ``POLISH_STEPS`` full-horizon Newton steps of the same kind the controller takes;
    3. one Riccati pass around it with the barriers' curvature: ``P, p, K``.

    The model (default the cost's, :func:`ocp.model_for`) must declare ``second_order`` and
    ``u_hover``.  Returns a :class:`Reference`; it pickles, so one plan can serve many
    controllers (``functools.partial(mpc_controller, cost, reference=ref)``).
    """
    started = time.perf_counter()
    if not isinstance(cost, QuadraticCost) or cost.horizon_length is None:
        raise ValueError("cost must be a QuadraticCost with a horizon (time-varying arguments)")
    model = model_for(cost, model)
    N, n, m = cost.horizon_length, cost.n, cost.m
    z0 = np.zeros(n) if z0 is None else as_array(z0, "z0", (n,))
    settings = _settings(settings)
    constraints = _constraints(cost, u_min, u_max, z_min, z_max, settings)
    reserve = settings.reserve
    if constraints.u_min is not None:
        # the plan keeps `reserve` of the thrust range on either side of the reference control
        # (hover) for the pushes; the controller itself may use the whole range
        u_ref = cost.expanded(N)[2].T
        lo, hi = constraints.u_min, constraints.u_max
        lo = np.where(np.isfinite(lo), lo + reserve * np.maximum(u_ref - lo, 0), -np.inf)
        hi = np.where(np.isfinite(hi), hi - reserve * np.maximum(hi - u_ref, 0), np.inf)
        constraints = constraints._replace(u_min=lo, u_max=hi)
    bounds = Bounds.of(N, n, m, constraints.u_min, constraints.u_max, z_min, z_max)
    plan = sqp.solve(Problem(model, cost, z0, bounds), hover_guess(N, model))
    problem = Problem(model, cost, z0)
    newton = WindowStep(problem, constraints)
    Z, U = plan.z.T.copy(), constraints.inside(plan.u).T
    terminal = newton.task_terminal()
    for _ in range(POLISH_STEPS):
        Zn, Un = newton.step(0, Z, U, terminal)
        change = np.abs(Un - U).max()
        Z, U = Zn, Un
        if change < 1e-9 * max(1.0, np.abs(U).max()):
            break
    # the cost-to-go of the barrier problem around the (rolled-out) reference
    z, u = problem.rollout(U.T)
    if z is None:
        raise ValueError("the reference plan's rollout overflows")
    g_u, h_u, g_z, h_z = constraints.terms(0, u.T, z[:, 1:].T)
    D, G = np.zeros((N + 1, n + m)), np.zeros((N + 1, n + m))
    if g_u is not None:
        G[:N, n:], D[:N, n:] = g_u, h_u
    if g_z is not None:
        G[1:, :n], D[1:, :n] = g_z, h_z
    sol = problem.gains(z, u, barrier=(D, G))
    return Reference(z, u, sol.P, sol.p, sol.K, plan, time.perf_counter() - started)


def _settings(settings):
    if settings is None:
        return DEFAULT_SETTINGS
    if not isinstance(settings, RealTimeSettings):
        raise ValueError(f"settings must be an mpc.RealTimeSettings, got {settings!r}")
    return settings


def _constraints(cost, u_min, u_max, z_min, z_max, settings):
    N, n, m = cost.horizon_length, cost.n, cost.m
    lo, hi = box(u_min, u_max, m, N)
    z_lo, z_hi = box(z_min, z_max, n, N + 1, ("z_min", "z_max"), scalar=False)
    if z_lo is not None:
        z_lo[:, 0], z_hi[:, 0] = -np.inf, np.inf  # the measured state is given
    return Constraints(lo, hi, z_lo, z_hi, settings.barrier_weight, settings.soft_weight, settings.relaxation)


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
       (:class:`WindowStep`), and returns the window's first control.

    No call solves to convergence, none waits for a line search or a regularization
    loop, so every call costs about the same.  A window that fails (a non-finite step)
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
    the commands in flight and the records (to start another run).
    """

    def __init__(self, cost, model, constraints, reference, kalman_filter, *, horizon_length, delay_steps=0,
                 checks=(), settings=DEFAULT_SETTINGS):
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
        self._start, self._Z, self._U = None, None, None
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
            return self.window_step.task_terminal()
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
        if self._start is None or not self._start <= j < self._start + self._U.shape[0]:
            Z, U = ref_z[j:stop + 1].copy(), ref_u[j:stop].copy()  # (re)start from the reference
        else:
            k = j - self._start  # shift by the elapsed steps; the tail comes from the reference
            old_stop = self._start + self._U.shape[0]
            Z = np.concatenate([self._Z[k:], ref_z[old_stop + 1:stop + 1]])
            U = np.concatenate([self._U[k:], ref_u[old_stop:stop]])  # the reference is inside the bounds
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
                for _ in range(iterations):
                    Z, U = self.window_step.step(j, Z, U, terminal, self.prediction_model)
            ok = np.isfinite(U).all() and np.isfinite(Z).all()
        except (np.linalg.LinAlgError, FloatingPointError, ValueError):
            ok = False
        if ok:
            self._start, self._Z, self._U = j, Z, U
            return U[0].copy()
        # never crash in flight: fall back on the reference's feedback law and restart
        fallback = ref_u[j] + self.reference.K[j] @ (z - ref_z[j])
        self._start = None
        return self.constraints.inside(fallback[:, None], j)[:, 0]


def mpc_controller(cost, u_min=None, u_max=None, z_min=None, z_max=None, model=None, horizon_length=100,
                   measurement_std=None, delay_steps=0, checks=None, reference=None, z0=None, settings=None,
                   compiled="auto"):
    """A fresh real-time MPC controller ``controller(y, i)`` for :func:`quadrotor.simulate`.

    Real-time iteration (Diehl, Bock & Schloeder 2005) on a fixed window of
    ``horizon_length`` steps: each call filters the measurement, predicts it over the
    actuation delay, shifts the previous window solution, puts the state in
    front and takes a few Newton steps of the window problem
    (:class:`WindowStep`: multiple shooting, Gauss-Newton Hessian, one Riccati
    solve), then returns the first control (see :class:`RealTimeController`).
    The window ends with the offline plan's cost-to-go, so a short window still
    knows where the task goes; near the end it shrinks to the task's own
    terminal cost.

    Constraints: ``u_min``/``u_max`` are hard (every returned control lies
    strictly inside), ``z_min``/``z_max`` soft inside the controller (the
    relaxed barrier of :class:`Constraints`), so a push that makes a bound
    unavoidable never makes the problem infeasible: the controller pulls the
    robot back as hard as its thrust allows.  Both are per-component or
    per-step arrays as in ``ilqr.solve`` (the control bounds also scalars).

    The offline part (:func:`reference_plan`) runs when the controller is made,
    unless a ``reference`` is given.

    Parameters
    ----------
    cost : QuadraticCost with a horizon (the task).
    u_min, u_max, z_min, z_max : bounds (see above).
    model : the controller's model (``quadrotor.model(...)``), default the cost's
        (:func:`ocp.model_for`); the plant may differ.
    horizon_length : int >= 1, steps per window.
    measurement_std : None, float or (6,)
        The standard deviations of the measurement noise (as ``simulate``'s); the filter
        weighs the measurements by them.  None: the measurements are the exact state.
    delay_steps : int >= 0
        Steps between a measurement and the step its control acts at (``simulate``'s
        ``delay_steps``); the controller predicts over them through the controls it sent.
    checks : None or a list of ``study.SuccessCheck`` (e.g. ``study.task_checks(cost)``)
        Each adds the relaxed log barrier of its tolerance box (:class:`CheckBarrier`) on the
        state at its step whenever a window holds that step.
    reference : a :class:`Reference` from :func:`reference_plan` for the same
        cost, model, constraints and settings (then no offline work here).
    z0 : (n,), the state the offline plan starts from (default the origin).
    settings : None (the defaults) or a :class:`RealTimeSettings`: Newton steps per call and
        after a push, the barriers' weights, the filter's model-error estimate, the plan's
        thrust reserve.
    compiled : ``"auto"``, True or False
        Run each call as one compiled kernel (:class:`realtime.CompiledController`: the same
        algorithm, the same numbers up to rounding, several times faster): ``"auto"`` where it applies (a
        model that declares itself a planar quadrotor, ``quadrotor.quadrotor_parameters``, with the
        filter's model factors or no disturbance; :func:`realtime.unsupported` says why not, and a
        quadrotor model the kernels cannot run is logged), True requires it (``ValueError`` with the
        reason), False keeps the Python :class:`RealTimeController`.

    Returns
    -------
    RealTimeController or realtime.CompiledController

    Raises
    ------
    ValueError
        Bad ``cost``, ``horizon_length``, bounds, ``model`` (or one that is not the cost's),
        ``reference``, ``measurement_std``, ``delay_steps``, ``checks``, ``settings`` or ``compiled`` (named);
        when called, ``i`` outside ``0..N-1``.
    """
    if not isinstance(cost, QuadraticCost) or cost.horizon_length is None:
        raise ValueError("cost must be a QuadraticCost with a horizon (time-varying arguments)")
    model = model_for(cost, model)
    settings = _settings(settings)
    horizon_length = as_count(horizon_length, "horizon_length", 1)
    delay_steps = as_count(delay_steps, "delay_steps", 0)
    if not (isinstance(compiled, (bool, np.bool_)) or isinstance(compiled, str) and compiled == "auto"):
        raise ValueError(f"compiled must be 'auto', True or False, got {compiled!r}")
    compiled = compiled if isinstance(compiled, str) else bool(compiled)
    constraints = _constraints(cost, u_min, u_max, z_min, z_max, settings)
    kalman_filter = estimator.ExtendedKalmanFilter(model, 0.0 if measurement_std is None else measurement_std,
                                                   disturbance="auto" if settings.adapt else None)
    barriers = []
    for check in checks or ():
        if not 0 < int(check.step) <= cost.horizon_length:
            raise ValueError(f"checks: a check's step must lie in 1..{cost.horizon_length}, got {check.step!r}")
        barriers.append(CheckBarrier(check, settings.check_weight, settings.check_margin, settings.check_relaxation,
                                     cost.n))
    if reference is None:
        reference = reference_plan(cost, z0, model, u_min, u_max, z_min, z_max, settings)
    elif not isinstance(reference, Reference) or reference.u.shape != (cost.m, cost.horizon_length):
        raise ValueError("reference must be a Reference from mpc.reference_plan for this cost")
    controller = RealTimeController(cost, model, constraints, reference, kalman_filter,
                                    horizon_length=horizon_length, delay_steps=delay_steps, checks=barriers,
                                    settings=settings)
    if compiled is False:
        return controller
    reason = realtime.unsupported(controller)
    if reason is None:
        return realtime.CompiledController(controller)
    if compiled is True:
        raise ValueError(f"compiled=True cannot be met: {reason}; use 'auto' or False")
    if quadrotor.quadrotor_parameters(model) is not None:  # a quadrotor flown by the slower Python call: say so
        compilation.LOG.warning("mpc_controller: the compiled real-time call cannot run this case (%s); the "
                                "Python controller runs it, about 5x slower a call", reason)
    return controller
