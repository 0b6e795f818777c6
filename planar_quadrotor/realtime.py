"""The real-time controller of :mod:`mpc`: each call one compiled kernel, no Python in the loop.

:class:`RealTimeController` is what :func:`mpc.mpc_controller` returns.  Its readable NumPy form, the
same algorithm step for step, is the oracle the kernels are tested against
(``tests/realtime_oracle.py``: every kernel to the last bits, the flights seed by seed).  The kernels
run over workspaces allocated when the controller is made.  Each call of ``controller(y, i)`` checks
its arguments in Python and then runs one kernel, :func:`_controller_call`, which

1. filters the measurement (:func:`filter_predict`, :func:`filter_update`: the extended
   Kalman filter of :class:`estimator.ExtendedKalmanFilter`, in place on that filter's own
   arrays, so ``controller.filter`` stays the live filter) and predicts it over the delay
   through the controls in flight (:func:`filter_forecast`);
2. shifts the previous window solution (the tail from the reference);
3. takes the settings' Newton steps (:func:`window_step`): the model's linearization and the
   cost's terms over the window (:func:`stage_qp`, as :meth:`ocp.Problem.stage_qp`), the end
   term, the checks' boxes (:func:`check_terms`), the controls' and states' barriers
   (:func:`constraint_terms`), the Riccati factorization and solve (:func:`kkt.quadrotor_factor_into`,
   :func:`kkt.quadrotor_solve_into`: :mod:`kkt`'s recursion for 6 states and 2 controls, the offline
   solver's own) and
   the fraction-to-boundary step (:func:`fraction_to_boundary`, as two :func:`sqp.largest_step`), or
   falls back on the reference's feedback law;
4. records the estimate, its standard deviation and the disturbance.

The offline reference (:func:`mpc.reference_plan`) is polished by the same :func:`window_step` over
the whole horizon (:func:`polish`), called from Python a step at a time: :func:`window_step` and
:func:`constraint_terms` are the two kernels with a Python entry.  (A compiled polish loop around them
would be one more kernel whose compilation optimizes and generates the whole window step again, about 3 s
on the first run.)

The window kernels take the sizes as the constants ``NUMBER_STATES`` and ``NUMBER_CONTROLS``, not
from the arrays' shapes: LLVM then unrolls their small loops, and a Newton step of a 100-step window
takes about 0.6 of the time it takes with the sizes read at run time (the same numbers: the sums keep
their order).

The dynamics are not written here: the Euler step and the non-constant entries of its Jacobians
are :func:`quadrotor.euler_terms` and :func:`quadrotor.jacobian_terms` (the one source, which the
Python model uses too), compiled in :mod:`trajectory_kernels`, whose :func:`stage_qp` (the window's
linearization, cost terms and defects) the offline solvers' :class:`ocp.Problem` calls too.

The kernels' data are named structures (``NamedTuple`` s of arrays and numbers, read by field
name in the kernels, so no two arrays can be passed in each other's place): :class:`ModelParameters`,
:class:`CostArrays`, :class:`PlanArrays`, :class:`CheckArrays`, :class:`BoundArrays` (together a
:class:`WindowProblem`), :class:`CallSettings`, the filter's :class:`KalmanArrays`, the window's
:class:`Workspace` and the controller's :class:`Memory` from call to call (its counters one record of :data:`STATE`, its
records).

It flies a model that declares itself a planar quadrotor (:func:`quadrotor.quadrotor_parameters`:
any parameters, whichever copy of ``quadrotor.py`` made it) with the filter's
:class:`estimator.ModelFactors` disturbance or none (``adapt=False``), exact or noisy (NaN: missing)
measurements, any delay, control bounds or none, state bounds or none, any success checks;
:func:`unsupported` says why another case is refused (for any other model:
``replanning.replanning_controller``).

Layout: every array here is stage-first (``Z (L+1, n)``, ``U (L, m)``), as in :mod:`kkt`.
The window model is in :mod:`kkt`'s convention: ``1/2 w'H w + g'w``, ``H`` and ``g`` the true
second and first derivatives.

Differences from the NumPy oracle, by construction:

* rounding: the kernels sum in index order where the Python filter calls BLAS and LAPACK
  (``phi P phi'``, ``K nu``, ``K H P``, the Cholesky solve of the innovation) and where the
  window's end term is ``H_t @ (z - z_t)``; every kernel agrees with its NumPy method to the
  last bits.  On most flights the thrusts agree to 1e-12 N.  In the landing after the last push
  of some flights (the window holds the final check's stiff box, a second to go, thrusts at or
  near their limits) the closed loop amplifies any last-bit difference, by 1e6 and more: as far as
  it amplifies a one-ulp change of the measurements for the compiled controller alone, or a change
  of BLAS kernels (``OPENBLAS_CORETYPE``) for the Python one; a thrust that switches between its
  limits a step earlier can differ by newtons (``tests/test_realtime_kernels.py``,
  ``benchmarks/realtime.py``);
* the Python step turns any floating-point exception of NumPy (``np.errstate(all="raise")``)
  into the fallback law; the kernels do so for every non-finite number and an overflowing step
  length, not for an underflow;
* ``filter.gain`` is a live view of the kernel's gain (the Python filter makes a new array).

Numba's cache checks a kernel against its own file only, not the compiled functions it calls
from other files (``quadrotor.euler_terms``, :mod:`kkt`'s kernels) nor the constants it reads
from other modules: :func:`compilation.stamp_caches` adds their fingerprint to each kernel's cache
stamp, so an edit there recompiles the kernels instead of loading stale ones.
"""
from __future__ import annotations

import inspect
import math
import time
from typing import NamedTuple

import numpy as np
from numba import njit

from . import compilation, estimator, kkt, ocp, quadrotor
from .trajectory_kernels import (CostArrays, ModelParameters, as_floats as _floats, cost_arrays, entry as _entry,
                                euler as _euler, jacobian_terms as _jacobian_terms, kernel as _kernel, model_parameters,
                                stage_qp)
from .checks import as_array
from .quadrotor import NUMBER_CONTROLS, NUMBER_STATES

__all__ = ["KERNELS", "STATE", "TAU", "BoundArrays", "bound_arrays", "CallSettings", "CheckArrays", "check_arrays",
           "check_reference", "check_terms", "constraint_terms", "polish", "RealTimeController", "task_terminal",
           "CostArrays", "cost_arrays",
           "filter_forecast", "filter_predict", "filter_update", "fraction_to_boundary", "KalmanArrays",
           "kalman_arrays", "Memory", "model_parameters", "ModelParameters", "plan_arrays", "PlanArrays", "stage_qp",
           "step_index",
           "unsupported", "window_parameters", "window_problem", "window_step", "WindowProblem", "Workspace",
           "workspace"]

#: Fraction to the boundary of the window's controls.
TAU = 0.995
_FACTOR_LO, _FACTOR_HI = estimator.FACTOR_RANGE

#: The controller's counters between calls (:attr:`Memory.state`, one record): the window solution kept
#: (its first step ``start``, -1: none, and its ``length``), the calls left with boosted Newton steps, the
#: calls and the planning calls so far, the ring's ``head``, the components of the last measurement,
#: the calls that fell back on the feedback law and the NIS of the last update.
STATE = np.dtype([("start", np.int64), ("length", np.int64), ("boost", np.int64), ("calls", np.int64),
                  ("steps", np.int64), ("head", np.int64), ("seen", np.int64), ("fallbacks", np.int64),
                  ("nis", np.float64)])
_CALLS, _SEEN, _NIS = (STATE.names.index(name) for name in ("calls", "seen", "nis"))  # in STATE's records


# ---------------------------------------------------------------------------
# the kernels' data
# ---------------------------------------------------------------------------
class PlanArrays(NamedTuple):
    """The offline reference (:class:`mpc.Reference`) stage-first, ``z (N+1, n)``, ``u (N, m)``,
    ``K (N, m, n)``, and the end term of a window ending at each step ``(N+1, ...)``: ``end_H``,
    ``end_z``, ``end_g`` (the reference's cost-to-go; the task's terminal cost at ``N``)."""

    z: np.ndarray
    u: np.ndarray
    K: np.ndarray
    end_H: np.ndarray
    end_z: np.ndarray
    end_g: np.ndarray


class CheckArrays(NamedTuple):
    """The success checks' boxes (:class:`mpc.CheckBarrier`), one row each: ``step (c,)`` int,
    ``target (c, n)``, ``r2 (c,)`` the disc's ``radius**2``, ``tol``, ``tol2`` ``(c, n)`` each
    side's tolerance and its square (0: no side), ``weight``, ``delta``, ``delta2 (c,)``."""

    step: np.ndarray
    target: np.ndarray
    r2: np.ndarray
    tol: np.ndarray
    tol2: np.ndarray
    weight: np.ndarray
    delta: np.ndarray
    delta2: np.ndarray


class BoundArrays(NamedTuple):
    """The constraints (:class:`mpc.Constraints`) stage-first: ``u_lo``, ``u_hi (N, m)`` when
    ``has_u``, ``z_lo``, ``z_hi (N+1, n)`` (inf: none) when ``has_z`` (zeros otherwise), the
    controls' barrier weight, the states' soft weight, its relaxation and that squared."""

    has_u: bool
    u_lo: np.ndarray
    u_hi: np.ndarray
    has_z: bool
    z_lo: np.ndarray
    z_hi: np.ndarray
    barrier_weight: float
    soft_weight: float
    relaxation: float
    relaxation2: float


class WindowProblem(NamedTuple):
    """What a window step needs besides its iterate and model: the task's cost, the plan (the end
    terms), the checks and the bounds."""

    cost: CostArrays
    plan: PlanArrays
    checks: CheckArrays
    bounds: BoundArrays


class CallSettings(NamedTuple):
    """The settings of a call (:class:`mpc.RealTimeSettings`, the controller's delay and window)."""

    iterations: int
    push_iterations: int
    push_calls: int
    delay: int
    horizon: int
    step_tolerance: float


class KalmanArrays(NamedTuple):
    """An :class:`estimator.ExtendedKalmanFilter` for the kernels (:func:`kalman_arrays`): its live arrays
    ``state (q,)``, ``covariance (q, q)`` (changed in place), ``measurement_var (6,)``, ``exact (6,)`` bool,
    ``noise_var (q,)``, ``threshold (7,)``, ``gate`` (a push gate), ``push_var (3,)``, ``factors`` (the
    disturbance states are :class:`estimator.ModelFactors`, else there are none); the kernels' scratch
    ``phi``, ``scratch (q, q)``, ``dv (2, 3)``, ``Sig (6, 6)``, ``rhs``, ``X (6, q+1)``, ``seen (6,)`` int,
    ``nu (6,)``; and their results ``gain (q, 6)`` (the Kalman gain of the last update, its first ``k``
    columns) and ``forecast (6,)`` (the state predicted over the delay)."""

    state: np.ndarray
    covariance: np.ndarray
    measurement_var: np.ndarray
    exact: np.ndarray
    noise_var: np.ndarray
    threshold: np.ndarray
    gate: bool
    push_var: np.ndarray
    factors: bool
    phi: np.ndarray
    scratch: np.ndarray
    dv: np.ndarray
    Sig: np.ndarray
    rhs: np.ndarray
    X: np.ndarray
    seen: np.ndarray
    nu: np.ndarray
    gain: np.ndarray
    forecast: np.ndarray


class Workspace(NamedTuple):
    """The window kernels' arrays for windows of up to ``L`` steps (:func:`workspace`), ``s = n + m``:
    the stage QP ``H (L+1, s, s)``, ``AB (L, n, s)``, ``g (L+1, s)``, ``c (L, n)`` and the barriers'
    curvature ``D (L+1, s)``; :func:`kkt.factor_into`'s ``riccati_P (L+1, n, n)``, ``riccati_L (L, m, m)``,
    ``riccati_K (L, m, n)`` and scratch ``factor_PAB (n, s)``, ``factor_Q (s, s)``; :func:`kkt.solve_into`'s
    scratch ``solve_p (L+1, n)``, ``solve_k (L, m)``, ``solve_v (n,)``, ``solve_q (s,)`` and results
    ``step (L+1, s)``, ``multipliers (L, n)``; the barriers' terms ``g_u``, ``h_u (L, m)``, ``g_z``,
    ``h_z (L, n)`` and one check's ``g_check (n,)``, ``H_check (n, n)``."""

    H: np.ndarray
    AB: np.ndarray
    g: np.ndarray
    c: np.ndarray
    D: np.ndarray
    riccati_P: np.ndarray
    riccati_L: np.ndarray
    riccati_K: np.ndarray
    factor_PAB: np.ndarray
    factor_Q: np.ndarray
    solve_p: np.ndarray
    solve_k: np.ndarray
    solve_v: np.ndarray
    solve_q: np.ndarray
    step: np.ndarray
    multipliers: np.ndarray
    g_u: np.ndarray
    h_u: np.ndarray
    g_z: np.ndarray
    h_z: np.ndarray
    g_check: np.ndarray
    H_check: np.ndarray


class Memory(NamedTuple):
    """What a controller keeps from call to call: ``state (1,)`` its counters (:data:`STATE`), ``queue
    (max(delay, 1), m)`` the commands in flight (a ring from ``state.head``), ``acting (m,)`` the
    command acting now, ``u (m,)`` the call's command, the window solution ``Z (L+1, n)``, ``U (L, m)``;
    and the records of each call: ``newton (N,)`` the Newton steps of each planning call, ``estimate``,
    ``std (N, n)`` the filter's estimate and its standard deviation, ``disturbance (N, p)``."""

    state: np.ndarray
    queue: np.ndarray
    acting: np.ndarray
    u: np.ndarray
    Z: np.ndarray
    U: np.ndarray
    newton: np.ndarray
    estimate: np.ndarray
    std: np.ndarray
    disturbance: np.ndarray


def check_arrays(checks, n):
    """The :class:`CheckArrays` of the :class:`mpc.CheckBarrier` s ``checks``."""
    tol = np.zeros((len(checks), n))
    for r, check in enumerate(checks):
        for j, t in check.sides:
            tol[r, j] = t
    tol2 = np.array([[t**2 for t in row] for row in tol.tolist()]).reshape(-1, n)  # Python's powers
    return CheckArrays(step=np.array([ch.step for ch in checks], dtype=np.int64),
                  target=_floats(np.reshape([ch.target for ch in checks], (-1, n))),
                  r2=_floats([ch.radius**2 for ch in checks]), tol=_floats(tol), tol2=_floats(tol2),
                  weight=_floats([ch.weight for ch in checks]), delta=_floats([ch.delta for ch in checks]),
                  delta2=_floats([ch.delta**2 for ch in checks]))


def bound_arrays(constraints, N, n, m):
    """The :class:`BoundArrays` of the :class:`mpc.Constraints` ``constraints`` (state-first there)."""
    c = constraints
    has_u, has_z = c.u_min is not None, c.z_min is not None
    return BoundArrays(has_u=has_u, u_lo=_floats(c.u_min.T) if has_u else np.zeros((N, m)),
                  u_hi=_floats(c.u_max.T) if has_u else np.zeros((N, m)),
                  has_z=has_z, z_lo=_floats(c.z_min.T) if has_z else np.zeros((N + 1, n)),
                  z_hi=_floats(c.z_max.T) if has_z else np.zeros((N + 1, n)),
                  barrier_weight=float(c.barrier_weight), soft_weight=float(c.soft_weight),
                  relaxation=float(c.relaxation), relaxation2=float(c.relaxation**2))


def kalman_arrays(f):
    """The :class:`KalmanArrays` of the :class:`estimator.ExtendedKalmanFilter` ``f``: its live arrays (the
    kernels change ``f``'s estimate in place) and new scratch."""
    fa = f.arrays()
    q, n = fa.state.size, NUMBER_STATES
    return KalmanArrays(state=fa.state, covariance=fa.covariance, measurement_var=fa.measurement_var,
                        exact=fa.exact, noise_var=fa.noise_var, threshold=fa.threshold,
                        gate=fa.push_var is not None,
                        push_var=np.zeros(3) if fa.push_var is None else _floats(fa.push_var),
                        factors=isinstance(f.disturbance_model, estimator.ModelFactors), phi=np.zeros((q, q)),
                        scratch=np.zeros((q, q)), dv=np.zeros((2, 3)), Sig=np.zeros((n, n)),
                        rhs=np.zeros((n, q + 1)), X=np.zeros((n, q + 1)), seen=np.zeros(n, dtype=np.int64),
                        nu=np.zeros(n), gain=np.zeros((q, n)), forecast=np.zeros(n))


def plan_arrays(cost, reference=None):
    """The :class:`PlanArrays` of the :class:`mpc.Reference` ``reference`` for the task ``cost``: its cost-to-go
    the windows' end terms (zeros without one: the polish, whose one window ends at ``N``), and the end term
    at ``N`` the task's terminal cost (:func:`task_terminal`)."""
    N, n, m = cost.horizon_length, cost.n, cost.m
    if reference is None:
        z, u, K = np.zeros((N + 1, n)), np.zeros((N, m)), np.zeros((N, m, n))
        end_H, end_g = np.zeros((N + 1, n, n)), np.zeros((N + 1, n))
    else:
        z, u, K = _floats(reference.z.T), _floats(reference.u.T), _floats(reference.K)
        end_H, end_g = _floats(2 * reference.P), _floats(2 * reference.p)
    end_z = z.copy()
    end_H[N], end_z[N], end_g[N] = task_terminal(cost)
    return PlanArrays(z=z, u=u, K=K, end_H=end_H, end_z=end_z, end_g=end_g)


def window_problem(cost, constraints, checks=(), reference=None):
    """The :class:`WindowProblem` of the task ``cost`` under the :class:`mpc.Constraints` ``constraints`` with
    the :class:`mpc.CheckBarrier` s ``checks``, the plan that of ``reference`` (:func:`plan_arrays`)."""
    N, n, m = cost.horizon_length, cost.n, cost.m
    return WindowProblem(cost=cost_arrays(cost, N), plan=plan_arrays(cost, reference), checks=check_arrays(checks, n),
                         bounds=bound_arrays(constraints, N, n, m))


def workspace(L, n, m):
    """A :class:`Workspace` for windows of up to ``L`` steps."""
    s = n + m
    return Workspace(H=np.zeros((L + 1, s, s)), AB=np.zeros((L, n, s)), g=np.zeros((L + 1, s)), c=np.zeros((L, n)),
                     D=np.zeros((L + 1, s)), riccati_P=np.zeros((L + 1, n, n)), riccati_L=np.zeros((L, m, m)),
                     riccati_K=np.zeros((L, m, n)), factor_PAB=np.zeros((n, s)), factor_Q=np.zeros((s, s)),
                     solve_p=np.zeros((L + 1, n)), solve_k=np.zeros((L, m)), solve_v=np.zeros(n),
                     solve_q=np.zeros(s), step=np.zeros((L + 1, s)), multipliers=np.zeros((L, n)),
                     g_u=np.zeros((L, m)), h_u=np.zeros((L, m)), g_z=np.zeros((L, n)), h_z=np.zeros((L, n)),
                     g_check=np.zeros(n), H_check=np.zeros((n, n)))


# ---------------------------------------------------------------------------
# kernels: the model
# ---------------------------------------------------------------------------
@_kernel
def _commands(u, d, e1, e2, dv):
    """:meth:`estimator.ModelFactors._commands` and ``dv/dd (2, 3)`` into ``dv``: returns ``(v1, v2)``."""
    k_t, k_r, k_2 = d[0], d[1], d[2]
    rotor2 = e2 * u[1]
    total, difference = e1 * u[0] + k_2 * rotor2, e1 * u[0] - k_2 * rotor2
    dv[0, 0], dv[0, 1], dv[0, 2] = 0.5 * total, 0.5 * difference, 0.5 * (rotor2 * (k_t - k_r))
    dv[1, 0], dv[1, 1], dv[1, 2] = 0.5 * total, 0.5 * -difference, 0.5 * (rotor2 * (k_t + k_r))
    return 0.5 * (k_t * total + k_r * difference), 0.5 * (k_t * total - k_r * difference)


@_kernel
def _clip(x):
    """``np.clip(x, *estimator.FACTOR_RANGE)`` (NaN stays NaN)."""
    if x < _FACTOR_LO:
        return _FACTOR_LO
    if x > _FACTOR_HI:
        return _FACTOR_HI
    return x


@_kernel
def _copy(source, target):
    """``target[:] = source`` for two 1-d arrays of the same length, as a loop (an array-to-array slice
    assignment brings in Numba's shape-mismatch error, about 3 s of compilation the first time)."""
    for r in range(target.shape[0]):
        target[r] = source[r]


@_kernel
def window_parameters(model, factors, d):
    """The window model: ``model`` with the disturbance ``d`` applied as
    :meth:`estimator.ModelFactors.model_with` does (factors clipped to 0.5..2), or ``model`` itself
    (``factors`` False)."""
    if factors:
        return ModelParameters(mass=model.mass / _clip(d[0]), inertia=model.inertia / _clip(d[1]), length=model.length,
                               gravity=model.gravity, dt=model.dt, e1=model.e1, e2=_clip(d[2]) * model.e2)
    return model


# ---------------------------------------------------------------------------
# kernels: the filter (estimator.ExtendedKalmanFilter, in place on its arrays)
# ---------------------------------------------------------------------------
@_kernel
def filter_predict(kalman, u, model):
    """:meth:`estimator.ExtendedKalmanFilter.predict`: ``kalman.state``, ``kalman.covariance`` in place
    through one step of the command ``u (2,)``."""
    a, P, phi, scratch, dv = kalman.state, kalman.covariance, kalman.phi, kalman.scratch, kalman.dv
    dt = model.dt
    q = a.shape[0]
    if kalman.factors:
        v1, v2 = _commands(u, a[NUMBER_STATES:], model.e1, model.e2, dv)
    else:
        v1, v2 = u[0] * model.e1, u[1] * model.e2
    theta = a[4]
    s, c = math.sin(theta), math.cos(theta)
    a14, a34, b1, b3, b5 = _jacobian_terms(s, c, v1 + v2, model.mass, model.inertia, model.length, dt)
    phi[:] = 0.0
    for r in range(q):
        phi[r, r] = 1.0
    phi[0, 1] = phi[2, 3] = phi[4, 5] = dt
    phi[1, 4] = a14
    phi[3, 4] = a34
    if kalman.factors:  # F_d = B dv/dd, B the unit-efficiency control Jacobian at v
        for j in range(3):
            phi[1, NUMBER_STATES + j] = b1 * dv[0, j] + b1 * dv[1, j]
            phi[3, NUMBER_STATES + j] = b3 * dv[0, j] + b3 * dv[1, j]
            phi[5, NUMBER_STATES + j] = b5 * dv[0, j] + -b5 * dv[1, j]
    _euler(a, v1, v2, model, a)
    for r in range(q):  # P = phi P phi' + diag(noise_var)
        for col in range(q):
            acc = 0.0
            for k in range(q):
                acc += phi[r, k] * P[k, col]
            scratch[r, col] = acc
    for r in range(q):
        for col in range(q):
            acc = 0.0
            for k in range(q):
                acc += scratch[r, k] * phi[col, k]
            P[r, col] = acc
        P[r, r] += kalman.noise_var[r]


@_kernel
def _spd_solve(Sig, k, rhs, X, width):
    """``X[:k, :width] = Sig^-1 rhs`` by Cholesky of ``Sig[:k, :k]`` (its lower triangle is overwritten by
    the factor); False, ``X`` untouched, when ``Sig`` is not positive definite (LAPACK's ``dpotrf`` test)."""
    for i in range(k):
        for j in range(i + 1):
            acc = Sig[i, j]
            for r in range(j):
                acc -= Sig[i, r] * Sig[j, r]
            if i == j:
                if not acc > 0.0:
                    return False
                Sig[i, i] = math.sqrt(acc)
            else:
                Sig[i, j] = acc / Sig[j, j]
    for col in range(width):
        for i in range(k):
            acc = rhs[i, col]
            for r in range(i):
                acc -= Sig[i, r] * X[r, col]
            X[i, col] = acc / Sig[i, i]
        for i in range(k - 1, -1, -1):
            acc = X[i, col]
            for r in range(i + 1, k):
                acc -= Sig[r, i] * X[r, col]
            X[i, col] = acc / Sig[i, i]
    return True


@_kernel
def _pinv_solve(S, rhs, X, k, width):
    """``X[:k, :width] = pinv(S) rhs`` for the symmetric ``S (k, k)`` (overwritten), as
    ``numpy.linalg.pinv(S, rcond=1e-12, hermitian=True)``: eigenvalues below ``1e-12`` of the largest
    dropped.  The eigenvectors by cyclic Jacobi rotations (the same pseudo-inverse up to rounding;
    only a singular innovation covariance comes here: exact components already known exactly)."""
    V = np.zeros((k, k))
    for i in range(k):
        V[i, i] = 1.0
    for _ in range(50):
        off = 0.0
        for i in range(k):
            for j in range(i):
                off += S[i, j] * S[i, j]
        if off == 0.0:
            break
        for p in range(k - 1):
            for q in range(p + 1, k):
                if S[p, q] == 0.0:
                    continue
                theta = (S[q, q] - S[p, p]) / (2.0 * S[p, q])
                t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for r in range(k):  # S <- J' S J
                    a, b = S[r, p], S[r, q]
                    S[r, p], S[r, q] = c * a - s * b, s * a + c * b
                for r in range(k):
                    a, b = S[p, r], S[q, r]
                    S[p, r], S[q, r] = c * a - s * b, s * a + c * b
                for r in range(k):
                    a, b = V[r, p], V[r, q]
                    V[r, p], V[r, q] = c * a - s * b, s * a + c * b
    cutoff = 0.0
    for r in range(k):
        cutoff = max(cutoff, abs(S[r, r]))
    cutoff *= 1e-12
    for i in range(k):
        for col in range(width):
            X[i, col] = 0.0
    for r in range(k):
        lam = S[r, r]
        if abs(lam) > cutoff:
            for i in range(k):
                w = V[i, r] / lam
                for j in range(k):
                    for col in range(width):
                        X[i, col] += w * V[j, r] * rhs[j, col]


@_kernel
def _innovation_solve(kalman, k):
    """``H P`` into ``kalman.rhs[:k, :q]``, ``nu`` into ``kalman.rhs[:k, q]`` and ``Sig^-1 rhs`` into
    ``kalman.X`` (as :meth:`estimator.ExtendedKalmanFilter._solve`); returns the NIS ``nu' Sig^-1 nu``."""
    P, r_var, seen, nu = kalman.covariance, kalman.measurement_var, kalman.seen, kalman.nu
    Sig, rhs, X = kalman.Sig, kalman.rhs, kalman.X
    q = P.shape[0]
    for ii in range(k):
        for col in range(q):
            rhs[ii, col] = P[seen[ii], col]
        rhs[ii, q] = nu[ii]
        for jj in range(k):
            Sig[ii, jj] = P[seen[ii], seen[jj]]
        Sig[ii, ii] += r_var[seen[ii]]
    if not _spd_solve(Sig, k, rhs, X, q + 1):  # singular: the pseudo-inverse (Sig again, unfactored)
        S = np.empty((k, k))
        for ii in range(k):
            for jj in range(k):
                S[ii, jj] = P[seen[ii], seen[jj]]
            S[ii, ii] += r_var[seen[ii]]
        _pinv_solve(S, rhs, X, k, q + 1)
    nis = 0.0
    for ii in range(k):
        nis += nu[ii] * X[ii, q]
    return nis


@_kernel
def _measured(y, seen):
    """The components of ``y`` that are not NaN into ``seen``; returns how many (in a function of its own so
    that the count is typed as an integer, not as the literal 0 it starts from: a literal would compile
    the solves twice)."""
    k = 0
    for i in range(NUMBER_STATES):
        if not math.isnan(y[i]):
            seen[k] = i
            k += 1
    return k


@_kernel
def filter_update(kalman, y):
    """:meth:`estimator.ExtendedKalmanFilter.update` with ``y (6,)`` (NaN: missing), in place on
    ``kalman.state``, ``kalman.covariance``; the gain into ``kalman.gain[:, :k]``.  Returns ``(k, nis,
    pushed)``: the measured components (0: no update), the NIS and whether the push gate fired."""
    a, P, seen, nu = kalman.state, kalman.covariance, kalman.seen, kalman.nu
    X, rhs, gain = kalman.X, kalman.rhs, kalman.gain
    q = a.shape[0]
    k = _measured(y, seen)
    if k == 0:
        return 0, np.nan, False
    for ii in range(k):
        nu[ii] = y[seen[ii]] - a[seen[ii]]
    nis, pushed = np.nan, False
    for attempt in range(2):
        eps = _innovation_solve(kalman, k)
        if attempt == 1:
            break
        nis = eps
        pushed = kalman.gate and nis > kalman.threshold[k]
        if not pushed:
            break
        for jj in range(3):  # a jump of vx, vy, omega: forget their correlations, widen their variances
            J = 2 * jj + 1
            var = P[J, J] + kalman.push_var[jj]
            P[J, :] = 0.0
            P[:, J] = 0.0
            P[J, J] = var
    for row in range(q):
        acc = 0.0
        for ii in range(k):
            gain[row, ii] = X[ii, row]
            acc += X[ii, row] * nu[ii]
        a[row] += acc
    for row in range(q):  # P -= K H P (H P in rhs)
        for col in range(q):
            acc = 0.0
            for ii in range(k):
                acc += gain[row, ii] * rhs[ii, col]
            P[row, col] -= acc
    for row in range(q):  # P = (P + P') / 2
        for col in range(row + 1):
            s = P[row, col] + P[col, row]
            P[row, col] = s * 0.5
            P[col, row] = s * 0.5
    for ii in range(k):  # components measured exactly: the measurement, no variance left
        i = seen[ii]
        if kalman.exact[i]:
            a[i] = y[i]
            P[i, :] = 0.0
            P[:, i] = 0.0
    return k, nis, pushed


@_kernel
def filter_forecast(kalman, queue, delay, head, model):
    """:meth:`estimator.ExtendedKalmanFilter.forecast_through` the ``delay`` commands of ``queue (., 2)``
    oldest first from row ``head`` (a ring of ``delay`` rows), ``d`` held: the state into ``kalman.forecast``."""
    a, out = kalman.state, kalman.forecast
    for r in range(NUMBER_STATES):
        out[r] = a[r]
    for r in range(delay):
        u = queue[(head + r) % delay]
        if kalman.factors:
            v1, v2 = _commands(u, a[NUMBER_STATES:], model.e1, model.e2, kalman.dv)
        else:
            v1, v2 = u[0] * model.e1, u[1] * model.e2
        _euler(out, v1, v2, model, out)


# ---------------------------------------------------------------------------
# kernels: the window problem
# ---------------------------------------------------------------------------
@_kernel
def _relaxed_log(s, delta, delta2):
    """The first and second derivative of the relaxed barrier ``B(s)`` (:class:`mpc.Constraints`) at one
    number: ``(d1, d2)`` (``delta2 = delta**2``)."""
    if s >= delta:
        return -1.0 / s, 1.0 / s**2
    return (s - 2 * delta) / delta2, 1.0 / delta2


@_entry
def constraint_terms(start, L, U, Z, bounds, work):
    """The gradients and curvatures of the :class:`mpc.Constraints`' barriers at the controls ``U[:L]`` of steps
    ``start..`` and the states ``Z[1:L+1]`` under the :class:`BoundArrays` ``bounds``: into ``work.g_u``,
    ``work.h_u`` ``(., m)`` and ``work.g_z``, ``work.h_z`` ``(., n)`` (rows ``:L``)."""
    mu, w, delta, delta2 = bounds.barrier_weight, bounds.soft_weight, bounds.relaxation, bounds.relaxation2
    g_u, h_u, g_z, h_z = work.g_u, work.h_u, work.g_z, work.h_z
    m, n = NUMBER_CONTROLS, NUMBER_STATES
    if bounds.has_u:
        u_lo, u_hi = bounds.u_lo, bounds.u_hi
        for k in range(L):
            for i in range(m):
                s_l, s_u = U[k, i] - u_lo[start + k, i], u_hi[start + k, i] - U[k, i]
                g_u[k, i] = mu * (1.0 / s_u - 1.0 / s_l)
                h_u[k, i] = mu * (1.0 / s_l**2 + 1.0 / s_u**2)
    if bounds.has_z:
        g_z[:L] = 0.0
        h_z[:L] = 0.0
        for side in range(2):
            bound = bounds.z_lo if side == 0 else bounds.z_hi
            sign = 1.0 if side == 0 else -1.0
            for k in range(L):
                for i in range(n):
                    b = bound[start + 1 + k, i]
                    if math.isfinite(b):
                        d1, d2 = _relaxed_log(sign * (Z[k + 1, i] - b), delta, delta2)
                        g_z[k, i] += w * sign * d1
                        h_z[k, i] += w * d2


@_kernel
def check_terms(z, checks, r, work):
    """The barrier of the :class:`mpc.CheckBarrier` ``r`` of ``checks`` (:class:`CheckArrays`) at ``z (n,)``:
    the gradient into ``work.g_check (n,)``, the Hessian into ``work.H_check (n, n)``."""
    target, r2, tol, tol2 = checks.target[r], checks.r2[r], checks.tol[r], checks.tol2[r]
    w, delta, delta2 = checks.weight[r], checks.delta[r], checks.delta2[r]
    g, Hc = work.g_check, work.H_check
    n = z.shape[0]
    g[:] = 0.0
    Hc[:] = 0.0
    e0, e2 = z[0] - target[0], z[2] - target[2]
    two = r2 * 0.0 + 2.0  # an exponent known at run time only: pow(), as NumPy's scalars square, not e * e
    s = 1.0 - (math.pow(e0, two) + math.pow(e2, two)) / r2
    d1, d2 = _relaxed_log(s, delta, delta2)
    ds0, ds2 = -2 * e0 / r2, -2 * e2 / r2
    g[0] += w * d1 * ds0
    g[2] += w * d1 * ds2
    curve = d1 * 2.0 / r2
    Hc[0, 0] += w * (d2 * (ds0 * ds0) - curve * 1.0)
    Hc[0, 2] += w * (d2 * (ds0 * ds2) - curve * 0.0)
    Hc[2, 0] += w * (d2 * (ds2 * ds0) - curve * 0.0)
    Hc[2, 2] += w * (d2 * (ds2 * ds2) - curve * 1.0)
    for j in range(n):
        if tol[j] > 0.0:
            e = z[j] - target[j]
            a1, a2 = _relaxed_log(1.0 - e / tol[j], delta, delta2)
            b1, b2 = _relaxed_log(1.0 + e / tol[j], delta, delta2)
            g[j] += w * (b1 - a1) / tol[j]
            Hc[j, j] += w * (a2 + b2) / tol2[j]


@_kernel
def _largest_step(s, ds, tau):
    """:func:`sqp.largest_step` of one pair; inf where NumPy would overflow."""
    if ds < 0:
        return -tau * s / ds
    return 1.0


@_kernel
def fraction_to_boundary(start, L, U, dU, bounds, tau):
    """``min(sqp.largest_step(U - u_lo, dU, tau), sqp.largest_step(u_hi - U, -dU, tau))`` over the
    window's controls ``U[:L]``, ``dU[:L]`` (the :class:`BoundArrays` ``bounds.u_lo``, ``bounds.u_hi``);
    inf when a ratio overflows (NumPy raises there)."""
    u_lo, u_hi = bounds.u_lo, bounds.u_hi
    lower, upper = 1.0, 1.0
    for k in range(L):
        for i in range(NUMBER_CONTROLS):
            lower = min(lower, _largest_step(U[k, i] - u_lo[start + k, i], dU[k, i], tau))
            upper = min(upper, _largest_step(u_hi[start + k, i] - U[k, i], -dU[k, i], tau))
            if math.isinf(lower) or math.isinf(upper):
                return np.inf
    return min(lower, upper)


@_entry
def window_step(start, L, Z, U, model, problem, work):
    """One Gauss-Newton step of the window's fixed-barrier problem, in place on ``Z[:L+1]``, ``U[:L]``
    (the window ``[start, stop)``, ``stop = start + L``), for the window's ``model``, with the end term of
    ``stop`` (``problem.plan``).  Unknowns: the controls and the states after the first (multiple
    shooting, the measured state fixed); the task's running cost (:func:`stage_qp`), the end term, the
    checks' boxes and the barriers' diagonal curvature and gradient; one Riccati solve of this positive
    definite system, taken in full, shortened only by the fraction-to-boundary rule for the controls.
    Returns False where the NumPy step raises (non-finite numbers, a factorization that fails)."""
    cost, plan, checks, bounds = problem.cost, problem.plan, problem.checks, problem.bounds
    H, g, D = work.H, work.g, work.D
    n, m = NUMBER_STATES, NUMBER_CONTROLS  # constants: the loops over them unrolled
    stop, N = start + L, cost.u_ref.shape[0]
    for k in range(L + 1):  # get_linearization checks its arguments
        for i in range(n):
            if not math.isfinite(Z[k, i]):
                return False
        if k < L:
            for i in range(m):
                if not math.isfinite(U[k, i]):
                    return False
    if not stage_qp(Z, U, start, L, cost, model, work.H, work.AB, work.g, work.c):
        return False
    for i in range(n):  # the end term
        acc = 0.0
        for j in range(n):
            H[L, i, j] = plan.end_H[stop, i, j]
            acc += plan.end_H[stop, i, j] * (Z[L, j] - plan.end_z[stop, j])
        g[L, i] = plan.end_g[stop, i] + acc
    for r in range(checks.step.shape[0]):  # the success checks' boxes inside the window
        k = checks.step[r] - start
        if 0 < k <= L:
            check_terms(Z[k], checks, r, work)
            for i in range(n):
                g[k, i] += work.g_check[i]
                for j in range(n):
                    H[k, i, j] += work.H_check[i, j]
    D[:L + 1] = 0.0
    constraint_terms(start, L, U, Z, bounds, work)
    if bounds.has_u:
        for k in range(L):
            for i in range(m):
                g[k, n + i] += work.g_u[k, i]
                D[k, n + i] += work.h_u[k, i]
    if bounds.has_z:
        if stop < N:  # the cost-to-go that ends the window already holds the bound at its end
            work.g_z[L - 1] = 0.0
            work.h_z[L - 1] = 0.0
        for k in range(L):
            for i in range(n):
                g[k + 1, i] += work.g_z[k, i]
                D[k + 1, i] += work.h_z[k, i]
    for k in range(L + 1):
        for i in range(n + m):
            if not (math.isfinite(g[k, i]) and math.isfinite(D[k, i])):
                return False
    w = work
    if kkt.quadrotor_factor_into(H[:L + 1], w.AB[:L], D[:L + 1], 0.0, w.riccati_P[:L + 1], w.riccati_L[:L],
                                 w.riccati_K[:L], w.factor_PAB, w.factor_Q):
        return False
    kkt.quadrotor_solve_into(w.riccati_P[:L + 1], w.riccati_L[:L], w.riccati_K[:L], w.AB[:L], g[:L + 1], w.c[:L],
                             w.solve_p[:L + 1], w.solve_k[:L], w.solve_v, w.solve_q, w.step[:L + 1],
                             w.multipliers[:L])
    W = w.step
    alpha = 1.0
    if bounds.has_u:
        alpha = fraction_to_boundary(start, L, U, W[:L, n:], bounds, TAU)
        if not math.isfinite(alpha):
            return False
    for k in range(L + 1):
        for i in range(n):
            Z[k, i] = Z[k, i] + alpha * W[k, i]
        if k < L:
            for i in range(m):
                U[k, i] = U[k, i] + alpha * W[k, n + i]
    return True


# ---------------------------------------------------------------------------
# kernel: one call of the controller
# ---------------------------------------------------------------------------
@njit(cache=True)
def _controller_call(y, i, first, model, settings, cost, plan, checks, bounds, kalman, work, memory):
    """One call of :class:`RealTimeController` after its argument checks (``first``: the
    filter was just reset to the first measurement), for the nominal ``model``.  The thrust into
    ``memory.u``; returns 1 if the push gate fired, else 0.

    The groups come as plain tuples (``tuple(group)``, bound to these parameters by name in
    :func:`_plain_arguments`) and are named here again by their own classes: Numba's dispatcher types
    a plain tuple of arrays in C and a named one in Python, which costs ~15 us a call with these ~90
    arrays and numbers.  (In this kernel, not in a wrapper around it: a wrapper's compilation would
    optimize this kernel's code once more, ~6 s.)"""
    model, settings = ModelParameters(*model), CallSettings(*settings)
    problem = WindowProblem(cost=CostArrays(*cost), plan=PlanArrays(*plan), checks=CheckArrays(*checks),
                            bounds=BoundArrays(*bounds))
    plan, bounds, checks = problem.plan, problem.bounds, problem.checks
    kalman, work, memory = KalmanArrays(*kalman), Workspace(*work), Memory(*memory)
    st = memory.state[0]
    queue, acting, u_out, Z, U = memory.queue, memory.acting, memory.u, memory.Z, memory.U
    a, P = kalman.state, kalman.covariance
    n = NUMBER_STATES
    N = problem.cost.u_ref.shape[0]
    delay = settings.delay
    # 1. estimate
    if not first:
        filter_predict(kalman, acting, model)
    k_seen, eps, pushed = filter_update(kalman, y)
    st.nis = eps
    st.seen = k_seen
    if pushed:
        st.boost = settings.push_calls
    window = window_parameters(model, kalman.factors, a[n:])
    head = st.head
    filter_forecast(kalman, queue, delay, head, model)
    z_f = kalman.forecast
    # 2. plan
    j = i + delay
    if j < N:
        stop = min(j + settings.horizon, N)
        L = stop - j
        start, old = st.start, st.length
        if start < 0 or not start <= j < start + old:  # (re)start from the reference
            for k in range(L + 1):
                _copy(plan.z[j + k], Z[k])
            for k in range(L):
                _copy(plan.u[j + k], U[k])
        else:  # shift by the elapsed steps; the tail comes from the reference
            shift = j - start
            for k in range(L + 1):
                _copy(Z[k + shift] if k + shift <= old else plan.z[j + k], Z[k])
            for k in range(L):
                _copy(U[k + shift] if k + shift < old else plan.u[j + k], U[k])
        _copy(z_f, Z[0])
        steps = settings.iterations
        if st.boost:
            st.boost -= 1
            for r in range(checks.step.shape[0]):
                if j < checks.step[r] <= stop:  # a stiff box in this window
                    steps = max(settings.iterations, settings.push_iterations)
        memory.newton[st.steps] = steps
        st.steps += 1
        ok = True
        for step in range(steps):
            ok = window_step(j, L, Z, U, window, problem, work)
            if not ok or step + 1 == steps:
                break
            largest = 0.0  # the full Newton step's largest control change: converged below the tolerance
            for k in range(L):
                for r in range(NUMBER_CONTROLS):
                    largest = max(largest, abs(work.step[k, n + r]))
            if largest < settings.step_tolerance:
                memory.newton[st.steps - 1] = step + 1
                break
        if ok:
            for k in range(L + 1):
                for r in range(n):
                    ok = ok and math.isfinite(Z[k, r])
            for k in range(L):
                for r in range(U.shape[1]):
                    ok = ok and math.isfinite(U[k, r])
        if ok:
            st.start, st.length = j, L
            _copy(U[0], u_out)
        else:  # never crash in flight: the reference's feedback law, inside the thrust limits, and restart
            st.fallbacks += 1
            st.start = -1
            for r in range(U.shape[1]):
                acc = 0.0
                for col in range(n):
                    acc += plan.K[j, r, col] * (z_f[col] - plan.z[j, col])
                u = plan.u[j, r] + acc
                if bounds.has_u:
                    lo, hi = bounds.u_lo[j, r], bounds.u_hi[j, r]
                    margin = min(0.05, 0.01 * (hi - lo))
                    if u < lo + margin:
                        u = lo + margin
                    if u > hi - margin:
                        u = hi - margin
                u_out[r] = u
    else:  # it would act after the task's end: keep the last command
        _copy(queue[(head - 1) % delay] if delay else acting, u_out)
    # the commands in flight: the oldest acts now
    if delay:
        _copy(queue[head], acting)
        _copy(u_out, queue[head])
        st.head = (head + 1) % delay
    else:
        _copy(u_out, acting)
    # 3. the records
    call = st.calls
    for r in range(n):
        memory.estimate[call, r] = a[r]
        memory.std[call, r] = math.sqrt(max(P[r, r], 0.0))
    for r in range(a.shape[0] - n):
        memory.disturbance[call, r] = a[n + r]
    st.calls = call + 1
    return 1 if pushed else 0


#: The kernels a controller loads from Numba's cache (or compiles): the polish's and the call's.
KERNELS = (window_step, constraint_terms, _controller_call)


compilation.stamp_caches(globals(), __name__)


# ---------------------------------------------------------------------------
# the controller
# ---------------------------------------------------------------------------
def step_index(i, N):
    """The step ``i`` of a controller call as an int in ``0..N-1``; ``ValueError`` naming it otherwise."""
    if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 0 <= i < N:
        raise ValueError(f"i must be an integer step index in 0..{N - 1}, got {i!r}")
    return int(i)


def unsupported(cost, model, kalman_filter):
    """Why :class:`RealTimeController` cannot fly this case (a sentence), or None when it can: a model
    that declares itself a planar quadrotor (:func:`quadrotor.quadrotor_parameters`, whatever its
    class), the filter on that model with the :class:`estimator.ModelFactors` disturbance or none, 6
    states and 2 controls."""
    if quadrotor.quadrotor_parameters(model) is None:
        return f"the model ({type(model).__name__}) does not declare itself a planar quadrotor " \
               "(quadrotor.quadrotor_parameters); for another model use replanning.replanning_controller"
    d = kalman_filter.disturbance_model
    # NoDisturbance exactly: its subclasses (ControlOffset) are other disturbance states
    if not (isinstance(d, estimator.ModelFactors) or type(d) is estimator.NoDisturbance):
        return f"the filter's disturbance model is {type(d).__name__}, not the model factors or none"
    if not kalman_filter.model == model:
        return "the filter's model is not the controller's"
    if (cost.n, cost.m) != (NUMBER_STATES, NUMBER_CONTROLS):
        return f"the cost has {cost.n} states and {cost.m} controls, not 6 and 2"
    return None


def check_reference(reference, cost):
    """``ValueError`` unless ``reference`` holds a plan for ``cost``'s task, by what it holds (whatever
    its class: an :class:`mpc.Reference` pickled elsewhere passes): arrays ``z (n, N+1)``, ``u (m, N)``,
    ``P (N+1, n, n)``, ``p (N+1, n)``, ``K (N, m, n)``, every number finite."""
    N, n, m = cost.horizon_length, cost.n, cost.m
    shapes = {"z": (n, N + 1), "u": (m, N), "P": (N + 1, n, n), "p": (N + 1, n), "K": (N, m, n)}
    for name, shape in shapes.items():
        value = getattr(reference, name, None)
        if not isinstance(value, np.ndarray) or value.shape != shape:
            raise ValueError(f"reference.{name} must be an array of shape {shape} (an mpc.Reference from "
                             f"mpc.reference_plan for this cost), got {getattr(value, 'shape', value)!r}")
        if not np.isfinite(value).all():
            raise ValueError(f"reference.{name} has a number that is not finite")


def task_terminal(cost):
    """The window end term at ``N``: the task's own terminal cost, ``(2 Q_N, z_ref_N, 0)``."""
    N = cost.horizon_length
    z_ref = cost.z_ref[:, N] if cost.z_ref.ndim == 2 else cost.z_ref
    return 2 * np.asarray(cost.Q_N, dtype=float), np.asarray(z_ref, dtype=float), np.zeros(cost.n)


# ---------------------------------------------------------------------------
# the offline polish of the reference (mpc.reference_plan)
# ---------------------------------------------------------------------------
def polish(cost, model, constraints, z, u, max_steps):
    """The reference's barrier problem (the one the controller solves on line, over the whole horizon) from
    the plan ``z (n, N+1)``, ``u (m, N)`` inside its control bounds: up to ``max_steps`` Newton steps
    (:func:`window_step`), the rollout of the result and the barriers' gradient and curvature there.
    Returns ``(z, u, G, D)``, ``G``, ``D`` ``(N+1, n+m)`` stage-first as :meth:`ocp.Problem.gains` takes
    them; ``ValueError`` when a step fails or the rollout overflows."""
    N, n, m = cost.horizon_length, cost.n, cost.m
    Z, U = _floats(z.T), _floats(u.T)
    problem = window_problem(cost, constraints)
    bounds = problem.bounds
    work, parameters = workspace(N, n, m), model_parameters(model)
    with compilation.first_compilation("the real-time window step (the reference's polish)",
                                       (window_step, constraint_terms)):
        for _ in range(max_steps):
            previous = U.copy()
            if not window_step(0, N, Z, U, parameters, problem, work):
                raise ValueError("the reference plan's barrier problem failed (a Newton step that is not finite)")
            if np.abs(U - previous).max() < 1e-9 * max(1.0, np.abs(U).max()):
                break
        z, u = ocp.model_rollout(model, Z[0], U.T)
        if z is None:
            raise ValueError("the reference plan's rollout overflows")
        constraint_terms(0, N, U, _floats(z.T), bounds, work)
    G, D = np.zeros((N + 1, n + m)), np.zeros((N + 1, n + m))
    if bounds.has_u:
        G[:N, n:], D[:N, n:] = work.g_u, work.h_u
    if bounds.has_z:
        G[1:, :n], D[1:, :n] = work.g_z, work.h_z
    return z, u, G, D


# ---------------------------------------------------------------------------
# the controller
# ---------------------------------------------------------------------------
_WARM = []  # the kernels have run in this process


def _plain_arguments(**groups):
    """The groups of :func:`_controller_call` after ``(y, i, first)``, by their parameters' names, as the
    plain tuples it takes, in its order."""
    names = list(inspect.signature(_controller_call.py_func).parameters)[3:]
    if sorted(names) != sorted(groups):
        raise TypeError(f"_controller_call takes {names}, got {sorted(groups)}")
    return tuple(tuple(groups[name]) for name in names)


class RealTimeController:
    """Real-time iteration MPC ``controller(y, i) -> u`` (built by :func:`mpc.mpc_controller`), each call one
    compiled kernel (module docstring).

    Every call does a bounded amount of work:

    1. **estimate**: the extended Kalman filter (:class:`estimator.ExtendedKalmanFilter`, its arrays
       changed in place) predicts with the control that acted over the last step and updates with the
       measurement ``y`` of step ``i`` (exact when ``measurement_std`` is None; NaN components are missing
       otherwise); its disturbance states estimate the model error (the plant's mass, inertia and rotor
       2's share);
    2. **delay**: it predicts the estimate forward through the ``delay_steps`` controls already sent, to
       the step ``j = i + delay_steps`` the new control will act at;
    3. **plan**: shifts the previous window solution, puts the predicted state in front, takes the
       settings' ``iterations`` Newton steps (``push_iterations`` in the calls after a push) of the window
       problem from step ``j`` with the filter's model (:func:`window_step`), fewer once a full step changes
       no control by the settings' ``step_tolerance`` (converged), and returns the window's first control.

    No call waits for a line search or a regularization loop, so no call costs more than its steps.  A
    window that fails (a non-finite number) falls back on the reference's feedback law, inside the thrust
    limits.

    Made from the task's ``cost``, the ``model`` (a planar quadrotor, :func:`unsupported`), the
    :class:`mpc.Constraints`, the offline :class:`mpc.Reference`, the ``kalman_filter`` (this controller's
    from now on), ``horizon_length`` steps per window, ``delay_steps``, the ``checks``
    (:class:`mpc.CheckBarrier` s) and the :class:`mpc.RealTimeSettings`.

    Attributes: those arguments (``filter`` the Kalman filter, ``checks``); ``call_times``, ``cpu_times``
    (lists of wall and thread CPU seconds of every call), ``newton_steps`` (the Newton steps of each
    planning call), ``estimates``, ``estimate_std``, ``disturbances`` (``(6, calls)``, ``(6, calls)``,
    ``(p, calls)``), ``prediction_model`` (the model the windows predict with, the filter's),
    ``fallbacks``, :meth:`terminal` and :meth:`reset` (forget the window, the filter's estimates, the
    commands in flight and the records, to start another run).  It pickles.
    """

    def __init__(self, cost, model, constraints, reference, kalman_filter, *, horizon_length, delay_steps=0,
                 checks=(), settings):
        reason = unsupported(cost, model, kalman_filter)
        if reason is not None:
            raise ValueError(f"the real-time controller cannot fly this case: {reason}")
        self.cost, self.model, self.constraints, self.reference = cost, model, constraints, reference
        self.filter, self.delay_steps, self.settings = kalman_filter, delay_steps, settings
        self.horizon_length, self.checks = horizon_length, list(checks)
        ref, f, s = reference, kalman_filter, settings
        N, n, m = cost.horizon_length, cost.n, cost.m
        Lmax = min(self.horizon_length, N)
        self._model = model_parameters(self.model)
        self._problem = window_problem(cost, constraints, self.checks, reference)
        self._kernel_settings = CallSettings(iterations=int(s.iterations), push_iterations=int(s.push_iterations),
                                             push_calls=int(s.push_calls), delay=int(self.delay_steps),
                                             horizon=int(self.horizon_length),
                                             step_tolerance=float(s.step_tolerance))
        self._kalman = kalman_arrays(f)
        q = self._kalman.state.size
        self._work = workspace(Lmax, n, m)
        hover = self.model.u_hover  # the commands in flight before the first call (as the oracle's)
        self._hover = _floats(ref.u[:, 0] if hover is None else hover)
        self._memory = Memory(state=np.zeros(1, dtype=STATE), queue=np.zeros((max(self.delay_steps, 1), m)),
                              acting=np.zeros(m), u=np.zeros(m), Z=np.zeros((Lmax + 1, n)), U=np.zeros((Lmax, m)),
                              newton=np.zeros(N, dtype=np.int64), estimate=np.zeros((N, n)), std=np.zeros((N, n)),
                              disturbance=np.zeros((N, q - n)))
        self._times, self._cpu = np.zeros(N), np.zeros(N)
        p = self._problem
        self._arguments = _plain_arguments(model=self._model, settings=self._kernel_settings, cost=p.cost, plan=p.plan,
                                           checks=p.checks, bounds=p.bounds, kalman=self._kalman, work=self._work,
                                           memory=self._memory)
        self.reset()
        if not _WARM:  # load the kernels (from Numba's cache, or compile them) now, not in the first call
            _WARM.append(True)
            self._load_kernels()

    def _load_kernels(self):
        """One call (then :meth:`reset`): Numba loads the kernels from its cache, or compiles them once
        after an install, which takes a while and is said (:func:`compilation.first_compilation`)."""
        with compilation.first_compilation("the real-time controller's kernels", (_controller_call,)):
            self(self._problem.plan.z[0].copy(), 0)
        self.reset()

    def reset(self):
        """Forget the window solution, the filter's estimates, the commands in flight and the records."""
        self._memory.state[:] = 0
        self._memory.state["start"] = -1
        self._next = None
        self._memory.queue[:] = self._hover
        self._memory.acting[:] = 0.0
        self.filter.reset()

    def set_reference(self, reference):
        """Track ``reference`` (an :class:`mpc.Reference` for this task, say re-planned in flight by
        ``mpc.reference_plan(cost, model=controller.prediction_model, ...)``) from the next call on: its
        plan, cost-to-go and fallback gains replace the old ones in place; the window keeps its solution
        (the tail it adds each call comes from the new plan).  ``ValueError`` for a reference of another
        shape or with a number that is not finite (nothing is changed then)."""
        check_reference(reference, self.cost)
        for live, new in zip(self._problem.plan, plan_arrays(self.cost, reference)):
            live[...] = new
        self.reference = reference

    def kernel_data(self):
        """The kernels' arguments, for tests (live arrays): ``{"model": ModelParameters, "settings": CallSettings,
        "problem": WindowProblem, "kalman": KalmanArrays, "work": Workspace, "memory": Memory}``."""
        return {"model": self._model, "settings": self._kernel_settings, "problem": self._problem,
                "kalman": self._kalman, "work": self._work, "memory": self._memory}

    def terminal(self, stop):
        """The end term ``(H, z_t, g_t)`` of a window ending at ``stop``: the task's terminal cost at ``N``,
        else the reference's cost-to-go (copies)."""
        plan = self._problem.plan
        return plan.end_H[stop].copy(), plan.end_z[stop].copy(), plan.end_g[stop].copy()

    # -- records --
    def _counter(self, name):
        return int(self._memory.state[name][0])

    @property
    def calls(self):
        """The calls since the last :meth:`reset`."""
        return self._counter("calls")

    @property
    def fallbacks(self):
        """The calls that fell back on the reference's feedback law."""
        return self._counter("fallbacks")

    @property
    def call_times(self):
        """Wall seconds of every call (a list)."""
        return self._times[:self.calls].tolist()

    @property
    def cpu_times(self):
        """Thread CPU seconds of every call (a list)."""
        return self._cpu[:self.calls].tolist()

    @property
    def newton_steps(self):
        """The Newton steps each planning call took (a list)."""
        return self._memory.newton[:self._counter("steps")].tolist()

    @property
    def estimates(self):
        """The filter's state estimates ``(6, calls)``."""
        return self._memory.estimate[:self.calls].T.copy()

    @property
    def estimate_std(self):
        """Their standard deviations ``(6, calls)``."""
        return self._memory.std[:self.calls].T.copy()

    @property
    def disturbances(self):
        """The disturbance estimates ``(p, calls)``."""
        return self._memory.disturbance[:self.calls].T.copy()

    @property
    def prediction_model(self):
        """The model the windows predict with (the filter's, after the last call; the model before one)."""
        return self.model if self._next is None else self.filter.prediction_model()

    # -- the call --
    def __call__(self, y, i):
        started, cpu = time.perf_counter(), time.thread_time()
        N = self.cost.horizon_length
        i = step_index(i, N)
        y = self._measurement(y)
        f = self.filter
        first = self._next is None
        if first:  # the filter starts at this measurement (the reference where it is missing)
            f.reset(np.where(np.isnan(y), self._problem.plan.z[i], y))
        elif self._next != i:
            raise ValueError(f"i = {i} does not follow the last call ({self._next - 1}): a controller follows one "
                             "run forward in time; call reset() or build a new one")
        pushed = _controller_call(y, i, first, *self._arguments)
        if pushed:
            f.pushes += 1
        state = self._memory.state.item(0)  # the counters as Python numbers, in STATE's order
        call, k, f.nis = state[_CALLS] - 1, state[_SEEN], state[_NIS]
        if k:
            gain = self._kalman.gain
            f.gain = gain if k == NUMBER_STATES else gain[:, :k].copy()
        self._next = i + 1
        u = self._memory.u.copy()
        self._cpu[call] = time.thread_time() - cpu
        self._times[call] = time.perf_counter() - started
        return u

    def _measurement(self, y):
        """``y`` checked: finite and (6,) with exact measurements, NaN allowed (missing) with noisy ones; a
        fresh C-contiguous, writable copy (the one array type the kernel is compiled for: a strided view,
        ``z[:, i]`` of a recorded flight, or a read-only one would compile it once more, mid-flight)."""
        n, value = self.cost.n, y
        try:
            y = np.array(value, dtype=float)
        except (TypeError, ValueError):
            y = None
        if y is not None and y.shape == (n,) and math.isfinite(sum(y.tolist())):  # (the quick test of every call)
            return y
        if self.filter.exact:
            as_array(value, "z", (n,))  # raises, naming what is wrong (finite but huge: passes)
            return y
        if y is None or y.shape != (n,) or np.isinf(y).any():
            raise ValueError(f"z must be a measurement of shape ({n},) (NaN: missing), got {value!r}")
        return y
