"""Thrust limits and state bounds in ``ilqr.solve`` (the interior point of ``sqp.py``).

Oracles, all outside the solver: bounded least squares (``scipy.optimize.lsq_linear``)
and SLSQP on the condensed LQ problem; the KKT conditions of a constrained
optimum rebuilt from forward sensitivities of the rollout (multipliers by
non-negative least squares, their signs, complementarity); the returned
controls and their rollout checked against the bounds; the spec problems'
optima against the values CasADi + IPOPT reach (benchmarks/benchmark.py).
"""
from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import lsq_linear, minimize, nnls

import ilqr
import quadrotor

Z0 = np.zeros(6)
INF = np.inf
GROUND = np.array([-INF, -INF, 0.0, -INF, -INF, -INF])
# CasADi 3.8 + IPOPT (exact Hessian, multiple shooting, from the best state guess), same constraints
IPOPT = {("flip", "limits"): 3310.924705, ("flip", "ground"): 3333.815654,
         ("vertical", "limits"): 564.765711, ("vertical", "ground"): 572.265393}


def condensed(A, B, z0, N):
    """z = Phi z0 + Gamma u for the stacked states z_1..z_N and controls u_0..u_{N-1}."""
    n, m = B.shape
    Phi = np.zeros((N * n, n))
    Gamma = np.zeros((N * n, N * m))
    P = np.eye(n)
    for i in range(N):
        P = A @ P
        Phi[i * n:(i + 1) * n] = P
        for j in range(i + 1):
            Gamma[i * n:(i + 1) * n, j * m:(j + 1) * m] = np.linalg.matrix_power(A, i - j) @ B
    return Phi @ z0, Gamma


def lq_problem(seed, N=8):
    rng = np.random.default_rng(seed)
    n, m = 3, 2
    A = np.eye(n) + 0.2 * rng.normal(size=(n, n))
    B = rng.normal(size=(n, m))
    z_ref = rng.normal(size=n) * 2
    cost = ilqr.QuadraticCost(z_ref, np.diag(rng.uniform(0.5, 2, n)), np.zeros(m), np.diag(rng.uniform(0.1, 1, m)))
    return A, B, cost, rng.normal(size=n) * 0.1, N


def dense_objective(cost, z0, offset, Gamma, N):
    zr, Q, ur, R = cost.expanded(N)
    Wz = np.kron(np.eye(N), np.linalg.cholesky(Q[1]).T)
    Wu = np.kron(np.eye(N), np.linalg.cholesky(R[0]).T)
    # J = |Wz (offset + Gamma u - zr)|^2 + |Wu (u - ur)|^2 + const(z0)
    M = np.vstack([Wz @ Gamma, Wu])
    b = np.concatenate([Wz @ (zr[1:].ravel() - offset), Wu @ ur.ravel()])
    return M, b


@pytest.mark.parametrize("seed", range(4))
def test_bounded_lq_matches_bounded_least_squares(seed):
    A, B, cost, z0, N = lq_problem(seed)
    offset, Gamma = condensed(A, B, z0, N)
    M, b = dense_objective(cost, z0, offset, Gamma, N)
    free = np.linalg.lstsq(M, b, rcond=None)[0]
    lo, hi = np.quantile(free, 0.2), np.quantile(free, 0.8)  # both bounds cut the unconstrained optimum
    ref = lsq_linear(M, b, bounds=(lo, hi), tol=1e-14, lsmr_tol="auto", max_iter=5000).x.reshape(N, 2).T
    res = ilqr.solve(z0, np.zeros((2, N)), cost, model=ilqr.linear_model(A, B), u_min=lo, u_max=hi)
    assert res.converged, res.reason
    assert np.any(np.isclose(ref, lo, atol=1e-9)) or np.any(np.isclose(ref, hi, atol=1e-9))  # bounds active
    # an interior point stops ~mu / multiplier inside a nearly active bound: u agrees to 1e-5, J to 1e-8
    np.testing.assert_allclose(res.u, ref, atol=1e-5)
    f = lambda v: np.sum((M @ v.T.ravel() - b) ** 2)  # noqa: E731
    assert f(ref) <= f(res.u) <= f(ref) * (1 + 1e-8)
    assert res.u.min() >= lo and res.u.max() <= hi


@pytest.mark.parametrize("seed", range(3))
def test_state_bounded_lq_matches_a_dense_qp(seed):
    A, B, cost, z0, N = lq_problem(seed)
    offset, Gamma = condensed(A, B, z0, N)
    M, b = dense_objective(cost, z0, offset, Gamma, N)
    zr = cost.expanded(N)[0]
    z_max = np.full(3, INF)
    z_max[0] = 0.5 * abs(zr[1, 0]) if zr[1, 0] > 0 else INF
    z_min = np.full(3, -INF)
    z_min[0] = -0.5 * abs(zr[1, 0]) if zr[1, 0] < 0 else -INF
    rows = np.arange(N) * 3  # component 0 of z_1..z_N
    cons = [{"type": "ineq", "fun": lambda u: z_max[0] - (offset + Gamma @ u)[rows], "jac": lambda u: -Gamma[rows]}
            if np.isfinite(z_max[0]) else
            {"type": "ineq", "fun": lambda u: (offset + Gamma @ u)[rows] - z_min[0], "jac": lambda u: Gamma[rows]}]
    qp = minimize(lambda u: np.sum((M @ u - b) ** 2), np.zeros(2 * N), jac=lambda u: 2 * M.T @ (M @ u - b),
                  constraints=cons, method="SLSQP", options={"ftol": 1e-14, "maxiter": 1000})
    assert qp.status in (0, 8), qp.message  # 8: no descent left in its line search, at the optimum
    assert cons[0]["fun"](qp.x).min() > -1e-9 and np.abs(cons[0]["fun"](qp.x)).min() < 1e-7  # active
    res = ilqr.solve(z0, np.zeros((2, N)), cost, model=ilqr.linear_model(A, B), z_min=z_min, z_max=z_max)
    assert res.converged, res.reason
    np.testing.assert_allclose(res.u.T.ravel(), qp.x, atol=1e-4)
    f = lambda v: np.sum((M @ v - b) ** 2)  # noqa: E731
    # the interior point holds the bound BOUND_RELAX (1e-8, relative) inside: the cost is at most the
    # multipliers' price of that margin above the QP's (SLSQP's multipliers), never below
    gap = 1e-8 * max(1.0, abs(zr[1, 0]))
    assert f(qp.x) * (1 - 1e-10) <= f(res.u.T.ravel()) <= f(qp.x) + 2 * gap * np.abs(qp.multipliers).sum() + 1e-12
    # inside the bounds exactly, as given
    assert np.all(res.z[0, 1:] <= z_max[0]) and np.all(res.z[0, 1:] >= z_min[0])


def sensitivities(model, z, u):
    """dz_n/du_j of the rollout, ``S (N+1, 6, 2 N)``, from the model's exact Jacobians."""
    N = u.shape[1]
    A, B = model.linearize(z[:, :-1], u)
    S = np.zeros((N + 1, 6, 2 * N))
    for i in range(N):
        S[i + 1] = A[i] @ S[i]
        S[i + 1][:, 2 * i:2 * i + 2] += B[i]
    return S


@pytest.fixture(scope="module")
def course_2025_flip():
    """The 2025 course's robot (N = 250 at dt = 0.04 s): small enough for dense KKT checks."""
    model = quadrotor.model(mass=0.45, inertia=0.09, length=0.14, dt=0.04)
    cost = ilqr.flip_cost(model)
    N = cost.horizon_length
    res = ilqr.solve(Z0, ilqr.hover_guess(N, model), cost, model=model, u_min=0.0, u_max=6.0, z_min=GROUND)
    return model, cost, res


def test_kkt_conditions_of_a_constrained_optimum_from_outside(course_2025_flip):
    model, cost, res = course_2025_flip
    assert res.converged, res.reason
    z, u = res.z, res.u
    N = u.shape[1]
    # bounds hold exactly, as a student checks them (sqp.inside_state_bounds)
    assert u.min() >= 0.0 and u.max() <= 6.0
    assert (z[2] >= 0).all()
    # gradient of the rollout cost by forward sensitivities (independent of the solver's adjoint)
    S = sensitivities(model, z, u)
    approx = cost.quadratic_approximation(z, u)
    grad = 2 * (np.einsum("ni,nij->j", approx.q, S) + approx.r.ravel())  # q, r: half the gradients
    # active sets (an interior point stops about mu / multiplier inside the bound)
    tol = 1e-5
    u_flat = u.T.ravel()
    at_lo, at_hi = u_flat <= tol, u_flat >= 6.0 - tol
    ground = np.nonzero(z[2, 1:] <= tol)[0] + 1
    assert at_lo.any() and at_hi.any() and ground.size > 0  # all three kinds of bound are active
    # stationarity: grad = sum nu_n dy_n/du + zl e_lo - zu e_hi with nu, zl, zu >= 0 (NNLS finds the signs)
    columns = [S[ground, 2].T, np.eye(2 * N)[:, at_lo], -np.eye(2 * N)[:, at_hi]]
    G = np.hstack(columns)
    multipliers, residual = nnls(G, grad, maxiter=20 * G.shape[1])
    assert residual <= 1e-6 * np.abs(grad).max(), residual
    # the multipliers of the active ground contacts push up: the plan leans on the ground
    assert multipliers[:ground.size].max() > 1e-3
    # complementarity: no inactive control carries gradient
    free = ~(at_lo | at_hi)
    reduced = grad - G @ multipliers
    assert np.abs(reduced[free]).max() <= 1e-6 * np.abs(grad).max()


@pytest.mark.parametrize("task", ["flip", "vertical"])
@pytest.mark.parametrize("kind", ["limits", "ground"])
@pytest.mark.slow
def test_spec_problems_reach_ipopts_optimum(task, kind):
    cost = ilqr.cost_from_spec(task)
    options = {"u_min": 0.0, "u_max": 10.0} | ({"z_min": GROUND} if kind == "ground" else {})
    res = ilqr.solve(Z0, ilqr.hover_guess(1000), cost, **options)
    assert res.converged, res.reason
    assert res.u.min() >= 0.0 and res.u.max() <= 10.0
    np.testing.assert_array_equal(res.z, quadrotor.rollout(Z0, res.u))
    if kind == "ground":
        assert res.z[2, 1:].min() >= -1e-6
    # J within 1e-6 of IPOPT's (IPOPT relaxes bounds by 1e-8, so it may sit a hair lower)
    assert res.cost <= IPOPT[task, kind] * (1 + 1e-6)
    assert res.cost >= IPOPT[task, kind] * (1 - 1e-8)


def test_history_records_every_diagnostic(course_2025_flip):
    _, _, res = course_2025_flip
    accepted = [rec for rec in res.history if rec.alpha > 0]
    assert len(accepted) >= 5
    barrier = [rec.barrier for rec in res.history]
    assert barrier[0] > barrier[-1] > 0  # the barrier parameter decreases
    assert res.history[0].violation > 1e-3 > res.history[-1].violation  # defects close
    assert np.isfinite([rec.stationarity for rec in res.history]).all()
    assert all(0 < rec.alpha <= 1 for rec in accepted)


def test_verbose_table_and_plot(capsys):
    model = quadrotor.model(dt=0.04)
    cost = ilqr.flip_cost(model)
    res = ilqr.solve(Z0, ilqr.hover_guess(250, model), cost, model=model, u_min=0.0, u_max=10.0, verbose=True)
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["iter", "cost", "actual", "expected", "alpha", "reg", "sum|c|", "max|c|", "kkt",
                                "lg(mu)"]
    assert len(lines) == len(res.history) + 2 and res.reason in lines[-1]
    # the handout's quantities, each in its column: alpha, the sum and the largest |c|, the cost
    for line, rec in zip(lines[1:], res.history):
        cells = line.split()
        assert float(cells[1]) == pytest.approx(rec.cost, rel=1e-6, abs=1e-6)
        assert cells[4] == ("rejected" if rec.alpha == 0 else f"{rec.alpha:.4f}")
        assert float(cells[6]) == pytest.approx(rec.violation_sum, rel=1e-2, abs=1e-300)
        assert float(cells[7]) == pytest.approx(rec.violation, rel=1e-2, abs=1e-300)
    # the sum over every step and state is at least the largest, and at most that many times it
    size = 6 * res.u.shape[1]
    assert all(r.violation <= r.violation_sum * (1 + 1e-12) <= size * r.violation * (1 + 1e-12) + 1e-300
               for r in res.history if r.alpha > 0)
    assert res.history[0].violation_sum > res.history[-1].violation_sum
    fig = ilqr.plot_history(res)
    axes = fig.get_axes()
    assert len(axes) == 3
    assert all(ax.get_xlabel() == "iteration" and ax.get_ylabel() for ax in axes)
    with pytest.raises(ValueError, match="history"):
        ilqr.plot_history([])


def test_infeasible_bounds_are_reported_not_nan():
    N = 30
    cost = ilqr.QuadraticCost(np.zeros(6), np.eye(6), quadrotor.U_HOVER, np.eye(2))
    z_min = np.full((6, N + 1), -INF)
    z_min[2, 1:] = 5.0  # 5 m up in one step of 10 ms: no thrust can do it
    res = ilqr.solve(Z0, ilqr.hover_guess(N), cost, z_min=z_min, u_min=0.0, u_max=10.0, max_iterations=200)
    assert not res.converged
    assert "infeasible" in res.reason or "maximum iterations" in res.reason
    assert "restart" in res.reason and res.iterations == len(res.history) <= 200  # one budget for both
    assert np.isfinite(res.u).all() and np.isfinite(res.z).all() and np.isfinite(res.cost)
    assert res.u.min() >= 0.0 and res.u.max() <= 10.0


@pytest.mark.parametrize("kwargs, name", [
    ({"u_min": 5.0, "u_max": 1.0}, "u_min"),
    ({"u_min": np.nan}, "u_min"),
    ({"u_max": np.zeros(3)}, "u_max"),
    ({"u_min": np.zeros((2, 7))}, "u_min"),
    ({"z_min": np.zeros(5)}, "z_min"),
    ({"z_max": [np.nan] * 6}, "z_max"),
    ({"z_min": np.full(6, 1.0)}, "z0"), ({"z_min": 1.0}, "would bound every state"),
    ({"z_min": GROUND, "z_max": GROUND}, "z_min"),
])
def test_bad_bounds_name_the_argument(kwargs, name):
    cost = ilqr.QuadraticCost(np.zeros(6), np.eye(6), quadrotor.U_HOVER, np.eye(2))
    with pytest.raises(ValueError, match=name):
        ilqr.solve(Z0, ilqr.hover_guess(20), cost, **kwargs)


@pytest.mark.parametrize("relax", [True, False])
def test_a_state_the_dynamics_pin_to_its_bound_keeps_an_interior(relax, monkeypatch):
    # z0 on the ground: y_1 = y_0 + dt vy_0 = 0 whatever u_0 does, so y_1 >= 0 has no interior.
    # The cost pulls the robot down, the optimum rests on the ground.  With the bounds relaxed by
    # 1e-8 (IPOPT's bound_relax_factor) the interior point converges; without, the slack of y_1
    # shrinks 100-fold an iteration (its curvature reaches 1e20) and the solve fails.
    from planar_quadrotor import sqp

    if not relax:
        monkeypatch.setattr(sqp, "BOUND_RELAX", 0.0)
    N = 100
    cost = ilqr.QuadraticCost(np.array([0, 0, -1.0, 0, 0, 0]), np.diag([1.0, 1, 10, 1, 1, 1]),
                              quadrotor.U_HOVER, 0.1 * np.eye(2))
    res = ilqr.solve(Z0, ilqr.hover_guess(N), cost, u_min=0.0, u_max=10.0, z_min=GROUND, max_iterations=100)
    assert res.converged == relax, res.reason
    if relax:
        assert (res.z[2] >= 0).all() and np.abs(res.z[2]).max() < 1e-6


@pytest.mark.parametrize("task", ["flip", "looping 2025"])
def test_the_plan_honours_its_state_bounds_exactly(task):
    # with the state bounds relaxed by sqp.BOUND_RELAX (1e-8) the plan touched the ground at -9.6e-9 m (the
    # 2025 looping, 3 steps) and -1e-8 m (the flip, 12 steps); kept that far inside where the controls move
    # the state, what is returned is inside, as a student checks it, and J is the cost of what is returned
    import quadrotor_2025
    from planar_quadrotor import ocp

    cost = ilqr.flip_cost() if task == "flip" else quadrotor_2025.looping_cost()
    res = ilqr.solve(Z0, cost=cost, u_min=0.0, u_max=10.0, z_min=GROUND)
    assert res.converged, res.reason
    assert (res.z[2] >= 0).all() and 0.0 <= res.u.min() and res.u.max() <= 10.0
    problem = ocp.Problem(res.model, cost, Z0)
    np.testing.assert_array_equal(res.z, problem.rollout(res.u)[0])
    assert res.cost == problem.total(res.z, res.u)
    assert (res.z[2] < 1e-6).sum() > 20  # the bound is active: the plan rests on the ground


def test_per_step_bounds_are_honoured_step_by_step():
    N = 60
    cost = ilqr.QuadraticCost(np.array([1.0, 0, 1.0, 0, 0, 0]), np.diag([10.0, 1, 10, 1, 1, 1]),
                              quadrotor.U_HOVER, 0.1 * np.eye(2))
    u_max = np.full((2, N), 10.0)
    u_max[:, :20] = 3.5  # weak rotors for the first 0.2 s
    z_max = np.full((6, N + 1), INF)
    z_max[2, :] = np.linspace(0.0, 2.0, N + 1)  # a ceiling that rises with time
    res = ilqr.solve(Z0, ilqr.hover_guess(N), cost, u_min=0.0, u_max=u_max, z_max=z_max)
    assert res.converged, res.reason
    assert np.all(res.u <= u_max) and res.u.min() >= 0.0
    assert np.all(res.z[2] <= z_max[2] + 1e-6)
    assert np.isclose(res.u[:, :20].max(), 3.5, atol=1e-4)  # the weak-rotor limit binds


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(x=st.floats(-2, 2), y=st.floats(0.2, 2), theta=st.floats(-1, 1), top=st.floats(4.0, 12.0),
       floor=st.floats(0.0, 2.5))
def test_bounds_hold_on_random_point_to_point_tasks(x, y, theta, top, floor):
    N = 80
    target = np.array([x, 0, y, 0, theta, 0])
    Q = np.tile(np.diag([1.0, 0.1, 1.0, 0.1, 1.0, 0.1]), (N + 1, 1, 1))
    Q[N] = 100 * np.eye(6)
    cost = ilqr.QuadraticCost(np.tile(target[:, None], (1, N + 1)), Q, quadrotor.U_HOVER, 0.1 * np.eye(2))
    res = ilqr.solve(Z0, ilqr.hover_guess(N), cost, u_min=floor, u_max=top, z_min=GROUND)
    assert np.isfinite(res.u).all() and np.isfinite(res.cost)
    assert res.u.min() >= floor and res.u.max() <= top  # exactly, converged or not
    if res.converged:
        assert (res.z[2] >= 0).all()
    else:
        assert res.reason


def stretched_flip(N):
    """The flip stretched to N steps (waypoint weight at N/2, final at N, theta ramped 0..2 pi)."""
    base = ilqr.flip_cost()
    z_ref = np.zeros((6, N + 1))
    z_ref[4] = np.linspace(0, 2 * np.pi, N + 1)
    z_ref[:, N // 2], z_ref[:, N] = base.z_ref[:, 500], base.z_ref[:, 1000]
    Q = np.tile(base.Q[0], (N + 1, 1, 1))
    Q[N // 2], Q[N] = base.Q[500], base.Q[1000]
    return ilqr.QuadraticCost(z_ref, Q, base.u_ref, base.R)


@pytest.mark.slow
@pytest.mark.parametrize("N", [4000, 8000])
def test_stretched_flip_converges(N):
    cost = stretched_flip(N)
    res = ilqr.solve(Z0, ilqr.hover_guess(N), cost)
    assert res.converged, res.reason
    assert res.iterations < 200  # measured 75 (N = 4000) and 143 (N = 8000); IPOPT needs 297 and 443
    target = cost.z_ref[:, N]
    assert np.hypot(res.z[0, N] - target[0], res.z[2, N] - target[2]) < 0.05


@pytest.mark.slow
def test_constrained_stretched_flip_8000_converges_after_a_restart():
    # From the state guess the iterates jam at the ground (steps of 1e-4); the restart from the
    # solution with the control bounds alone converges, within the one iteration budget.
    N = 8000
    cost = stretched_flip(N)
    res = ilqr.solve(Z0, ilqr.hover_guess(N), cost, u_min=0.0, u_max=10.0, z_min=GROUND)
    assert res.converged, res.reason
    assert "restarted" in res.reason and res.iterations == len(res.history) <= 500
    assert [h.iteration for h in res.history] == list(range(1, res.iterations + 1))
    assert res.cost <= 26277.793284 * (1 + 1e-6)  # IPOPT from the state guess (273-812 iterations)
    assert (res.z[2] >= 0).all() and 0.0 <= res.u.min() and res.u.max() <= 10.0


def test_benchmark_peer_is_the_fastest_variant_at_the_best_optimum(benchmark_script):
    verdict = benchmark_script("benchmark").verdict
    # (J, iterations, converged, violation, median seconds)
    rows = {"ours": (100.0, 10, True, 0.0, 0.5),
            "ipopt hover, monotone": (150.0, 20, True, 0.0, 0.2),        # fastest, worse local optimum
            "ipopt state, monotone": (100.0 - 1e-5, 30, True, 0.0, 1.0),  # the best J
            "ipopt state, adaptive": (100.0 + 1e-5, 25, True, 0.0, 0.8),  # same optimum within 1e-6
            "ipopt hover, adaptive": (50.0, 5, False, 0.0, 0.1)}          # not converged: no peer
    fair, ratio, fastest, ratio_fastest, gap = verdict(rows)
    assert fair == "ipopt state, adaptive" and ratio == pytest.approx(0.5 / 0.8)
    assert fastest == "ipopt hover, monotone" and ratio_fastest == pytest.approx(0.5 / 0.2)
    assert gap == pytest.approx(1e-5 / (100.0 - 1e-5))
    assert verdict({"ours": (1.0, 1, True, 0.0, 1.0)})[0] is None


def _late_push_problem(y0, floor, push, tol):
    """From the flip's target at height ``y0`` with ``push`` on (vx, vy, omega), 0.99 s to end
    within ``tol (6,)`` of the target, above ``floor``, with 0 <= u <= 10 N."""
    window = ilqr.flip_cost().window(901, 1000)
    L = window.horizon_length
    z_min, z_max = np.full((6, L + 1), -INF), np.full((6, L + 1), INF)
    z_min[2] = floor
    target = np.array([3.0, 0.0, 0.0, 0.0, 2 * np.pi, 0.0])
    z_min[:, -1], z_max[:, -1] = target - tol, target + tol
    z_min[2, -1] = max(floor, -tol[2])
    z0 = target.copy()
    z0[2] = y0
    z0[1::2] += push
    return z0, window, {"u_min": 0.0, "u_max": 10.0, "z_min": z_min, "z_max": z_max}


@pytest.mark.parametrize("y0, floor, push, tol, plant", [
    # its slacks once reached 0 in rounding (log(0) warnings), and it stopped at the regularization ceiling
    (0.02, 0.0, [0.55, -0.94, 0.41], [0.07, 0.1, 0.07, 0.1, 0.1, 0.1], None),
    # its filter's switching condition once overflowed
    (0.1, -0.05, [-0.91, 0.94, 0.22], [0.0995, 0.0995, 0.01, 0.0995, 0.0995, 0.0995], {"mass": 0.66, "inertia": 0.18}),
    # a slack of ~1e-300 once overflowed the bounds' curvature in the restoration
    (0.0, -0.05, [1.1261836922539217, -0.21414583072447613, -0.626605401859677], [0.1] * 6, None),
])
def test_an_uncorrectable_late_push_is_reported_infeasible_without_warnings(y0, floor, push, tol, plant):
    z0, window, bounds = _late_push_problem(y0, floor, np.array(push), np.array(tol))
    model = ilqr.QUADROTOR if plant is None else quadrotor.model(**plant)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = ilqr.solve(z0, ilqr.hover_guess(window.horizon_length), window, model=model, **bounds)
    assert not res.converged and res.reason.startswith("infeasible"), res.reason
    assert np.isfinite(res.u).all() and np.isfinite(res.z).all()
    assert res.u.min() >= 0.0 and res.u.max() <= 10.0
