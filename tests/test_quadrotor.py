"""Tests of quadrotor.py: constants, model, linearization, simulation, plots, animation.

Oracles are written independently of the code under test: the Euler step is
re-typed from the equations of motion with literal constants, Jacobians and
Hessians come from sympy and from finite differences, and the disturbance
pushes are recovered from the logged trajectory.
"""
import io
import math
import re

import numpy as np
import pytest
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from matplotlib.animation import AbstractMovieWriter, FuncAnimation
from matplotlib.figure import Figure
from PIL import Image

import quadrotor as qr

# Physical constants typed in from the specification, not read from the module.
M_, I_, R_, G_, DT_ = 0.6, 0.15, 0.2, 9.81, 0.01

HYPOTHESIS = settings(max_examples=60, deadline=None, database=None)


# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------
def euler_reference(z, u):
    """One explicit Euler step of the planar quadrotor, written from the equations of motion."""
    x, vx, y, vy, th, om = (float(v) for v in z)
    u1, u2 = (float(v) for v in u)
    ax = -(u1 + u2) * math.sin(th) / M_
    ay = (u1 + u2) * math.cos(th) / M_ - G_
    alpha = R_ * (u1 - u2) / I_
    return np.array([x, vx, y, vy, th, om]) + DT_ * np.array([vx, ax, vy, ay, om, alpha])


def central_jacobians(z, u, h=1e-6):
    """A = dF/dz and B = dF/du of get_next_state by central differences."""
    z, u = np.asarray(z, float), np.asarray(u, float)
    A = np.empty((6, 6))
    B = np.empty((6, 2))
    for j in range(6):
        e = np.zeros(6)
        e[j] = h
        A[:, j] = (qr.get_next_state(z + e, u) - qr.get_next_state(z - e, u)) / (2 * h)
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        B[:, j] = (qr.get_next_state(z, u + e) - qr.get_next_state(z, u - e)) / (2 * h)
    return A, B


def random_points(seed, n):
    """n random states (6, n) and controls (2, n)."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(-3.0, 3.0, (6, n))
    z[4] = rng.uniform(-np.pi, np.pi, n)
    u = rng.uniform(-2.0, 8.0, (2, n))
    return z, u


def hover(z, i):
    return qr.U_HOVER


def pushes(z, u, steps=None):
    """Logged next state minus the undisturbed model step, (6, len(steps)); all steps by default."""
    steps = range(u.shape[1]) if steps is None else steps
    return np.column_stack([z[:, i + 1] - qr.get_next_state(z[:, i], u[:, i]) for i in steps])


def names(name):
    """Regex matching ``name`` as a whole word in an error message."""
    return rf"(?<![\w]){re.escape(name)}(?![\w])"


def straight_climb(n_steps):
    """A smooth, non-trivial trajectory (6, N+1) and controls (2, N) for the animation tests."""
    u = np.tile(qr.U_HOVER[:, None] * 1.05, (1, n_steps))
    u[0, : n_steps // 3] += 0.02
    return qr.rollout(np.zeros(6), u), u


class FrameRecorder(AbstractMovieWriter):
    """A movie writer (matplotlib's public interface for one) that writes no file: ``Animation.save``
    hands it the animation's figure (``fig``) and, after drawing each frame, asks it to grab the frame;
    it keeps ``look(fig)``, what the frame shows, and stops the saving once it holds ``count`` frames."""

    class Enough(Exception):
        """Raised by :meth:`grab_frame` to end ``save`` once the frames wanted are drawn."""

    def __init__(self, look, count=None):
        super().__init__()
        self.look, self.count, self.shown = look, count, []

    def setup(self, fig, outfile, dpi=None):
        self.fig, self.outfile, self.dpi = fig, outfile, dpi

    def grab_frame(self, **savefig_kwargs):
        self.shown.append(self.look(self.fig))
        if self.count is not None and len(self.shown) >= self.count:
            raise FrameRecorder.Enough

    def finish(self):
        pass


def shown_frames(anim, look=lambda fig: None, upto=None):
    """``(figure, {frame index: look(figure)})``: the animation's figure and what each of its frames
    shows, drawn as ``anim.save`` draws them (every frame, or those up to the frame ``upto``)."""
    frames = frames_of(anim).tolist()
    recorder = FrameRecorder(look, None if upto is None else frames.index(upto) + 1)
    try:
        anim.save("never-written.frames", writer=recorder)
    except FrameRecorder.Enough:
        pass
    return recorder.fig, dict(zip(frames, recorder.shown))


def drawn_robot(fig):
    """What a frame shows: the title, the path, the body and the two thrust lines (their data)."""
    ax = fig.axes[0]
    path, body = ax.lines[:2]
    return {"title": ax.get_title(), "path": np.array(path.get_data()), "body": np.array(body.get_data()),
            "u1": np.array(line_by_label(ax, "u1").get_data()), "u2": np.array(line_by_label(ax, "u2").get_data())}


def frames_of(anim):
    return np.array(list(anim.new_frame_seq()))


def line_by_label(ax, label):
    (line,) = [ln for ln in ax.lines if ln.get_label() == label]
    return line


# ---------------------------------------------------------------------------
# constants
# ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    "name, value",
    [("MASS", 0.6), ("INERTIA", 0.15), ("LENGTH", 0.2), ("GRAVITY", 9.81), ("DELTA_T", 0.01),
     ("NUMBER_STATES", 6), ("NUMBER_CONTROLS", 2)],
)
def test_constants(name, value):
    assert getattr(qr, name) == value


def test_hover_thrust_is_half_the_weight_per_rotor():
    assert qr.U_HOVER.shape == (2,)
    np.testing.assert_allclose(qr.U_HOVER, [0.6 * 9.81 / 2] * 2, rtol=1e-15)


@pytest.mark.parametrize("seed", range(5))
def test_hover_control_holds_any_position_at_rest(seed):
    rng = np.random.default_rng(seed)
    z = np.zeros(6)
    z[[0, 2]] = rng.uniform(-10, 10, 2)
    np.testing.assert_allclose(qr.get_next_state(z, qr.U_HOVER), z, atol=1e-14)


def test_hover_control_only_integrates_velocities():
    z = np.array([1.0, 0.3, -2.0, -0.4, 0.0, 0.7])
    expected = z + DT_ * np.array([z[1], 0.0, z[3], 0.0, z[5], 0.0])
    np.testing.assert_allclose(qr.get_next_state(z, qr.U_HOVER), expected, atol=1e-14)


# ---------------------------------------------------------------------------
# get_next_state
# ---------------------------------------------------------------------------
finite = dict(allow_nan=False, allow_infinity=False)
states = arrays(float, 6, elements=st.floats(-10, 10, **finite))
controls = arrays(float, 2, elements=st.floats(-20, 20, **finite))


@HYPOTHESIS
@given(z=states, u=controls)
def test_next_state_matches_independent_euler_step(z, u):
    np.testing.assert_allclose(qr.get_next_state(z, u), euler_reference(z, u), rtol=1e-12, atol=1e-12)


def test_next_state_accepts_lists_tuples_and_arrays():
    z, u = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6], (2.0, 3.5)
    expected = euler_reference(z, u)
    for zz, uu in [(z, u), (np.array(z), np.array(u)), (tuple(z), list(u))]:
        out = qr.get_next_state(zz, uu)
        assert isinstance(out, np.ndarray) and out.shape == (6,)
        np.testing.assert_allclose(out, expected, rtol=1e-13)


def test_next_state_does_not_modify_its_inputs():
    z, u = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6]), np.array([2.0, 3.5])
    z0, u0 = z.copy(), u.copy()
    qr.get_next_state(z, u)
    np.testing.assert_array_equal(z, z0)
    np.testing.assert_array_equal(u, u0)


def test_rotor_one_stronger_turns_counter_clockwise():
    z = np.zeros(6)
    for _ in range(10):
        z = qr.get_next_state(z, qr.U_HOVER + np.array([0.05, -0.05]))
    assert z[5] > 0 and z[4] > 0


@pytest.mark.parametrize(
    "z, u, name",
    [(np.zeros(5), qr.U_HOVER, "z"), (np.zeros((6, 1)), qr.U_HOVER, "z"), (np.zeros(6), np.zeros(3), "u"),
     ([0, 0, np.nan, 0, 0, 0], qr.U_HOVER, "z"), (np.zeros(6), [np.inf, 0.0], "u")],
)
def test_next_state_rejects_bad_input(z, u, name):
    with pytest.raises(ValueError, match=names(name)):
        qr.get_next_state(z, u)


# ---------------------------------------------------------------------------
# linearization
# ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def symbolic_model():
    """sympy Jacobians and Hessian of the Euler step (built from the equations of motion)."""
    x, vx, y, vy, th, om, u1, u2 = sp.symbols("x vx y vy theta omega u1 u2", real=True)
    lam = sp.symbols("l0:6", real=True)
    zs, us = sp.Matrix([x, vx, y, vy, th, om]), sp.Matrix([u1, u2])
    m, inertia, r = sp.Rational(6, 10), sp.Rational(15, 100), sp.Rational(2, 10)
    g, dt = sp.Rational(981, 100), sp.Rational(1, 100)
    thrust = u1 + u2
    f = sp.Matrix([vx, -thrust * sp.sin(th) / m, vy, thrust * sp.cos(th) / m - g, om, r * (u1 - u2) / inertia])
    F = zs + dt * f
    variables = list(zs) + list(us)
    A = sp.lambdify(variables, F.jacobian(zs), "numpy")
    B = sp.lambdify(variables, F.jacobian(us), "numpy")
    H = sp.lambdify(variables + list(lam), sp.hessian((sp.Matrix(lam).T * F)[0], variables), "numpy")
    return {
        "A": lambda z, u: np.array(A(*z, *u), dtype=float),
        "B": lambda z, u: np.array(B(*z, *u), dtype=float),
        "H": lambda z, u, l: np.array(H(*z, *u, *l), dtype=float),
    }


@HYPOTHESIS
@given(z=states, u=controls)
def test_linearization_matches_central_differences(z, u):
    A, B = qr.get_linearization(z, u)
    A_fd, B_fd = central_jacobians(z, u)
    np.testing.assert_allclose(A, A_fd, atol=1e-7)
    np.testing.assert_allclose(B, B_fd, atol=1e-7)


@pytest.mark.parametrize("seed", range(3))
def test_linearization_matches_sympy_jacobians(symbolic_model, seed):
    z, u = random_points(seed, 20)
    for n in range(z.shape[1]):
        A, B = qr.get_linearization(z[:, n], u[:, n])
        assert A.shape == (6, 6) and B.shape == (6, 2)
        np.testing.assert_allclose(A, symbolic_model["A"](z[:, n], u[:, n]), rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(B, symbolic_model["B"](z[:, n], u[:, n]), rtol=1e-13, atol=1e-15)


def test_linearization_at_hover_has_the_textbook_structure():
    A, B = qr.get_linearization(np.zeros(6), qr.U_HOVER)
    A_expected = np.eye(6)
    A_expected[0, 1] = A_expected[2, 3] = A_expected[4, 5] = DT_
    A_expected[1, 4] = -DT_ * G_  # tilting by theta accelerates by -g theta
    B_expected = np.zeros((6, 2))
    B_expected[3] = DT_ / M_
    B_expected[5] = [DT_ * R_ / I_, -DT_ * R_ / I_]
    np.testing.assert_allclose(A, A_expected, atol=1e-15)
    np.testing.assert_allclose(B, B_expected, atol=1e-15)


@pytest.mark.parametrize("n_points", [1, 7, 50])
def test_batched_linearization_equals_pointwise(n_points):
    z, u = random_points(10 + n_points, n_points)
    A, B = qr.get_linearization(z, u)
    assert A.shape == (n_points, 6, 6) and B.shape == (n_points, 6, 2)
    for n in range(n_points):
        A_n, B_n = qr.get_linearization(z[:, n], u[:, n])
        np.testing.assert_array_equal(A[n], A_n)
        np.testing.assert_array_equal(B[n], B_n)


def test_linearization_accepts_lists():
    z, u = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6], [2.0, 3.5]
    A, B = qr.get_linearization(z, u)
    A_fd, B_fd = central_jacobians(z, u)
    np.testing.assert_allclose(A, A_fd, atol=1e-7)
    np.testing.assert_allclose(B, B_fd, atol=1e-7)


@pytest.mark.parametrize(
    "z, u, name",
    [(np.zeros(5), qr.U_HOVER, "z"), (np.zeros(6), np.zeros(3), "u"), (np.zeros((6, 4)), np.zeros((2, 3)), "u"),
     (np.zeros((6, 4)), qr.U_HOVER, "u"), (np.full((6, 2), np.nan), np.zeros((2, 2)), "z")],
)
def test_linearization_rejects_bad_input(z, u, name):
    with pytest.raises(ValueError, match=names(name)):
        qr.get_linearization(z, u)


# ---------------------------------------------------------------------------
# second-order terms
# ---------------------------------------------------------------------------
def costates(seed, n):
    return np.random.default_rng(seed).normal(size=(n, 6))


@pytest.mark.parametrize("seed", range(3))
def test_second_order_terms_match_sympy_hessian(symbolic_model, seed):
    z, u = random_points(100 + seed, 15)
    lam = costates(seed, 15)
    Fzz, Fuz, Fuu = qr.second_order_terms(z, u, lam)
    assert Fzz.shape == (15, 6, 6) and Fuz.shape == (15, 2, 6) and Fuu.shape == (15, 2, 2)
    for n in range(15):
        H = symbolic_model["H"](z[:, n], u[:, n], lam[n])
        np.testing.assert_allclose(Fzz[n], H[:6, :6], atol=1e-14)
        np.testing.assert_allclose(Fuz[n], H[6:, :6], atol=1e-14)
        np.testing.assert_allclose(Fuu[n], H[6:, 6:], atol=1e-14)


@pytest.mark.parametrize("seed", range(3))
def test_second_order_terms_match_differences_of_the_jacobians(seed):
    """Column j of the Hessian of lam.F is d/dv_j of the gradient lam @ [A, B]."""
    z, u = random_points(200 + seed, 5)
    lam = costates(seed, 5)
    Fzz, Fuz, Fuu = qr.second_order_terms(z, u, lam)
    h = 1e-6
    for n in range(5):
        v = np.concatenate([z[:, n], u[:, n]])

        def gradient(w):
            A, B = qr.get_linearization(w[:6], w[6:])
            return lam[n] @ np.hstack([A, B])

        H = np.column_stack([(gradient(v + h * e) - gradient(v - h * e)) / (2 * h) for e in np.eye(8)])
        np.testing.assert_allclose(Fzz[n], H[:6, :6], atol=1e-7)
        np.testing.assert_allclose(Fuz[n], H[6:, :6], atol=1e-7)
        np.testing.assert_allclose(Fuu[n], H[6:, 6:], atol=1e-7)


# ---------------------------------------------------------------------------
# rollout
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("n_steps", [0, 1, 25])
def test_rollout_equals_repeated_steps(n_steps):
    rng = np.random.default_rng(n_steps)
    z0 = rng.normal(size=6)
    u = qr.U_HOVER[:, None] + rng.normal(scale=0.5, size=(2, n_steps))
    z = qr.rollout(z0, u)
    assert z.shape == (6, n_steps + 1)
    expected = [z0]
    for n in range(n_steps):
        expected.append(euler_reference(expected[-1], u[:, n]))
    np.testing.assert_allclose(z, np.column_stack(expected), rtol=1e-12, atol=1e-12)


def test_rollout_rejects_bad_input():
    with pytest.raises(ValueError, match=names("z0")):
        qr.rollout(np.zeros(5), np.zeros((2, 3)))
    with pytest.raises(ValueError, match=names("u")):
        qr.rollout(np.zeros(6), np.zeros((3, 3)))


# ---------------------------------------------------------------------------
# simulate
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("n_steps", [0, 1, 7, 333, 1000])
def test_simulate_shapes_and_time_grid(n_steps):
    t, z, u = qr.simulate(np.zeros(6), hover, n_steps)
    assert t.shape == (n_steps + 1,) and z.shape == (6, n_steps + 1) and u.shape == (2, n_steps)
    assert t[0] == 0.0
    assert t[-1] == n_steps * 0.01
    np.testing.assert_allclose(np.diff(t), DT_, rtol=1e-9)


def test_simulate_accepts_numpy_integer_horizon():
    t, z, u = qr.simulate(np.zeros(6), hover, np.int64(5))
    assert z.shape == (6, 6)


def test_simulate_logs_states_and_controls_of_the_closed_loop():
    def controller(z, i):
        return qr.U_HOVER + np.array([0.1 * np.sin(i), -0.3 * z[4]])

    z0 = np.array([0.5, 0.0, -0.2, 0.1, 0.05, 0.0])
    t, z, u = qr.simulate(z0, controller, 50)
    np.testing.assert_array_equal(z[:, 0], z0)
    for i in range(50):
        np.testing.assert_allclose(u[:, i], controller(z[:, i], i), rtol=1e-15)
        np.testing.assert_allclose(z[:, i + 1], euler_reference(z[:, i], u[:, i]), rtol=1e-12, atol=1e-12)


def test_controller_receives_a_copy_of_the_state():
    def vandal(z, i):
        z[:] = 1e3  # must not leak into the log
        return qr.U_HOVER

    z0 = np.array([0.1, 0.2, 0.3, 0.4, 0.05, 0.06])
    _, z, u = qr.simulate(z0, vandal, 20)
    np.testing.assert_array_equal(z, qr.rollout(z0, u))
    np.testing.assert_array_equal(z[:, 0], z0)


def test_controller_receives_the_step_index():
    seen = []
    qr.simulate(np.zeros(6), lambda z, i: seen.append(i) or qr.U_HOVER, 12)
    assert seen == list(range(12))


@pytest.mark.parametrize(
    "make_output",
    [lambda u: list(u), lambda u: tuple(u), lambda u: np.asarray(u).reshape(2, 1),
     lambda u: np.asarray(u).reshape(1, 2), lambda u: np.asarray(u)],
    ids=["list", "tuple", "column", "row", "array"],
)
def test_controller_output_forms(make_output):
    def base(z, i):
        return [qr.U_HOVER[0] + 0.01 * i, qr.U_HOVER[1] - 0.02]

    _, z_ref, u_ref = qr.simulate(np.zeros(6), base, 30)
    _, z, u = qr.simulate(np.zeros(6), lambda z, i: make_output(base(z, i)), 30)
    np.testing.assert_array_equal(u, u_ref)
    np.testing.assert_array_equal(z, z_ref)


def faulty_at(step, value):
    return lambda z, i: value if i == step else qr.U_HOVER


@pytest.mark.parametrize(
    "value",
    [[1.0, 2.0, 3.0], [np.nan], [np.nan, 1.0], [1.0, np.inf], [-np.inf, 0.0]],
    ids=["three", "one nan", "nan", "inf", "-inf"],
)
@pytest.mark.parametrize("step", [0, 5])
def test_bad_controller_output_raises_naming_the_step(value, step):
    with pytest.raises(ValueError, match=rf"step {step}\b"):
        qr.simulate(np.zeros(6), faulty_at(step, value), 10)


@pytest.mark.parametrize(
    "z0, horizon, name",
    [(np.zeros(5), 10, "z0"), (np.zeros((6, 1)), 10, "z0"), ([0, 0, np.nan, 0, 0, 0], 10, "z0"),
     ([0, np.inf, 0, 0, 0, 0], 10, "z0"), (np.zeros(6), -1, "horizon_length"), (np.zeros(6), 2.5, "horizon_length"),
     (np.zeros(6), True, "horizon_length")],
)
def test_simulate_rejects_bad_arguments(z0, horizon, name):
    with pytest.raises(ValueError, match=names(name)):
        qr.simulate(z0, hover, horizon)


def test_simulate_rejects_non_callable_controller():
    with pytest.raises(TypeError, match=names("controller")):
        qr.simulate(np.zeros(6), qr.U_HOVER, 10)


# --- disturbance ------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_disturbance_pushes_only_velocities_every_hundred_steps(seed):
    _, z, u = qr.simulate(np.zeros(6), hover, 1000, disturbance=True, seed=seed)
    d = pushes(z, u)
    push_steps = np.arange(0, 1000, 100)
    quiet = np.setdiff1d(np.arange(1000), push_steps)
    assert np.all(d[:, quiet] == 0.0)
    assert np.all(d[[0, 2, 4]] == 0.0)  # positions and angle are never pushed
    kicks = d[[1, 3, 5]][:, push_steps]
    assert np.all(kicks != 0.0)
    assert np.all(np.abs(kicks) < 1.0)


def test_disturbance_pushes_look_uniform_on_minus_one_one():
    _, z, u = qr.simulate(np.zeros(6), hover, 20001, disturbance=True, seed=123)
    kicks = np.sort(pushes(z, u, steps=range(0, 20001, 100))[[1, 3, 5]].ravel())
    n = kicks.size
    assert n == 3 * 201
    cdf = (kicks + 1.0) / 2.0  # uniform(-1, 1)
    ks = max((np.arange(1, n + 1) / n - cdf).max(), (cdf - np.arange(n) / n).max())
    assert ks < 1.63 / np.sqrt(n)  # Kolmogorov-Smirnov at the 1 % level


def test_disturbance_is_reproducible_with_a_seed():
    runs = [qr.simulate(np.zeros(6), hover, 500, disturbance=True, seed=7) for _ in range(2)]
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)


def test_different_seeds_give_different_pushes():
    _, z1, _ = qr.simulate(np.zeros(6), hover, 300, disturbance=True, seed=1)
    _, z2, _ = qr.simulate(np.zeros(6), hover, 300, disturbance=True, seed=2)
    assert not np.allclose(z1, z2)


def test_a_numpy_generator_works_as_seed():
    runs = [qr.simulate(np.zeros(6), hover, 300, disturbance=True, seed=np.random.default_rng(3)) for _ in range(2)]
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    assert np.any(pushes(runs[0][1], runs[0][2]) != 0.0)


def test_unseeded_disturbance_still_pushes():
    _, z, u = qr.simulate(np.zeros(6), hover, 201, disturbance=True)
    assert np.count_nonzero(pushes(z, u)) > 0


@pytest.mark.parametrize("seed", [None, 5])
def test_no_disturbance_means_no_pushes(seed):
    _, z, u = qr.simulate(np.zeros(6), hover, 1000, disturbance=False, seed=seed)
    assert np.all(pushes(z, u) == 0.0)
    np.testing.assert_allclose(z, 0.0, atol=1e-12)  # hover at rest from the origin stays put


# ---------------------------------------------------------------------------
# plot_trajectory
# ---------------------------------------------------------------------------
@pytest.fixture
def closing():
    """Collects figures and closes them after the test."""
    import matplotlib.pyplot as plt

    figs = []
    yield figs.append
    for fig in figs:
        plt.close(fig)


def xy_axes(fig, x, y):
    """The axes holding a line with data (x, y)."""
    found = [ax for ax in fig.axes for ln in ax.lines
             if np.array_equal(ln.get_xdata(), x) and np.array_equal(ln.get_ydata(), y)]
    assert found, "no axes shows the x-y path"
    return found[0]


def simple_run(n_steps=200):
    controller = lambda z, i: qr.U_HOVER + np.array([0.02 * np.cos(0.05 * i), 0.0])  # noqa: E731
    return qr.simulate(np.zeros(6), controller, n_steps)


@pytest.mark.parametrize("with_ref", ["none", "trajectory", "point"])
def test_plot_trajectory_labels_units_and_equal_aspect(closing, with_ref):
    t, z, u = simple_run()
    z_ref = {"none": None, "trajectory": z + 0.1, "point": np.array([1.0, 0, 2.0, 0, 0, 0])}[with_ref]
    fig = qr.plot_trajectory(t, z, u, z_ref=z_ref, title="a run")
    closing(fig)
    assert isinstance(fig, Figure)
    assert len(fig.axes) >= 2
    for ax in fig.axes:
        for label in (ax.get_xlabel(), ax.get_ylabel()):
            assert re.search(r"\S.*\[[^\]]+\]", label), f"label {label!r} lacks a unit in brackets"
    ax = xy_axes(fig, z[0], z[2])
    assert ax.get_aspect() == 1.0
    if with_ref == "trajectory":
        xy_axes(fig, z_ref[0], z_ref[2])
    fig.savefig(io.BytesIO(), format="png")  # the layout renders without warnings


def test_plot_trajectory_reuses_a_given_figure(closing):
    t, z, u = simple_run(50)
    fig = Figure()
    closing(fig)
    fig.add_subplot().plot([7.0, 8.0, 9.0], [1.0, 2.0, 3.0])  # stale content
    out = qr.plot_trajectory(t, z, u, fig=fig)
    assert out is fig
    xy_axes(fig, z[0], z[2])
    assert not any(np.array_equal(ln.get_xdata(), [7.0, 8.0, 9.0]) for ax in fig.axes for ln in ax.lines)


def test_plot_trajectory_rejects_mismatched_shapes(closing):
    t, z, u = simple_run(50)
    with pytest.raises(ValueError, match=names("z")):
        qr.plot_trajectory(t, z[:, :-1], u)
    with pytest.raises(ValueError, match=names("u")):
        qr.plot_trajectory(t, z, u[:, :-1])


def test_plot_trajectory_marks_waypoints(closing):
    t, z, u = simple_run(50)
    waypoints = [(1.0, 2.0), (-0.5, 0.25)]
    fig = qr.plot_trajectory(t, z, u, waypoints=waypoints)
    closing(fig)
    assert xy_axes(fig, [1.0, -0.5], [2.0, 0.25]) is xy_axes(fig, z[0], z[2])  # stars on the path axes


def test_plot_tracking_errors_draws_distance_and_angle_error(closing):
    t, z, _ = simple_run(100)
    z_ref = z.copy()
    z_ref[0] += 0.3  # 0.3 m to the side, 0.4 m up: 0.5 m away
    z_ref[2] -= 0.4
    z_ref[4] -= 0.1
    fig = qr.plot_tracking_errors({"run": (t, z, z_ref)})
    closing(fig)
    assert isinstance(fig, Figure)
    distance = [ln for ax in fig.axes for ln in ax.lines if ln.get_label() == "run"]
    assert len(distance) == 2
    np.testing.assert_allclose(distance[0].get_ydata(), 0.5, rtol=1e-12)
    np.testing.assert_allclose(distance[1].get_ydata(), 0.1, rtol=1e-9)
    for ax in fig.axes:
        assert re.search(r"\[[^\]]+\]", ax.get_xlabel()) and re.search(r"\[[^\]]+\]", ax.get_ylabel())
    fig.savefig(io.BytesIO(), format="png")


def test_plot_costs_shows_every_gap_to_the_final_cost_on_a_symmetric_log_scale(closing):
    costs = [10.0, 4.0, 2.9, 3.001, 3.0]  # a solver may pass below its final cost on the way
    fig = qr.plot_costs(costs)
    closing(fig)
    (ax,) = fig.axes
    assert ax.get_yscale() == "symlog"
    (line,) = ax.lines
    np.testing.assert_array_equal(line.get_xdata(), [0, 1, 2, 3, 4])  # every point, the final zero too
    np.testing.assert_allclose(line.get_ydata(), [7.0, 1.0, -0.1, 0.001, 0.0], rtol=1e-9, atol=1e-12)
    assert ax.get_xlabel() and ax.get_ylabel()
    fig.savefig(io.BytesIO(), format="png")


# ---------------------------------------------------------------------------
# animation
# ---------------------------------------------------------------------------
def test_outside_a_notebook_animate_robot_returns_the_animation():
    anim = qr.animate_robot(np.zeros((6, 3)), np.zeros((2, 2)))
    assert isinstance(anim, FuncAnimation)  # a notebook would display it and return None
    anim.to_jshtml()


def embedded_frames(html):
    """Number of PNG frames embedded in a to_jshtml() page."""
    return len(re.findall(r'frames\[\d+\] = "data:image/png;base64,', html))


def test_animate_robot_returns_a_funcanimation_outside_notebooks():
    x, u = straight_climb(100)
    anim = qr.animate_robot(x, u, max_frames=5)
    assert isinstance(anim, FuncAnimation)
    html = anim.to_jshtml()  # renders every frame, no ffmpeg involved
    assert "<script" in html and embedded_frames(html) == 5


@pytest.mark.parametrize("n_steps", [1, 10, 1000])
@pytest.mark.parametrize("max_frames", [2, 5, 80])
def test_number_of_frames_is_bounded(n_steps, max_frames):
    x, u = straight_climb(n_steps)
    anim = qr.make_animation(x, u, max_frames=max_frames)
    frames = frames_of(anim)
    assert 2 <= len(frames) <= max_frames
    assert frames[0] == 0 and frames[-1] == n_steps  # first and last state are shown
    assert np.all(np.diff(frames) > 0)
    if n_steps + 1 <= max_frames:
        np.testing.assert_array_equal(frames, np.arange(n_steps + 1))
    if len(frames) > 11:  # drawing 80 frames (saving draws each) takes seconds: the short cases draw them all
        shown_frames(anim, upto=0)  # rendered (an animation deleted unrendered warns)
        return
    _, shown = shown_frames(anim, drawn_robot)  # every frame drawn, as saving draws them
    assert list(shown) == frames.tolist()
    last = shown[n_steps]  # the last frame shows the last state, its path the whole one
    np.testing.assert_allclose(last["body"].mean(axis=1), x[[0, 2], n_steps], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(last["path"], x[[0, 2]])
    assert last["title"] == f"t = {n_steps * DT_:5.2f} s"


def test_max_frames_one_is_respected():
    """max_frames is documented as an upper bound on the number of frames."""
    x, u = straight_climb(1000)
    anim = qr.make_animation(x, u, max_frames=1)
    frames = frames_of(anim)
    _, shown = shown_frames(anim, lambda fig: fig.axes[0].get_title())
    assert list(frames) == [0] and shown == {0: "t =  0.00 s"}  # saved, too, it is the one frame


def test_animation_plays_back_in_real_time():
    x, u = straight_climb(1000)
    anim = qr.make_animation(x, u, max_frames=80)
    frames = frames_of(anim)
    duration_ms = anim.event_source.interval * (len(frames) - 1)
    assert duration_ms == pytest.approx(1000 * 1000 * DT_, rel=0.02)
    _, shown = shown_frames(anim, lambda fig: fig.axes[0].get_title(), upto=frames[1])
    assert shown == {0: "t =  0.00 s", frames[1]: f"t = {frames[1] * DT_:5.2f} s"}  # the time of each frame


def test_animation_view_contains_the_whole_path():
    x, u = straight_climb(300)
    x = x.copy()
    x[0] += np.linspace(-3, 4, x.shape[1])
    anim = qr.make_animation(x, u)
    fig, _ = shown_frames(anim, upto=0)  # the figure the animation draws on, as its writer gets it
    ax = fig.axes[0]
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert x0 < x[0].min() - R_ and x[0].max() + R_ < x1
    assert y0 < x[2].min() - R_ and x[2].max() + R_ < y1
    assert ax.get_aspect() == 1.0


def test_to_jshtml_of_a_long_trajectory_embeds_at_most_max_frames():
    x, u = straight_climb(1000)
    anim = qr.make_animation(x, u, max_frames=8)
    assert 2 <= embedded_frames(anim.to_jshtml()) <= 8


def test_animate_robot_writes_a_gif(tmp_path):
    x, u = straight_climb(1000)
    path = tmp_path / "a.gif"
    anim = qr.animate_robot(x, u, filename=path, max_frames=10)
    assert isinstance(anim, FuncAnimation)
    with Image.open(path) as im:
        assert im.format == "GIF"
        assert im.n_frames > 1
        assert im.n_frames <= 10


def test_animate_robot_writes_an_html_page(tmp_path):
    x, u = straight_climb(50)
    path = tmp_path / "a.html"
    qr.animate_robot(x, u, filename=path, max_frames=4)
    text = path.read_text(encoding="utf-8")
    assert "<script" in text and embedded_frames(text) == 4


def test_animate_robot_in_a_notebook_displays_once_and_returns_none(monkeypatch):
    import IPython
    import IPython.display
    import matplotlib.pyplot as plt

    class KernelShell:  # what get_ipython() returns in Jupyter: a shell with a kernel
        kernel = object()

    shown = []
    monkeypatch.setattr(IPython, "get_ipython", lambda: KernelShell())
    monkeypatch.setattr(IPython.display, "display", lambda *objs, **kw: shown.append(objs))
    figures = plt.get_fignums()
    x, u = straight_climb(100)
    assert qr.animate_robot(x, u, max_frames=4) is None
    assert len(shown) == 1
    (obj,) = shown[0]
    assert isinstance(obj, IPython.display.HTML)
    assert "<script" in obj.data
    assert plt.get_fignums() == figures  # no pyplot figure, which the inline backend would show again


@pytest.mark.parametrize("n, u1, u2", [(3, 1.0, 4.0), (6, 5.0, 0.5), (8, 2.0, 2.0)])
def test_thrust_lines_are_proportional_to_each_rotor_control(n, u1, u2):
    n_steps = 10
    u = np.tile(qr.U_HOVER[:, None], (1, n_steps))
    u[:, n] = [u1, u2]
    x = np.zeros((6, n_steps + 1))
    x[0], x[2], x[4] = 0.3, -0.2, 0.4  # tilted robot at (0.3, -0.2)
    anim = qr.make_animation(x, u, max_frames=80)
    _, shown = shown_frames(anim, drawn_robot, upto=n)
    th = x[4, n]
    body_axis = np.array([math.cos(th), math.sin(th)])
    normal = np.array([-math.sin(th), math.cos(th)])
    centre = np.array([x[0, n], x[2, n]])
    lengths = []
    for label, rotor, thrust in (("u1", centre + R_ * body_axis, u1), ("u2", centre - R_ * body_axis, u2)):
        (start, tip) = shown[n][label].T  # the segment drawn at frame n: from (x0, y0) to (x1, y1)
        np.testing.assert_allclose(start, rotor, atol=1e-12)  # drawn from its own rotor
        np.testing.assert_allclose((tip - start) @ body_axis, 0.0, atol=1e-12)  # along the body normal
        assert (tip - start) @ normal > 0
        lengths.append(np.linalg.norm(tip - start))
    np.testing.assert_allclose(lengths, qr.THRUST_SCALE * np.array([u1, u2]), rtol=1e-12)
    assert lengths[0] / lengths[1] == pytest.approx(u1 / u2, rel=1e-12)


def test_animation_title_shows_the_time_of_the_frame():
    x, u = straight_climb(10)
    anim = qr.make_animation(x, u)
    _, shown = shown_frames(anim, lambda fig: fig.axes[0].get_title(), upto=7)
    assert "0.07" in shown[7] and "0.06" in shown[6]


@pytest.mark.parametrize(
    "x, u, name",
    [(np.zeros((5, 11)), np.zeros((2, 10)), "x"), (np.zeros((6, 11)), np.zeros((2, 9)), "u"),
     (np.full((6, 11), np.nan), np.zeros((2, 10)), "x")],
)
def test_make_animation_rejects_bad_input(x, u, name):
    with pytest.raises(ValueError, match=names(name)):
        qr.make_animation(x, u)


def test_make_animation_rejects_non_positive_dt():
    x, u = straight_climb(10)
    with pytest.raises(ValueError, match=names("dt")):
        qr.make_animation(x, u, dt=0.0)


@pytest.mark.parametrize("call, kind", [
    (lambda: qr.as_count("3", "steps"), TypeError),
    (lambda: qr.as_count(3.0, "steps"), TypeError),
    (lambda: qr.as_count(True, "steps"), TypeError),
    (lambda: qr.as_count(-1, "steps"), ValueError),
    (lambda: qr.as_positive("1", "mass"), TypeError),
    (lambda: qr.as_positive(None, "mass"), TypeError),
    (lambda: qr.as_positive(-1.0, "mass"), ValueError),
    (lambda: qr.as_array("abc", "z", (6,)), TypeError),
    (lambda: qr.as_array(np.zeros(5), "z", (6,)), ValueError),
    (lambda: qr.simulate(np.zeros(6), lambda z, i: qr.U_HOVER, "10"), TypeError),
    (lambda: qr.model(mass="heavy"), TypeError),
])
def test_a_wrong_kind_of_argument_is_a_type_error_and_a_bad_value_a_value_error(call, kind):
    with pytest.raises(kind) as raised:
        call()
    assert isinstance(raised.value, ValueError)  # a wrong kind is a ValueError too: earlier code catches it
    assert (type(raised.value) is qr.ArgumentTypeError) == (kind is TypeError)
