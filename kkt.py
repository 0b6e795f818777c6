"""The Newton step of a multiple-shooting optimal control problem: one structured KKT solve.

Unknowns, stacked stage by stage (``n`` states, ``m`` controls, ``N`` steps)::

    w = [dz_0, du_0, dz_1, du_1, ..., du_{N-1}, dz_N]       (size n + N (n + m))

QP (the SQP subproblem; ``H`` is the Hessian of the Lagrangian)::

    minimize    sum_n 1/2 [dz_n; du_n]' H_n [dz_n; du_n] + 1/2 dz_N'H_N dz_N + g'w
    subject to  A_n dz_n + B_n du_n - dz_{n+1} + c_n = 0,    dz_0 = 0.

The Hessian is block diagonal in this order (the cost is a sum over stages and
the defect ``F(z_n, u_n) - z_{n+1}`` is nonlinear in ``(z_n, u_n)`` only).
Written ``min 1/2 w'H w + g'w s.t. C w + c = 0``, the KKT system
``[[H, C'], [C, 0]] [w; lam] = [-g; -c]`` ordered stage by stage is banded.
Bounds on the unknowns (the interior point of :mod:`sqp`) enter as a diagonal
``D`` added to ``H``, the regularization ``delta`` as ``delta I``: neither
changes the structure.  Two factorizations of this band, one class each, with
the same methods:

:class:`RiccatiKKT`, exact: the block elimination from the last stage back,
which is the Riccati recursion::

    P_N = H_N,    for n = N-1 .. 0:
        Q_zz = H_zz + A'P A,   Q_uz = H_uz + B'P A,   Q_uu = H_uu + B'P B   (P = P_{n+1})
        Q_uu = L L'  (Cholesky),   K_n = -Q_uu^{-1} Q_uz,   P_n = Q_zz + Q_uz' K_n,

solved for any right-hand side by one backward and one forward vector pass
(``du_n = K_n dz_n + k_n``; the defects' multipliers are the cost-to-go
gradients ``lam_n = P_{n+1} dz_{n+1} + p_{n+1}``).  Every ``Q_uu`` is positive
definite exactly when ``H`` is positive definite on the null space of ``C``
(with ``dz_0 = 0``), so the factorization also tests the curvature.

:class:`BandedKKT`, for bounds on states: the regularized system
``[[H, C'], [C, -eps I]]`` eliminates ``lam = (C w + c) / eps`` and leaves
``M w = -g - C'c / eps`` with ``M = H + C'C / eps``, banded (each defect
couples ``2n + m`` consecutive unknowns) and positive definite exactly when
``H`` is positive definite on the null space of ``C`` (for small ``eps``),
factorized by a banded Cholesky factorization from the first stage on;
iterative refinement on the exact KKT system removes most of the ``O(eps)``
error.  Why two: an active state bound puts a curvature of 1e12 to 1e20 on one
state (the ground at ``y_n``).  The backward recursion carries it into
``A'P A`` as a stiff rank-one term in ``(y, vy)`` beside a curvature of 0.2 in
``vy``, which rounding then loses (measured on the flip with the ground: steps
wrong by 100 %, 72 iterations to a worse point instead of 32); the forward
elimination pivots on the pinned state itself and keeps it.  A control bound
only enters ``Q_uu``, which the recursion inverts directly: without state
bounds the Riccati factorization is exact and the faster one (it reads half
the memory, measured 15-30 % less time a solve on the spec problems).

The kernels are compiled with Numba: loops over ``N`` stages of products of
blocks of at most ``2n + m`` entries (a row of ``[A_n, B_n]`` has a few
nonzeros), which NumPy could only run as batched dense products, gathers and
a Python loop over the stages.
"""
from __future__ import annotations

import numpy as np
from numba import njit


class _StagedKKT:
    """What both factorizations share: the sizes, the stage layout of the global vector, the
    checks of the stored problem."""

    def __init__(self, N, n, m, refinements):
        self.N, self.n, self.m = N, n, m
        self.refinements = refinements
        self.stride = n + m
        self.width = 2 * n + m
        self.size = n + N * self.stride
        self._mu = None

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
        _add_dynamics_transposed_product(out, np.ascontiguousarray(AB, dtype=float),
                                         np.ascontiguousarray(lam, dtype=float))
        return out

    def _checked(self, H, AB, diagonal):
        H = np.ascontiguousarray(H, dtype=float)
        AB = np.ascontiguousarray(AB, dtype=float)
        if H.shape != (self.N + 1, self.stride, self.stride) or AB.shape != (self.N, self.n, self.stride):
            raise ValueError(f"H must be {(self.N + 1, self.stride, self.stride)} and AB "
                             f"{(self.N, self.n, self.stride)}, got {H.shape} and {AB.shape}")
        D = np.zeros(self.size) if diagonal is None else np.ascontiguousarray(diagonal, dtype=float)
        if D.shape != (self.size,):
            raise ValueError(f"diagonal must be ({self.size},), got {D.shape}")
        self._mu = None
        return H, AB, D

    def _ready(self, refinements):
        if self._mu is None:
            raise RuntimeError("step() needs a successful factorize() of the stored problem")
        return self.refinements if refinements is None else refinements

    def solve(self, H, AB, g, c, regularization=0.0, diagonal=None):
        """:meth:`set_problem`, :meth:`factorize` and :meth:`step` in one call."""
        self.set_problem(H, AB, diagonal)
        self.factorize(regularization)
        return self.step(g, c)


class RiccatiKKT(_StagedKKT):
    """The exact KKT solve by the Riccati recursion (module docstring) for a fixed ``(N, n, m)``.

    Methods: :meth:`set_problem` (Hessian blocks ``H (N+1, n+m, n+m)`` of
    ``[dz_n, du_n]``, the last block's ``dz`` part the terminal Hessian and its
    control part ignored; ``AB (N, n, n+m)`` = ``[A_n, B_n]``; an optional
    diagonal ``D (n + N (n+m),)`` added to ``H``), :meth:`factorize`
    (``regularization`` ``delta``), :meth:`step` (gradient ``g``, defects
    ``c (N, n)``: the step ``w`` and the multipliers ``lam (N, n)``), as for
    :class:`BandedKKT`.  ``refinements``: iterative refinement sweeps on the exact
    KKT system, none by default (the solve has no regularization error; measured
    on the spec problems, a sweep changes the step by less than 1e-12).
    """

    def __init__(self, N, n, m, refinements=0):
        super().__init__(N, n, m, refinements)
        s = self.stride
        self._D = np.zeros((N + 1, s))
        self._factor = (np.zeros((N + 1, n, n)), np.zeros((N, m, m)), np.zeros((N, m, n)))

    def set_problem(self, H, AB, diagonal=None):
        """Store the problem (class docstring)."""
        self._H, self._AB, D = self._checked(H, AB, diagonal)
        self._D.reshape(-1)[: self.size] = D
        self._D[0, : self.n] = 0.0  # dz_0 is fixed

    def factorize(self, regularization=0.0):
        """The Riccati recursion with ``H + D + delta I``.

        Raises
        ------
        numpy.linalg.LinAlgError
            ``H + D + delta I`` is not positive definite on the null space of ``C``.
        """
        self._mu = None
        failed = _riccati_factor(self._H, self._AB, self._D, float(regularization), *self._factor)
        if failed:
            raise np.linalg.LinAlgError(f"the reduced Hessian is not positive definite (stage {failed - 1})")
        self._mu = float(regularization)

    def step(self, g, c, refinements=None):
        """Newton step ``w`` (global, ``dz_0 = 0``) and multipliers ``lam (N, n)`` for the stored,
        factorized problem, the global cost gradient ``g (n + N (n+m),)`` and the defects
        ``c (N, n)``."""
        sweeps = self._ready(refinements)
        G = np.zeros((self.N + 1, self.stride))
        G.reshape(-1)[: self.size] = g
        W, lam = _riccati_refined_step(self._factor, self._H, self._AB, self._D, self._mu, G,
                                       np.ascontiguousarray(c, dtype=float), sweeps)
        return W.reshape(-1)[: self.size].copy(), lam


class BandedKKT(_StagedKKT):
    """The regularized KKT solve by a banded Cholesky factorization (module docstring) for a
    fixed ``(N, n, m)``; the same methods as :class:`RiccatiKKT`.

    Parameters
    ----------
    N, n, m : horizon, states, controls.
    eps : constraint regularization relative to the largest Hessian entry.
    refinements : at most this many iterative refinement sweeps on the exact KKT
        system (fewer once the residual is at rounding level, 1e-15 of the right-hand side).
    """

    def __init__(self, N, n, m, eps=1e-7, refinements=2):
        super().__init__(N, n, m, refinements)
        self.eps = eps
        # workspaces, reused by every call (fresh arrays of this size cost page faults each time)
        self._band = np.zeros((self.size, self.width))
        self._factor = (np.zeros((self.size, self.width)), np.zeros(self.size))
        h_max, j_max = (N + 1) * self.stride**2, N * n * (self.stride + 1)
        self._h_buffer = (np.empty(h_max, np.int64), np.empty(h_max, np.int64), np.empty(h_max))
        self._j_buffer = (np.empty(j_max, np.int64), np.empty(j_max, np.int64), np.empty(j_max))

    def set_problem(self, H, AB, diagonal=None):
        """Store the problem (:class:`RiccatiKKT`) and assemble the band of ``M = H + D + C'C / eps``."""
        H, AB, self._D = self._checked(H, AB, diagonal)
        count = _hessian_nonzeros(H, self.size, *self._h_buffer)
        self._h = tuple(b[:count] for b in self._h_buffer)
        count = _constraint_nonzeros(AB, self.n, *self._j_buffer)
        self._j = tuple(b[:count] for b in self._j_buffer)
        # the scale of H from its diagonal (the largest entry of a positive semidefinite matrix)
        scale = max(1.0, float(np.abs(np.einsum("nii->ni", H)).max()))
        self._inv_eps = scale / self.eps
        _assemble_band(self._h, self._j, self._D, self._inv_eps, self.n, self._band)

    def factorize(self, regularization=0.0):
        """Cholesky factorization of ``M + delta I``.

        Raises
        ------
        numpy.linalg.LinAlgError
            ``H + D + delta I`` is not positive definite on the null space of ``C``.
        """
        self._mu = None
        failed = _cholesky(self._band, float(regularization), self.n, self.stride, *self._factor)
        if failed:
            raise np.linalg.LinAlgError(f"{failed}-th leading minor not positive definite")
        self._mu = float(regularization)

    def step(self, g, c, refinements=None):
        """Newton step ``w`` (global, ``dz_0 = 0``) and multipliers ``lam (N, n)`` for the stored,
        factorized problem, the global cost gradient ``g (n + N (n+m),)`` and the defects
        ``c (N, n)``; refined on the exact KKT system (at most ``refinements`` sweeps, default
        the constructor's)."""
        sweeps = self._ready(refinements)
        w, lam = _refined_step(self._factor, self._h, self._j, self._D, self._mu, self._inv_eps,
                               np.ascontiguousarray(g, dtype=float),
                               np.ascontiguousarray(c, dtype=float).reshape(-1), self.n, self.stride, sweeps)
        return w, lam.reshape(self.N, self.n)


# ---------------------------------------------------------------------------
# compiled kernels
# ---------------------------------------------------------------------------
@njit(cache=True)
def _add_dynamics_transposed_product(out, AB, lam):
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


# -- RiccatiKKT --
@njit(cache=True)
def _riccati_factor(H, AB, D, mu, P, L, K):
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
def _riccati_solve(factor, AB, G, c):
    """``(W (N+1, s), lam (N, n))``: the KKT solution for the gradient ``G`` and defects ``c``
    with the factorization ``factor`` (:func:`_riccati_factor`)."""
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


@njit(cache=True)
def _riccati_refined_step(factor, H, AB, D, mu, G, c, sweeps):
    """:func:`_riccati_solve`, then iterative refinement ``x <- x + K^{-1} (b - K x)`` on the
    KKT system ``K = [[H + D + mu I, C'], [C, 0]]``, ``b = (-g, -c)`` (dz_0 = 0 fixed)."""
    N, n, s = AB.shape
    W, lam = _riccati_solve(factor, AB, G, c)
    size1 = np.abs(G).max() + 1e-300
    size2 = np.abs(c).max() + 1e-300
    r1 = np.empty((N + 1, s))
    r2 = np.empty((N, n))
    for _ in range(sweeps):
        # r1 = -g - (H + D + mu I) w - C'lam,  r2 = -c - C w  (stage by stage)
        for k in range(N + 1):
            width = s if k < N else n
            for i in range(width):
                acc = -G[k, i] - (D[k, i] + mu) * W[k, i]
                for j in range(width):
                    acc -= H[k, i, j] * W[k, j]
                if k < N:
                    for r in range(n):
                        acc -= AB[k, r, i] * lam[k, r]
                if k > 0 and i < n:
                    acc += lam[k - 1, i]
                r1[k, i] = acc
            for i in range(width, s):
                r1[k, i] = 0.0
        for i in range(n):
            r1[0, i] = 0.0  # dz_0 is fixed: no equation
        for k in range(N):
            for i in range(n):
                acc = -c[k, i] + W[k + 1, i]
                for r in range(s):
                    acc -= AB[k, i, r] * W[k, r]
                r2[k, i] = acc
        worst1, worst2 = np.abs(r1).max(), np.abs(r2).max()
        if worst1 <= 1e-15 * size1 and worst2 <= 1e-15 * size2:
            break
        dW, dlam = _riccati_solve(factor, AB, -r1, -r2)
        W += dW
        lam += dlam
    return W, lam


# -- BandedKKT: sparse matrices are triples (rows, cols, values) in global coordinates;
# unknowns 0..n-1 are dz_0, fixed at 0 and decoupled as identity rows --
@njit(cache=True)
def _hessian_nonzeros(H, size, rows, cols, values):
    """The nonzeros of the block-diagonal Hessian with blocks ``H (N+1, s, s)``, inside ``size``,
    written to ``rows, cols, values``; returns their count."""
    blocks, s = H.shape[0], H.shape[1]
    e = 0
    for k in range(blocks):
        for i in range(s):
            for j in range(s):
                v = H[k, i, j]
                if v != 0.0 and k * s + i < size and k * s + j < size:
                    rows[e], cols[e], values[e] = k * s + i, k * s + j, v
                    e += 1
    return e


@njit(cache=True)
def _constraint_nonzeros(AB, n, rows, cols, values):
    """The nonzeros of ``C``, row by row with increasing columns: defect row ``k n + r`` holds
    row ``r`` of ``[A_k, B_k]`` at columns ``k s ..`` and ``-1`` at column ``(k+1) s + r``;
    written to ``rows, cols, values``, returns their count."""
    N, _, s = AB.shape
    e = 0
    for k in range(N):
        for r in range(n):
            for i in range(s):
                v = AB[k, r, i]
                if v != 0.0:
                    rows[e], cols[e], values[e] = k * n + r, k * s + i, v
                    e += 1
            rows[e], cols[e], values[e] = k * n + r, (k + 1) * s + r, -1.0
            e += 1
    return e


@njit(cache=True)
def _reach(j, size, n, stride):
    """The last row of column ``j`` of ``M`` (and of its Cholesky factor, which keeps the envelope
    since the reach grows with ``j``): the end of the last defect window that holds column ``j``."""
    return min(size - 1, (j // stride + 1) * stride + n - 1)


@njit(cache=True)
def _assemble_band(h, j, D, inv_eps, n, band):
    """The lower band of ``M = H + D + inv_eps C'C`` by columns into ``band``, from the nonzeros
    ``h`` of ``H`` and ``j`` of ``C``; ``C'C`` summed defect row by defect row."""
    h_rows, h_cols, h_vals = h
    j_rows, j_cols, j_vals = j
    size, width = band.shape
    band[:] = 0.0
    for e in range(h_vals.shape[0]):
        row, col = h_rows[e], h_cols[e]
        if row >= col:
            band[col, row - col] += h_vals[e]
    start, count = 0, j_vals.shape[0]
    while start < count:  # one defect row: entries start..stop-1, columns increasing
        stop = start + 1
        while stop < count and j_rows[stop] == j_rows[start]:
            stop += 1
        for a in range(start, stop):
            va = inv_eps * j_vals[a]
            for b in range(a, stop):
                band[j_cols[a], j_cols[b] - j_cols[a]] += va * j_vals[b]
        start = stop
    for i in range(size):
        band[i, 0] += D[i]
    for i in range(n):
        for r in range(width):
            band[i, r] = 0.0
        band[i, 0] = 1.0


@njit(cache=True)
def _cholesky(band, shift, n, stride, L, inverse):
    """The banded Cholesky factor ``L`` of ``M + shift I`` (the shift on unknowns ``n..``; the
    fixed ``dz_0`` keeps its identity rows) in the same storage, inside the envelope of
    :func:`_reach`, and its reciprocal pivots ``inverse`` (a solve multiplies by them: a
    division's latency would dominate its short loops), both written in place; returns
    the 1-based index of the first non-positive pivot, 0 on success."""
    size = band.shape[0]
    L[:] = band
    for j in range(n, size):
        L[j, 0] += shift
    for j in range(size):
        d = L[j, 0]
        if not d > 0.0:
            return j + 1
        d = np.sqrt(d)
        L[j, 0] = d
        inverse[j] = 1.0 / d
        last = _reach(j, size, n, stride) - j if j >= n else 0
        for i in range(1, last + 1):
            L[j, i] *= inverse[j]
        for c in range(1, last + 1):
            lc = L[j, c]
            for r in range(c, last + 1):
                L[j + c, r - c] -= L[j, r] * lc
    return 0


@njit(cache=True)
def _cholesky_solve(factor, b, n, stride):
    """``x`` with ``L L' x = b`` for ``factor = (L, 1 / diag L)``, the fixed unknowns ``0..n-1``
    set to 0 (b is overwritten)."""
    L, inverse = factor
    size = L.shape[0]
    for j in range(n):
        b[j] = 0.0
    for j in range(n, size):
        xj = b[j] * inverse[j]
        b[j] = xj
        for i in range(1, _reach(j, size, n, stride) - j + 1):
            b[j + i] -= L[j, i] * xj
    for j in range(size - 1, n - 1, -1):
        s = b[j]
        for i in range(1, _reach(j, size, n, stride) - j + 1):
            s -= L[j, i] * b[j + i]
        b[j] = s * inverse[j]
    return b


@njit(cache=True)
def _add_product(out, a, x):
    """``out += A x`` for the sparse ``a``."""
    rows, cols, values = a
    for e in range(values.shape[0]):
        out[rows[e]] += values[e] * x[cols[e]]


@njit(cache=True)
def _add_transposed_product(out, a, y):
    """``out += A'y`` for the sparse ``a``."""
    rows, cols, values = a
    for e in range(values.shape[0]):
        out[cols[e]] += values[e] * y[rows[e]]


@njit(cache=True)
def _refined_step(factor, h, j, D, mu, inv_eps, g, c, n, stride, sweeps):
    """The step of :meth:`BandedKKT.step` from the factor (:func:`_cholesky`) and the nonzeros ``h`` of ``H``
    and ``j`` of ``C``: solve, then iterative refinement ``x <- x + K_eps^{-1} (b - K x)`` on the
    exact KKT system ``K = [[H + D + mu I, C'], [C, 0]]``, ``b = (-g, -c)``, with ``K_eps``
    applied as ``dw = M^{-1} (r1 + C'r2 / eps)``, ``dlam = (C dw - r2) / eps``, where
    ``r1 + C'r2 / eps = base - C'(lam - r2 / eps)``, ``base = -g - (H + D + mu I) w``."""
    size = g.shape[0]
    rhs = -g
    _add_transposed_product(rhs, j, -inv_eps * c)
    w = _cholesky_solve(factor, rhs, n, stride)
    Cw = np.zeros(c.shape[0])
    _add_product(Cw, j, w)
    lam = inv_eps * (Cw + c)
    size1 = np.abs(g).max() + 1e-300
    size2 = np.abs(c).max() + 1e-300
    for _ in range(sweeps):
        r2 = -c - Cw
        base = -g
        for i in range(n, size):
            base[i] -= (D[i] + mu) * w[i]
        _add_product(base, (h[0], h[1], -h[2]), w)
        r1 = base.copy()
        _add_transposed_product(r1, j, -lam)
        worst = 0.0
        for i in range(n, size):
            worst = max(worst, abs(r1[i]))
        if worst <= 1e-15 * size1 and np.abs(r2).max() <= 1e-15 * size2:
            break
        _add_transposed_product(base, j, inv_eps * r2 - lam)
        dw = _cholesky_solve(factor, base, n, stride)
        Cdw = np.zeros(c.shape[0])
        _add_product(Cdw, j, dw)
        w += dw
        Cw += Cdw
        lam += inv_eps * (Cdw - r2)
    return w, lam
