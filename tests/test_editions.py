"""The editions' drop-in modules (``quadrotor`` of 2022, ``quadrotor_2024``, ``quadrotor_2025``): their names,
robots, push rules and random source, their first cells, and costs that know their robot.

Oracles: the handouts' simulate written out here (their Euler step, and after every push step
``dist[1::2] = np.random.uniform(-1., 1, (3,))`` from NumPy's global generator), an Euler step written
from the 2025 constants, the push schedule read off a zero-thrust flight (only pushes change omega),
an LQR hover gain from ``scipy.linalg.solve_discrete_are``, and a real Jupyter kernel, without ffmpeg on
its path, running the calls a student's first cells make.
"""
from __future__ import annotations

import functools
import os
import sys
from pathlib import Path

import numpy as np
import pytest

import scipy.linalg as sl

import ilqr
import quadrotor
import quadrotor_2024
import quadrotor_2025
from planar_quadrotor import mpc, replanning, study

ROOT = Path(__file__).resolve().parents[1]


def handout_step(z, u, mass, inertia, length, dt, gravity=9.81):
    """The handouts' next_state, as they write it: the derivative entry by entry, one Euler step."""
    x, vx, y, vy, theta, omega = z
    dzdt = np.array([vx, (-(u[0] + u[1]) * np.sin(theta)) / mass, vy,
                     ((u[0] + u[1]) * np.cos(theta) - mass * gravity) / mass, omega, (length * (u[0] - u[1])) / inertia])
    return np.asarray(z, dtype=float) + dzdt * dt


#: The 2025 handout's model: m = 0.45, I = 0.09, r = 0.14, g = 9.81, dt = 0.04.
euler_2025 = functools.partial(handout_step, mass=0.45, inertia=0.09, length=0.14, dt=0.04)


@pytest.mark.parametrize("module, mass, inertia, length", [(quadrotor_2024, 0.5, 0.1, 0.15),
                                                           (quadrotor_2025, 0.45, 0.09, 0.14)])
def test_the_names_values_and_step_of_each_editions_module(module, mass, inertia, length):
    q = module
    assert (q.MASS, q.INERTIA, q.LENGTH, q.DT, q.GRAVITY_CONSTANT, q.DIM_STATE, q.DIM_CONTROL) == \
        (mass, inertia, length, 0.04, 9.81, 6, 2)
    assert q.MODEL == quadrotor.model(mass=mass, inertia=inertia, length=length, dt=0.04)
    np.testing.assert_allclose(q.U_HOVER, [mass * 9.81 / 2] * 2)
    z, u = np.array([0.1, 0.2, 0.3, -0.4, 0.5, 0.6]), np.array([3.0, 2.0])
    np.testing.assert_allclose(q.next_state(z, u), handout_step(z, u, mass, inertia, length, 0.04),
                               rtol=1e-14, atol=1e-14)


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


# ---------------------------------------------------------------------------
# the handouts' random pushes, bit for bit
# ---------------------------------------------------------------------------
#: Each edition's module and the handout's constants: mass, inertia, length, dt, push every (steps).
EDITIONS = {
    "2022": (quadrotor, 0.6, 0.15, 0.2, 0.01, 100),
    "2024": (quadrotor_2024, 0.5, 0.1, 0.15, 0.04, 25),
    "2025": (quadrotor_2025, 0.45, 0.09, 0.14, 0.04, 25),
}


def handout_simulate(z0, controller, horizon_length, mass, inertia, length, dt, every, gravity=9.81):
    """The handouts' simulate, as they write it: their Euler step (:func:`handout_step`), then (disturbance=True, unless ``every`` is
    None) after every step i % every == 0 a push dist[1::2] = np.random.uniform(-1., 1, (3,)) from NumPy's
    global generator."""
    z = np.empty((6, horizon_length + 1))
    z[:, 0] = z0
    u = np.zeros((2, horizon_length))
    for i in range(horizon_length):
        u[:, i] = controller(z[:, i], i)
        z[:, i + 1] = handout_step(z[:, i], u[:, i], mass, inertia, length, dt, gravity)
        if every is not None and np.mod(i, every) == 0:
            dist = np.zeros(6)
            dist[1::2] = np.random.uniform(-1.0, 1, (3,))
            z[:, i + 1] += dist
    return z, u


def hover_law(mass, inertia, length, dt):
    """An LQR hover controller at (1, 1) for the handout's robot (gain from scipy's DARE)."""
    A = np.eye(6)
    A[0, 1] = A[2, 3] = A[4, 5] = dt
    A[1, 4] = -dt * 9.81
    B = np.zeros((6, 2))
    B[3] = dt / mass
    B[5] = [dt * length / inertia, -dt * length / inertia]
    P = sl.solve_discrete_are(A, B, np.eye(6), 0.1 * np.eye(2))
    K = np.linalg.solve(0.1 * np.eye(2) + B.T @ P @ B, B.T @ P @ A)
    target, hover = np.array([1.0, 0, 1.0, 0, 0, 0]), np.full(2, mass * 9.81 / 2)
    return lambda z, i: hover - K @ (z - target)


@pytest.mark.parametrize("edition", sorted(EDITIONS))
@pytest.mark.parametrize("law", ["zero", "hover"])
@pytest.mark.parametrize("k", [0, 7])
def test_simulate_after_np_random_seed_is_the_handouts_run(edition, law, k):
    module, mass, inertia, length, dt, every = EDITIONS[edition]
    controller = (lambda z, i: np.zeros(2)) if law == "zero" else hover_law(mass, inertia, length, dt)
    N = 3 * every + 7
    np.random.seed(k)
    z_handout, u_handout = handout_simulate(np.zeros(6), controller, N, mass, inertia, length, dt, every)
    after_handout = np.random.random()
    np.random.seed(k)
    t, z, u = module.simulate(np.zeros(6), controller, N, disturbance=True)
    after_ours = np.random.random()
    np.testing.assert_allclose(z, z_handout, rtol=0, atol=1e-9)
    np.testing.assert_allclose(u, u_handout, rtol=0, atol=1e-9)
    assert after_ours == after_handout  # the global generator advanced by the same draws (4 pushes x 3)
    # seed=k keeps a generator of its own: reproducible, and the global one untouched
    np.random.seed(k)
    own = module.simulate(np.zeros(6), controller, N, disturbance=True, seed=k)
    assert np.random.random() == np.random.RandomState(k).random_sample()
    np.testing.assert_array_equal(own.z, module.simulate(np.zeros(6), controller, N, disturbance=True, seed=k).z)
    assert not np.allclose(own.z, z_handout)


def test_without_disturbance_the_global_generator_is_not_touched():
    np.random.seed(3)
    quadrotor_2024.simulate(np.zeros(6), lambda z, i: np.zeros(2), 60)
    assert np.random.random() == np.random.RandomState(3).random_sample()


@pytest.mark.parametrize("edition", sorted(EDITIONS))
def test_a_controller_returning_one_number_drives_both_rotors(edition):
    module = EDITIONS[edition][0]
    _, _, u = module.simulate(np.zeros(6), lambda z, i: 1.5, 5)
    np.testing.assert_array_equal(u, np.full((2, 5), 1.5))
    _, _, u = module.simulate(np.zeros(6), lambda z, i: np.array([2.0]), 3)
    np.testing.assert_array_equal(u, np.full((2, 3), 2.0))
    with pytest.raises(ValueError, match="non-finite control .* at step 2"):
        module.simulate(np.zeros(6), lambda z, i: np.nan if i == 2 else 1.0, 5)
    with pytest.raises(ValueError, match="3 numbers at step 0"):
        module.simulate(np.zeros(6), lambda z, i: [1.0, 2.0, 3.0], 5)


@pytest.mark.parametrize("module", [quadrotor_2024, quadrotor_2025])
def test_the_editions_plot_and_animate_as_the_handouts(module):
    cost = module.looping_cost()
    z = np.zeros((6, 11))
    z[0] = np.linspace(0, 1, 11)
    u = np.ones((2, 10))
    t = module.DT * np.arange(11)
    fig = module.plot_trajectory(t, z, u)
    assert all(ax.get_xlabel() and ax.get_ylabel() for ax in fig.axes)
    anims = [module.animate_robot(z, u), module.animate_robot(z, u, max_frames=4),
             module.animate_robot(z, u, limits=None)]
    played = [anim.to_jshtml() for anim in anims]  # renders every frame
    import matplotlib.pyplot as plt

    # outside Jupyter each animation's figure is pyplot's: the last three made
    axes = [plt.figure(number).axes[0] for number in plt.get_fignums()[-3:]]
    assert axes[0].get_xlim() == (-4.0, 4.0) and axes[0].get_ylim() == (-4.0, 4.0)  # the handout's fixed axes
    assert "new Array(11)" in played[0] and "new Array(4)" in played[1]  # every step's frame; or capped
    assert axes[2].get_xlim() != (-4.0, 4.0)
    assert cost.model is module.MODEL and cost.horizon_length == 250


# ---------------------------------------------------------------------------
# a cost knows the robot it was made for
# ---------------------------------------------------------------------------
def test_a_cost_carries_its_model_and_the_solvers_default_to_it():
    model = quadrotor_2025.MODEL
    cost = ilqr.flip_cost(model)
    assert cost.model is model and cost.window(10, 60).model is model
    assert ilqr.flip_cost().model is None and quadrotor_2025.vertical_pose_cost().model is model
    plan = ilqr.solve(np.zeros(6), cost=cost, max_iterations=30)
    # the plan is the 2025 robot's: its rollout on that robot, not on the course's
    np.testing.assert_allclose(plan.z, quadrotor_2025.simulate(np.zeros(6), plan.policy, 250).z, atol=1e-8)
    np.testing.assert_array_equal(plan.z, ilqr.solve(np.zeros(6), cost=cost, model=model, max_iterations=30).z)
    own = ilqr.QuadraticCost(np.zeros(6), np.eye(6), model.u_hover, np.eye(2), model=model)
    assert own.model is model
    checks = study.task_checks(cost)
    assert checks.model is model  # robustness_study flies this robot by default
    factory = study.policy_factory(plan)
    default = study.robustness_study(factory, [3], checks, keep_trajectories=True)
    told = study.robustness_study(factory, [3], list(checks), plant=model, horizon_length=250, keep_trajectories=True)
    course = study.robustness_study(factory, [3], list(checks), horizon_length=250, keep_trajectories=True)
    np.testing.assert_array_equal(default.trajectories[0][1], told.trajectories[0][1])
    assert not np.allclose(course.trajectories[0][1], told.trajectories[0][1])


@pytest.mark.parametrize("call", [
    lambda cost, m: ilqr.solve(np.zeros(6), cost=cost, model=m),
    lambda cost, m: mpc.mpc_controller(cost, model=m),
    lambda cost, m: mpc.reference_plan(cost, model=m),
    lambda cost, m: replanning.replanning_controller(cost, model=m),
])
def test_a_model_that_is_not_the_costs_is_refused_naming_both(call):
    cost = quadrotor_2025.looping_cost()
    with pytest.raises(ValueError, match=r"model=.*mass=0\.6.*not the model the cost was made for.*mass=0\.45"):
        call(cost, quadrotor.model())
    with pytest.raises(TypeError, match="must be a model"):
        ilqr.QuadraticCost(np.zeros(6), np.eye(6), np.zeros(2), np.eye(2), model="2025")


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::DeprecationWarning:jupyter_client")
@pytest.mark.filterwarnings("ignore::DeprecationWarning:zmq")
@pytest.mark.filterwarnings("ignore::DeprecationWarning:jupyter_core")
@pytest.mark.parametrize("edition, printed", [
    ("quadrotor_2024", ["0.5", "0.1", "0.15", "0.04", "9.81", "6", "2"]),
    ("quadrotor_2025", ["0.45", "0.09", "0.14", "0.04", "9.81", "6", "2"]),
])
def test_a_students_first_cells_run_in_a_fresh_kernel_without_ffmpeg(tmp_path, edition, printed):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    cells = [
        f"%matplotlib inline\nimport numpy as np\nimport {edition} as quadrotor",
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
    assert text(1).split() == printed
    assert text(2).split()[:4] == ["(6,", "101)", "(2,", "100)"] and float(text(2).split()[-1]) == pytest.approx(4.0)
    assert "ffmpeg: None" in text(3)
    html = [o for o in nb.cells[3].outputs if "text/html" in o.get("data", {})]
    assert len(html) == 1 and "_anim_img" in html[0]["data"]["text/html"]  # the JavaScript player, once
    assert "new Array(101)" in html[0]["data"]["text/html"]  # as the handout: a frame for every step
    assert not any(o.get("name") == "stderr" for c in nb.cells for o in c.outputs)


# ---------------------------------------------------------------------------
# no silent wrong robot: a task's grid and a controller's model are checked against the robot
# ---------------------------------------------------------------------------
def test_the_courses_task_refuses_a_robot_of_another_time_step_naming_both_and_the_fix():
    with pytest.raises(ValueError, match=r"0\.01 s grid \(1000 steps, 10 s; on this model 40 s\).*dt=0\.04.*"
                                         r"flip_cost\(model\)"):
        ilqr.solve(np.zeros(6), cost=ilqr.flip_cost(), model=quadrotor_2025.MODEL)
    plan = ilqr.solve(np.zeros(6), cost=ilqr.flip_cost(quadrotor_2025.MODEL))  # the task built for it
    assert plan.converged and plan.u.shape == (2, 250)


def test_a_cost_without_a_robot_or_a_grid_works_with_any_model():
    task = ilqr.flip_cost()
    free = ilqr.QuadraticCost(task.z_ref[:, :251], task.Q[:251], task.u_ref, task.R)
    assert free.model is None and free.dt is None
    plan = ilqr.solve(np.zeros(6), cost=free, model=quadrotor_2025.MODEL, max_iterations=3)
    assert plan.z.shape == (6, 251) and plan.model == quadrotor_2025.MODEL


def test_a_plan_flown_on_a_plant_of_another_time_step_raises_naming_both():
    plan = ilqr.solve(np.zeros(6), cost=ilqr.vertical_pose_cost(), max_iterations=2)
    with pytest.raises(ValueError, match=r"made for a model stepping 0\.01 s .* plant steps 0\.04 s"):
        quadrotor_2025.simulate(np.zeros(6), plan.policy, 250)
    heavier = quadrotor.model(mass=0.7)  # the same clock, another robot: the mismatch studies fly it
    assert quadrotor.simulate(np.zeros(6), plan.policy, 10, plant=heavier).z.shape == (6, 11)
