"""The input checks every module of the package uses: each raises ``ValueError`` naming the argument
(:class:`ArgumentTypeError`, a ``TypeError`` that is a ``ValueError`` too, for a wrong kind of argument).

* :func:`as_array`, :func:`as_count`, :func:`as_positive`: arrays of a given shape, counts and
  positive numbers.  They are written in the course's model file (``quadrotor.py``), which must
  work alone when a student copies it into a folder, and are taken from there.
* :func:`check_weight`, :func:`check_symmetric`: the weights of a cost or a regulator.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dpotrf as _potrf

from .quadrotor import ArgumentTypeError, as_array, as_count, as_positive

__all__ = ["ArgumentTypeError", "as_array", "as_count", "as_positive", "check_symmetric", "check_weight"]


def check_symmetric(M, name):
    """Raise ``ValueError`` naming ``name`` unless ``M`` ((k, k) or a stack (..., k, k)) is symmetric."""
    if np.abs(M - np.swapaxes(M, -1, -2)).max(initial=0.0) > 1e-10 * max(1.0, np.abs(M).max(initial=0.0)):
        raise ValueError(f"{name} must be symmetric")


def check_weight(M, name, definite=False):
    """Raise ``ValueError`` naming ``name`` unless the weight ``M`` ((k, k) or a stack (..., k, k))
    is symmetric positive semidefinite (``definite``: positive definite).  The cost's and the
    regulators' weights are checked with it."""
    check_symmetric(M, name)
    if M.ndim == 2:
        if _potrf(M, lower=1, clean=0)[1] == 0:  # Cholesky succeeds: positive definite
            return
    else:
        try:
            np.linalg.cholesky(M)
            return
        except np.linalg.LinAlgError:
            pass
    eig = np.linalg.eigvalsh(M)
    floor = -1e-12 * max(1.0, np.abs(eig).max())
    if definite or not np.all(eig >= floor):
        kind = "definite" if definite else "semidefinite"
        raise ValueError(f"{name} must be symmetric positive {kind} (smallest eigenvalue {eig.min():.3g})")
