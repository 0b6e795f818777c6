"""Control limits: the box QP, the control-limited Riccati pass and bounded iLQR."""
import numpy as np
import pytest
from scipy.optimize import lsq_linear

import ilqr
import lqr
import quadrotor


def random_spd(rng, m):
    L = rng.normal(size=(m, m))
    return L @ L.T + 0.1 * np.eye(m)


@pytest.mark.parametrize("seed", range(20))
def test_box_qp_matches_bounded_least_squares(seed):
    # 1/2 x'Hx + g'x = 1/2 |L'x + L^{-1} g|^2 + const with H = L L': an independent bounded solver.
    rng = np.random.default_rng(seed)
    m = int(rng.integers(1, 5))
    H = random_spd(rng, m)
    g = 3 * rng.normal(size=m)
    lower = -rng.uniform(0, 1, m)
    upper = rng.uniform(0, 1, m)
    x, free = lqr.box_qp(H, g, lower, upper)
    L = np.linalg.cholesky(H)
    ref = lsq_linear(L.T, -np.linalg.solve(L, g), bounds=(lower, upper), tol=1e-14, method="bvls").x
    np.testing.assert_allclose(x, ref, atol=1e-9)
    assert np.all(x >= lower) and np.all(x <= upper)
    grad = g + H @ x
    np.testing.assert_allclose(grad[free], 0.0, atol=1e-9)


def test_box_qp_interior_solution_is_the_newton_step():
    H = np.array([[2.0, 0.3], [0.3, 1.0]])
    g = np.array([0.1, -0.2])
    x, free = lqr.box_qp(H, g, -np.ones(2), np.ones(2))
    np.testing.assert_allclose(x, -np.linalg.solve(H, g), atol=1e-14)
    assert free.all()


def lq_problem(seed, N=15, n=4, m=2):
    rng = np.random.default_rng(seed)
    A = np.eye(n) + 0.1 * rng.normal(size=(N, n, n))
    B = rng.normal(size=(N, n, m))
    Q = np.array([random_spd(rng, n) for _ in range(N + 1)])
    R = np.array([random_spd(rng, m) for _ in range(N)])
    return A, B, Q, R, rng.normal(size=(N + 1, n)), rng.normal(size=(N, m))


def test_loose_bounds_change_nothing():
    A, B, Q, R, q, r = lq_problem(0)
    free = lqr.finite_horizon_lqr(A, B, Q, R, q=q, r=r)
    big = np.full(r.shape, 1e9)
    boxed = lqr.finite_horizon_lqr(A, B, Q, R, q=q, r=r, k_lower=-big, k_upper=big)
    for a, b in zip(free[:5], boxed[:5]):
        np.testing.assert_array_equal(a, b)


def test_clamped_rows_of_K_are_zero_and_k_in_the_box():
    A, B, Q, R, q, r = lq_problem(1)
    free = lqr.finite_horizon_lqr(A, B, Q, R, q=q, r=r)
    bound = 0.3 * np.abs(free.k).mean()
    lo, hi = np.full(r.shape, -bound), np.full(r.shape, bound)
    sol = lqr.finite_horizon_lqr(A, B, Q, R, q=q, r=r, k_lower=lo, k_upper=hi)
    assert np.all(sol.k >= lo - 1e-15) and np.all(sol.k <= hi + 1e-15)
    clamped = np.isclose(sol.k, lo) | np.isclose(sol.k, hi)
    assert clamped.any() and (~clamped).any()
    np.testing.assert_array_equal(sol.K[clamped], 0.0)
    assert np.all(np.abs(sol.K[~clamped]).sum(axis=-1) > 0)


def test_box_arguments_are_checked():
    A, B, Q, R, q, r = lq_problem(2)
    with pytest.raises(ValueError, match="k_lower and k_upper"):
        lqr.finite_horizon_lqr(A, B, Q, R, k_lower=np.zeros(r.shape))
    with pytest.raises(ValueError, match="k_lower <= 0 <= k_upper"):
        lqr.finite_horizon_lqr(A, B, Q, R, k_lower=np.ones(r.shape), k_upper=2 * np.ones(r.shape))


def total_gradient(cost, z, u):
    """dJ/du of the rollout cost (ilqr.cost_gradient, checked against finite differences in test_ilqr)."""
    return ilqr.cost_gradient(z[:, 0], u, cost)[0]


def solve_bounded(name):
    """A benchmark task solved with 0 <= u <= 10 N, checked to converge inside the box."""
    cost = ilqr.cost_from_spec(name)
    res = ilqr.solve(np.zeros(6), ilqr.hover_guess(1000), cost, u_min=0.0, u_max=10.0)
    assert res.converged, res.reason
    assert res.u.min() >= 0.0 and res.u.max() <= 10.0
    return cost, res


@pytest.fixture(scope="module")
def bounded_vertical():
    return solve_bounded("vertical")


def test_bounded_vertical_pose_respects_bounds_and_meets_waypoints(bounded_vertical):
    cost, res = bounded_vertical
    assert np.isclose(res.u.min(), 0.0)  # the bound is active: unconstrained min(u) is -3.05 N
    np.testing.assert_allclose(res.z, quadrotor.rollout(np.zeros(6), res.u), atol=1e-12)
    wp = res.z[[0, 2, 4], 500]
    assert np.hypot(wp[0] - 3, wp[1] - 3) < 0.05 and abs(wp[2] - np.pi / 2) < 0.05
    assert np.hypot(res.z[0, -1], res.z[2, -1]) < 0.05 and abs(res.z[4, -1]) < 0.05
    # IPOPT on the same bounded problem (benchmarks/benchmark.py --bounds): J = 564.76696
    assert res.cost == pytest.approx(564.7657, abs=2e-3)
    assert np.all(np.diff(res.costs) <= 0)


def projected_gradient(cost, res, lo=0.0, hi=10.0):
    """Projected gradient of J at a bounded solution, the gradient at the hover guess (scale), the lower-bound mask."""
    g = total_gradient(cost, res.z, res.u)
    u0 = ilqr.hover_guess(res.u.shape[1])
    scale = np.abs(total_gradient(cost, quadrotor.rollout(np.zeros(6), u0), u0)).max()
    at_lo, at_hi = res.u <= lo + 1e-6, res.u >= hi - 1e-6  # an interior point stops ~mu/z inside
    projected = np.where(at_lo, np.minimum(g, 0.0), np.where(at_hi, np.maximum(g, 0.0), g))
    return projected, g, scale, at_lo


def test_bounded_solution_is_stationary(bounded_vertical):
    projected, g, scale, at_lo = projected_gradient(*bounded_vertical)
    assert np.abs(projected).max() < 1e-8 * scale
    assert np.abs(g[at_lo]).max() > 1e-3  # the clamped controls really want to go lower


def test_bounded_policy_clamps(bounded_vertical):
    _, res = bounded_vertical
    u = res.policy(res.z[:, 10] + np.array([0, 0, 0, -50.0, 0, 0]), 10)
    assert np.all(u >= 0.0) and np.all(u <= 10.0)
    t, z, u = quadrotor.simulate(np.zeros(6), res.policy, 1000)
    np.testing.assert_allclose(z, res.z, atol=1e-8)


def test_per_rotor_bounds_and_bad_bounds():
    cost = ilqr.QuadraticCost(np.zeros(6), np.eye(6), quadrotor.U_HOVER, np.eye(2))
    res = ilqr.solve(np.array([0, 0, 1.0, 0, 0, 0]), ilqr.hover_guess(50), cost, u_min=[0.0, 1.0], u_max=[3.0, 2.5])
    assert np.all(res.u[0] >= 0) and np.all(res.u[0] <= 3) and np.all(res.u[1] >= 1) and np.all(res.u[1] <= 2.5)
    with pytest.raises(ValueError, match="u_min must be below u_max"):
        ilqr.solve(np.zeros(6), ilqr.hover_guess(10), cost, u_min=5.0, u_max=1.0)


def test_unbounded_solve_is_unchanged_by_infinite_bounds():
    cost = ilqr.QuadraticCost(np.array([1.0, 0, 1.0, 0, 0, 0]), np.eye(6), quadrotor.U_HOVER, 0.1 * np.eye(2))
    a = ilqr.solve(np.zeros(6), ilqr.hover_guess(200), cost)
    b = ilqr.solve(np.zeros(6), ilqr.hover_guess(200), cost, u_min=-np.inf, u_max=np.inf)
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-12)
    assert a.iterations == b.iterations


@pytest.fixture(scope="module")
def bounded_flip():
    return solve_bounded("flip")


def test_bounded_flip_reaches_the_ipopt_optimum(bounded_flip):
    cost, res = bounded_flip
    # IPOPT on the same bounded problem from the waypoint state guess: J = 3310.924747
    # (from the hover guess it stops at 8463.4; control-limited iLQR from hover at 6775.6)
    assert res.cost == pytest.approx(3310.9247, abs=1e-3)
    for n, (x, y, theta) in ((500, (1.5, 3.0, np.pi)), (1000, (3.0, 0.0, 2 * np.pi))):
        assert np.hypot(res.z[0, n] - x, res.z[2, n] - y) < 0.05 and abs(res.z[4, n] - theta) < 0.05
    projected, _, scale, at_lo = projected_gradient(cost, res)
    assert at_lo.any() and np.abs(projected).max() < 1e-8 * scale


def test_a_scalar_state_bound_is_refused_with_the_grounds_form():
    cost = ilqr.vertical_pose_cost()
    with pytest.raises(ValueError, match=r"would bound every state .*z_min=\[-np.inf, -np.inf, 0.0, -np.inf"):
        ilqr.solve(np.zeros(6), cost=cost, z_min=0.0)
    with pytest.raises(ValueError, match=r"z_max=10.0 would bound every state"):
        ilqr.solve(np.zeros(6), cost=cost, z_max=10.0)


def test_a_control_bound_of_the_wrong_shape_says_which_shapes_fit():
    cost = ilqr.vertical_pose_cost()
    with pytest.raises(ValueError, match=r"u_max must be one number for every control, one bound per component, "
                                         r"shape \(2,\), or one per component and step, shape \(2, 1000\); "
                                         r"got shape \(3,\)"):
        ilqr.solve(np.zeros(6), cost=cost, u_min=0.0, u_max=[10.0, 10.0, 10.0])
