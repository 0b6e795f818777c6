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
   front and takes a few (at most 3 by default, more after a push) Newton steps of the window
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
(the window's :meth:`ocp.Problem.stage_qp`, :func:`kkt.quadrotor_factor_into`),
shortened only by the fraction-to-boundary rule, so every call costs about
the same.  Each call is one compiled kernel (:class:`realtime.RealTimeController`;
its readable NumPy form is the tests' oracle, ``tests/realtime_oracle.py``).
The offline part, :func:`reference_plan`, solves the task with the bounds as
hard constraints (:func:`sqp.solve`, keeping a reserve of thrust) and then the
same barrier problem over the whole horizon.

The previous, re-planning iLQR controller (not real-time) is
``replanning.replanning_controller``.

Sign convention of the fallback law: ``u = u_n + K_n (z - z_n)`` around the reference.
"""
from __future__ import annotations

import dataclasses
import time
from typing import NamedTuple, Optional

import numpy as np

from . import compilation, estimator, kkt, quadrotor, realtime, sqp, tasks, trajectory_kernels
from .checks import as_array, as_count, as_positive
from .ocp import Bounds, Problem, QuadraticCost, box, hover_guess, model_for
from .realtime import RealTimeController

__all__ = ["DEFAULT_SETTINGS", "POLISH_STEPS", "CheckBarrier", "compile_in_background", "Constraints",
           "mpc_controller", "RealTimeController", "RealTimeSettings", "Reference", "reference_plan", "warm_up"]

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
      iterations`` times a normal one;
    * ``step_tolerance`` (>= 0, N): a call stops early once a full Newton step changes no control by
      this much or more (converged: the steps left would change the thrusts by less than an
      actuator resolves); 0 takes every step.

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
    step_tolerance: float = 1e-4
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
        object.__setattr__(self, "step_tolerance", as_positive(self.step_tolerance, "step_tolerance", allow_zero=True))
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
    pulled back, never makes the problem infeasible).  Their gradients and curvatures are
    :func:`realtime.constraint_terms`.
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


class CheckBarrier:
    """A relaxed log barrier on the tolerance box of a success check, on the state at the check's step.

    The task's quadratic terminal cost trades an error on one component against the others; a
    success check is a box: ``|(x, y) - target| <= r``, ``|theta - target| <= a`` and, where
    checked, each velocity within ``v``.  With the scaled slacks ``s = 1 - (d / (margin r))^2``
    for the position disc and ``s = 1 -+ e / (margin tol)`` for each side of the other
    components, the barrier is ``weight * sum B(s)`` (``B`` the relaxed barrier of
    :class:`Constraints`, relaxation ``delta``): inside ``margin`` of each tolerance it is
    mild, outside the box finite and steep, so the controller steers into the box without
    the problem ever becoming infeasible.  Its gradient and Hessian are :func:`realtime.check_terms`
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

def reference_plan(cost, z0=None, model=None, u_min=None, u_max=None, z_min=None, z_max=None, settings=None):
    """The offline part of :func:`mpc_controller`: the plan, and the cost-to-go the windows end with.

    1. :func:`sqp.solve` with the bounds as hard constraints, from the hover guess, keeping the
       settings' ``reserve`` of thrust for the pushes;
    2. the fixed-barrier problem the controller solves on line (the barriers of ``settings``,
       a :class:`RealTimeSettings`), from that plan moved inside its control bounds, by up to
       ``POLISH_STEPS`` full-horizon Newton steps of the same kind the controller takes;
    3. one Riccati pass around it with the barriers' curvature: ``P, p, K``.

    The model (default the cost's, :func:`ocp.model_for`) must be a planar quadrotor
    (:func:`quadrotor.quadrotor_parameters`; ``ValueError`` otherwise).  Returns a
    :class:`Reference`; it pickles, so one plan can serve many controllers
    (``functools.partial(mpc_controller, cost, reference=ref)``).
    """
    started = time.perf_counter()
    if not isinstance(cost, QuadraticCost) or cost.horizon_length is None:
        raise ValueError("cost must be a QuadraticCost with a horizon (time-varying arguments)")
    model = model_for(cost, model)
    _require_quadrotor(model)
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
    # the barrier problem over the whole horizon (the controller's window steps), rolled out, and the
    # barriers' terms there for the cost-to-go
    z, u, G, D = realtime.polish(cost, model, constraints, plan.z, constraints.inside(plan.u), POLISH_STEPS)
    sol = Problem(model, cost, z0).gains(z, u, barrier=(D, G))
    return Reference(z, u, sol.P, sol.p, sol.K, plan, time.perf_counter() - started)


def _require_quadrotor(model):
    if quadrotor.quadrotor_parameters(model) is None:
        raise ValueError(f"the real-time controller flies a planar quadrotor model (quadrotor.model(...), or one that "
                         f"declares quadrotor.quadrotor_parameters), got {type(model).__name__}; for another model "
                         "use replanning.replanning_controller")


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


def mpc_controller(cost, u_min=None, u_max=None, z_min=None, z_max=None, model=None, horizon_length=100,
                   measurement_std=None, delay_steps=0, checks=None, reference=None, z0=None, settings=None):
    """A fresh real-time MPC controller ``controller(y, i)`` for :func:`quadrotor.simulate`.

    Real-time iteration (Diehl, Bock & Schloeder 2005) on a fixed window of
    ``horizon_length`` steps: each call filters the measurement, predicts it over the
    actuation delay, shifts the previous window solution, puts the state in
    front and takes a few Newton steps of the window problem
    (:func:`realtime.window_step`: multiple shooting, Gauss-Newton Hessian, one Riccati
    solve), then returns the first control (see :class:`realtime.RealTimeController`: each call one
    compiled kernel).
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
    Returns
    -------
    realtime.RealTimeController

    Raises
    ------
    ValueError
        Bad ``cost``, ``horizon_length``, bounds, ``model`` (one that is not the cost's, or not a planar
        quadrotor), ``reference``, ``measurement_std``, ``delay_steps``, ``checks`` or ``settings`` (named);
        when called, ``i`` outside ``0..N-1``.
    """
    if not isinstance(cost, QuadraticCost) or cost.horizon_length is None:
        raise ValueError("cost must be a QuadraticCost with a horizon (time-varying arguments)")
    model = model_for(cost, model)
    settings = _settings(settings)
    horizon_length = as_count(horizon_length, "horizon_length", 1)
    delay_steps = as_count(delay_steps, "delay_steps", 0)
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
    else:
        realtime.check_reference(reference, cost)
    return RealTimeController(cost, model, constraints, reference, kalman_filter, horizon_length=horizon_length,
                              delay_steps=delay_steps, checks=barriers, settings=settings)


def compile_in_background():
    """Start compiling the interior point's and the real-time controller's kernels in another process
    (:func:`warm_up` there), when Numba's cache does not hold them yet.  Once after an install they take
    20-30 s to compile.  A notebook's first cell can start this: the cells before the first solve and
    the first controller run meanwhile on another core, and a solve or controller that needs the kernels
    before they are in the cache waits for them, and says so (:mod:`compilation`).  Returns the process
    (``subprocess.Popen``), or None when the cache holds the kernels or a background compilation runs."""
    kernels = kkt.QUADROTOR_KERNELS + trajectory_kernels.KERNELS + trajectory_kernels.BOUND_KERNELS + realtime.KERNELS
    if compilation.cached(kernels) or compilation.running(kernels):
        return None
    compilation.LOG.warning("compiling the solver's and the real-time controller's kernels with Numba in the "
                            "background (once after an install; then cached)")
    return compilation.in_background("from planar_quadrotor import mpc; mpc.warm_up()", kernels)


def warm_up():
    """Load the kernels that a session with the real-time controller uses from Numba's cache, or compile
    them (once after an install): a controller for the course's flip with the thrust limits and the ground
    is made (the reference's solve and polish) and called once."""
    mpc_controller(tasks.flip_cost(), u_min=0.0, u_max=10.0, z_min=tasks.GROUND)
