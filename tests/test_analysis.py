"""analysis: the notebook's metrics, tables and figure descriptions."""
from __future__ import annotations

import functools
import io
from types import SimpleNamespace

import matplotlib
import numpy as np
import pytest
from matplotlib.figure import Figure

matplotlib.use("Agg")  # before pyplot: the figures are drawn off screen
import matplotlib.pyplot as plt  # noqa: E402

from planar_quadrotor import analysis  # noqa: E402
import ilqr  # noqa: E402
import lqr  # noqa: E402
import quadrotor  # noqa: E402
from planar_quadrotor import study  # noqa: E402


def test_rms_and_distances():
    assert analysis.rms([3.0, -4.0]) == pytest.approx(np.sqrt(12.5))
    assert isinstance(analysis.rms(np.ones((2, 3))), float)
    z = np.zeros((6, 3))
    z[0], z[2] = [0.0, 3.0, 1.0], [0.0, 4.0, 1.0]
    np.testing.assert_allclose(analysis.distance_to(z, (0.0, 0.0)), [0.0, 5.0, np.sqrt(2)])
    z_ref = np.zeros((6, 3))
    z_ref[0] = 1.0
    np.testing.assert_allclose(analysis.position_error(z, z_ref), np.hypot(z[0] - 1.0, z[2]))


def test_settle_time():
    t = np.arange(5) * 0.5
    z = np.zeros((6, 5))
    assert analysis.settle_time(t, z, (0.0, 0.0)) == 0.0
    z[0] = [1.0, 1.0, 0.0, 0.0, 0.0]  # far at steps 0, 1: settled from step 2
    assert analysis.settle_time(t, z, (0.0, 0.0)) == 1.0
    z[0, -1] = 1.0  # still far at the end
    assert analysis.settle_time(t, z, (0.0, 0.0)) == np.inf
    assert analysis.settle_time(t, z, (0.0, 0.0), tol=2.0) == 0.0


def test_reference_mismatch_is_zero_on_a_trajectory_and_shaped_6_by_N():
    u = quadrotor.U_HOVER[:, None] + 0.1 * np.random.default_rng(0).normal(size=(2, 20))
    z = quadrotor.rollout(np.zeros(6), u)
    c = analysis.reference_mismatch(z, u)
    assert c.shape == (6, 20)
    np.testing.assert_allclose(c, 0.0, atol=1e-14)
    # the constant-angle circle: the centripetal acceleration the hover thrust does not give
    z_ref, u_ref = lqr.circle_reference(0.0, horizon_length=1000)
    c = analysis.reference_mismatch(z_ref, u_ref)
    assert np.abs(c[1]).max() == pytest.approx((2 * np.pi / 10) ** 2 * quadrotor.DELTA_T, rel=1e-2)  # r w^2 dt


def test_table_aligns_entries_under_headers():
    table = analysis.Table([analysis.Column("name", "name", 6), analysis.Column("x", "x [m]", 7, ".2f"),
                            analysis.Column("ok", "ok", 5, align=">")], title="demo")
    table.rows += [dict(name="a", x=1.0, ok=str(True)), dict(name="bb", x=-12.345, ok=str(False))]
    assert str(table).splitlines() == ["demo", "name     x [m]    ok", "a         1.00  True",
                                       "bb      -12.35 False"]
    assert table.column("x") == [1.0, -12.345]


def test_compare_hover_weights_matches_a_direct_simulation():
    Q, R = np.eye(6), np.eye(2)
    table = analysis.compare_hover_weights({"Q = I": (Q, R)}, target=(1.0, 1.0), horizon_length=300, seed=1)
    ctrl = lqr.hover_controller(1.0, 1.0, Q, R)
    t, z, u = quadrotor.simulate(np.zeros(6), ctrl, 300)
    row = table.rows[0]
    assert row["u_max"] == u.max() and row["u_min"] == u.min()
    assert row["settle"] == analysis.settle_time(t, z, (1.0, 1.0))
    assert len(str(table).splitlines()) == 2


def test_circle_linearization_and_tracking_tables():
    table = analysis.circle_linearization((0.0, np.pi / 4), horizon_length=200)
    assert [r["dA"] for r in table.rows] == [0.0, 0.0]
    # d vx / d theta over one step at hover thrust: -g cos(theta) dt
    assert table.rows[1]["A_vx"] == pytest.approx(-quadrotor.GRAVITY * np.cos(np.pi / 4) * quadrotor.DELTA_T)
    z_ref, u_ref = lqr.circle_reference(0.0, horizon_length=200)
    tracker = lqr.tracking_controller(z_ref, u_ref, np.diag([100.0, 10, 100, 10, 1, 1]), np.eye(2))
    t, z, u = quadrotor.simulate(z_ref[:, 0], tracker, 200)
    m = analysis.tracking_metrics(z_ref, z, u, second_half_from=100)
    assert m["rms_pos"] == analysis.rms(analysis.position_error(z, z_ref))
    assert m["mean_theta"] == z[4, 100:].mean()
    text = str(analysis.tracking_table({(0.0, False): (z_ref, t, z, u)}))
    assert "False" in text and f"{m['rms_pos']:.3f}" in text


def test_seed_study_counts_turnovers():
    z_ref, u_ref = lqr.circle_reference(0.0, horizon_length=100)
    table = analysis.seed_study(z_ref, u_ref, {"Q": np.eye(6)}, np.eye(2), seeds=range(2))
    row = table.rows[0]
    assert row["flipped"] == 0 and row["per_seed"].shape == (2,)
    assert row["max"] >= row["median"] and round(row["max"], 2) == row["per_seed"].max()


def test_quadratic_model_error_is_rounding_for_the_quadratic_cost():
    cost = ilqr.vertical_pose_cost()
    u = ilqr.hover_guess(1000)
    z = quadrotor.rollout(np.zeros(6), u)
    err = analysis.quadratic_model_error(cost, z, u, seed=0)
    assert abs(err) < 1e-6 * cost.total(z, u) + 1e-6


def test_replays_and_solver_table():
    cost = ilqr.vertical_pose_cost()
    result = ilqr.solve(np.zeros(6), ilqr.hover_guess(1000), cost)
    replays = analysis.replay_under_disturbance(result, seed=3, horizon_length=1000)
    assert set(replays) == {"feedback policy", "open loop"}
    t, z, u = replays["feedback policy"]
    np.testing.assert_array_equal(z, quadrotor.simulate(np.zeros(6), result.policy, 1000, disturbance=True, seed=3)[1])
    for final in ("state", "distance"):
        lines = str(analysis.replay_table(replays, final=final)).splitlines()
        assert len(lines) == 3 and lines[1].startswith("feedback policy")
    lines = str(analysis.solver_table([result])).splitlines()
    assert lines[1].split()[:2] == [result.method, str(result.iterations)]


def test_figure_description_uses_titles_and_axis_labels():
    fig = Figure()
    fig.suptitle("hover")
    a, b = fig.subplots(1, 2)
    a.set(title="path", xlabel="x [m]", ylabel="y [m]")
    b.set(xlabel="time [s]", ylabel="thrust [N]")
    assert analysis.figure_description(fig) == "Figure: hover. Panels: path, y [m] against x [m]; thrust [N] against time [s]"
    assert analysis.figure_description(Figure()) == "Figure"


def test_enable_figure_alt_text_keeps_the_image_and_adds_metadata():
    formatters = pytest.importorskip("IPython.core.formatters")

    class Shell:
        display_formatter = formatters.DisplayFormatter()

    shell = Shell()
    png = shell.display_formatter.formatters["image/png"]
    png.for_type(Figure, lambda fig: b"PNG bytes")
    fig = Figure()
    fig.subplots().set(title="t", xlabel="x", ylabel="y")
    assert analysis.enable_figure_alt_text(shell) and analysis.enable_figure_alt_text(shell)  # idempotent
    data, metadata = shell.display_formatter.format(fig)
    assert data["image/png"] == b"PNG bytes"
    assert metadata["image/png"] == {"alt": "Figure: Plot: t, y against x"}
    assert analysis.enable_figure_alt_text() is False  # not in IPython


# --------------------------------------------------------------------------- Part 5


def fake_report():
    """A stored study in the structure of benchmarks/robustness.py, two controllers, seeds 0..2."""
    def controller(success, lowest, constrained, p50, bound):
        return {"success_rate": float(np.mean(success)), "checks_rate": 1.0, "constrained": constrained,
                "thrust_inside_rate": 1.0 if constrained else 0.0, "above_floor_rate": float(np.mean(np.array(lowest) >= -0.05)),
                "lowest_altitude_m": {"min": min(lowest), "median": float(np.median(lowest))},
                "ms_per_call": {"p50": p50, "p99": 2 * p50, "max": 3 * p50}, "mean_ms_per_step": p50,
                "cpu_ms_per_call": {"p50": p50, "p99": 2 * p50, "max": 2.5 * p50}, "calls_over_10ms": 1, "bound": bound,
                "per_seed": {"success": success, "lowest_altitude_m": lowest},
                "call_ms_histogram": {"bins": [0.0, 1.0, 2.0, 20.0], "counts": [90, 9, 1]}}
    return {"seeds": [0, 2], "floor_m": -0.05, "limits_N": [0.0, 10.0],
            "date": "2026-01-01 00:00:00", "commit": "abc1234", "machine": {"cpus": 2, "python": "3.11", "numpy": "2.0"},
            "offline_s": {"plan": 0.5}, "reference": {"J": 3431.0, "iterations": 36, "thrust_range_N": [0.9, 7.9]},
            "process_pool": {"serial_s": 90.0, "pool_s": 50.0, "workers": 2, "speedup": 1.8, "identical_results": True},
            "oracle": {"failed": 2, "unreachable": 1, "per_seed": {"1": {"reachable": False}, "2": {"reachable": True}}},
            "push_bound": {"model": {"best_height_m": 0.0, "bound": 0.5, "push_after_step": 900, "heights_m": {
                "0": {"correctable_rate": 0.5, "uncorrectable_seeds": [1]}}}},
            "controllers": {"real-time MPC": controller([True, False, False], [-0.004, 0.0, -0.002], True, 0.7, "model"),
                            "fixed-gain": controller([True, True, False], [-0.5, -0.6, -0.7], False, 0.003, None)}}


def test_call_time_statistics_in_ms():
    stats = study.call_time_statistics([0.003, 0.001, 0.002])
    assert stats["p50"] == pytest.approx(2.0) and stats["max"] == pytest.approx(3.0)
    assert stats["p99"] == pytest.approx(2.98)  # linear interpolation: rank 0.99 * 2
    with pytest.raises(ValueError, match="empty"):
        study.call_time_statistics([])


def test_check_errors_agree_with_the_robustness_study():
    target = np.array([1.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    checks = [study.SuccessCheck("mid", 40, target, 0.05, 0.1), study.SuccessCheck("end", 80, target, 0.05, 0.1, 0.05)]
    make = functools.partial(lqr.hover_controller, 1.0, 1.0)
    res = study.robustness_study(make, [0, 1], checks, z0=target, keep_trajectories=True)
    for k, (_, z, _) in enumerate(res.trajectories):
        for c in checks:
            e = analysis.check_errors(z, c)
            assert e["position"] == pytest.approx(res.errors[c.name]["position"][k], rel=1e-12)
            assert e["angle"] == pytest.approx(res.errors[c.name]["angle"][k], rel=1e-12)
            assert e["passed"] == bool(res.passed[c.name][k])
        assert np.isnan(analysis.check_errors(z, checks[0])["velocity"])
    z = np.zeros((6, 3))
    z[:, 2] = [3.0, 0.2, 4.0, 0.0, 0.05, 0.0]
    e = analysis.check_errors(z, study.SuccessCheck("c", 2, np.zeros(6), 5.0, 0.1, 0.1))
    assert (e["position"], e["velocity"], e["passed"]) == (5.0, 0.2, False)  # the velocity fails it


def test_constrained_plans_table_reports_each_solve():
    z = np.zeros((6, 4))
    z[2] = [0.0, -0.8, 0.5, 0.0]
    res = SimpleNamespace(cost=3333.8157, iterations=32, solve_time=0.37, u=np.array([[0.0, 1.0, 7.99], [2.0, 3, 4]]), z=z)
    table = analysis.constrained_plans_table({"0 <= u <= 10 N": res})
    row = table.rows[0]
    assert (row["J"], row["u_min"], row["u_max"], row["lowest"]) == (3333.8157, 0.0, 7.99, -0.8)
    line = str(table).splitlines()[1]
    assert line.split()[-6:] == ["3333.816", "32", "0.37", "0.00", "7.99", "-0.800"]


def test_flight_table_scores_the_checks_and_the_call_times():
    z = np.zeros((6, 3))
    z[2] = [0.0, -0.01, 0.0]
    z[:, 2] += [3.0, 0.0, 0.02, 0.3, 6.28, 0.0]
    checks = [study.SuccessCheck("final", 2, np.array([3.0, 0, 0, 0, 6.28, 0]), 0.1, 0.1, 0.1)]
    table = analysis.flight_table({"live": (z, np.array([[0.5, 9.5], [1.0, 2.0]]), [0.001, 0.002, 0.004])}, checks)
    row = table.rows[0]
    assert row["final_pos"] == pytest.approx(0.02) and row["final_vel"] == pytest.approx(0.3)
    assert row["final_ok"] == "False"  # 0.3 m/s > 0.1
    assert (row["lowest"], row["u_min"], row["u_max"], row["max"]) == (-0.01, 0.5, 9.5, pytest.approx(4.0))
    no_times = analysis.flight_table({"plan": (z, np.ones((2, 2)), None)}, checks).rows[0]
    assert np.isnan(no_times["p50"])
    assert "final pos [m]" in str(table).splitlines()[0]


def test_study_table_lists_every_stored_controller_against_its_bound():
    report = fake_report()
    table = analysis.study_table(report)
    assert table.column("name") == list(report["controllers"])
    assert table.column("bound") == ["50%", "-"]
    lines = str(table).splitlines()
    assert lines[0].startswith("3 seeds (0..2)")
    assert lines[2].split()[:4] == ["real-time", "MPC", "33%", "50%"]
    assert lines[3].split()[-5:] == ["0.00", "0.01", "0.0", "0.0", "1"]  # p50, p99, max, CPU max, slow calls
    wide = analysis.study_table(report, wide=True)
    assert wide.column("inside") == [1.0, 0.0]


def test_stored_study_summary_quotes_the_bounds_the_oracle_and_the_pool():
    text = analysis.stored_study_summary(fake_report())
    assert "commit abc1234" in text and "identical results: True" in text
    assert "2 failed nominal real-time runs" in text and "check in 1, some could in 1 (seeds [2])" in text
    assert "bound (model): from rest on the target before the push after step 900, 50% of the seeds' pushes " \
           "can be corrected; not seeds [1]" in text
    older = fake_report()
    del older["push_bound"], older["process_pool"]
    assert "bound (" not in analysis.stored_study_summary(older)


def test_estimation_figures_and_the_plan_table():
    sim = quadrotor.simulate(np.zeros(6), lambda z, i: quadrotor.U_HOVER, 20, measurement_std=0.01, seed=0)
    est = SimpleNamespace(estimates=sim.z[:, :-1] + 0.001, estimate_std=np.full((6, 20), 0.001))
    fig = analysis.plot_estimation(sim, est)
    assert [ax.get_xlabel() for ax in fig.axes] == ["x [m]", "time [s]", "time [s]"]
    fig = analysis.plot_estimation_error(sim, est)
    assert len(fig.axes) == 6 and fig.axes[0].get_title() == "x: 100.0 % inside"
    assert all(ax.get_ylabel().endswith("]") for ax in fig.axes)
    res = SimpleNamespace(method="sqp", iterations=12, cost=1.5, solve_time=0.1, converged=True,
                          u=np.array([[0.0, 10.5], [1.0, 2.0]]), z=np.array([[0.0] * 3, [0] * 3, [0, -0.2, 1], [0] * 3,
                                                                             [0] * 3, [0] * 3]))
    row = analysis.plan_table({"loop": res}).rows[0]
    assert row["thrust"] == pytest.approx(0.5) and row["ground"] == pytest.approx(0.2)


def test_plot_paths_and_thrusts_draw_every_plan_with_the_ground_and_the_limits():
    before = plt.get_fignums()
    u = np.vstack([np.linspace(0, 10, 5), np.linspace(10, 0, 5)])
    z = np.zeros((6, 6))
    z[0], z[2] = np.arange(6.0), [0, -0.8, -0.2, 1, 2, 0]
    plans = {"a": SimpleNamespace(z=z, u=u), "b": SimpleNamespace(z=z + 1.0, u=u + 1.0)}
    fig = analysis.plot_paths(plans)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "x [m]" and ax.get_ylabel() == "y [m]" and ax.get_title()
    np.testing.assert_array_equal(ax.lines[0].get_ydata(), z[2])
    assert "lowest y -0.80 m" in ax.lines[0].get_label()
    assert any(list(line.get_ydata()) == [0.0, 0.0] for line in ax.lines)  # the ground
    fig.savefig(io.BytesIO(), format="png")
    fig = analysis.plot_thrusts(plans, dt=0.5, limits=(0.0, 10.0))
    assert len(fig.axes) == 2
    for j, ax in enumerate(fig.axes):
        np.testing.assert_array_equal(ax.lines[1].get_ydata(), u[j] + 1.0)
        np.testing.assert_allclose(ax.lines[0].get_xdata(), 0.5 * np.arange(5))
        assert sorted(line.get_ydata()[0] for line in ax.lines[2:]) == [0.0, 10.0]
        assert ax.get_xlabel() == "time [s]" and ax.get_ylabel().endswith("[N]") and ax.get_title()
    fig.savefig(io.BytesIO(), format="png")
    assert len(plt.get_fignums()) == len(before) + 2  # outside a notebook they are pyplot's: plt.show() shows them
    plt.close("all")
