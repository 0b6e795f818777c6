"""analysis: the notebook's metrics, tables and figure descriptions."""
from __future__ import annotations

import numpy as np
import pytest
from matplotlib.figure import Figure

import analysis
import ilqr
import lqr
import quadrotor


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
