"""The 2025 edition's drop-in module, ``quadrotor_2025``: its names, its robot, its push rule, its first cells.

Oracles: an Euler step written here from the 2025 constants, the push schedule read off a
zero-thrust flight (only pushes change omega), and a real Jupyter kernel, without ffmpeg on its
path, running the calls a 2025 student's first cells make.
"""
from __future__ import annotations

import functools
import os
import sys
from pathlib import Path

import numpy as np
import pytest

import ilqr
from planar_quadrotor import mpc
import quadrotor
import quadrotor_2025
from planar_quadrotor import study

ROOT = Path(__file__).resolve().parents[1]


def euler_2025(z, u):
    """The 2025 handout's model: m = 0.45, I = 0.09, r = 0.14, g = 9.81, dt = 0.04."""
    x, vx, y, vy, th, om = z
    f = np.array([vx, -(u[0] + u[1]) * np.sin(th) / 0.45, vy, (u[0] + u[1]) * np.cos(th) / 0.45 - 9.81, om,
                  0.14 * (u[0] - u[1]) / 0.09])
    return np.asarray(z, dtype=float) + 0.04 * f


def test_the_names_and_values_of_the_2025_module():
    q = quadrotor_2025
    assert (q.MASS, q.INERTIA, q.LENGTH, q.DT, q.GRAVITY_CONSTANT, q.DIM_STATE, q.DIM_CONTROL) == \
        (0.45, 0.09, 0.14, 0.04, 9.81, 6, 2)
    assert q.MODEL == quadrotor.model(mass=0.45, inertia=0.09, length=0.14, dt=0.04)
    np.testing.assert_allclose(q.U_HOVER, [0.45 * 9.81 / 2] * 2)


def test_next_state_is_the_euler_step_of_the_2025_robot():
    rng = np.random.default_rng(0)
    for _ in range(50):
        z, u = 2 * rng.normal(size=6), rng.uniform(0, 10, 2)
        np.testing.assert_allclose(quadrotor_2025.next_state(z, u), euler_2025(z, u), rtol=1e-13, atol=1e-13)
        h = 1e-6
        A, B = quadrotor_2025.get_linearization(z, u)
        fd = np.column_stack([(euler_2025(z + h * e, u) - euler_2025(z - h * e, u)) / (2 * h) for e in np.eye(6)])
        np.testing.assert_allclose(A, fd, atol=1e-7)
    with pytest.raises(ValueError, match="^z "):
        quadrotor_2025.next_state(np.zeros(5), np.zeros(2))


def test_simulate_pushes_once_a_second_every_25_steps_and_reproduces_by_seed():
    zero = lambda z, i: np.zeros(2)  # noqa: E731
    t, z, u = quadrotor_2025.simulate(np.zeros(6), zero, 100, disturbance=True, seed=4)
    np.testing.assert_allclose(t, 0.04 * np.arange(101), rtol=1e-12)
    assert list(np.nonzero(np.diff(z[5]))[0]) == [0, 25, 50, 75]  # without thrust only pushes turn it
    # the pushes are numpy's uniform(-1, 1) draws of the seed, three per push
    draws = np.random.default_rng(4).uniform(-1.0, 1.0, (4, 3))
    np.testing.assert_allclose(np.diff(z[5])[[0, 25, 50, 75]], draws[:, 2], rtol=1e-12)
    again = quadrotor_2025.simulate(np.zeros(6), zero, 100, disturbance=True, seed=4)
    np.testing.assert_array_equal(again.z, z)
    other = quadrotor_2025.simulate(np.zeros(6), zero, 100, disturbance=True, seed=5)
    assert not np.array_equal(other.z, z)
    # the flight is the oracle's: the same pushes on top of its own Euler steps
    x = np.zeros(6)
    for i in range(100):
        x = euler_2025(x, np.zeros(2))
        if i % 25 == 0:
            x[[1, 3, 5]] += draws[i // 25]
        np.testing.assert_allclose(z[:, i + 1], x, rtol=1e-10, atol=1e-10)


def test_the_2022_module_keeps_its_rule_and_names():
    assert (quadrotor.MASS, quadrotor.DELTA_T, quadrotor.NUMBER_STATES) == (0.6, 0.01, 6)
    zero = lambda z, i: np.zeros(2)  # noqa: E731
    _, z, _ = quadrotor.simulate(np.zeros(6), zero, 301, disturbance=True, seed=4)
    assert list(np.nonzero(np.diff(z[5]))[0]) == [0, 100, 200, 300]


def test_everything_that_takes_a_model_takes_the_2025_robot():
    model = quadrotor_2025.MODEL
    cost = ilqr.flip_cost(model)
    assert cost.horizon_length == 250
    plan = ilqr.solve(np.zeros(6), cost=cost, model=model, u_min=0.0, u_max=10.0)
    assert plan.converged and plan.u.min() >= 0.0 and plan.u.max() <= 10.0
    np.testing.assert_allclose(plan.z, quadrotor_2025.simulate(np.zeros(6), plan.policy, 250).z, atol=1e-8)
    ref = mpc.reference_plan(cost, model=model, u_min=0.0, u_max=10.0)
    factory = functools.partial(mpc.mpc_controller, cost, reference=ref, model=model, u_min=0.0, u_max=10.0)
    result = study.robustness_study(factory, [0, 1], study.task_checks(cost), plant=model, horizon_length=250)
    assert result.step_times.shape == (2, 250)


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::DeprecationWarning:jupyter_client")
@pytest.mark.filterwarnings("ignore::DeprecationWarning:zmq")
@pytest.mark.filterwarnings("ignore::DeprecationWarning:jupyter_core")
def test_a_2025_students_first_cells_run_in_a_fresh_kernel_without_ffmpeg(tmp_path):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    cells = [
        "%matplotlib inline\nimport numpy as np\nimport quadrotor_2025 as quadrotor",
        "print(quadrotor.MASS, quadrotor.INERTIA, quadrotor.LENGTH, quadrotor.DT, quadrotor.GRAVITY_CONSTANT,\n"
        "      quadrotor.DIM_STATE, quadrotor.DIM_CONTROL)",
        "z0 = np.zeros(quadrotor.DIM_STATE)\n"
        "def controller(z, i):\n    return np.zeros(quadrotor.DIM_CONTROL)\n"
        "t, state, u = quadrotor.simulate(z0, controller, 100, disturbance=True)\n"
        "print(state.shape, u.shape, t[-1])",
        "import shutil\nprint('ffmpeg:', shutil.which('ffmpeg'))\nquadrotor.animate_robot(state, u)",
    ]
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(c) for c in cells])
    bin_dir = tmp_path / "bin"  # a PATH with the kernel's interpreter and nothing else: no ffmpeg
    bin_dir.mkdir()
    (bin_dir / "python3").symlink_to(sys.executable)
    env_path = str(bin_dir)
    old = {k: os.environ.get(k) for k in ("PATH", "PYTHONPATH")}
    os.environ["PATH"] = env_path
    os.environ["PYTHONPATH"] = str(ROOT) + os.pathsep + (old["PYTHONPATH"] or "")
    try:
        client = nbclient.NotebookClient(nb, kernel_name="python3", timeout=300,
                                         resources={"metadata": {"path": str(tmp_path)}})
        client.execute()
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    text = lambda i: "".join(o.get("text", "") for o in nb.cells[i].outputs)  # noqa: E731
    assert text(1).split() == ["0.45", "0.09", "0.14", "0.04", "9.81", "6", "2"]
    assert text(2).split()[:4] == ["(6,", "101)", "(2,", "100)"] and float(text(2).split()[-1]) == pytest.approx(4.0)
    assert "ffmpeg: None" in text(3)
    html = [o for o in nb.cells[3].outputs if "text/html" in o.get("data", {})]
    assert len(html) == 1 and "_anim_img" in html[0]["data"]["text/html"]  # the JavaScript player, once
    assert not any(o.get("name") == "stderr" for c in nb.cells for o in c.outputs)
