"""The grader's oracles for the hidden tests: independent of the student's code and of our implementation.

Shipped only in the autograder zip (``autograder_files`` of ``master.ipynb``), beside the tests.
Nothing here imports ``quadrotor``, ``lqr``, ``ilqr`` or ``planar_quadrotor``:

* :func:`euler_step`: the explicit Euler step written from the equations of motion, with the robot's
  numbers from ``tasks.json`` (a copy of ``planar_quadrotor/ocp_spec.json``);
* :func:`central_jacobians`: the Jacobians of that step by central differences;
* :func:`dare_gain`: the infinite-horizon LQR gain from ``scipy.linalg.solve_discrete_are``;
* :func:`lq_direct`: the finite-horizon LQ problem solved directly, for every start step, by
  eliminating the states and solving the normal equations of the controls (a least-squares /
  KKT solve, no Riccati recursion): its ``K_n, k_n, P_n, p_n``;
* :func:`task`, :func:`task_cost`: the two iLQR tasks' weights and cost; :func:`optimum`: the
  optimal cost stored in ``optima.json`` by ``python grading/optima.py``;
* :func:`array`, :func:`worst`: checks whose failure message names the object and the error.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SPEC = json.loads((HERE / "tasks.json").read_text(encoding="utf-8"))
MODEL = SPEC["model"]
MASS, INERTIA, LENGTH, GRAVITY, DT = MODEL["m"], MODEL["I"], MODEL["r"], MODEL["g"], MODEL["dt"]
U_HOVER = np.full(2, MASS * GRAVITY / 2)
N, N_WAYPOINT = SPEC["N"], SPEC["n_waypoint"]


def euler_step(z, u):
    """``z + dt f(z, u)`` for one state ``(6,)`` or many ``(6, n)``, from the equations of motion."""
    z, u = np.asarray(z, float), np.asarray(u, float)
    x, vx, y, vy, theta, omega = z
    u1, u2 = u
    f = np.array([vx, -(u1 + u2) * np.sin(theta) / MASS, vy, (u1 + u2) * np.cos(theta) / MASS - GRAVITY, omega,
                  LENGTH * (u1 - u2) / INERTIA])
    return z + DT * f


def central_jacobians(z, u, h=1e-6):
    """``A (6, 6)``, ``B (6, 2)`` of :func:`euler_step` at ``(z, u)`` by central differences of step ``h``."""
    z, u = np.asarray(z, float), np.asarray(u, float)
    A = np.column_stack([(euler_step(z + h * e, u) - euler_step(z - h * e, u)) / (2 * h) for e in np.eye(6)])
    B = np.column_stack([(euler_step(z, u + h * e) - euler_step(z, u - h * e)) / (2 * h) for e in np.eye(2)])
    return A, B


def dare_gain(A, B, Q, R):
    """``K = -(R + B'PB)^{-1} B'PA`` with ``P`` the stabilizing solution of the discrete algebraic Riccati equation."""
    from scipy.linalg import solve_discrete_are

    P = solve_discrete_are(A, B, Q, R)
    return -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def lq_direct(A, B, Q, R, q=None, r=None, c=None):
    """The LQ problem ``min sum_n 1/2 z'Q_n z + q_n'z + 1/2 u'R_n u + r_n'u + 1/2 z_N'Q_N z_N + q_N'z_N``
    subject to ``z_{n+1} = A_n z_n + B_n u_n + c_n``, solved directly from every start step ``n``.

    ``A (N, n, n)``, ``B (N, n, m)``, ``Q (N+1, n, n)``, ``R (N, m, m)``, ``q (N+1, n)``, ``r (N, m)``,
    ``c (N, n)`` (zero if omitted).  From step ``n`` the states are eliminated (``Z = S z_n + T U + w``),
    the controls solve the normal equations ``(T'QT + R) U = -(T'Q S z_n + T'(Q w + q) + r)``, and the
    optimal cost is ``1/2 z_n'P_n z_n + p_n'z_n + const``.  Returns ``K (N, m, n)``, ``k (N, m)``,
    ``P (N+1, n, n)``, ``p (N+1, n)``: the first control is ``K_n z_n + k_n``.
    """
    A, B, Q, R = (np.asarray(a, float) for a in (A, B, Q, R))
    steps, n, m = B.shape
    q = np.zeros((steps + 1, n)) if q is None else np.asarray(q, float)
    r = np.zeros((steps, m)) if r is None else np.asarray(r, float)
    c = np.zeros((steps, n)) if c is None else np.asarray(c, float)
    K, k = np.zeros((steps, m, n)), np.zeros((steps, m))
    P, p = np.zeros((steps + 1, n, n)), np.zeros((steps + 1, n))
    P[steps], p[steps] = Q[steps], q[steps]
    for start in range(steps):
        count = steps - start  # controls u_start .. u_{N-1}, states z_start .. z_N
        S = np.zeros((count + 1, n, n))
        T = np.zeros((count + 1, n, count * m))
        w = np.zeros((count + 1, n))
        S[0] = np.eye(n)
        for j in range(count):
            i = start + j
            S[j + 1] = A[i] @ S[j]
            T[j + 1] = A[i] @ T[j]
            T[j + 1][:, j * m:(j + 1) * m] += B[i]
            w[j + 1] = A[i] @ w[j] + c[i]
        S, T, w = S.reshape(-1, n), T.reshape(-1, count * m), w.reshape(-1)
        Qb = np.zeros(((count + 1) * n, (count + 1) * n))
        Rb = np.zeros((count * m, count * m))
        for j in range(count + 1):
            Qb[j * n:(j + 1) * n, j * n:(j + 1) * n] = Q[start + j]
        for j in range(count):
            Rb[j * m:(j + 1) * m, j * m:(j + 1) * m] = R[start + j]
        qb, rb = q[start:].reshape(-1), r[start:].reshape(-1)
        H_uu = T.T @ Qb @ T + Rb
        H_ux = T.T @ Qb @ S
        g_u = T.T @ (Qb @ w + qb) + rb
        gain = -np.linalg.solve(H_uu, np.column_stack([H_ux, g_u]))
        K[start], k[start] = gain[:m, :n], gain[:m, n]
        P[start] = S.T @ Qb @ S + H_ux.T @ gain[:, :n]
        p[start] = S.T @ (Qb @ w + qb) + H_ux.T @ gain[:, n]
    return K, k, 0.5 * (P + P.transpose(0, 2, 1)), p


def random_lq(seed, steps=6, n=6, m=2, linear=True, affine=False):
    """A random well-posed LQ problem ``(A, B, Q, R, q, r, c)`` of ``steps`` steps (the tests' inputs)."""
    rng = np.random.default_rng(seed)
    A = np.eye(n) + 0.1 * rng.standard_normal((steps, n, n))
    B = 0.1 * rng.standard_normal((steps, n, m))
    L = rng.standard_normal((steps + 1, n, n))
    Q = L @ L.transpose(0, 2, 1) / n + 0.1 * np.eye(n)
    M = rng.standard_normal((steps, m, m))
    R = M @ M.transpose(0, 2, 1) / m + 0.5 * np.eye(m)
    q = rng.standard_normal((steps + 1, n)) if linear else np.zeros((steps + 1, n))
    r = rng.standard_normal((steps, m)) if linear else np.zeros((steps, m))
    c = 0.1 * rng.standard_normal((steps, n)) if affine else np.zeros((steps, n))
    return A, B, Q, R, q, r, c


def task(name):
    """The task ``name`` ("vertical" or "flip") of ``tasks.json``: ``z_ref (6, N+1)``, ``Q (N+1, 6, 6)``,
    ``u_ref (2,)`` (the hover thrusts), ``R (2, 2)``; the cost has no factor 1/2."""
    pb = SPEC["problems"][name]
    z_ref = np.tile(np.asarray(pb["zref_run"], float)[:, None], (1, N + 1))
    z_ref[4] += pb["theta_ramp"] * np.arange(N + 1)
    z_ref[:, N_WAYPOINT], z_ref[:, N] = pb["z_wp"], pb["z_N"]
    Q = np.tile(np.diag(pb["Q_run"]), (N + 1, 1, 1))
    Q[N_WAYPOINT], Q[N] = np.diag(pb["Q_wp"]), np.diag(pb["Q_N"])
    return z_ref, Q, U_HOVER.copy(), np.diag(pb["R"])


def task_cost(name, z, u):
    """``J = sum (z_n - zref_n)'Q_n (z_n - zref_n) + (u_n - u_ref)'R (u_n - u_ref) + terminal`` of task ``name``."""
    z_ref, Q, u_ref, R = task(name)
    dz, du = np.asarray(z, float) - z_ref, np.asarray(u, float) - u_ref[:, None]
    return float(np.einsum("ni,nij,nj->", dz.T, Q, dz.T) + np.einsum("in,ij,jn->", du, R, du))


def optimum(name):
    """The stored optimal cost of task ``name`` and the margin the tests allow (``optima.json``)."""
    stored = json.loads((HERE / "optima.json").read_text(encoding="utf-8"))
    return stored["tasks"][name]["J"], stored["margin"]


def array(value, name, shape):
    """``value`` as a float array of ``shape``; ``AssertionError`` naming ``name`` otherwise."""
    assert value is not None, f"{name} is not defined: define it in your notebook"
    try:
        out = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise AssertionError(f"{name} is not an array of numbers: {exc}") from None
    assert out.shape == tuple(shape), f"{name} has shape {out.shape}, expected {tuple(shape)}"
    assert np.all(np.isfinite(out)), f"{name} has entries that are not finite numbers"
    return out


def worst(got, expected, name, rtol, atol=0.0, hint=""):
    """Assert ``got`` equals ``expected`` within ``atol + rtol |expected|``; the message names the worst entry."""
    err = np.abs(got - expected) - (atol + rtol * np.abs(expected))
    if np.all(err <= 0):
        return
    idx = np.unravel_index(np.argmax(err), err.shape)
    raise AssertionError(f"{name} is wrong: at index {tuple(int(i) for i in idx)} it is {got[idx]:.6g}, the "
                         f"oracle's value is {expected[idx]:.6g}" + (f"; {hint}" if hint else ""))
