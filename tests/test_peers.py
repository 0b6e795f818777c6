"""``benchmarks/peers.py``: the field's solvers (crocoddyl, mim-solvers, TinyMPC) on our problem.

The peers are benchmark-only dependencies (``benchmarks/requirements.txt``): each test that needs
one skips without it (``pytest.importorskip``), so CI runs only the peer-free tests.  Oracles: our
model's ``step``, ``linearize`` and the cost's arrays for the crocoddyl action model (and central
differences of its ``data.cost`` for the derivative convention), ``crocoddyl.ActionModelLQR`` for
crocoddyl's own convention, ``ilqr.solve`` for our rows, numpy's percentiles written out by hand.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import ilqr
import quadrotor

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def peers(benchmark_script):
    return benchmark_script("peers")


@pytest.fixture(scope="module")
def quick(peers):
    return peers.FlipProblem(quick=True)


@pytest.fixture(scope="module")
def optima(peers, quick):
    return {label: row["J"] for label, row in peers.ours_rows(quick, runs=1).items()}


def need(name):
    """Skip unless peer ``name`` imports (mim_solvers needs crocoddyl imported first)."""
    if name == "mim_solvers":
        pytest.importorskip("crocoddyl")
    return pytest.importorskip(name)


# ---------------------------------------------------------------------------
# without any peer
# ---------------------------------------------------------------------------
def test_script_imports_without_peers_and_has_help(peers, capsys):
    assert callable(peers.main) and "crocoddyl" not in dir(peers)
    with pytest.raises(SystemExit) as exit_info:
        peers.main(["--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    assert "--quick" in text and "--json" in text and "--seeds" in text
    run = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "peers.py"), "--help"], capture_output=True,
                         text=True, cwd=ROOT, timeout=120)
    assert run.returncode == 0, run.stderr
    assert "--quick" in run.stdout


def test_time_statistics_on_a_known_array(peers):
    seconds = np.arange(1, 101) / 1000.0  # 1, 2, ..., 100 ms, shuffled
    stats = peers.time_statistics(np.random.default_rng(0).permutation(seconds))
    # linear interpolation between order statistics: rank 0.5 * 99 = 49.5 and 0.99 * 99 = 98.01
    assert stats["calls"] == 100
    assert stats["p50"] == pytest.approx(50.5, rel=1e-12)
    assert stats["p99"] == pytest.approx(99.01, rel=1e-12)
    assert stats["max"] == pytest.approx(100.0, rel=1e-12)
    assert stats["over_stall"] == 90  # 11..100 ms are over 10 ms
    assert peers.time_statistics([0.004, 0.011, 0.002], stall=0.003)["over_stall"] == 2
    with pytest.raises(ValueError):
        peers.time_statistics([])


def test_flight_success_is_the_stated_test(peers):
    N, target = 300, peers.HOVER_TARGET
    z = np.tile(target[:, None], (1, N + 1))
    u = np.tile(quadrotor.U_HOVER[:, None], (1, N))
    assert peers.flight_success(z, u)[:2] == (True, 0.0)
    early = z.copy()
    early[0, 101 + peers.SETTLE_STEPS - 1] += 0.5  # before the push at state 101 has settled: not checked
    assert peers.flight_success(early, u)[0]
    late = z.copy()
    late[2, 101 + peers.SETTLE_STEPS] += 0.31  # settled: 0.31 m > 0.3 m fails
    ok, worst, _ = peers.flight_success(late, u)
    assert not ok and worst == pytest.approx(0.31)
    end = z.copy()
    end[0, N] = target[0] + 0.29
    assert peers.flight_success(end, u)[0]
    for bad in (-1e-6, 10.0 + 1e-6):
        thrust = u.copy()
        thrust[1, 7] = bad
        assert not peers.flight_success(z, thrust)[0]


def test_better_start_prefers_converged_then_lower_J_then_faster(peers):
    def row(J, converged=True, wall=1.0):
        return {"J": J, "converged": converged, "wall_s": wall}

    assert peers.better_start(row(3200.0), row(3197.3)) == "state"
    assert peers.better_start(row(3197.3), row(3200.0)) == "hover"
    assert peers.better_start(row(3197.3, converged=False), row(3300.0)) == "state"
    assert peers.better_start(row(3300.0), row(3197.3, converged=False)) == "hover"
    assert peers.better_start(row(3197.3, wall=2.0), row(3197.3 * (1 + 1e-12), wall=1.0)) == "state"
    assert peers.better_start(row(3197.3, wall=1.0), row(3197.3, wall=2.0)) == "hover"


def test_our_quick_numbers_are_what_ilqr_solve_gives(peers, quick):
    rows = peers.ours_rows(quick, runs=1)
    assert set(rows) == set(peers.CONSTRAINTS)
    model = quadrotor.model(**peers.QUICK_ROBOT)
    cost = ilqr.flip_cost(model)
    for label, constraints in peers.CONSTRAINTS.items():
        res = ilqr.solve(np.zeros(6), cost=cost, **constraints)
        row = rows[label]
        assert row["iterations"] == res.iterations and row["converged"] == res.converged
        assert row["J_solver"] == res.cost
        z = np.zeros((6, quick.N + 1))
        for n in range(quick.N):
            z[:, n + 1] = model.step(z[:, n], res.u[:, n])
        assert row["J"] == pytest.approx(cost.total(z, res.u), rel=1e-12)
        assert row["J"] == pytest.approx(res.cost, rel=1e-9)
    assert rows["free"]["J"] <= rows["0<=u<=10"]["J"] <= rows["0<=u<=10, y>=0"]["J"]


def test_peer_status_names_a_version_or_a_reason(peers):
    status = peers.peer_status()
    assert set(status) == {"crocoddyl", "mim_solvers", "tinympc"}
    for entry in status.values():
        assert entry["version"] if entry["available"] else entry["reason"]


def stage_cost(dz, Q, du=None, R=None):
    return float(dz @ Q @ dz + (0.0 if du is None else du @ R @ du))


@pytest.mark.parametrize("robot", ["course", "2025"])
def test_action_model_is_our_step_jacobians_and_cost(peers, robot):
    crocoddyl = need("crocoddyl")
    problem = peers.FlipProblem(quick=robot == "2025")
    model, cost, N = problem.model, problem.cost, problem.N
    zr, Q, ur, R = cost.expanded(N)
    Action = peers.action_model_class()
    rng = np.random.default_rng(3)
    for n in (0, 1, N // 2, N - 1):  # N // 2: the waypoint's weights
        node = Action(model, zr[n], Q[n], ur[n], R[n])
        data = node.createData()
        x = rng.normal(size=6) + zr[n]
        u = rng.uniform(0, 10, 2)
        node.calc(data, x, u)
        node.calcDiff(data, x, u)
        A, B = model.linearize(x, u)
        np.testing.assert_allclose(data.xnext, model.step(x, u), rtol=0, atol=1e-12)
        assert data.cost == pytest.approx(stage_cost(x - zr[n], Q[n], u - ur[n], R[n]), rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(data.Fx, A, rtol=0, atol=1e-12)
        np.testing.assert_allclose(data.Fu, B, rtol=0, atol=1e-12)
        np.testing.assert_allclose(data.Lx, 2 * Q[n] @ (x - zr[n]), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(data.Lu, 2 * R[n] @ (u - ur[n]), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(data.Lxx, 2 * Q[n], rtol=0, atol=1e-12)
        np.testing.assert_allclose(data.Luu, 2 * R[n], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(data.Lxu, np.zeros((6, 2)))
    terminal = Action(model, zr[N], Q[N])
    data = terminal.createData()
    x = rng.normal(size=6) + zr[N]
    terminal.calc(data, x)
    terminal.calcDiff(data, x)
    assert data.cost == pytest.approx(stage_cost(x - zr[N], cost.Q_N), rel=1e-12)
    np.testing.assert_allclose(data.Lx, 2 * cost.Q_N @ (x - zr[N]), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(data.Lxx, 2 * cost.Q_N, rtol=0, atol=1e-12)
    assert isinstance(terminal, crocoddyl.ActionModelAbstract)


def test_action_model_bounds_and_constraints(peers):
    need("crocoddyl")
    model = quadrotor.model()
    Action = peers.action_model_class()
    x, u = np.array([0.1, 0.2, -0.3, 0.4, 0.5, 0.6]), np.array([1.5, 7.0])
    box = Action(model, np.zeros(6), np.eye(6), quadrotor.U_HOVER, np.eye(2), u_limits=(0.0, 10.0))
    assert box.has_control_limits and box.ng == 0
    np.testing.assert_array_equal(box.u_lb, [0, 0])
    np.testing.assert_array_equal(box.u_ub, [10, 10])
    node = Action(model, np.zeros(6), np.eye(6), quadrotor.U_HOVER, np.eye(2), u_constraints=(0.0, 10.0), ground=True)
    assert node.ng == 3 and not node.has_control_limits
    data = node.createData()
    node.calc(data, x, u)
    node.calcDiff(data, x, u)
    np.testing.assert_array_equal(data.g, [1.5, 7.0, -0.3])
    np.testing.assert_array_equal(node.g_lb, [0, 0, 0])
    np.testing.assert_array_equal(node.g_ub, [10, 10, np.inf])
    Gx = np.zeros((3, 6))
    Gx[2, 2] = 1
    np.testing.assert_array_equal(data.Gx, Gx)
    np.testing.assert_array_equal(data.Gu, np.vstack([np.eye(2), np.zeros((1, 2))]))
    terminal = Action(model, np.zeros(6), np.eye(6), ground=True)
    data = terminal.createData()
    terminal.calc(data, x)
    assert terminal.ng == 1
    np.testing.assert_array_equal(data.g, [-0.3])


def test_crocoddyl_cost_convention(peers, quick):
    """crocoddyl's derivatives are those of ``data.cost`` (the 1/2 is in how a model writes its cost,
    as ActionModelLQR does); ours has no 1/2, so crocoddyl's total cost is our J."""
    crocoddyl = need("crocoddyl")
    rng = np.random.default_rng(5)
    lqr = crocoddyl.ActionModelLQR(6, 2, False)
    data = lqr.createData()
    x, u = rng.normal(size=6), rng.normal(size=2)
    lqr.calc(data, x, u)
    lqr.calcDiff(data, x, u)
    expected = 0.5 * x @ lqr.Q @ x + 0.5 * u @ lqr.R @ u + x @ lqr.N @ u + lqr.q @ x + lqr.r @ u
    assert data.cost == pytest.approx(expected, rel=1e-12)
    np.testing.assert_allclose(data.Lxx, lqr.Q, rtol=1e-12)
    np.testing.assert_allclose(data.Lx, lqr.Q @ x + lqr.N @ u + lqr.q, rtol=1e-12, atol=1e-12)
    # ours: Lx is the gradient of data.cost itself (central differences), no factor 2 missing or extra
    zr, Q, ur, R = quick.cost.expanded(quick.N)
    node = peers.action_model_class()(quick.model, zr[10], Q[10], ur[10], R[10])
    d = node.createData()
    x = rng.normal(size=6)
    u = quick.model.u_hover + rng.normal(size=2)
    node.calcDiff(d, x, u)
    h = 1e-6
    for j in range(6):
        e = np.zeros(6)
        e[j] = h
        node.calc(d, x + e, u)
        up = d.cost
        node.calc(d, x - e, u)
        assert (up - d.cost) / (2 * h) == pytest.approx(d.Lx[j], rel=1e-6, abs=1e-7)
    # the whole problem: crocoddyl's total cost of a trajectory is cost.total
    timer = peers.CallbackTimer()
    prob = peers.shooting_problem(quick, {}, "limits", timer)
    u = quick.model.u_hover[:, None] + 0.3 * rng.normal(size=(2, quick.N))
    z = quick.rollout(u)
    J = prob.calc([c for c in z.T], [c for c in u.T])
    assert J == pytest.approx(quick.cost.total(z, u), rel=1e-12)
    assert timer.calc_calls == quick.N + 1


def test_crocoddyl_solvers_reach_our_optimum_or_above(peers, quick, optima):
    crocoddyl = need("crocoddyl")
    rows = peers.peer_rows(quick, "crocoddyl", peers.QUICK_MAX_ITERATIONS, optima)
    assert set(rows) == {"crocoddyl FDDP, free", "crocoddyl BoxFDDP, 0<=u<=10"}
    for entry in rows.values():
        assert entry["better"] in ("hover", "state")
        for start in ("hover", "state"):
            check_row(entry[start], optima)
    # FDDP's free flip from our state guess: within 1e-5 of our optimum after 100 iterations
    assert rows["crocoddyl FDDP, free"]["state"]["J_relative"] < 1e-5
    # the problem's data keep the constant Hessians written at creation through a solve
    timer = peers.CallbackTimer()
    prob = peers.shooting_problem(quick, {}, "limits", timer)
    z, u, _ = quick.starts()["hover"]
    solver = crocoddyl.SolverFDDP(prob)
    solver.solve([c for c in z.T], [c for c in u.T], 5, True)
    zr, Q, ur, R = quick.cost.expanded(quick.N)
    for n in (0, quick.N // 2, quick.N - 1):
        np.testing.assert_array_equal(prob.runningDatas[n].Lxx, 2 * Q[n])
        np.testing.assert_array_equal(prob.runningDatas[n].Luu, 2 * R[n])
    assert timer.calc_calls > 0 and timer.diff_calls > 0


def check_row(row, optima):
    """A peer's row: finite J not below our optimum (a tolerance of 1e-6 relative), consistent times."""
    optimum = optima[row["constraints"]]
    assert np.isfinite(row["J"]) and np.isfinite(row["J_solver"])
    assert row["J"] >= optimum - 1e-6 * abs(optimum), row
    assert row["violation"] < 1e-5
    assert row["J_relative"] == pytest.approx((row["J"] - optimum) / abs(optimum))
    assert 0 < row["iterations"] <= row["max_iterations"]
    # the crossing per call is measured apart from the solve, so on a busy machine the callbacks' share
    # (and the compiled estimate, wall minus the callbacks plus a compiled model's calls) is noisy
    assert 0 < row["inside_callbacks_s"] <= row["callbacks_s"] <= row["wall_s"] * 1.15
    assert row["inside_callbacks_s"] <= row["wall_s"]
    assert 0 < row["callback_share"] <= 1.15
    assert np.isfinite(row["compiled_estimate_s"]) and row["compiled_estimate_s"] < row["wall_s"]
    assert row["calc_calls"] > 0 and row["calcDiff_calls"] > 0


# ---------------------------------------------------------------------------
# mim-solvers
# ---------------------------------------------------------------------------
def test_mim_solvers_reach_our_optimum_or_above(peers, quick, optima):
    need("mim_solvers")
    rows = peers.peer_rows(quick, "mim_solvers", peers.QUICK_MAX_ITERATIONS, optima)
    assert set(rows) == {"mim-solvers SQP, free", "mim-solvers CSQP, 0<=u<=10", "mim-solvers CSQP, 0<=u<=10, y>=0"}
    for entry in rows.values():
        for start in ("hover", "state"):
            check_row(entry[start], optima)
    # the ground holds on the rollout of CSQP's controls up to its tolerance
    assert rows["mim-solvers CSQP, 0<=u<=10, y>=0"]["state"]["violation"] < 1e-5


# ---------------------------------------------------------------------------
# TinyMPC
# ---------------------------------------------------------------------------
def test_tinympc_and_ours_fly_the_pushed_hover(peers):
    need("tinympc")
    rows = peers.realtime_rows([0], steps=200)
    assert set(rows) == {"ours (mpc_controller)", "TinyMPC"}
    for row in rows.values():
        assert row["wall_ms"]["calls"] == row["cpu_ms"]["calls"] == 200
        for stats in (row["wall_ms"], row["cpu_ms"]):
            assert 0 < stats["p50"] <= stats["p99"] <= stats["max"]
        (flight,) = row["per_flight"]
        assert peers.U_MIN - 1e-9 <= flight["thrust"][0] <= flight["thrust"][1] <= peers.U_MAX + 1e-9
        assert flight["max_error_m"] < 1.0
        assert row["successes"] == int(flight["success"])
    assert rows["TinyMPC"]["per_flight"][0]["admm_iterations_max"] >= 1


def test_tinympc_holds_the_target_at_rest(peers):
    need("tinympc")
    controller = peers.TinyMPCHover()
    with peers.quiet_stdout():
        u = controller(peers.HOVER_TARGET, 0)
    np.testing.assert_allclose(u, quadrotor.U_HOVER, atol=1e-6)
