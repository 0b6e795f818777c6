"""Tests of lqr.py: DARE solver, finite-horizon affine LQR, hover and circle-tracking controllers.

Oracles: scipy.linalg.solve_discrete_are, closed-form scalar Riccati solutions,
and a direct (KKT) solve of the whole finite-horizon LQ problem as one linear
system.
"""
import re

import numpy as np
import pytest
import scipy.linalg as sl

import lqr
import quadrotor as qr

DT = 0.01  # s, from the specification


# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------
def names(name):
    """Regex matching ``name`` as a whole word in an error message."""
    return rf"(?<![\w]){re.escape(name)}(?![\w])"


def spd(rng, n, floor=0.1):
    G = rng.normal(size=(n, n))
    return G @ G.T + floor * np.eye(n)


def hover_model():
    return qr.get_linearization(np.zeros(6), qr.U_HOVER)


def gain_from(P, A, B, R):
    """K = -(R + B'PB)^{-1} B'PA for the law u = K z."""
    return -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def riccati_residual(P, A, B, Q, R):
    """Relative residual of P = Q + A'PA - A'PB (R + B'PB)^{-1} B'PA."""
    rhs = Q + A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return np.abs(rhs - P).max() / np.abs(P).max()


def spectral_radius(M):
    return np.abs(np.linalg.eigvals(M)).max()


def random_unstable_system(seed):
    """Random (A, B, Q, R) with n in 2..6, m in 1..3 and spectral radius of A equal to 1.3."""
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(2, 7)), int(rng.integers(1, 4))
    A = rng.normal(size=(n, n))
    A *= 1.3 / spectral_radius(A)
    return A, rng.normal(size=(n, m)), spd(rng, n), spd(rng, m)


def check_against_scipy(A, B, Q, R):
    K, P = lqr.infinite_horizon_lqr(A, B, Q, R)
    P_ref = sl.solve_discrete_are(A, B, Q, R)
    assert P.shape == A.shape and K.shape == (B.shape[1], A.shape[0])
    assert np.abs(P - P_ref).max() / np.abs(P_ref).max() < 1e-9
    np.testing.assert_allclose(P, P.T, rtol=0, atol=1e-12 * np.abs(P).max())
    K_ref = gain_from(P_ref, A, B, R)
    np.testing.assert_allclose(K, K_ref, rtol=1e-8, atol=1e-10 * np.abs(K_ref).max())
    assert spectral_radius(A + B @ K) < 1.0
    assert riccati_residual(P, A, B, Q, R) < 1e-11
    return K, P


# ---------------------------------------------------------------------------
# infinite horizon
# ---------------------------------------------------------------------------
HOVER_WEIGHTS = {
    "identity": (np.eye(6), np.eye(2)),
    "diagonal": (np.diag([10.0, 1.0, 10.0, 1.0, 5.0, 1.0]), np.diag([0.1, 0.2])),
    "tracking": (np.diag([100.0, 1.0, 100.0, 1.0, 1.0, 1.0]), 0.01 * np.eye(2)),
    "positions-only": (np.diag([1.0, 0.0, 1.0, 0.0, 0.0, 0.0]), np.eye(2)),
    "cheap-state": (1e-3 * np.eye(6), 1e3 * np.eye(2)),
}


@pytest.mark.parametrize("weights", HOVER_WEIGHTS.values(), ids=HOVER_WEIGHTS.keys())
def test_hover_dare_matches_scipy(weights):
    A, B = hover_model()
    check_against_scipy(A, B, *weights)


def test_slow_hover_case_converges_exactly():
    """Q = I, R = I at hover: the closed loop contracts only by ~0.99 per step."""
    A, B = hover_model()
    K, P = check_against_scipy(A, B, np.eye(6), np.eye(2))
    assert 0.98 < spectral_radius(A + B @ K) < 1.0
    assert riccati_residual(P, A, B, np.eye(6), np.eye(2)) < 1e-13


@pytest.mark.parametrize("seed", range(12))
def test_random_unstable_systems_match_scipy(seed):
    A, B, Q, R = random_unstable_system(seed)
    assert spectral_radius(A) > 1.0
    check_against_scipy(A, B, Q, R)


def test_stabilizable_but_uncontrollable_system_is_accepted():
    A = np.diag([0.5, 2.0])  # the uncontrollable mode 0.5 is stable
    B = np.array([[0.0], [1.0]])
    check_against_scipy(A, B, np.eye(2), np.eye(1))


def scalar_dare(a, b, q, r):
    """Positive root of b^2 P^2 + (r (1 - a^2) - q b^2) P - q r = 0."""
    beta = r * (1 - a * a) - q * b * b
    return (-beta + np.sqrt(beta * beta + 4 * b * b * q * r)) / (2 * b * b)


@pytest.mark.parametrize("q, r", [(1.0, 1.0), (0.1, 10.0), (10.0, 0.1), (3.0, 0.5)])
def test_scalar_integrator_closed_form(q, r):
    K, P = lqr.infinite_horizon_lqr([[1.0]], [[1.0]], [[q]], [[r]])
    P_exact = (q + np.sqrt(q * q + 4 * q * r)) / 2
    np.testing.assert_allclose(P, [[P_exact]], rtol=1e-12)
    np.testing.assert_allclose(K, [[-P_exact / (r + P_exact)]], rtol=1e-12)


@pytest.mark.parametrize("a, b, q, r", [(2.0, 1.0, 1.0, 1.0), (0.5, 2.0, 1.0, 3.0), (-1.5, 0.3, 2.0, 0.5)])
def test_scalar_system_closed_form(a, b, q, r):
    K, P = lqr.infinite_horizon_lqr([[a]], [[b]], [[q]], [[r]])
    P_exact = scalar_dare(a, b, q, r)
    np.testing.assert_allclose(P, [[P_exact]], rtol=1e-12)
    np.testing.assert_allclose(K, [[-a * b * P_exact / (r + b * b * P_exact)]], rtol=1e-12)
    assert abs(a + b * K[0, 0]) < 1.0


def test_unstable_mode_unseen_by_Q_still_has_the_stabilizing_solution():
    """Q is only PSD: a = 2, b = 1, q = 0, r = 1 has the stabilizing solution P = 3, K = -1.5.

    (Detectability of (A, Q) is not required for a stabilizing solution; only
    unobserved modes *on* the unit circle prevent it.)
    """
    K, P = lqr.infinite_horizon_lqr([[2.0]], [[1.0]], [[0.0]], [[1.0]])
    np.testing.assert_allclose(P, [[3.0]], rtol=1e-12)
    np.testing.assert_allclose(K, [[-1.5]], rtol=1e-12)


def test_unstable_mode_unseen_by_Q_matches_scipy():
    check_against_scipy(np.diag([2.0, 0.5]), np.eye(2), np.diag([0.0, 1.0]), np.eye(2))


@pytest.mark.parametrize("A, B", [(np.diag([2.0, 0.5]), [[0.0], [1.0]]),
                                  (np.diag([1.0, 0.5]), [[0.0], [1.0]]),  # uncontrollable marginal mode
                                  (np.diag([0.5, -3.0, 1.2]), [[1.0], [0.0], [1.0]])])
def test_unstabilizable_pair_is_rejected(A, B):
    n = len(A)
    with pytest.raises(ValueError, match="not stabilizable"):
        lqr.infinite_horizon_lqr(A, B, np.eye(n), np.eye(1))


def test_unobserved_marginal_mode_has_no_stabilizing_solution():
    """(1, 1) is controllable, but Q = 0 gives P = 0, K = 0 and the closed loop keeps the eigenvalue 1."""
    with pytest.raises(ValueError, match="no stabilizing solution") as err:
        lqr.infinite_horizon_lqr([[1.0]], [[1.0]], [[0.0]], [[1.0]])
    assert "not stabilizable" not in str(err.value)


def bad_dare_inputs():
    A, B = hover_model()
    Q, R = np.eye(6), np.eye(2)
    Q_nonsym = Q.copy()
    Q_nonsym[0, 1] = 0.5
    A_nan = A.copy()
    A_nan[2, 3] = np.nan
    return {
        "Q non-symmetric": ((A, B, Q_nonsym, R), "Q"),
        "Q indefinite": ((A, B, np.diag([1.0, 1, 1, 1, 1, -1]), R), "Q"),
        "R zero": ((A, B, Q, np.zeros((2, 2))), "R"),
        "R negative": ((A, B, Q, -np.eye(2)), "R"),
        "R indefinite": ((A, B, Q, np.diag([1.0, -1.0])), "R"),
        "R non-symmetric": ((A, B, Q, np.array([[1.0, 0.5], [0.0, 1.0]])), "R"),
        "A NaN": ((A_nan, B, Q, R), "A"),
        "B inf": ((A, np.full((6, 2), np.inf), Q, R), "B"),
        "A not square": ((A[:5], B, Q, R), "A"),
        "B rows": ((A, B[:5], Q, R), "B"),
        "Q shape": ((A, B, np.eye(5), R), "Q"),
        "R shape": ((A, B, Q, np.eye(3)), "R"),
    }


@pytest.mark.parametrize("args, name", bad_dare_inputs().values(), ids=bad_dare_inputs().keys())
def test_bad_dare_input_raises_naming_the_argument(args, name):
    with pytest.raises(ValueError, match=names(name)):
        lqr.infinite_horizon_lqr(*args)


# ---------------------------------------------------------------------------
# finite horizon: a random time-varying affine LQ problem and a direct solve
# ---------------------------------------------------------------------------
def random_lq_problem(seed, N, n, m=2, affine=True):
    """Random problem in the convention of lqr's module docstring.

    The stage Hessian [[Q, M'], [M, R]] is a random SPD matrix, so cross terms
    are present but the problem stays convex with R positive definite.
    """
    rng = np.random.default_rng(seed)
    A = np.eye(n) + 0.4 * rng.normal(size=(N, n, n)) / np.sqrt(n)
    B = rng.normal(size=(N, n, m))
    Q, R, M = np.empty((N + 1, n, n)), np.empty((N, m, m)), np.empty((N, m, n))
    for i in range(N):
        W = spd(rng, n + m, floor=0.05)
        Q[i], R[i], M[i] = W[:n, :n], W[n:, n:], W[n:, :n]
    G = rng.normal(size=(n, n - 1))
    Q[N] = G @ G.T  # PSD, singular terminal weight
    problem = dict(A=A, B=B, Q=Q, R=R, q=rng.normal(size=(N + 1, n)), r=rng.normal(size=(N, m)), M=M,
                   c=0.3 * rng.normal(size=(N, n)))
    if not affine:
        problem["c"] = np.zeros((N, n))
    return problem


def lq_cost(prob, dz, du):
    """Cost of a trajectory dz (N+1, n), du (N, m) in the convention of lqr.py (QuadraticCost's: no
    factor 1/2 on the weights, a factor 2 on the linear terms)."""
    N = du.shape[0]
    J = 0.0
    for i in range(N):
        J += dz[i] @ prob["Q"][i] @ dz[i] + 2 * prob["q"][i] @ dz[i]
        J += du[i] @ prob["R"][i] @ du[i] + 2 * prob["r"][i] @ du[i] + 2 * du[i] @ prob["M"][i] @ dz[i]
    return J + dz[N] @ prob["Q"][N] @ dz[N] + 2 * prob["q"][N] @ dz[N]


def direct_solve(prob, dz0):
    """Optimal (dz, du) from the KKT system over all states, controls and multipliers at once."""
    A, B, c = prob["A"], prob["B"], prob["c"]
    N, n, m = B.shape
    nz, nv = n * (N + 1), n * (N + 1) + m * N
    zi = lambda i: slice(n * i, n * (i + 1))  # noqa: E731
    ui = lambda i: slice(nz + m * i, nz + m * (i + 1))  # noqa: E731
    H, h = np.zeros((nv, nv)), np.zeros(nv)
    for i in range(N + 1):
        H[zi(i), zi(i)] = prob["Q"][i]
        h[zi(i)] = prob["q"][i]
    for i in range(N):
        H[ui(i), ui(i)] = prob["R"][i]
        H[ui(i), zi(i)] = prob["M"][i]
        H[zi(i), ui(i)] = prob["M"][i].T
        h[ui(i)] = prob["r"][i]
    C, d = np.zeros((n * (N + 1), nv)), np.zeros(n * (N + 1))
    C[:n, zi(0)] = np.eye(n)
    d[:n] = dz0
    for i in range(N):
        rows = slice(n * (i + 1), n * (i + 2))
        C[rows, zi(i + 1)] = np.eye(n)
        C[rows, zi(i)] = -A[i]
        C[rows, ui(i)] = -B[i]
        d[rows] = c[i]
    kkt = np.block([[H, C.T], [C, np.zeros((C.shape[0], C.shape[0]))]])
    w = np.linalg.solve(kkt, np.concatenate([-h, d]))[:nv]
    return w[:nz].reshape(N + 1, n), w[nz:].reshape(N, m)


def rollout_policy(sol, prob, dz0, alpha=1.0):
    """Apply du_n = K_n dz_n + alpha k_n to the linear dynamics from dz0."""
    A, B, c = prob["A"], prob["B"], prob["c"]
    N = B.shape[0]
    dz = [np.asarray(dz0, float)]
    du = []
    for i in range(N):
        du.append(sol.K[i] @ dz[i] + alpha * sol.k[i])
        dz.append(A[i] @ dz[i] + B[i] @ du[i] + c[i])
    return np.array(dz), np.array(du)


def solve(prob, **kw):
    return lqr.finite_horizon_lqr(prob["A"], prob["B"], prob["Q"], prob["R"], q=prob["q"], r=prob["r"],
                                  M=prob["M"], c=prob["c"], **kw)


CASES = [(0, 5, 3), (1, 12, 4), (2, 20, 3), (3, 8, 4), (4, 1, 3)]


@pytest.mark.parametrize("seed, N, n", CASES)
def test_finite_horizon_policy_matches_direct_solve(seed, N, n):
    prob = random_lq_problem(seed, N, n)
    sol = solve(prob)
    assert sol.K.shape == (N, 2, n) and sol.k.shape == (N, 2)
    assert sol.P.shape == (N + 1, n, n) and sol.p.shape == (N + 1, n) and sol.s.shape == (N + 1,)
    dz0 = np.random.default_rng(seed + 100).normal(size=n)
    dz_direct, du_direct = direct_solve(prob, dz0)
    dz, du = rollout_policy(sol, prob, dz0)
    scale = max(1.0, np.abs(du_direct).max())
    np.testing.assert_allclose(du, du_direct, rtol=0, atol=1e-8 * scale)
    np.testing.assert_allclose(dz, dz_direct, rtol=0, atol=1e-8 * max(1.0, np.abs(dz_direct).max()))


@pytest.mark.parametrize("seed, N, n", CASES)
def test_finite_horizon_value_is_the_optimal_cost(seed, N, n):
    prob = random_lq_problem(seed, N, n)
    sol = solve(prob)
    dz0 = np.random.default_rng(seed + 200).normal(size=n)
    optimum = lq_cost(prob, *direct_solve(prob, dz0))
    assert sol.value(dz0) == pytest.approx(optimum, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("seed, N, n", CASES[:3])
def test_finite_horizon_value_is_the_cost_to_go_at_every_stage(seed, N, n):
    prob = random_lq_problem(seed, N, n)
    sol = solve(prob)
    dz, du = direct_solve(prob, np.random.default_rng(seed).normal(size=n))
    for j in range(N + 1):
        tail = {key: val[j:] for key, val in prob.items()}
        V = dz[j] @ sol.P[j] @ dz[j] + 2 * sol.p[j] @ dz[j] + sol.s[j]
        assert V == pytest.approx(lq_cost(tail, dz[j:], du[j:]), rel=1e-9, abs=1e-9)


def test_optimal_controls_beat_perturbed_controls():
    prob = random_lq_problem(7, 10, 3)
    sol = solve(prob)
    dz0 = np.ones(3)
    dz, du = rollout_policy(sol, prob, dz0)
    best = lq_cost(prob, dz, du)
    rng = np.random.default_rng(0)
    for _ in range(10):
        du_other = du + 1e-3 * rng.normal(size=du.shape)
        dz_other = [dz0]
        for i in range(10):
            dz_other.append(prob["A"][i] @ dz_other[i] + prob["B"][i] @ du_other[i] + prob["c"][i])
        assert lq_cost(prob, np.array(dz_other), du_other) > best


@pytest.mark.parametrize("seed, N, n", CASES)
def test_expected_change_is_exact_for_the_linear_model(seed, N, n):
    """With c = 0 and dz0 = 0 the zero control costs 0, so J(alpha k + K dz) = alpha d1 + alpha^2 d2."""
    prob = random_lq_problem(seed, N, n, affine=False)
    sol = solve(prob)
    d1, d2 = sol.expected
    assert lq_cost(prob, np.zeros((N + 1, n)), np.zeros((N, 2))) == 0.0
    assert lq_cost(prob, *rollout_policy(sol, prob, np.zeros(n))) == pytest.approx(d1 + d2, rel=1e-9)
    assert sol.value(np.zeros(n)) == pytest.approx(d1 + d2, rel=1e-9)
    assert d1 + d2 < 0
    for alpha in (0.0, 0.25, 0.5, 1.5):
        J = lq_cost(prob, *rollout_policy(sol, prob, np.zeros(n), alpha))
        assert J == pytest.approx(alpha * d1 + alpha**2 * d2, rel=1e-9, abs=1e-12)


def test_omitted_linear_terms_default_to_zero():
    prob = random_lq_problem(11, 6, 3)
    N, n, m = prob["B"].shape
    zeros = dict(q=np.zeros((N + 1, n)), r=np.zeros((N, m)), M=np.zeros((N, m, n)), c=np.zeros((N, n)))
    bare = lqr.finite_horizon_lqr(prob["A"], prob["B"], prob["Q"], prob["R"])
    explicit = lqr.finite_horizon_lqr(prob["A"], prob["B"], prob["Q"], prob["R"], **zeros)
    for a, b in zip(bare[:5], explicit[:5]):
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(bare.k, 0.0, atol=1e-14)  # no linear terms: no feedforward


def test_regularization_damps_the_step():
    prob = random_lq_problem(12, 6, 3)
    plain, damped = solve(prob), solve(prob, regularization=10.0)
    assert np.linalg.norm(damped.k) < np.linalg.norm(plain.k)


# --- not positive definite ----------------------------------------------------
def indefinite_at(step, N=6, n=3):
    """Problem with Q = 0, M = 0 (so Quu = R_n exactly) and R_step indefinite."""
    rng = np.random.default_rng(step)
    A = np.eye(n) + 0.1 * rng.normal(size=(N, n, n))
    B = rng.normal(size=(N, n, 2))
    R = np.tile(np.eye(2), (N, 1, 1))
    R[step] = np.diag([1.0, -0.5])
    return A, B, np.zeros((N + 1, n, n)), R, rng.normal(size=(N, 2))


def test_not_positive_definite_error_is_a_linalg_error():
    assert issubclass(lqr.NotPositiveDefiniteError, np.linalg.LinAlgError)


@pytest.mark.parametrize("step", [0, 3, 5])
def test_indefinite_R_raises_not_positive_definite_at_its_step(step):
    A, B, Q, R, r = indefinite_at(step)
    with pytest.raises(lqr.NotPositiveDefiniteError, match=rf"step {step}\b") as err:
        lqr.finite_horizon_lqr(A, B, Q, R, r=r, regularization=0.0)
    assert err.value.step == step
    with pytest.raises(np.linalg.LinAlgError):
        lqr.finite_horizon_lqr(A, B, Q, R, r=r)


@pytest.mark.parametrize("step", [0, 3, 5])
def test_large_regularization_makes_indefinite_R_solvable(step):
    A, B, Q, R, r = indefinite_at(step)
    sol = lqr.finite_horizon_lqr(A, B, Q, R, r=r, regularization=1.0)
    assert np.all(np.isfinite(sol.K)) and np.all(np.isfinite(sol.k))
    # Q = M = 0: Quu = R, so k_n = -(R_n + mu I)^{-1} r_n
    np.testing.assert_allclose(sol.k[step], -r[step] / (np.diag(R[step]) + 1.0), rtol=1e-12)


def bad_finite_inputs():
    prob = random_lq_problem(5, 4, 3)
    base = dict(A=prob["A"], B=prob["B"], Q=prob["Q"], R=prob["R"])

    def with_(**kw):
        return {**base, **kw}

    Q_nonsym = prob["Q"].copy()
    Q_nonsym[1, 0, 2] += 1.0
    A_nan = prob["A"].copy()
    A_nan[2, 1, 1] = np.nan
    return {
        "Q too short": (with_(Q=prob["Q"][:4]), "Q"),
        "R wrong size": (with_(R=np.ones((4, 3, 3))), "R"),
        "B wrong rows": (with_(B=prob["B"][:, :2]), "B"),
        "A not square": (with_(A=prob["A"][:, :, :2]), "A"),
        "A NaN": (with_(A=A_nan), "A"),
        "Q non-symmetric": (with_(Q=Q_nonsym), "Q"),
        "q wrong length": (with_(q=prob["q"][:4]), "q"),
        "r wrong shape": (with_(r=prob["r"][:, :1]), "r"),
        "M wrong shape": (with_(M=prob["M"].transpose(0, 2, 1)), "M"),
        "c inf": (with_(c=np.full((4, 3), np.inf)), "c"),
        "negative regularization": (with_(regularization=-1.0), "regularization"),
        "NaN regularization": (with_(regularization=np.nan), "regularization"),
    }


@pytest.mark.parametrize("kwargs, name", bad_finite_inputs().values(), ids=bad_finite_inputs().keys())
def test_bad_finite_horizon_input_raises_naming_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=names(name)):
        lqr.finite_horizon_lqr(**kwargs)


# ---------------------------------------------------------------------------
# hover controller
# ---------------------------------------------------------------------------
TARGET = np.array([1.0, 0.0, 2.0, 0.0, 0.0, 0.0])


def test_hover_gain_is_the_dare_gain():
    A, B = hover_model()
    ctl = lqr.hover_controller(1.0, 2.0)
    np.testing.assert_allclose(ctl.K, gain_from(sl.solve_discrete_are(A, B, np.eye(6), np.eye(2)), A, B, np.eye(2)),
                               rtol=1e-8, atol=1e-12)
    np.testing.assert_array_equal(ctl.z_target, TARGET)


def test_hover_controller_uses_given_weights():
    A, B = hover_model()
    Q, R = np.diag([10.0, 1, 10, 1, 1, 1]), 0.1 * np.eye(2)
    ctl = lqr.hover_controller(0.0, 0.0, Q=Q, R=R)
    np.testing.assert_allclose(ctl.K, gain_from(sl.solve_discrete_are(A, B, Q, R), A, B, R), rtol=1e-8, atol=1e-12)


def test_hover_controller_holds_the_target():
    _, z, u = qr.simulate(TARGET, lqr.hover_controller(1.0, 2.0), 200)
    np.testing.assert_allclose(z, np.broadcast_to(TARGET[:, None], z.shape), atol=1e-12)
    np.testing.assert_allclose(u, np.broadcast_to(qr.U_HOVER[:, None], u.shape), atol=1e-12)


def test_hover_controller_reaches_target_at_rest():
    _, z, u = qr.simulate(np.zeros(6), lqr.hover_controller(1.0, 2.0), 1000)
    assert np.abs(z[:, -1] - TARGET).max() < 1e-3  # measured 8e-5 after 10 s
    assert np.abs(z[:, 0] - TARGET).max() == 2.0  # it did have to move
    np.testing.assert_allclose(u[:, -1], qr.U_HOVER, atol=1e-3)


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_hover_controller_stays_bounded_under_pushes(seed):
    """Pushes of up to 1 m/s every second: the linear closed loop's worst case is 1.76 m off target."""
    _, z, u = qr.simulate(np.zeros(6), lqr.hover_controller(1.0, 2.0), 1000, disturbance=True, seed=seed)
    assert np.all(np.isfinite(z)) and np.all(np.isfinite(u))
    distance = np.hypot(z[0, 500:] - 1.0, z[2, 500:] - 2.0)
    assert distance.max() < 2.0  # measured 0.43 .. 1.28 m over 50 seeds
    assert np.median(distance) < 1.0
    assert np.abs(z[4]).max() < 0.5  # the robot stays upright


# ---------------------------------------------------------------------------
# circle reference and tracking
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("theta", [0.0, np.pi / 4, -0.3])
def test_circle_reference_geometry(theta):
    z_ref, u_ref = lqr.circle_reference(theta, 1000)
    assert z_ref.shape == (6, 1001) and u_ref.shape == (2, 1000)
    np.testing.assert_allclose(z_ref[[0, 2], 0], [1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(np.hypot(z_ref[0], z_ref[2]), 1.0, rtol=1e-14)
    np.testing.assert_allclose(z_ref[:, 1000], z_ref[:, 0], atol=1e-12)  # one lap in 10 s
    t = np.arange(1001) * DT
    angle = np.unwrap(np.arctan2(z_ref[2], z_ref[0]))
    np.testing.assert_allclose(angle, 2 * np.pi * t / 10.0, atol=1e-12)  # counter-clockwise, uniform
    np.testing.assert_allclose(z_ref[4], theta, rtol=0, atol=0)
    np.testing.assert_allclose(z_ref[5], 0.0, atol=0)
    np.testing.assert_allclose(u_ref, np.tile(qr.U_HOVER[:, None], (1, 1000)))


def test_circle_reference_velocities_are_derivatives_of_positions():
    z_ref, _ = lqr.circle_reference(0.0, 1000)
    for pos, vel in ((0, 1), (2, 3)):
        derivative = (z_ref[pos, 2:] - z_ref[pos, :-2]) / (2 * DT)
        np.testing.assert_allclose(z_ref[vel, 1:-1], derivative, atol=1e-4)
    np.testing.assert_allclose(np.hypot(z_ref[1], z_ref[3]), 2 * np.pi / 10.0, rtol=1e-14)


@pytest.mark.parametrize("horizon", [1, 7, 250])
def test_circle_reference_horizon(horizon):
    z_ref, u_ref = lqr.circle_reference(0.1, horizon)
    assert z_ref.shape == (6, horizon + 1) and u_ref.shape == (2, horizon)


@pytest.mark.parametrize("kwargs, name", [({"theta": np.nan}, "theta"), ({"theta": [0.0, 1.0]}, "theta"),
                                          ({"horizon_length": 0}, "horizon_length"),
                                          ({"horizon_length": 2.0}, "horizon_length")])
def test_circle_reference_rejects_bad_arguments(kwargs, name):
    with pytest.raises(ValueError, match=names(name)):
        lqr.circle_reference(**{"theta": 0.0, **kwargs})


TRACK_Q, TRACK_R = np.diag([100.0, 1.0, 100.0, 1.0, 1.0, 1.0]), np.eye(2)


def track(theta):
    z_ref, u_ref = lqr.circle_reference(theta, 1000)
    controller = lqr.tracking_controller(z_ref, u_ref, TRACK_Q, TRACK_R)
    _, z, u = qr.simulate(z_ref[:, 0], controller, 1000)
    return z_ref, z, u


def test_tracking_follows_the_circle_at_theta_zero():
    z_ref, z, u = track(0.0)
    error = np.hypot(z[0] - z_ref[0], z[2] - z_ref[2])
    assert np.sqrt(np.mean(error**2)) < 0.05  # measured 0.008 m
    assert error.max() < 0.1  # measured 0.033 m
    assert np.all(np.isfinite(u))


def test_tracking_cannot_hold_a_tilted_attitude():
    """Documented: at theta = pi/4 the constant tilt would need a sideways push, so theta is given up."""
    z_ref, z, _ = track(np.pi / 4)
    assert np.sqrt(np.mean((z[4] - z_ref[4]) ** 2)) > 0.3  # measured 0.78 rad


def test_tracking_gain_on_a_hover_reference_matches_the_stationary_lqr():
    """A feasible constant reference: c = 0, so k = 0, and far from the end K_n tends to the DARE gain."""
    N = 1000
    z_ref = np.tile(TARGET[:, None], (1, N + 1))
    u_ref = np.tile(qr.U_HOVER[:, None], (1, N))
    ctl = lqr.tracking_controller(z_ref, u_ref, np.eye(6), np.eye(2))
    A, B = hover_model()
    K_inf = gain_from(sl.solve_discrete_are(A, B, np.eye(6), np.eye(2)), A, B, np.eye(2))
    assert ctl.K.shape == (N, 2, 6) and ctl.k.shape == (N, 2)
    np.testing.assert_allclose(ctl.k, 0.0, atol=1e-12)
    np.testing.assert_allclose(ctl.K[0], K_inf, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("step", [-1, 1000, 1001])
def test_tracking_controller_rejects_steps_outside_the_horizon(step):
    z_ref, u_ref = lqr.circle_reference(0.0, 1000)
    controller = lqr.tracking_controller(z_ref, u_ref, TRACK_Q, TRACK_R)
    controller(z_ref[:, 999], 999)
    with pytest.raises(ValueError, match=rf"step {step}\b"):
        controller(z_ref[:, 0], step)


def test_tracking_controller_rejects_bad_weights():
    z_ref, u_ref = lqr.circle_reference(0.0, 10)
    with pytest.raises(ValueError, match=names("R")):
        lqr.tracking_controller(z_ref, u_ref, TRACK_Q, np.zeros((2, 2)))
    with pytest.raises(ValueError, match=names("Q_N")):
        lqr.tracking_controller(z_ref, u_ref, TRACK_Q, TRACK_R, Q_N=-np.eye(6))
    with pytest.raises(ValueError, match=names("u_ref")):
        lqr.tracking_controller(z_ref, u_ref[:, :-1], TRACK_Q, TRACK_R)
