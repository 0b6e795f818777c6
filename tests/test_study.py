"""The robustness study (``study.robustness_study``), serially and through executors.

Oracles: statistics recomputed by hand from independent ``quadrotor.simulate``
runs (errors, lowest altitudes, percentiles of the recorded call times), the
serial study for the executor runs, and runs of ``simulate`` with the plant.
"""
from __future__ import annotations

import functools
import pickle
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import numpy as np
import pytest

import ilqr
import lqr
import quadrotor
from planar_quadrotor import replanning
from planar_quadrotor import study
from planar_quadrotor import tasks

HOVER = quadrotor.U_HOVER
HEAVY = quadrotor.model(mass=0.8, inertia=0.2, length=0.2)


def point_cost(N=200, target=(1.0, 0.0, 0.5, 0.0, 0.0, 0.0)):
    """Fly from rest at the origin to rest at ``target`` in N steps."""
    target = np.asarray(target, dtype=float)
    Q = np.tile(np.diag([1.0, 0.1, 1.0, 0.1, 1.0, 0.1]), (N + 1, 1, 1))
    Q[N] = 1e4 * np.eye(6)
    return ilqr.QuadraticCost(np.tile(target[:, None], (1, N + 1)), Q, HOVER, 0.1 * np.eye(2))


def not_a_controller():
    return "hover"


# ---------------------------------------------------------------------------
# robustness study
# ---------------------------------------------------------------------------
def test_robustness_statistics_match_a_hand_computation():
    N, seeds = 120, [0, 1, 2]
    target = np.array([1.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    make = lambda: lqr.hover_controller(1.0, 1.0)  # noqa: E731
    runs = [quadrotor.simulate(target, make(), N, disturbance=True, seed=s)[1] for s in seeds]
    pos_mid = [np.hypot(z[0, 60] - 1.0, z[2, 60] - 1.0) for z in runs]
    ang_mid = [abs(z[4, 60]) for z in runs]
    pos_end = [np.hypot(z[0, N] - 1.0, z[2, N] - 1.0) for z in runs]
    vel_end = [max(abs(z[1, N]), abs(z[3, N]), abs(z[5, N])) for z in runs]
    tol = sorted(pos_mid)[1]  # exactly two of the three runs pass the first check
    checks = [ilqr.SuccessCheck("mid", 60, target, tol, 10.0),
              ilqr.SuccessCheck("end", N, target, 10.0, 10.0, 10.0)]
    result = ilqr.robustness_study(make, seeds, checks, z0=target, keep_trajectories=True)
    for (t, z, u), z_ref in zip(result.trajectories, runs):
        np.testing.assert_array_equal(z, z_ref)
        assert t.shape == (N + 1,) and u.shape == (2, N)

    np.testing.assert_allclose(result.errors["mid"]["position"], pos_mid, rtol=1e-12)
    np.testing.assert_allclose(result.errors["mid"]["angle"], ang_mid, rtol=1e-12)
    np.testing.assert_allclose(result.errors["end"]["velocity"], vel_end, rtol=1e-12)
    assert "velocity" not in result.errors["mid"]
    assert result.success.tolist() == [e <= tol for e in pos_mid]
    assert result.success_rate == pytest.approx(2 / 3)
    assert result.summary()["passed"] == {"mid": pytest.approx(2 / 3), "end": 1.0}

    a, b, c = sorted(pos_end)  # numpy's linear interpolation: rank 0.9 * (3 - 1) = 1.8
    stats = result.error_statistics["end"]["position"]
    assert stats["median"] == pytest.approx(b, rel=1e-12)
    assert stats["p90"] == pytest.approx(b + 0.8 * (c - b), rel=1e-12)
    assert stats["max"] == pytest.approx(c, rel=1e-12)
    assert result.step_times.shape == (3, N) and result.mean_step_time > 0
    assert result.worst_step_time >= result.mean_step_time
    assert result.replans is None
    assert result.summary()["failed_seeds"] == [s for s, e in zip(seeds, pos_mid) if e > tol]


def test_robustness_study_counts_replans_and_times_mpc():
    cost = point_cost(60)
    result = ilqr.robustness_study(lambda: replanning.replanning_controller(cost, replan_every=20), [0, 1],
                                   [ilqr.SuccessCheck("end", 60, cost.z_ref[:, 60], 1.0, 1.0)])
    assert result.replans.tolist() == [3, 3]
    assert result.trajectories is None
    assert result.step_times.shape == (2, 60)
    assert result.summary()["mean_replans_per_run"] == 3.0


def test_task_checks_of_the_flip():
    cost = ilqr.flip_cost()
    wp, final = ilqr.task_checks(cost)
    assert (wp.name, wp.step, wp.velocity_tol) == ("waypoint", 500, None)
    np.testing.assert_array_equal(wp.target[[0, 2, 4]], [1.5, 3.0, np.pi])
    assert (final.name, final.step) == ("final", 1000)
    np.testing.assert_array_equal(final.target, [3, 0, 0, 0, 2 * np.pi, 0])
    assert (final.position_tol, final.angle_tol, final.velocity_tol) == (0.1, 0.1, 0.1)



def test_robustness_study_rejects_bad_arguments():
    check = [ilqr.SuccessCheck("end", 10, np.zeros(6), 0.1, 0.1)]
    hover = lambda: lqr.hover_controller(0.0, 0.0)  # noqa: E731
    with pytest.raises(TypeError, match="make_controller"):
        ilqr.robustness_study("hover", [0], check)
    with pytest.raises(ValueError, match="seeds"):
        ilqr.robustness_study(hover, [], check)
    with pytest.raises(ValueError, match="checks"):
        ilqr.robustness_study(hover, [0], [])
    with pytest.raises(ValueError, match="horizon_length"):
        ilqr.robustness_study(hover, [0], check, horizon_length=5)
    with pytest.raises(ValueError, match="target of check 'end'"):
        ilqr.robustness_study(hover, [0], [check[0]._replace(target=np.zeros(4))])
    with pytest.raises(ValueError, match="step of check 'end'"):
        ilqr.robustness_study(hover, [0], [check[0]._replace(step=2.5)])
    with pytest.raises(ValueError, match="position_tol"):
        ilqr.task_checks(ilqr.flip_cost(), position_tol=0)
    with pytest.raises(ValueError, match="waypoints"):
        ilqr.task_checks(ilqr.flip_cost(), waypoints=[1000])
    with pytest.raises(TypeError, match="measurement_sd.*simulate's disturbance, plant, measurement_std"):
        ilqr.robustness_study(hover, [0], check, measurement_sd=0.1)  # a typo is named, not dropped


# ---------------------------------------------------------------------------
# lowest altitude, call times, plant
# ---------------------------------------------------------------------------
def test_lowest_altitude_and_call_time_statistics_by_hand():
    N, seeds = 250, [3, 4, 5]
    target = np.array([0.0, 0.0, 0.5, 0.0, 0.0, 0.0])
    make = functools.partial(lqr.hover_controller, 0.0, 0.5)
    checks = [ilqr.SuccessCheck("end", N, target, 1.0, 1.0)]
    result = ilqr.robustness_study(make, seeds, checks, z0=target)
    lowest = [quadrotor.simulate(target, make(), N, disturbance=True, seed=s)[1][2].min() for s in seeds]
    np.testing.assert_array_equal(result.lowest_altitude, lowest)
    assert (result.lowest_altitude < 0.5).all()  # the pushes move it off its hover point
    times = np.sort(result.step_times.ravel())  # 750 calls: ranks 0.5 * 749 and 0.99 * 749
    stats = study.call_time_statistics(result.step_times)  # in ms
    assert stats["p50"] == pytest.approx(1e3 * 0.5 * (times[374] + times[375]), rel=1e-12)
    assert stats["p99"] == pytest.approx(1e3 * (times[741] + 0.51 * (times[742] - times[741])), rel=1e-12)
    assert stats["max"] == 1e3 * times[-1] == 1e3 * result.worst_step_time
    summary = result.summary()
    assert summary["ms_per_call"] == stats
    assert summary["calls_over_10ms"] == int(np.sum(times >= 0.01))
    assert result.cpu_times.shape == result.step_times.shape and (result.cpu_times >= 0).all()
    assert summary["cpu_ms_per_call"] == study.call_time_statistics(result.cpu_times)
    assert summary["lowest_altitude_m"] == {"min": min(lowest), "median": sorted(lowest)[1]}
    assert summary["thrust_range_N"] == [result.thrust_min.min(), result.thrust_max.max()]
    with pytest.raises(ValueError, match="empty"):
        study.call_time_statistics([])


def test_constrained_success_needs_the_checks_the_thrust_limits_and_the_floor():
    # four seeds: all good; thrust below 0; thrust above 10 N; below the floor; (and a failed check)
    res = study.RobustnessResult(seeds=[0, 1, 2, 3, 4], checks=[], success=np.array([True, True, True, True, False]),
                                 passed={}, errors={}, step_times=np.zeros((5, 1)),
                                 thrust_min=np.array([0.0, -0.01, 1.0, 1.0, 1.0]),
                                 thrust_max=np.array([10.0, 5.0, 10.2, 5.0, 5.0]),
                                 lowest_altitude=np.array([-0.05, 0.0, 0.0, -0.06, 0.0]))
    success, inside, above = res.within(0.0, 10.0, -0.05)
    assert success.tolist() == [True, False, False, False, False]
    assert inside.tolist() == [True, False, False, True, True]
    assert above.tolist() == [True, True, True, False, True]


def test_the_plant_flies():
    N, seeds = 200, [0, 1]
    target = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    make = functools.partial(lqr.hover_controller, 0.0, 1.0)  # designed for the course robot
    checks = [ilqr.SuccessCheck("end", N, target, 0.05, 1.0)]
    heavy = ilqr.robustness_study(make, seeds, checks, z0=target, plant=HEAVY, keep_trajectories=True)
    course = ilqr.robustness_study(make, seeds, checks, z0=target, keep_trajectories=True)
    runs = [quadrotor.simulate(target, make(), N, disturbance=True, seed=s, plant=HEAVY) for s in seeds]
    for (t, z, u), (t_ref, z_ref, u_ref) in zip(heavy.trajectories, runs):
        np.testing.assert_array_equal(z, z_ref)
        np.testing.assert_array_equal(u, u_ref)
        np.testing.assert_allclose(t, 0.01 * np.arange(N + 1), rtol=1e-12)
    np.testing.assert_array_equal(heavy.lowest_altitude, [z[2].min() for _, z, _ in runs])
    np.testing.assert_allclose(heavy.errors["end"]["position"], [np.hypot(z[0, N], z[2, N] - 1.0) for _, z, _ in runs],
                               rtol=1e-12)
    # the heavier robot sags below the target the controller holds for the course robot
    assert (heavy.lowest_altitude < course.lowest_altitude - 0.1).all()
    assert (heavy.errors["end"]["position"] > course.errors["end"]["position"] + 0.1).all()
    with pytest.raises(ValueError, match="plant"):
        ilqr.robustness_study(make, seeds, checks, plant="heavy")


# ---------------------------------------------------------------------------
# executors
# ---------------------------------------------------------------------------
def assert_same_runs(a, b):
    """Every field but the timings, seed by seed."""
    assert a.seeds == b.seeds
    assert [c.name for c in a.checks] == [c.name for c in b.checks]
    np.testing.assert_array_equal(a.success, b.success)
    assert a.passed.keys() == b.passed.keys()
    for name in a.passed:
        np.testing.assert_array_equal(a.passed[name], b.passed[name])
        assert a.errors[name].keys() == b.errors[name].keys()
        for metric in a.errors[name]:
            np.testing.assert_array_equal(a.errors[name][metric], b.errors[name][metric])
    for field in ("thrust_min", "thrust_max", "lowest_altitude"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert (a.replans is None) == (b.replans is None)
    if a.replans is not None:
        np.testing.assert_array_equal(a.replans, b.replans)
    assert a.step_times.shape == b.step_times.shape
    assert (a.trajectories is None) == (b.trajectories is None)
    for ra, rb in zip(a.trajectories or [], b.trajectories or []):
        for xa, xb in zip(ra, rb):
            np.testing.assert_array_equal(xa, xb)
    sa, sb = a.summary(), b.summary()
    for key in ("mean_ms_per_step", "worst_ms_per_call", "ms_per_call", "cpu_ms_per_call", "calls_over_10ms"):
        sa.pop(key), sb.pop(key)
    assert sa == sb


def test_a_process_pool_gives_the_serial_results_seed_by_seed():
    seeds = [6, 2, 9, 4, 0]  # not sorted: the result keeps the given order
    N = 300
    target = np.array([1.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    make = functools.partial(lqr.hover_controller, 1.0, 1.0)
    checks = [ilqr.SuccessCheck("mid", 150, target, 0.02, 0.05),
              ilqr.SuccessCheck("end", N, target, 0.05, 0.05, 0.1)]
    serial = ilqr.robustness_study(make, seeds, checks, z0=target, keep_trajectories=True, plant=HEAVY)
    with ProcessPoolExecutor(2) as pool:
        parallel = ilqr.robustness_study(make, seeds, checks, z0=target, keep_trajectories=True, plant=HEAVY,
                                         executor=pool)
        # a stateful controller (MPC, re-plans counted per run) and the picklable policy factory
        cost = point_cost(60)
        end = [ilqr.SuccessCheck("end", 60, cost.z_ref[:, 60], 1.0, 1.0)]
        mpc = functools.partial(replanning.replanning_controller, cost, replan_every=20)
        mpc_serial = ilqr.robustness_study(mpc, [0, 1, 2], end)
        mpc_parallel = ilqr.robustness_study(mpc, [0, 1, 2], end, executor=pool)
        plan = ilqr.solve(np.zeros(6), ilqr.hover_guess(60), cost)
        fixed_serial = ilqr.robustness_study(study.policy_factory(plan), [0, 1, 2], end)
        fixed_parallel = ilqr.robustness_study(study.policy_factory(plan), [0, 1, 2], end, executor=pool)
    assert_same_runs(serial, parallel)
    assert len(set(serial.errors["end"]["position"].tolist())) == len(seeds)  # every seed its own run
    assert_same_runs(mpc_serial, mpc_parallel)
    assert mpc_parallel.replans.tolist() == [3, 3, 3]
    assert_same_runs(fixed_serial, fixed_parallel)
    assert fixed_parallel.replans is None


def test_a_thread_pool_needs_no_pickling():
    make = lambda: lqr.hover_controller(1.0, 1.0)  # noqa: E731
    checks = [ilqr.SuccessCheck("end", 120, np.array([1.0, 0, 1.0, 0, 0, 0]), 0.1, 0.1)]
    z0 = np.array([1.0, 0, 1.0, 0, 0, 0])
    serial = ilqr.robustness_study(make, [0, 1, 2], checks, z0=z0)
    with ThreadPoolExecutor(2) as pool:
        threaded = ilqr.robustness_study(make, [0, 1, 2], checks, z0=z0, executor=pool)
    assert_same_runs(serial, threaded)


def test_executor_arguments_are_checked():
    checks = [ilqr.SuccessCheck("end", 10, np.zeros(6), 0.1, 0.1)]
    with ProcessPoolExecutor(1) as pool:
        with pytest.raises(ValueError, match="make_controller must be picklable"):
            ilqr.robustness_study(lambda: lqr.hover_controller(0.0, 0.0), [0], checks, executor=pool)
        with pytest.raises(ValueError, match="plant must be picklable"):
            ilqr.robustness_study(functools.partial(lqr.hover_controller), [0], checks, executor=pool,
                                  plant=ilqr.Model(lambda z, u: z, lambda z, u: None, dt=0.01))
        with pytest.raises(ValueError, match="must return a callable"):  # raised in the worker, re-raised here
            ilqr.robustness_study(not_a_controller, [0, 1], checks, executor=pool)
    with pytest.raises(ValueError, match="executor"):
        ilqr.robustness_study(functools.partial(lqr.hover_controller), [0], checks, executor="pool")


def test_policy_factory_returns_the_results_policy_and_pickles():
    cost = point_cost(30)
    plan = ilqr.solve(np.zeros(6), ilqr.hover_guess(30), cost)
    make = study.policy_factory(plan)
    controller = make()
    z = np.array([0.1, 0, 0.2, 0, 0.05, 0])
    np.testing.assert_array_equal(controller(z, 3), plan.u[:, 3] + plan.K[3] @ (z - plan.z[:, 3]))
    again = pickle.loads(pickle.dumps(make))()
    np.testing.assert_array_equal(again(z, 3), controller(z, 3))
    with pytest.raises(ValueError, match="result"):
        study.policy_factory(cost)


def test_task_checks_of_a_task_on_another_grid():
    m = quadrotor.model(mass=0.45, inertia=0.09, length=0.14, dt=0.04)
    wp, final = ilqr.task_checks(tasks.flip_cost(m))
    assert (wp.step, final.step) == (125, 250)
    np.testing.assert_array_equal(wp.target[[0, 2, 4]], [1.5, 3.0, np.pi])


# ---------------------------------------------------------------------------
# the stored study as a figure
# ---------------------------------------------------------------------------
def stored_report():
    """The structure of benchmarks/robustness.py's report: two constrained controllers and one without limits."""
    def controller(success, lowest, constrained, counts):
        return {"success_rate": float(np.mean(success)), "constrained": constrained,
                "per_seed": {"success": success, "lowest_altitude_m": lowest},
                "call_ms_histogram": {"bins": [0.0, 0.5, 1.0, 5.0, 20.0], "counts": counts}}
    return {"seeds": [0, 3], "floor_m": -0.05, "push_bound": {"real-time MPC": {"bound": 0.9}},
            "controllers": {
                "real-time MPC": controller([True, True, True, False], [-0.01, 0.0, -0.02, -0.003], True, [50, 40, 10, 0]),
                "real-time MPC, no constraints": controller([True] * 4, [-0.5, -1.0, -0.2, -0.3], False, [80, 20, 0, 0]),
                "fixed-gain, 0 <= u <= 10 N": controller([False, True, False, False], [-1.6, -0.1, -0.9, -1.0], True,
                                                         [100, 0, 0, 0])}}


def test_plot_study_draws_success_altitudes_and_call_times():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    before = plt.get_fignums()
    report = stored_report()
    fig = study.plot_study(report)
    assert len(plt.get_fignums()) == len(before) + 1  # pyplot's outside a notebook: plt.show() shows it
    ax_s, ax_y, ax_t = fig.axes
    widths = [patch.get_width() for patch in ax_s.patches]
    assert widths == pytest.approx([75.0, 100.0, 25.0])
    assert [patch.get_hatch() or "" for patch in ax_s.patches] == ["", "//", ""]  # hatched: unconstrained
    ticks = [line for line in ax_s.lines if line.get_label() == "bound for any controller"]
    assert len(ticks) == 1 and list(ticks[0].get_xdata()) == [90.0] and list(ticks[0].get_ydata()) == [0]
    assert "75% (bound 90%)" in [text.get_text() for text in ax_s.texts]
    # (b): one dot per run of each constrained controller, the floor drawn
    dots = [line for line in ax_y.lines if line.get_marker() == "o"]
    assert len(dots) == 2
    np.testing.assert_array_equal(dots[1].get_ydata(), [-1.6, -0.1, -0.9, -1.0])
    assert any(list(line.get_ydata()) == [-0.05, -0.05] for line in ax_y.lines)
    assert [t.get_text() for t in ax_y.get_xticklabels()] == ["real-time MPC", "fixed-gain\n0 <= u <= 10 N"]
    # (c): both real-time controllers; share of calls slower than each upper edge, the period at 10 ms
    curves = [line for line in ax_t.lines if line.get_label().startswith("real-time")]
    assert [c.get_label() for c in curves] == ["real-time MPC", "real-time MPC, no constraints"]
    np.testing.assert_allclose(curves[0].get_xdata(), [0.5, 1.0])
    np.testing.assert_allclose(curves[0].get_ydata(), [50.0, 10.0])
    assert any(list(line.get_xdata()) == [10.0, 10.0] for line in ax_t.lines)
    for ax in fig.axes:
        assert ax.get_title() and ax.get_xlabel()
    assert "[ms]" in ax_t.get_xlabel() and "[m]" in ax_y.get_ylabel() and "[%]" in ax_s.get_xlabel()
    fig.savefig(__import__("io").BytesIO(), format="png")
    again = study.plot_study(report, fig=fig, realtime=["real-time MPC"], period_ms=5.0)
    assert again is fig and len(fig.axes) == 3
    del report["push_bound"]  # an older report: no bound drawn
    assert not [line for line in study.plot_study(report).axes[0].lines]
    assert len([line for line in fig.axes[2].lines if line.get_label().startswith("real-time")]) == 1
    plt.close("all")


def test_plot_study_rejects_bad_reports():
    with pytest.raises(ValueError, match="no controllers"):
        study.plot_study({"controllers": {}})
    with pytest.raises(ValueError, match="not controllers"):
        study.plot_study(stored_report(), realtime=["MPC"])
