"""The default step computation: multiple-shooting SQP with one banded KKT solve per step."""
import numpy as np
import pytest

import ilqr
from planar_quadrotor import kkt
import lqr
import quadrotor
from planar_quadrotor import sqp

N_BENCH = 1000
Z0 = np.zeros(6)
BEST = {"vertical": 512.993116103, "flip": 3197.306570818}  # IPOPT and converged iLQR agree


def random_stage_problem(rng, N, n, m, definite=True):
    """Hessian blocks H (N+1, n+m, n+m) (terminal: the last block's dz part), dynamics
    [A, B] (N, n, n+m), a gradient G (N+1, n+m) in stage blocks (zero padding) and defects."""
    s = n + m
    H = np.zeros((N + 1, s, s))
    for i in range(N):
        X = rng.normal(size=(s, s))
        H[i] = X @ X.T + (0.1 if definite else -0.5) * np.eye(s)
    X = rng.normal(size=(n, n))
    H[N, :n, :n] = X @ X.T
    AB = rng.normal(size=(N, n, s))
    G = rng.normal(size=(N + 1, s))
    G[N, n:] = 0.0
    return H, AB, G, rng.normal(size=(N, n))


def flat(W, n, N):
    """A stage-block array (N+1, n+m) as the global vector [z_0, u_0, ..., u_{N-1}, z_N]."""
    return np.asarray(W).reshape(-1)[: n + N * (W.shape[1])]


def dense_matrices(N, n, m, H, AB):
    """The Hessian and the constraint Jacobian of the QP as dense matrices (no dz_0 elimination)."""
    s = n + m
    size = n + N * s
    Hd, Cd = np.zeros((size, size)), np.zeros((N * n, size))
    for i in range(N + 1):
        idx = np.arange(i * s, min(i * s + s, size))
        Hd[np.ix_(idx, idx)] = H[i][: idx.size, : idx.size]
    for i in range(N):
        Cd[i * n:(i + 1) * n, i * s:i * s + s] = AB[i]
        Cd[i * n:(i + 1) * n, (i + 1) * s:(i + 1) * s + n] = -np.eye(n)
    return Hd, Cd


def dense_kkt(N, n, m, H, AB, G, c, regularization=0.0, diagonal=None):
    """The same QP as one dense KKT system (dz_0 eliminated), solved by numpy: the global step and
    the multipliers (the gradient and the diagonal in stage blocks)."""
    g = flat(G, n, N)
    diagonal = None if diagonal is None else flat(diagonal, n, N)
    Hd, Cd = dense_matrices(N, n, m, H, AB)
    size = Hd.shape[0]
    if diagonal is not None:
        Hd = Hd + np.diag(diagonal)
    keep = np.arange(n, size)
    Hk = Hd[np.ix_(keep, keep)] + regularization * np.eye(keep.size)
    Ck = Cd[:, keep]
    K = np.block([[Hk, Ck.T], [Ck, np.zeros((N * n, N * n))]])
    sol = np.linalg.solve(K, np.concatenate([-g[keep], -c.ravel()]))
    w = np.zeros(size)
    w[keep] = sol[: keep.size]
    return w, sol[keep.size:].reshape(N, n)


@pytest.mark.parametrize("seed", range(8))
def test_kkt_matches_dense_kkt(seed):
    rng = np.random.default_rng(seed)
    N, n, m = int(rng.integers(1, 7)), int(rng.integers(1, 5)), int(rng.integers(1, 3))
    system = kkt.RiccatiKKT(N, n, m)
    H, AB, g, c = random_stage_problem(rng, N, n, m)
    mu = 0.0 if seed % 2 else 0.3
    D = rng.uniform(0.0, 2.0, system.shape) if seed % 3 == 0 else None
    W, lam = system.solve(H, AB, g, c, regularization=mu, D=D)
    if D is not None:
        D[0, :n] = D[N, n:] = 0.0  # the fixed dz_0 and the padding take no curvature
    w_ref, lam_ref = dense_kkt(N, n, m, H, AB, g, c, regularization=mu, diagonal=D)
    assert W.shape == (N + 1, n + m)
    np.testing.assert_allclose(flat(W, n, N), w_ref, atol=1e-9)
    np.testing.assert_allclose(lam, lam_ref, atol=1e-8)
    np.testing.assert_array_equal(W[0, :n], 0.0)
    np.testing.assert_array_equal(W[N, n:], 0.0)


def test_kkt_transposed_product_matches_the_dense_jacobian():
    rng = np.random.default_rng(7)
    N, n, m = 5, 3, 2
    H, AB, g, c = random_stage_problem(rng, N, n, m)
    lam = rng.normal(size=(N, n))
    _, Cd = dense_matrices(N, n, m, H, AB)
    product = kkt.RiccatiKKT(N, n, m).transposed_product(AB, lam)
    np.testing.assert_allclose(flat(product, n, N), Cd.T @ lam.ravel(), atol=1e-12)
    np.testing.assert_array_equal(product[N, n:], 0.0)


@pytest.mark.parametrize("seed", range(12))
def test_factorization_fails_exactly_when_the_reduced_hessian_is_not_positive_definite(seed):
    # Oracle: the eigenvalues of Z'HZ for a basis Z of the null space of C (dz_0 = 0), by scipy.
    from scipy.linalg import null_space

    rng = np.random.default_rng(200 + seed)
    N, n, m = int(rng.integers(1, 5)), int(rng.integers(1, 4)), int(rng.integers(1, 3))
    H, AB, g, c = random_stage_problem(rng, N, n, m)

    def reduced_smallest():
        Hd, Cd = dense_matrices(N, n, m, H, AB)
        keep = np.arange(n, Hd.shape[0])
        Z = null_space(Cd[:, keep])
        return np.linalg.eigvalsh(Z.T @ Hd[np.ix_(keep, keep)] @ Z).min()

    # shift every unknown's curvature so that half the problems are definite on the null space
    shift = -reduced_smallest() + (0.5 if seed % 2 else -0.5) * rng.uniform(0.1, 1.0)
    H[:N] += shift * np.eye(n + m)
    H[N, :n, :n] += shift * np.eye(n)
    smallest = reduced_smallest()
    assert abs(smallest) > 0.04
    system = kkt.RiccatiKKT(N, n, m)
    system.set_problem(H, AB)
    if smallest > 0:
        system.factorize(0.0)
    else:
        with pytest.raises(np.linalg.LinAlgError):
            system.factorize(0.0)


def test_kkt_accepts_curvature_that_is_negative_off_the_constraints():
    # H indefinite in the full space but positive on the null space of C: still a minimum.
    N, n, m = 1, 1, 1
    system = kkt.RiccatiKKT(N, n, m)
    H = np.zeros((2, 2, 2))
    H[0, 1, 1], H[1, 0, 0] = 1.0, 1.0      # du_0, dz_1
    H[0, 0, 0] = -5.0                      # dz_0 is fixed: its curvature is irrelevant
    AB = np.array([[[1.0, 1.0]]])          # dz_1 = dz_0 + du + c
    W, lam = system.solve(H, AB, np.zeros(system.shape), np.array([[1.0]]))
    # minimize 1/2 du^2 + 1/2 dz1^2 with dz1 = du + 1: du = -1/2
    np.testing.assert_allclose([W[0, 1], W[1, 0]], [-0.5, 0.5], atol=1e-12)


def test_kkt_rejects_negative_curvature_on_the_constraints():
    rng = np.random.default_rng(3)
    system = kkt.RiccatiKKT(4, 2, 1)
    H, AB, g, c = random_stage_problem(rng, 4, 2, 1, definite=False)
    H[:4, 2, 2] = -10.0  # the control direction is free of the constraints' null space restriction
    with pytest.raises(np.linalg.LinAlgError):
        system.solve(H, AB, g, c)


def test_kkt_rejects_blocks_of_the_wrong_shape_and_a_step_without_a_factorization():
    system = kkt.RiccatiKKT(3, 2, 1)
    H, AB, g, c = random_stage_problem(np.random.default_rng(0), 3, 2, 1)
    with pytest.raises(ValueError, match="H must be"):
        system.set_problem(H[:3], AB)
    with pytest.raises(ValueError, match="D must be"):
        system.set_problem(H, AB, np.ones(3))
    system.set_problem(H, AB)
    with pytest.raises(RuntimeError, match="factorize"):
        system.step(g, c)


def test_kkt_solve_is_exact_on_a_long_horizon():
    # The Riccati solve has no regularization error (and no refinement): on 30 stages it
    # matches the dense solve to rounding, steps and multipliers.
    rng = np.random.default_rng(5)
    N, n, m = 30, 6, 2
    H, AB, g, c = random_stage_problem(rng, N, n, m)
    system = kkt.RiccatiKKT(N, n, m)
    system.set_problem(H, AB)
    system.factorize(0.0)
    W, lam = system.step(g, c)
    w_ref, lam_ref = dense_kkt(N, n, m, H, AB, g, c)
    assert np.abs(flat(W, n, N) - w_ref).max() < 1e-8 * np.abs(w_ref).max()
    np.testing.assert_allclose(lam, lam_ref, atol=1e-8 * np.abs(lam_ref).max())


@pytest.fixture(scope="module", params=["vertical", "flip"])
def task(request):
    cost = ilqr.cost_from_spec(request.param)
    return request.param, cost, ilqr.solve(Z0, ilqr.hover_guess(N_BENCH), cost)


def test_default_method_is_sqp_and_reaches_the_best_known_optimum(task):
    name, cost, res = task
    assert res.method == "sqp"
    assert res.converged, res.reason
    assert res.cost == pytest.approx(BEST[name], rel=1e-9)
    assert res.iterations < 40  # measured: 8 (vertical), 17 (flip)


def test_sqp_solution_is_a_rollout_with_gains_from_one_riccati_pass(task):
    name, cost, res = task
    np.testing.assert_array_equal(res.z, quadrotor.rollout(Z0, res.u))
    assert res.cost == cost.total(res.z, res.u)
    A, B = quadrotor.get_linearization(res.z[:, :-1], res.u)
    approx = cost.quadratic_approximation(res.z, res.u)
    ref = lqr.finite_horizon_lqr(A, B, approx.Q, approx.R, q=approx.q, r=approx.r)
    np.testing.assert_allclose(res.K, ref.K, rtol=1e-12, atol=1e-12)
    assert np.abs(res.k).max() < 1e-5  # stationary: no feedforward left
    _, z, _ = quadrotor.simulate(Z0, res.policy, N_BENCH)
    np.testing.assert_allclose(z, res.z, atol=1e-9)


def test_sqp_meets_the_waypoints(task):
    name, cost, res = task
    for n in (500, N_BENCH):
        target = cost.z_ref[:, n]
        assert np.hypot(res.z[0, n] - target[0], res.z[2, n] - target[2]) < 0.05
        assert abs(res.z[4, n] - target[4]) < 0.05


def test_sqp_and_ilqr_agree():
    cost = ilqr.vertical_pose_cost()
    a = ilqr.solve(Z0, ilqr.hover_guess(N_BENCH), cost, method="sqp")
    b = ilqr.solve(Z0, ilqr.hover_guess(N_BENCH), cost, method="ilqr")
    assert b.method == "ilqr"
    assert a.cost <= b.cost + 1e-9 and a.cost == pytest.approx(b.cost, rel=1e-9)
    np.testing.assert_allclose(a.u, b.u, atol=1e-3)


def test_sqp_on_a_linear_system_is_exact_in_one_step():
    rng = np.random.default_rng(0)
    n, m, N = 4, 2, 30
    A = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    B = rng.normal(size=(n, m))
    cost = ilqr.QuadraticCost(rng.normal(size=n), np.eye(n), rng.normal(size=m), 0.5 * np.eye(m))
    z0 = rng.normal(size=n)
    # dense oracle: z = Phi z0 + Gamma u, minimize over u
    Phi = np.zeros(((N + 1) * n, n))
    Gam = np.zeros(((N + 1) * n, N * m))
    Phi[:n] = np.eye(n)
    for k in range(N):
        Phi[(k + 1) * n:(k + 2) * n] = A @ Phi[k * n:(k + 1) * n]
        Gam[(k + 1) * n:(k + 2) * n] = A @ Gam[k * n:(k + 1) * n]
        Gam[(k + 1) * n:(k + 2) * n, k * m:(k + 1) * m] = B
    zr, ur = np.tile(cost.z_ref, N + 1), np.tile(cost.u_ref, N)
    lhs = Gam.T @ Gam + 0.5 * np.eye(N * m)
    u_opt = np.linalg.solve(lhs, Gam.T @ (zr - Phi @ z0) + 0.5 * ur)
    res = ilqr.solve(z0, np.zeros((m, N)), cost, model=ilqr.linear_model(A, B), method="sqp")
    assert res.converged and res.iterations <= 2
    np.testing.assert_allclose(res.u.T.ravel(), u_opt, rtol=1e-8, atol=1e-9)
    z_opt = (Phi @ z0 + Gam @ u_opt).reshape(N + 1, n).T
    assert res.costs[1] == pytest.approx(cost.total(z_opt, u_opt.reshape(N, m).T), rel=1e-10)


def test_warm_start_from_the_solution_stops_at_once(task):
    name, cost, res = task
    again = ilqr.solve(Z0, res.u, cost, z_init=res.z)
    assert again.converged and again.iterations <= 2
    assert again.cost == pytest.approx(res.cost, rel=1e-12)


def test_state_guess_passes_through_the_waypoints():
    cost = ilqr.flip_cost()
    Z = ilqr.state_guess(cost, Z0, N_BENCH)
    assert Z.shape == (6, N_BENCH + 1)
    np.testing.assert_array_equal(Z[:, 0], Z0)
    np.testing.assert_allclose(Z[[0, 2, 4], 500], [1.5, 3.0, np.pi])
    np.testing.assert_allclose(Z[[0, 2, 4], N_BENCH], [3.0, 0.0, 2 * np.pi])
    np.testing.assert_allclose(np.diff(Z[0, 1:]) / quadrotor.DELTA_T, Z[1, 1:-1])
    np.testing.assert_allclose(Z[4, 250], np.pi / 2)  # linear in time between the knots


def test_method_selection_and_errors(capsys):
    cost = ilqr.QuadraticCost(np.array([1.0, 0, 0.5, 0, 0, 0]), np.eye(6), quadrotor.U_HOVER, np.eye(2))
    bounded = ilqr.solve(Z0, ilqr.hover_guess(50), cost, u_min=0.0, u_max=10.0)
    assert bounded.method == "sqp"
    plain_model = ilqr.Model(quadrotor.step, quadrotor.get_linearization)
    assert ilqr.solve(Z0, ilqr.hover_guess(50), cost, model=plain_model).method == "ilqr"
    assert ilqr.solve(Z0, ilqr.hover_guess(50), cost, model=plain_model, u_min=0.0).method == "ilqr"
    with pytest.raises(ValueError, match="method 'sqp' needs"):
        ilqr.solve(Z0, ilqr.hover_guess(50), cost, method="sqp", model=plain_model)
    with pytest.raises(ValueError, match="state bounds"):
        ilqr.solve(Z0, ilqr.hover_guess(50), cost, method="ilqr", z_min=np.full(6, -1.0))
    with pytest.raises(ValueError, match="method must be"):
        ilqr.solve(Z0, ilqr.hover_guess(50), cost, method="newton")
    with pytest.raises(ValueError, match="z_init"):
        ilqr.solve(Z0, ilqr.hover_guess(50), cost, z_init=np.zeros((6, 50)))
    res = ilqr.solve(Z0, ilqr.hover_guess(50), cost, verbose=True)
    out = capsys.readouterr().out
    header = out.splitlines()[0].split()
    assert {"sum|c|", "max|c|", "kkt", "lg(mu)", "alpha"} <= set(header) and res.reason in out


def test_a_restoration_whose_factorization_fails_reports_failure(monkeypatch):
    # the restoration's Hessian is 1 + the bounds' curvature (up to 1e20): a recursion that loses
    # positive definiteness to rounding ends the restoration (None: "infeasible"), never raises
    cost = ilqr.vertical_pose_cost()
    problem = ilqr.Problem(ilqr.QUADROTOR, cost, np.zeros(6),
                           ilqr.Bounds.of(cost.horizon_length, 6, 2, 0.0, 10.0, None, None))
    solver = sqp.InteriorPoint(problem)
    point = solver.start(ilqr.state_guess(cost, np.zeros(6), cost.horizon_length), ilqr.hover_guess(cost.horizon_length))

    def singular(regularization):
        raise np.linalg.LinAlgError("the reduced Hessian is not positive definite (stage 23)")

    monkeypatch.setattr(solver.system, "factorize", singular)
    assert solver.restore(point) is None


def unstacked(x, n, m, N):
    """The trajectory ``(z (n, N+1), u (m, N))`` of the global vector [z_0, u_0, ..., u_{N-1}, z_N]."""
    W = np.concatenate([x, np.zeros(m)]).reshape(N + 1, n + m)
    return W[:, :n].T, W[:-1, n:].T


def test_each_phase_of_the_interior_point_runs_on_a_started_point():
    # the iteration's state is built by __init__ and start(): no phase depends on run() having begun.
    # Called by hand on a started point, the phases do what run() does in its first iteration, and
    # each one's answer is checked against the cost and the dynamics evaluated here
    model, N, n, m = quadrotor.model(dt=0.04), 250, 6, 2
    cost = ilqr.flip_cost(model)
    problem = ilqr.Problem(cost.model, cost, Z0, ilqr.Bounds.of(N, n, m, 0.0, 10.0, None, None))
    z_guess, u_guess = ilqr.state_guess(cost, Z0, N), ilqr.hover_guess(N, cost.model)

    def values(x):  # J, the defects F(z_n, u_n) - z_{n+1} and their 1-norm, from the trajectory of x
        z, u = unstacked(x, n, m, N)
        c = np.array([model.step(z[:, i], u[:, i]) - z[:, i + 1] for i in range(N)])
        return cost.total(z, u), c, np.abs(c).sum()

    ip = sqp.InteriorPoint(problem)
    assert (ip.mu, ip.filter, ip.reg.value) == (sqp.MU_INIT, [], 0.0) and ip.tau == max(0.99, 1 - sqp.MU_INIT)
    point = ip.start(z_guess, u_guess)
    J0, c0, theta0 = values(point.x)
    assert point.J == pytest.approx(J0, rel=1e-12) and point.theta == pytest.approx(theta0, rel=1e-12)
    assert 0.0 < ip.theta_min < ip.theta_max < np.inf and theta0 > 1.0  # the waypoint guess is infeasible
    ip.linearize(point)
    d = ip.direction(point, True)
    assert d is not None and np.isfinite(d.dx).all() and 0.0 < d.alpha_max <= 1.0
    # the line search: the first iteration of run() from the same guess takes the same step
    first = sqp.InteriorPoint(problem).run(z_guess, u_guess, 1).history[0]
    found = ip.line_search(point, d)
    assert found is not None
    direction, alpha, trial, _ = found
    assert alpha == first.alpha and trial.J == first.cost
    np.testing.assert_array_equal(trial.x, point.x + alpha * direction.dx)
    J, c, theta = values(trial.x)
    assert trial.J == pytest.approx(J, rel=1e-12) and trial.theta == pytest.approx(theta, rel=1e-12)
    assert trial.J < point.J and trial.theta < point.theta  # this step lowers both the cost and the violation
    # the restoration: at most 0.9 of the violation, inside the control bounds, its values those of x
    restored = ip.restore(point)
    assert restored is not None
    x, J_r, c_r, theta_r = restored
    J, c, theta = values(x)
    assert J_r == pytest.approx(J, rel=1e-12) and theta_r == pytest.approx(theta, rel=1e-12)
    np.testing.assert_allclose(c_r, c, rtol=0, atol=1e-12 * max(1.0, np.abs(c).max()))
    assert theta <= 0.9 * theta0
    u = unstacked(x, n, m, N)[1]
    assert u.min() > 0.0 and u.max() < 10.0
    np.testing.assert_array_equal(x[:n], Z0)  # z_0 is given
