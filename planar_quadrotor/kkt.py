"""The Newton step of a multiple-shooting optimal control problem: one structured KKT solve.

Unknowns, in stage blocks (``n`` states, ``m`` controls, ``N`` steps, ``s = n + m``)::

    W (N+1, s):  W[k] = [dz_k; du_k] for k < N,   W[N] = [dz_N; 0]      (the last controls: padding)

QP (the SQP subproblem; ``H`` is the Hessian of the Lagrangian)::

    minimize    sum_k 1/2 W[k]' H_k W[k] + G[k]' W[k]
    subject to  A_k dz_k + B_k du_k - dz_{k+1} + c_k = 0,    dz_0 = 0.

The Hessian is block diagonal in this order (the cost is a sum over stages and
the defect ``F(z_k, u_k) - z_{k+1}`` is nonlinear in ``(z_k, u_k)`` only), so
the KKT system ``[[H, C'], [C, 0]] [w; lam] = [-g; -c]`` ordered stage by stage
is banded (block tridiagonal).  Bounds on the unknowns (the interior point of
:mod:`sqp`) enter as a diagonal ``D (N+1, s)`` added to ``H``, the
regularization ``delta`` as ``delta I``: neither changes the structure.  Every
array of this module is in stage blocks: ``H (N+1, s, s)`` (the last block's
``dz`` part is the terminal Hessian, its control rows and columns are ignored),
``AB (N, n, s) = [A_k, B_k]`` (the ``-I`` of ``dz_{k+1}`` is implicit),
``G, D, W (N+1, s)`` (the last row's control part is padding, zero in ``W``),
``c, lam (N, n)``.

The system is factorized exactly, without regularizing the constraints, by
its block elimination from the last stage back, the Riccati recursion::

    P_N = H_N,    for k = N-1 .. 0:
        Q_zz = H_zz + A'P A,   Q_uz = H_uz + B'P A,   Q_uu = H_uu + B'P B   (P = P_{k+1})
        Q_uu = L L'  (Cholesky),   K_k = -Q_uu^{-1} Q_uz,   P_k = Q_zz + Q_uz' K_k,

and solved for any right-hand side by one backward and one forward vector
pass (``du_k = K_k dz_k + k_k``; the defects' multipliers are the cost-to-go
gradients ``lam_k = P_{k+1} dz_{k+1} + p_{k+1}``).  This is the recursion of
:func:`lqr.finite_horizon_lqr` (the readable NumPy version, tested against
this one) in the Newton step's convention (``1/2 w'H w + g'w``: ``H`` and
``g`` are the true second and first derivatives).  Every ``Q_uu`` is
positive definite exactly when ``H`` is positive definite on the null space
of ``C`` (with ``dz_0 = 0``), so the factorization also tests the curvature
and names the stage where it fails.  A curvature that grows without limit (a
state that the dynamics pin to its bound: no interior) would make ``A'P A``
lose the neighbouring curvature to rounding; :mod:`sqp` relaxes state bounds
by 1e-8 as IPOPT does, which keeps it finite.

The kernels are compiled with Numba: loops over ``N`` stages of products of
``n x n`` and ``n x m`` blocks, which NumPy could only run as batched products
inside a Python loop over the stages.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from . import compilation

__all__ = ["factor_into", "QUADROTOR", "QUADROTOR_KERNELS", "quadrotor_factor_into", "quadrotor_solve_into",
           "riccati_factor", "riccati_solve", "RiccatiKKT", "solve_into", "warm_up"]

#: The sizes ``(n, m)`` that have kernels of their own (:func:`quadrotor_factor_into`,
#: :func:`quadrotor_solve_into`): the planar quadrotor's 6 states and 2 controls.
QUADROTOR = (6, 2)


class RiccatiKKT:
    """The KKT system above for a fixed ``(N, n, m)``, factorized by the Riccati recursion.

    ``set_problem`` stores the blocks, ``factorize`` factorizes them (with a
    regularization), ``step`` solves for any gradient and defects with that
    factorization, as often as needed.  The solve is direct and exact up to
    rounding.
    """

    def __init__(self, N, n, m):
        self._kernels = _kernels_for(n, m)
        _warm_up(self._kernels, n, m)
        self.N, self.n, self.m = N, n, m
        self.stride = n + m
        self.shape = (N + 1, self.stride)  #: the stage layout of ``G``, ``D`` and ``W``
        self._factorized = False  # the stored problem's factors are in _factor
        self._D = np.zeros(self.shape)
        self._factor = (np.zeros((N + 1, n, n)), np.zeros((N, m, m)), np.zeros((N, m, n)))  # P, L, K
        s = self.stride  # the kernels' scratch, kept (each fully written before it is read)
        self._factor_scratch = (np.empty((n, s)), np.empty((s, s)))  # PAB, Q
        self._solve_scratch = (np.empty((N + 1, n)), np.empty((N, m)), np.empty(n), np.empty(s))  # p, kff, v, q

    def transposed_product(self, AB, lam):
        """``C'lam (N+1, s)`` for the linearized dynamics ``AB (N, n, s)`` and multipliers
        ``lam (N, n)`` of the defects (zero in the padding)."""
        out = np.zeros(self.shape)
        _add_transposed_product(out.reshape(-1), np.ascontiguousarray(AB, dtype=float),
                                np.ascontiguousarray(lam, dtype=float))
        return out

    # -- the step --
    def set_problem(self, H, AB, D=None):
        """Store the symmetric Hessian blocks ``H (N+1, s, s)``, the linearized dynamics
        ``AB (N, n, s)`` and an optional diagonal ``D (N+1, s)`` added to the Hessian (the bounds'
        curvature; its ``dz_0`` part and the padding are ignored).  ``H`` and ``AB`` are kept by
        reference (no copy per Newton step): change them only for the next problem."""
        H = np.ascontiguousarray(H, dtype=float)
        AB = np.ascontiguousarray(AB, dtype=float)
        if H.shape != (self.N + 1, self.stride, self.stride) or AB.shape != (self.N, self.n, self.stride):
            raise ValueError(f"H must be {(self.N + 1, self.stride, self.stride)} and AB "
                             f"{(self.N, self.n, self.stride)}, got {H.shape} and {AB.shape}")
        if D is None:
            self._D[:] = 0.0
        else:
            D = np.asarray(D, dtype=float)
            if D.shape != self.shape:
                raise ValueError(f"D must be {self.shape}, got {D.shape}")
            self._D[:] = D
            self._D[0, : self.n] = 0.0  # dz_0 is fixed
            self._D[self.N, self.n:] = 0.0  # padding
        self._H, self._AB, self._factorized = H, AB, False

    def factorize(self, regularization=0.0):
        """The Riccati recursion with ``H + D + delta I`` (``delta`` = ``regularization``).

        Raises
        ------
        numpy.linalg.LinAlgError
            ``H + D + delta I`` is not positive definite on the null space of ``C``.
        """
        self._factorized = False
        factor, _ = self._kernels
        failed = factor(self._H, self._AB, self._D, float(regularization), *self._factor, *self._factor_scratch)
        if failed:
            raise np.linalg.LinAlgError(f"the reduced Hessian is not positive definite (stage {failed - 1})")
        self._factorized = True

    def step(self, G, c):
        """Newton step ``W (N+1, s)`` (``dz_0 = 0``, zero padding) and multipliers ``lam (N, n)``
        of the stored, factorized problem for the gradient ``G (N+1, s)`` and the defects ``c (N, n)``."""
        if not self._factorized:
            raise RuntimeError("step() needs a successful factorize() of the stored problem")
        G = np.ascontiguousarray(G, dtype=float)
        if G.shape != self.shape:
            raise ValueError(f"G must be {self.shape}, got {G.shape}")
        W, lam = np.empty(self.shape), np.empty((self.N, self.n))
        _, solve = self._kernels
        solve(*self._factor, self._AB, G, np.ascontiguousarray(c, dtype=float), *self._solve_scratch, W, lam)
        return W, lam

    def solve(self, H, AB, G, c, regularization=0.0, D=None):
        """:meth:`set_problem`, :meth:`factorize` and :meth:`step` in one call."""
        self.set_problem(H, AB, D)
        self.factorize(regularization)
        return self.step(G, c)


_WARM = []  # the kernel pairs that have run in this process


def warm_up(n=QUADROTOR[0], m=QUADROTOR[1]):
    """Load the Riccati kernels for ``n`` states and ``m`` controls from Numba's cache, or compile them (once after
    an install, said): what the first :class:`RiccatiKKT` of those sizes does first."""
    _warm_up(_kernels_for(n, m), n, m)


def _kernels_for(n, m):
    return QUADROTOR_KERNELS if (n, m) == QUADROTOR else (factor_into, solve_into)


def _warm_up(kernels, n, m):
    """Run the ``kernels`` (a factorization and its solve) once on a one-step problem of ``n`` states and
    ``m`` controls (compiling them, said, on a cold cache), so that the first solve does not pay for it
    unannounced."""
    if kernels in _WARM:
        return
    _WARM.append(kernels)
    with compilation.first_compilation("the Riccati kernels", kernels):
        s = n + m
        RiccatiKKT(1, n, m).solve(np.tile(np.eye(s), (2, 1, 1)), np.ones((1, n, s)), np.zeros((2, s)), np.zeros((1, n)))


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
def factor_into(H, AB, D, mu, P, L, K, PAB, Q):
    """The cost-to-go Hessians ``P (N+1, n, n)``, Cholesky factors ``L (N, m, m)`` of ``Q_uu``
    and gains ``K (N, m, n)`` of the KKT system with ``H + D + mu I``, written in place, with the
    scratch ``PAB (n, s)`` and ``Q (s, s)``; returns 1 + the first stage whose ``Q_uu`` is not
    positive definite, 0 on success.  Stage arrays: ``H (N+1, s, s)``, ``D (N+1, s)`` with
    ``s = n + m`` (stage N's control part is padding), ``AB (N, n, s)``."""
    return riccati_factor(H, AB, D, mu, P, L, K, PAB, Q, AB.shape[1], AB.shape[2] - AB.shape[1])


@njit(cache=True)
def quadrotor_factor_into(H, AB, D, mu, P, L, K, PAB, Q):
    """:func:`factor_into` compiled for 6 states and 2 controls (:data:`QUADROTOR`, the planar
    quadrotor's), its small loops unrolled: about half the time of the general one, the same numbers.
    For arrays of those sizes only (:class:`RiccatiKKT` and :mod:`realtime`'s window step see to it)."""
    return riccati_factor(H, AB, D, mu, P, L, K, PAB, Q, 6, 2)


@njit(inline="always")
def riccati_factor(H, AB, D, mu, P, L, K, PAB, Q, n, m):
    """:func:`factor_into` for ``n`` states and ``m`` controls, inlined into its caller: a caller whose
    sizes are constants (:func:`quadrotor_factor_into`) gets this recursion compiled for them."""
    N, s = AB.shape[0], n + m
    L[:] = 0.0
    for i in range(n):
        for j in range(n):
            P[N, i, j] = H[N, i, j]
        P[N, i, i] += D[N, i] + mu
    for k in range(N - 1, -1, -1):
        # P AB, then Q = H + D + mu I + AB' P AB (only the blocks needed: uu, uz, zz); each sum in
        # the order of its index r, the loops over r outside so that the rows vectorize
        Pn, ABk, Hk = P[k + 1], AB[k], H[k]
        PAB[:] = 0.0
        for r in range(n):
            for j in range(s):
                b = ABk[r, j]
                if b != 0.0:  # the dynamics are sparse: skip the products with zero
                    for i in range(n):
                        PAB[i, j] += Pn[i, r] * b
        for i in range(s):
            for j in range(s):
                Q[i, j] = Hk[i, j]
        for r in range(n):
            for i in range(s):
                a = ABk[r, i]
                if a != 0.0:
                    for j in range(s):
                        Q[i, j] += a * PAB[r, j]
        for i in range(s):
            for j in range(i):
                Q[j, i] = Q[i, j]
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
        Pk, Kk = P[k], K[k]
        for i in range(n):
            for j in range(n):
                Pk[i, j] = Q[i, j]
            for r in range(m):
                a = Q[n + r, i]
                for j in range(n):
                    Pk[i, j] += a * Kk[r, j]
            for j in range(i):
                Pk[j, i] = Pk[i, j]
    return 0


@njit(cache=True)
def solve_into(P, L, K, AB, G, c, p, kff, v, q, W, lam):
    """The KKT solution ``W (N+1, s)``, ``lam (N, n)`` (written in place) for the gradient ``G`` and
    defects ``c`` with the factorization ``P``, ``L``, ``K`` (:func:`factor_into`), with the scratch
    ``p (N+1, n)``, ``kff (N, m)``, ``v (n,)``, ``q (s,)`` (no allocation)."""
    riccati_solve(P, L, K, AB, G, c, p, kff, v, q, W, lam, AB.shape[1], AB.shape[2] - AB.shape[1])


@njit(cache=True)
def quadrotor_solve_into(P, L, K, AB, G, c, p, kff, v, q, W, lam):
    """:func:`solve_into` compiled for 6 states and 2 controls (as :func:`quadrotor_factor_into`)."""
    riccati_solve(P, L, K, AB, G, c, p, kff, v, q, W, lam, 6, 2)


#: The factorization and solve for the quadrotor's sizes (what :class:`RiccatiKKT` uses for them).
QUADROTOR_KERNELS = (quadrotor_factor_into, quadrotor_solve_into)


@njit(inline="always")
def riccati_solve(P, L, K, AB, G, c, p, kff, v, q, W, lam, n, m):
    """:func:`solve_into` for ``n`` states and ``m`` controls, inlined into its caller (as
    :func:`riccati_factor`; :func:`quadrotor_solve_into`)."""
    N, s = AB.shape[0], n + m
    # element by element, not by slices: a slice assignment costs Numba seconds of compilation
    for i in range(n):
        W[0, i] = 0.0  # dz_0 = 0
        p[N, i] = G[N, i]
    for i in range(n, s):
        W[N, i] = 0.0  # padding
    for k in range(N - 1, -1, -1):
        for i in range(n):  # v = P_{k+1} c_k + p_{k+1}
            acc = p[k + 1, i]
            for r in range(n):
                acc += P[k + 1, i, r] * c[k, r]
            v[i] = acc
        for i in range(s):  # q = g_k + AB' v (each sum in the order of r; zeros of AB skipped)
            q[i] = G[k, i]
        for r in range(n):
            for i in range(s):
                b = AB[k, r, i]
                if b != 0.0:
                    q[i] += b * v[r]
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
    for k in range(N):
        for i in range(m):
            acc = kff[k, i]
            for r in range(n):
                acc += K[k, i, r] * W[k, r]
            W[k, n + i] = acc
        for i in range(n):
            acc = c[k, i]
            for r in range(s):
                b = AB[k, i, r]
                if b != 0.0:
                    acc += b * W[k, r]
            W[k + 1, i] = acc
        for i in range(n):
            acc = p[k + 1, i]
            for r in range(n):
                acc += P[k + 1, i, r] * W[k + 1, r]
            lam[k, i] = acc
