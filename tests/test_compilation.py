"""Numba's first compilation: said as it happens, and run in the background on request.

Oracles: fake kernels whose cache entry a file stands for (written, or not, by a background
process), and a cold Numba cache of its own in fresh processes for the real kernels.
"""
from __future__ import annotations

import logging
import os
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import pytest

from planar_quadrotor import compilation

ROOT = Path(__file__).resolve().parents[1]


class FakeCacheFile:
    """Numba's cache file of a kernel, as :func:`compilation.cached` reads it: an index naming one data
    file, present when that file is."""

    def __init__(self, path):
        self._cache_path, self.path = str(path.parent), path

    def _load_index(self):
        return {"signature": self.path.name} if self.path.exists() else {}


def fake_kernel(path):
    return SimpleNamespace(_cache=SimpleNamespace(_cache_file=FakeCacheFile(path)))


@pytest.fixture
def background(monkeypatch):
    monkeypatch.setattr(compilation, "_BACKGROUND", [])
    yield compilation._BACKGROUND
    for process, _ in compilation._BACKGROUND:
        process.wait()


def test_a_first_compilation_waits_for_the_background_one_and_loads_its_result(tmp_path, background, caplog):
    data = tmp_path / "kernel.1.nbc"
    kernels = [fake_kernel(data)]
    assert not compilation.cached(kernels)
    code = f"import pathlib, time; time.sleep(0.5); pathlib.Path({str(data)!r}).write_text('code')"
    process = compilation.in_background(code)
    assert compilation.running() == [process]
    ran = []
    with caplog.at_level(logging.WARNING, logger="planar_quadrotor"):
        with compilation.first_compilation("the fake kernels", kernels):
            ran.append(compilation.cached(kernels))
    assert ran == [True]  # the block ran after the other process had put them in the cache
    assert "waiting for the fake kernels from the compilation in the background" in caplog.text
    assert "the fake kernels: in the cache after" in caplog.text
    assert "compiling" not in caplog.text


def test_a_background_compilation_that_ends_without_the_kernels_leaves_the_compilation_here(tmp_path, background,
                                                                                           caplog):
    kernels = [fake_kernel(tmp_path / "never.1.nbc")]
    compilation.in_background("import time; time.sleep(0.3)")
    with caplog.at_level(logging.WARNING, logger="planar_quadrotor"):
        with compilation.first_compilation("the fake kernels", kernels):
            assert not compilation.running()
    assert "waiting for the fake kernels" in caplog.text
    assert "compiling the fake kernels with Numba" in caplog.text
    assert "compiled the fake kernels in" in caplog.text


def test_nothing_is_waited_for_or_said_when_the_kernels_are_cached(tmp_path, background, caplog):
    data = tmp_path / "kernel.1.nbc"
    data.write_text("code")
    compilation.in_background("import time; time.sleep(2)")
    with caplog.at_level(logging.WARNING, logger="planar_quadrotor"):
        with compilation.first_compilation("the fake kernels", [fake_kernel(data)]):
            assert compilation.running()  # not waited for
    assert caplog.text == ""


def test_a_background_compilation_of_other_kernels_is_not_waited_for(tmp_path, background, caplog):
    mine, theirs = fake_kernel(tmp_path / "mine.1.nbc"), fake_kernel(tmp_path / "theirs.1.nbc")
    process = compilation.in_background("import time; time.sleep(2)", [theirs])
    assert compilation.running([theirs]) == [process] and compilation.running() == [process]
    assert compilation.running([mine]) == []
    with caplog.at_level(logging.WARNING, logger="planar_quadrotor"):
        with compilation.first_compilation("my fake kernels", [mine]):
            assert compilation.running()  # compiled here at once, the other one still running
    assert "waiting" not in caplog.text
    assert "compiling my fake kernels with Numba" in caplog.text


def test_an_index_without_its_data_file_is_not_a_cached_kernel(tmp_path):
    assert not compilation.cached([fake_kernel(tmp_path / "missing.1.nbc")])
    assert compilation.cached([object()])  # cannot be told: True, nothing said


def run(code, cache):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, cwd=ROOT,
                         env=env, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout + out.stderr


@pytest.mark.slow
def test_the_background_compilation_fills_a_cold_cache_with_every_kernel_a_controller_loads(tmp_path):
    # a cold cache of its own: the process started in the background compiles; once it is done the cache
    # holds the solver's and the controller's kernels, and a fresh process flies without compiling
    cache = tmp_path / "numba"
    started = run("""
        from planar_quadrotor import compilation, kkt, mpc, realtime
        kernels = kkt.QUADROTOR_KERNELS + realtime.KERNELS
        print("cached before:", compilation.cached(kernels))
        process = mpc.compile_in_background()
        print("again:", mpc.compile_in_background())
        print("exit:", process.wait())
        print("cached after:", compilation.cached(kernels))
        print("after:", mpc.compile_in_background())
    """, cache)
    assert "cached before: False" in started
    assert "compiling the solver's and the real-time controller's kernels with Numba in the background" in started
    assert "again: None" in started  # one runs already
    assert "exit: 0" in started
    assert "cached after: True" in started
    assert "after: None" in started
    flown = run("""
        import numpy as np
        import quadrotor
        from planar_quadrotor import mpc, tasks
        ground = np.full(6, -np.inf); ground[2] = 0.0
        controller = mpc.mpc_controller(tasks.flip_cost(), u_min=0.0, u_max=10.0, z_min=ground,
                                        measurement_std=[0.002, 0.05, 0.002, 0.05, 0.005, 0.05], delay_steps=2)
        t, z, u = quadrotor.simulate(np.zeros(6), controller, 20)
        print("calls:", controller.calls)
    """, cache)
    assert "calls: 20" in flown
    assert "compil" not in flown


@pytest.mark.slow
def test_the_first_solve_compiles_its_two_kernel_sets_side_by_side(tmp_path):
    # a cold cache of its own: the trajectory kernels compile in another process while this one compiles the
    # Riccati kernels; the solve is the one a warm process makes, and a second process compiles nothing
    cache = tmp_path / "numba"
    code = """
        import numpy as np
        import ilqr
        result = ilqr.solve(np.zeros(6), cost=ilqr.flip_cost())
        print("solved:", result.iterations, repr(result.cost))
    """
    cold = run(code, cache)
    assert "compiling the trajectory kernels with Numba in the background while the Riccati kernels compile here" \
        in cold
    assert "compiling the Riccati kernels with Numba (once after an install" in cold
    assert "compiling the trajectory kernels with Numba (once" not in cold  # the other process did
    warm = run(code, cache)
    assert "compil" not in warm and "waiting" not in warm
    assert cold.split("solved:")[1].split()[:2] == warm.split("solved:")[1].split()[:2]


# ---------------------------------------------------------------------------
# the cache stamp: what Numba does not check
# ---------------------------------------------------------------------------
def test_the_fingerprint_follows_the_called_kernels_and_the_constants(tmp_path):
    """An edit of a kernel that another one calls, in another file, or of a constant it reads, changes the
    caller's fingerprint (Numba's own stamp is the caller's file alone)."""
    def module(name, inner_body, scale):
        path = tmp_path / f"{name}.py"
        path.write_text(textwrap.dedent(f"""
            from numba import njit
            SCALE = {scale}

            @njit
            def inner(x):
                return {inner_body}

            @njit
            def outer(x):
                return SCALE * inner(x)
            """))
        namespace = {"__name__": name}
        exec(compile(path.read_text(), str(path), "exec"), namespace)
        return namespace["outer"]

    base = compilation.fingerprint(module("m1", "x + 1.0", 2.0))
    assert compilation.fingerprint(module("m2", "x + 1.0", 2.0)) == base  # the same code: the same print
    assert compilation.fingerprint(module("m3", "x + 2.0", 2.0)) != base  # the called kernel edited
    assert compilation.fingerprint(module("m4", "x + 1.0", 3.0)) != base  # a constant it reads


def test_every_kernel_module_stamps_its_caches_with_the_fingerprint():
    """At import (in a fresh process: a long session may add module attributes that the print reads), each
    kernel's cache stamp carries its fingerprint; an edit of the one source of the dynamics (another file)
    changes the print of every kernel that compiles it in, the real-time call's through
    ``trajectory_kernels.stage_qp``, and not of one that does not call it."""
    code = textwrap.dedent("""
        from planar_quadrotor import compilation, quadrotor, realtime, trajectory_kernels
        kernels = (trajectory_kernels.stage_qp, trajectory_kernels.trajectory_qp, realtime.window_step,
                   realtime.KERNELS[-1])
        for kernel in kernels + (realtime.constraint_terms,):
            stamp = kernel._cache._cache_file._source_stamp
            assert isinstance(stamp, tuple) and stamp[1] == compilation.fingerprint(kernel), kernel
        before = [compilation.fingerprint(k) for k in kernels + (realtime.constraint_terms,)]

        def edited(x, vx, y, vy, theta, omega, u1, u2, sin_theta, cos_theta, mass, inertia, length, gravity, dt):
            return x, vx, y, vy, theta, omega  # (never compiled: only its code is hashed)

        quadrotor.euler_terms.__code__ = edited.__code__
        after = [compilation.fingerprint(k) for k in kernels + (realtime.constraint_terms,)]
        assert all(a != b for a, b in zip(after[:-1], before[:-1])) and after[-1] == before[-1]
        print("ok")
        """)
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]
