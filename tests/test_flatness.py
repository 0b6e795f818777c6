"""The differentially flat circle reference is dynamically feasible and trackable."""
import numpy as np
import pytest

import lqr
import quadrotor

DT = quadrotor.DELTA_T


@pytest.fixture(scope="module")
def flat():
    return lqr.flat_circle_reference(1000)


def defects(z_ref, u_ref):
    nxt = np.array([quadrotor.get_next_state(z_ref[:, n], u_ref[:, n]) for n in range(u_ref.shape[1])]).T
    return nxt - z_ref[:, 1:]


def test_shapes_and_circle(flat):
    z_ref, u_ref = flat
    assert z_ref.shape == (6, 1001) and u_ref.shape == (2, 1000)
    np.testing.assert_allclose(np.hypot(z_ref[0], z_ref[2]), 1.0, atol=1e-12)
    np.testing.assert_allclose(z_ref[[0, 2], 0], [1.0, 0.0])
    np.testing.assert_allclose(z_ref[[0, 2], -1], [1.0, 0.0], atol=1e-12)


def test_euler_defects_are_second_order_in_dt(flat):
    # feasible for the continuous dynamics: the Euler step misses by O(dt^2) only,
    # while the constant-theta circle misses by O(dt) (a wrong acceleration)
    gap = np.abs(defects(*flat)).max()
    assert gap < 5 * DT**2
    gap_const = np.abs(defects(*lqr.circle_reference(0.0))).max()
    assert gap < gap_const / 100


def test_attitude_and_thrust_produce_the_circle_acceleration(flat):
    z_ref, u_ref = flat
    # acceleration by central differences of the velocities (independent of the formulas)
    acc = (z_ref[[1, 3], 2:] - z_ref[[1, 3], :-2]) / (2 * DT)
    theta, total = z_ref[4, 1:-1], u_ref.sum(axis=0)[1:]
    model = np.vstack([-total * np.sin(theta), total * np.cos(theta)]) / quadrotor.MASS
    model[1] -= quadrotor.GRAVITY
    np.testing.assert_allclose(model, acc, atol=1e-3)
    # omega is the derivative of theta, and the torque that of omega
    np.testing.assert_allclose((z_ref[4, 2:] - z_ref[4, :-2]) / (2 * DT), z_ref[5, 1:-1], atol=1e-5)
    torque = quadrotor.LENGTH * (u_ref[0] - u_ref[1]) / quadrotor.INERTIA
    np.testing.assert_allclose((z_ref[5, 2:] - z_ref[5, :-2]) / (2 * DT), torque[1:], atol=1e-5)


def test_flat_reference_is_tracked_far_better_than_constant_theta(flat):
    Q, R = np.diag([100.0, 10, 100, 10, 1, 1]), 0.1 * np.eye(2)
    errors = {}
    for name, (z_ref, u_ref) in {"flat": flat, "theta=0": lqr.circle_reference(0.0)}.items():
        _, z, _ = quadrotor.simulate(z_ref[:, 0], lqr.tracking_controller(z_ref, u_ref, Q, R), 1000)
        pos = np.sqrt(np.mean((z[0] - z_ref[0]) ** 2 + (z[2] - z_ref[2]) ** 2))
        ang = np.sqrt(np.mean((z[4] - z_ref[4]) ** 2))
        errors[name] = pos, ang
    # measured: flat 0.00019 m / 0.00022 rad; theta=0 0.0041 m / 0.029 rad
    assert errors["flat"][0] < 1e-3 and errors["flat"][1] < 1e-3
    assert errors["flat"][0] < errors["theta=0"][0] / 10
    assert errors["flat"][1] < errors["theta=0"][1] / 10


def test_bad_horizon_raises():
    with pytest.raises(ValueError, match="horizon_length"):
        lqr.flat_circle_reference(0)
