"""The re-planning receding-horizon controller (``replanning.replanning_controller``) and the cost's
windows; the real-time controller is tested in test_realtime.py, the robustness study in test_study.py.

Oracles: plain slicing and Python loops for the cost windows, and the open-loop
optimum of ``ilqr.solve`` for MPC without disturbance (no push: the plan is
flown exactly, so re-planning must not move it).
"""
from __future__ import annotations

import numpy as np
import pytest

import ilqr
from planar_quadrotor import mpc
import quadrotor
from planar_quadrotor import replanning

HOVER = quadrotor.U_HOVER


def random_cost(rng, N, constant=()):
    """A time-varying cost; the arguments named in ``constant`` are constant."""
    z_ref = rng.normal(size=(6, N + 1))
    L = rng.normal(size=(N + 1, 6, 6))
    Q = L @ np.swapaxes(L, 1, 2) / 6
    u_ref = rng.normal(size=(2, N))
    M = rng.normal(size=(N, 2, 2))
    R = M @ np.swapaxes(M, 1, 2) + 0.1 * np.eye(2)
    args = {"z_ref": z_ref, "Q": Q, "u_ref": u_ref, "R": R}
    const = {"z_ref": z_ref[:, 0], "Q": Q[0], "u_ref": u_ref[:, 0], "R": R[0]}
    args.update({name: const[name] for name in constant})
    return ilqr.QuadraticCost(**args), args


def loop_cost(z, u, z_ref, Q, u_ref, R, start):
    """J of a window starting at ``start`` by a plain loop over the full cost's arguments."""
    def at(arg, n, time_axis_last):
        arg = np.asarray(arg)
        if time_axis_last:
            return arg if arg.ndim == 1 else arg[:, n]
        return arg if arg.ndim == 2 else arg[n]

    total = 0.0
    steps = u.shape[1]
    for j in range(steps + 1):
        d = z[:, j] - at(z_ref, start + j, True)
        total += d @ at(Q, start + j, False) @ d
        if j < steps:
            e = u[:, j] - at(u_ref, start + j, True)
            total += e @ at(R, start + j, False) @ e
    return total


def point_cost(N=200, target=(1.0, 0.0, 0.5, 0.0, 0.0, 0.0)):
    """Fly from rest at the origin to rest at ``target`` in N steps."""
    target = np.asarray(target, dtype=float)
    Q = np.tile(np.diag([1.0, 0.1, 1.0, 0.1, 1.0, 0.1]), (N + 1, 1, 1))
    Q[N] = 1e4 * np.eye(6)
    return ilqr.QuadraticCost(np.tile(target[:, None], (1, N + 1)), Q, HOVER, 0.1 * np.eye(2))


# ---------------------------------------------------------------------------
# QuadraticCost.window
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("constant", [(), ("u_ref", "R"), ("z_ref", "Q"), ("Q", "R")])
def test_window_slices_values_and_terminal_weight(constant):
    rng = np.random.default_rng(0)
    N = 12
    cost, args = random_cost(rng, N, constant)
    for start, stop in ((0, N), (0, 5), (3, 9), (4, N), (N - 1, N)):
        w = cost.window(start, stop)
        assert w.horizon_length == stop - start
        z_ref = args["z_ref"] if "z_ref" in constant else args["z_ref"][:, start:stop + 1]
        Q = args["Q"] if "Q" in constant else args["Q"][start:stop + 1]
        u_ref = args["u_ref"] if "u_ref" in constant else args["u_ref"][:, start:stop]
        R = args["R"] if "R" in constant else args["R"][start:stop]
        for mine, ref in ((w.z_ref, z_ref), (w.Q, Q), (w.u_ref, u_ref), (w.R, R)):
            assert mine.shape == ref.shape  # constant arguments stay constant
            np.testing.assert_array_equal(mine, ref)
        # terminal weight of the window = weight of the full cost at `stop` (Q_N when stop == N)
        zr, Qw, _, _ = w.expanded(stop - start)
        np.testing.assert_array_equal(Qw[-1], args["Q"] if "Q" in constant else args["Q"][stop])
        np.testing.assert_array_equal(zr[-1], args["z_ref"] if "z_ref" in constant else args["z_ref"][:, stop])
        z = rng.normal(size=(6, stop - start + 1))
        u = rng.normal(size=(2, stop - start))
        np.testing.assert_allclose(w.total(z, u), loop_cost(z, u, start=start, **args), rtol=1e-12)


def test_full_window_is_the_cost_and_windows_split_the_sum():
    rng = np.random.default_rng(1)
    N = 30
    cost, _ = random_cost(rng, N)
    z, u = rng.normal(size=(6, N + 1)), rng.normal(size=(2, N))
    assert cost.window(0, N).total(z, u) == pytest.approx(cost.total(z, u), rel=1e-13)
    s = 11  # the state term at s is counted once as terminal and once as running
    state_s = (z[:, s] - cost.z_ref[:, s]) @ cost.Q[s] @ (z[:, s] - cost.z_ref[:, s])
    split = cost.window(0, s).total(z[:, :s + 1], u[:, :s]) + cost.window(s, N).total(z[:, s:], u[:, s:])
    assert split - state_s == pytest.approx(cost.total(z, u), rel=1e-12)


def test_window_of_the_flip_keeps_the_waypoint_and_terminal_weights():
    cost = ilqr.flip_cost()
    w = cost.window(400, 1000)
    np.testing.assert_array_equal(w.Q[100], cost.Q[500])
    np.testing.assert_array_equal(w.Q[-1], np.diag([1e4] * 6))
    np.testing.assert_array_equal(w.z_ref[:, -1], [3, 0, 0, 0, 2 * np.pi, 0])
    assert w.u_ref.shape == (2,) and w.R.shape == (2, 2)


def test_window_of_a_constant_cost():
    cost = ilqr.QuadraticCost(np.ones(6), np.eye(6), HOVER, np.eye(2))
    w = cost.window(5, 25)
    assert w.horizon_length is None
    np.testing.assert_array_equal(w.Q, np.eye(6))


@pytest.mark.parametrize("start, stop, name", [(-1, 5, "start"), (5, 5, "stop"), (6, 5, "stop"), (0, 13, "stop"),
                                               (1.0, 5, "start"), (0, True, "stop"), ("0", 5, "start")])
def test_window_rejects_bad_bounds(start, stop, name):
    cost, _ = random_cost(np.random.default_rng(2), 12)
    with pytest.raises(ValueError, match=name):
        cost.window(start, stop)


# ---------------------------------------------------------------------------
# warm start
# ---------------------------------------------------------------------------
def test_shift_pads_with_hover_exactly():
    u = np.random.default_rng(3).normal(size=(2, 10))
    out = replanning.shift_controls(u, 3, 10)
    assert out.shape == (2, 10)
    np.testing.assert_array_equal(out[:, :7], u[:, 3:])
    np.testing.assert_array_equal(out[:, 7:], np.tile(HOVER[:, None], (1, 3)))
    np.testing.assert_array_equal(replanning.shift_controls(u, 2, 4), u[:, 2:6])  # truncated
    np.testing.assert_array_equal(replanning.shift_controls(u, 0, 10), u)
    np.testing.assert_array_equal(replanning.shift_controls(u, 12, 3), np.tile(HOVER[:, None], (1, 3)))
    np.testing.assert_array_equal(replanning.shift_controls(u, 8, 4, fill=[1.0, 2.0])[:, 2:], [[1, 1], [2, 2]])
    out[:] = 0.0
    assert np.all(u != 0.0)  # a copy, not a view


@pytest.mark.parametrize("args, name", [((-1, 5), "steps"), ((1, 0), "length"), ((1.5, 3), "steps")])
def test_shift_rejects_bad_arguments(args, name):
    with pytest.raises(ValueError, match=name):
        replanning.shift_controls(np.zeros((2, 5)), *args)


def test_closed_loop_guess_follows_the_plan_and_its_gains():
    cost = point_cost(60)
    plan = ilqr.solve(np.zeros(6), ilqr.hover_guess(60), cost)
    # from the planned state the feedback rollout is the plan itself, then hover
    guess, states = replanning.closed_loop_guess(ilqr.QUADROTOR, plan.z[:, 20], plan, 20, 50)
    assert guess.shape == (2, 50) and states.shape == (6, 51)
    np.testing.assert_allclose(guess[:, :40], plan.u[:, 20:], atol=1e-12)
    np.testing.assert_allclose(states[:, :41], plan.z[:, 20:], atol=1e-12)
    np.testing.assert_array_equal(guess[:, 40:], np.tile(HOVER[:, None], (1, 10)))
    np.testing.assert_array_equal(states, quadrotor.rollout(plan.z[:, 20], guess))
    # from a pushed state: u_n = u_plan + K (z_n - z_plan) along the model
    z = plan.z[:, 20] + np.array([0.1, 0.3, -0.1, 0.2, 0.05, -0.4])
    guess, states = replanning.closed_loop_guess(ilqr.QUADROTOR, z, plan, 20, 40)
    x = z.copy()
    for n in range(40):
        u = plan.u[:, 20 + n] + plan.K[20 + n] @ (x - plan.z[:, 20 + n])
        np.testing.assert_allclose(guess[:, n], u, atol=1e-12)
        x = quadrotor.step(x, u)
        np.testing.assert_allclose(states[:, n + 1], x, atol=1e-12)
    clipped, _ = replanning.closed_loop_guess(ilqr.QUADROTOR, z, plan, 20, 40, np.full(2, 2.9), np.full(2, 3.0))
    assert clipped.min() >= 2.9 and clipped.max() <= 3.0


def test_closed_loop_guess_falls_back_to_the_shift_on_overflow():
    cost = point_cost(30)
    plan = ilqr.solve(np.zeros(6), ilqr.hover_guess(30), cost)
    plan.K[:] = 1e200  # any deviation overflows
    guess, states = replanning.closed_loop_guess(ilqr.QUADROTOR, plan.z[:, 5] + 1.0, plan, 5, 30)
    assert states is None
    np.testing.assert_array_equal(guess, replanning.shift_controls(plan.u, 5, 30))


# ---------------------------------------------------------------------------
# the controller
# ---------------------------------------------------------------------------
def test_replanning_without_disturbance_reproduces_the_open_loop_optimum():
    N = 200
    cost = point_cost(N)
    best = ilqr.solve(np.zeros(6), ilqr.hover_guess(N), cost)
    for options in ({"replan_every": 1}, {"replan_every": 7, "max_iterations": 2}):
        ctrl = replanning.replanning_controller(cost, **options)
        t, z, u = quadrotor.simulate(np.zeros(6), ctrl, N)
        np.testing.assert_allclose(u, best.u, atol=1e-5)
        np.testing.assert_allclose(z, best.z, atol=1e-5)
        assert np.abs(z[:, N] - cost.z_ref[:, N]).max() < 0.02  # arrived, at rest
        assert ctrl.replan_steps == list(range(0, N, options["replan_every"]))
        assert len(ctrl.solve_times) == N and min(ctrl.solve_times) > 0
        assert cost.window(0, N).total(z, u) == pytest.approx(best.cost, rel=1e-8)


def test_receding_horizon_mpc_on_a_cost_without_horizon_reaches_the_target():
    # constant reference and weights: the cost has no N, the controller runs as long as it is called
    target = np.array([1.0, 0.0, 0.5, 0.0, 0.0, 0.0])
    cost = ilqr.QuadraticCost(target, np.diag([10.0, 1, 10, 1, 1, 1]), HOVER, 0.1 * np.eye(2))
    ctrl = replanning.replanning_controller(cost, horizon_length=100, replan_every=5, max_iterations=2)
    t, z, u = quadrotor.simulate(np.zeros(6), ctrl, 400)
    assert np.abs(z[:, -1] - target).max() < 0.02
    assert ctrl.plan.u.shape[1] == 100  # the windows never shrink
    assert ctrl.replan_steps == list(range(0, 400, 5))


def test_two_controllers_do_not_share_state():
    N = 100
    cost = point_cost(N)
    first, second = replanning.replanning_controller(cost, replan_every=5), replanning.replanning_controller(cost, replan_every=5)
    _, z_first, _ = quadrotor.simulate(np.zeros(6), first, N, disturbance=True, seed=0)
    assert second.plan is None and second.solve_times == [] and second.replan_steps == []
    _, z_second, _ = quadrotor.simulate(np.zeros(6), second, N)
    _, z_fresh, _ = quadrotor.simulate(np.zeros(6), replanning.replanning_controller(cost, replan_every=5), N)
    np.testing.assert_array_equal(z_second, z_fresh)
    assert first.solve_times is not second.solve_times and first.plan is not second.plan
    assert not np.array_equal(z_first, z_second)


def test_controller_follows_one_run_forward_and_reset_restarts():
    cost = point_cost(50)
    ctrl = replanning.replanning_controller(cost, replan_every=3)
    quadrotor.simulate(np.zeros(6), ctrl, 50)
    with pytest.raises(ValueError, match="reset"):
        ctrl(np.zeros(6), 0)
    ctrl.reset()
    assert ctrl.plan is None and ctrl.solve_times == []
    ctrl(np.zeros(6), 0)
    assert ctrl.replan_steps == [0]


def test_replanning_with_bounds_stays_within_them():
    N = 150
    cost = point_cost(N, target=(1.0, 0.0, 1.0, 0.0, 0.0, 0.0))
    ctrl = replanning.replanning_controller(cost, replan_every=10, u_min=2.0, u_max=4.5)
    _, z, u = quadrotor.simulate(np.zeros(6), ctrl, N, disturbance=True, seed=4)
    assert u.min() >= 2.0 and u.max() <= 4.5


@pytest.fixture(scope="module")
def flip_plan():
    cost = ilqr.flip_cost()
    return cost, ilqr.solve(np.zeros(6), ilqr.hover_guess(1000), cost)


def test_replanning_lands_the_flip_where_the_fixed_gains_miss(flip_plan):
    # seeds 5 and 64: the push at t = 9 s leaves the fixed-gain policy 0.155 m from the
    # final point (seed 5) or still moving at vx = 0.38 m/s (seed 64); docs/robustness.json
    cost, plan = flip_plan
    checks = ilqr.task_checks(cost)
    fixed = ilqr.robustness_study(lambda: plan.policy, [5, 64], checks)
    replanned = ilqr.robustness_study(lambda: replanning.replanning_controller(cost, replan_every=10, u_init=plan.u),
                                      [5, 64], checks)
    assert not fixed.success.any()
    assert replanned.success.all()
    assert replanned.replans.tolist() == [100, 100]


def test_mpc_controller_refuses_the_replanning_arguments(flip_plan):
    # earlier versions built the re-planning controller from these, dropping the other arguments
    cost, plan = flip_plan
    with pytest.raises(TypeError, match="replan_every"):
        ilqr.mpc_controller(cost, replan_every=10, max_iterations=1, u_init=plan.u)
    with pytest.raises(TypeError, match="horizn"):
        mpc.mpc_controller(cost, horizn=10)
    ctrl = replanning.replanning_controller(cost, replan_every=10, max_iterations=1, u_init=plan.u)
    assert isinstance(ctrl, replanning.ReplanningController) and ctrl.replan_every == 10 and ctrl.horizon_length is None


# ---------------------------------------------------------------------------
# bad arguments
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, name", [
    ({"horizon_length": 0}, "horizon_length"), ({"horizon_length": 2.5}, "horizon_length"),
    ({"horizon_length": True}, "horizon_length"),
    ({"replan_every": 0}, "replan_every"), ({"replan_every": 1.0}, "replan_every"),
    ({"horizon_length": 5, "replan_every": 6}, "replan_every"),
    ({"max_iterations": -1}, "max_iterations"), ({"first_iterations": -2}, "first_iterations"),
    ({"u_init": np.zeros((3, 10))}, "u_init"), ({"u_min": 5.0, "u_max": 1.0}, "u_min"),
])
def test_replanning_controller_rejects_bad_arguments(kwargs, name):
    with pytest.raises(ValueError, match=name):
        replanning.replanning_controller(point_cost(20), **kwargs)


@pytest.mark.parametrize("name", ["z0", "z_init", "z_min", "max_iter"])
def test_replanning_controller_refuses_options_it_does_not_pass_on(name):
    with pytest.raises(TypeError, match=name):
        replanning.replanning_controller(point_cost(20), **{name: np.zeros(6)})


def test_replanning_controller_rejects_bad_cost_and_steps():
    with pytest.raises(ValueError, match="cost"):
        replanning.replanning_controller("flip")
    with pytest.raises(ValueError, match="horizon"):
        replanning.replanning_controller(ilqr.QuadraticCost(np.zeros(6), np.eye(6), HOVER, np.eye(2)))
    ctrl = replanning.replanning_controller(point_cost(20))
    for i in (-1, 20, 1.0):
        with pytest.raises(ValueError, match="^i "):
            ctrl(np.zeros(6), i)
    with pytest.raises(ValueError, match="^z "):
        ctrl(np.zeros(5), 0)
