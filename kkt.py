"""The Newton step of a multiple-shooting optimal control problem as one banded solve.

Unknowns, stacked stage by stage (``n`` states, ``m`` controls, ``N`` steps)::

    w = [dz_0, du_0, dz_1, du_1, ..., du_{N-1}, dz_N]       (size n + N (n + m))

QP (the SQP subproblem; ``H`` is the Hessian of the Lagrangian)::

    minimize    sum_n 1/2 [dz_n; du_n]' H_n [dz_n; du_n] + g'w + 1/2 dz_N'H_N dz_N
    subject to  A_n dz_n + B_n du_n - dz_{n+1} + c_n = 0,    dz_0 = 0.

The Hessian is block diagonal in this order (the cost is a sum over stages and
the defect ``F(z_n, u_n) - z_{n+1}`` is nonlinear in ``(z_n, u_n)`` only).
Written ``min 1/2 w'H w + g'w s.t. C w + c = 0``, its KKT system
``[[H, C'], [C, 0]] [w; lam] = [-g; -c]`` is symmetric but indefinite.  The
regularized system ``[[H, C'], [C, -eps I]]`` eliminates ``lam = (C w + c) / eps``
and leaves ``M w = -g - C'c / eps`` with ``M = H + C'C / eps``: banded (each
defect couples ``dz_n, du_n, dz_{n+1}``, ``2n + m`` consecutive unknowns) and
positive definite exactly when ``H`` is positive definite on the null space
of ``C`` (for small ``eps``), so a banded Cholesky factorization both solves
the step and tests the curvature.  Iterative refinement on the exact KKT
system removes the ``O(eps)`` error.

Bounds on the unknowns (the interior point of :mod:`sqp`) enter as a
diagonal ``D`` added to ``H``, the regularization ``delta`` as ``delta I``:
both change only the diagonal of the band, never its width.

The kernels (band assembly, banded Cholesky factorization, refined solve)
are compiled with Numba: they are short loops over the nonzeros of each
stage (a row of ``[A_n, B_n]`` has a few), which NumPy could only express as
batched dense products and gathers (measured on the flip with limits and
ground: 4.2 ms a Newton step in NumPy, about 1.5 ms compiled).  The band is
stored by columns, ``band[j, i] = M[j + i, j]`` (LAPACK's lower band storage,
transposed so that a column is contiguous), and only the envelope of each
column (:func:`_reach`) is touched.
"""
from __future__ import annotations

import numpy as np
from numba import njit


class BandedKKT:
    """Assemble and solve the KKT system above for a fixed ``(N, n, m)``.

    Parameters
    ----------
    N, n, m : horizon, states, controls.
    eps : constraint regularization relative to the largest Hessian entry.
    refinements : at most this many iterative refinement sweeps on the exact KKT
        system (fewer once the residual is at rounding level, 1e-15 of the right-hand side).
    """

    def __init__(self, N, n, m, eps=1e-7, refinements=2):
        self.N, self.n, self.m = N, n, m
        self.eps, self.refinements = eps, refinements
        self.stride = n + m
        self.width = 2 * n + m
        self.size = n + N * self.stride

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
        _add_transposed_product(out, _constraint_nonzeros(np.ascontiguousarray(AB, dtype=float), self.n),
                                np.ascontiguousarray(lam, dtype=float).reshape(-1))
        return out

    # -- the step --
    def set_problem(self, H, AB, diagonal=None):
        """Store the Hessian blocks ``H (N+1, n+m, n+m)`` of ``[dz_n, du_n]`` (the last block's
        ``dz`` part is the terminal Hessian, its control rows and columns are ignored), the
        linearized dynamics ``AB (N, n, n+m)`` = ``[A_n, B_n]`` and an optional global diagonal
        ``D (n + N (n+m),)`` added to the Hessian, and assemble the banded matrix
        ``M = H + D + C'C / eps``."""
        H = np.ascontiguousarray(H, dtype=float)
        AB = np.ascontiguousarray(AB, dtype=float)
        if H.shape != (self.N + 1, self.stride, self.stride) or AB.shape != (self.N, self.n, self.stride):
            raise ValueError(f"H must be {(self.N + 1, self.stride, self.stride)} and AB "
                             f"{(self.N, self.n, self.stride)}, got {H.shape} and {AB.shape}")
        self._D = np.zeros(self.size) if diagonal is None else np.ascontiguousarray(diagonal, dtype=float)
        self._h = _hessian_nonzeros(H, self.size)
        self._j = _constraint_nonzeros(AB, self.n)
        # the scale of H from its diagonal (the largest entry of a positive semidefinite matrix)
        scale = max(1.0, float(np.abs(np.einsum("nii->ni", H)).max()))
        self._band, self._inv_eps = _assemble_band(self._h, self._j, self._D, scale / self.eps, self.n,
                                                   self.width)

    def factorize(self, regularization=0.0):
        """Cholesky factorization of ``M + delta I``.

        Raises
        ------
        numpy.linalg.LinAlgError
            ``H + delta I`` is not positive definite on the null space of ``C``.
        """
        factor, failed = _cholesky(self._band, float(regularization), self.n, self.stride)
        if failed:
            raise np.linalg.LinAlgError(f"{failed}-th leading minor not positive definite")
        self._factor = factor
        self._mu = float(regularization)

    def step(self, g, c, refinements=None):
        """Newton step ``w`` (global, ``dz_0 = 0``) and multipliers ``lam (N, n)`` for the stored,
        factorized problem, the global cost gradient ``g (n + N (n+m),)`` and the defects
        ``c (N, n)``; refined on the exact KKT system (at most ``refinements`` sweeps, default
        the constructor's)."""
        sweeps = self.refinements if refinements is None else refinements
        w, lam = _refined_step(self._factor, self._h, self._j, self._D, self._mu, self._inv_eps,
                               np.ascontiguousarray(g, dtype=float),
                               np.ascontiguousarray(c, dtype=float).reshape(-1), self.n, self.stride, sweeps)
        return w, lam.reshape(self.N, self.n)

    def solve(self, H, AB, g, c, regularization=0.0, diagonal=None):
        """:meth:`set_problem`, :meth:`factorize` and :meth:`step` in one call."""
        self.set_problem(H, AB, diagonal)
        self.factorize(regularization)
        return self.step(g, c)


# ---------------------------------------------------------------------------
# compiled kernels.  Sparse matrices are triples (rows, cols, values) in global
# coordinates; unknowns 0..n-1 are dz_0, fixed at 0 and decoupled as identity rows.
# ---------------------------------------------------------------------------
@njit(cache=True)
def _hessian_nonzeros(H, size):
    """The nonzeros of the block-diagonal Hessian with blocks ``H (N+1, s, s)``, inside ``size``."""
    blocks, s = H.shape[0], H.shape[1]
    rows, cols, values = np.empty(H.size, np.int64), np.empty(H.size, np.int64), np.empty(H.size)
    e = 0
    for k in range(blocks):
        for i in range(s):
            for j in range(s):
                v = H[k, i, j]
                if v != 0.0 and k * s + i < size and k * s + j < size:
                    rows[e], cols[e], values[e] = k * s + i, k * s + j, v
                    e += 1
    return rows[:e], cols[:e], values[:e]


@njit(cache=True)
def _constraint_nonzeros(AB, n):
    """The nonzeros of ``C``, row by row with increasing columns: defect row ``k n + r`` holds
    row ``r`` of ``[A_k, B_k]`` at columns ``k s ..`` and ``-1`` at column ``(k+1) s + r``."""
    N, _, s = AB.shape
    count = AB.size + N * n
    rows, cols, values = np.empty(count, np.int64), np.empty(count, np.int64), np.empty(count)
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
    return rows[:e], cols[:e], values[:e]


@njit(cache=True)
def _reach(j, size, n, stride):
    """The last row of column ``j`` of ``M`` (and of its Cholesky factor, which keeps the envelope
    since the reach grows with ``j``): the end of the last defect window that holds column ``j``."""
    return min(size - 1, (j // stride + 1) * stride + n - 1)


@njit(cache=True)
def _assemble_band(h, j, D, inv_eps, n, width):
    """The lower band of ``M = H + D + inv_eps C'C`` by columns, from the nonzeros ``h`` of ``H``
    and ``j`` of ``C``; ``C'C`` summed defect row by defect row."""
    h_rows, h_cols, h_vals = h
    j_rows, j_cols, j_vals = j
    size = D.shape[0]
    band = np.zeros((size, width))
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
    return band, inv_eps


@njit(cache=True)
def _cholesky(band, shift, n, stride):
    """``((L, 1 / diag L), failed)``: the banded Cholesky factor of ``M + shift I`` (the shift on
    unknowns ``n..``; the fixed ``dz_0`` keeps its identity rows) in the same storage, inside
    the envelope of :func:`_reach`, and its reciprocal pivots (a solve multiplies by them: a
    division's latency would dominate its short loops); ``failed`` is the 1-based index of
    the first non-positive pivot, 0 on success."""
    size = band.shape[0]
    L = band.copy()
    inverse = np.empty(size)
    for j in range(n, size):
        L[j, 0] += shift
    for j in range(size):
        d = L[j, 0]
        if not d > 0.0:
            return (L, inverse), j + 1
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
    return (L, inverse), 0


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
