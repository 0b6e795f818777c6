"""Numba's first compilation, said as it happens: a notice before it, and the time it took after.

The compiled kernels (:mod:`kkt`'s Riccati recursion, :mod:`realtime`'s controller call) are
compiled once after an install and then loaded from Numba's cache.  The first time takes seconds,
so it is said, through :mod:`logging` (the logger ``planar_quadrotor``; Python shows a warning
on the standard error when nothing is configured, and a program can silence it there)::

    planar_quadrotor: compiling the Riccati kernels with Numba (once after an install; then cached)
    planar_quadrotor: compiled the Riccati kernels in 9.8 s; later runs load them from the cache

The compilation can also run in another process while this one does other work
(:func:`in_background`, which ``mpc.compile_in_background`` uses: a notebook's first cell starts it,
and the cells before the first solve run meanwhile on the other core; and the first solve after an
install compiles its two sets of kernels side by side, ``sqp._compile_meanwhile``).  A first
compilation in this process of kernels that the other one compiles waits for it to put them in the
cache and loads them from there.
"""
from __future__ import annotations

import contextlib
import hashlib
import logging
import marshal
import os
import subprocess
import sys
import time
import types
from pathlib import Path

__all__ = ["LOG", "cached", "fingerprint", "first_compilation", "in_background", "running", "stamp_caches"]

LOG = logging.getLogger("planar_quadrotor")

_BACKGROUND = []  # the compilations in other processes that this one started: (subprocess.Popen, kernels or None)


def cached(kernels):
    """Whether Numba's cache holds compiled code for each of ``kernels`` (``@njit(cache=True)``
    functions): an index saved for this version of their code, and the data files it names; True when
    that cannot be told (nothing is said then)."""
    try:
        for kernel in kernels:
            cache_file = kernel._cache._cache_file  # (Numba's private names)
            names = cache_file._load_index().values()
            if not names or not all(os.path.exists(os.path.join(cache_file._cache_path, n)) for n in names):
                return False
        return True
    except AttributeError:
        return True


def in_background(code, kernels=None):
    """Run the Python ``code`` (which compiles ``kernels`` into Numba's cache; None: any) in another process:
    this interpreter, in the folder that holds this package, its output discarded.  A
    :func:`first_compilation` in this process of any of those kernels waits for it.  Returns the
    ``subprocess.Popen``."""
    root = Path(__file__).resolve().parents[1]
    process = subprocess.Popen([sys.executable, "-c", code], cwd=root, stdin=subprocess.DEVNULL,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _BACKGROUND.append((process, None if kernels is None else tuple(kernels)))
    return process


def running(kernels=None):
    """The background compilations (:func:`in_background`) that have not ended; with ``kernels``, those
    among them that compile any of these (or did not say what they compile)."""
    return [process for process, compiles in _BACKGROUND if process.poll() is None and (
        kernels is None or compiles is None or any(k in compiles for k in kernels))]


def _await_background(what, kernels):
    """Whether ``kernels`` are in the cache, after waiting (and saying so) while a background compilation
    of them runs and they are not there yet."""
    if cached(kernels):
        return True
    if not running(kernels):
        return False
    LOG.warning("waiting for %s from the compilation in the background", what)
    started = time.perf_counter()
    while running(kernels) and not cached(kernels):
        time.sleep(0.05)
    if not cached(kernels):  # it ended without them
        return False
    LOG.warning("%s: in the cache after %.1f s", what, time.perf_counter() - started)
    return True


@contextlib.contextmanager
def first_compilation(what, kernels):
    """Around the first call of ``kernels`` in a process: when their cache is cold, log a notice
    before and the time the block took after (``what``: e.g. ``"the Riccati kernels"``).  A background
    compilation that is running is waited for first (until it has put ``kernels`` in the cache)."""
    if _await_background(what, kernels):
        yield
        return
    LOG.warning("compiling %s with Numba (once after an install; then cached)", what)
    started = time.perf_counter()
    yield
    LOG.warning("compiled %s in %.1f s; later runs load them from the cache", what, time.perf_counter() - started)


# ---------------------------------------------------------------------------
# Numba's cache and what it does not check
# ---------------------------------------------------------------------------
_CONSTANTS = (bool, int, float, complex, str, bytes, type(None))


def fingerprint(kernel):
    """A hash of what Numba compiles into ``kernel`` from outside its own code: the code of every
    compiled function it calls (transitively, whichever file defines it) and the values of the
    number constants it and they read from their modules (``estimator.FACTOR_RANGE``, ...)."""
    from numba.core.dispatcher import Dispatcher

    digest, seen, todo = hashlib.sha256(), set(), [kernel]
    while todo:
        d = todo.pop()
        if id(d) in seen:
            continue
        seen.add(id(d))
        code, names = d.py_func.__code__, d.py_func.__code__.co_names
        digest.update(marshal.dumps((code.co_code, code.co_consts, names)))
        for name in names:
            value = d.py_func.__globals__.get(name)
            if isinstance(value, types.ModuleType):  # module.attribute: any of the names may be one
                for attribute in names:
                    found = vars(value).get(attribute)  # (no module __getattr__: it may warn)
                    if isinstance(found, Dispatcher):
                        todo.append(found)
                    elif isinstance(found, _CONSTANTS):
                        digest.update(repr((name, attribute, found)).encode())
            elif isinstance(value, Dispatcher):
                todo.append(value)
            elif isinstance(value, _CONSTANTS) or isinstance(value, tuple) and all(
                    isinstance(x, _CONSTANTS) for x in value):
                digest.update(repr((name, value)).encode())
    return digest.hexdigest()


def stamp_caches(namespace, module):
    """Make every cached kernel that the module ``module`` (its name) defines in ``namespace`` (its
    ``globals()``) stale when its :func:`fingerprint` changes; called at the end of each module of kernels.

    Numba keeps a kernel's cache while its own file's stamp (modification time, size) is the same,
    and then loads it even when a function it calls from another file has changed since (its code
    is compiled into the kernel): an edit of ``quadrotor.euler_terms`` or of :mod:`kkt` would leave
    the stale kernels in use.  The fingerprint of those is added to the stamp the cache index is
    saved with and compared against.  (Numba's private ``_cache_file._source_stamp``: without it
    the caches stay as Numba keeps them.)"""
    from numba.core.dispatcher import Dispatcher

    for value in list(namespace.values()):
        cache_file = getattr(getattr(value, "_cache", None), "_cache_file", None)
        if isinstance(value, Dispatcher) and hasattr(cache_file, "_source_stamp") and \
                value.py_func.__module__ == module:
            cache_file._source_stamp = (cache_file._source_stamp, fingerprint(value))
