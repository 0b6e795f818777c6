"""The compiled trajectory kernels (``planar_quadrotor.trajectory_kernels``) against their NumPy forms.

Oracle: the same problem on the NumPy form of the model (``numpy_model.numpy_form``: the model's own
``step_batch``, ``linearize``, ``second_order``, ``step``, which ``ocp.Problem`` takes for any model
that does not declare itself a planar quadrotor).  Each kernel on random robots (efficiencies
included) and random trajectories to 1e-12 (relative where the numbers are large); the solvers on
both forms: the same iterations, J and controls to rounding.  The interior point's bound kernels
against the NumPy forms they replace, bit for bit.
"""
from __future__ import annotations

import numpy as np
import pytest

import ilqr
import quadrotor
from numpy_model import largest_step as numpy_largest_step
from numpy_model import numpy_form
from planar_quadrotor import ocp, sqp, trajectory_kernels
from realtime_oracle import from_python

INF = np.inf
GROUND = np.array([-INF, -INF, 0.0, -INF, -INF, -INF])
COARSE = quadrotor.model(dt=0.04)


def close(a, b, tol=1e-12):
    """``a`` equals ``b`` to ``tol``, relative where ``|b| > 1``."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape
    np.testing.assert_array_less(np.abs(a - b), tol * np.maximum(1.0, np.abs(b)) + 1e-300)


def random_model(rng):
    return quadrotor.model(mass=rng.uniform(0.3, 1.0), inertia=rng.uniform(0.05, 0.3), length=rng.uniform(0.1, 0.3),
                           dt=rng.choice([0.01, 0.04]), efficiency=(rng.uniform(0.7, 1.0), rng.uniform(0.7, 1.0)))


def random_trajectory(rng, N):
    z = rng.normal(size=(6, N + 1)) * np.array([1, 1, 1, 1, 3, 3])[:, None]
    return z, rng.uniform(0.0, 10.0, size=(2, N))


def problems(seed, N=40):
    """The same random problem twice: on a random robot (the kernels) and on its NumPy form."""
    rng = np.random.default_rng(seed)
    model = random_model(rng)
    cost = ilqr.flip_cost(COARSE)
    cost = cost.window(0, N) if N < cost.horizon_length else cost
    z0 = rng.normal(size=6)
    compiled, plain = (ocp.Problem(m, cost, z0, horizon_length=N) for m in (model, numpy_form(model)))
    assert compiled._compiled is not None and plain._compiled is None
    return rng, compiled, plain


def test_the_numpy_form_declares_no_quadrotor():
    plain = numpy_form(quadrotor.model(mass=0.7))
    assert quadrotor.quadrotor_parameters(plain) is None
    assert ocp.compiled_parameters(plain, 6, 2) is None
    assert ocp.compiled_parameters(quadrotor.model(), 6, 2).mass == quadrotor.MASS
    assert ocp.compiled_parameters(quadrotor.model(), 6, 1) is None  # not the quadrotor's sizes


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("exact", [False, True])
def test_stage_qp_is_the_problems(seed, exact):
    rng, compiled, plain = problems(seed)
    z, u = random_trajectory(rng, compiled.N)
    lam = rng.normal(size=(compiled.N, 6)) * 10 if exact else None
    got, want = compiled.stage_qp(z, u, lam), plain.stage_qp(z, u, lam)
    for a, b in zip(got, want):
        close(a, b)
    assert np.array_equal(got.H, np.swapaxes(got.H, 1, 2))  # symmetric, to the bit
    z[4, 3] = np.nan  # non-finite Jacobians: both raise
    for problem in (compiled, plain):
        with pytest.raises(ValueError):
            problem.stage_qp(z, u, lam)


@pytest.mark.parametrize("seed", range(4))
def test_a_windows_stage_qp_is_the_problems(seed):
    """The kernel on a window ``[start, start + L)`` of the task's arrays (as the real-time call takes it)."""
    rng = np.random.default_rng(seed)
    model = random_model(rng)
    cost = ilqr.flip_cost(COARSE)
    N = cost.horizon_length
    start = int(rng.integers(0, N - 5))
    L = int(rng.integers(1, min(100, N - start) + 1))
    Z = rng.normal(size=(L + 1, 6)) * [1, 1, 1, 1, 3, 3]
    U = rng.uniform(0.0, 10.0, size=(L, 2))
    want = ocp.Problem(numpy_form(COARSE), cost, np.zeros(6)).window(start, start + L,
                                                                   model=numpy_form(model)).stage_qp(Z.T, U.T)
    s = 8
    H, AB, g, c = np.zeros((L + 1, s, s)), np.zeros((L, 6, s)), np.zeros((L + 1, s)), np.zeros((L, 6))
    stage_qp = from_python(trajectory_kernels.stage_qp)
    costs, parameters = trajectory_kernels.cost_arrays(cost, N), trajectory_kernels.model_parameters(model)
    assert stage_qp(Z, U, start, L, costs, parameters, H, AB, g, c)
    for got, expected in ((H, want.H), (AB, want.AB), (g, want.g), (c, want.c)):
        close(got, expected)
    Z[min(3, L), 4] = np.inf
    assert not stage_qp(Z, U, start, L, costs, parameters, H, AB, g, c) or L < 4


@pytest.mark.parametrize("seed", range(4))
def test_values_are_the_cost_and_the_defects(seed):
    rng, compiled, plain = problems(seed)
    z, u = random_trajectory(rng, compiled.N)
    J, c = compiled.values(z, u)
    close(J, plain.total(z, u))
    close(c, plain.defects(z, u))
    close(compiled.defects(z, u), c, 0.0)
    assert compiled.total(z, u) == plain.total(z, u) == plain.cost.total(z, u)  # the reported J: the cost's own sum


@pytest.mark.parametrize("seed", range(4))
def test_the_rollout_is_the_models(seed):
    rng, compiled, plain = problems(seed)
    N = compiled.N
    u = rng.uniform(0.0, 10.0, size=(2, N))
    for a, b in zip(compiled.rollout(u), plain.rollout(u)):  # open loop
        close(a, b)
    k = rng.normal(size=(N, 2))
    for a, b in zip(compiled.rollout(u, k=k, alpha=0.5), plain.rollout(u, k=k, alpha=0.5)):
        close(a, b)
    z, _ = plain.rollout(u)
    K = rng.normal(size=(N, 2, 6)) * 0.3
    z_other = z + rng.normal(size=z.shape) * 0.01
    for bounds in (None, ocp.Bounds.of(N, 6, 2, u_min=0.0, u_max=10.0)):
        compiled.bounds = plain.bounds = ocp.Bounds() if bounds is None else bounds
        got, want = compiled.rollout(u, K, k, 0.25, z_other), plain.rollout(u, K, k, 0.25, z_other)
        for a, b in zip(got, want):
            close(a, b)
        if bounds is not None:
            assert got[1].min() >= 0.0 and got[1].max() <= 10.0 and (got[1] == 10.0).any()
    assert compiled.rollout(np.full((2, N), 1e308)) == (None, None) == plain.rollout(np.full((2, N), 1e308))
    u[1, 5] = np.nan
    assert compiled.rollout(u) == (None, None) == plain.rollout(u)


def test_a_nan_control_is_not_clipped_into_the_box():
    model = quadrotor.model()
    u = np.full((2, 10), 3.0)
    u[0, 4] = np.nan
    z = np.zeros((6, 11))
    K = np.zeros((10, 2, 6))
    lo, hi = np.zeros((2, 10)), np.full((2, 10), 10.0)
    assert ocp.model_rollout(model, np.zeros(6), u, K, None, 1.0, z, lo, hi) == (None, None)
    assert ocp.model_rollout(numpy_form(model), np.zeros(6), u, K, None, 1.0, z, lo, hi) == (None, None)


SOLVES = [("flip", {}), ("flip", {"u_min": 0.0, "u_max": 10.0, "z_min": GROUND}),
          ("vertical", {"u_min": 0.0, "u_max": 10.0})]


@pytest.mark.parametrize("task, limits", SOLVES, ids=["flip", "flip, 0..10 N, ground", "vertical, 0..10 N"])
def test_the_interior_point_takes_the_same_steps(task, limits):
    """On the course's robot and its NumPy form: the same iterations, J and controls to rounding."""
    cost = ilqr.flip_cost() if task == "flip" else ilqr.vertical_pose_cost()
    compiled = ilqr.solve(np.zeros(6), cost=cost, **limits)
    plain = ilqr.solve(np.zeros(6), cost=cost, model=numpy_form(quadrotor.model()), **limits)
    assert compiled.converged and plain.converged
    assert compiled.iterations == plain.iterations
    assert [r.alpha for r in compiled.history] == [r.alpha for r in plain.history]
    close(compiled.cost, plain.cost, 1e-12)
    close(compiled.u, plain.u, 1e-7)


def test_the_course_ilqr_takes_the_same_steps():
    cost = ilqr.vertical_pose_cost()
    compiled = ilqr.solve(np.zeros(6), cost=cost, method="ilqr", u_min=0.0, u_max=10.0, max_iterations=30)
    plain = ilqr.solve(np.zeros(6), cost=cost, method="ilqr", u_min=0.0, u_max=10.0, max_iterations=30,
                       model=numpy_form(quadrotor.model()))
    assert compiled.iterations == plain.iterations
    assert [r.alpha for r in compiled.history] == [r.alpha for r in plain.history]
    close(compiled.cost, plain.cost, 1e-10)
    close(compiled.u, plain.u, 1e-6)


# ---------------------------------------------------------------------------
# the interior point's bound kernels, against the NumPy forms they replace (bit for bit: the same
# operations in the same order, and a min is exact)
# ---------------------------------------------------------------------------
def bound_case(rng, k):
    """Slacks, multipliers and a step of a stacked vector of ``3k`` entries with ``k`` lower and ``k`` upper
    bounds, some steps tiny, some large, some zero."""
    size = 3 * k
    il, iu = np.sort(rng.choice(size, k, replace=False)), np.sort(rng.choice(size, k, replace=False))
    dx = rng.normal(size=size) * 10.0 ** rng.integers(-8, 3, size)
    dx[rng.random(size) < 0.1] = 0.0
    s_l, s_u = 10.0 ** rng.uniform(-9, 1, k), 10.0 ** rng.uniform(-9, 1, k)
    zl, zu = 10.0 ** rng.uniform(-6, 2, k), 10.0 ** rng.uniform(-6, 2, k)
    return dx, il.astype(np.int64), iu.astype(np.int64), s_l, s_u, zl, zu


@pytest.mark.parametrize("seed", range(8))
def test_the_bound_kernels_are_the_numpy_forms_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    for k in (0, 1, 7, 64, 1000):
        dx, il, iu, s_l, s_u, zl, zu = bound_case(rng, k)
        mu, tau = 10.0 ** rng.uniform(-9, -1), rng.choice([0.99, 0.995, 1 - 1e-9])
        want_l = mu / s_l - zl - zl / s_l * dx[il]
        want_u = mu / s_u - zu + zu / s_u * dx[iu]
        want_max = min(numpy_largest_step(s_l, dx[il], tau), numpy_largest_step(s_u, -dx[iu], tau))
        want_du = min(numpy_largest_step(zl, want_l, tau), numpy_largest_step(zu, want_u, tau))
        dzl, dzu = np.full(k, np.nan), np.full(k, np.nan)
        got_max, got_du = trajectory_kernels.bound_steps(dx, il, iu, s_l, s_u, zl, zu, mu, tau, dzl, dzu)
        assert (dzl == want_l).all() and (dzu == want_u).all()
        assert (got_max, got_du) == (want_max, want_du)
        assert trajectory_kernels.primal_step(dx, il, iu, s_l, s_u, tau) == want_max
        sigma, want = np.zeros(dx.size), np.zeros(dx.size)
        with np.errstate(over="ignore"):
            want[il] += np.minimum(zl / s_l, 1e6)  # a low cap: some ratios are capped
            want[iu] += np.minimum(zu / s_u, 1e6)
        trajectory_kernels.bound_curvature(il, iu, zl, s_l, zu, s_u, 1e6, sigma)
        assert (sigma == want).all()
        g_bar, want = np.empty(dx.size), dx.copy()
        want[il] -= mu / s_l
        want[iu] += mu / s_u
        trajectory_kernels.barrier_gradient(dx, il, iu, s_l, s_u, mu, g_bar)
        assert (g_bar == want).all()


def test_largest_step_keeps_numpys_edge_cases():
    step = trajectory_kernels.largest_step
    one, tau = np.ones(3), 0.99
    cases = [np.array([0.5, 2.0, 3.0]),  # nothing shrinks
             np.array([-0.5, -2.0, 3.0]),  # the second ratio is the smallest
             np.array([-0.5, np.nan, -4.0]),  # a NaN step is not shrinking
             np.array([-1e-320, -1.0, 2.0])]  # a ratio that overflows: inf, the other one wins
    for ds in cases:
        assert step(one, ds, tau) == numpy_largest_step(one, ds, tau)
    assert step(np.array([np.nan, 1.0]), np.array([-1.0, -4.0]), tau) == 1.0  # a NaN ratio: NumPy's min(1.0, nan)
    assert numpy_largest_step(np.array([np.nan, 1.0]), np.array([-1.0, -4.0]), tau) == 1.0
    assert step(np.zeros(0), np.zeros(0), tau) == 1.0
    # a zero slack: NumPy's division (inf, capped), not Python's ZeroDivisionError; a NaN ratio stays NaN
    sigma = np.zeros(2)
    trajectory_kernels.bound_curvature(np.array([0, 1]), np.zeros(0, dtype=np.int64), np.array([1.0, np.nan]),
                                       np.array([0.0, 1.0]), np.zeros(0), np.zeros(0), 1e20, sigma)
    assert sigma[0] == 1e20 and np.isnan(sigma[1])
    # sqp's name takes any one shape (the real-time oracle's (L, 2) controls)
    s, ds = np.random.default_rng(1).random((5, 2)), -np.random.default_rng(2).random((5, 2))
    assert sqp.largest_step(s, ds, 0.995) == numpy_largest_step(s, ds, 0.995)
