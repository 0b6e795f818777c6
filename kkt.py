"""The Newton step of a multiple-shooting optimal control problem as one banded solve.

Unknowns, stacked stage by stage (``n`` states, ``m`` controls, ``N`` steps)::

    w = [dz_0, du_0, dz_1, du_1, ..., du_{N-1}, dz_N]       (size n + N (n + m))

QP (the SQP subproblem; ``H`` is the Hessian of the Lagrangian)::

    minimize    sum_n 1/2 [dz_n; du_n]' H_n [dz_n; du_n] + g_n'[dz_n; du_n] + 1/2 dz_N'H_N dz_N + g_N'dz_N
    subject to  A_n dz_n + B_n du_n - dz_{n+1} + c_n = 0,    dz_0 = 0.

Written ``min 1/2 w'H w + g'w s.t. C w + c = 0``, its KKT system
``[[H, C'], [C, 0]] [w; lam] = [-g; -c]`` is symmetric but indefinite.  The
regularized system ``[[H, C'], [C, -eps I]]`` eliminates ``lam = (C w + c) / eps``
and leaves ``M w = -g - C'c / eps`` with ``M = H + C'C / eps``: banded (each
stage couples ``dz_n, du_n, dz_{n+1}``, ``2n + m`` consecutive unknowns) and
positive definite exactly when ``H`` is positive definite on the null space
of ``C`` (for small ``eps``), so a banded Cholesky factorization both solves
the step and tests the curvature.  Iterative refinement on the exact KKT
system removes the ``O(eps)`` error.

Bounds on the unknowns (the interior point of :mod:`sqp`) enter as a
diagonal ``D`` added to ``H``, the regularization ``delta`` as ``delta I``:
both change only the diagonal of the band, never its width.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dpbtrf, dpbtrs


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
        a, b = np.tril_indices(self.width)
        # Lower band storage ab[i - j, j] = M[i, j], filled by flat index.  Every lower
        # entry of stage n's local matrix goes in, except its (dz_{n+1}, dz_{n+1}) block,
        # which is first added to stage n+1's (dz, dz) block (the last stage keeps it).
        own = ~((a >= self.stride) & (b >= self.stride))
        local_flat = a * self.width + b
        cols = self.stride * np.arange(N)[:, None] + b
        band_flat = (a - b) * self.size + cols
        # flat indices into the whole (N, width, width) array: stages 0..N-2 keep their own entries
        self._gather_own = (self.width**2 * np.arange(N - 1)[:, None] + local_flat[own]).ravel()
        self._gather_last = self.width**2 * (N - 1) + local_flat
        self._scatter_own = band_flat[:-1, own].ravel()
        self._scatter_last = band_flat[-1]

    # -- gather / scatter between the global vector and the stage-local vectors --
    def local(self, x):
        """``(N, 2n + m)`` stage-local views ``[dz_n, du_n, dz_{n+1}]`` of a global vector."""
        X = np.zeros((self.N + 1, self.stride))
        X.ravel()[: self.size] = x
        return np.concatenate([X[:-1], X[1:, : self.n]], axis=1)

    def assemble(self, y_local):
        """Global vector from stage-local contributions ``(N, 2n + m)`` (overlaps summed)."""
        Y = np.zeros((self.N + 1, self.stride))
        Y[:-1] += y_local[:, : self.stride]
        Y[1:, : self.n] += y_local[:, self.stride:]
        return Y.ravel()[: self.size]

    def split(self, w):
        """``(dz (N+1, n), du (N, m))`` from a global vector."""
        W = np.zeros((self.N + 1, self.stride))
        W.ravel()[: self.size] = w
        return W[:, : self.n], W[:-1, self.n:]

    # -- the step --
    def set_problem(self, H, J, diagonal=None):
        """Store the stage-local Lagrangian Hessians ``H (N, 2n+m, 2n+m)`` (the terminal block in
        the last stage), constraint Jacobians ``J (N, n, 2n+m)`` = ``[A_n, B_n, -I]`` and an
        optional global diagonal ``D (n + N (n+m),)`` added to the Hessian, and assemble the
        banded matrix ``M = H + D + C'C / eps``."""
        n = self.n
        self._J, self._Jt = J, np.ascontiguousarray(np.swapaxes(J, 1, 2))
        self._H = H
        self._D = np.zeros(self.size) if diagonal is None else np.asarray(diagonal, dtype=float)
        # scale of the Hessian from its diagonal (the largest entry of a positive semidefinite matrix)
        self._inv_eps = max(1.0, np.abs(np.einsum("nii->ni", H)).max()) / self.eps
        Mloc = self._Jt @ J
        Mloc *= self._inv_eps
        Mloc += H
        Mloc[1:, :n, :n] += Mloc[:-1, self.stride:, self.stride:]
        flat = Mloc.reshape(-1)
        ab = np.zeros((self.width, self.size))
        band = ab.reshape(-1)
        band[self._scatter_own] = flat.take(self._gather_own)
        band[self._scatter_last] = flat.take(self._gather_last)
        if diagonal is not None:
            ab[0] += self._D
        ab[:, :n] = 0.0  # dz_0 = 0: decouple it
        ab[0, :n] = 1.0
        self._band = ab

    def factorize(self, regularization=0.0):
        """Cholesky factorization of ``M + delta I``.

        Raises
        ------
        numpy.linalg.LinAlgError
            ``H + delta I`` is not positive definite on the null space of ``C``.
        """
        ab = self._band
        if regularization:
            ab = ab.copy()
            ab[0, self.n:] += regularization
        factor, info = dpbtrf(ab, lower=1)
        if info > 0:
            raise np.linalg.LinAlgError(f"{info}-th leading minor not positive definite")
        if info < 0:
            raise ValueError(f"LAPACK dpbtrf: illegal argument {-info}")
        self._factor = factor
        self._mu = regularization

    def step(self, g, c, refinements=None):
        """Newton step ``w`` (global, ``dz_0 = 0``) and multipliers ``lam (N, n)`` for the stored,
        factorized problem, the global cost gradient ``g (n + N (n+m),)`` and the defects
        ``c (N, n)``; refined on the exact KKT system (at most ``refinements`` sweeps, default
        the constructor's)."""
        n, H, J, Jt, inv_eps = self.n, self._H, self._J, self._Jt, self._inv_eps
        diagonal = self._D + self._mu
        diagonal[:n] = 0.0
        factor = self._factor

        def matvec(M, x):
            return (M @ x[:, :, None])[:, :, 0]

        def solve(rhs):
            rhs[:n] = 0.0
            out, info = dpbtrs(factor, rhs, lower=1)
            if info:
                raise ValueError(f"LAPACK dpbtrs: illegal argument {-info}")
            return out

        # Iterative refinement x <- x + K_eps^{-1} (b - K x) on the exact KKT system
        # K = [[H + D + delta I, C'], [C, 0]], b = (-g, -c), with the regularized K_eps applied as
        # dw = M^{-1} (r1 + C'r2 / eps), dlam = (C dw - r2) / eps, where r1 + C'r2 / eps =
        # -g - (H + D + delta I) w - C'(lam - r2 / eps): C'lam and C'(lam - r2 / eps) in one product.
        # From x = 0:
        w = solve(-g - inv_eps * self.assemble(matvec(Jt, c)))
        wl = self.local(w)
        Cw = matvec(J, wl)
        lam = inv_eps * (Cw + c)
        size1 = np.abs(g).max() + 1e-300
        size2 = np.abs(c).max() + 1e-300
        for _ in range(self.refinements if refinements is None else refinements):
            r2 = -c - Cw
            both = Jt @ np.stack([lam, lam - inv_eps * r2], axis=2)
            base = -g - self.assemble(matvec(H, wl)) - diagonal * w
            r1 = base - self.assemble(both[:, :, 0])
            r1[:n] = 0.0
            if np.abs(r1).max() <= 1e-15 * size1 and np.abs(r2).max() <= 1e-15 * size2:
                break
            dw = solve(base - self.assemble(both[:, :, 1]))
            dwl = self.local(dw)
            Cdw = matvec(J, dwl)
            w, wl, Cw = w + dw, wl + dwl, Cw + Cdw
            lam = lam + inv_eps * (Cdw - r2)
        return w, lam

    def solve(self, H, J, g, c, regularization=0.0, diagonal=None):
        """:meth:`set_problem`, :meth:`factorize` and :meth:`step` in one call, with stage-local
        cost gradients ``g (N, 2n+m)`` (terminal in the last stage)."""
        self.set_problem(H, J, diagonal)
        self.factorize(regularization)
        return self.step(self.assemble(g), c)
