"""Numba's first compilation, said as it happens: a notice before it, and the time it took after.

The compiled kernels (:mod:`kkt`'s Riccati recursion, :mod:`realtime`'s controller call) are
compiled once after an install and then loaded from Numba's cache.  The first time takes seconds,
so it is said, through :mod:`logging` (the logger ``planar_quadrotor``; Python shows a warning
on the standard error when nothing is configured, and a program can silence it there)::

    planar_quadrotor: compiling the Riccati kernels with Numba (once after an install; then cached)
    planar_quadrotor: compiled the Riccati kernels in 9.8 s; later runs load them from the cache
"""
from __future__ import annotations

import contextlib
import logging
import time
from pathlib import Path

__all__ = ["LOG", "cached", "first_compilation"]

LOG = logging.getLogger("planar_quadrotor")


def cached(kernels):
    """Whether Numba's cache holds an index for each of ``kernels`` (``@njit(cache=True)`` functions);
    True when that cannot be told (nothing is said then)."""
    try:
        return all(Path(kernel._cache._cache_file._index_path).exists() for kernel in kernels)
    except AttributeError:
        return True


@contextlib.contextmanager
def first_compilation(what, kernels):
    """Around the first call of ``kernels`` in a process: when their cache is cold, log a notice
    before and the time the block took after (``what``: e.g. ``"the Riccati kernels"``)."""
    if cached(kernels):
        yield
        return
    LOG.warning("compiling %s with Numba (once after an install; then cached)", what)
    started = time.perf_counter()
    yield
    LOG.warning("compiled %s in %.1f s; later runs load them from the cache", what, time.perf_counter() - started)
