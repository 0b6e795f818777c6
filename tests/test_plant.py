"""Robots with other parameters: ``quadrotor.model(...)``, ``simulate(plant=...)`` and tasks on other grids.

Oracles: an Euler step written here from the formulas of the course
(independent of ``quadrotor.step``), central differences of that step for the
Jacobians and the curvature, a hand-written closed loop with the course's push
schedule for ``simulate``, and the cost's adjoint gradient and the oracle
rollout for the 2025-parameter solve.
"""
from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

import ilqr
import lqr
from planar_quadrotor import ocp
import quadrotor
from planar_quadrotor import tasks

COURSE = dict(mass=0.6, inertia=0.15, length=0.2, gravity=9.81, dt=0.01)
EDITION_2025 = dict(mass=0.45, inertia=0.09, length=0.14, dt=0.04)
OTHERS = [EDITION_2025, dict(mass=1.3, inertia=0.4, length=0.35, gravity=3.71, dt=0.005),
          dict(mass=0.2, inertia=0.02, length=0.1, gravity=0.0, dt=0.02)]


def oracle_step(z, u, mass, inertia, length, gravity=9.81, dt=0.01):
    """``z + dt f(z, u)`` from the course's equations of motion."""
    x, vx, y, vy, th, om = (float(v) for v in z)
    u1, u2 = (float(v) for v in u)
    f = [vx, -(u1 + u2) * math.sin(th) / mass, vy, (u1 + u2) * math.cos(th) / mass - gravity, om,
         length * (u1 - u2) / inertia]
    return np.array([zi + dt * fi for zi, fi in zip((x, vx, y, vy, th, om), f)])


def full(params):
    return {"gravity": 9.81, **params}


def random_points(rng, n):
    z = rng.normal(size=(6, n)) * np.array([1, 1, 1, 1, 3, 2])[:, None]
    u = rng.uniform(-2, 6, size=(2, n))
    return z, u


# ---------------------------------------------------------------------------
# the parameters are used
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("params", OTHERS)
def test_step_uses_the_parameters(params):
    m = quadrotor.model(**params)
    z, u = random_points(np.random.default_rng(0), 20)
    batch = m.step_batch(z, u)
    for j in range(z.shape[1]):
        expected = oracle_step(z[:, j], u[:, j], **full(params))
        np.testing.assert_allclose(m.step(z[:, j], u[:, j]), expected, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(batch[:, j], expected, rtol=1e-13, atol=1e-13)
        assert not np.allclose(quadrotor.step(z[:, j], u[:, j]), expected)


@pytest.mark.parametrize("params", OTHERS)
def test_linearize_matches_central_differences_of_the_oracle(params):
    m = quadrotor.model(**params)
    z, u = random_points(np.random.default_rng(1), 8)
    A, B = m.linearize(z, u)
    assert A.shape == (8, 6, 6) and B.shape == (8, 6, 2)
    h = 1e-6
    for j in range(z.shape[1]):
        def f(zu):
            return oracle_step(zu[:6], zu[6:], **full(params))
        x = np.concatenate([z[:, j], u[:, j]])
        J = np.column_stack([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(8)])
        np.testing.assert_allclose(A[j], J[:, :6], atol=1e-7)
        np.testing.assert_allclose(B[j], J[:, 6:], atol=1e-7)
    A1, B1 = m.linearize(z[:, 0], u[:, 0])  # a single point, like get_linearization
    np.testing.assert_array_equal(A1, A[0])
    np.testing.assert_array_equal(B1, B[0])


@pytest.mark.parametrize("params", OTHERS)
def test_second_order_matches_second_differences_of_the_oracle(params):
    m = quadrotor.model(**params)
    rng = np.random.default_rng(2)
    z, u = random_points(rng, 5)
    lam = rng.normal(size=(5, 6))
    Fzz, Fuz, Fuu = m.second_order(z, u, lam)
    h = 1e-4
    E = np.eye(8)
    for j in range(z.shape[1]):
        def g(zu):
            return lam[j] @ oracle_step(zu[:6], zu[6:], **full(params))
        x = np.concatenate([z[:, j], u[:, j]])
        H = np.empty((8, 8))
        for a in range(8):
            for b in range(8):
                H[a, b] = (g(x + h * E[a] + h * E[b]) - g(x + h * E[a] - h * E[b])
                           - g(x - h * E[a] + h * E[b]) + g(x - h * E[a] - h * E[b])) / (4 * h * h)
        np.testing.assert_allclose(Fzz[j], H[:6, :6], atol=2e-5)
        np.testing.assert_allclose(Fuz[j], H[6:, :6], atol=2e-5)
        np.testing.assert_allclose(Fuu[j], H[6:, 6:], atol=2e-5)


def test_parameters_hover_and_equality():
    m = quadrotor.model(**EDITION_2025)
    assert (m.mass, m.inertia, m.length, m.gravity, m.dt) == (0.45, 0.09, 0.14, 9.81, 0.04)
    np.testing.assert_allclose(m.u_hover, [0.45 * 9.81 / 2] * 2, rtol=1e-15)
    np.testing.assert_allclose(m.step(np.zeros(6), m.u_hover), np.zeros(6), atol=1e-15)  # hover holds it
    m.u_hover[0] = 99.0  # a fresh array each time
    assert m.u_hover[0] == 0.45 * 9.81 / 2
    assert m == quadrotor.model(0.45, 0.09, 0.14, 9.81, 0.04) and m != quadrotor.model()
    assert hash(m) == hash(quadrotor.QuadrotorModel(**EDITION_2025))
    assert isinstance(quadrotor.model(mass=1).mass, float)
    back = pickle.loads(pickle.dumps(m))
    assert back == m
    z, u = random_points(np.random.default_rng(3), 1)
    np.testing.assert_array_equal(back.step(z[:, 0], u[:, 0]), m.step(z[:, 0], u[:, 0]))


# ---------------------------------------------------------------------------
# the course robot is unchanged
# ---------------------------------------------------------------------------
def test_default_model_reproduces_the_module_functions_bit_for_bit():
    m = quadrotor.model()
    assert (m.mass, m.inertia, m.length, m.gravity, m.dt) == tuple(COURSE.values())
    np.testing.assert_array_equal(m.u_hover, quadrotor.U_HOVER)
    rng = np.random.default_rng(4)
    z, u = random_points(rng, 30)
    lam = rng.normal(size=(30, 6))
    for j in range(30):
        np.testing.assert_array_equal(m.step(z[:, j], u[:, j]), quadrotor.step(z[:, j], u[:, j]))
    np.testing.assert_array_equal(m.step_batch(z, u), quadrotor.next_states(z, u))
    for got, want in zip(m.linearize(z, u), quadrotor.get_linearization(z, u)):
        np.testing.assert_array_equal(got, want)
    for got, want in zip(m.second_order(z, u, lam), quadrotor.second_order_terms(z, u, lam)):
        np.testing.assert_array_equal(got, want)
    # and the module's step is still the course's Euler step
    for j in range(30):
        np.testing.assert_allclose(quadrotor.step(z[:, j], u[:, j]), oracle_step(z[:, j], u[:, j], **COURSE),
                                   rtol=1e-13, atol=1e-13)


def test_the_solvers_default_model_is_the_course_robot():
    assert ocp.QUADROTOR == quadrotor.model()
    assert ilqr.QUADROTOR is ocp.QUADROTOR


# ---------------------------------------------------------------------------
# simulate(plant=...)
# ---------------------------------------------------------------------------
#: The course's LQR hover controller at (0, 1), designed for the course robot (0.6 kg).
hover_hold = lqr.hover_controller(0.0, 1.0)


def hand_loop(z0, controller, N, params, seed=None):
    """The closed loop with the oracle step; ``seed`` not None: a push once a second, after steps 0, 1 s / dt, ...
    (the course's 0, 100, ... at dt = 0.01 s)."""
    rng = None if seed is None else np.random.default_rng(seed)
    every = round(1.0 / params["dt"])
    z = [np.array(z0, dtype=float)]
    u = []
    for i in range(N):
        ui = np.asarray(controller(z[-1].copy(), i), dtype=float)
        nxt = oracle_step(z[-1], ui, **params)
        if rng is not None and i % every == 0:
            nxt[[1, 3, 5]] += rng.uniform(-1.0, 1.0, 3)
        u.append(ui)
        z.append(nxt)
    return np.array(z).T, np.array(u).T


@pytest.mark.parametrize("disturbance", [False, True])
def test_simulate_flies_the_plant(disturbance):
    heavy = dict(mass=0.9, inertia=0.2, length=0.25, gravity=9.81, dt=0.02)
    z0 = np.array([0.2, 0.0, 1.0, 0.0, 0.1, 0.0])
    N, seed = 250, 7
    t, z, u = quadrotor.simulate(z0, hover_hold, N, disturbance=disturbance, seed=seed,
                                 plant=quadrotor.model(**heavy))
    z_ref, u_ref = hand_loop(z0, hover_hold, N, heavy, seed if disturbance else None)
    np.testing.assert_allclose(z, z_ref, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(u, u_ref, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(t, 0.02 * np.arange(N + 1), rtol=1e-12)
    _, z_course, _ = quadrotor.simulate(z0, hover_hold, N, disturbance=disturbance, seed=seed)
    assert np.abs(z - z_course).max() > 0.1  # the heavier robot sinks below the course robot
    assert z[2, -1] < z_course[2, -1] - 0.1


def test_simulate_default_plant_is_the_course_robot_bit_for_bit():
    z0 = np.array([0.0, 0.5, 1.0, -0.5, 0.3, 0.2])
    for seed in (0, 3):
        t0, z0_, u0 = quadrotor.simulate(z0, hover_hold, 301, disturbance=True, seed=seed)
        t1, z1, u1 = quadrotor.simulate(z0, hover_hold, 301, disturbance=True, seed=seed, plant=quadrotor.model())
        for a, b in ((t0, t1), (z0_, z1), (u0, u1)):
            np.testing.assert_array_equal(a, b)
        z_ref, _ = hand_loop(z0, hover_hold, 301, COURSE, seed)
        np.testing.assert_allclose(z0_, z_ref, rtol=1e-10, atol=1e-10)


def test_simulate_same_pushes_for_any_plant():
    """The push stream depends on the seed only: with zero thrust both robots fall freely plus the same pushes."""
    N, seed = 201, 11
    params = dict(mass=2.0, inertia=1.0, length=0.3, gravity=9.81, dt=0.01)
    zero = lambda z, i: np.zeros(2)  # noqa: E731
    _, z_a, _ = quadrotor.simulate(np.zeros(6), zero, N, disturbance=True, seed=seed)
    _, z_b, _ = quadrotor.simulate(np.zeros(6), zero, N, disturbance=True, seed=seed, plant=quadrotor.model(**params))
    np.testing.assert_allclose(z_a, z_b, rtol=1e-12, atol=1e-12)  # no thrust: mass, inertia do not matter


def test_simulate_rejects_a_plant_without_step_or_dt():
    with pytest.raises(TypeError, match="plant"):
        quadrotor.simulate(np.zeros(6), hover_hold, 3, plant="heavy")
    with pytest.raises(ValueError, match="plant.dt"):
        quadrotor.simulate(np.zeros(6), hover_hold, 3, plant=ilqr.Model(quadrotor.step, quadrotor.get_linearization))


# ---------------------------------------------------------------------------
# guesses and tasks on another grid
# ---------------------------------------------------------------------------
def test_hover_guess_of_a_model():
    m = quadrotor.model(**EDITION_2025)
    np.testing.assert_array_equal(ocp.hover_guess(4, m), np.full((2, 4), 0.45 * 9.81 / 2))
    np.testing.assert_array_equal(ocp.hover_guess(4), np.tile(quadrotor.U_HOVER[:, None], (1, 4)))
    with pytest.raises(ValueError, match="model"):
        ocp.hover_guess(4, ilqr.Model(quadrotor.step, quadrotor.get_linearization))
    with pytest.raises(ValueError, match="horizon_length"):
        ocp.hover_guess(-1)


def test_state_guess_differences_use_the_models_time_step():
    m = quadrotor.model(**EDITION_2025)
    cost = tasks.flip_cost(m)
    Z = ocp.state_guess(cost, np.zeros(6), 250, model=m)
    np.testing.assert_allclose(Z[1, 1:125], 1.5 / 5.0, rtol=1e-9)  # vx: 1.5 m in 5 s, whatever the grid
    np.testing.assert_allclose(Z[3, 1:125], 3.0 / 5.0, rtol=1e-9)
    np.testing.assert_array_equal(ocp.state_guess(cost, np.zeros(6), 250, dt=0.04), Z)
    Z_course = ocp.state_guess(tasks.flip_cost(), np.zeros(6), 1000)
    np.testing.assert_allclose(Z_course[1, 1:500], 1.5 / 5.0, rtol=1e-9)
    with pytest.raises(ValueError, match="dt"):
        ocp.state_guess(cost, np.zeros(6), 250, dt=0.01, model=m)
    with pytest.raises(ValueError, match="dt"):
        ocp.state_guess(cost, np.zeros(6), 250, dt=0.0)


def test_flip_task_on_the_2025_grid_keeps_its_times():
    m = quadrotor.model(**EDITION_2025)
    cost = tasks.flip_cost(model=m)
    spec = tasks.load_spec()["problems"]["flip"]
    assert cost.horizon_length == 250
    np.testing.assert_array_equal(cost.z_ref[:, 125], spec["z_wp"])
    np.testing.assert_array_equal(cost.z_ref[:, 250], spec["z_N"])
    np.testing.assert_array_equal(np.diag(cost.Q[125]), spec["Q_wp"])
    np.testing.assert_array_equal(np.diag(cost.Q[250]), spec["Q_N"])
    np.testing.assert_array_equal(np.diag(cost.Q[60]), spec["Q_run"])
    n = np.array([0, 1, 100, 249])
    np.testing.assert_allclose(cost.z_ref[4, n], 2 * np.pi * n / 250, rtol=1e-12)  # 2 pi at t = 10 s
    np.testing.assert_array_equal(cost.u_ref, m.u_hover)
    vertical = tasks.vertical_pose_cost(m)
    assert vertical.horizon_length == 250
    np.testing.assert_array_equal(vertical.z_ref[:, 125], tasks.load_spec()["problems"]["vertical"]["z_wp"])
    # the course grid with the course robot is the spec's task (u_ref: m g / 2 against the spec's 2.943)
    same = tasks.flip_cost(quadrotor.model())
    np.testing.assert_array_equal(same.z_ref, tasks.flip_cost().z_ref)
    np.testing.assert_array_equal(same.Q, tasks.flip_cost().Q)
    np.testing.assert_allclose(same.u_ref, tasks.flip_cost().u_ref, rtol=1e-15)


@pytest.mark.parametrize("model, match", [
    (quadrotor.model(dt=0.03), "dt"),  # 10 s / 0.03 s is not a whole number of steps
    (ilqr.Model(quadrotor.step, quadrotor.get_linearization), "model"),
])
def test_task_on_a_grid_that_does_not_fit_raises(model, match):
    with pytest.raises(ValueError, match=match):
        tasks.flip_cost(model)


def test_solve_converges_on_the_2025_flip():
    m = quadrotor.model(**EDITION_2025)
    cost = tasks.flip_cost(m)
    z0 = np.zeros(6)
    result = ilqr.solve(z0, ocp.hover_guess(250, m), cost, model=m)
    assert result.converged
    assert result.z.shape == (6, 251) and result.u.shape == (2, 250)
    # the trajectory is the oracle's rollout of the controls with the 2025 parameters
    z = [z0]
    for n in range(250):
        z.append(oracle_step(z[-1], result.u[:, n], **full(EDITION_2025)))
    np.testing.assert_allclose(result.z, np.array(z).T, atol=1e-9)
    # the waypoint and the end are met
    wp, end = result.z[:, 125], result.z[:, 250]
    assert math.hypot(wp[0] - 1.5, wp[2] - 3.0) < 1e-3 and abs(wp[4] - np.pi) < 1e-3
    np.testing.assert_allclose(end, [3, 0, 0, 0, 2 * np.pi, 0], atol=2e-3)
    # stationary: the adjoint gradient of J along the 2025 model vanishes (relative to its hover value)
    g, _ = ilqr.cost_gradient(z0, result.u, cost, model=m)
    g0, _ = ilqr.cost_gradient(z0, ocp.hover_guess(250, m), cost, model=m)
    assert np.abs(g).max() < 1e-5 * np.abs(g0).max()
    # iLQR from hover reaches the same optimum
    other = ilqr.solve(z0, ocp.hover_guess(250, m), cost, model=m, method="ilqr")
    assert other.converged and other.cost == pytest.approx(result.cost, rel=1e-6)
    # and the same controls flown by the course robot do not do the flip
    z_course = quadrotor.rollout(z0, result.u)
    assert math.hypot(z_course[0, 125] - 1.5, z_course[2, 125] - 3.0) > 0.5


# ---------------------------------------------------------------------------
# bad parameters
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["mass", "inertia", "length", "gravity", "dt"])
@pytest.mark.parametrize("value", [-1.0, float("nan"), float("inf"), True, "0.5", None, np.array([0.5, 0.6])])
def test_bad_parameters_raise_naming_the_argument(name, value):
    with pytest.raises(ValueError, match=f"^{name} "):
        quadrotor.model(**{name: value})
    with pytest.raises(ValueError, match=f"^{name} "):
        quadrotor.QuadrotorModel(**{name: value})


@pytest.mark.parametrize("name", ["mass", "inertia", "length", "dt"])
def test_zero_is_rejected_except_for_gravity(name):
    with pytest.raises(ValueError, match=f"^{name} "):
        quadrotor.model(**{name: 0.0})
    m = quadrotor.model(gravity=0)
    np.testing.assert_array_equal(m.u_hover, [0.0, 0.0])
    np.testing.assert_array_equal(m.step(np.zeros(6), np.zeros(2)), np.zeros(6))


# ---------------------------------------------------------------------------
# rotor efficiency (a chipped propeller)
# ---------------------------------------------------------------------------
def test_efficiency_scales_each_rotor_in_every_function():
    rng = np.random.default_rng(3)
    z, u, lam = rng.normal(size=(6, 7)), 1.0 + np.abs(rng.normal(size=(2, 7))), rng.normal(size=(7, 6))
    weak = quadrotor.model(efficiency=(0.9, 0.7))
    ideal = quadrotor.model()
    delivered = u * np.array([[0.9], [0.7]])  # oracle: an ideal robot given the thrusts the rotors deliver
    np.testing.assert_array_equal(weak.step_batch(z, u), ideal.step_batch(z, delivered))
    np.testing.assert_array_equal(weak.step(z[:, 0], u[:, 0]), ideal.step(z[:, 0], delivered[:, 0]))
    A, B = weak.linearize(z, u)
    h = 1e-6
    for j in range(2):
        du = np.zeros_like(u)
        du[j] = h
        fd = (weak.step_batch(z, u + du) - weak.step_batch(z, u - du)) / (2 * h)
        np.testing.assert_allclose(B[:, :, j], fd.T, atol=1e-8)
    np.testing.assert_allclose(A, ideal.linearize(z, delivered)[0])
    Fuz = weak.second_order(z, u, lam)[1]
    dz = np.zeros_like(z)
    dz[4] = h
    lamB = lambda zz: np.einsum("ni,nij->nj", lam, weak.linearize(zz, u)[1])  # noqa: E731
    np.testing.assert_allclose(Fuz[:, :, 4], (lamB(z + dz) - lamB(z - dz)) / (2 * h), atol=1e-8)
    hover = weak.u_hover
    np.testing.assert_allclose(weak.step(np.zeros(6), hover), np.zeros(6), atol=1e-15)


@pytest.mark.parametrize("efficiency", [(1.0,), (1.0, 0.0), (1.0, -0.5), "ab", None])
def test_bad_efficiency_raises_naming_it(efficiency):
    with pytest.raises(ValueError, match="efficiency"):
        quadrotor.model(efficiency=efficiency)
