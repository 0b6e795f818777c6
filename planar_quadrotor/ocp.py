"""The optimal control problem every solver of this project shares.

Problem (``N`` steps, ``n`` states, ``m`` controls)::

    minimize_u  J = sum_{n<N} (z_n - zref_n)'Q_n (z_n - zref_n) + (u_n - uref_n)'R_n (u_n - uref_n)
                    + (z_N - zref_N)'Q_N (z_N - zref_N)                       (no factor 1/2)
    subject to  z_{n+1} = F(z_n, u_n),   z_0 given,
                u_min <= u_n <= u_max (n < N),   z_min <= z_n <= z_max (1 <= n <= N), optionally.

This module holds what the solvers (:mod:`ilqr`, :mod:`sqp`) and the
real-time controller (:mod:`mpc`) have in common:

* :class:`DiscreteModel`, the protocol of a model ``F`` (what it declares:
  ``step``, ``step_batch``, ``linearize``, ``second_order``, ``dt``,
  ``u_hover``), which ``quadrotor.QuadrotorModel`` implements, and
  :class:`Model`, a model built from functions;
* :class:`QuadraticCost`, :class:`Bounds` (the one place bounds are
  normalized) and :class:`Problem`: the data of one problem, with its
  derivatives in the stage blocks of the Newton step (:meth:`Problem.stage_qp`),
  its rollout and its feedback gains;
* the result (:class:`ILQRResult`), its iteration record, the damping
  schedule (:class:`Regularization`) and the line search's constants;
* initial guesses (:func:`hover_guess`, :func:`state_guess`).

One convention for a quadratic model, everywhere (the cost's, no factor 1/2): along a
trajectory ``J(z + dz, u + du) = J + sum_n [2 q_n'dz_n + dz_n'Q_n dz_n + 2 r_n'du_n +
du_n'R_n du_n + 2 du_n'M_n dz_n]``, so ``Q, R, M`` are the weights (half the Hessians) and
``q, r`` half the gradients: for the cost ``q_n = Q_n (z_n - zref_n)``, ``r_n = R_n (u_n -
uref_n)``.  :meth:`QuadraticCost.quadratic_approximation`, :meth:`Problem.stage_qp`'s
``Q, R, M, q, r`` and :func:`lqr.finite_horizon_lqr` all use it.  Only the solvers' stage
blocks ``H``, ``g`` of :class:`StageQP` (:mod:`kkt`'s ``1/2 w'H w + g'w``) are the Hessian
and the gradient themselves, ``H = 2 [Q M'; M R]``, ``g = 2 [q; r]``.

Layouts: every trajectory is state-first, ``z (n, N+1)``, ``u (m, N)``; what
belongs to a stage is stage-first, like the gains ``K (N, m, n)``: the blocks
of :class:`StageQP` (``(N+1, n+m, n+m)``, ``(N, n, n+m)``, ``(N+1, n+m)``).

Sign convention: ``u = u_n + K_n (z - z_n)`` around a solution (``policy``).
"""
from __future__ import annotations

import copy
import functools
from dataclasses import dataclass, field
from typing import Callable, NamedTuple, Optional, Protocol, runtime_checkable

import numpy as np

from . import lqr, quadrotor, trajectory_kernels
from .checks import as_array, as_count, as_positive, check_weight

__all__ = ["ACCEPT", "ALPHA_MIN", "QUADROTOR", "REGULARIZATION_MAX", "STOPPED", "backward_pass", "Bounds", "box",
           "check_model", "compiled_parameters", "cost_gradient", "DiscreteModel", "hover_guess", "ILQRResult",
           "IterationRecord", "IterationTable", "linear_model", "Model", "model_for", "model_rollout", "plot_history",
           "Problem", "Progress", "QuadraticApproximation", "QuadraticCost", "Regularization", "StageQP",
           "state_guess"]


# ---------------------------------------------------------------------------
# model
# ---------------------------------------------------------------------------
@runtime_checkable
class DiscreteModel(Protocol):
    """What a discrete model ``z_{n+1} = F(z_n, u_n)`` declares (``n`` states, ``m`` controls).

    ``quadrotor.QuadrotorModel`` (``quadrotor.model(...)``) and :class:`Model`
    implement it; the solvers use nothing else of a model.

    * ``step(z (n,), u (m,)) -> (n,)``: the next state, no input checks;
    * ``step_batch(z (n, N), u (m, N)) -> (n, N)``: all steps at once;
    * ``linearize(z (n, N), u (m, N)) -> A (N, n, n), B (N, n, m)``: the Jacobians of ``F``;
    * ``second_order``: ``(z (n, N), u (m, N), lam (N, n)) -> Fzz (N, n, n), Fuz (N, m, n),
      Fuu (N, m, m)``, the Hessians of ``lam_n . F(z_n, u_n)``; or None when the model has no
      curvature to give (then only ``method="ilqr"`` can solve with it);
    * ``dt``: the time step in s, or None if unknown;
    * ``u_hover (m,)``: controls that hold the model at rest (the default initial guess), or None.
    """

    dt: Optional[float]
    u_hover: Optional[np.ndarray]
    second_order: Optional[Callable]

    def step(self, z, u): ...

    def step_batch(self, z, u): ...

    def linearize(self, z, u): ...


def check_model(model):
    """``model`` if it has every member of :class:`DiscreteModel`; ``TypeError`` naming what is missing."""
    missing = [m for m in ("step", "step_batch", "linearize", "second_order", "dt", "u_hover")
               if not hasattr(model, m)]
    if missing:
        raise TypeError(f"model must be a model (quadrotor.model(...) or ocp.Model(step, linearize, ...)); "
                         f"{type(model).__name__} has no {', '.join(missing)}")
    if not (callable(model.step) and callable(model.step_batch) and callable(model.linearize)):
        raise TypeError("model.step, .step_batch and .linearize must be callable")
    return model


def model_for(cost, model=None):
    """The model to solve ``cost`` with: ``model`` if given, else the one the cost was made for
    (``cost.model``), else the course robot :data:`QUADROTOR`.

    Raises ``ValueError`` naming both when ``model`` and ``cost.model`` are given and differ
    (a cost made for one robot is not silently solved on another), and when the cost carries
    no model but the time step of its grid (``cost.dt``, the course's tasks) and ``model``
    steps another one.
    """
    made_for, grid = getattr(cost, "model", None), getattr(cost, "dt", None)
    if model is None:
        return QUADROTOR if made_for is None else made_for
    check_model(model)
    if made_for is None and grid is not None and model.dt is not None and model.dt != grid:
        N = cost.horizon_length
        span = "" if N is None else f" ({N} steps, {N * grid:g} s; on this model {N * model.dt:g} s)"
        raise ValueError(f"the cost is laid on a {grid:g} s grid{span}, and model={model!r} steps {model.dt:g} s: "
                         "build the task for this robot instead, e.g. ilqr.flip_cost(model) or "
                         "ilqr.vertical_pose_cost(model) (an edition's own: quadrotor_2025.flip_cost())")
    if made_for is not None and model != made_for:
        raise ValueError(f"model={model!r} is not the model the cost was made for, {made_for!r}: "
                         "give neither (the cost's is used) or build the cost for this model")
    return model


def _step_each(step, z, u):
    """``step_batch`` from ``step``: one call per column."""
    return np.column_stack([step(z[:, j], u[:, j]) for j in range(z.shape[1])]) if z.shape[1] else z.copy()


@dataclass(frozen=True)
class Model:
    """A :class:`DiscreteModel` built from functions (for your own dynamics, tests and examples).

    ``step`` and ``linearize`` as in :class:`DiscreteModel`; ``step_batch``
    defaults to one ``step`` per column; ``second_order`` None means no
    curvature (``method="auto"`` then solves by iLQR); ``dt`` and ``u_hover``
    None when unknown (give ``u_init`` to the solver then).
    """

    step: Callable
    linearize: Callable
    step_batch: Optional[Callable] = None
    second_order: Optional[Callable] = None
    dt: Optional[float] = None
    u_hover: Optional[np.ndarray] = None

    def __post_init__(self):
        if not (callable(self.step) and callable(self.linearize)):
            raise ValueError("Model needs callables step(z, u) and linearize(z, u)")
        if self.step_batch is None:
            object.__setattr__(self, "step_batch", functools.partial(_step_each, self.step))
        if self.dt is not None:
            object.__setattr__(self, "dt", as_positive(self.dt, "dt"))


#: The course robot (``quadrotor.model()``): the module's step, Jacobians, batch step and
#: curvature with the course constants; ``quadrotor.model(mass=...)`` gives another robot.
QUADROTOR = quadrotor.model()


def linear_model(A, B):
    """The time-invariant linear model ``z+ = A z + B u`` (for tests and examples; its curvature is zero)."""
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
    """The quadratic model of J along a trajectory (stage-first), in the module's one convention:
    ``J(z + dz, u + du) = J + sum 2 q_n'dz_n + dz_n'Q_n dz_n + 2 r_n'du_n + du_n'R_n du_n``.

    ``q (N+1, n) = Q_n (z_n - zref_n)`` and ``r (N, m) = R_n (u_n - uref_n)``: half the
    gradients ``dJ/dz_n``, ``dJ/du_n``;  ``Q (N+1, n, n)``, ``R (N, m, m)``: the weights, half
    the Hessians.  The cost *is* quadratic, so the model is exact (what is approximated in
    iLQR is the dynamics); these are the ``Q_n, q_n, R_n, r_n`` the Riccati pass
    (:func:`lqr.finite_horizon_lqr`) takes.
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
    Q : (n, n) or (N+1, n, n), symmetric PSD: the running weights (``Q[N]``, or ``Q`` if
        constant, is the terminal weight unless ``Q_N`` is given).
    u_ref : (m,) or (m, N)
    R : (m, m) or (N, m, m), symmetric PD.
    Q_N : (n, n), optional, symmetric PSD: the terminal weight (it replaces ``Q[N]``).
    model : None or the model the cost is made for (a :class:`DiscreteModel`, e.g.
        ``quadrotor_2025.MODEL``).  The solvers and controllers then default to it, and a
        different ``model=`` given to them raises ``ValueError`` (:func:`model_for`).
    dt : None or the time step in s of the grid the cost is laid on, for a cost that carries no
        model (the course's tasks: 0.01 s, 1000 steps for 10 s).  A model that steps another
        ``dt`` raises ``ValueError`` (:func:`model_for`): its plan would last another time.

    ``n`` and ``m`` are read from ``Q`` and ``R``.  A constant argument applies
    at every step.  ``horizon_length`` is the ``N`` of the time-varying
    arguments (``None`` if all are constant); ``Q_N`` is the terminal weight in
    use.
    """

    def __init__(self, z_ref, Q, u_ref, R, Q_N=None, model=None, dt=None):
        self.model = None if model is None else check_model(model)
        self.dt = None if dt is None else as_positive(dt, "dt")
        Q, R = _numbers(Q, "Q"), _numbers(R, "R")
        if Q.ndim not in (2, 3) or Q.shape[-1] != Q.shape[-2]:
            raise ValueError(f"Q must have shape (n, n) or (N+1, n, n), got {Q.shape}")
        if R.ndim not in (2, 3) or R.shape[-1] != R.shape[-2]:
            raise ValueError(f"R must have shape (m, m) or (N, m, m), got {R.shape}")
        n, m = Q.shape[-1], R.shape[-1]
        horizons = {}
        self.z_ref = self._arg(z_ref, "z_ref", [(n,), (n, None)], horizons, -1, 1, f" (n = {n} states, from Q)")
        self.Q = self._arg(Q, "Q", [(n, n), (None, n, n)], horizons, 0, 1)
        self.u_ref = self._arg(u_ref, "u_ref", [(m,), (m, None)], horizons, -1, 0, f" (m = {m} controls, from R)")
        self.R = self._arg(R, "R", [(m, m), (None, m, m)], horizons, 0, 0)
        if len(set(horizons.values())) > 1:
            raise ValueError(f"time-varying arguments disagree on the horizon N: {horizons}")
        self.horizon_length = next(iter(horizons.values()), None)
        self.n, self.m = n, m
        check_weight(self.Q, "Q")
        check_weight(self.R, "R", definite=True)
        if Q_N is None:
            self.Q_N = self.Q if self.Q.ndim == 2 else self.Q[-1]
        else:
            self.Q_N = as_array(Q_N, "Q_N", (n, n))
            check_weight(self.Q_N, "Q_N")
            if self.Q.ndim == 3:  # Q[N] is the terminal weight in use
                self.Q = self.Q.copy()
                self.Q[-1] = self.Q_N
        self._cache = {}

    def for_model(self, model):
        """This task, every reference and weight as it is, made for ``model`` instead: to solve it on
        another robot on purpose, e.g. to re-plan in flight on the model a controller has learned,
        ``mpc.reference_plan(cost.for_model(controller.prediction_model), ...)``.  The control
        reference stays this cost's (a task laid out for that robot, its hover thrust the reference,
        is ``ilqr.flip_cost(model)``).  ``ValueError`` when ``model`` steps another time than the
        cost's grid (its plan would last another time)."""
        other = copy.copy(self)  # the task on its grid, no robot: model_for checks the model against the grid
        other.model, other.dt, other._cache = None, self.dt if self.model is None else self.model.dt, {}
        other.model, other.dt = model_for(other, model), None
        return other

    @staticmethod
    def _arg(value, name, shapes, horizons, axis, extra, source=""):
        arr = _numbers(value, name)
        for shape in shapes:
            if arr.ndim == len(shape) and all(s is None or s == a for s, a in zip(shape, arr.shape)):
                arr = as_array(arr, name, shape)
                if None in shape:
                    horizons[name] = arr.shape[axis] - extra
                return arr
        steps = "N+1" if extra else "N"  # the free axis: one entry per state (N+1) or per control (N)
        fmt = " or ".join("(" + ", ".join(steps if s is None else str(s) for s in sh) + ("," if len(sh) == 1 else "")
                          + ")" for sh in shapes)
        hint = ""
        if arr.ndim == 2 and len(shapes[0]) == 1 and arr.shape[1] == shapes[0][0]:
            hint = f" (time is the last axis: {name}.T?)"
        raise ValueError(f"{name} must have shape {fmt}{source}, got {arr.shape}{hint}")

    def expanded(self, N):
        """Stage-first views ``(zref (N+1, n), Q (N+1, n, n), uref (N, m), R (N, m, m))``, the
        terminal weight in ``Q[N]``."""
        if self.horizon_length is not None and N != self.horizon_length:
            raise ValueError(f"the cost is defined for horizon_length {self.horizon_length}, got {N}")
        if N not in self._cache:
            zr = self.z_ref.T if self.z_ref.ndim == 2 else self.z_ref
            ur = self.u_ref.T if self.u_ref.ndim == 2 else self.u_ref
            Q = np.array(np.broadcast_to(self.Q, (N + 1, self.n, self.n)))
            Q[N] = self.Q_N
            self._cache[N] = (
                np.ascontiguousarray(np.broadcast_to(zr, (N + 1, self.n))),
                Q,
                np.ascontiguousarray(np.broadcast_to(ur, (N, self.m))),
                np.ascontiguousarray(np.broadcast_to(self.R, (N, self.m, self.m))),
            )
        return self._cache[N]

    def _deviations(self, z, u):
        z = as_array(z, "z", (self.n, "N+1"))
        u = as_array(u, "u", (self.m, z.shape[1] - 1))
        zr, Q, ur, R = self.expanded(u.shape[1])
        return z.T - zr, Q, u.T - ur, R

    def total(self, z, u):
        """J for ``z (n, N+1)``, ``u (m, N)``."""
        return _weighted(*self._deviations(z, u))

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
        horizon); if all are constant, any ``0 <= start < stop`` is allowed and
        every window keeps the terminal weight ``Q_N``.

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
        N = self.horizon_length
        if N is not None and stop > N:
            raise ValueError(f"stop must be <= the cost's horizon_length {N}, got {stop}")
        z_ref = self.z_ref[:, start:stop + 1] if self.z_ref.ndim == 2 else self.z_ref
        Q = self.Q[start:stop + 1] if self.Q.ndim == 3 else self.Q
        u_ref = self.u_ref[:, start:stop] if self.u_ref.ndim == 2 else self.u_ref
        R = self.R[start:stop] if self.R.ndim == 3 else self.R
        Q_N = None
        if self.Q.ndim == 2 and (N is None or stop == N):
            Q_N = self.Q_N
        elif self.Q.ndim == 2:
            Q_N = self.Q  # a window ending before N ends with the running weight
        return QuadraticCost(z_ref, Q, u_ref, R, Q_N=Q_N, model=self.model, dt=self.dt)

    def quadratic_approximation(self, z, u):
        """The exact quadratic model of J along ``z (n, N+1)``, ``u (m, N)``
        (:class:`QuadraticApproximation`: ``J(z + dz, u + du) = J + sum 2 q_n'dz_n +
        dz_n'Q_n dz_n + 2 r_n'du_n + du_n'R_n du_n`` with ``q_n = Q_n (z_n - zref_n)``,
        ``r_n = R_n (u_n - uref_n)``)."""
        dz, Q, du, R = self._deviations(z, u)
        q, r = _gradients(dz, Q, du, R)
        return QuadraticApproximation(q / 2, Q, r / 2, R)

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


def _gradients(dz, Q, du, R):
    """The cost's gradients ``2 Q_n dz_n`` and ``2 R_n du_n`` of stage-first deviations."""
    return 2 * np.einsum("nij,nj->ni", Q, dz), 2 * np.einsum("nij,nj->ni", R, du)


def _weighted(dz, Q, du, R):
    """``sum dz_n'Q_n dz_n + du_n'R_n du_n`` of stage-first deviations (as two two-operand contractions)."""
    return float(np.einsum("ni,ni->", dz, np.einsum("nij,nj->ni", Q, dz))
                 + np.einsum("ni,ni->", du, np.einsum("nij,nj->ni", R, du)))


# ---------------------------------------------------------------------------
# bounds
# ---------------------------------------------------------------------------
def box(lower, upper, count, steps, names=("u_min", "u_max"), scalar=True):
    """Per-step bounds ``(lo, hi)``, each ``(count, steps)`` (state-first), or ``(None, None)`` if unbounded.

    Each of ``lower``/``upper`` is None (unbounded), a scalar (where ``scalar``: the controls, the
    same bound on every rotor), a per-component array ``(count,)`` or a per-step array
    ``(count, steps)``; ``-inf``/``inf`` mean unbounded.  Raises ``ValueError`` naming the
    argument for a wrong shape, a scalar where ``scalar`` is False (the states: one number would
    bound x, the velocities and theta as well as y), NaN, or ``lower >= upper`` anywhere (an
    interior point needs room between the bounds).
    """
    if lower is None and upper is None:
        return None, None
    arrays = []
    for value, name, default in ((lower, names[0], -np.inf), (upper, names[1], np.inf)):
        arr = _numbers(default if value is None else value, name)
        if arr.ndim == 0 and value is not None and not scalar:
            raise ValueError(f"{name}={value!r} would bound every state (x, vx, y, vy, theta, omega), not one: give "
                             f"one bound per state, -np.inf/np.inf where there is none; the ground y >= 0 is "
                             f"z_min=[-np.inf, -np.inf, 0.0, -np.inf, -np.inf, -np.inf]")
        if arr.ndim == 0:
            arr = np.full((count, steps), float(arr))
        elif arr.shape == (count,):
            arr = np.repeat(arr[:, None], steps, axis=1)
        elif arr.shape == (count, steps):
            arr = arr.copy()
        else:
            one = "one number for every control, " if scalar else ""
            raise ValueError(f"{name} must be {one}one bound per component, shape ({count},), or one per component "
                             f"and step, shape ({count}, {steps}); got shape {arr.shape}")
        if np.isnan(arr).any():
            raise ValueError(f"{name} contains NaN")
        arrays.append(arr)
    lo, hi = arrays
    bad = np.argwhere(~(lo < hi))
    if bad.size:
        i, step = bad[0]
        raise ValueError(f"{names[0]} must be below {names[1]} everywhere, got {lo[i, step]} >= {hi[i, step]} "
                         f"(component {i}, step {step})")
    if np.all(lo == -np.inf) and np.all(hi == np.inf):
        return None, None
    return lo, hi


class Bounds(NamedTuple):
    """Bounds on the controls and the states, state-first; a pair is None where unbounded.

    ``u_min, u_max (m, N)``: on ``u_n``, ``n < N``;  ``z_min, z_max (n, N+1)``: on ``z_n``,
    enforced at ``1 <= n <= N`` (``z_0`` is given and must lie within them).
    ``-inf``/``inf`` entries mean unbounded.  Build with :meth:`of`.
    """

    u_min: Optional[np.ndarray] = None
    u_max: Optional[np.ndarray] = None
    z_min: Optional[np.ndarray] = None
    z_max: Optional[np.ndarray] = None

    @classmethod
    def of(cls, N, n, m, u_min=None, u_max=None, z_min=None, z_max=None):
        """Normalized bounds (:func:`box`: scalars for the controls, per component or per step)."""
        u_lo, u_hi = box(u_min, u_max, m, N)
        z_lo, z_hi = box(z_min, z_max, n, N + 1, ("z_min", "z_max"), scalar=False)
        return cls(u_lo, u_hi, z_lo, z_hi)

    @property
    def on_controls(self):
        return self.u_min is not None

    @property
    def on_states(self):
        return self.z_min is not None

    def window(self, start, stop):
        """The bounds of the steps ``start..stop`` (views), re-indexed from 0."""
        def cut(a, extra):
            return None if a is None else a[:, start:stop + extra]
        return Bounds(cut(self.u_min, 0), cut(self.u_max, 0), cut(self.z_min, 1), cut(self.z_max, 1))


# ---------------------------------------------------------------------------
# the problem
# ---------------------------------------------------------------------------
class StageQP(NamedTuple):
    """The Newton (SQP) subproblem of a :class:`Problem` at ``(z, u)``, in :mod:`kkt`'s stage blocks.

    With ``s = n + m`` and ``w_n = [dz_n; du_n]``::

        minimize  sum_n 1/2 w_n'H_n w_n + g_n'w_n   subject to  dz_{n+1} = A_n dz_n + B_n du_n + c_n

    ``H (N+1, s, s)``: the cost's Hessian blocks ``2 Q_n``, ``2 R_n`` plus, given
    multipliers, the dynamics' curvature (the Hessian of the Lagrangian; the last
    block's ``dz`` part is the terminal one); ``AB (N, n, s) = [A_n, B_n]``;
    ``g (N+1, s)``: the cost's gradient ``[2 Q_n dz_n; 2 R_n du_n]``; ``c (N, n)``: the
    defects ``F(z_n, u_n) - z_{n+1}`` (zero on a rollout).

    The properties give the same model in the course's LQR convention (that of
    :func:`lqr.finite_horizon_lqr`: ``sum dz'Q dz + du'R du + 2 du'M dz + 2 q'dz +
    2 r'du``, no factor 1/2), i.e. halves of ``H`` and ``g``: ``Q (N+1, n, n)``,
    ``R (N, m, m)``, ``M (N, m, n)``, ``q (N+1, n)``, ``r (N, m)``; and ``A``, ``B``.
    Along a rollout without multipliers ``Q``, ``R`` are the cost's own weights
    and ``q_n = Q_n (z_n - zref_n)``, ``r_n = R_n (u_n - uref_n)``.
    """

    H: np.ndarray
    AB: np.ndarray
    g: np.ndarray
    c: np.ndarray

    @property
    def n(self):
        return self.AB.shape[1]

    @property
    def A(self):
        return self.AB[:, :, : self.n]

    @property
    def B(self):
        return self.AB[:, :, self.n:]

    @property
    def Q(self):
        return 0.5 * self.H[:, : self.n, : self.n]

    @property
    def R(self):
        return 0.5 * self.H[:-1, self.n:, self.n:]

    @property
    def M(self):
        return 0.5 * self.H[:-1, self.n:, : self.n]

    @property
    def q(self):
        return 0.5 * self.g[:, : self.n]

    @property
    def r(self):
        return 0.5 * self.g[:-1, self.n:]


class Problem:
    """One optimal control problem (the module docstring): data only, no solver options.

    Parameters
    ----------
    model : DiscreteModel, e.g. ``quadrotor.model()``.
    cost : QuadraticCost.
    z0 : (n,) the initial state.
    bounds : Bounds, or None (unbounded).  ``z0`` must lie within the state bounds.
    horizon_length : int, the number of steps ``N`` (default the cost's; needed for a cost
        with constant arguments only).

    Attributes ``model``, ``cost``, ``z0``, ``bounds``, ``N``, ``n``, ``m``.  The
    methods take trajectories ``z (n, N+1)``, ``u (m, N)`` and do not check them
    (inner loops call them); :meth:`rollout` overflows to ``(None, None)``.  For a model
    that declares itself a planar quadrotor (:func:`quadrotor.quadrotor_parameters`) the
    stage QP, the defects, the trial points' values and the rollouts are compiled
    (:mod:`trajectory_kernels`, from the model's one source); any other model runs its own
    NumPy methods (the same formulas, the kernels' test oracle).
    """

    def __init__(self, model, cost, z0, bounds=None, horizon_length=None):
        if not isinstance(cost, QuadraticCost):
            raise ValueError(f"cost must be a QuadraticCost, got {type(cost).__name__}")
        N = cost.horizon_length if horizon_length is None else as_count(horizon_length, "horizon_length", 1)
        if N is None:
            raise ValueError("horizon_length is needed for a cost without a horizon (all arguments constant)")
        if N < 1:
            raise ValueError(f"the horizon must have at least one step, got {N}")
        self.model = check_model(model)
        self.n, self.m, self.N = cost.n, cost.m, N
        self.z0 = as_array(z0, "z0", (self.n,))
        self.bounds = Bounds() if bounds is None else bounds
        if not isinstance(self.bounds, Bounds):
            raise ValueError(f"bounds must be an ocp.Bounds (Bounds.of(N, n, m, u_min=...)), got {bounds!r}")
        b = self.bounds
        if b.on_states and not np.all((b.z_min[:, 0] <= self.z0) & (self.z0 <= b.z_max[:, 0])):
            raise ValueError(f"z0 = {self.z0} lies outside the state bounds z_min = {b.z_min[:, 0]}, "
                             f"z_max = {b.z_max[:, 0]}")
        self.__dict__["cost"] = cost
        self._zr, self._Q, self._ur, self._R = cost.expanded(N)
        n, m = self.n, self.m
        self._hessian = np.zeros((N + 1, n + m, n + m))  # the cost's Hessian blocks, once
        self._hessian[:, :n, :n] = 2 * self._Q
        self._hessian[:N, n:, n:] = 2 * self._R

    @functools.cached_property
    def cost(self):  # a window's cost, made on first use (the controller's windows never ask)
        return self._parent.cost.window(self._start, self._start + self.N)

    def window(self, start, stop, z0=None, model=None):
        """The problem of the steps ``start..stop`` (as :meth:`QuadraticCost.window`), from ``z0``
        (default the state of this problem's ``z0``: only the data matter for ``stage_qp``) with
        ``model`` (default this one's); made without copies or checks, for a controller's windows."""
        window = object.__new__(Problem)
        window.model = self.model if model is None else model
        window.n, window.m, window.N = self.n, self.m, stop - start
        window.z0 = self.z0 if z0 is None else z0
        window.bounds = self.bounds.window(start, stop)
        window._parent, window._start = self, start
        window._zr, window._Q = self._zr[start:stop + 1], self._Q[start:stop + 1]
        window._ur, window._R = self._ur[start:stop], self._R[start:stop]
        window._hessian = self._hessian[start:stop + 1]
        return window

    @functools.cached_property
    def _compiled(self):
        """``(ModelParameters, CostArrays)`` for :mod:`trajectory_kernels` when the model declares a planar
        quadrotor (:func:`quadrotor.quadrotor_parameters`), else None (the NumPy forms, any model)."""
        parameters = compiled_parameters(self.model, self.n, self.m)
        if parameters is None:
            return None
        return parameters, trajectory_kernels.CostArrays(z_ref=self._zr, Q=self._Q, u_ref=self._ur, R=self._R)

    # -- values --
    def total(self, z, u):
        """J of ``z (n, N+1)``, ``u (m, N)``: the cost's own sum (:meth:`QuadraticCost.total`, to the last
        bit), which a result reports."""
        return _weighted(z.T - self._zr, self._Q, u.T - self._ur, self._R)

    def defects(self, z, u):
        """``F(z_n, u_n) - z_{n+1}``, ``(N, n)``."""
        if self._compiled is not None:
            return self.values(z, u)[1]
        return (self.model.step_batch(z[:, :-1], u) - z[:, 1:]).T

    def values(self, z, u):
        """``(J, defects)``: :meth:`total` and :meth:`defects` at once, for a solver's trial points (compiled, the
        sums in another order: J to rounding)."""
        if self._compiled is None:
            return self.total(z, u), self.defects(z, u)
        parameters, cost = self._compiled
        c = np.empty((self.N, self.n))
        J = trajectory_kernels.values(_stage_first(z), _stage_first(u), cost, parameters, c)
        return J, c

    def rollout(self, u, K=None, k=None, alpha=1.0, z=None):
        """:func:`rollout` of this problem's model from ``z0``: the open loop ``u``, or with gains
        ``K``, ``k`` around ``(z, u)`` the feedback law clipped to the control bounds."""
        b = self.bounds
        if K is None:
            return model_rollout(self.model, self.z0, u, k=k, alpha=alpha)
        return model_rollout(self.model, self.z0, u, K, k, alpha, z, b.u_min, b.u_max)

    # -- derivatives --
    def stage_qp(self, z, u, lam=None):
        """The Newton subproblem at ``z (n, N+1)``, ``u (m, N)`` (:class:`StageQP`): the cost's exact
        derivatives and the linearized dynamics; with the defects' multipliers ``lam (N, n)`` the
        Hessian of the Lagrangian (exact Newton), without them the cost's (Gauss-Newton)."""
        n, N = self.n, self.N
        if self._compiled is not None:
            parameters, cost = self._compiled
            s = n + self.m
            H, AB, g, c = np.empty((N + 1, s, s)), np.empty((N, n, s)), np.empty((N + 1, s)), np.empty((N, n))
            exact = lam is not None
            multipliers = trajectory_kernels.as_floats(lam) if exact else _NO_ROWS  # (N, n): stage-first
            if not trajectory_kernels.trajectory_qp(_stage_first(z), _stage_first(u), multipliers, exact, 0, cost,
                                                    parameters, H, AB, g, c):
                raise ValueError("model.linearize returned non-finite Jacobians along the trajectory")
            return StageQP(H, AB, g, c)
        zs, zt = z[:, :-1], z.T
        A, B = self.model.linearize(zs, u)
        AB = np.concatenate([A, B], axis=2)
        if not np.isfinite(AB).all():
            raise ValueError("model.linearize returned non-finite Jacobians along the trajectory")
        g = np.zeros((N + 1, n + self.m))
        g[:, :n], g[:N, n:] = _gradients(zt - self._zr, self._Q, u.T - self._ur, self._R)
        H = self._hessian.copy()
        if lam is not None:
            Fzz, Fuz, Fuu = self.model.second_order(zs, u, lam)
            H[:N, :n, :n] += Fzz
            H[:N, n:, :n] += Fuz
            H[:N, :n, n:] += np.swapaxes(Fuz, 1, 2)
            H[:N, n:, n:] += Fuu
        return StageQP(H, AB, g, self.defects(z, u))

    def gains(self, z, u, barrier=None):
        """The feedback around ``(z, u)``: one Riccati pass (:func:`lqr.finite_horizon_lqr`) of the
        Gauss-Newton model, an :class:`lqr.LQRSolution` (or None if no damping makes it definite).

        ``barrier = (D (N+1, n+m), G (N+1, n+m))``: the diagonal curvature and the gradient of a
        barrier on the bounds (the interior point's, or the controller's), added to the cost's.
        Without it, control bounds enter as in control-limited DDP (a box QP on ``k``, the rows
        of ``K`` of clamped controls zero).
        """
        qp = self.stage_qp(z, u)
        n = self.n
        k_lower = k_upper = None  # a rollout: no defects to carry (they are rounding)
        if barrier is not None:
            D, G = barrier
            H = qp.H.copy()
            diagonal = np.arange(n + self.m)
            H[:, diagonal, diagonal] += D
            qp = qp._replace(H=H, g=qp.g + G)
        elif self.bounds.on_controls:
            k_lower, k_upper = (self.bounds.u_min - u).T, (self.bounds.u_max - u).T
        return backward_pass(qp, Regularization(), k_lower, k_upper)

    def cost_gradient(self, u):
        """Gradient of the rollout cost ``u -> J(rollout(u), u)`` by the adjoint recursion.

        With the costates ``lam_N = q_N``, ``lam_n = q_n + A_n' lam_{n+1}`` (``q, r`` the cost's
        gradients along the rollout): ``dJ/du_n = r_n + B_n' lam_{n+1}`` and ``dJ/dz_0 = lam_0``.
        Returns ``(du (m, N), dz0 (n,))``; at a bounded optimum the projection of ``du`` onto the
        box vanishes.
        """
        z, u = self.rollout(u)
        if z is None:
            raise ValueError("the rollout of u overflows")
        qp = self.stage_qp(z, u)
        q, r = qp.g[:, : self.n], qp.g[:-1, self.n:]
        lam = np.empty_like(q)
        lam[-1] = q[-1]
        for i in range(self.N - 1, -1, -1):
            lam[i] = q[i] + qp.A[i].T @ lam[i + 1]
        return (r + np.einsum("nij,ni->nj", qp.B, lam[1:])).T, lam[0]


def compiled_parameters(model, n, m):
    """:func:`trajectory_kernels.declared_parameters` of ``model`` for a problem of ``n`` states and
    ``m`` controls: the kernels' model when it declares a planar quadrotor of 6 and 2, else None."""
    if (n, m) != (quadrotor.NUMBER_STATES, quadrotor.NUMBER_CONTROLS):
        return None
    parameters = trajectory_kernels.declared_parameters(model)
    if parameters is not None:
        trajectory_kernels.warm_up()
    return parameters


def _stage_first(x):
    """A state-first trajectory ``(k, T)`` as the kernels take it: stage-first ``(T, k)``, C-contiguous floats."""
    return trajectory_kernels.as_floats(x.T)


# empty arrays where a kernel's optional argument is absent
_NO_ROWS = np.zeros((0, quadrotor.NUMBER_STATES))
_NO_CONTROLS = np.zeros((0, quadrotor.NUMBER_CONTROLS))
_NO_GAINS = np.zeros((0, quadrotor.NUMBER_CONTROLS, quadrotor.NUMBER_STATES))


def model_rollout(model, z0, u, K=None, k=None, alpha=1.0, z=None, u_min=None, u_max=None):
    """The states ``model`` reaches from ``z0 (n,)``: ``(z (n, N+1), u (m, N))``, the controls as applied.

    Without gains the open loop ``u (m, N) + alpha k'``; with gains ``K (N, m, n)``
    (and ``k (N, m)``) around the trajectory ``(z, u)`` the feedback law
    ``u_n + alpha k_n + K_n (z_new_n - z_n)`` (iLQR's rollout, a controller's
    warm start).  With ``u_min, u_max (m, N)`` every control is clipped to them.
    No input checks (inner loops call it); ``(None, None)`` if the rollout
    overflows or leaves the finite numbers.
    """
    N, n = u.shape[1], np.size(z0)
    U = u.T if k is None else u.T + alpha * k
    parameters = compiled_parameters(model, n, u.shape[0])
    if parameters is not None:
        Zn, Un = np.empty((N + 1, n)), np.empty((N, u.shape[0]))
        clipped = K is not None and u_min is not None
        finite = trajectory_kernels.rollout(
            trajectory_kernels.as_floats(z0), trajectory_kernels.as_floats(U),
            _NO_GAINS if K is None else trajectory_kernels.as_floats(K),
            _NO_ROWS if K is None else _stage_first(z), _stage_first(u_min) if clipped else _NO_CONTROLS,
            _stage_first(u_max) if clipped else _NO_CONTROLS, parameters, Zn, Un)
        return (Zn.T.copy(), Un.T.copy()) if finite else (None, None)
    Z = None if K is None else np.ascontiguousarray(z.T)
    lo = None if u_min is None else u_min.T
    hi = None if u_max is None else u_max.T
    step = model.step
    Zn = np.empty((N + 1, n))
    Un = np.empty((N, u.shape[0]))
    Zn[0] = x = z0
    with np.errstate(over="raise", invalid="raise"):
        try:
            for i in range(N):
                ui = U[i] if K is None else U[i] + K[i] @ (x - Z[i])
                if lo is not None:
                    ui = np.minimum(np.maximum(ui, lo[i]), hi[i])
                Un[i] = ui
                Zn[i + 1] = x = step(x, ui)
        except (FloatingPointError, ValueError, OverflowError):
            return None, None
    if not np.isfinite(Zn).all():
        return None, None
    return Zn.T.copy(), Un.T.copy()


def backward_pass(qp, reg, k_lower=None, k_upper=None):
    """:func:`lqr.finite_horizon_lqr` of the LQ model ``qp`` (a :class:`StageQP`) with the damping
    ``reg.value`` (a :class:`Regularization`) added to ``Q_uu``, raised by ``reg``'s schedule until
    ``Q_uu + mu I`` is positive definite at every step: an :class:`lqr.LQRSolution`, or None once the
    damping passes ``REGULARIZATION_MAX``.  ``k_lower, k_upper (N, m)``: control-limited DDP's box
    on the feedforward."""
    while True:
        try:
            return lqr.finite_horizon_lqr(qp.A, qp.B, qp.Q, qp.R, q=qp.q, r=qp.r, regularization=reg.value,
                                          k_lower=k_lower, k_upper=k_upper, check=False)
        except lqr.NotPositiveDefiniteError:
            if not reg.increase():
                return None


def cost_gradient(z0, u, cost, model=None):
    """:meth:`Problem.cost_gradient` of ``u (m, N)`` from ``z0`` (checked): ``(du (m, N), dz0 (n,))``
    (the gradient itself); ``model`` defaults to the cost's (:func:`model_for`)."""
    u = as_array(u, "u", (cost.m, "N"))
    return Problem(model_for(cost, model), cost, z0, horizon_length=u.shape[1]).cost_gradient(u)


# ---------------------------------------------------------------------------
# guesses
# ---------------------------------------------------------------------------
def hover_guess(horizon_length, model=None):
    """Initial guess ``u (m, N)``: the model's ``u_hover`` at every step.

    ``model``: None (the course robot, ``quadrotor.U_HOVER``) or a model that
    declares ``u_hover (m,)`` such as ``quadrotor.model(...)``.
    """
    N = as_count(horizon_length, "horizon_length", 0)
    if model is None:
        u_hover = quadrotor.U_HOVER
    else:
        check_model(model)
        if model.u_hover is None:
            raise ValueError(f"model declares no u_hover (give an initial guess u_init), got {type(model).__name__}")
        u_hover = as_array(model.u_hover, "model.u_hover", ("m",))
    return np.tile(u_hover[:, None], (1, N))


def state_guess(cost, z0, horizon_length, dt=None, model=None):
    """States ``(n, N+1)`` interpolated through the cost's waypoints, for multiple shooting.

    The knots are ``z0`` at n = 0, ``z_ref`` at every step whose weight
    ``trace(Q_n)`` exceeds ten times the median (the waypoints; ``N`` always
    counts as one).  Positions and angles (even state indices: x, y, theta)
    are interpolated linearly in time between the knots; velocities (odd
    indices) are their forward differences (the last one repeated), so the
    guess is consistent in its kinematics and only its dynamics are off.  Made
    for the quadrotor's state layout; for other models pass ``z_init`` to
    ``ilqr.solve``.

    The differences are divided by the time step: ``dt`` if given, else the
    model's declared ``dt`` if it has one, else the course's
    ``quadrotor.DELTA_T``.  A ``dt`` that disagrees with ``model.dt`` raises
    ``ValueError``.
    """
    N = horizon_length
    model_dt = None if model is None else check_model(model).dt
    if dt is None:
        dt = quadrotor.DELTA_T if model_dt is None else model_dt
    dt = as_positive(dt, "dt")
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
# result, schedules and the line search's constants
# ---------------------------------------------------------------------------
class IterationRecord(NamedTuple):
    """One row of the verbose table: ``alpha == 0`` marks a rejected step.

    ``cost``: J at the iterate after the step;  ``actual``/``expected``: the
    reduction of the merit (iLQR: J) and its model prediction;  ``alpha``: the
    step size;  ``regularization``: the damping of the step;
    ``violation``: constraint violation of the iterate, the largest dynamics
    defect ``|F(z_n, u_n) - z_{n+1}|`` or bound violation;  ``stationarity``:
    the scaled KKT residual (the gradient of the Lagrangian; NaN where not
    computed);  ``barrier``: the interior point's barrier parameter (0 without bounds);
    ``violation_sum``: the constraint violation as the handouts define it, the sum of
    ``|F(z_n, u_n) - z_{n+1}|`` over every step and state (0 for iLQR, whose iterates are
    rollouts).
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
    violation_sum: float = 0.0


@dataclass
class ILQRResult:
    """Outcome of ``ilqr.solve`` (either method).

    z (n, N+1), u (m, N): the trajectory (``z`` the rollout of ``u``);  K (N, m, n), k (N, m):
    the feedback gains around it (one Riccati pass, computed on first use of ``K``, ``k``
    or ``policy`` where the solver did not need them);  cost: J(z, u);  costs: J after the
    initial guess and after every accepted iteration, at the iterations ``cost_iterations``;
    iterations: backward passes (or Newton steps) done;  converged, reason: why it stopped;
    method: ``"ilqr"`` or ``"sqp"`` (with ``"sqp"`` the iterates are not dynamically
    consistent until convergence, so ``costs`` need not decrease);  bounds: the
    :class:`Bounds` of the problem (``u_min``, ``u_max`` (m, N) are its control bounds);
    solve_time: seconds;  history: one :class:`IterationRecord` per iteration;  model: the
    model the plan was made with (``quadrotor.simulate`` refuses to fly its ``policy`` on a
    plant of another time step).
    """

    z: np.ndarray
    u: np.ndarray
    gains: Callable = field(repr=False)  # () -> (K, k)
    cost: float
    costs: list
    iterations: int
    converged: bool
    reason: str
    bounds: Bounds = field(default_factory=Bounds, repr=False)
    solve_time: float = 0.0
    history: list = field(default_factory=list, repr=False)
    method: str = "ilqr"
    model: object = field(default=None, repr=False)

    def __post_init__(self):
        self._zt, self._ut = self.z.T.copy(), self.u.T.copy()  # stage-first rows for the policy
        b = self.bounds
        self._lo = None if b.u_min is None else b.u_min.T.copy()
        self._hi = None if b.u_max is None else b.u_max.T.copy()
        self._cached_gains = None

    @property
    def u_min(self):
        """The control bounds' lower half ``(m, N)`` (None if unbounded)."""
        return self.bounds.u_min

    @property
    def u_max(self):
        """The control bounds' upper half ``(m, N)`` (None if unbounded)."""
        return self.bounds.u_max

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
        """The iteration number of each entry of ``costs`` (0: the initial guess)."""
        return [0] + [rec.iteration for rec in self.history if rec.alpha > 0]

    def policy(self, z, i):
        """Feedback law ``u_i + K_i (z - z_i)`` (clamped to the bounds), a ``simulate`` controller:
        ``z (n,)`` the state at step ``i`` in ``0..N-1`` (``ValueError`` naming either otherwise)."""
        N = self._ut.shape[0]
        if isinstance(i, (bool, np.bool_)) or not isinstance(i, (int, np.integer)) or not 0 <= i < N:
            raise ValueError(f"i must be a step of the plan, an integer in 0..{N - 1} (it has {N} controls), "
                             f"got {i!r}")
        z = np.asarray(z, dtype=float)
        if z.shape != self._zt.shape[1:]:
            raise ValueError(f"z must be a state of shape {self._zt.shape[1:]}, got {z.shape}")
        u = self._ut[i] + self.K[i] @ (z - self._zt[i])
        if self._lo is not None:
            u = np.minimum(np.maximum(u, self._lo[i]), self._hi[i])
        return u


class _Gains(NamedTuple):
    """Computed gains as the ``gains`` callable of a result."""

    K: np.ndarray
    k: np.ndarray

    def __call__(self):
        return self.K, self.k


#: Line search: a step is accepted when it achieves this share of the predicted reduction.
ACCEPT = 1e-4
#: Line search: the step sizes tried, 1, 1/2, ... while at least 0.01 (1 ... 1/64).
ALPHA_MIN = 0.01
#: The damping's ceiling: above it a solver gives up ("regularization above 1e10").
REGULARIZATION_MAX = 1e10


class Regularization:
    """Levenberg-Marquardt damping ``value`` (added to the diagonal of the step's Hessian).

    Default: Tassa's schedule for iLQR, compounding growth by 1.6, shrink after
    success, floor 1e-6 (below: 0).  ``compounding=False`` multiplies and
    divides by ``factor`` (the interior point: a failed factorization costs a
    whole Riccati recursion, so the damping jumps by decades).
    :meth:`increase` returns False once the value passes ``REGULARIZATION_MAX``.
    """

    def __init__(self, value=0.0, factor=1.6, floor=1e-6, compounding=True):
        self.value, self.delta = value, 1.0
        self.factor, self.floor, self.compounding = factor, floor, compounding

    def increase(self):
        if self.compounding:
            self.delta = max(self.delta * self.factor, self.factor)
        else:
            self.delta = self.factor
        self.value = max(self.value * self.delta, self.floor)
        return self.value <= REGULARIZATION_MAX

    def decrease(self):
        if self.compounding:
            self.delta = min(self.delta / self.factor, 1 / self.factor)
        else:
            self.delta = 1 / self.factor
        self.value = self.value * self.delta if self.value * self.delta > self.floor else 0.0


#: The reason of a run a callback stopped (``converged`` is False).
STOPPED = "stopped by the callback"


class IterationTable:
    """The callback ``verbose=True`` stands for: prints each :class:`IterationRecord` as a row of one
    table (a header before the first), in the handouts' words where they have one: ``iter``, the
    ``cost`` J, the ``actual`` and the ``expected`` reduction, the step length ``alpha``
    (``rejected`` for 0), the damping ``reg``, the constraint violation as the sum ``sum|c|`` and
    the largest ``max|c|`` of the dynamics defects ``c = F(z_n, u_n) - z_{n+1}`` (or bound
    violations), the scaled KKT residual ``kkt`` (``-`` where not computed) and ``lg(mu)``, the
    barrier parameter's log10 (``-`` for none)."""

    HEADER = (f"{'iter':>4} {'cost':>14} {'actual':>10} {'expected':>10} {'alpha':>8} {'reg':>8} {'sum|c|':>9} "
              f"{'max|c|':>9} {'kkt':>9} {'lg(mu)':>6}")

    def __init__(self, write=print):
        self.write, self.rows = write, 0

    def __call__(self, record):
        if self.rows == 0:
            self.write(self.HEADER)
        self.rows += 1
        r = record
        alpha = "rejected" if r.alpha == 0.0 else f"{r.alpha:8.4f}"
        lg = "-" if r.barrier <= 0.0 else f"{np.log10(r.barrier):.1f}"
        du = "-" if np.isnan(r.stationarity) else f"{r.stationarity:9.2e}"  # iLQR computes no KKT residual
        self.write(f"{r.iteration:>4} {r.cost:14.6f} {r.actual:10.3e} {r.expected:10.3e} {alpha:>8} "
                   f"{r.regularization:8.1e} {r.violation_sum:9.2e} {r.violation:9.2e} {du:>9} {lg:>6}")


class Progress:
    """What a solver calls once per iteration with its :class:`IterationRecord`: the user's
    ``callback(record)`` and, with ``verbose``, an :class:`IterationTable`.  Calling it returns
    True when the run is to stop: the callback returned True or raised ``StopIteration``."""

    def __init__(self, callback=None, verbose=False):
        if callback is not None and not callable(callback):
            raise TypeError(f"callback must be callable as callback(record), got {callback!r}")
        self.hooks = [hook for hook in (IterationTable() if verbose else None, callback) if hook is not None]
        self.verbose = bool(verbose)

    def __call__(self, record):
        stop = False
        for hook in self.hooks:
            try:
                stop = bool(hook(record)) or stop
            except StopIteration:
                stop = True
        return stop


def plot_history(result, fig=None):
    """Cost, constraint violation and step size against the iteration, for a solve's ``result.history``.

    One panel each: J of the iterate, the constraint violation (largest
    dynamics defect or bound violation; zero is drawn at the floor of the log
    axis) with the barrier parameter where there is one, and the step size
    alpha (rejected steps at 0).  ``result``: an :class:`ILQRResult` (or its
    ``history``, a list of :class:`IterationRecord`).  Returns the Figure.
    """
    history = getattr(result, "history", result)
    if not history:
        raise ValueError("result has no iteration history to plot (max_iterations=0?)")
    its = np.array([rec.iteration for rec in history])
    cost = np.array([rec.cost for rec in history])
    violation = np.array([rec.violation for rec in history])
    barrier = np.array([rec.barrier for rec in history])
    alpha = np.array([rec.alpha for rec in history])
    fig = quadrotor.new_figure((11, 3.4)) if fig is None else fig
    fig.clear()
    ax_j, ax_v, ax_a = fig.subplots(1, 3)
    ax_j.plot(its, cost, ".-")
    ax_j.set(xlabel="iteration", ylabel="J (cost units)", title="cost")
    if np.all(cost > 0) and cost.max() > 10 * cost.min():
        ax_j.set_yscale("log")
    floor = 1e-16
    ax_v.semilogy(its, np.maximum(violation, floor), ".-", label="constraint violation")
    if np.any(barrier > 0):
        ax_v.semilogy(its, np.maximum(barrier, floor), "--", label="barrier parameter")
    ax_v.set(xlabel="iteration", ylabel="violation [m, m/s, rad, N]", title="constraint violation")
    ax_v.legend(fontsize="small")
    ax_a.plot(its, alpha, "o", ms=4)
    ax_a.set(xlabel="iteration", ylabel="alpha (step fraction)", title="step size", ylim=(-0.05, 1.05))
    for ax in (ax_j, ax_v, ax_a):
        ax.grid(True, which="both", alpha=0.3)
    return fig
