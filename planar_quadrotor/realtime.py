"""The real-time controller of :mod:`mpc` as one compiled call: the same algorithm, no Python in the loop.

:class:`mpc.RealTimeController` is the readable reference; :class:`CompiledController` runs
the same call, step for step and number for number (the same results seed by seed, up to
rounding), as Numba kernels over workspaces allocated when it is made.  Each call of
``controller(y, i)`` checks its arguments in Python and then runs one kernel,
:func:`_controller_call`, which

1. filters the measurement (:func:`filter_predict`, :func:`filter_update`: the extended
   Kalman filter of :class:`estimator.ExtendedKalmanFilter`, in place on that filter's own
   arrays, so ``controller.filter`` stays the live filter) and predicts it over the delay
   through the controls in flight (:func:`filter_forecast`);
2. shifts the previous window solution (the tail from the reference);
3. takes the settings' Newton steps (:func:`window_step`): the model's linearization and the
   cost's terms over the window (:func:`stage_qp`, as :meth:`ocp.Problem.stage_qp`), the end
   term, the checks' boxes (:func:`check_terms`, as :meth:`mpc.CheckBarrier.terms`), the
   controls' and states' barriers (:func:`constraint_terms`, as :meth:`mpc.Constraints.terms`),
   the Riccati factorization and solve (:func:`kkt.factor_into`, :func:`kkt.solve_into`) and
   the fraction-to-boundary step (:func:`fraction_to_boundary`, as two
   :func:`sqp.largest_step`), or falls back on the reference's feedback law;
4. records the estimate, its standard deviation and the disturbance.

It covers the default case of :func:`mpc.mpc_controller`: a :class:`quadrotor.QuadrotorModel`
(any parameters) with the filter's :class:`estimator.ModelFactors` disturbance or none
(``adapt=False``), exact or noisy (NaN: missing) measurements, any delay, control bounds or
none, state bounds or none, any success checks.  :func:`applies` says whether a controller is
such a case; anything else keeps the Python controller.

Layout: every array here is stage-first (``Z (L+1, n)``, ``U (L, m)``), as in :mod:`kkt`.
The window model is in :mod:`kkt`'s convention: ``1/2 w'H w + g'w``, ``H`` and ``g`` the true
second and first derivatives.

Differences from the Python controller, by construction:

* rounding: the kernels sum in index order where the Python filter calls BLAS and LAPACK
  (``phi P phi'``, ``K nu``, ``K H P``, the Cholesky solve of the innovation) and where the
  window's end term is ``H_t @ (z - z_t)``; every kernel agrees with its NumPy method to the
  last bits.  On most flights the thrusts agree to 1e-12; on flights whose thrust rides a bound
  to within 1e-6 N (the barrier's curvature ~1e12) the last-bit differences grow over the run,
  exactly as they do between two BLAS kernels for the Python controller itself
  (``OPENBLAS_CORETYPE``), see ``benchmarks/realtime.py``;
* the Python step turns any floating-point exception of NumPy (``np.errstate(all="raise")``)
  into the fallback law; the kernels do so for every non-finite number and an overflowing step
  length, not for an underflow;
* ``filter.gain`` is a live view of the kernel's gain (the Python filter makes a new array).
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
from numba import njit

from . import estimator, kkt, quadrotor
from .checks import as_array

N_STATES, N_CONTROLS = quadrotor.NUMBER_STATES, quadrotor.NUMBER_CONTROLS
#: Fraction to the boundary (as :class:`mpc.WindowStep`).
TAU = 0.995
_FACTOR_LO, _FACTOR_HI = estimator.FACTOR_RANGE

# the integer state of a controller (``CompiledController._state``)
_START, _LENGTH, _BOOST, _CALLS, _STEPS, _HEAD, _SEEN = range(7)


# ---------------------------------------------------------------------------
# kernels: the model
# ---------------------------------------------------------------------------
@njit(cache=True)
def _euler(z, u1, u2, mass, inertia, length, gravity, dt, out):
    """:func:`quadrotor.step` (its ``_euler``, operation for operation) into ``out (6,)``; ``out`` may be ``z``."""
    x, vx, y, vy, theta, omega = z[0], z[1], z[2], z[3], z[4], z[5]
    thrust = (u1 + u2) / mass
    out[0] = x + dt * vx
    out[1] = vx - dt * thrust * math.sin(theta)
    out[2] = y + dt * vy
    out[3] = vy + dt * (thrust * math.cos(theta) - gravity)
    out[4] = theta + dt * omega
    out[5] = omega + dt * length * (u1 - u2) / inertia


@njit(cache=True)
def _commands(u, d, e1, e2, dv):
    """:meth:`estimator.ModelFactors._commands` and ``dv/dd (2, 3)`` into ``dv``: returns ``(v1, v2)``."""
    k_t, k_r, k_2 = d[0], d[1], d[2]
    rotor2 = e2 * u[1]
    total, difference = e1 * u[0] + k_2 * rotor2, e1 * u[0] - k_2 * rotor2
    dv[0, 0], dv[0, 1], dv[0, 2] = 0.5 * total, 0.5 * difference, 0.5 * (rotor2 * (k_t - k_r))
    dv[1, 0], dv[1, 1], dv[1, 2] = 0.5 * total, 0.5 * -difference, 0.5 * (rotor2 * (k_t + k_r))
    return 0.5 * (k_t * total + k_r * difference), 0.5 * (k_t * total - k_r * difference)


@njit(cache=True)
def _clip(x):
    """``np.clip(x, *estimator.FACTOR_RANGE)`` (NaN stays NaN)."""
    if x < _FACTOR_LO:
        return _FACTOR_LO
    if x > _FACTOR_HI:
        return _FACTOR_HI
    return x


@njit(cache=True)
def window_parameters(params, factors, d, out):
    """The window model's ``(mass, inertia, length, gravity, dt, e1, e2)`` into ``out (7,)``: the
    model's ``params`` with the disturbance ``d`` applied as :meth:`estimator.ModelFactors.model_with`
    does (factors clipped to 0.5..2), or the model itself (``factors`` False)."""
    out[:] = params
    if factors:
        out[0] = params[0] / _clip(d[0])
        out[1] = params[1] / _clip(d[1])
        out[6] = _clip(d[2]) * params[6]


# ---------------------------------------------------------------------------
# kernels: the filter (estimator.ExtendedKalmanFilter, in place on its arrays)
# ---------------------------------------------------------------------------
@njit(cache=True)
def filter_predict(a, P, u, params, factors, noise_var, phi, scratch, dv):
    """:meth:`estimator.ExtendedKalmanFilter.predict`: ``a (q,)``, ``P (q, q)`` in place through one
    step of ``u (2,)``; ``phi``, ``scratch`` ``(q, q)`` and ``dv (2, 3)`` are scratch."""
    mass, inertia, length, gravity, dt, e1, e2 = params[0], params[1], params[2], params[3], params[4], \
        params[5], params[6]
    q = a.shape[0]
    if factors:
        v1, v2 = _commands(u, a[N_STATES:], e1, e2, dv)
    else:
        v1, v2 = u[0] * e1, u[1] * e2
    theta = a[4]
    s, c = math.sin(theta), math.cos(theta)
    thrust = (v1 + v2) / mass
    phi[:] = 0.0
    for r in range(q):
        phi[r, r] = 1.0
    phi[0, 1] = phi[2, 3] = phi[4, 5] = dt
    phi[1, 4] = -dt * thrust * c
    phi[3, 4] = -dt * thrust * s
    if factors:  # F_d = B dv/dd, B the unit-efficiency control Jacobian at v
        b1, b3, b5 = -dt / mass * s, dt / mass * c, dt * length / inertia
        b5m = -dt * length / inertia
        for j in range(3):
            phi[1, N_STATES + j] = b1 * dv[0, j] + b1 * dv[1, j]
            phi[3, N_STATES + j] = b3 * dv[0, j] + b3 * dv[1, j]
            phi[5, N_STATES + j] = b5 * dv[0, j] + b5m * dv[1, j]
    _euler(a, v1, v2, mass, inertia, length, gravity, dt, a)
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
        P[r, r] += noise_var[r]


@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
def _innovation_solve(P, seen, k, nu, r_var, Sig, rhs, X):
    """``H P`` into ``rhs[:k, :q]``, ``nu`` into ``rhs[:k, q]`` and ``Sig^-1 rhs`` into ``X`` (as
    :meth:`estimator.ExtendedKalmanFilter._solve`); returns the NIS ``nu' Sig^-1 nu``."""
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


@njit(cache=True)
def filter_update(a, P, y, r_var, exact, threshold, gate, push_var, Sig, rhs, X, gain, seen, nu):
    """:meth:`estimator.ExtendedKalmanFilter.update` with ``y (6,)`` (NaN: missing), in place on
    ``a (q,)``, ``P (q, q)``; the gain into ``gain[:, :k]`` (``(q, 6)``).  Scratch: ``Sig (6, 6)``,
    ``rhs``, ``X`` ``(6, q + 1)``, ``seen (6,)`` int, ``nu (6,)``.  Returns ``(k, nis, pushed)``:
    the measured components (0: no update), the NIS and whether the push gate fired."""
    q = a.shape[0]
    k = 0
    for i in range(N_STATES):
        if not math.isnan(y[i]):
            seen[k] = i
            k += 1
    if k == 0:
        return 0, np.nan, False
    for ii in range(k):
        nu[ii] = y[seen[ii]] - a[seen[ii]]
    nis, pushed = np.nan, False
    for attempt in range(2):
        eps = _innovation_solve(P, seen, k, nu, r_var, Sig, rhs, X)
        if attempt == 1:
            break
        nis = eps
        pushed = gate and nis > threshold[k]
        if not pushed:
            break
        for jj in range(3):  # a jump of vx, vy, omega: forget their correlations, widen their variances
            J = 2 * jj + 1
            var = P[J, J] + push_var[jj]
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
        if exact[i]:
            a[i] = y[i]
            P[i, :] = 0.0
            P[:, i] = 0.0
    return k, nis, pushed


@njit(cache=True)
def filter_forecast(a, queue, delay, head, params, factors, out, dv):
    """:meth:`estimator.ExtendedKalmanFilter.forecast_through` the ``delay`` controls of ``queue (., 2)``
    oldest first from row ``head`` (a ring of ``delay`` rows), ``d`` held: the state into ``out (6,)``."""
    mass, inertia, length, gravity, dt, e1, e2 = params[0], params[1], params[2], params[3], params[4], \
        params[5], params[6]
    out[:] = a[:N_STATES]
    for r in range(delay):
        u = queue[(head + r) % delay]
        if factors:
            v1, v2 = _commands(u, a[N_STATES:], e1, e2, dv)
        else:
            v1, v2 = u[0] * e1, u[1] * e2
        _euler(out, v1, v2, mass, inertia, length, gravity, dt, out)


# ---------------------------------------------------------------------------
# kernels: the window problem
# ---------------------------------------------------------------------------
@njit(cache=True)
def stage_qp(Z, U, start, L, zr, Q, ur, R, params, H, AB, g, c):
    """:meth:`ocp.Problem.stage_qp` of the window ``[start, start + L)`` at ``Z (L+1, n)``, ``U (L, m)``
    without multipliers, for the model ``params`` (:func:`window_parameters`), into the first
    ``L + 1`` (``L``) rows of ``H (., s, s)``, ``AB (., n, s)``, ``g (., s)``, ``c (., n)``; the
    cost's ``zr (N+1, n)``, ``Q (N+1, n, n)``, ``ur (N, m)``, ``R (N, m, m)``.  Returns False
    (nothing else checked) when the Jacobians are not finite."""
    mass, inertia, length, gravity, dt, e1, e2 = params[0], params[1], params[2], params[3], params[4], \
        params[5], params[6]
    n, m = Z.shape[1], U.shape[1]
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
        u1, u2 = U[k, 0] * e1, U[k, 1] * e2
        theta = Z[k, 4]
        s, co = np.sin(theta), np.cos(theta)
        thrust = (u1 + u2) / mass
        for i in range(n):
            for j in range(n + m):
                AB[k, i, j] = 0.0
            AB[k, i, i] = 1.0
        AB[k, 0, 1] = AB[k, 2, 3] = AB[k, 4, 5] = dt
        AB[k, 1, 4] = -dt * thrust * co
        AB[k, 3, 4] = -dt * thrust * s
        b1, b3 = -dt / mass * s, dt / mass * co
        AB[k, 1, n], AB[k, 1, n + 1] = b1 * e1, b1 * e2
        AB[k, 3, n], AB[k, 3, n + 1] = b3 * e1, b3 * e2
        AB[k, 5, n], AB[k, 5, n + 1] = dt * length / inertia * e1, -dt * length / inertia * e2
        if not (math.isfinite(AB[k, 1, 4]) and math.isfinite(AB[k, 3, 4]) and math.isfinite(b1 + b3)
                and math.isfinite(AB[k, 5, n] + AB[k, 5, n + 1])):  # the entries that are not constants
            finite = False
        # the defects F(z_k, u_k) - z_{k+1} (quadrotor.next_states, operation for operation)
        c[k, 0] = Z[k, 0] + dt * Z[k, 1] - Z[k + 1, 0]
        c[k, 1] = Z[k, 1] + dt * (-thrust * s) - Z[k + 1, 1]
        c[k, 2] = Z[k, 2] + dt * Z[k, 3] - Z[k + 1, 2]
        c[k, 3] = Z[k, 3] + dt * (thrust * co - gravity) - Z[k + 1, 3]
        c[k, 4] = Z[k, 4] + dt * Z[k, 5] - Z[k + 1, 4]
        c[k, 5] = Z[k, 5] + dt * (length * (u1 - u2) / inertia) - Z[k + 1, 5]
    return finite


@njit(cache=True)
def _relaxed_log(s, delta, delta2):
    """:func:`mpc._relaxed_log` of one number: ``(d1, d2)`` (``delta2 = delta**2``)."""
    if s >= delta:
        return -1.0 / s, 1.0 / s**2
    return (s - 2 * delta) / delta2, 1.0 / delta2


@njit(cache=True)
def constraint_terms(start, L, U, Z, u_lo, u_hi, z_lo, z_hi, has_u, has_z, weights, g_u, h_u, g_z, h_z):
    """:meth:`mpc.Constraints.terms` of the controls ``U[:L]`` of steps ``start..`` and the states
    ``Z[1:L+1]``: into ``g_u``, ``h_u`` ``(., m)`` and ``g_z``, ``h_z`` ``(., n)`` (rows ``:L``).
    Bounds stage-first: ``u_lo``, ``u_hi`` ``(N, m)``, ``z_lo``, ``z_hi`` ``(N+1, n)`` (inf: none);
    ``weights = (barrier_weight, soft_weight, relaxation, relaxation**2)``."""
    mu, w, delta, delta2 = weights[0], weights[1], weights[2], weights[3]
    m, n = U.shape[1], Z.shape[1]
    if has_u:
        for k in range(L):
            for i in range(m):
                s_l, s_u = U[k, i] - u_lo[start + k, i], u_hi[start + k, i] - U[k, i]
                g_u[k, i] = mu * (1.0 / s_u - 1.0 / s_l)
                h_u[k, i] = mu * (1.0 / s_l**2 + 1.0 / s_u**2)
    if has_z:
        g_z[:L] = 0.0
        h_z[:L] = 0.0
        for side in range(2):
            bound = z_lo if side == 0 else z_hi
            sign = 1.0 if side == 0 else -1.0
            for k in range(L):
                for i in range(n):
                    b = bound[start + 1 + k, i]
                    if math.isfinite(b):
                        d1, d2 = _relaxed_log(sign * (Z[k + 1, i] - b), delta, delta2)
                        g_z[k, i] += w * sign * d1
                        h_z[k, i] += w * d2


@njit(cache=True)
def check_terms(z, target, r2, tol, tol2, weight, delta, delta2, g, Hc):
    """:meth:`mpc.CheckBarrier.terms` at ``z (n,)``: the gradient into ``g (n,)``, the Hessian into
    ``Hc (n, n)``.  ``r2``: the disc's ``radius**2``; ``tol (n,)``, ``tol2 (n,)``: each side's
    tolerance and its square (0: no side); ``delta2 = delta**2``."""
    n = z.shape[0]
    g[:] = 0.0
    Hc[:] = 0.0
    w = weight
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


@njit(cache=True)
def _largest_step(s, ds, tau):
    """:func:`sqp.largest_step` of one pair; inf where NumPy would overflow."""
    if ds < 0:
        return -tau * s / ds
    return 1.0


@njit(cache=True)
def fraction_to_boundary(start, L, U, dU, u_lo, u_hi, tau):
    """``min(sqp.largest_step(U - u_lo, dU, tau), sqp.largest_step(u_hi - U, -dU, tau))`` over the
    window's controls ``U[:L]``, ``dU[:L]`` (stage-first bounds ``(N, m)``); inf when a ratio
    overflows (NumPy raises there)."""
    lower, upper = 1.0, 1.0
    for k in range(L):
        for i in range(U.shape[1]):
            lower = min(lower, _largest_step(U[k, i] - u_lo[start + k, i], dU[k, i], tau))
            upper = min(upper, _largest_step(u_hi[start + k, i] - U[k, i], -dU[k, i], tau))
            if math.isinf(lower) or math.isinf(upper):
                return np.inf
    return min(lower, upper)


@njit(cache=True)
def window_step(start, L, Z, U, stop, N, zr, Q, ur, R, params, term_H, term_z, term_g,
                check_step, check_target, check_r2, check_tol, check_tol2, check_weight, check_delta, check_delta2,
                u_lo, u_hi, z_lo, z_hi, has_u, has_z, weights,
                H, AB, g, c, D, Pf, Lf, Kf, PAB, Qs, p, kff, v, qv, W, lam, g_u, h_u, g_z, h_z, g_k, H_k):
    """:meth:`mpc.WindowStep.step` in place on ``Z[:L+1]``, ``U[:L]`` (the window ``[start, stop)``,
    ``L = stop - start``), with the end term ``term_H[stop]``, ``term_z[stop]``, ``term_g[stop]``.
    Returns False where the Python step raises (non-finite numbers, a factorization that fails)."""
    n, m = Z.shape[1], U.shape[1]
    for k in range(L + 1):  # get_linearization checks its arguments
        for i in range(n):
            if not math.isfinite(Z[k, i]):
                return False
        if k < L:
            for i in range(m):
                if not math.isfinite(U[k, i]):
                    return False
    if not stage_qp(Z, U, start, L, zr, Q, ur, R, params, H, AB, g, c):
        return False
    for i in range(n):  # the end term
        acc = 0.0
        for j in range(n):
            H[L, i, j] = term_H[stop, i, j]
            acc += term_H[stop, i, j] * (Z[L, j] - term_z[stop, j])
        g[L, i] = term_g[stop, i] + acc
    for r in range(check_step.shape[0]):  # the success checks' boxes inside the window
        k = check_step[r] - start
        if 0 < k <= L:
            check_terms(Z[k], check_target[r], check_r2[r], check_tol[r], check_tol2[r], check_weight[r],
                        check_delta[r], check_delta2[r], g_k, H_k)
            for i in range(n):
                g[k, i] += g_k[i]
                for j in range(n):
                    H[k, i, j] += H_k[i, j]
    D[:L + 1] = 0.0
    constraint_terms(start, L, U, Z, u_lo, u_hi, z_lo, z_hi, has_u, has_z, weights, g_u, h_u, g_z, h_z)
    if has_u:
        for k in range(L):
            for i in range(m):
                g[k, n + i] += g_u[k, i]
                D[k, n + i] += h_u[k, i]
    if has_z:
        if stop < N:  # the cost-to-go that ends the window already holds the bound at its end
            g_z[L - 1] = 0.0
            h_z[L - 1] = 0.0
        for k in range(L):
            for i in range(n):
                g[k + 1, i] += g_z[k, i]
                D[k + 1, i] += h_z[k, i]
    for k in range(L + 1):
        for i in range(n + m):
            if not (math.isfinite(g[k, i]) and math.isfinite(D[k, i])):
                return False
    if kkt.factor_into(H[:L + 1], AB[:L], D[:L + 1], 0.0, Pf[:L + 1], Lf[:L], Kf[:L], PAB, Qs):
        return False
    kkt.solve_into(Pf[:L + 1], Lf[:L], Kf[:L], AB[:L], g[:L + 1], c[:L], p[:L + 1], kff[:L], v, qv, W[:L + 1],
                   lam[:L])
    alpha = 1.0
    if has_u:
        alpha = fraction_to_boundary(start, L, U, W[:L, n:], u_lo, u_hi, TAU)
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
def _controller_call(y, i, first, state, counts, settings, ref_z, ref_u, ref_K, zr, Q, ur, R, params, factors,
                     term_H, term_z, term_g, check_step, check_target, check_r2, check_tol, check_tol2,
                     check_weight, check_delta, check_delta2, u_lo, u_hi, z_lo, z_hi, has_u, has_z, weights,
                     a, P, r_var, exact, noise_var, threshold, gate, push_var,
                     queue, acting, u_out, z_f, window, Z, U, newton, est, std, dist, nis,
                     H, AB, g, c, D, Pf, Lf, Kf, PAB, Qs, p, kff, v, qv, W, lam, g_u, h_u, g_z, h_z, g_k, H_k,
                     phi, scratch, dv, Sig, rhs, X, gain, seen, nu):
    """One call of :meth:`mpc.RealTimeController.__call__` after its argument checks (``first``: the
    filter was just reset to the first measurement).  The thrust into ``u_out``; returns 1 if the push
    gate fired, else 0."""
    n = N_STATES
    N = ur.shape[0]
    iterations, push_iterations, push_calls, delay, horizon = settings[0], settings[1], settings[2], \
        settings[3], settings[4]
    # 1. estimate
    if not first:
        filter_predict(a, P, acting, params, factors, noise_var, phi, scratch, dv)
    k_seen, eps, pushed = filter_update(a, P, y, r_var, exact, threshold, gate, push_var, Sig, rhs, X, gain,
                                        seen, nu)
    nis[0] = eps
    state[_SEEN] = k_seen
    if pushed:
        state[_BOOST] = push_calls
    window_parameters(params, factors, a[n:], window)
    head = state[_HEAD]
    filter_forecast(a, queue, delay, head, params, factors, z_f, dv)
    # 2. plan
    j = i + delay
    if j < N:
        stop = min(j + horizon, N)
        L = stop - j
        start, old = state[_START], state[_LENGTH]
        if start < 0 or not start <= j < start + old:  # (re)start from the reference
            for k in range(L + 1):
                Z[k] = ref_z[j + k]
            for k in range(L):
                U[k] = ref_u[j + k]
        else:  # shift by the elapsed steps; the tail comes from the reference
            shift = j - start
            for k in range(L + 1):
                Z[k] = Z[k + shift] if k + shift <= old else ref_z[j + k]
            for k in range(L):
                U[k] = U[k + shift] if k + shift < old else ref_u[j + k]
        Z[0] = z_f
        steps = iterations
        if state[_BOOST]:
            state[_BOOST] -= 1
            for r in range(check_step.shape[0]):
                if j < check_step[r] <= stop:  # a stiff box in this window
                    steps = max(iterations, push_iterations)
        newton[state[_STEPS]] = steps
        state[_STEPS] += 1
        ok = True
        for _ in range(steps):
            ok = window_step(j, L, Z, U, stop, N, zr, Q, ur, R, window, term_H, term_z, term_g,
                             check_step, check_target, check_r2, check_tol, check_tol2, check_weight, check_delta,
                             check_delta2,
                             u_lo, u_hi, z_lo, z_hi, has_u, has_z, weights,
                             H, AB, g, c, D, Pf, Lf, Kf, PAB, Qs, p, kff, v, qv, W, lam, g_u, h_u, g_z, h_z, g_k, H_k)
            if not ok:
                break
        if ok:
            for k in range(L + 1):
                for r in range(n):
                    ok = ok and math.isfinite(Z[k, r])
            for k in range(L):
                for r in range(U.shape[1]):
                    ok = ok and math.isfinite(U[k, r])
        if ok:
            state[_START], state[_LENGTH] = j, L
            u_out[:] = U[0]
        else:  # never crash in flight: the reference's feedback law, inside the thrust limits, and restart
            counts[1] += 1
            state[_START] = -1
            for r in range(U.shape[1]):
                acc = 0.0
                for col in range(n):
                    acc += ref_K[j, r, col] * (z_f[col] - ref_z[j, col])
                u = ref_u[j, r] + acc
                if has_u:
                    lo, hi = u_lo[j, r], u_hi[j, r]
                    margin = min(0.05, 0.01 * (hi - lo))
                    if u < lo + margin:
                        u = lo + margin
                    if u > hi - margin:
                        u = hi - margin
                u_out[r] = u
    else:  # it would act after the task's end: keep the last command
        if delay:
            u_out[:] = queue[(head - 1) % delay]
        else:
            u_out[:] = acting
    # the commands in flight: the oldest acts now
    if delay:
        acting[:] = queue[head]
        queue[head] = u_out
        state[_HEAD] = (head + 1) % delay
    else:
        acting[:] = u_out
    # 3. the records
    call = state[_CALLS]
    for r in range(n):
        est[call, r] = a[r]
        std[call, r] = math.sqrt(max(P[r, r], 0.0))
    for r in range(a.shape[0] - n):
        dist[call, r] = a[n + r]
    state[_CALLS] = call + 1
    return 1 if pushed else 0


# ---------------------------------------------------------------------------
# the controller
# ---------------------------------------------------------------------------
def step_index(i, N):
    """The step ``i`` of a controller call as an int in ``0..N-1``; ``ValueError`` naming it otherwise."""
    if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 0 <= i < N:
        raise ValueError(f"i must be an integer step index in 0..{N - 1}, got {i!r}")
    return int(i)


def applies(controller):
    """Whether :class:`CompiledController` runs this :class:`mpc.RealTimeController`'s case: a
    :class:`quadrotor.QuadrotorModel` whose filter has the :class:`estimator.ModelFactors` disturbance
    or none, state-first bounds as :func:`mpc._constraints` makes them."""
    f = controller.filter
    return (type(controller.model) is quadrotor.QuadrotorModel
            and type(f.disturbance_model) in (estimator.ModelFactors, estimator.NoDisturbance)
            and f.model == controller.model and controller.cost.n == N_STATES and controller.cost.m == N_CONTROLS)


_ANNOUNCED = []
_WARM = []  # the kernels have run in this process


def _announce_compilation():
    """Say so, once, when the kernels are about to be compiled (a cold Numba cache)."""
    if _ANNOUNCED:
        return
    _ANNOUNCED.append(True)
    try:
        cached = Path(_controller_call._cache._cache_file._index_path).exists()
    except AttributeError:
        return
    if not cached:
        print("realtime: compiling the real-time controller with Numba (once after an install, about 20 s; "
              "then cached)", flush=True)


class CompiledController:
    """The :class:`mpc.RealTimeController` ``controller`` run as one compiled call (module docstring).

    Made from a Python controller of a case :func:`applies` accepts, whose filter it takes over
    (``controller.filter`` is this one's filter: do not call ``controller`` any more).  It has the
    Python controller's attributes (``cost``, ``model``, ``constraints``, ``reference``,
    ``filter``, ``delay_steps``, ``settings``, ``horizon_length``, ``window_step``,
    :meth:`terminal`), its records (``call_times``, ``cpu_times``, ``newton_steps`` as lists,
    ``estimates``, ``estimate_std``, ``disturbances``), ``prediction_model`` and :meth:`reset`;
    it pickles.  ``fallbacks``: the calls that fell back on the reference's feedback law.
    """

    def __init__(self, controller):
        if not applies(controller):
            raise ValueError("the compiled controller needs a quadrotor.QuadrotorModel and the filter's model "
                             "factors or no disturbance")
        _announce_compilation()
        for name in ("cost", "model", "constraints", "reference", "filter", "delay_steps", "settings",
                     "horizon_length", "window_step"):
            setattr(self, name, getattr(controller, name))
        self._python = controller
        cost, model, ref, f, s = self.cost, self.model, self.reference, self.filter, self.settings
        N, n, m = cost.horizon_length, cost.n, cost.m
        Lmax = min(self.horizon_length, N)
        c = self.constraints
        floats = lambda x: np.ascontiguousarray(x, dtype=float)  # noqa: E731
        self._ref_z, self._ref_u, self._ref_K = floats(ref.z.T), floats(ref.u.T), floats(ref.K)
        self._cost = tuple(floats(x) for x in cost.expanded(N))
        task_H, task_z, task_g = self.window_step.task_terminal()
        term_H, term_z, term_g = floats(2 * ref.P), floats(ref.z.T), floats(2 * ref.p)
        term_H[N], term_z[N], term_g[N] = task_H, task_z, task_g
        self._terminal = (term_H, term_z, term_g)
        checks = self.window_step.checks
        tol = np.zeros((len(checks), n))
        for r, check in enumerate(checks):
            for j, t in check.sides:
                tol[r, j] = t
        tol2 = np.array([[t**2 for t in row] for row in tol.tolist()]).reshape(-1, n)  # Python's powers
        self._checks = (np.array([ch.step for ch in checks], dtype=np.int64),
                        floats(np.reshape([ch.target for ch in checks], (-1, n))),
                        floats([ch.radius**2 for ch in checks]), floats(tol), floats(tol2),
                        floats([ch.weight for ch in checks]), floats([ch.delta for ch in checks]),
                        floats([ch.delta**2 for ch in checks]))
        has_u, has_z = c.u_min is not None, c.z_min is not None
        self._bounds = (floats(c.u_min.T) if has_u else np.zeros((N, m)), floats(c.u_max.T) if has_u else
                        np.zeros((N, m)), floats(c.z_min.T) if has_z else np.zeros((N + 1, n)),
                        floats(c.z_max.T) if has_z else np.zeros((N + 1, n)), has_u, has_z,
                        floats([c.barrier_weight, c.soft_weight, c.relaxation, c.relaxation**2]))
        self._params = floats([*model.parameters, *model.efficiency])
        self._factors = type(f.disturbance_model) is estimator.ModelFactors
        fa = f.arrays()
        q = fa.state.size
        self._filter = (fa.state, fa.covariance, fa.measurement_var, fa.exact, fa.noise_var, fa.threshold,
                        fa.push_var is not None, np.zeros(3) if fa.push_var is None else floats(fa.push_var))
        self._settings = np.array([s.iterations, s.push_iterations, s.push_calls, self.delay_steps,
                                   self.horizon_length], dtype=np.int64)
        self._hover = floats(model.u_hover)
        s1 = n + m
        self._work = (np.zeros((Lmax + 1, s1, s1)), np.zeros((Lmax, n, s1)), np.zeros((Lmax + 1, s1)),
                      np.zeros((Lmax, n)), np.zeros((Lmax + 1, s1)), np.zeros((Lmax + 1, n, n)),
                      np.zeros((Lmax, m, m)), np.zeros((Lmax, m, n)), np.zeros((n, s1)), np.zeros((s1, s1)),
                      np.zeros((Lmax + 1, n)), np.zeros((Lmax, m)), np.zeros(n), np.zeros(s1),
                      np.zeros((Lmax + 1, s1)), np.zeros((Lmax, n)), np.zeros((Lmax, m)), np.zeros((Lmax, m)),
                      np.zeros((Lmax, n)), np.zeros((Lmax, n)), np.zeros(n), np.zeros((n, n)),
                      np.zeros((q, q)), np.zeros((q, q)), np.zeros((2, 3)), np.zeros((n, n)),
                      np.zeros((n, q + 1)), np.zeros((n, q + 1)), np.zeros((q, n)), np.zeros(n, dtype=np.int64),
                      np.zeros(n))
        self._gain = self._work[-3]
        self._Z, self._U = np.zeros((Lmax + 1, n)), np.zeros((Lmax, m))
        self._queue = np.zeros((max(self.delay_steps, 1), m))
        self._acting, self._u, self._z_f, self._window = np.zeros(m), np.zeros(m), np.zeros(n), np.zeros(7)
        self._state = np.zeros(7, dtype=np.int64)
        self._counts = np.zeros(2, dtype=np.int64)
        self._nis = np.full(1, np.nan)
        self._newton = np.zeros(N, dtype=np.int64)
        self._est, self._std = np.zeros((N, n)), np.zeros((N, n))
        self._dist = np.zeros((N, q - n))
        self._times, self._cpu = np.zeros(N), np.zeros(N)
        self.reset()
        if not _WARM:  # load the kernels (from Numba's cache, or compile them) now, not in the first call
            _WARM.append(True)
            self(self._ref_z[0].copy(), 0)
            self.reset()

    def reset(self):
        """Forget the window solution, the filter's estimates, the commands in flight and the records."""
        self._state[:] = 0
        self._state[_START] = -1
        self._next = None
        self._queue[:] = self._hover
        self._acting[:] = 0.0
        self.filter.reset()
        self._counts[:] = 0

    def kernel_data(self):
        """The kernels' arguments, for tests: ``{"cost": (zr, Q, ur, R), "terminal": (H, z, g) (N+1, ...),
        "checks": (...), "bounds": (...), "work": the workspaces of :func:`window_step`}`` (live arrays)."""
        return {"cost": self._cost, "terminal": self._terminal, "checks": self._checks, "bounds": self._bounds,
                "work": self._work[:22]}

    def terminal(self, stop):
        """The end term ``(H, z_t, g_t)`` of a window ending at ``stop`` (:meth:`mpc.RealTimeController.terminal`)."""
        return self._python.terminal(stop)

    # -- records --
    @property
    def calls(self):
        """The calls since the last :meth:`reset`."""
        return int(self._state[_CALLS])

    @property
    def fallbacks(self):
        """The calls that fell back on the reference's feedback law."""
        return int(self._counts[1])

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
        return self._newton[:self._state[_STEPS]].tolist()

    @property
    def estimates(self):
        """The filter's state estimates ``(6, calls)``."""
        return self._est[:self.calls].T.copy()

    @property
    def estimate_std(self):
        """Their standard deviations ``(6, calls)``."""
        return self._std[:self.calls].T.copy()

    @property
    def disturbances(self):
        """The disturbance estimates ``(p, calls)``."""
        return self._dist[:self.calls].T.copy()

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
            f.reset(np.where(np.isnan(y), self._ref_z[i], y))
        elif self._next != i:
            raise ValueError(f"i = {i} does not follow the last call ({self._next - 1}): a controller follows one "
                             "run forward in time; call reset() or build a new one")
        call = self._state[_CALLS]
        pushed = _controller_call(y, i, first, self._state, self._counts, self._settings, self._ref_z, self._ref_u,
                                  self._ref_K, *self._cost, self._params, self._factors, *self._terminal,
                                  *self._checks, *self._bounds, *self._filter, self._queue, self._acting, self._u,
                                  self._z_f, self._window, self._Z, self._U, self._newton, self._est, self._std,
                                  self._dist, self._nis, *self._work)
        if pushed:
            f.pushes += 1
        f.nis = float(self._nis[0])
        k = self._state[_SEEN]
        if k:
            f.gain = self._gain if k == N_STATES else self._gain[:, :k].copy()
        self._next = i + 1
        u = self._u.copy()
        self._cpu[call] = time.thread_time() - cpu
        self._times[call] = time.perf_counter() - started
        return u

    def _measurement(self, y):
        """``y`` checked: finite and (6,) with exact measurements, NaN allowed (missing) with noisy ones."""
        n = self.cost.n
        if self.filter.exact:
            return as_array(y, "z", (n,))
        y = np.asarray(y, dtype=float)
        if y.shape != (n,) or np.isinf(y).any():
            raise ValueError(f"z must be a measurement of shape ({n},) (NaN: missing), got {y!r}")
        return y
