"""Linear-quadratic regulators: the Riccati recursions of this project.

Sign convention (everywhere): ``u - u* = K (z - z*) + k``.

* :func:`infinite_horizon_lqr` -- stationary gain from the discrete algebraic
  Riccati equation (DARE), solved by the structure-preserving doubling
  algorithm (quadratic convergence; exact to rounding even when the closed
  loop is slow, where fixed-point iteration needs thousands of sweeps).
* :func:`finite_horizon_lqr` -- the time-varying, affine Riccati backward
  pass, written as the course writes it.  The circle tracker below, iLQR's
  backward pass (:func:`ilqr.iterative_lqr`) and the feedback gains of every
  solve call it; the compiled KKT solve of :mod:`kkt` runs the same recursion.
* :func:`hover_controller`, :func:`circle_reference`,
  :func:`tracking_controller` -- the controllers of parts 2 and 3.

The finite-horizon problem (``n`` states, ``m`` controls, ``N`` steps), in the
cost convention of :class:`ocp.QuadraticCost` (no factor 1/2: the weights are
the cost's own, the linear terms carry a factor 2)::

    minimize    sum_{n<N} [ dz'Q_n dz + du'R_n du + 2 du'M_n dz + 2 q_n'dz + 2 r_n'du ]
                + dz_N'Q_N dz_N + 2 q_N'dz_N
    subject to  dz_{n+1} = A_n dz_n + B_n du_n + c_n,     dz_0 given.

Its solution is ``du_n = K_n dz_n + k_n`` with the cost-to-go
``V_n(dz) = dz'P_n dz + 2 p_n'dz + s_n``.  From ``P_N = Q_N``, ``p_N = q_N``,
``s_N = 0`` backwards, with ``P = P_{n+1}``, ``p = p_{n+1}`` and
``g_n = p + P c_n`` (where the dynamics land)::

    Q_zz = Q_n + A'P A      Q_uz = M_n + B'P A     Q_uu = R_n + B'P B
    Q_z  = q_n + A'g_n      Q_u  = r_n + B'g_n
    K_n = -Q_uu^{-1} Q_uz   k_n = -Q_uu^{-1} Q_u
    P_n = Q_zz + K'Q_uu K + K'Q_uz + Q_uz'K       (= Q_zz + Q_uz'K_n)
    p_n = Q_z  + K'Q_uu k + K'Q_u  + Q_uz'k       (= Q_z  + Q_uz'k_n)
    s_n = s_{n+1} + c_n'(g_n + p) + k'Q_uu k + 2 Q_u'k

(the short forms in brackets hold for the unconstrained ``K_n, k_n``; the long
ones for any, e.g. the clamped gains of control-limited DDP).  With ``M = 0``,
``q = r = 0`` this is the recursion of the notebook's Part 3:
``P_n = Q + A'P A + A'P B K_n``, ``p_n = A'g_n + A'P B k_n``.  Halving the cost
changes no gain: the same ``K_n, k_n`` minimize the convention with the factor
1/2 (``1/2 dz'Q dz + q'dz``, as in :mod:`kkt`), whose ``s_n`` is half.

(The source report writes the feedforward as ``k_n = -(R + B'PB)^{-1} B'P A``,
a copy of ``K_n``; the correct feedforward above is driven by the linear terms
``q, r`` and the dynamics' offset ``c`` through ``g_n``.)
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.linalg.lapack import dgesv as _gesv, dpotrf as _potrf, dpotrs as _potrs

from . import quadrotor
from .checks import as_array, as_count, check_symmetric, check_weight

__all__ = ["CIRCLE_PERIOD", "DARE_STEPS", "DARE_TOLERANCE", "LQRSolution", "NotPositiveDefiniteError", "box_qp",
           "circle_reference", "finite_horizon_lqr", "flat_circle_reference", "hover_controller",
           "infinite_horizon_lqr", "tracking_controller"]


class NotPositiveDefiniteError(np.linalg.LinAlgError):
    """``Quu`` (plus regularization) is not positive definite at ``step``."""

    def __init__(self, step):
        super().__init__(f"Quu is not positive definite at step {step}")
        self.step = step


def _check_stabilizable(A, B):
    """PBH test: rank [A - lambda I, B] = n for every eigenvalue with |lambda| >= 1."""
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        if abs(lam) >= 1.0 - 1e-12:
            sv = np.linalg.svd(np.hstack([A - lam * np.eye(n), B]), compute_uv=False)
            if sv[-1] <= 1e-10 * max(1.0, sv[0]):
                raise ValueError(f"(A, B) is not stabilizable: the mode with eigenvalue {lam:.4g} is not controllable")


# ---------------------------------------------------------------------------
# infinite horizon
# ---------------------------------------------------------------------------
#: The doubling iteration of :func:`infinite_horizon_lqr`: its relative tolerance and its steps at most
#: (each step squares the closed-loop contraction: a hundred are far more than any stabilizable pair needs).
DARE_TOLERANCE = 1e-14
DARE_STEPS = 100


def infinite_horizon_lqr(A, B, Q, R):
    """Stationary LQR gain of ``z+ = A z + B u`` with cost ``sum z'Q z + u'R u``.

    Parameters
    ----------
    A : (n, n);  B : (n, m);  Q : (n, n) symmetric PSD;  R : (m, m) symmetric PD.

    Returns
    -------
    K : (m, n)  gain of the law ``u = K z`` (``K = -(R + B'PB)^{-1} B'PA``).
    P : (n, n)  stabilizing solution of ``P = Q + A'PA - A'PB (R + B'PB)^{-1} B'PA``.

    Raises
    ------
    ValueError
        Bad shapes, NaN, non-symmetric or indefinite weights, ``(A, B)`` not
        stabilizable, or no stabilizing solution (e.g. an undamped mode that
        ``Q`` does not see).

    Notes
    -----
    Structure-preserving doubling: ``A_0 = A``, ``G_0 = B R^{-1} B'``,
    ``H_0 = Q``, ``W = I + G_k H_k``::

        A_{k+1} = A_k W^{-1} A_k
        G_{k+1} = G_k + A_k W^{-1} G_k A_k'
        H_{k+1} = H_k + A_k' H_k W^{-1} A_k   -> P

    Each doubling step squares the closed-loop contraction, so about
    ``log2(#fixed-point sweeps)`` steps suffice.
    """
    A = as_array(A, "A", ("n", "n"))
    n = A.shape[0]
    B = as_array(B, "B", (n, "m"))
    m = B.shape[1]
    Q = as_array(Q, "Q", (n, n))
    R = as_array(R, "R", (m, m))
    check_weight(Q, "Q")
    check_weight(R, "R", definite=True)
    tol, max_iterations = DARE_TOLERANCE, DARE_STEPS
    P, converged, stable = _doubling(A, B, Q, R, tol, max_iterations)
    K = _gain(A, B, R, P) if converged else None
    if converged and not stable:
        stable = _is_stable(A, B, K)  # A_k decays slowly: decide by the eigenvalues
    if not stable:
        _check_stabilizable(A, B)
        # Q does not see an unstable mode: the doubling then converges to a
        # non-stabilizing solution (or diverges).  Start from the stabilizing gain
        # of a slightly heavier Q and refine on the true Q by Newton-Kleinman.
        bump = 1e-6 * max(1.0, np.abs(Q).max())
        P, converged, _ = _doubling(A, B, Q + bump * np.eye(n), R, tol, max_iterations)
        if converged:
            K = _gain(A, B, R, P)
            stable = _is_stable(A, B, K)
            if stable:
                P, K, stable = _newton_kleinman(A, B, Q, R, K, max_iterations)
    if not converged:
        raise ValueError(f"the Riccati iteration did not converge in {max_iterations} doubling steps")
    if not stable:
        raise ValueError("no stabilizing solution of the Riccati equation: (A, B) is stabilizable but a mode "
                         "on the unit circle is not observed through Q")
    return K, P


def _doubling(A, B, Q, R, tol, max_iterations):
    """Structure-preserving doubling.

    Returns ``(P, converged, stable)``.  ``A_k`` behaves like the closed loop
    raised to the power ``2^k``, so at convergence it has vanished exactly
    when the solution is stabilizing (and not when ``Q`` misses a mode that
    does not decay): that is the stability test, without an eigenvalue solve.
    """
    n = A.shape[0]
    eye = np.eye(n)
    Ak = A
    G = B @ _spd_solve(R, B.T)
    H = Q.copy()
    rhs = np.empty((n, 2 * n))
    converged = stable = False
    # the next increment of H is of order |A_k|^2 |H|: below tol once |A_k| < sqrt(tol)
    small = np.sqrt(tol) * max(1.0, np.abs(A).max())
    with np.errstate(all="ignore"):
        for _ in range(max_iterations):
            W = G @ H
            W += eye
            rhs[:, :n], rhs[:, n:] = Ak, G
            V, info = _gesv(W, rhs, overwrite_a=1, overwrite_b=1)[2:]
            if info:
                break
            VA = V[:, :n]
            increment = (Ak.T @ H) @ VA
            H += increment
            G += (Ak @ V[:, n:]) @ Ak.T
            Ak = Ak @ VA
            if np.abs(Ak).max() <= small:
                converged = stable = True
                break
            change = np.abs(increment).max()
            if change <= tol * np.abs(H).max():
                converged = True
                break
            if not np.isfinite(change):
                break
    return 0.5 * (H + H.T), converged, stable


def _spd_solve(M, rhs):
    """``M^{-1} rhs`` for a symmetric positive definite ``M`` (Cholesky); LinAlgError otherwise."""
    factor, info = _potrf(M, lower=1, clean=0)
    if info:
        raise np.linalg.LinAlgError("matrix is not positive definite")
    return _potrs(factor, rhs, lower=1)[0]


def _gain(A, B, R, P):
    """``K = -(R + B'PB)^{-1} B'PA``."""
    BP = B.T @ P
    return -_spd_solve(R + BP @ B, BP @ A)


def _is_stable(A, B, K):
    with np.errstate(all="ignore"):
        return bool(np.all(np.isfinite(K)) and np.abs(np.linalg.eigvals(A + B @ K)).max() < 1.0)


def _newton_kleinman(A, B, Q, R, K, max_iterations):
    """Newton's method on the DARE from a stabilizing ``K``: each step solves the
    Lyapunov equation ``P = Acl'P Acl + Q + K'RK`` (as a Kronecker system)."""
    n = A.shape[0]
    P = np.zeros((n, n))
    for _ in range(max_iterations):
        Acl = A + B @ K
        rhs = (Q + K.T @ R @ K).ravel()
        P_next = np.linalg.solve(np.eye(n * n) - np.kron(Acl.T, Acl.T), rhs).reshape(n, n)
        P_next = 0.5 * (P_next + P_next.T)
        done = np.abs(P_next - P).max() <= 1e-13 * np.abs(P_next).max()  # relative: P -> 0 is marginal
        P = P_next
        K = _gain(A, B, R, P)
        if not _is_stable(A, B, K):
            return P, K, False
        if done:
            return P, K, True
    return P, K, False  # no quadratic convergence: the solution is not stabilizing


# ---------------------------------------------------------------------------
# finite horizon, time-varying, affine
# ---------------------------------------------------------------------------
class LQRSolution(NamedTuple):
    """Result of :func:`finite_horizon_lqr` (shapes for ``N`` steps, ``n`` states, ``m`` controls).

    ``K (N, m, n)``, ``k (N, m)``: the policy ``du_n = K_n dz_n + k_n``;
    ``P (N+1, n, n)``, ``p (N+1, n)``, ``s (N+1,)``: the cost-to-go
    ``V_n(dz) = dz'P_n dz + 2 p_n'dz + s_n``;  ``expected = (d1, d2)``: from
    ``dz_0 = 0`` with ``c = 0`` (a trajectory that is its own linearization, as
    in iLQR), the step ``du = alpha k + K dz`` changes the quadratic model by
    ``alpha d1 + alpha**2 d2`` (``d1 = 2 sum Q_u'k``, ``d2 = sum k'Q_uu k``, the
    unregularized ``Q_uu``).
    """

    K: np.ndarray
    k: np.ndarray
    P: np.ndarray
    p: np.ndarray
    s: np.ndarray
    expected: tuple

    def value(self, dz0):
        """Optimal cost-to-go ``dz0'P_0 dz0 + 2 p_0'dz0 + s_0`` from ``dz0`` (exact when solved
        without regularization)."""
        dz0 = np.asarray(dz0, dtype=float)
        return float(dz0 @ self.P[0] @ dz0 + 2.0 * self.p[0] @ dz0 + self.s[0])


def box_qp(H, g, lower, upper, max_iterations=50, tol=1e-13):
    """Minimize ``1/2 x'H x + g'x`` subject to ``lower <= x <= upper`` by projected Newton.

    ``H (m, m)`` symmetric positive definite, ``g, lower, upper (m,)`` with
    ``lower <= 0 <= upper`` (the start ``x = 0`` is feasible).  Each iteration
    fixes the variables at a bound whose gradient pushes outwards, takes a
    Newton step on the others and projects it with an Armijo backtracking
    search (Bertsekas 1982; Tassa, Mansard & Todorov 2014).

    Returns ``(x, free)``: the minimizer and a boolean mask of the variables
    not clamped at a bound.
    """
    def free_variables(x, grad):  # not at a bound that the gradient pushes against
        return ~(((x <= lower) & (grad > 0)) | ((x >= upper) & (grad < 0)))

    x = np.clip(np.zeros_like(g), lower, upper)
    for _ in range(max_iterations):
        grad = g + H @ x
        free = free_variables(x, grad)
        if not free.any():
            return x, free
        factor, info = _potrf(H[np.ix_(free, free)], lower=1, clean=0)
        if info:
            raise np.linalg.LinAlgError("H is not positive definite on the free variables")
        dx = np.zeros_like(x)
        dx[free] = -_potrs(factor, grad[free], lower=1)[0]
        if np.abs(dx).max() <= tol * max(1.0, np.abs(x).max()):
            return x, free
        value = 0.5 * x @ H @ x + g @ x
        slope = grad @ dx
        step = 1.0
        while True:
            trial = np.clip(x + step * dx, lower, upper)
            if 0.5 * trial @ H @ trial + g @ trial <= value + 0.1 * step * slope or step < 1e-12:
                break
            step *= 0.5
        x = trial
    return x, free_variables(x, g + H @ x)


def finite_horizon_lqr(A, B, Q, R, q=None, r=None, M=None, c=None, Q_N=None, regularization=0.0,
                       k_lower=None, k_upper=None, check=True):
    """Solve the time-varying affine LQ problem of the module docstring by one Riccati pass.

    Parameters
    ----------
    A : (N, n, n);  B : (N, n, m) -- the dynamics ``dz_{n+1} = A_n dz_n + B_n du_n + c_n``.
    Q : (n, n) constant or (N+1, n, n) per step (``Q[N]`` terminal), symmetric;
    R : (m, m) constant or (N, m, m), symmetric -- the weights, as in ``ocp.QuadraticCost``.
    q : (N+1, n), r : (N, m), M : (N, m, n), c : (N, n) -- optional, zero if omitted.
    Q_N : (n, n), optional terminal weight (default ``Q[N]``, or ``Q`` if constant).
    regularization : float >= 0
        ``mu`` added to the diagonal of ``Q_uu`` (Levenberg-Marquardt damping).
    k_lower, k_upper : (N, m), optional
        Box on the feedforward, ``k_lower <= k_n <= k_upper`` (control-limited
        DDP): ``k_n`` solves the box QP of ``Q_uu, Q_u`` (:func:`box_qp`) and
        the rows of ``K_n`` of clamped controls are zero.  Needs both, with
        ``k_lower <= 0 <= k_upper``.
    check : bool
        Validate shapes and finiteness (inner loops pass False).

    Returns
    -------
    LQRSolution

    Raises
    ------
    NotPositiveDefiniteError
        ``Q_uu + mu I`` is not positive definite (Cholesky fails) at some step.
    ValueError
        (``check``) an argument of the wrong shape, not finite or not symmetric (named).
    """
    if check:
        A, B, Q, R, q, r, M, c, Q_N = _lq_arguments(A, B, Q, R, q, r, M, c, Q_N)
        if not (np.isfinite(regularization) and regularization >= 0):
            raise ValueError(f"regularization must be a non-negative number, got {regularization}")
        k_lower, k_upper = _feedforward_box(k_lower, k_upper, B.shape[0], B.shape[2])
    N, n, m = B.shape
    Q_N = (Q if Q.ndim == 2 else Q[N]) if Q_N is None else Q_N
    Qs, Rs = np.broadcast_to(Q, (N + 1, n, n)), np.broadcast_to(R, (N, m, m))  # constant weights: views
    K, k = np.empty((N, m, n)), np.empty((N, m))
    P, p, s = np.empty((N + 1, n, n)), np.empty((N + 1, n)), np.empty(N + 1)
    P[N], p[N], s[N] = Q_N, (0.0 if q is None else q[N]), 0.0
    d1 = d2 = 0.0
    damping = regularization * np.eye(m)
    rhs = np.empty((m, n + 1))  # [Q_uz, Q_u]: one triangular solve for K_n and k_n
    for i in range(N - 1, -1, -1):
        A_i, B_i, P_next, p_next = A[i], B[i], P[i + 1], p[i + 1]
        g = p_next if c is None else p_next + P_next @ c[i]  # where the dynamics land
        PA, PB = P_next @ A_i, P_next @ B_i
        Q_zz = Qs[i] + A_i.T @ PA
        Q_uz = B_i.T @ PA if M is None else M[i] + B_i.T @ PA
        Q_uu = Rs[i] + B_i.T @ PB
        Q_z = A_i.T @ g if q is None else q[i] + A_i.T @ g
        Q_u = B_i.T @ g if r is None else r[i] + B_i.T @ g
        # K_n = -Q_uu^{-1} Q_uz, k_n = -Q_uu^{-1} Q_u; the Cholesky factorization tests Q_uu > 0
        factor, info = _potrf(Q_uu + damping if regularization else Q_uu, lower=1, clean=0)
        if info:
            raise NotPositiveDefiniteError(i)
        rhs[:, :n], rhs[:, n] = Q_uz, Q_u
        gains = _potrs(factor, rhs, lower=1)[0]
        K_i, k_i = -gains[:, :n], -gains[:, n]
        if k_lower is not None and not np.all((k_lower[i] <= k_i) & (k_i <= k_upper[i])):
            K_i, k_i = _clamped_gains(Q_uu + damping, Q_uz, Q_u, K_i, k_lower[i], k_upper[i])
            KQ = K_i.T @ Q_uu  # the long forms: any K_n, k_n
            P_i = Q_zz + KQ @ K_i + K_i.T @ Q_uz + Q_uz.T @ K_i
            p[i] = Q_z + KQ @ k_i + K_i.T @ Q_u + Q_uz.T @ k_i
        else:  # the short forms: the minimizing K_n, k_n
            P_i = Q_zz + Q_uz.T @ K_i
            p[i] = Q_z + Q_uz.T @ k_i
        P[i] = 0.5 * (P_i + P_i.T)
        K[i], k[i] = K_i, k_i
        kQk, Qk = k_i @ Q_uu @ k_i, Q_u @ k_i
        s[i] = s[i + 1] + (0.0 if c is None else c[i] @ (g + p_next)) + kQk + 2.0 * Qk
        d1 += 2.0 * Qk
        d2 += kQk
    return LQRSolution(K, k, P, p, s, (float(d1), float(d2)))


def _clamped_gains(Q_uu, Q_uz, Q_u, K, lower, upper):
    """Control-limited DDP's gains of one step: ``k`` the box QP's solution, the rows of ``K`` of
    clamped controls zero, the others ``-Q_uu^{-1} Q_uz`` on the free controls."""
    k, free = box_qp(2.0 * Q_uu, 2.0 * Q_u, lower, upper)  # the model 1/2 x'(2 Q_uu) x + (2 Q_u)'x
    K_c = np.zeros_like(K)
    if free.all():
        K_c[:] = K
    elif free.any():
        sub, _ = _potrf(Q_uu[np.ix_(free, free)], lower=1, clean=0)
        K_c[free] = -_potrs(sub, Q_uz[free], lower=1)[0]
    return K_c, k


def _lq_arguments(A, B, Q, R, q, r, M, c, Q_N):
    """The arguments of :func:`finite_horizon_lqr` checked: shapes, finiteness and symmetry (named)."""
    A = as_array(A, "A", ("N", "n", "n"))
    N, n = A.shape[0], A.shape[1]
    B = as_array(B, "B", (N, n, "m"))
    m = B.shape[2]
    Q = _weight(Q, "Q", n, N + 1)
    R = _weight(R, "R", m, N)
    q = None if q is None else as_array(q, "q", (N + 1, n))
    r = None if r is None else as_array(r, "r", (N, m))
    M = None if M is None else as_array(M, "M", (N, m, n))
    c = None if c is None else as_array(c, "c", (N, n))
    if Q_N is not None:
        Q_N = as_array(Q_N, "Q_N", (n, n))
        check_symmetric(Q_N, "Q_N")
    check_symmetric(Q, "Q")
    check_symmetric(R, "R")
    return A, B, Q, R, q, r, M, c, Q_N


def _weight(value, name, size, steps):
    """A weight ``(size, size)`` (constant) or ``(steps, size, size)`` (per step), checked."""
    if np.ndim(value) == 3:
        return as_array(value, name, (steps, size, size))
    if np.ndim(value) == 2:
        return as_array(value, name, (size, size))
    raise ValueError(f"{name} must have shape ({size}, {size}) or ({steps}, {size}, {size}), got {np.shape(value)}")


def _feedforward_box(k_lower, k_upper, N, m):
    """The box of control-limited DDP checked: both or neither, ``(N, m)``, ``k_lower <= 0 <= k_upper``."""
    if (k_lower is None) != (k_upper is None):
        raise ValueError("k_lower and k_upper must be given together")
    if k_lower is None:
        return None, None
    k_lower = np.asarray(k_lower, dtype=float)
    k_upper = np.asarray(k_upper, dtype=float)
    if k_lower.shape != (N, m) or k_upper.shape != (N, m):
        raise ValueError(f"k_lower and k_upper must have shape ({N}, {m})")
    if np.any(k_lower > 0) or np.any(k_upper < 0) or np.isnan(k_lower).any() or np.isnan(k_upper).any():
        raise ValueError("k_lower <= 0 <= k_upper must hold (the nominal controls within their bounds)")
    return k_lower, k_upper


# ---------------------------------------------------------------------------
# part 2: hover
# ---------------------------------------------------------------------------
def hover_controller(x0, y0, Q=None, R=None):
    """LQR controller ``u = U_HOVER + K (z - z*)`` holding ``z* = [x0, 0, y0, 0, 0, 0]`` at rest.

    ``x0``, ``y0``: the target position in m (numbers, required: a controller holds the target
    it is given); ``Q`` (6, 6) and ``R`` (2, 2) default to identities
    (``hover_controller(1.0, 1.0, Q=..., R=...)``).  Returns
    ``controller(z, i)`` for :func:`quadrotor.simulate`; the gain is
    ``controller.K`` and the target ``controller.z_target``.
    """
    for name, value in (("x0", x0), ("y0", y0)):
        if np.ndim(value) != 0:
            raise ValueError(f"{name} must be a number (the target's position in m), got an array of shape "
                             f"{np.shape(value)}; weights go by name: hover_controller(x0, y0, Q=..., R=...)")
    z_star = as_array([x0, 0.0, y0, 0.0, 0.0, 0.0], "target (x0, y0)", (6,))
    A, B = quadrotor.get_linearization(z_star, quadrotor.U_HOVER)
    K, _ = infinite_horizon_lqr(A, B, np.eye(6) if Q is None else Q, np.eye(2) if R is None else R)
    u_star = quadrotor.U_HOVER.copy()

    def controller(z, i):
        return u_star + K @ (z - z_star)

    controller.K = K
    controller.z_target = z_star
    return controller


# ---------------------------------------------------------------------------
# part 3: circle tracking
# ---------------------------------------------------------------------------
CIRCLE_PERIOD = 10.0  # s per lap


def circle_reference(theta, horizon_length=1000):
    """The course's circle: radius 1 m around the origin, one lap in ``CIRCLE_PERIOD`` s,
    counter-clockwise from ``(1, 0)``, theta held constant.

    The reference controls are the hover thrusts ``U_HOVER`` (the operating
    point of the course).  The reference is *not* dynamically feasible:
    holding theta fixes the thrust direction, while the circle needs a
    centripetal acceleration that turns with the robot's position (and at
    theta != 0 a constant sideways push would need cancelling), so the
    mismatch ``f(z_ref_n, u_ref_n) - z_ref_{n+1}`` is non-zero and the
    tracking LQR carries it as the affine term ``c_n``.

    Returns
    -------
    z_ref : (6, N+1);  u_ref : (2, N)
    """
    theta = float(as_array(theta, "theta", ()))
    horizon_length = as_count(horizon_length, "horizon_length", 1)
    radius, w = 1.0, 2.0 * np.pi / CIRCLE_PERIOD
    t = np.arange(horizon_length + 1) * quadrotor.DELTA_T
    cos, sin = np.cos(w * t), np.sin(w * t)
    z_ref = np.vstack([radius * cos, -radius * w * sin, radius * sin, radius * w * cos,
                       np.full_like(t, theta), np.zeros_like(t)])
    u_ref = np.tile(quadrotor.U_HOVER[:, None], (1, horizon_length))
    return z_ref, u_ref


def flat_circle_reference(horizon_length=1000):
    """The course's circle (as :func:`circle_reference`), dynamically feasible, from the planar
    quadrotor's differential flatness.

    ``(x, y)`` are flat outputs: the thrust vector must supply the required
    acceleration, ``(u1 + u2) (-sin theta, cos theta) = m (x'', y'' + g)``, so

    * ``theta = atan2(-x'', y'' + g)``, ``u1 + u2 = m |(x'', y'' + g)|``,
    * ``omega = theta'``, ``u1 - u2 = I theta'' / r``,

    with the derivatives of ``x = radius cos(w t)``, ``y = radius sin(w t)``
    taken analytically (up to the fourth, for ``theta''``).  The reference
    satisfies the continuous dynamics exactly and the Euler step up to
    ``O(DELTA_T^2)`` per step.  Same layout as :func:`circle_reference`.
    """
    horizon_length = as_count(horizon_length, "horizon_length", 1)
    radius, w = 1.0, 2.0 * np.pi / CIRCLE_PERIOD
    t = np.arange(horizon_length + 1) * quadrotor.DELTA_T
    cos, sin = np.cos(w * t), np.sin(w * t)
    # numerator and denominator of tan(theta) and their first two time derivatives
    num, num1, num2 = radius * w**2 * cos, -radius * w**3 * sin, -radius * w**4 * cos
    den = quadrotor.GRAVITY - radius * w**2 * sin
    den1, den2 = -radius * w**3 * cos, radius * w**4 * sin
    norm2 = num**2 + den**2
    theta = np.arctan2(num, den)
    cross = num1 * den - num * den1
    omega = cross / norm2
    alpha = ((num2 * den - num * den2) * norm2 - cross * 2 * (num * num1 + den * den1)) / norm2**2
    thrust = quadrotor.MASS * np.sqrt(norm2)
    torque_split = quadrotor.INERTIA * alpha / quadrotor.LENGTH
    z_ref = np.vstack([radius * cos, -radius * w * sin, radius * sin, radius * w * cos, theta, omega])
    u_ref = np.vstack([(thrust + torque_split) / 2, (thrust - torque_split) / 2])[:, :-1]
    return z_ref, u_ref


def tracking_controller(z_ref, u_ref, Q, R, Q_N=None):
    """Time-varying LQR tracking ``z_ref``, linearized along ``(z_ref, u_ref)``.

    Minimizes ``sum (z_n - zref_n)'Q (z_n - zref_n) + (u_n - uref_n)'R (u_n - uref_n)
    + (z_N - zref_N)'Q_N (z_N - zref_N)`` for the dynamics linearized along the
    reference, with the affine term ``c_n = f(zref_n, uref_n) - zref_{n+1}``
    that makes an infeasible reference exact in the model.

    Parameters
    ----------
    z_ref : (6, N+1);  u_ref : (2, N);  Q : (6, 6);  R : (2, 2);  Q_N : (6, 6), default Q.

    Returns
    -------
    controller(z, i) = u_ref_i + K_i (z - z_ref_i) + k_i, valid for ``0 <= i < N``,
    with attributes ``K (N, 2, 6)`` and ``k (N, 2)``.

    Notes
    -----
    Theta cannot follow a constant reference on a circle: the horizontal
    acceleration is ``-(u1 + u2) sin(theta) / m``, and the circle needs one
    that varies as ``-w^2 cos(w t)``, so theta must vary with it.  At
    ``theta = pi/4`` the controller gives up the angle (the robot flies
    nearly level, about pi/4 from the reference) to keep the position.  With
    weak velocity weights (``Q = diag(100, 1, 100, 1, 1, 1)``) the pi/4
    tracker even diverges under pushes: its gains come from a linearization
    at 45 degrees while the robot flies level.
    """
    z_ref = as_array(z_ref, "z_ref", (6, "N+1"))
    N = z_ref.shape[1] - 1
    u_ref = as_array(u_ref, "u_ref", (2, N))
    Q = as_array(Q, "Q", (6, 6))
    R = as_array(R, "R", (2, 2))
    Q_N = Q if Q_N is None else as_array(Q_N, "Q_N", (6, 6))
    check_weight(Q, "Q")
    check_weight(Q_N, "Q_N")
    check_weight(R, "R", definite=True)
    A, B = quadrotor.get_linearization(z_ref[:, :N], u_ref)
    c = (quadrotor.next_states(z_ref[:, :N], u_ref) - z_ref[:, 1:]).T  # F(z_ref_n, u_ref_n) - z_ref_{n+1}
    sol = finite_horizon_lqr(A, B, Q, R, c=c, Q_N=Q_N, check=False)
    K, k = sol.K, sol.k
    zr, ur = z_ref.T.copy(), u_ref.T.copy()

    def controller(z, i):
        if not 0 <= i < N:
            raise ValueError(f"step {i} is outside the tracking horizon 0..{N - 1}")
        return ur[i] + K[i] @ (z - zr[i]) + k[i]

    controller.K, controller.k = K, k
    return controller
