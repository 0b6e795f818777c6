"""Tests of estimator.py: the extended Kalman filter with disturbance states and the observed controller.

Oracles: an Euler step written here from the equations of motion (with its own
mass, inertia and rotor efficiencies) as the plant and, by central differences,
for the Jacobians; the steady-state Kalman filter of the dual Riccati equation
(``scipy.linalg.solve_discrete_are``); the normalized estimation error squared
over many seeded runs against its chi-square interval (Bar-Shalom, Li and
Kirubarajan 2001); the true state for exact measurements; the plant's own mass,
inertia and efficiency for the disturbance states; the undelayed closed loop
for the delay compensation.
"""
from __future__ import annotations

import math
import re

import numpy as np
import pytest
import scipy.linalg as sl
from scipy.stats import chi2

from planar_quadrotor import estimator
from planar_quadrotor import ocp
import quadrotor

#: 2 mm, 5 cm/s, 2 mm, 5 cm/s, 0.005 rad, 0.05 rad/s.
STD = np.array([0.002, 0.05, 0.002, 0.05, 0.005, 0.05])
EXACT = np.zeros(6)
PUSHED = [1, 3, 5]


def oracle_step(z, u, mass=0.6, inertia=0.15, efficiency=(1.0, 1.0), length=0.2, gravity=9.81, dt=0.01):
    """``z + dt f(z, u)`` of the planar quadrotor whose rotor ``i`` delivers ``efficiency[i] u_i``."""
    x, vx, y, vy, th, om = (float(v) for v in z)
    f1, f2 = efficiency[0] * float(u[0]), efficiency[1] * float(u[1])
    f = [vx, -(f1 + f2) * math.sin(th) / mass, vy, (f1 + f2) * math.cos(th) / mass - gravity, om,
         length * (f1 - f2) / inertia]
    return np.array([zi + dt * fi for zi, fi in zip((x, vx, y, vy, th, om), f)])


def factored_step(z, u, d, mass=0.6, inertia=0.15, efficiency=(1.0, 1.0), **constants):
    """The oracle robot with the factors ``d = (k_T, k_R, k_2)`` applied (the module docstring's definition)."""
    k_t, k_r, k_2 = d
    return oracle_step(z, u, mass / k_t, inertia / k_r, (efficiency[0], k_2 * efficiency[1]), **constants)


def hover_gain():
    """LQR gain ``K (2, 6)`` of the law ``u = u_hover + K z`` at the origin (Q = I, R = I)."""
    A, B = quadrotor.get_linearization(np.zeros(6), quadrotor.U_HOVER)
    X = sl.solve_discrete_are(A, B, np.eye(6), np.eye(2))
    return -np.linalg.solve(np.eye(2) + B.T @ X @ B, B.T @ X @ A)


K_HOVER = hover_gain()


def fly(ekf, steps, seed, std=STD, plant=None, dither=0.3, hold=10, pushes=(), push=None, drop=None):
    """Hover LQR on the estimate, flown on the oracle plant; returns the true states and estimates.

    ``plant(i) -> dict`` gives the oracle's parameters at step ``i`` (default the course robot);
    ``dither`` N of random thrust held for ``hold`` steps excites the factors; after each step in
    ``pushes`` the velocities jump by ``push`` (default uniform(-1, 1)); ``drop(i, y) -> y``
    removes measurements.  Returns ``z (steps, 6)``, ``z_hat (steps, 6)``, ``d_hat (steps, p)``,
    ``std (steps, 6)``, each after the update of its step.
    """
    rng = np.random.default_rng(seed)
    z, u = np.zeros(6), None
    extra = np.zeros(2)
    log = {"z": [], "z_hat": [], "d_hat": [], "std": []}
    for i in range(steps):
        y = z + rng.normal(size=6) * std
        if drop is not None:
            y = drop(i, y)
        if u is not None:
            ekf.predict(u)
        ekf.update(y)
        for name, value in zip(log, (z, ekf.estimate, ekf.disturbance, ekf.state_std)):
            log[name].append(value)
        if i % hold == 0:
            extra = rng.normal(size=2) * dither
        u = quadrotor.U_HOVER + K_HOVER @ ekf.estimate + extra
        z = oracle_step(z, u, **({} if plant is None else plant(i)))
        if i in pushes:
            z[PUSHED] += rng.uniform(-1.0, 1.0, 3) if push is None else push
    return tuple(np.array(v) for v in log.values())


def names(name):
    """Regex matching ``name`` as a whole word in an error message."""
    return rf"(?<![\w\[]){re.escape(name)}(?![\w])"


# ---------------------------------------------------------------------------
# the disturbance models
# ---------------------------------------------------------------------------
OTHER_ROBOT = dict(mass=0.45, inertia=0.09, length=0.14, gravity=9.81, dt=0.04, efficiency=(0.9, 1.1))


def test_factors_step_and_jacobians_match_the_oracle_robot():
    model = quadrotor.model(**OTHER_ROBOT)
    factors = estimator.ModelFactors(model)
    rng = np.random.default_rng(0)
    h = 1e-6
    for _ in range(10):
        z = rng.normal(size=6) * [1, 1, 1, 1, 3, 2]
        u = rng.uniform(0.5, 4.0, 2)
        d = rng.uniform(0.6, 1.6, 3)
        expected = factored_step(z, u, d, **OTHER_ROBOT)
        np.testing.assert_allclose(factors.step(z, u, d), expected, rtol=1e-13, atol=1e-13)
        z_next, A, F_d = factors.transition(z, u, d)
        np.testing.assert_allclose(z_next, expected, rtol=1e-13, atol=1e-13)
        A_fd = np.column_stack([(factored_step(z + h * e, u, d, **OTHER_ROBOT)
                                 - factored_step(z - h * e, u, d, **OTHER_ROBOT)) / (2 * h) for e in np.eye(6)])
        F_d_fd = np.column_stack([(factored_step(z, u, d + h * e, **OTHER_ROBOT)
                                   - factored_step(z, u, d - h * e, **OTHER_ROBOT)) / (2 * h) for e in np.eye(3)])
        np.testing.assert_allclose(A, A_fd, atol=1e-8)
        np.testing.assert_allclose(F_d, F_d_fd, atol=1e-8)
        assert np.abs(F_d).max() > 1e-3  # the factors act


def test_factors_prediction_model_is_the_robot_they_describe_clipped():
    model = quadrotor.model(**OTHER_ROBOT)
    ekf = estimator.ExtendedKalmanFilter(model, STD)
    assert isinstance(ekf.disturbance_model, estimator.ModelFactors)
    np.testing.assert_array_equal(ekf.disturbance, [1.0, 1.0, 1.0])
    assert ekf.prediction_model() == model
    state = ekf.arrays().state  # the filter's live (z, d): set the disturbance estimate d in place
    state[6:] = [1 / 1.1, 1 / 1.2, 0.8]
    np.testing.assert_array_equal(ekf.disturbance, [1 / 1.1, 1 / 1.2, 0.8])
    heavy = ekf.prediction_model()
    np.testing.assert_allclose(heavy.parameters + heavy.efficiency, (0.45 * 1.1, 0.09 * 1.2, 0.14, 9.81, 0.04,
                                                                     0.9, 0.8 * 1.1), rtol=1e-15)
    z, u = np.array([0.1, 0.2, 0.3, -0.1, 0.4, 0.5]), np.array([2.0, 1.5])
    np.testing.assert_allclose(heavy.step(z, u), factored_step(z, u, ekf.disturbance, **OTHER_ROBOT), rtol=1e-14)
    state[6:] = [0.1, 5.0, -1.0]  # a wild estimate: clipped to 0.5 .. 2
    wild = ekf.prediction_model()
    assert (wild.mass, wild.inertia, wild.efficiency) == (0.45 / 0.5, 0.09 / 2.0, (0.9, 0.5 * 1.1))


def test_control_offset_of_another_model():
    model = ocp.Model(quadrotor.step, quadrotor.get_linearization, quadrotor.next_states, quadrotor.second_order_terms)
    ekf = estimator.ExtendedKalmanFilter(model, STD)
    offset = ekf.disturbance_model
    assert isinstance(offset, estimator.ControlOffset)
    rng = np.random.default_rng(1)
    z, u, d = rng.normal(size=6), rng.uniform(1, 4, 2), rng.normal(size=2) * 0.3
    z_next, A, F_d = offset.transition(z, u, d)
    np.testing.assert_allclose(z_next, oracle_step(z, u + d), rtol=1e-13, atol=1e-13)
    h = 1e-6
    F_d_fd = np.column_stack([(oracle_step(z, u + d + h * e) - oracle_step(z, u + d - h * e)) / (2 * h)
                              for e in np.eye(2)])
    np.testing.assert_allclose(F_d, F_d_fd, atol=1e-8)
    ekf.arrays().state[6:] = d  # the filter's live (z, d): the disturbance estimate set in place
    shifted = ekf.prediction_model()
    np.testing.assert_array_equal(shifted.step(z, u), quadrotor.step(z, u + d))
    np.testing.assert_array_equal(shifted.linearize(z, u)[1], quadrotor.get_linearization(z, u + d)[1])
    np.testing.assert_array_equal(shifted.step_batch(z[:, None], u[:, None])[:, 0], quadrotor.step(z, u + d))
    assert shifted.second_order is not None
    bare = estimator.ExtendedKalmanFilter(ocp.Model(quadrotor.step, quadrotor.get_linearization), STD)
    assert bare.prediction_model().second_order is None and bare.prediction_model().u_hover is None
    ocp.check_model(bare.prediction_model())  # a model the solvers take
    with_hover = estimator.ExtendedKalmanFilter(quadrotor.model(), STD, disturbance="input")
    with_hover.arrays().state[6:] = d
    np.testing.assert_allclose(with_hover.prediction_model().u_hover, quadrotor.U_HOVER - d)
    assert with_hover.prediction_model().dt == 0.01


def test_control_offset_estimates_a_weak_rotor():
    model = ocp.Model(quadrotor.step, quadrotor.get_linearization)
    ekf = estimator.ExtendedKalmanFilter(model, STD, z0=np.zeros(6))
    _, _, d_hat, _ = fly(ekf, 600, seed=2, plant=lambda i: {"efficiency": (1.0, 0.8)})
    # rotor 2 delivers 80 %: d_2 = -0.2 u2, and at rest each rotor delivers m g / 2, so u2 = m g / 1.6
    np.testing.assert_allclose(d_hat[-200:].mean(axis=0), [0.0, -0.6 * 9.81 / 8], atol=0.03)


# ---------------------------------------------------------------------------
# linear-Gaussian oracles
# ---------------------------------------------------------------------------
A_HOVER, B_HOVER = quadrotor.get_linearization(np.zeros(6), quadrotor.U_HOVER)
W_STD = np.array([1e-3, 2e-2, 1e-3, 2e-2, 2e-3, 3e-2])


def linear_filter(z0=None, initial_std=None):
    model = ocp.linear_model(A_HOVER, B_HOVER)
    return estimator.ExtendedKalmanFilter(model, STD, z0=z0, initial_std=initial_std, process_std=W_STD,
                                          disturbance=None, push_std=None)


def test_steady_state_is_the_kalman_filter_of_the_dual_riccati_equation():
    W, V = np.diag(W_STD**2), np.diag(STD**2)
    X = sl.solve_discrete_are(A_HOVER.T, np.eye(6).T, W, V)  # predicted error covariance
    gain = X @ np.linalg.inv(X + V)
    ekf = linear_filter()
    rng = np.random.default_rng(3)
    for _ in range(400):
        ekf.predict(rng.normal(size=2))
        predicted = ekf.covariance
        ekf.update(rng.normal(size=6))
    assert predicted.shape == (6, 6)
    np.testing.assert_allclose(predicted, X, rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(ekf.gain, gain, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(ekf.covariance, X - gain @ X, rtol=1e-8, atol=1e-14)
    first = linear_filter()
    first.predict(np.zeros(2))
    assert np.abs(first.covariance - X).max() > 1.0  # not there from the start (diffuse prior)


def chi2_interval(runs, dof):
    """Two-sided 95 % interval of the run-averaged NEES."""
    return chi2.ppf(0.025, runs * dof) / runs, chi2.ppf(0.975, runs * dof) / runs


def nees(errors, covariances):
    return np.array([e @ np.linalg.solve(P, e) for e, P in zip(errors, covariances)])


def test_nees_of_the_linear_gaussian_filter_is_in_its_chi_square_interval():
    runs, steps, checks = 200, 60, (1, 20, 60)
    rng = np.random.default_rng(4)
    P0_std = np.full(6, 0.1)
    errors, covariances = {k: [] for k in checks}, {k: [] for k in checks}
    for _ in range(runs):
        ekf = linear_filter(z0=np.zeros(6), initial_std=P0_std)
        z = rng.normal(size=6) * P0_std
        for n in range(1, steps + 1):
            u = rng.normal(size=2)
            z = A_HOVER @ z + B_HOVER @ u + rng.normal(size=6) * W_STD
            ekf.predict(u)
            ekf.update(z + rng.normal(size=6) * STD)
            if n in checks:
                errors[n].append(z - ekf.estimate)
                covariances[n].append(ekf.covariance)
    low, high = chi2_interval(runs, 6)
    for n in checks:
        average = nees(errors[n], covariances[n]).mean()
        assert low < average < high, (n, average, (low, high))


def test_nees_of_the_quadrotor_with_factors_is_in_its_chi_square_interval():
    """Small noise: the truth follows the filter's own model (random-walk factors, process noise)."""
    runs, steps = 200, 60
    rng = np.random.default_rng(5)
    factors = estimator.ModelFactors(quadrotor.model(), initial_std=0.02)
    process = np.array([1e-4, 2e-3, 1e-4, 2e-3, 1e-4, 2e-3])
    z0_std = np.array([0.01, 0.01, 0.01, 0.01, 0.01, 0.01])
    errors, covariances = [], []
    for _ in range(runs):
        ekf = estimator.ExtendedKalmanFilter(quadrotor.model(), STD, z0=np.zeros(6), initial_std=z0_std,
                                             process_std=process, disturbance=factors, push_std=None)
        z = rng.normal(size=6) * z0_std
        d = 1.0 + rng.normal(size=3) * factors.initial_std
        for _ in range(steps):
            u = quadrotor.U_HOVER + K_HOVER @ ekf.estimate + rng.normal(size=2) * 0.3
            z = factored_step(z, u, d) + rng.normal(size=6) * process
            d = d + rng.normal(size=3) * factors.walk_std
            ekf.predict(u)
            ekf.update(z + rng.normal(size=6) * STD)
        errors.append(np.concatenate([z, d]) - np.concatenate([ekf.estimate, ekf.disturbance]))
        covariances.append(ekf.covariance)
    low, high = chi2_interval(runs, 9)
    average = nees(errors, covariances).mean()
    assert low < average < high, (average, (low, high))


# ---------------------------------------------------------------------------
# exact and missing measurements
# ---------------------------------------------------------------------------
def heavier(i):
    return {"mass": 0.66, "inertia": 0.18}


def test_exact_measurements_give_the_state_at_every_step():
    ekf = estimator.ExtendedKalmanFilter(quadrotor.model(), EXACT)
    z, z_hat, d_hat, std = fly(ekf, 400, seed=6, std=EXACT, plant=heavier, pushes=(100, 200, 300))
    np.testing.assert_allclose(z_hat, z, rtol=0, atol=1e-12)
    assert np.all(std == 0.0) and np.isfinite(ekf.covariance).all()
    assert ekf.pushes == 3


def test_exact_components_equal_their_measurement():
    std = np.array([0.0, 0.05, 0.0, 0.05, 0.0, 0.05])  # positions and angle exact
    ekf = estimator.ExtendedKalmanFilter(quadrotor.model(), std)
    z, z_hat, _, state_std = fly(ekf, 300, seed=7, std=std)
    np.testing.assert_allclose(z_hat[:, [0, 2, 4]], z[:, [0, 2, 4]], rtol=0, atol=1e-12)
    assert np.all(state_std[:, [0, 2, 4]] == 0.0)
    # the velocities are far better than their own measurements: the positions are exact
    assert np.abs(z_hat[100:, [1, 3, 5]] - z[100:, [1, 3, 5]]).max() < 0.03


def test_exact_measurements_without_process_noise_identify_the_factors():
    """The innovation covariance is singular here (rank 3: only the factors are uncertain)."""
    ekf = estimator.ExtendedKalmanFilter(quadrotor.model(), EXACT, process_std=0.0)
    z, z_hat, d_hat, _ = fly(ekf, 300, seed=18, std=EXACT, plant=heavier)
    np.testing.assert_allclose(z_hat, z, rtol=0, atol=1e-12)
    np.testing.assert_allclose(d_hat[-1], [1 / 1.1, 1 / 1.2, 1.0], rtol=1e-3)
    assert ekf.pushes == 0


def test_dropped_frames_and_components_keep_the_estimate_close():
    rng = np.random.default_rng(8)
    lost = rng.random((500, 6)) < 0.2  # a fifth of the components missing

    def drop(i, y):
        y = np.where(lost[i], np.nan, y)
        if i % 7 == 0 or 300 <= i < 330:  # whole frames, and a 0.3 s blackout
            y[:] = np.nan
        return y

    ekf = estimator.ExtendedKalmanFilter(quadrotor.model(), STD)
    z, z_hat, _, std = fly(ekf, 500, seed=9, drop=drop)
    assert np.isfinite(z_hat).all()
    error = z_hat - z
    assert np.all(np.abs(error[20:]) < 5 * std[20:])  # within the filter's own uncertainty
    assert np.abs(error[20:, [0, 2]]).max() < 0.01 and np.abs(error[20:, 4]).max() < 0.02
    assert np.all(np.diff(std[300:330, 0]) > 0)  # the blackout: predict only, the std grows
    assert std[340, 0] < 0.5 * std[329, 0]  # and shrinks back after it


def test_an_empty_frame_is_predict_only():
    ekf = estimator.ExtendedKalmanFilter(quadrotor.model(), STD, z0=np.zeros(6))
    ekf.predict(quadrotor.U_HOVER + [0.1, 0.0])
    before = ekf.estimate, ekf.disturbance, ekf.covariance
    ekf.update(np.full(6, np.nan))
    for got, want in zip((ekf.estimate, ekf.disturbance, ekf.covariance), before):
        np.testing.assert_array_equal(got, want)
    assert math.isnan(ekf.nis)


# ---------------------------------------------------------------------------
# the disturbance states
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("std, tolerance", [(EXACT, [0.01, 0.01, 0.01]), (STD, [0.01, 0.04, 0.01])])
def test_heavier_plant_factors_converge(std, tolerance):
    """20 s of random thrusts; ``k_R`` is seen only through the differential thrust, so with noisy
    measurements it is the loosest (over seeds 60-74 all within 3 %, ``k_T`` and ``k_2`` within 0.3 %)."""
    ekf = estimator.ExtendedKalmanFilter(quadrotor.model(), std)
    _, _, d_hat, _ = fly(ekf, 2000, seed=10, std=std, plant=heavier, dither=0.6, hold=25)
    target = np.array([1 / 1.1, 1 / 1.2, 1.0])
    assert np.all(np.abs(d_hat[-500:].mean(axis=0) / target - 1.0) < tolerance)
    robot = ekf.prediction_model()
    assert np.all(np.abs(np.array([robot.mass, robot.inertia]) / [0.66, 0.18] - 1.0) < 2 * np.array(tolerance[:2]))
    assert ekf.pushes <= (0 if std is EXACT else 2)  # false alarms: 0.2 expected in 2000 noisy updates


def test_a_factor_with_no_walk_and_no_initial_std_stays_put():
    held = estimator.ModelFactors(quadrotor.model(), walk_std=(0.005, 0.0, 0.005), initial_std=(0.2, 0.0, 0.2))
    ekf = estimator.ExtendedKalmanFilter(quadrotor.model(), STD, disturbance=held)
    _, _, d_hat, _ = fly(ekf, 600, seed=19, plant=lambda i: {"mass": 0.66, "efficiency": (1.0, 0.8)})
    assert np.all(d_hat[:, 1] == 1.0)
    np.testing.assert_allclose(d_hat[-100:].mean(axis=0), [1 / 1.1, 1.0, 0.8], rtol=0.01)


def test_rotor_failure_is_tracked_within_a_fraction_of_a_second():
    def chipped(i):
        return {"efficiency": (1.0, 0.8 if i >= 100 else 1.0)}

    ekf = estimator.ExtendedKalmanFilter(quadrotor.model(), EXACT)
    _, _, d_hat, _ = fly(ekf, 400, seed=11, std=EXACT, plant=chipped)
    np.testing.assert_allclose(d_hat[:100], 1.0, atol=1e-9)  # the nominal plant: nothing to learn
    assert np.abs(d_hat[160:, 2] - 0.8).max() < 0.02  # 0.6 s after the failure, and from then on
    assert ekf.pushes == 0  # a failure is model error, not a push
    noisy = estimator.ExtendedKalmanFilter(quadrotor.model(), STD)
    _, _, d_noisy, _ = fly(noisy, 1000, seed=12, plant=chipped)
    assert abs(d_noisy[-300:, 2].mean() - 0.8) < 0.01


@pytest.mark.parametrize("seed", [13, 14])
def test_a_push_with_exact_measurements_is_detected_and_teaches_no_factors(seed):
    pushes = (50, 150, 250)
    ekf = estimator.ExtendedKalmanFilter(quadrotor.model(), EXACT)
    z, z_hat, d_hat, _ = fly(ekf, 350, seed=seed, std=EXACT, pushes=pushes)
    assert ekf.pushes == len(pushes)
    assert np.abs(d_hat - 1.0).max() < 1e-9  # the plant is the model: nothing to learn, not even from a push
    np.testing.assert_allclose(z_hat, z, rtol=0, atol=1e-12)
    # the oracle can fail: without the gate the same pushes teach the factors a wrong robot
    ungated = estimator.ExtendedKalmanFilter(quadrotor.model(), EXACT, push_std=None)
    _, _, d_ungated, _ = fly(ungated, 350, seed=seed, std=EXACT, pushes=pushes)
    assert np.abs(d_ungated - 1.0).max() > 0.1


@pytest.mark.parametrize("seen", [[1], [1, 3, 5], [0, 1, 2, 3, 4, 5]])
def test_the_push_gate_uses_the_chi_square_quantile_of_the_components_measured(seen):
    # an innovation whose eps lies between the quantiles of |S| and of 6 degrees of freedom is a push
    # for a frame of |S| components (a six-component threshold would miss it), and half of it is not
    std = (0.002, 0.05, 0.002, 0.05, 0.005, 0.05)
    k = len(seen)
    low, high = chi2.isf(estimator.FALSE_ALARM, k), chi2.isf(estimator.FALSE_ALARM, k + 1)
    target = 0.5 * (low + high)  # between the |S| and the |S|+1 quantile (below the six-component one)
    z0 = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    direction = np.zeros(6)
    direction[seen] = 1.0

    def frame(scale):
        y = np.full(6, np.nan)
        y[seen] = (z0 + scale * direction)[seen]
        return y

    probe = estimator.ExtendedKalmanFilter(quadrotor.model(), std, z0=z0, push_std=None)
    probe.update(frame(1.0))
    scale = math.sqrt(target / probe.nis)  # eps is quadratic in the innovation
    for factor, pushes in ((1.0, 1), (0.7, 0)):
        ekf = estimator.ExtendedKalmanFilter(quadrotor.model(), std, z0=z0)
        ekf.update(frame(factor * scale))
        assert ekf.nis == pytest.approx(factor**2 * target, rel=1e-9)
        assert ekf.pushes == pushes, (k, ekf.nis, low)


def test_pushes_with_noisy_measurements_are_detected_and_teach_no_factors():
    push, pushes = np.array([0.6, -0.5, 0.8]), (100, 200, 300, 400)
    ekf = estimator.ExtendedKalmanFilter(quadrotor.model(), STD)
    _, _, d_hat, _ = fly(ekf, 500, seed=15, pushes=pushes, push=push)
    assert ekf.pushes == 4
    calm = estimator.ExtendedKalmanFilter(quadrotor.model(), STD)
    _, _, d_calm, _ = fly(calm, 500, seed=15)  # the same noise and dither without the pushes
    assert calm.pushes == 0
    wander = np.abs(d_calm[50:] - 1.0).max(axis=0)
    assert np.all(np.abs(d_hat[50:] - 1.0).max(axis=0) < 1.2 * wander + 0.005)
    ungated = estimator.ExtendedKalmanFilter(quadrotor.model(), STD, push_std=None)
    _, _, d_ungated, _ = fly(ungated, 500, seed=15, pushes=pushes, push=push)
    assert np.all(np.abs(d_ungated[50:] - 1.0).max(axis=0) > 2 * wander)


# ---------------------------------------------------------------------------
# the observed controller
# ---------------------------------------------------------------------------
Z_START = np.array([0.3, 0.0, -0.2, 0.1, 0.2, 0.0])


def hover_law(z, i):
    return quadrotor.U_HOVER + K_HOVER @ z


def delayed_flight(wrapped, steps, measure, disturbance=False, seed=None):
    """``quadrotor.simulate`` with the plant fed ``wrapped.acting``: the control of the call ``delay`` steps before."""
    def plant_side(z, i):
        wrapped(measure(z), i)
        return wrapped.acting

    return quadrotor.simulate(Z_START, plant_side, steps, disturbance=disturbance, seed=seed)


@pytest.mark.parametrize("delay", [0, 1, 4])
def test_delay_compensation_reproduces_the_undelayed_loop(delay):
    steps = 300
    ekf = estimator.ExtendedKalmanFilter(quadrotor.model(), EXACT)
    wrapped = estimator.observed(hover_law, ekf, delay_steps=delay)
    _, z, u = delayed_flight(wrapped, steps, measure=lambda z: z)
    np.testing.assert_array_equal(u[:, :delay], np.tile(quadrotor.U_HOVER[:, None], (1, delay)))
    np.testing.assert_array_equal(wrapped.applied, u)
    # from step `delay` on the plant flies the undelayed law from where hover took it
    _, z_undelayed, _ = quadrotor.simulate(z[:, delay], hover_law, steps - delay)
    np.testing.assert_allclose(z[:, delay:], z_undelayed, rtol=0, atol=1e-10)
    # the controller saw the state of the step its control acts at
    np.testing.assert_allclose(wrapped.predictions[:, : steps - delay], z[:, delay:steps], rtol=0, atol=1e-10)
    np.testing.assert_allclose(wrapped.estimates, z[:, :steps], rtol=0, atol=1e-12)
    assert wrapped.estimates.shape == wrapped.estimate_std.shape == (6, steps)
    assert wrapped.disturbances.shape == (3, steps)


def test_without_compensation_the_delayed_loop_differs():
    """The oracle above can fail: the same delay with the plain estimate (no forecast) flies otherwise."""
    delay, steps = 4, 300
    queue = [quadrotor.U_HOVER] * delay

    def uncompensated(z, i):
        queue.append(hover_law(z, i))
        return queue.pop(0)

    _, z, _ = quadrotor.simulate(Z_START, uncompensated, steps)
    _, z_undelayed, _ = quadrotor.simulate(z[:, delay], hover_law, steps - delay)
    assert np.abs(z[:, delay:] - z_undelayed).max() > 1e-3


def test_noisy_dropped_measurements_and_pushes_keep_the_delayed_flight_going():
    rng = np.random.default_rng(16)

    def measure(z):
        y = z + rng.normal(size=6) * STD
        if rng.random() < 0.2:
            return np.full(6, np.nan)
        return np.where(rng.random(6) < 0.1, np.nan, y)

    ekf = estimator.ExtendedKalmanFilter(quadrotor.model(), STD)
    wrapped = estimator.observed(hover_law, ekf, delay_steps=3)
    _, z, _ = delayed_flight(wrapped, 600, measure, disturbance=True, seed=17)
    assert np.isfinite(z).all() and np.isfinite(wrapped.estimates).all()
    # the same pushes (after steps 0, 100, ..., 500) met by the law on the true state without delay
    _, z_ideal, _ = quadrotor.simulate(Z_START, hover_law, 600, disturbance=True, seed=17)
    assert np.abs(z_ideal[[0, 2]]).max() > 0.5  # pushes of up to 1 m/s carry it off ...
    assert np.abs(z[[0, 2]] - z_ideal[[0, 2]]).max() < 0.2  # ... and the observed flight follows it
    assert ekf.pushes >= 4
    wrapped.reset()
    assert wrapped.estimates.shape == (6, 0) and ekf.pushes == 0


def test_the_wrapper_needs_consecutive_calls():
    wrapped = estimator.observed(hover_law, estimator.ExtendedKalmanFilter(quadrotor.model(), STD))
    wrapped(np.zeros(6), 5)
    wrapped(np.zeros(6), 6)
    with pytest.raises(ValueError, match=names("i")):
        wrapped(np.zeros(6), 8)


# ---------------------------------------------------------------------------
# bad arguments
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("value", [-0.1, np.nan, np.inf, [0.1] * 5, "0.1", None, True, [[0.1] * 6]])
def test_bad_measurement_std_raises_naming_it(value):
    with pytest.raises(ValueError, match=names("measurement_std")):
        estimator.ExtendedKalmanFilter(quadrotor.model(), value)


@pytest.mark.parametrize("kwargs, name", [
    (dict(process_std=-1.0), "process_std"),
    (dict(process_std=[0.1] * 7), "process_std"),
    (dict(z0=[0.0] * 5), "z0"),
    (dict(z0=[np.nan] * 6), "z0"),
    (dict(initial_std=-1.0), "initial_std"),
    (dict(push_std=0.0), "push_std"),
    (dict(push_std=[1.0, 1.0]), "push_std"),
    (dict(false_alarm=0.0), "false_alarm"),
    (dict(false_alarm=1.5), "false_alarm"),
    (dict(disturbance="mass"), "disturbance"),
    (dict(disturbance=estimator.ModelFactors(quadrotor.model(mass=1.0))), "disturbance"),
])
def test_bad_filter_arguments_raise_naming_them(kwargs, name):
    with pytest.raises(ValueError, match=names(name)):
        estimator.ExtendedKalmanFilter(quadrotor.model(), STD, **kwargs)


def test_bad_models_and_disturbance_parameters_raise_naming_them():
    with pytest.raises(TypeError, match=names("model")):
        estimator.ExtendedKalmanFilter(object(), STD)
    with pytest.raises(TypeError, match=names("disturbance")):
        estimator.ExtendedKalmanFilter(ocp.Model(quadrotor.step, quadrotor.get_linearization), STD,
                                       disturbance="factors")
    with pytest.raises(ValueError, match=names("walk_std")):
        estimator.ModelFactors(quadrotor.model(), walk_std=[0.1, 0.1])
    with pytest.raises(ValueError, match=names("initial_std")):
        estimator.ControlOffset(quadrotor.model(), initial_std=-1)


@pytest.mark.parametrize("method, value, name", [
    ("predict", [1.0, 2.0, 3.0], "u"),
    ("predict", [1.0, np.nan], "u"),
    ("predict", "ab", "u"),
    ("update", np.zeros(5), "y"),
    ("update", [0.0, 0.0, np.inf, 0.0, 0.0, 0.0], "y"),
    ("update", ["a"] * 6, "y"),
])
def test_bad_predict_and_update_arguments_raise_naming_them(method, value, name):
    ekf = estimator.ExtendedKalmanFilter(quadrotor.model(), STD)
    with pytest.raises(ValueError, match=names(name)):
        getattr(ekf, method)(value)


@pytest.mark.parametrize("value", [-1, 1.5, True, "2", None])
def test_bad_delay_steps_raise_naming_them(value):
    with pytest.raises(ValueError, match=names("delay_steps")):
        estimator.observed(hover_law, estimator.ExtendedKalmanFilter(quadrotor.model(), STD), delay_steps=value)


def test_bad_wrapper_arguments_raise_naming_them():
    ekf = estimator.ExtendedKalmanFilter(quadrotor.model(), STD)
    with pytest.raises(TypeError, match=names("controller")):
        estimator.observed("hover", ekf)
    with pytest.raises(TypeError, match=names("kalman_filter")):
        estimator.observed(hover_law, object())
    with pytest.raises(ValueError, match=names("u_hover")):
        estimator.observed(hover_law, ekf, u_hover=[1.0])
    generic = estimator.ExtendedKalmanFilter(ocp.Model(quadrotor.step, quadrotor.get_linearization), STD)
    with pytest.raises(ValueError, match=names("u_hover")):
        estimator.observed(hover_law, generic, delay_steps=2)
    wrapped = estimator.observed(lambda z, i: [1.0, 2.0, 3.0], ekf)
    with pytest.raises(ValueError, match=names("controller")):
        wrapped(np.zeros(6), 0)
