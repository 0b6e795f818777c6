"""What a student meets first: the README's calls, the plot helpers, the errors, and the course's formulas.

Oracles: the notebook's Part 3 recursion written out here, a dense least-squares solve of the
finite-horizon LQ problem, QuadraticCost's J of the optimal rollout, a hand-written delayed and
noisy closed loop, and the course module's own get_next_state formula.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import ilqr
from planar_quadrotor import kkt
import lqr
from planar_quadrotor import ocp
import quadrotor

ROOT = Path(__file__).resolve().parents[1]
Z0 = np.zeros(6)


# ---------------------------------------------------------------------------
# the course's LQR recursion and its convention
# ---------------------------------------------------------------------------
def random_lti(rng, N, n=4, m=2):
    A = np.eye(n) + 0.2 * rng.normal(size=(n, n))
    B = rng.normal(size=(n, m))
    W = rng.normal(size=(n, n))
    return np.broadcast_to(A, (N, n, n)).copy(), np.broadcast_to(B, (N, n, m)).copy(), W @ W.T + np.eye(n), np.eye(m)


def test_finite_horizon_lqr_is_the_notebooks_part_3_recursion():
    # oracle: P_N = Q_N, p_N = 0, g = p + P c, K = -(R + B'PB)^{-1} B'PA, k = -(R + B'PB)^{-1} B'g,
    # P = Q + A'PA + A'PBK, p = A'g + A'PBk (the notebook's formulas, cost sum z'Qz + u'Ru)
    rng = np.random.default_rng(0)
    N = 15
    A, B, Q, R = random_lti(rng, N)
    Q_N = 5.0 * Q
    c = 0.1 * rng.normal(size=(N, 4))
    sol = lqr.finite_horizon_lqr(A, B, Q, R, c=c, Q_N=Q_N)
    P, p = Q_N, np.zeros(4)
    for n in range(N - 1, -1, -1):
        g = p + P @ c[n]
        S = R + B[n].T @ P @ B[n]
        K = -np.linalg.solve(S, B[n].T @ P @ A[n])
        k = -np.linalg.solve(S, B[n].T @ g)
        np.testing.assert_allclose(sol.K[n], K, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(sol.k[n], k, rtol=1e-10, atol=1e-12)
        P, p = Q + A[n].T @ P @ A[n] + A[n].T @ P @ B[n] @ K, A[n].T @ g + A[n].T @ P @ B[n] @ k
        np.testing.assert_allclose(sol.P[n], P, rtol=1e-10)
        np.testing.assert_allclose(sol.p[n], p, rtol=1e-9, atol=1e-12)


def test_finite_horizon_lqr_takes_constant_weights_in_quadratic_costs_convention():
    # lqr.finite_horizon_lqr(A, B, Q, R) with constant weights: its value is QuadraticCost's J (no 1/2)
    rng = np.random.default_rng(1)
    N = 20
    A, B, Q, R = random_lti(rng, N)
    sol = lqr.finite_horizon_lqr(A, B, Q, R, Q_N=3.0 * Q)
    tiled = lqr.finite_horizon_lqr(A, B, np.concatenate([np.tile(Q, (N, 1, 1)), [3.0 * Q]]), np.tile(R, (N, 1, 1)))
    for a, b in zip(sol[:5], tiled[:5]):
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-15)
    dz0 = rng.normal(size=4)
    z, u = [dz0], []
    for n in range(N):
        u.append(sol.K[n] @ z[-1] + sol.k[n])
        z.append(A[n] @ z[-1] + B[n] @ u[-1])
    cost = ocp.QuadraticCost(np.zeros(4), Q, np.zeros(2), R, Q_N=3.0 * Q)
    assert sol.value(dz0) == pytest.approx(cost.total(np.array(z).T, np.array(u).T), rel=1e-10)


def test_the_compiled_kkt_recursion_is_lqrs():
    # the fast path (kkt's compiled Riccati recursion) against the readable one: the Newton step of
    # 1/2 w'Hw + g'w with dz_0 = 0 is the LQR policy rolled out from 0 (H = 2 weights, g = 2 linear terms)
    rng = np.random.default_rng(2)
    N, n, m = 12, 4, 2
    A, B, Q, R = random_lti(rng, N, n, m)
    q, r, c = rng.normal(size=(N + 1, n)), rng.normal(size=(N, m)), rng.normal(size=(N, n))
    sol = lqr.finite_horizon_lqr(A, B, Q, R, q=q, r=r, c=c)
    H = np.zeros((N + 1, n + m, n + m))
    H[:, :n, :n], H[:N, n:, n:] = 2 * Q, 2 * R
    G = np.zeros((N + 1, n + m))
    G[:, :n], G[:N, n:] = 2 * q, 2 * r
    W, _ = kkt.RiccatiKKT(N, n, m).solve(H, np.concatenate([A, B], axis=2), G, c)
    dz = np.zeros(n)
    for k in range(N):
        du = sol.K[k] @ dz + sol.k[k]
        np.testing.assert_allclose(W[k, n:], du, rtol=1e-10, atol=1e-10)
        dz = A[k] @ dz + B[k] @ du + c[k]
        np.testing.assert_allclose(W[k + 1, :n], dz, rtol=1e-10, atol=1e-10)


# ---------------------------------------------------------------------------
# no traps
# ---------------------------------------------------------------------------
def go_to(N=200, target=(1.0, 1.0), Q_N=None):
    z_ref = np.array([target[0], 0.0, target[1], 0.0, 0.0, 0.0])
    return ocp.QuadraticCost(np.tile(z_ref[:, None], (1, N + 1)), np.eye(6), quadrotor.U_HOVER, np.eye(2), Q_N=Q_N)


def test_a_separate_terminal_weight_brings_the_plan_to_the_target():
    loose = ilqr.solve(Z0, cost=go_to())
    tight = ilqr.solve(Z0, cost=go_to(Q_N=1e4 * np.eye(6)))
    miss = lambda r: np.hypot(r.z[0, -1] - 1.0, r.z[2, -1] - 1.0)  # noqa: E731
    assert miss(tight) < 0.03 and miss(loose) > 0.1, (miss(tight), miss(loose))
    assert go_to(Q_N=1e4 * np.eye(6)).Q_N[0, 0] == 1e4  # the terminal weight in use
    assert go_to(Q_N=1e4 * np.eye(6)).expanded(200)[1][-1][0, 0] == 1e4


def test_solve_defaults_to_the_hover_guess_and_keeps_the_positional_form():
    cost = go_to(50)
    a = ilqr.solve(Z0, cost=cost)
    b = ilqr.solve(Z0, ilqr.hover_guess(50), cost)
    np.testing.assert_array_equal(a.u, b.u)
    with pytest.raises(ValueError, match=r"solve\(z0, cost=cost\)"):
        ilqr.solve(Z0, cost)
    with pytest.raises(ValueError, match="cost is required"):
        ilqr.solve(Z0)


def test_errors_name_what_is_wrong():
    z_ref = np.zeros((6, 11))
    with pytest.raises(ValueError, match=r"z_ref .*from Q.*z_ref\.T\?"):
        ocp.QuadraticCost(z_ref.T, np.eye(6), quadrotor.U_HOVER, np.eye(2))
    with pytest.raises(ValueError, match="x0 must be a number"):
        lqr.hover_controller(np.eye(6), np.eye(2))
    with pytest.raises(ValueError, match="returned None at step 0"):
        quadrotor.simulate(Z0, lambda z, i: None, 3)
    with pytest.raises(TypeError, match="replan_every"):
        ilqr.mpc_controller(ilqr.flip_cost(), replan_every=10)


@pytest.mark.parametrize("method", ["ilqr", "auto"])
def test_plot_costs_takes_what_solve_returns_and_plots_every_point(method):
    result = ilqr.solve(Z0, cost=go_to(50), method=method)
    fig = quadrotor.plot_costs(result)
    line = fig.axes[0].lines[0]
    np.testing.assert_array_equal(line.get_xdata(), result.cost_iterations)
    np.testing.assert_allclose(line.get_ydata(), np.asarray(result.costs) - result.costs[-1])
    with pytest.raises(ValueError, match="iterations"):
        quadrotor.plot_costs(result.costs, result.iterations)  # an int, the README's old call


def test_plt_show_shows_a_helpers_figure_in_a_script(tmp_path):
    script = tmp_path / "script.py"
    script.write_text(textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(ROOT)!r})
        import matplotlib.pyplot as plt
        import numpy as np
        import quadrotor
        from matplotlib.animation import AbstractMovieWriter

        class RecordFigure(AbstractMovieWriter):  # a movie writer that writes nothing, keeps the figure
            def setup(self, fig, outfile, dpi=None):
                RecordFigure.figure = fig

            def grab_frame(self, **savefig_kwargs):
                pass

            def finish(self):
                pass

        t, z, u = quadrotor.simulate(np.zeros(6), lambda z, i: quadrotor.U_HOVER, 10)
        fig = quadrotor.plot_trajectory(t, z, u)
        anim = quadrotor.animate_robot(z, u)
        shown = plt.gcf()  # the figure animate_robot made, pyplot's current one: the animation's
        labels = [line.get_label() for line in shown.axes[0].lines]
        assert "u1" in labels and "u2" in labels  # its thrust lines
        assert shown is not fig and plt.get_fignums() == [fig.number, shown.number], plt.get_fignums()
        anim.save("unused.gif", writer=RecordFigure())  # matplotlib hands its writer the animation's figure
        assert RecordFigure.figure is shown
        print("pyplot figures", plt.get_fignums())
    """), encoding="utf-8")
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                         env=dict(os.environ, MPLBACKEND="Agg"), timeout=120)
    assert out.returncode == 0, out.stderr
    assert "pyplot figures [1, 2]" in out.stdout


def test_animate_robot_writes_the_format_it_names(tmp_path, monkeypatch):
    z = quadrotor.rollout(Z0, np.full((2, 20), 3.5))
    u = np.full((2, 20), 3.5)
    quadrotor.animate_robot(z, u, filename=tmp_path / "a.html", max_frames=4)
    page = (tmp_path / "a.html").read_text(encoding="utf-8")
    assert page.startswith("<!DOCTYPE html>") and "_anim_img" in page
    assert not re.search(r"""(?:href|src)=["']https?:""", page)  # nothing fetched from the network
    quadrotor.animate_robot(z, u, filename=tmp_path / "a.gif", max_frames=4)
    assert (tmp_path / "a.gif").read_bytes()[:6] in (b"GIF87a", b"GIF89a")
    with pytest.raises(ValueError, match=r"\.gif, \.html, \.mp4"):
        quadrotor.animate_robot(z, u, filename=tmp_path / "a.avi")
    from matplotlib.animation import writers

    monkeypatch.setattr(writers, "is_available", lambda name: False)
    with pytest.raises(ValueError, match="ffmpeg"):
        quadrotor.animate_robot(z, u, filename=tmp_path / "a.mp4")
    assert not (tmp_path / "a.mp4").exists()


def test_get_next_state_fast_path_is_the_checked_path():
    rng = np.random.default_rng(4)
    for _ in range(200):
        z, u = 3 * rng.normal(size=6), 3 * rng.normal(size=2)
        fast = quadrotor.get_next_state(z, u)
        np.testing.assert_array_equal(fast, quadrotor.get_next_state(list(z), list(u)))  # the checked path
        np.testing.assert_array_equal(fast, quadrotor.step(z, u))
        # the course module's formula, written out: z + dt f(z, u)
        f = np.array([z[1], -(u[0] + u[1]) * np.sin(z[4]) / 0.6, z[3], (u[0] + u[1]) * np.cos(z[4]) / 0.6 - 9.81,
                      z[5], 0.2 * (u[0] - u[1]) / 0.15])
        np.testing.assert_allclose(fast, z + 0.01 * f, rtol=1e-13, atol=1e-13)
        A, B = quadrotor.get_linearization(z, u)
        A2, B2 = quadrotor.get_linearization(z[:, None], u[:, None])
        np.testing.assert_array_equal(A, A2[0])
        np.testing.assert_array_equal(B, B2[0])
    for bad, name in (((np.array([0.0, 0, 0, 0, np.nan, 0]), np.ones(2)), "z"), ((np.zeros(6), np.ones(3)), "u"),
                      ((np.zeros(6, dtype=int), np.array([1.0, np.inf])), "u")):
        with pytest.raises(ValueError, match=rf"^{name} "):
            quadrotor.get_next_state(*bad)
        with pytest.raises(ValueError, match=rf"^{name} "):
            quadrotor.get_linearization(*bad)


# ---------------------------------------------------------------------------
# the simulator's sensors, delay, faults and push schedule
# ---------------------------------------------------------------------------
HOLD = lqr.hover_controller(0.0, 1.0)
START = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
STD = np.array([0.002, 0.05, 0.002, 0.05, 0.005, 0.05])


def hand_loop(controller, N, seed, std=None, delay=0, plant=quadrotor.model(), fault=None):
    """The closed loop written out: pushes from default_rng(seed) once a second, noise from the
    stream spawned from the same seed, the control of step i acting at i + delay (hover before)."""
    pushes = None if seed is None else np.random.default_rng(seed)
    noise = None if std is None else np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
    every = round(1.0 / plant.dt)
    z, queue, zs, us, ys = START.copy(), [plant.u_hover] * delay, [START.copy()], [], []
    for i in range(N):
        y = z if std is None else z + std * noise.standard_normal(6)
        queue.append(np.asarray(controller(y.copy(), i), dtype=float))
        u = queue.pop(0)
        model = plant if fault is None or i * plant.dt < fault[2] - 1e-9 else quadrotor.model(
            efficiency=tuple(fault[1] if j == fault[0] - 1 else 1.0 for j in range(2)), dt=plant.dt)
        z = model.step(z, u)
        if pushes is not None and i % every == 0:
            z[[1, 3, 5]] += pushes.uniform(-1.0, 1.0, 3)
        zs.append(z.copy()), us.append(u), ys.append(y)
    return np.array(zs).T, np.array(us).T, np.array(ys).T


def test_defaults_reproduce_the_plain_closed_loop():
    sim = quadrotor.simulate(START, HOLD, 250, disturbance=True, seed=5)
    z, u, y = hand_loop(HOLD, 250, 5)
    np.testing.assert_array_equal(sim.z, z)
    np.testing.assert_array_equal(sim.u, u)
    np.testing.assert_array_equal(sim.measurements, sim.z[:, :-1])
    np.testing.assert_array_equal(sim.commanded, sim.u)
    t, z2, u2 = sim
    assert t is sim.t and z2 is sim.z and u2 is sim.u


def test_noise_and_delay_follow_the_written_out_loop_and_keep_the_pushes():
    sim = quadrotor.simulate(START, HOLD, 300, disturbance=True, seed=7, measurement_std=STD, delay_steps=2)
    z, u, y = hand_loop(HOLD, 300, 7, STD, 2)
    np.testing.assert_allclose(sim.z, z, rtol=0, atol=1e-12)
    np.testing.assert_allclose(sim.measurements, y, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(sim.u[:, :2], np.tile(quadrotor.U_HOVER[:, None], (1, 2)))
    np.testing.assert_array_equal(sim.u[:, 2:], sim.commanded[:, :-2])
    # the noise has its own stream: with zero thrust (no feedback) the pushes are the same draws
    drop = lambda z, i: np.zeros(2)  # noqa: E731
    a = quadrotor.simulate(START, drop, 201, disturbance=True, seed=3)
    b = quadrotor.simulate(START, drop, 201, disturbance=True, seed=3, measurement_std=STD)
    np.testing.assert_array_equal(a.z, b.z)
    noise = (b.measurements - b.z[:, :-1]) / STD[:, None]
    assert abs(noise.std() - 1.0) < 0.05 and abs(noise.mean()) < 0.05


def test_a_rotor_fault_switches_the_plant_at_its_time():
    fault = quadrotor.RotorFault(rotor=2, efficiency=0.8, time=1.0)
    sim = quadrotor.simulate(START, HOLD, 200, fault=fault)
    z, _, _ = hand_loop(HOLD, 200, None, fault=(2, 0.8, 1.0))
    np.testing.assert_allclose(sim.z, z, rtol=0, atol=1e-12)
    healthy = quadrotor.simulate(START, HOLD, 200)
    np.testing.assert_array_equal(sim.z[:, :101], healthy.z[:, :101])  # identical up to t = 1 s
    assert np.abs(sim.z[:, -1] - healthy.z[:, -1]).max() > 0.01
    assert fault.apply(quadrotor.model()).efficiency == (1.0, 0.8)


def test_pushes_come_once_a_second_of_the_plants_time():
    for dt, every in ((0.01, 100), (0.04, 25), (0.02, 50)):
        plant = quadrotor.model(dt=dt)
        sim = quadrotor.simulate(Z0, lambda z, i: np.zeros(2), 3 * every + 1, disturbance=True, seed=0, plant=plant)
        # without thrust nothing but a push changes omega: it jumps after the steps i % every == 0
        omega_jumps = np.nonzero(np.diff(sim.z[5]))[0]
        assert list(omega_jumps) == [0, every, 2 * every, 3 * every], (dt, omega_jumps)
        assert quadrotor.push_interval(dt) == every


@pytest.mark.parametrize("kwargs, name", [
    ({"measurement_std": -0.1}, "measurement_std"), ({"measurement_std": [1.0, 2.0]}, "measurement_std"),
    ({"measurement_std": "x"}, "measurement_std"), ({"delay_steps": -1}, "delay_steps"),
    ({"delay_steps": 0.5}, "delay_steps"), ({"fault": quadrotor.RotorFault(3, 0.8, 1.0)}, "rotor"),
    ({"push_every": 0}, "push_every"),
])
def test_bad_simulator_arguments_are_named(kwargs, name):
    with pytest.raises(ValueError, match=name):
        quadrotor.simulate(START, HOLD, 5, **kwargs)


@pytest.mark.parametrize("kwargs, name", [
    ({"fault": (2, 0.8, 1.0)}, "fault"), ({"plant": "heavy"}, "plant"), ({"controller": "hover"}, "controller"),
])
def test_simulator_arguments_of_the_wrong_kind_raise_type_error_naming_them(kwargs, name):
    arguments = {"z0": START, "controller": HOLD, "horizon_length": 5, **kwargs}
    with pytest.raises(TypeError, match=name):
        quadrotor.simulate(**arguments)


# ---------------------------------------------------------------------------
# the README's code runs as written
# ---------------------------------------------------------------------------
def readme_blocks():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    return [block for block in re.findall(r"```python\n(.*?)```", text, flags=re.S)]


def test_the_readme_shows_python_code():
    assert len(readme_blocks()) >= 2


@pytest.mark.slow
def test_every_python_block_of_the_readme_runs(tmp_path):
    code = "\n".join(readme_blocks())
    script = tmp_path / "readme.py"
    script.write_text(f"import sys\nsys.path.insert(0, {str(ROOT)!r})\n" + code, encoding="utf-8")
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, cwd=tmp_path,
                         env=dict(os.environ, MPLBACKEND="Agg"), timeout=900)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-4000:]


def test_the_policy_names_a_step_outside_the_plan_and_a_bad_state():
    result = ilqr.solve(Z0, cost=go_to(20), method="ilqr")
    np.testing.assert_allclose(result.policy(result.z[:, 19], 19), result.u[:, 19])
    for i in (20, -1, 2.0, True):
        with pytest.raises(ValueError, match=r"i must be a step of the plan, an integer in 0\.\.19"):
            result.policy(result.z[:, 0], i)
    with pytest.raises(ValueError, match=r"z must be a state of shape \(6,\)"):
        result.policy(result.z[:, :2], 0)


def test_shape_errors_name_the_argument_actually_wrong_and_its_dimensions():
    cost = ilqr.flip_cost()
    t, z, u = quadrotor.simulate(Z0, lambda z, i: quadrotor.U_HOVER, 10)
    cases = [
        (lambda: ilqr.QuadraticCost(cost.z_ref.T, cost.Q, cost.u_ref, cost.R),
         r"^z_ref must have shape \(6,\) or \(6, N\+1\) .*got \(1001, 6\) \(time is the last axis: z_ref\.T\?\)"),
        (lambda: lqr.finite_horizon_lqr(np.eye(6), np.zeros((6, 2)), np.eye(6), np.eye(2)),
         r"^A must have shape \(N, n, n\), got \(6, 6\)"),
        (lambda: lqr.infinite_horizon_lqr(np.zeros((6, 5)), np.zeros((6, 2)), np.eye(6), np.eye(2)),
         r"^A must have shape \(n, n\), got \(6, 5\)"),  # a label used twice names equal sizes
        (lambda: quadrotor.get_linearization(z, u),
         r"^z \(6, 11\) and u \(2, 10\) must have the same number of steps .*pass z\[:, :-1\]"),
        (lambda: quadrotor.plot_trajectory(t[:-1], z, u), r"^t \(one time per state of z \(6, 11\)\) must have shape \(11,\)"),
        (lambda: quadrotor.plot_trajectory(t, z, u[:, :-1]), r"^u \(one control per step of z \(6, 11\)\)"),
    ]
    for call, message in cases:
        with pytest.raises(ValueError, match=message):
            call()
