"""The planar quadrotor along a trajectory, compiled: the terms every solver asks of a model and a cost.

For a model that declares itself a planar quadrotor (:func:`quadrotor.quadrotor_parameters`),
:class:`ocp.Problem` evaluates its trajectories here (the offline interior point of :mod:`sqp`, the
course's iLQR and the controllers' windows all go through it), and :mod:`realtime`'s window step
calls the same :func:`stage_qp` inside its kernel:

* :func:`stage_qp`: :meth:`ocp.Problem.stage_qp`'s blocks, the cost's exact derivatives, the
  linearized dynamics and the defects, over a window of the task;
* :func:`add_curvature`: the dynamics' curvature contracted with the defects' multipliers, which
  makes the cost's Hessian the Lagrangian's (the exact Newton step);
* :func:`values`: the defects and the cost ``J`` of a trajectory (the interior point's trial points);
* :func:`rollout`: the states the model reaches from ``z0`` under open-loop controls or a clipped
  feedback law (:func:`ocp.model_rollout`);
* :func:`largest_step`, :func:`primal_step`, :func:`bound_steps`, :func:`bound_curvature`,
  :func:`barrier_gradient`: the interior point's fraction to the boundary, its bound multipliers' steps,
  the bounds' curvature and the barrier's gradient (:mod:`sqp`, for any model: not the model's terms,
  but loops over the horizon's bounds, compiled once here).

The dynamics are not written here: the Euler step and the non-constant entries of its Jacobians are
:func:`quadrotor.euler_terms` and :func:`quadrotor.jacobian_terms`, compiled by Numba.  The NumPy
forms (the model's ``step_batch``, ``linearize``, ``second_order`` and :meth:`ocp.Problem`'s NumPy
path, which any other model takes) are the oracle these kernels are tested against
(``tests/test_trajectory_kernels.py``).

Layout: stage-first and C-contiguous (``Z (N+1, 6)``, ``U (N, 2)``, ``H (N+1, 8, 8)``, ...); the
sizes are the constants ``NUMBER_STATES`` and ``NUMBER_CONTROLS`` (LLVM unrolls the small loops).
The model and the cost travel as the named structures :class:`ModelParameters` and
:class:`CostArrays`.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from . import compilation, quadrotor
from .quadrotor import NUMBER_CONTROLS, NUMBER_STATES

__all__ = ["BOUND_KERNELS", "KERNELS", "add_curvature", "as_floats", "barrier_gradient", "bound_curvature",
           "bound_entry", "bound_steps", "CostArrays", "cost_arrays", "declared_parameters", "defect", "entry", "euler", "euler_terms",
           "jacobian_terms", "kernel", "largest_step", "model_parameters", "ModelParameters", "primal_step", "rollout",
           "stage_qp", "trajectory_qp", "values", "warm_up", "warm_up_bounds"]

#: Kernels called only from other kernels: compiled without the wrappers that would let Python call them
#: (each would unbox its tuples of arrays, seconds of the first compilation); tests call them through a
#: compiled caller.
kernel = njit(cache=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
#: Kernels called from Python as well.
entry = njit(cache=True, no_cfunc_wrapper=True)
#: The interior point's bound kernels: called from Python, with NumPy's division (IEEE: a zero slack gives inf,
#: as the NumPy forms they replace, not Python's ZeroDivisionError).
bound_entry = njit(cache=True, no_cfunc_wrapper=True, error_model="numpy")


class ModelParameters(NamedTuple):
    """A planar quadrotor as the kernels take it (:func:`model_parameters`); the rotor efficiencies
    ``e1``, ``e2`` scale the commands."""

    mass: float
    inertia: float
    length: float
    gravity: float
    dt: float
    e1: float
    e2: float


class CostArrays(NamedTuple):
    """The task's running cost over the horizon, stage-first (:meth:`ocp.QuadraticCost.expanded`):
    ``z_ref (N+1, n)``, ``Q (N+1, n, n)``, ``u_ref (N, m)``, ``R (N, m, m)``."""

    z_ref: np.ndarray
    Q: np.ndarray
    u_ref: np.ndarray
    R: np.ndarray


def as_floats(x):
    """``x`` as the kernels take an array: C-contiguous floats (no copy when it is one already)."""
    return np.ascontiguousarray(x, dtype=float)


def declared_parameters(model):
    """The :class:`ModelParameters` of ``model`` if it declares itself a planar quadrotor
    (:func:`quadrotor.quadrotor_parameters`: any parameters, whichever copy of ``quadrotor.py`` made it),
    else None."""
    declared = quadrotor.quadrotor_parameters(model)
    if declared is None:
        return None
    mass, inertia, length, gravity, dt, (e1, e2) = declared  # quadrotor_parameters' order
    return ModelParameters(mass=float(mass), inertia=float(inertia), length=float(length), gravity=float(gravity),
                           dt=float(dt), e1=float(e1), e2=float(e2))


def model_parameters(model):
    """:func:`declared_parameters`, ``TypeError`` for a model that does not declare itself a planar quadrotor."""
    parameters = declared_parameters(model)
    if parameters is None:
        raise TypeError(f"the compiled kernels need a planar quadrotor model, got {type(model).__name__}")
    return parameters


def cost_arrays(cost, N):
    """The :class:`CostArrays` of the :class:`ocp.QuadraticCost` ``cost`` over ``N`` steps."""
    z_ref, Q, u_ref, R = (as_floats(x) for x in cost.expanded(N))  # expanded's order
    return CostArrays(z_ref=z_ref, Q=Q, u_ref=u_ref, R=R)


# ---------------------------------------------------------------------------
# the model
# ---------------------------------------------------------------------------
#: :func:`quadrotor.euler_terms` and :func:`quadrotor.jacobian_terms`, compiled (the one source).
euler_terms = kernel(quadrotor.euler_terms)
jacobian_terms = kernel(quadrotor.jacobian_terms)


@kernel
def euler(z, v1, v2, model, out):
    """:func:`quadrotor.step` of ``z (6,)`` with the rotor thrusts ``v1``, ``v2`` (efficiencies applied)
    into ``out (6,)``; ``out`` may be ``z``."""
    theta = z[4]
    out[0], out[1], out[2], out[3], out[4], out[5] = euler_terms(
        z[0], z[1], z[2], z[3], theta, z[5], v1, v2, math.sin(theta), math.cos(theta), model.mass, model.inertia,
        model.length, model.gravity, model.dt)


@kernel
def defect(Z, k, v1, v2, sin_theta, cos_theta, model, c):
    """The defect ``F(z_k, u_k) - z_{k+1}`` of ``Z (., n)`` with the rotor thrusts ``v1``, ``v2`` (efficiencies
    applied) and theta's sine and cosine, into ``c[k]`` (:func:`quadrotor.next_states`: the same
    :func:`quadrotor.euler_terms`)."""
    x, vx, y, vy, th, om = euler_terms(Z[k, 0], Z[k, 1], Z[k, 2], Z[k, 3], Z[k, 4], Z[k, 5], v1, v2, sin_theta,
                                       cos_theta, model.mass, model.inertia, model.length, model.gravity, model.dt)
    c[k, 0] = x - Z[k + 1, 0]
    c[k, 1] = vx - Z[k + 1, 1]
    c[k, 2] = y - Z[k + 1, 2]
    c[k, 3] = vy - Z[k + 1, 3]
    c[k, 4] = th - Z[k + 1, 4]
    c[k, 5] = om - Z[k + 1, 5]


# ---------------------------------------------------------------------------
# the Newton subproblem
# ---------------------------------------------------------------------------
@kernel
def stage_qp(Z, U, start, L, cost, model, H, AB, g, c):
    """:meth:`ocp.Problem.stage_qp` of the window ``[start, start + L)`` of the task at ``Z (L+1, n)``,
    ``U (L, m)`` without multipliers, for ``model`` (:class:`ModelParameters`), into the first
    ``L + 1`` (``L``) rows of ``H``, ``AB``, ``g``, ``c``; the task's ``cost`` (:class:`CostArrays`).
    Returns False (nothing else checked) when the Jacobians are not finite."""
    zr, Q, ur, R = cost.z_ref, cost.Q, cost.u_ref, cost.R
    dt = model.dt
    n, m = NUMBER_STATES, NUMBER_CONTROLS  # constants: the loops over them unrolled
    N = ur.shape[0]
    finite = True
    for k in range(L + 1):
        t = start + k
        for i in range(n):
            acc = 0.0
            for j in range(n):
                w = Q[t, i, j]
                if w != 0.0:  # (the states are finite: a zero weight adds zero)
                    acc += w * (Z[k, j] - zr[t, j])
            g[k, i] = 2 * acc
            for j in range(n):
                H[k, i, j] = 2 * Q[t, i, j]
            for j in range(m):
                H[k, i, n + j] = 0.0
                H[k, n + j, i] = 0.0
        for i in range(m):
            for j in range(m):
                H[k, n + i, n + j] = 2 * R[t, i, j] if t < N else 0.0
            if k < L:
                acc = 0.0
                for j in range(m):
                    acc += R[t, i, j] * (U[k, j] - ur[t, j])
                g[k, n + i] = 2 * acc
            else:
                g[k, n + i] = 0.0
    for k in range(L):
        u1, u2 = U[k, 0] * model.e1, U[k, 1] * model.e2
        theta = Z[k, 4]
        s, co = np.sin(theta), np.cos(theta)
        a14, a34, b1, b3, b5 = jacobian_terms(s, co, u1 + u2, model.mass, model.inertia, model.length, dt)
        for i in range(n):
            for j in range(n + m):
                AB[k, i, j] = 0.0
            AB[k, i, i] = 1.0
        AB[k, 0, 1] = AB[k, 2, 3] = AB[k, 4, 5] = dt
        AB[k, 1, 4] = a14
        AB[k, 3, 4] = a34
        AB[k, 1, n], AB[k, 1, n + 1] = b1 * model.e1, b1 * model.e2
        AB[k, 3, n], AB[k, 3, n + 1] = b3 * model.e1, b3 * model.e2
        AB[k, 5, n], AB[k, 5, n + 1] = b5 * model.e1, -b5 * model.e2
        if not (math.isfinite(a14) and math.isfinite(a34) and math.isfinite(b1 + b3)
                and math.isfinite(AB[k, 5, n] + AB[k, 5, n + 1])):  # the entries that are not constants
            finite = False
        defect(Z, k, u1, u2, s, co, model, c)
    return finite


@kernel
def add_curvature(Z, U, lam, L, model, H):
    """Add to ``H (L+1, s, s)`` the Hessians of ``lam_k . F(z_k, u_k)`` (the model's ``second_order``,
    :func:`quadrotor.second_order_terms` with the efficiencies) for ``k < L``: only ``vx`` and ``vy`` are
    nonlinear, in theta and in the total thrust."""
    n = NUMBER_STATES
    for k in range(L):
        theta = Z[k, 4]
        s, co = np.sin(theta), np.cos(theta)
        total = U[k, 0] * model.e1 + U[k, 1] * model.e2
        lx, ly = lam[k, 1], lam[k, 3]
        H[k, 4, 4] += model.dt / model.mass * total * (lx * s - ly * co)
        cross = -model.dt / model.mass * (lx * co + ly * s)
        H[k, n, 4] += cross * model.e1
        H[k, n + 1, 4] += cross * model.e2
        H[k, 4, n] += cross * model.e1
        H[k, 4, n + 1] += cross * model.e2


@entry
def trajectory_qp(Z, U, lam, exact, start, cost, model, H, AB, g, c):
    """:func:`stage_qp` of the ``L = U.shape[0]`` steps from ``start`` into ``H (L+1, s, s)``,
    ``AB (L, n, s)``, ``g (L+1, s)``, ``c (L, n)``, with :func:`add_curvature` of the multipliers
    ``lam (L, n)`` when ``exact``.  Returns whether the Jacobians are finite.  (``start`` is an argument,
    0 for a whole horizon, so that :func:`stage_qp` has one specialization, the real-time window's.)"""
    L = U.shape[0]
    finite = stage_qp(Z, U, start, L, cost, model, H, AB, g, c)
    if exact:
        add_curvature(Z, U, lam, L, model, H)
    return finite


# ---------------------------------------------------------------------------
# values
# ---------------------------------------------------------------------------
@entry
def values(Z, U, cost, model, c):
    """The defects ``F(z_k, u_k) - z_{k+1}`` of ``Z (N+1, n)``, ``U (N, m)`` into ``c (N, n)``; returns the
    cost ``J`` (:meth:`ocp.Problem.total`)."""
    zr, Q, ur, R = cost.z_ref, cost.Q, cost.u_ref, cost.R
    n, m = NUMBER_STATES, NUMBER_CONTROLS
    L = U.shape[0]
    J = 0.0
    for k in range(L + 1):
        for i in range(n):
            acc = 0.0
            for j in range(n):
                w = Q[k, i, j]
                if w != 0.0:
                    acc += w * (Z[k, j] - zr[k, j])
            J += (Z[k, i] - zr[k, i]) * acc
    for k in range(L):
        for i in range(m):
            acc = 0.0
            for j in range(m):
                acc += R[k, i, j] * (U[k, j] - ur[k, j])
            J += (U[k, i] - ur[k, i]) * acc
    for k in range(L):
        theta = Z[k, 4]
        defect(Z, k, U[k, 0] * model.e1, U[k, 1] * model.e2, np.sin(theta), np.cos(theta), model, c)
    return J


@entry
def rollout(z0, U, K, Z, lo, hi, model, Zn, Un):
    """:func:`ocp.model_rollout` into ``Zn (N+1, n)``, ``Un (N, m)``: from ``z0 (n,)`` the controls
    ``U (N, m)`` (the feedforward already added), plus ``K_k (z_k - Z_k)`` when ``K (N, m, n)`` has rows
    (else ``K`` and ``Z`` are empty), clipped to ``lo``, ``hi (N, m)`` when they have rows.  Returns
    whether every state is finite (the NumPy rollout then returns ``(None, None)``)."""
    n, m = NUMBER_STATES, NUMBER_CONTROLS
    N = U.shape[0]
    feedback, clip = K.shape[0] > 0, lo.shape[0] > 0
    for i in range(n):
        Zn[0, i] = z0[i]
    for k in range(N):
        for i in range(m):
            u = U[k, i]
            if feedback:
                acc = 0.0
                for j in range(n):
                    acc += K[k, i, j] * (Zn[k, j] - Z[k, j])
                u = u + acc
            if clip:  # (NaN stays NaN, as np.clip)
                if u < lo[k, i]:
                    u = lo[k, i]
                elif u > hi[k, i]:
                    u = hi[k, i]
            Un[k, i] = u
        theta = Zn[k, 4]
        Zn[k + 1, 0], Zn[k + 1, 1], Zn[k + 1, 2], Zn[k + 1, 3], Zn[k + 1, 4], Zn[k + 1, 5] = euler_terms(
            Zn[k, 0], Zn[k, 1], Zn[k, 2], Zn[k, 3], theta, Zn[k, 5], Un[k, 0] * model.e1, Un[k, 1] * model.e2,
            math.sin(theta), math.cos(theta), model.mass, model.inertia, model.length, model.gravity, model.dt)
    for k in range(N + 1):
        for i in range(n):
            if not math.isfinite(Zn[k, i]):
                return False
    return True


# ---------------------------------------------------------------------------
# the interior point's bounds (sqp: the stacked vector's finite bounds)
# ---------------------------------------------------------------------------
@bound_entry
def largest_step(s, ds, tau):
    """The largest ``alpha <= 1`` with ``s + alpha ds >= (1 - tau) s`` for ``s``, ``ds (k,)`` (the fraction to
    the boundary), as NumPy computes ``min(1.0, (-tau * s[ds < 0] / ds[ds < 0]).min())``: 1.0 when no
    component shrinks, or when a ratio is NaN (NumPy's ``min`` propagates it, Python's ``min(1.0, nan)``
    is 1.0)."""
    best, shrinking = np.inf, False
    for i in range(s.shape[0]):
        if ds[i] < 0:
            ratio = -tau * s[i] / ds[i]
            if math.isnan(ratio):
                return 1.0
            shrinking = True
            if ratio < best:
                best = ratio
    return best if shrinking and best < 1.0 else 1.0


@bound_entry
def primal_step(dx, il, iu, s_l, s_u, tau):
    """The primal step's fraction to the boundary: ``min(largest_step(s_l, dx[il], tau),
    largest_step(s_u, -dx[iu], tau))`` for the slacks ``s_l``, ``s_u`` of the bounds at the indices ``il``,
    ``iu`` of the stacked vector ``dx``."""
    return min(largest_step(s_l, dx[il], tau), largest_step(s_u, -dx[iu], tau))


@bound_entry
def bound_steps(dx, il, iu, s_l, s_u, zl, zu, mu, tau, dzl, dzu):
    """The bound multipliers' Newton steps for the primal step ``dx`` into ``dzl``, ``dzu``:
    ``mu / s_l - zl - zl / s_l * dx[il]`` and ``mu / s_u - zu + zu / s_u * dx[iu]`` (NumPy's order of
    operations); returns ``(alpha_max, alpha_du)``, the primal step's fraction to the boundary
    (:func:`primal_step`) and the multipliers' (``min(largest_step(zl, dzl, tau), largest_step(zu, dzu, tau))``)."""
    for i in range(il.shape[0]):
        dzl[i] = mu / s_l[i] - zl[i] - zl[i] / s_l[i] * dx[il[i]]
    for i in range(iu.shape[0]):
        dzu[i] = mu / s_u[i] - zu[i] + zu[i] / s_u[i] * dx[iu[i]]
    return primal_step(dx, il, iu, s_l, s_u, tau), min(largest_step(zl, dzl, tau), largest_step(zu, dzu, tau))


@bound_entry
def bound_curvature(il, iu, zl, s_l, zu, s_u, cap, sigma):
    """The bounds' curvature ``Sigma = zl / s_l + zu / s_u`` added into the stacked ``sigma`` at ``il``, ``iu``,
    each ratio capped at ``cap`` (NumPy's ``np.minimum``: a NaN stays NaN)."""
    for i in range(il.shape[0]):
        sigma[il[i]] += _capped(zl[i] / s_l[i], cap)
    for i in range(iu.shape[0]):
        sigma[iu[i]] += _capped(zu[i] / s_u[i], cap)


@kernel
def _capped(ratio, cap):
    return ratio if ratio <= cap or math.isnan(ratio) else cap


@bound_entry
def barrier_gradient(grad, il, iu, s_l, s_u, mu, out):
    """The barrier problem's gradient into ``out``: ``grad`` with ``mu / s_l`` taken off at ``il`` and
    ``mu / s_u`` added at ``iu``."""
    for i in range(grad.shape[0]):
        out[i] = grad[i]
    for i in range(il.shape[0]):
        out[il[i]] -= mu / s_l[i]
    for i in range(iu.shape[0]):
        out[iu[i]] += mu / s_u[i]


#: The model's kernels that :class:`ocp.Problem` calls from Python (:func:`compilation.cached` of these says
#: whether a first solve compiles them).
KERNELS = (trajectory_qp, values, rollout)
#: The interior point's bound kernels, which :mod:`sqp` calls from Python for any model.
BOUND_KERNELS = (largest_step, primal_step, bound_steps, bound_curvature, barrier_gradient)

_WARM = set()  # the groups that have run in this process


def warm_up():
    """Run every kernel of :data:`KERNELS` once on a one-step problem (compiling them, said, on a cold cache),
    so that the first solve does not pay for it unannounced."""
    if "model" in _WARM:
        return
    _WARM.add("model")
    n, m, s = NUMBER_STATES, NUMBER_CONTROLS, NUMBER_STATES + NUMBER_CONTROLS
    with compilation.first_compilation("the trajectory kernels", KERNELS):
        model = model_parameters(quadrotor.model())
        cost = CostArrays(z_ref=np.zeros((2, n)), Q=np.zeros((2, n, n)), u_ref=np.zeros((1, m)), R=np.zeros((1, m, m)))
        Z, U = np.zeros((2, n)), np.zeros((1, m))
        trajectory_qp(Z, U, np.zeros((1, n)), True, 0, cost, model, np.zeros((2, s, s)), np.zeros((1, n, s)),
                      np.zeros((2, s)), np.zeros((1, n)))
        values(Z, U, cost, model, np.zeros((1, n)))
        rollout(np.zeros(n), U, np.zeros((0, m, n)), np.zeros((0, n)), np.zeros((0, m)), np.zeros((0, m)), model,
                np.zeros((2, n)), np.zeros((1, m)))


def warm_up_bounds():
    """:func:`warm_up` of :data:`BOUND_KERNELS` (the interior point's, for any model: :class:`sqp.InteriorPoint`
    runs it; the first solve after an install compiles them beside the Riccati kernels, while the trajectory
    kernels compile in another process)."""
    if "bounds" in _WARM:
        return
    _WARM.add("bounds")
    with compilation.first_compilation("the interior point's bound kernels", BOUND_KERNELS):
        index, one, x = np.zeros(1, dtype=np.int64), np.ones(1), np.zeros(NUMBER_STATES + NUMBER_CONTROLS)
        bound_steps(x, index, index, one, one, one, one, 0.1, 0.99, np.zeros(1), np.zeros(1))
        bound_curvature(index, index, one, one, one, one, 1e20, np.zeros(x.size))
        barrier_gradient(x, index, index, one, one, 0.1, np.zeros(x.size))


compilation.stamp_caches(globals(), __name__)
