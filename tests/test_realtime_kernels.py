"""The compiled real-time controller (``planar_quadrotor.realtime``) against its NumPy oracle.

Oracles: every kernel against the NumPy code it stands for (the window's stage QP is
``tests/test_trajectory_kernels.py``'s; ``realtime_oracle.constraint_terms``, ``check_terms``,
``numpy_model.largest_step``, ``WindowStep.step``, the reference's polish, the filter's ``predict``, ``update`` and ``forecast_through``,
``kkt.RiccatiKKT``) on random data, to 1e-12 (relative where the numbers are large); and the
compiled controller against ``realtime_oracle.RealTimeController`` (the readable NumPy controller,
``tests/realtime_oracle.py``) on every seed of a range of recorded flights: the same outcome, and
thrusts, states and estimates to 1e-9 or to the flight's own sensitivity to a last-bit change
(see the flights' section).  No timing here: that is ``benchmarks/realtime.py``.
"""
from __future__ import annotations

import pickle

import numpy as np
import pytest

import ilqr
import quadrotor
from planar_quadrotor import estimator, kkt, mpc, ocp, realtime, study
from numpy_model import largest_step
from realtime_oracle import WindowStep, check_terms, constraint_terms, controllers, from_python, polish

INF = np.inf
GROUND = np.array([-INF, -INF, 0.0, -INF, -INF, -INF])
LIMITS = {"u_min": 0.0, "u_max": 10.0, "z_min": GROUND}
COARSE = quadrotor.model(dt=0.04)
NOISE = np.array([0.002, 0.05, 0.002, 0.05, 0.005, 0.05])
HEAVY = quadrotor.model(mass=0.66, inertia=0.18)
ROBOT_2025 = quadrotor.model(mass=0.45, inertia=0.09, length=0.14, dt=0.04)


def close(a, b, tol=1e-12):
    """``a`` equals ``b`` to ``tol``, relative where ``|b| > 1``."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape
    np.testing.assert_array_less(np.abs(a - b), tol * np.maximum(1.0, np.abs(b)) + 1e-300)


def params_of(model):
    return realtime.model_parameters(model)


# the kernels that only kernels call, called from here through a compiled caller
constraint_kernel, check_kernel, fraction_to_boundary, window_step, filter_predict, filter_update, \
    filter_forecast = (from_python(k) for k in (realtime.constraint_terms, realtime.check_terms,
                                                realtime.fraction_to_boundary, realtime.window_step,
                                                realtime.filter_predict, realtime.filter_update,
                                                realtime.filter_forecast))


def random_model(rng):
    return quadrotor.model(mass=rng.uniform(0.3, 1.0), inertia=rng.uniform(0.05, 0.3), length=rng.uniform(0.1, 0.3),
                           dt=rng.choice([0.01, 0.04]), efficiency=(rng.uniform(0.7, 1.0), rng.uniform(0.7, 1.0)))


@pytest.fixture(scope="module")
def coarse():
    """The flip on the 250-step grid, its reference and a compiled controller (its workspaces)."""
    cost = ilqr.flip_cost(COARSE)
    ref = mpc.reference_plan(cost, model=COARSE, **LIMITS)
    ctrl = mpc.mpc_controller(cost, model=COARSE, reference=ref, checks=study.task_checks(cost), **LIMITS)
    assert isinstance(ctrl, realtime.RealTimeController)
    return cost, ref, ctrl


# ---------------------------------------------------------------------------
# the window problem
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(4))
def test_constraint_terms_are_the_constraints(seed):
    rng = np.random.default_rng(seed)
    N, L = 60, int(rng.integers(1, 40))
    start = int(rng.integers(0, N - L))
    z_min = np.where(rng.uniform(size=(6, N + 1)) < 0.5, -INF, rng.normal(size=(6, N + 1)) - 1)
    z_max = np.where(rng.uniform(size=(6, N + 1)) < 0.5, INF, rng.normal(size=(6, N + 1)) + 1)
    u_min, u_max = np.zeros((2, N)), np.full((2, N), 10.0)
    c = mpc.Constraints(u_min, u_max, z_min, z_max, 1e-2, 0.3, 0.01)
    U = rng.uniform(0.01, 9.99, size=(L, 2))
    Z = rng.normal(size=(L + 1, 6)) * 1.5  # some states outside their bounds: the quadratic continuation
    g_u, h_u, g_z, h_z = constraint_terms(c, start, U, Z[1:])
    work = realtime.workspace(L, 6, 2)
    constraint_kernel(start, L, U, Z, realtime.bound_arrays(c, N, 6, 2), work)
    for got, want in ((work.g_u, g_u), (work.h_u, h_u), (work.g_z, g_z), (work.h_z, h_z)):
        close(got, want)


@pytest.mark.parametrize("velocity_tol", [None, 0.1])
@pytest.mark.parametrize("scale", [0.02, 0.3])  # inside the box, and outside (the quadratic continuation)
def test_check_terms_are_the_check_barriers(velocity_tol, scale):
    rng = np.random.default_rng(int(100 * scale) + (velocity_tol is None))
    check = study.SuccessCheck("final", 250, np.array([3.0, 0, 0, 0, 2 * np.pi, 0]), 0.1, 0.1, velocity_tol)
    barrier = mpc.CheckBarrier(check, weight=10.0, margin=0.9, delta=0.05, n=6)
    other = mpc.CheckBarrier(study.SuccessCheck("waypoint", 125, np.zeros(6), 0.2, 0.3, None), 1.0, 0.5, 0.1, 6)
    checks, work = realtime.check_arrays([other, barrier], 6), realtime.workspace(1, 6, 2)
    for _ in range(5):
        z = check.target + scale * rng.normal(size=6)
        check_kernel(z, checks, 1, work)  # the second check's row
        g_want, H_want = check_terms(barrier, z)
        close(work.g_check, g_want)
        close(work.H_check, H_want)


@pytest.mark.parametrize("seed", range(4))
def test_fraction_to_boundary_is_two_largest_steps(seed):
    rng = np.random.default_rng(seed)
    N, L = 50, int(rng.integers(1, 30))
    start = int(rng.integers(0, N - L))
    lo, hi = np.zeros((N, 2)), np.full((N, 2), 10.0)
    U = rng.uniform(0.1, 9.9, size=(L, 2))
    dU = rng.normal(size=(L, 2)) * rng.choice([0.1, 10.0])
    want = min(largest_step(U - lo[start:start + L], dU, 0.995), largest_step(hi[start:start + L] - U, -dU, 0.995))
    bounds = realtime.bound_arrays(mpc.Constraints(lo.T, hi.T, None, None, 1e-2, 0.3, 0.01), N, 6, 2)
    assert fraction_to_boundary(start, L, U, dU, bounds, 0.995) == pytest.approx(want, rel=1e-14)


@pytest.mark.parametrize("j", [1, 60, 124, 170, 240])
def test_window_step_is_the_python_step(coarse, j):
    cost, ref, ctrl = coarse
    rng = np.random.default_rng(j)
    N = cost.horizon_length
    stop = min(j + 100, N)
    L = stop - j
    model = quadrotor.model(0.62, 0.14, 0.2, 9.81, 0.04, (1.0, 0.93))
    Z = ref.z[:, j:stop + 1].T + 0.02 * rng.normal(size=(L + 1, 6))
    U = ref.u[:, j:stop].T.copy()
    oracle = WindowStep(ocp.Problem(COARSE, cost, np.zeros(6)), ctrl.constraints, checks=ctrl.checks)
    Z_want, U_want = oracle.step(j, Z.copy(), U.copy(), ctrl.terminal(stop), model)
    data = ctrl.kernel_data()
    Zw, Uw = np.zeros((101, 6)), np.zeros((100, 2))
    Zw[:L + 1], Uw[:L] = Z, U
    assert window_step(j, L, Zw, Uw, params_of(model), data["problem"], data["work"])
    close(Zw[:L + 1], Z_want, 1e-11)
    close(Uw[:L], U_want, 1e-11)


def test_the_kkt_kernels_into_workspaces_are_the_riccati_solve():
    rng = np.random.default_rng(5)
    N, n, m = 40, 6, 2
    s = n + m
    M = rng.normal(size=(N + 1, s, s))
    H = np.einsum("kij,klj->kil", M, M) + np.eye(s)
    AB = rng.normal(size=(N, n, s)) * (rng.uniform(size=(N, n, s)) < 0.4)  # sparse, as the quadrotor's
    D, G, c = rng.uniform(size=(N + 1, s)), rng.normal(size=(N + 1, s)), rng.normal(size=(N, n))
    W_want, lam_want = kkt.RiccatiKKT(N, n, m).solve(H, AB, G, c, D=D)
    Dz = D.copy()
    Dz[0, :n], Dz[N, n:] = 0.0, 0.0
    P, L, K = np.zeros((N + 1, n, n)), np.zeros((N, m, m)), np.zeros((N, m, n))
    assert kkt.factor_into(H, AB, Dz, 0.0, P, L, K, np.zeros((n, s)), np.zeros((s, s))) == 0
    W, lam = np.full((N + 1, s), np.nan), np.zeros((N, n))  # the kernel clears dz_0 and the padding itself
    kkt.solve_into(P, L, K, AB, G, c, np.zeros((N + 1, n)), np.zeros((N, m)), np.zeros(n), np.zeros(s), W, lam)
    np.testing.assert_array_equal(W, W_want)
    np.testing.assert_array_equal(lam, lam_want)


@pytest.mark.parametrize("seed", range(3))
def test_the_riccati_recursion_for_constant_sizes_is_the_general_one_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    N, n, m = 30, 6, 2
    s = n + m
    M = rng.normal(size=(N + 1, s, s))
    H = np.einsum("kij,klj->kil", M, M) + np.eye(s)
    AB = rng.normal(size=(N, n, s)) * (rng.uniform(size=(N, n, s)) < 0.4)
    D, G, c = rng.uniform(size=(N + 1, s)), rng.normal(size=(N + 1, s)), rng.normal(size=(N, n))
    results = []
    for sized in (False, True):
        P, L, K, W, lam = (np.zeros(shape) for shape in ((N + 1, n, n), (N, m, m), (N, m, n), (N + 1, s), (N, n)))
        scratch = (np.zeros((N + 1, n)), np.zeros((N, m)), np.zeros(n), np.zeros(s))
        factor, solve = (kkt.quadrotor_factor_into, kkt.quadrotor_solve_into) if sized else \
            (kkt.factor_into, kkt.solve_into)
        assert factor(H, AB, D, 0.0, P, L, K, np.zeros((n, s)), np.zeros((s, s))) == 0
        solve(P, L, K, AB, G, c, *scratch, W, lam)
        results.append((P, L, K, W, lam))
    for got, want in zip(*results):
        np.testing.assert_array_equal(got, want)


# ---------------------------------------------------------------------------
# the filter
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("adapt", [True, False])
@pytest.mark.parametrize("std", [0.0, NOISE, np.array([0.0, 0.05, 0.0, 0.05, 0.005, 0.0])])
def test_the_filter_kernels_are_the_filters_methods(adapt, std):
    rng = np.random.default_rng(int(adapt) + int(np.sum(std) * 100))
    model = quadrotor.model(mass=0.55, inertia=0.12, efficiency=(1.0, 0.9))
    disturbance = "auto" if adapt else None
    python = estimator.ExtendedKalmanFilter(model, std, disturbance=disturbance)
    compiled = estimator.ExtendedKalmanFilter(model, std, disturbance=disturbance)
    params = params_of(model)
    kalman = realtime.kalman_arrays(compiled)
    assert kalman.factors == adapt and kalman.gate
    z = np.array([0.1, 0.2, 1.0, -0.1, 0.3, 0.5])
    python.reset(z)
    compiled.reset(z)
    for step in range(60):
        u = rng.uniform(1.0, 6.0, size=2)
        python.predict(u)
        filter_predict(kalman, u, params)
        close(kalman.state, python.arrays().state)
        close(kalman.covariance, python.covariance)
        z = model.step(z, u)
        if step % 20 == 5:
            z[1::2] += rng.uniform(-1, 1, 3)  # a push: the gate fires
        y = z + std * rng.standard_normal(6)
        if step % 7 == 3:
            y[rng.integers(0, 6)] = np.nan  # a component missing
        if step == 30:
            y[:] = np.nan  # a lost frame
        pushes = python.pushes
        python.update(y)
        k, nis, pushed = filter_update(kalman, y)
        assert pushed == (python.pushes > pushes)
        assert k == np.isfinite(y).sum()
        if k:
            close(nis, python.nis, 1e-10)
            close(kalman.gain[:, :k], python.gain, 1e-10)
        close(kalman.state, python.arrays().state, 1e-10)
        close(kalman.covariance, python.covariance, 1e-10)
    # the forecast through commands in flight, a ring read from its head
    queue = rng.uniform(1.0, 6.0, size=(3, 2))
    head = 1
    filter_forecast(kalman, queue, 3, head, params)
    close(kalman.forecast, python.forecast_through([queue[1], queue[2], queue[0]]))
    assert python.pushes >= 2


def test_a_singular_innovation_takes_the_pseudo_inverse():
    # exact measurements right after a reset: the innovation's covariance is zero (the Python filter's pinv)
    model = quadrotor.model()
    python, compiled = (estimator.ExtendedKalmanFilter(model, 0.0) for _ in range(2))
    kalman = realtime.kalman_arrays(compiled)
    z = np.array([0.0, 0.1, 1.0, 0.0, 0.1, 0.0])
    for f in (python, compiled):
        f.reset(z)
    python.update(z)
    k, nis, pushed = filter_update(kalman, z)
    assert (k, nis, pushed) == (6, python.nis, False)
    np.testing.assert_array_equal(kalman.covariance, python.covariance)


# ---------------------------------------------------------------------------
# the controller against the Python one, on recorded flights
# ---------------------------------------------------------------------------
# Every seed of a range is flown, and the bound each flight is held to is the flight's own.  Each call of
# the two controllers agrees to the last bits: the kernels sum in their own order where NumPy calls BLAS
# and LAPACK (``phi P phi'``, the Cholesky solve of the innovation, ``H_t (z - z_t)``), each kernel agrees
# with its NumPy method to KERNEL_AGREEMENT (the tests above, relative), and where nothing amplifies those
# differences the thrusts end up ~1e-13 N apart: AGREEMENT = 1e-9 N (benchmarks/realtime.py's bound).
# But in the landing after the last push (the window holds the final check's stiff box, a second to go,
# thrusts at or near their limits: a thrust 1e-6 N from a limit puts the barrier's curvature mu / s**2 at
# 1e10, and one ulp of it, 2e-15 N, moves that slack by 2e-9 relative) the closed loop amplifies any
# last-bit difference by orders of magnitude on some seeds (the full flip's seeds 1, 4, 5: from 1e-13 N
# to 1e-10, 4e-9 and 5.5 N), and not only where a thrust is within 1e-6 N of a limit (its seed 11, not
# flown here: 1e-4 N from the limit, grown to 2e-5 N).  That is the flight's sensitivity, not a
# difference between the controllers: the compiled controller itself with every measurement moved by
# one ulp (``np.nextafter``, a relative change of about 2**-52: the probe) moves as far, on the same
# seeds.  A difference still small grows in proportion to its size, so
#     |python - compiled| <= AGREEMENT + KERNEL_AGREEMENT / 2**-52 * max |probe - compiled|
# for thrusts, states and the filter's records (relative where they exceed 1).  Where the differences
# saturate (a thrust switching between its limits a step earlier: seed 5 of the full flip, 5.5 N) that
# bound is no longer tight; what every seed must show is the same outcome: the same pushes detected, the
# same success checks passed, the final states within the checks' tolerances, and the same Newton steps in
# every call until the flights separate (the first call whose thrusts are SEPARATED apart, that call
# included: its steps follow from the state before it).  After that the counts are the separated flights'
# own (a call stops once its step changes no thrust by RealTimeSettings.step_tolerance).
AGREEMENT = 1e-9
SEPARATED = 1e-6  # N
KERNEL_AGREEMENT = 1e-12
GROWTH = KERNEL_AGREEMENT / np.finfo(float).eps  # 4.5e3


def both(cost, model=None, **options):
    """The Python and the compiled controller of the same case (one reference), and the task's checks."""
    ref = options.pop("reference", None) or mpc.reference_plan(cost, model=model, **LIMITS)
    checks = study.task_checks(cost)
    kw = dict(model=model, reference=ref, checks=checks, **LIMITS, **options)
    python, compiled = controllers(cost, **kw)
    assert type(compiled) is realtime.RealTimeController
    return python, compiled, checks


def fly(controller, steps, seed, probe=False, measure=None, **flight):
    """A flight of ``controller`` (``probe``: every measurement one ulp up; ``measure()``: a fresh
    ``(y, i) -> y`` applied first) and its records."""
    controller.reset()
    change = measure() if measure is not None else None

    def call(y, i):
        y = y if change is None else change(y, i)
        return controller(np.nextafter(y, np.inf) if probe else y, i)

    sim = quadrotor.simulate(np.zeros(6), call, steps, disturbance=True, seed=seed, **flight)
    records = {"thrusts": sim.commanded, "states": sim.z, "estimates": controller.estimates,
               "estimate_std": controller.estimate_std, "disturbances": controller.disturbances,
               "model": np.array(params_of(controller.prediction_model))}
    assert len(controller.call_times) == len(controller.cpu_times) == steps
    return sim, records, list(controller.newton_steps), controller.filter.pushes


def assert_same_flights(python, compiled, checks, steps, seeds, measure=None, **flight):
    """Both controllers fly every seed of ``seeds``: the same outcome, and each record within the bound above."""
    final = checks[-1]
    tolerance = np.array([final.position_tol, final.velocity_tol, final.position_tol, final.velocity_tol,
                          final.angle_tol, final.velocity_tol])
    for seed in seeds:
        a, recorded, newton, pushes = fly(python, steps, seed, measure=measure, **flight)
        b, got, newton_b, pushes_b = fly(compiled, steps, seed, measure=measure, **flight)
        assert pushes_b == pushes and len(newton_b) == len(newton), seed
        apart = np.flatnonzero(np.abs(b.commanded - a.commanded).max(axis=0)[:len(newton)] > SEPARATED)
        together = apart[0] + 1 if apart.size else len(newton)
        assert newton_b[:together] == newton[:together], (seed, together)
        assert [c.evaluate(b.z)[1] for c in checks] == [c.evaluate(a.z)[1] for c in checks], seed
        assert np.all(np.abs(b.z[:, -1] - a.z[:, -1]) <= tolerance), (seed, b.z[:, -1] - a.z[:, -1])
        probe = fly(compiled, steps, seed, probe=True, measure=measure, **flight)[1]
        for name, want in recorded.items():
            bound = AGREEMENT + GROWTH * np.abs(probe[name] - got[name]).max(initial=0.0)
            np.testing.assert_array_less(np.abs(got[name] - want), bound * np.maximum(1.0, np.abs(want)),
                                         err_msg=f"seed {seed}: {name} (bound {bound:.1e})")


@pytest.fixture(scope="module")
def flip_pair():
    return both(ilqr.flip_cost())


@pytest.mark.slow
def test_the_compiled_controller_flies_the_python_flights(flip_pair):
    assert_same_flights(*flip_pair, 1000, range(8))


@pytest.mark.slow
def test_noisy_delayed_sensors_give_the_python_flights():
    pair = both(ilqr.flip_cost(), measurement_std=NOISE, delay_steps=2)
    assert_same_flights(*pair, 1000, range(2), measurement_std=NOISE, delay_steps=2)


@pytest.mark.slow
def test_a_heavier_plant_gives_the_python_flights(flip_pair):
    assert_same_flights(*flip_pair, 1000, range(2), plant=HEAVY)
    assert flip_pair[1].prediction_model.mass > 0.63  # it learned the heavier robot


def test_the_2025_robot_gives_the_python_flights():
    cost = ilqr.flip_cost(ROBOT_2025)
    pair = both(cost, measurement_std=NOISE, delay_steps=1)
    assert_same_flights(*pair, 250, range(4), plant=ROBOT_2025, measurement_std=NOISE, delay_steps=1)
    pair = both(cost, settings=mpc.RealTimeSettings(adapt=False))  # no disturbance states
    assert_same_flights(*pair, 250, range(2), plant=quadrotor.model(mass=0.5, inertia=0.1, length=0.14, dt=0.04))


def test_dropped_measurements_and_a_late_end_give_the_python_flights(coarse):
    def dropouts():
        rng = np.random.default_rng(0)

        def change(y, i):
            y = y.copy()
            if 105 <= i < 113:
                y[:] = np.nan
            elif rng.uniform() < 0.1:
                y[rng.integers(0, 6)] = np.nan
            return y

        return change

    cost, ref, _ = coarse
    python, compiled, checks = pair = both(cost, model=COARSE, reference=ref, measurement_std=NOISE, delay_steps=3)
    assert_same_flights(*pair, 250, range(3), measure=dropouts, plant=COARSE, measurement_std=NOISE, delay_steps=3)
    assert len(compiled.newton_steps) == len(python.newton_steps) == 247  # the last three act after the end


def test_the_fallback_law_is_the_pythons(coarse):
    # no state we could fly makes a window fail (the barriers are relaxed, the step is cut to the boundary),
    # so a NaN is put into both controllers' warm start (their private windows): the next window fails and
    # both fall back on the reference's feedback law, inside the thrust limits, and restart from the reference
    cost, ref, _ = coarse
    kw = dict(model=COARSE, reference=ref, **LIMITS)
    python, compiled = controllers(cost, **kw)
    y = np.array([0.05, 0.3, 0.1, -0.2, 0.05, 0.4])
    # to the last bits only: from the second Newton step on, the end term H_t (z - z_t) is summed in another order
    np.testing.assert_allclose(compiled(y, 0), python(y, 0), rtol=0, atol=1e-12)
    python.window_Z[5, 4] = np.nan
    compiled.kernel_data()["memory"].Z[5, 4] = np.nan
    y = COARSE.step(y, ref.u[:, 0].copy())
    u_python, u_compiled = python(y, 1), compiled(y, 1)
    assert python.window_start is None and compiled.fallbacks == 1
    np.testing.assert_allclose(u_compiled, u_python, rtol=0, atol=1e-12)
    assert 0.0 < u_compiled.min() and u_compiled.max() < 10.0
    np.testing.assert_allclose(compiled(y, 2), python(y, 2), rtol=0, atol=1e-12)  # restarted from the reference


def test_the_compiled_controller_pickles_resets_and_names_bad_calls(coarse):
    cost, ref, ctrl = coarse
    ctrl.reset()
    a = quadrotor.simulate(np.zeros(6), ctrl, 250, disturbance=True, seed=9, plant=COARSE)
    again = pickle.loads(pickle.dumps(ctrl))
    again.reset()
    b = quadrotor.simulate(np.zeros(6), again, 250, disturbance=True, seed=9, plant=COARSE)
    ctrl.reset()
    c = quadrotor.simulate(np.zeros(6), ctrl, 250, disturbance=True, seed=9, plant=COARSE)
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.u, c.u)
    for i in (-1, 250, 1.0, True):
        with pytest.raises(ValueError, match="^i "):
            ctrl(np.zeros(6), i)
    ctrl.reset()
    with pytest.raises(ValueError, match="^z "):
        ctrl(np.zeros(5), 0)
    ctrl(np.zeros(6), 0)
    with pytest.raises(ValueError, match="does not follow"):
        ctrl(np.zeros(6), 5)


def test_another_model_is_refused_by_name():
    offset = estimator.OffsetModel(COARSE, [0.0, 0.0])  # a generic model: the filter's offset on the controls
    cost = ilqr.flip_cost(COARSE)
    cost = ocp.QuadraticCost(cost.z_ref, cost.Q, cost.u_ref, cost.R, cost.Q_N)
    for make in (mpc.reference_plan, mpc.mpc_controller):
        with pytest.raises(ValueError, match="planar quadrotor model.*OffsetModel.*replanning_controller"):
            make(cost, model=offset, u_min=0.0, u_max=10.0)
    reference = mpc.reference_plan(cost, model=COARSE, u_min=0.0, u_max=10.0)  # given: the controller refuses it
    with pytest.raises(ValueError, match="OffsetModel.*not declare itself a planar quadrotor.*replanning_controller"):
        mpc.mpc_controller(cost, model=offset, reference=reference, u_min=0.0, u_max=10.0)
    with pytest.raises(TypeError, match="compiled"):
        mpc.mpc_controller(cost, model=COARSE, compiled=True)  # one controller: no second path to choose


def test_the_polish_and_the_controller_compile_the_window_step_once(coarse):
    """The polish calls window_step from Python with the argument types the controller's kernel calls it
    with: one compilation of the window step for both (a second signature would compile it all again)."""
    cost, ref, ctrl = coarse
    ctrl.reset()
    ctrl(ref.z[:, 0], 0)
    ctrl.reset()
    assert len(realtime.window_step.signatures) == 1
    assert len(realtime.constraint_terms.signatures) == 1


@pytest.mark.parametrize("limits", [LIMITS, {"u_min": 0.0, "u_max": 10.0}, {}])
def test_the_reference_polish_is_the_numpy_one(limits):
    cost = ilqr.flip_cost(COARSE)
    reference = mpc.reference_plan(cost, model=COARSE, **limits)
    constraints = mpc.mpc_controller(cost, model=COARSE, reference=reference, **limits).constraints
    plan = reference.plan
    u = constraints.inside(plan.u)
    for got, want in zip(realtime.polish(cost, COARSE, constraints, plan.z, u, mpc.POLISH_STEPS),
                         polish(cost, COARSE, constraints, plan.z, u, mpc.POLISH_STEPS)):
        close(got, want)
