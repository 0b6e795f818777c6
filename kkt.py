"""The Newton step of a multiple-shooting optimal control problem: one structured KKT solve.

Unknowns, stacked stage by stage (``n`` states, ``m`` controls, ``N`` steps)::

    w = [dz_0, du_0, dz_1, du_1, ..., du_{N-1}, dz_N]       (size n + N (n + m))

QP (the SQP subproblem; ``H`` is the Hessian of the Lagrangian)::

    minimize    sum_n 1/2 [dz_n; du_n]' H_n [dz_n; du_n] + 1/2 dz_N'H_N dz_N + g'w
    subject to  A_n dz_n + B_n du_n - dz_{n+1} + c_n = 0,    dz_0 = 0.

The Hessian is block diagonal in this order (the cost is a sum over stages and
the defect ``F(z_n, u_n) - z_{n+1}`` is nonlinear in ``(z_n, u_n)`` only).
Written ``min 1/2 w'H w + g'w s.t. C w + c = 0``, the KKT system
``[[H, C'], [C, 0]] [w; lam] = [-g; -c]`` ordered stage by stage is banded
(block tridiagonal).  Bounds on the unknowns (the interior point of
:mod:`sqp`) enter as a diagonal ``D`` added to ``H``, the regularization
``delta`` as ``delta I``: neither changes the structure.

The system is factorized exactly, without regularizing the constraints, by
its block elimination from the last stage back, the Riccati recursion::

    P_N = H_N,    for n = N-1 .. 0:
        Q_zz = H_zz + A'P A,   Q_uz = H_uz + B'P A,   Q_uu = H_uu + B'P B   (P = P_{n+1})
        Q_uu = L L'  (Cholesky),   K_n = -Q_uu^{-1} Q_uz,   P_n = Q_zz + Q_uz' K_n,

and solved for any right-hand side by one backward and one forward vector
pass (``du_n = K_n dz_n + k_n``; the defects' multipliers are the cost-to-go
gradients ``lam_n = P_{n+1} dz_{n+1} + p_{n+1}``).  Every ``Q_uu`` is positive
definite exactly when ``H`` is positive definite on the null space of ``C``
(with ``dz_0 = 0``), so the factorization also tests the curvature and names
the stage where it fails.

It replaced a banded Cholesky factorization of ``H + C'C / eps`` (the
constraints regularized by ``eps``, the error removed by iterative
refinement): with the ground active that refinement contracted by only 0.8 a
sweep, and the band stored twice as much per stage.  Measured on the spec
problems and 20 random waypoint tasks with limits and ground, both reach the
same J; the recursion takes 30-55 % less time.  A bound's curvature that grows without
limit (a state that the dynamics pin to its bound: no interior) would make
``A'P A`` lose the neighbouring curvature to rounding; :mod:`sqp` relaxes state
bounds by 1e-8 as IPOPT does, which keeps it finite.

The kernels are compiled with Numba: loops over ``N`` stages of products of
``n x n`` and ``n x m`` blocks, which NumPy could only run as batched products
inside a Python loop over the stages.
"""
from __future__ import annotations

import numpy as np
from numba import njit


class RiccatiKKT:
    """The KKT system above for a fixed ``(N, n, m)``, factorized by the Riccati recursion.

    The solve is direct and exact up to rounding: there is no regularization error to
    refine away (measured on the spec problems, a sweep of iterative refinement changed
    the step by less than 1e-12).
    """

    def __init__(self, N, n, m):
        self.N, self.n, self.m = N, n, m
        self.stride = n + m
        self.size = n + N * self.stride
        self._factorized = False  # the stored problem's factors are in _factor
        self._D = np.zeros((N + 1, self.stride))
        self._factor = (np.zeros((N + 1, n, n)), np.zeros((N, m, m)), np.zeros((N, m, n)))  # P, L, K

    # -- between the global vector and the stages --
    def stack(self, z_part, u_part):
        """The global vector of ``z_part (N+1, n)`` and ``u_part (N, m)`` (either may be a scalar)."""
        X = np.zeros((self.N + 1, self.stride))
        X[:, : self.n], X[:-1, self.n:] = z_part, u_part
        return X.reshape(-1)[: self.size].copy()

    def split(self, w):
        """``(dz (N+1, n), du (N, m))`` from a global vector (views of a copy)."""
        W = np.zeros((self.N + 1, self.stride))
        W.reshape(-1)[: self.size] = w
        return W[:, : self.n], W[:-1, self.n:]

    def transposed_product(self, AB, lam):
        """``C'lam`` (global) for the linearized dynamics ``AB (N, n, n+m)`` and multipliers
        ``lam (N, n)`` of the defects."""
        out = np.zeros(self.size)
        _add_transposed_product(out, np.ascontiguousarray(AB, dtype=float), np.ascontiguousarray(lam, dtype=float))
        return out

    # -- the step --
    def set_problem(self, H, AB, diagonal=None):
        """Store the symmetric Hessian blocks ``H (N+1, n+m, n+m)`` of ``[dz_n, du_n]`` (the last
        block's ``dz`` part is the terminal Hessian, its control rows and columns are ignored), the
        linearized dynamics ``AB (N, n, n+m)`` = ``[A_n, B_n]`` and an optional diagonal
        ``D (n + N (n+m),)`` added to the Hessian (the bounds' curvature).  ``H`` and ``AB`` are
        kept by reference (no copy per Newton step): change them only for the next problem."""
        H = np.ascontiguousarray(H, dtype=float)
        AB = np.ascontiguousarray(AB, dtype=float)
        if H.shape != (self.N + 1, self.stride, self.stride) or AB.shape != (self.N, self.n, self.stride):
            raise ValueError(f"H must be {(self.N + 1, self.stride, self.stride)} and AB "
                             f"{(self.N, self.n, self.stride)}, got {H.shape} and {AB.shape}")
        if diagonal is None:
            self._D[:] = 0.0
        else:
            D = np.asarray(diagonal, dtype=float)
            if D.shape != (self.size,):
                raise ValueError(f"diagonal must be ({self.size},), got {D.shape}")
            self._D.reshape(-1)[: self.size] = D
            self._D[0, : self.n] = 0.0  # dz_0 is fixed
        self._H, self._AB, self._factorized = H, AB, False

    def factorize(self, regularization=0.0):
        """The Riccati recursion with ``H + D + delta I`` (``delta`` = ``regularization``).

        Raises
        ------
        numpy.linalg.LinAlgError
            ``H + D + delta I`` is not positive definite on the null space of ``C``.
        """
        self._factorized = False
        failed = _factor(self._H, self._AB, self._D, float(regularization), *self._factor)
        if failed:
            raise np.linalg.LinAlgError(f"the reduced Hessian is not positive definite (stage {failed - 1})")
        self._factorized = True

    def step(self, g, c):
        """Newton step ``w`` (global, ``dz_0 = 0``) and multipliers ``lam (N, n)`` of the stored,
        factorized problem for the cost gradient ``g (n + N (n+m),)`` and the defects ``c (N, n)``."""
        if not self._factorized:
            raise RuntimeError("step() needs a successful factorize() of the stored problem")
        G = np.zeros((self.N + 1, self.stride))
        G.reshape(-1)[: self.size] = g
        W, lam = _solve(self._factor, self._AB, G, np.ascontiguousarray(c, dtype=float))
        return W.reshape(-1)[: self.size].copy(), lam

    def solve(self, H, AB, g, c, regularization=0.0, diagonal=None):
        """:meth:`set_problem`, :meth:`factorize` and :meth:`step` in one call."""
        self.set_problem(H, AB, diagonal)
        self.factorize(regularization)
        return self.step(g, c)


# ---------------------------------------------------------------------------
# compiled kernels
# ---------------------------------------------------------------------------
@njit(cache=True)
def _add_transposed_product(out, AB, lam):
    """``out += C'lam`` (global vector) for ``C = [.. A_k, B_k, -I ..]`` and ``lam (N, n)``."""
    N, n, s = AB.shape
    for k in range(N):
        o = k * s
        for i in range(s):
            acc = 0.0
            for r in range(n):
                acc += AB[k, r, i] * lam[k, r]
            out[o + i] += acc
        for r in range(n):
            out[o + s + r] -= lam[k, r]


@njit(cache=True)
def _factor(H, AB, D, mu, P, L, K):
    """The cost-to-go Hessians ``P (N+1, n, n)``, Cholesky factors ``L (N, m, m)`` of ``Q_uu``
    and gains ``K (N, m, n)`` of the KKT system with ``H + D + mu I``, written in place;
    returns 1 + the first stage whose ``Q_uu`` is not positive definite, 0 on success.
    Stage arrays: ``H (N+1, s, s)``, ``D (N+1, s)`` with ``s = n + m`` (stage N's control
    part is padding), ``AB (N, n, s)``."""
    N, n, s = AB.shape
    m = s - n
    L[:] = 0.0
    for i in range(n):
        for j in range(n):
            P[N, i, j] = H[N, i, j]
        P[N, i, i] += D[N, i] + mu
    PAB = np.empty((n, s))
    Q = np.empty((s, s))
    for k in range(N - 1, -1, -1):
        # P AB, then Q = H + D + mu I + AB' P AB (only the blocks needed: uu, uz, zz)
        for i in range(n):
            for j in range(s):
                acc = 0.0
                for r in range(n):
                    acc += P[k + 1, i, r] * AB[k, r, j]
                PAB[i, j] = acc
        for i in range(s):
            for j in range(i + 1):
                acc = H[k, i, j]
                for r in range(n):
                    acc += AB[k, r, i] * PAB[r, j]
                Q[i, j] = acc
                Q[j, i] = acc
            Q[i, i] += D[k, i] + (mu if k > 0 or i >= n else 0.0)
        # Cholesky of Q_uu
        for i in range(m):
            for j in range(i + 1):
                acc = Q[n + i, n + j]
                for r in range(j):
                    acc -= L[k, i, r] * L[k, j, r]
                if i == j:
                    if not acc > 0.0:
                        return k + 1
                    L[k, i, i] = np.sqrt(acc)
                else:
                    L[k, i, j] = acc / L[k, j, j]
        # K = -Q_uu^{-1} Q_uz, column by column
        for col in range(n):
            for i in range(m):  # forward: L y = -Q_uz[:, col]
                acc = -Q[n + i, col]
                for r in range(i):
                    acc -= L[k, i, r] * K[k, r, col]
                K[k, i, col] = acc / L[k, i, i]
            for i in range(m - 1, -1, -1):  # backward: L' x = y
                acc = K[k, i, col]
                for r in range(i + 1, m):
                    acc -= L[k, r, i] * K[k, r, col]
                K[k, i, col] = acc / L[k, i, i]
        # P_k = Q_zz + Q_uz' K (symmetric)
        for i in range(n):
            for j in range(i + 1):
                acc = Q[i, j]
                for r in range(m):
                    acc += Q[n + r, i] * K[k, r, j]
                P[k, i, j] = acc
                P[k, j, i] = acc
    return 0


@njit(cache=True)
def _solve(factor, AB, G, c):
    """``(W (N+1, s), lam (N, n))``: the KKT solution for the gradient ``G`` and defects ``c``
    with the factorization ``factor`` (:func:`_factor`)."""
    P, L, K = factor
    N, n, s = AB.shape
    m = s - n
    p = np.zeros((N + 1, n))
    kff = np.zeros((N, m))
    p[N] = G[N, :n]
    v = np.empty(n)
    q = np.empty(s)
    for k in range(N - 1, -1, -1):
        for i in range(n):  # v = P_{k+1} c_k + p_{k+1}
            acc = p[k + 1, i]
            for r in range(n):
                acc += P[k + 1, i, r] * c[k, r]
            v[i] = acc
        for i in range(s):  # q = g_k + AB' v
            acc = G[k, i]
            for r in range(n):
                acc += AB[k, r, i] * v[r]
            q[i] = acc
        for i in range(m):  # k_ff = -Q_uu^{-1} q_u
            acc = -q[n + i]
            for r in range(i):
                acc -= L[k, i, r] * kff[k, r]
            kff[k, i] = acc / L[k, i, i]
        for i in range(m - 1, -1, -1):
            acc = kff[k, i]
            for r in range(i + 1, m):
                acc -= L[k, r, i] * kff[k, r]
            kff[k, i] = acc / L[k, i, i]
        for i in range(n):  # p_k = q_z + K' q_u
            acc = q[i]
            for r in range(m):
                acc += K[k, r, i] * q[n + r]
            p[k, i] = acc
    W = np.zeros((N + 1, s))
    lam = np.empty((N, n))
    for k in range(N):
        for i in range(m):
            acc = kff[k, i]
            for r in range(n):
                acc += K[k, i, r] * W[k, r]
            W[k, n + i] = acc
        for i in range(n):
            acc = c[k, i]
            for r in range(s):
                acc += AB[k, i, r] * W[k, r]
            W[k + 1, i] = acc
        for i in range(n):
            acc = p[k + 1, i]
            for r in range(n):
                acc += P[k + 1, i, r] * W[k + 1, r]
            lam[k, i] = acc
    return W, lam
