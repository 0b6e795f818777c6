"""The real-time MPC controller (``mpc.mpc_controller``, real-time iteration on a fixed window).

Oracles: the principle of optimality (a window that ends with the reference's
cost-to-go is solved by the reference itself), the reference flown without
pushes, the bounds checked on every returned control, a hand-built plant for
the model parameters, and the serial study for the process pool.  Real time
is measured by ``benchmarks/robustness.py``, never asserted here.
"""
from __future__ import annotations

import functools
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

import ilqr
import quadrotor
from planar_quadrotor import mpc, ocp, realtime, study
import realtime_oracle
from realtime_oracle import WindowStep, check_terms

INF = np.inf
GROUND = np.array([-INF, -INF, 0.0, -INF, -INF, -INF])
LIMITS = {"u_min": 0.0, "u_max": 10.0, "z_min": GROUND}
COARSE = quadrotor.model(dt=0.04)  # the flip on a 250-step grid: fast tests


@pytest.fixture(scope="module")
def coarse_flip():
    cost = ilqr.flip_cost(COARSE)
    return cost, mpc.reference_plan(cost, model=COARSE, **LIMITS)


def make(cost, ref, **options):
    return mpc.mpc_controller(cost, reference=ref, model=COARSE, **LIMITS, **options)


def fly(controller, seed=None, plant=COARSE, z0=None, steps=250):
    return quadrotor.simulate(np.zeros(6) if z0 is None else z0, controller, steps, disturbance=seed is not None,
                              seed=seed, plant=plant)


def test_a_window_ending_with_the_cost_to_go_is_solved_by_the_reference():
    # reserve 0: the reference solves the controller's own (barrier) problem, so by the principle of
    # optimality a Newton step on any window of it, ended by the reference's cost-to-go, stays put
    cost = ilqr.flip_cost(COARSE)
    ref = mpc.reference_plan(cost, model=COARSE, settings=mpc.RealTimeSettings(reserve=0.0), **LIMITS)
    ctrl = make(cost, ref, horizon_length=20)
    window = WindowStep(ocp.Problem(COARSE, cost, np.zeros(6)), ctrl.constraints)
    for i in (0, 60, 124, 200, 240):
        stop = min(i + 20, 250)
        Z, U = window.step(i, ref.z[:, i:stop + 1].T.copy(), ref.u[:, i:stop].T.copy(), ctrl.terminal(stop))
        assert np.abs(U - ref.u[:, i:stop].T).max() < 1e-6, i
        assert np.abs(Z - ref.z[:, i:stop + 1].T).max() < 1e-6, i
    # and the full-horizon step from it: the reference is converged
    Z, U = window.step(0, ref.z.T.copy(), ref.u.T.copy(), ctrl.terminal(250))
    assert np.abs(U - ref.u.T).max() < 1e-6


def test_without_pushes_the_controller_flies_its_reference():
    cost = ilqr.flip_cost(COARSE)
    ref = mpc.reference_plan(cost, model=COARSE, settings=mpc.RealTimeSettings(reserve=0.0), **LIMITS)
    t, z, u = fly(make(cost, ref))
    np.testing.assert_allclose(z, ref.z, atol=1e-5)
    np.testing.assert_allclose(u, ref.u, atol=1e-5)
    # the reference is a flip inside the limits that meets the task
    assert np.hypot(z[0, 250] - 3, z[2, 250]) < 0.05 and abs(z[4, 250] - 2 * np.pi) < 0.05


def test_every_control_lies_strictly_inside_the_limits(coarse_flip):
    cost, ref = coarse_flip
    for seed in range(3):
        t, z, u = fly(make(cost, ref), seed)
        assert np.isfinite(u).all()
        assert u.min() > 0.0 and u.max() < 10.0
        assert u.max() > 9.0 or u.min() < 0.5  # the limits matter on this task


def test_a_push_into_the_ground_is_answered_with_full_thrust_not_an_error(coarse_flip):
    cost, ref = coarse_flip
    # 2 cm above the ground, falling at 3 m/s: the ground cannot be avoided
    z0 = np.array([0.0, 0.0, 0.02, -3.0, 0.0, 0.0])
    ctrl = make(cost, ref)
    t, z, u = fly(ctrl, z0=z0, steps=60)
    assert np.isfinite(z).all() and np.isfinite(u).all()
    assert u.min() > 0.0 and u.max() < 10.0
    assert u[:, 0].sum() > 2.5 * quadrotor.U_HOVER.sum()  # at once, far more than hover thrust
    assert z[2].min() < 0.0  # the soft bound was crossed ...
    assert z[2, -1] > -0.01 and z[2].min() > -0.5  # ... and the robot is pulled back up


def test_runs_are_reproducible_by_seed(coarse_flip):
    cost, ref = coarse_flip
    a = fly(make(cost, ref), seed=7)
    b = fly(make(cost, ref), seed=7)
    c = fly(make(cost, ref), seed=8)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[1], c[1])


def test_the_controllers_model_is_the_one_it_plans_with():
    heavy = quadrotor.model(mass=0.66, inertia=0.18, dt=0.04)
    cost = ilqr.flip_cost(heavy)
    ref = mpc.reference_plan(cost, model=heavy, settings=mpc.RealTimeSettings(reserve=0.0), **LIMITS)
    # the reference is a rollout of the heavy robot (a hand-written Euler step with its parameters)
    z = np.zeros(6)
    for n in range(250):
        u1, u2 = ref.u[:, n]
        x, vx, y, vy, th, om = z
        z = np.array([x + 0.04 * vx, vx - 0.04 * (u1 + u2) / 0.66 * np.sin(th), y + 0.04 * vy,
                      vy + 0.04 * ((u1 + u2) / 0.66 * np.cos(th) - 9.81), th + 0.04 * om,
                      om + 0.04 * 0.2 * (u1 - u2) / 0.18])
        np.testing.assert_allclose(ref.z[:, n + 1], z, atol=1e-9)
    # flown on the heavy plant, the heavy controller follows its reference; the light one does not
    t, z_heavy, _ = quadrotor.simulate(np.zeros(6), mpc.mpc_controller(cost, reference=ref, model=heavy, **LIMITS),
                                      250, plant=heavy)
    np.testing.assert_allclose(z_heavy, ref.z, atol=1e-5)
    light_ref = mpc.reference_plan(ilqr.flip_cost(COARSE), model=COARSE, settings=mpc.RealTimeSettings(reserve=0.0),
                                   **LIMITS)
    t, z_light, _ = quadrotor.simulate(np.zeros(6), make(ilqr.flip_cost(COARSE), light_ref), 250, plant=heavy)
    assert np.abs(z_light - ref.z).max() > 1e-2


def test_a_process_pool_gives_the_serial_study(coarse_flip):
    cost, ref = coarse_flip
    factory = functools.partial(mpc.mpc_controller, cost, reference=ref, model=COARSE, **LIMITS)
    checks = study.task_checks(cost)
    serial = study.robustness_study(factory, [0, 1, 2], checks, plant=COARSE, horizon_length=250)
    with ProcessPoolExecutor(2) as pool:
        pooled = study.robustness_study(factory, [0, 1, 2], checks, plant=COARSE, horizon_length=250,
                                        executor=pool)
    np.testing.assert_array_equal(serial.success, pooled.success)
    np.testing.assert_array_equal(serial.lowest_altitude, pooled.lowest_altitude)
    for name in serial.errors:
        for metric in serial.errors[name]:
            np.testing.assert_array_equal(serial.errors[name][metric], pooled.errors[name][metric])


def test_reference_time_and_pickling(coarse_flip):
    import pickle

    cost, ref = coarse_flip
    assert ref.seconds > 0
    again = pickle.loads(pickle.dumps(ref))
    np.testing.assert_array_equal(again.u, ref.u)
    assert ref.u.min() > 0.0 and ref.u.max() < 10.0


@pytest.mark.parametrize("kwargs, name", [
    ({"horizon_length": 0}, "horizon_length"), ({"horizon_length": 2.5}, "horizon_length"),
    ({"u_min": 5.0, "u_max": 1.0}, "u_min"), ({"z_min": np.zeros(5)}, "z_min"),
    ({"reference": "plan"}, "reference"), ({"measurement_std": -1.0}, "measurement_std"),
    ({"delay_steps": -1}, "delay_steps"), ({"settings": {"iterations": 5}}, "settings"),
])
def test_bad_arguments_are_named(coarse_flip, kwargs, name):
    cost, ref = coarse_flip
    options = {"reference": ref, "model": COARSE} | kwargs
    with pytest.raises(ValueError, match=name):
        mpc.mpc_controller(cost, **options)


@pytest.mark.parametrize("kwargs, name", [
    ({"iterations": 0}, "iterations"), ({"iterations": 2.5}, "iterations"), ({"push_iterations": 0}, "push_iterations"),
    ({"push_calls": -1}, "push_calls"), ({"barrier_weight": -1.0}, "barrier_weight"),
    ({"soft_weight": 0.0}, "soft_weight"), ({"relaxation": np.nan}, "relaxation"), ({"check_weight": 0.0}, "check_weight"),
    ({"check_margin": 1.5}, "check_margin"), ({"check_relaxation": "x"}, "check_relaxation"),
    ({"reserve": 1.0}, "reserve"), ({"adapt": "yes"}, "adapt"), ({"step_tolerance": -1e-4}, "step_tolerance"),
    ({"step_tolerance": np.inf}, "step_tolerance"),
])
def test_bad_settings_are_named(kwargs, name):
    with pytest.raises(ValueError, match=name):
        mpc.RealTimeSettings(**kwargs)
    with pytest.raises(ValueError, match=name):
        mpc.DEFAULT_SETTINGS.replace(**kwargs)
    with pytest.raises(TypeError, match="iteration"):
        mpc.RealTimeSettings(iteration=3)


def test_the_settings_are_the_measured_defaults_and_reach_the_controller(coarse_flip):
    s = mpc.RealTimeSettings()
    assert (s.iterations, s.push_iterations, s.push_calls, s.step_tolerance, s.barrier_weight, s.soft_weight,
            s.relaxation, s.check_weight, s.check_margin, s.check_relaxation, s.adapt, s.reserve) == \
        (3, 10, 10, 1e-4, 1e-2, 0.3, 0.01, 10.0, 0.9, 0.05, True, 0.3)
    cost, ref = coarse_flip
    ctrl = make(cost, ref, settings=s.replace(iterations=2, push_calls=0, step_tolerance=0.0))
    fly(ctrl)
    assert set(ctrl.newton_steps) == {2} and ctrl.settings.iterations == 2


def test_a_call_stops_its_newton_steps_once_a_step_changes_no_thrust_by_the_tolerance(coarse_flip):
    # the same pushed flight with every step taken and with the default tolerance (1e-4 N): the calls that
    # stop early are those whose last full step was under it, so the thrusts differ by far less than 1e-4 N
    # per call (the closed loop carries the differences, damped); the compiled call and the oracle agree
    # on every call's count (the oracle's own count, from its own steps)
    cost, ref = coarse_flip
    every = make(cost, ref, settings=mpc.RealTimeSettings(step_tolerance=0.0))
    early = make(cost, ref)
    _, z_every, u_every = fly(every, seed=3)
    _, z_early, u_early = fly(early, seed=3)
    steps = np.array(early.newton_steps)
    assert set(every.newton_steps) <= {3, 10} and steps.min() == 1 and steps.mean() < 2.9
    assert np.abs(u_early - u_every).max() < 1e-3
    assert np.abs(z_early - z_every).max() < 1e-4
    oracle, _ = realtime_oracle.controllers(cost, reference=ref, model=COARSE, **LIMITS)  # early's case
    fly(oracle, seed=3)
    assert oracle.newton_steps == early.newton_steps


def test_bad_calls_are_named(coarse_flip):
    cost, ref = coarse_flip
    with pytest.raises(ValueError, match="cost"):
        mpc.mpc_controller(ilqr.QuadraticCost(np.zeros(6), np.eye(6), quadrotor.U_HOVER, np.eye(2)))
    ctrl = make(cost, ref)
    for i in (-1, 250, 1.0, True):
        with pytest.raises(ValueError, match="^i "):
            ctrl(np.zeros(6), i)
    with pytest.raises(ValueError, match="^z "):
        ctrl(np.zeros(5), 0)


def test_the_filter_learns_the_heavier_plant_in_flight(coarse_flip):
    # the disturbance states of the filter are the plant's mass and inertia (as factors): with exact
    # measurements they converge to 1/1.1 and 1/1.2, and the controller predicts with that robot
    cost, ref = coarse_flip
    heavy = quadrotor.model(mass=0.66, inertia=0.18, dt=0.04)
    runs = {}
    for adapt in (False, True):
        ctrl = make(cost, ref, settings=mpc.RealTimeSettings(adapt=adapt))
        runs[adapt] = (ctrl, quadrotor.simulate(np.zeros(6), ctrl, 250, plant=heavy))
    learned = runs[True][0]
    np.testing.assert_allclose(learned.disturbances[:, -1], [1 / 1.1, 1 / 1.2, 1.0], rtol=1e-3)
    assert learned.prediction_model.mass == pytest.approx(0.66, rel=1e-3)
    assert learned.prediction_model.inertia == pytest.approx(0.18, rel=1e-2)
    assert runs[False][0].disturbances.shape == (0, 250)  # nothing to learn without adapt
    waypoint = {a: runs[a][1][1][[0, 2, 4], 125] - [1.5, 3.0, np.pi] for a in runs}
    assert np.hypot(*waypoint[True][:2]) < 0.5 * np.hypot(*waypoint[False][:2]), waypoint
    assert cost.total(runs[True][1][1], runs[True][1][2]) < cost.total(runs[False][1][1], runs[False][1][2])
    # on the model itself the factors stay 1
    ctrl = make(cost, ref)
    fly(ctrl)
    np.testing.assert_allclose(ctrl.disturbances[:, -1], 1.0, atol=1e-9)


def test_a_reference_set_in_flight_is_the_one_tracked(coarse_flip):
    # set before the first call, the new reference gives the flight of a controller built with it, bit
    # for bit; set in flight (re-planned with the learned model), the windows end with its cost-to-go
    cost, ref = coarse_flip
    heavy = quadrotor.model(mass=0.66, inertia=0.18, dt=0.04)
    other = mpc.reference_plan(ilqr.flip_cost(heavy), **LIMITS)  # the task laid out for that robot
    built, swapped = make(cost, other), make(cost, ref)
    swapped.set_reference(other)
    assert swapped.reference is other
    for a, b in zip(fly(built, seed=3, plant=heavy), fly(swapped, seed=3, plant=heavy)):
        np.testing.assert_array_equal(a, b)
    ctrl = make(cost, ref)
    quadrotor.simulate(np.zeros(6), ctrl, 40, plant=heavy)
    learned = cost.for_model(ctrl.prediction_model)  # this task, on the robot learned in flight
    assert learned.model == ctrl.prediction_model and cost.model == COARSE
    np.testing.assert_array_equal(learned.u_ref, cost.u_ref)  # the task's control reference, not the new hover
    replanned = mpc.reference_plan(learned, **LIMITS)
    ctrl.set_reference(replanned)
    H, z_t, g_t = ctrl.terminal(100)
    np.testing.assert_array_equal(H, 2 * replanned.P[100])
    np.testing.assert_array_equal(z_t, replanned.z[:, 100])
    np.testing.assert_array_equal(ctrl.terminal(250)[0], make(cost, ref).terminal(250)[0])  # the task's end term
    # a reference of another task, or not finite, is refused and changes nothing
    short = ref._replace(u=ref.u[:, :-1])
    with pytest.raises(ValueError, match="reference.u must be an array of shape"):
        ctrl.set_reference(short)
    with pytest.raises(ValueError, match="reference.P has a number that is not finite"):
        ctrl.set_reference(ref._replace(P=np.full_like(ref.P, np.nan)))
    np.testing.assert_array_equal(ctrl.terminal(100)[0], 2 * replanned.P[100])


def test_a_weakened_rotor_is_learned_not_told(coarse_flip):
    cost, ref = coarse_flip
    ctrl = make(cost, ref)
    fault = quadrotor.RotorFault(rotor=2, efficiency=0.8, time=3.0)
    t, z, u = quadrotor.simulate(np.zeros(6), ctrl, 250, plant=COARSE, fault=fault)
    k_2 = ctrl.disturbances[2]
    assert abs(k_2[70] - 1.0) < 1e-6  # before the fault (t = 2.8 s)
    assert abs(k_2[-1] - 0.8) < 0.01  # rotor 2 gives 80 % of its command
    assert u.min() > 0.0 and u.max() < 10.0 and z[2].min() > -0.05


NOISE = np.array([0.002, 0.05, 0.002, 0.05, 0.005, 0.05])


def test_noisy_delayed_measurements_are_filtered_and_predicted(coarse_flip):
    cost, ref = coarse_flip
    ctrl = make(cost, ref, measurement_std=NOISE, delay_steps=1)
    sim = quadrotor.simulate(np.zeros(6), ctrl, 250, disturbance=True, seed=2, plant=COARSE, measurement_std=NOISE,
                             delay_steps=1)
    assert sim.u.min() > 0.0 and sim.u.max() < 10.0 and sim.z[2].min() > -0.05
    error = ctrl.estimates - sim.z[:, :-1]
    # the estimate is better than the measurement on every component, and inside its own 3-sigma band
    assert np.all(np.sqrt((error**2).mean(axis=1)) < np.sqrt(((sim.measurements - sim.z[:, :-1])**2).mean(axis=1)))
    inside = np.abs(error) <= 3 * ctrl.estimate_std
    assert inside.mean() > 0.95
    np.testing.assert_array_equal(sim.u[:, 1:], sim.commanded[:, :-1])  # the plant applied them a step late


def test_with_a_delay_and_no_pushes_the_flight_is_the_undelayed_one(coarse_flip):
    # oracle: the undelayed controller, first called at step `delay` after `delay` steps of hover (what
    # the delayed plant gets before the first control arrives); the delayed controller predicts through
    # the controls it sent, so from then on it must fly the same flight
    cost, ref = coarse_flip
    for delay in (1, 3):
        plain = make(cost, ref)
        hover_first = lambda z, i: COARSE.u_hover if i < delay else plain(z, i)  # noqa: E731
        expected = quadrotor.simulate(np.zeros(6), hover_first, 250, plant=COARSE)
        delayed = quadrotor.simulate(np.zeros(6), make(cost, ref, delay_steps=delay), 250, plant=COARSE,
                                     delay_steps=delay)
        np.testing.assert_allclose(delayed.z, expected.z, rtol=0, atol=1e-8)
        np.testing.assert_allclose(delayed.u, expected.u, rtol=0, atol=1e-8)


def test_dropped_measurements_leave_the_flight_going(coarse_flip):
    cost, ref = coarse_flip
    ctrl = make(cost, ref, measurement_std=NOISE)
    rng = np.random.default_rng(0)

    def with_dropouts(y, i):
        y = y.copy()
        if 105 <= i < 113:
            y[:] = np.nan  # eight frames lost, between two pushes
        elif rng.uniform() < 0.1:
            y[rng.integers(0, 6)] = np.nan  # a component missing now and then
        return ctrl(y, i)

    sim = quadrotor.simulate(np.zeros(6), with_dropouts, 250, disturbance=True, seed=1, plant=COARSE,
                             measurement_std=NOISE)
    assert np.isfinite(sim.z).all() and sim.z[2].min() > -0.05
    assert np.abs(ctrl.estimates[:, 105:113] - sim.z[:, 105:113]).max() < 0.2
    assert (ctrl.estimate_std[:, 112] > ctrl.estimate_std[:, 104]).all()  # less certain after the blackout
    exact = make(cost, ref)
    with pytest.raises(ValueError, match="^z "):  # exact measurements: a NaN state is an error, as before
        exact(np.full(6, np.nan), 0)


def relaxed_log_value(s, delta):
    """The relaxed barrier, written out: -log s above delta, its quadratic continuation below."""
    return -np.log(s) if s >= delta else -np.log(delta) + 1.5 + (s * s - 4 * delta * s) / (2 * delta * delta)


@pytest.mark.parametrize("offset", [(0.02, 0.0, -0.03, 0.01, 0.02, -0.01), (0.2, 0.05, 0.1, -0.3, 0.15, 0.2)])
def test_the_check_barrier_has_the_derivatives_of_its_value(offset):
    # inside the box and outside (the quadratic continuation): central differences of the value
    check = study.SuccessCheck("final", 250, np.array([3.0, 0, 0, 0, 2 * np.pi, 0]), 0.1, 0.1, 0.1)
    barrier = mpc.CheckBarrier(check, weight=10.0, margin=0.9, delta=0.05, n=6)

    def value(z):
        e = z - check.target
        total = relaxed_log_value(1 - (e[0] ** 2 + e[2] ** 2) / 0.09**2, 0.05)
        for j in (4, 1, 3, 5):
            total += relaxed_log_value(1 - e[j] / 0.09, 0.05) + relaxed_log_value(1 + e[j] / 0.09, 0.05)
        return 10.0 * total

    z = check.target + np.array(offset)
    g, H = check_terms(barrier, z)
    h, eye = 1e-6, np.eye(6)
    np.testing.assert_allclose(g, [(value(z + h * e) - value(z - h * e)) / (2 * h) for e in eye], rtol=1e-5, atol=1e-4)
    fd = np.array([(check_terms(barrier, z + h * e)[0] - check_terms(barrier, z - h * e)[0]) / (2 * h)
                   for e in eye])
    np.testing.assert_allclose(H, fd, rtol=1e-5, atol=1e-3)
    assert np.linalg.eigvalsh(H).min() >= -1e-9  # convex


@pytest.mark.slow
def test_after_a_detected_push_the_calls_take_the_boosted_newton_steps(coarse_flip):
    # every step taken (step_tolerance 0): the schedule itself; by default a call may stop sooner, never later
    cost, ref = coarse_flip
    checks = study.task_checks(cost)
    every = mpc.RealTimeSettings(step_tolerance=0.0)
    ctrl = make(cost, ref, checks=checks, settings=every)
    fly(ctrl, seed=3)
    steps = np.array(ctrl.newton_steps)
    assert ctrl.filter.pushes >= 3 and len(steps) == 250
    boosted = np.flatnonzero(steps == 10)
    assert set(steps.tolist()) == {3, 10} and boosted.size >= 10
    # pushes act after the steps i % 25 == 0: the boosted calls are the ten calls from the next one on
    assert all((i - 1) % 25 < 10 for i in boosted), boosted
    quiet = make(cost, ref, checks=checks, settings=every.replace(push_calls=0))
    fly(quiet, seed=3)
    assert set(quiet.newton_steps) == {3}
    default = make(cost, ref, checks=checks)
    fly(default, seed=3)
    sooner = np.array(default.newton_steps)
    assert sooner.min() >= 1 and all((i - 1) % 25 < 10 for i in np.flatnonzero(sooner > 3))
    assert sooner.max() == 10 and sooner.sum() < steps.sum()


def test_the_check_barrier_brings_a_late_push_into_the_box():
    # the full flip, seed 17 (one of the stored study's failures whose last push any controller could still
    # correct): the quadratic cost alone lands outside the final check's tolerances, with the boxes inside
    cost = ilqr.flip_cost()
    ref = mpc.reference_plan(cost, **LIMITS)
    checks = study.task_checks(cost)
    passed = {}
    for label, options in (("plain", {}), ("box", {"checks": checks})):
        z = quadrotor.simulate(np.zeros(6), mpc.mpc_controller(cost, reference=ref, **LIMITS, **options), 1000,
                               disturbance=True, seed=17).z
        passed[label] = all(c.evaluate(z)[1] for c in checks)
    assert passed == {"plain": False, "box": True}


def test_a_given_reference_is_checked_by_what_it_holds(coarse_flip):
    cost, ref = coarse_flip
    plain = type("Plan", (), dict(ref._asdict()))()  # the same arrays in another class (a copy pickled elsewhere)
    controller = mpc.mpc_controller(cost, reference=plain, model=COARSE, **LIMITS)
    np.testing.assert_array_equal(controller(np.zeros(6), 0), make(cost, ref)(np.zeros(6), 0))
    with pytest.raises(ValueError, match="reference.K must be an array of shape"):
        mpc.mpc_controller(cost, reference=ref._replace(K=ref.K[:-1]), model=COARSE, **LIMITS)
    with pytest.raises(ValueError, match="reference.z has a number that is not finite"):
        mpc.mpc_controller(cost, reference=ref._replace(z=np.full_like(ref.z, np.inf)), model=COARSE, **LIMITS)


def test_a_task_made_for_another_model_on_purpose():
    cost = ilqr.flip_cost(COARSE)
    heavy = quadrotor.model(mass=0.66, inertia=0.18, dt=0.04)
    with pytest.raises(ValueError, match="not the model the cost was made for"):
        mpc.reference_plan(cost, model=heavy, **LIMITS)
    moved = cost.for_model(heavy)
    assert moved.model is heavy and moved.horizon_length == cost.horizon_length
    for name in ("z_ref", "Q", "u_ref", "R", "Q_N"):
        np.testing.assert_array_equal(getattr(moved, name), getattr(cost, name))
    with pytest.raises(ValueError, match="laid on a 0.04 s grid"):
        cost.for_model(quadrotor.model())  # 0.01 s steps: the plan would last 2.5 s
    with pytest.raises(ValueError, match="laid on a 0.01 s grid"):
        ilqr.flip_cost().for_model(COARSE)
    assert ilqr.flip_cost().for_model(quadrotor.model(mass=0.7)).model.dt == 0.01


def test_a_measurement_of_any_memory_layout_flies_on_the_one_compiled_kernel(coarse_flip):
    # a strided view (a recorded flight's z[:, i]) or a read-only array would be another array type
    # for Numba: the controller's kernel compiled once more, mid-flight, on a cold cache for seconds
    cost, ref = coarse_flip
    recorded = fly(make(cost, ref), steps=30)[1]
    kinds = {"a strided view": lambda i: recorded[:, i], "a list": lambda i: list(recorded[:, i])}

    def read_only(i):
        y = recorded[:, i].copy()
        y.flags.writeable = False
        return y
    kinds["read-only"] = read_only
    controller = make(cost, ref)
    want = [controller(recorded[:, i].copy(), i) for i in range(30)]
    compiled = len(realtime._controller_call.signatures)
    for kind, measurement in kinds.items():
        controller = make(cost, ref)
        got = [controller(measurement(i), i) for i in range(30)]
        np.testing.assert_array_equal(got, want, err_msg=kind)
    assert len(realtime._controller_call.signatures) == compiled


def test_a_measurement_is_checked_on_every_call(coarse_flip):
    cost, ref = coarse_flip
    exact, noisy = make(cost, ref), make(cost, ref, measurement_std=0.01)
    for controller in (exact, noisy):
        with pytest.raises(ValueError, match=r"z must .*shape \(6,\)"):
            controller(np.zeros(5), 0)
        with pytest.raises(ValueError, match="z must"):
            controller("hover", 0)
        with pytest.raises(ValueError, match="z must|NaN or inf"):
            controller([0.0, 0.0, np.inf, 0.0, 0.0, 0.0], 0)
    with pytest.raises(TypeError, match="array of numbers"):  # a wrong kind is a TypeError as well
        exact("hover", 0)
    with pytest.raises(ValueError, match="z contains NaN or inf"):  # exact: nothing may be missing
        exact([0.0, np.nan, 0.0, 0.0, 0.0, 0.0], 0)
    assert np.isfinite(noisy([0.0, np.nan, 0.0, 0.0, 0.0, 0.0], 0)).all()  # noisy: NaN is a missing component
    assert np.isfinite(exact(np.full(6, 1e200), 0)).all()  # finite, however large: flown (the fallback law)


def test_every_configuration_flies_on_the_one_compiled_kernel(coarse_flip):
    # the kernel data have one type whatever the options (numbers as floats, counts as ints, absent parts
    # as empty or zero arrays): another type would compile the controller again, seconds on a cold cache
    cost, ref = coarse_flip
    make(cost, ref)(np.zeros(6), 0)
    compiled = set(realtime._controller_call.signatures)
    options = [{}, {"measurement_std": 0.01, "delay_steps": 2}, {"checks": study.task_checks(cost)},
               {"settings": mpc.RealTimeSettings(adapt=False)}, {"horizon_length": 7}]
    for option in options:
        make(cost, ref, **option)(np.zeros(6), 0)
    mpc.mpc_controller(cost, reference=ref, model=COARSE)(np.zeros(6), 0)  # no constraints at all
    mpc.mpc_controller(cost, reference=ref, model=COARSE, u_min=0, u_max=10)(np.zeros(6), 0)  # int bounds
    assert set(realtime._controller_call.signatures) == compiled
    declared = type("Declared", (), {"quadrotor_parameters": (1, 1, 1, 10, 1, (1, 1))})()  # ints, by protocol
    assert all(type(x) is float for x in realtime.model_parameters(declared))
