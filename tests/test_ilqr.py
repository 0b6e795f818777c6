"""Tests of ``ilqr``: the quadratic cost, the solver, the benchmark tasks and the policy.

Oracles are independent of the code under test wherever possible: plain
Python loops for the cost, central finite differences for gradients and
Hessians, a dense least-squares solve for the linear-quadratic optimum, the
``ocp_spec.json`` text and the task docstrings for the benchmark data, and
``quadrotor.rollout`` / ``quadrotor.simulate`` for dynamic consistency.

The two benchmark problems take seconds each, so they are solved once per
module (fixtures ``vertical`` and ``flip``) and only read afterwards.
"""
from __future__ import annotations

import functools
import importlib
import json
import math
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import ilqr
import lqr
import quadrotor

N_BENCH = 1000
N_WP = 500
Z0 = np.zeros(6)
SPEC_FILE = Path(__file__).resolve().parents[1] / "planar_quadrotor" / "ocp_spec.json"

# These tests are about the course's algorithm (Riccati backward pass, line search
# on the rollout, monotone cost); tests/test_sqp.py covers the default method.
solve = functools.partial(ilqr.solve, method="ilqr")

# ---------------------------------------------------------------------------
# helpers (independent of ilqr)
# ---------------------------------------------------------------------------
def central_differences(f, x, h):
    """Gradient of the scalar function ``f`` at the array ``x`` (any shape) by central differences."""
    grad = np.empty(x.shape)
    for idx in np.ndindex(x.shape):
        xp, xm = x.copy(), x.copy()
        xp[idx] += h
        xm[idx] -= h
        grad[idx] = (f(xp) - f(xm)) / (2 * h)
    return grad


def random_psd(rng, n, rank=None, shift=0.0):
    L = rng.standard_normal((n, n if rank is None else rank))
    return L @ L.T / L.shape[1] + shift * np.eye(n)


def per_step(arg, count, time_axis_last):
    """List of ``count`` per-step values of a constant or time-varying argument."""
    arg = np.asarray(arg, dtype=float)
    if time_axis_last:  # references: (n,) or (n, count)
        return [arg if arg.ndim == 1 else arg[:, i] for i in range(count)]
    return [arg if arg.ndim == 2 else arg[i] for i in range(count)]  # weights: (n, n) or (count, n, n)


def reference_cost(z, u, z_ref, Q, u_ref, R):
    """J by plain Python loops over the steps and the matrix entries (no numpy algebra)."""
    z, u = np.asarray(z, float), np.asarray(u, float)
    N = u.shape[1]
    zr, Qs = per_step(z_ref, N + 1, True), per_step(Q, N + 1, False)
    ur, Rs = per_step(u_ref, N, True), per_step(R, N, False)
    total = 0.0
    for n in range(N + 1):
        d = [float(z[i, n] - zr[n][i]) for i in range(z.shape[0])]
        total += sum(d[i] * float(Qs[n][i][j]) * d[j] for i in range(len(d)) for j in range(len(d)))
        if n < N:
            e = [float(u[i, n] - ur[n][i]) for i in range(u.shape[0])]
            total += sum(e[i] * float(Rs[n][i][j]) * e[j] for i in range(len(e)) for j in range(len(e)))
    return total


def random_cost_args(rng, N, n=6, m=2):
    """Time-varying z_ref, Q (PSD, some singular), u_ref, R (PD)."""
    z_ref = rng.standard_normal((n, N + 1))
    Q = np.array([random_psd(rng, n, rank=(i % n) + 1) for i in range(N + 1)])
    u_ref = rng.standard_normal((m, N))
    R = np.array([random_psd(rng, m, shift=0.1) for _ in range(N)])
    return z_ref, Q, u_ref, R


def closed_loop_rollout(step, z0, Z, U, K, k, alpha):
    """``u_n = U_n + alpha k_n + K_n (z_n - Z_n)`` through ``step``; Z (n, N+1), U (m, N), K (N, m, n), k (N, m)."""
    N = U.shape[1]
    z = np.empty_like(Z)
    u = np.empty_like(U)
    z[:, 0] = z0
    for i in range(N):
        u[:, i] = U[:, i] + alpha * k[i] + K[i] @ (z[:, i] - Z[:, i])
        z[:, i + 1] = step(z[:, i], u[:, i])
    return z, u


def random_expansion(rng, N):
    """A random time-varying cost, a random trajectory and the cost's expansion along it."""
    cost = ilqr.QuadraticCost(*random_cost_args(rng, N))
    z = rng.standard_normal((6, N + 1))
    u = rng.standard_normal((2, N))
    return cost, z, u, cost.quadratic_approximation(z, u)


def short_task(N=100):
    """A small quadrotor problem (fractions of a second): go to (1, 1) at rest in N steps."""
    z_ref = np.zeros((6, N + 1))
    z_ref[:, N] = [1.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    Q = np.tile(np.diag([0.1, 0.01, 0.1, 0.01, 0.1, 0.01]), (N + 1, 1, 1))
    Q[N] = 100.0 * np.eye(6)
    return ilqr.QuadraticCost(z_ref, Q, quadrotor.U_HOVER, 0.1 * np.eye(2))


def converged_reasons():
    """The stopping reasons the module docstring marks as converged."""
    doc = importlib.import_module("planar_quadrotor.ilqr").__doc__  # the code's docstring (ilqr.py is thin)
    items = re.findall(r'^\*\s+``"([^"]+)"``(.*?)(?=^\*|^\S|\Z)', doc, flags=re.M | re.S)
    return {reason for reason, text in items if re.search(r"\bconverged\b", text)}, {r for r, _ in items}


# ---------------------------------------------------------------------------
# benchmark fixtures: each task is solved once per module
# ---------------------------------------------------------------------------
def _solve_task(name):
    cost = ilqr.cost_from_spec(name)
    result = solve(Z0, ilqr.hover_guess(N_BENCH), cost)
    return SimpleNamespace(name=name, cost=cost, result=result)


@pytest.fixture(scope="module")
def vertical():
    return _solve_task("vertical")


@pytest.fixture(scope="module")
def flip():
    return _solve_task("flip")


@pytest.fixture(scope="module", params=["vertical", "flip"])
def task(request):
    return request.getfixturevalue(request.param)


# ===========================================================================
# 1. QuadraticCost
# ===========================================================================
class TestQuadraticCost:
    N = 7

    def test_total_matches_python_double_loop(self):
        rng = np.random.default_rng(1)
        z_ref, Q, u_ref, R = random_cost_args(rng, self.N)
        z = rng.standard_normal((6, self.N + 1))
        u = rng.standard_normal((2, self.N))
        cost = ilqr.QuadraticCost(z_ref, Q, u_ref, R)
        expected = reference_cost(z, u, z_ref, Q, u_ref, R)
        assert cost.total(z, u) == pytest.approx(expected, rel=1e-12)
        assert cost.compute_cost(z, u, self.N) == pytest.approx(expected, rel=1e-12)

    def test_no_factor_one_half(self):
        # one state entry off by 1 with unit weight, nothing else: J = 1 exactly
        cost = ilqr.QuadraticCost(np.zeros(6), np.eye(6), np.zeros(2), np.eye(2))
        z = np.zeros((6, 4))
        z[2, 1] = 1.0
        assert cost.total(z, np.zeros((2, 3))) == 1.0
        u = np.zeros((2, 3))
        u[1, 2] = 2.0
        assert cost.total(np.zeros((6, 4)), u) == 4.0

    def test_terminal_step_has_no_control_term_and_uses_terminal_weight(self):
        N = 3
        Q = np.array([np.eye(6)] * N + [5.0 * np.eye(6)])
        cost = ilqr.QuadraticCost(np.zeros(6), Q, np.zeros(2), np.eye(2))
        z = np.zeros((6, N + 1))
        z[0, N] = 1.0
        assert cost.total(z, np.zeros((2, N))) == 5.0

    @pytest.mark.parametrize("varying", ["z_ref", "Q", "u_ref", "R", "all"])
    def test_constant_and_tiled_time_varying_arguments_agree(self, varying):
        rng = np.random.default_rng(2)
        N = self.N
        const = dict(z_ref=rng.standard_normal(6), Q=random_psd(rng, 6, shift=0.1),
                     u_ref=rng.standard_normal(2), R=random_psd(rng, 2, shift=0.1))
        tiled = dict(z_ref=np.tile(const["z_ref"][:, None], (1, N + 1)), Q=np.tile(const["Q"], (N + 1, 1, 1)),
                     u_ref=np.tile(const["u_ref"][:, None], (1, N)), R=np.tile(const["R"], (N, 1, 1)))
        args = {key: (tiled[key] if varying in (key, "all") else const[key]) for key in const}
        z = rng.standard_normal((6, N + 1))
        u = rng.standard_normal((2, N))
        c_const = ilqr.QuadraticCost(**const)
        c_tv = ilqr.QuadraticCost(**args)
        assert c_const.horizon_length is None
        assert c_tv.horizon_length == N
        assert c_tv.total(z, u) == pytest.approx(c_const.total(z, u), rel=1e-13)
        assert c_const.total(z, u) == pytest.approx(reference_cost(z, u, **const), rel=1e-12)
        a_const, a_tv = c_const.quadratic_approximation(z, u), c_tv.quadratic_approximation(z, u)
        for x, y in zip(a_const, a_tv):
            np.testing.assert_allclose(x, y, rtol=1e-13, atol=1e-13)

    def test_constant_cost_works_for_any_horizon(self):
        cost = ilqr.QuadraticCost(np.ones(6), np.eye(6), np.zeros(2), np.eye(2))
        for N in (1, 4, 9):
            z, u = np.zeros((6, N + 1)), np.zeros((2, N))
            assert cost.total(z, u) == pytest.approx(6.0 * (N + 1))

    def test_gradient_matches_central_differences_of_total(self):
        N = 4
        cost, z, u, approx = random_expansion(np.random.default_rng(3), N)
        assert approx.q.shape == (N + 1, 6) and approx.Q.shape == (N + 1, 6, 6)
        assert approx.r.shape == (N, 2) and approx.R.shape == (N, 2, 2)
        h = 1e-5
        q_fd = central_differences(lambda zz: cost.total(zz, u), z, h).T
        r_fd = central_differences(lambda uu: cost.total(z, uu), u, h).T
        # the one convention: q, r are half the gradients
        np.testing.assert_allclose(2 * approx.q, q_fd, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(2 * approx.r, r_fd, rtol=1e-6, atol=1e-7)
        g = cost.get_quadratic_approximation_cost(z, u, N)
        for x, y in zip(g, approx):
            np.testing.assert_array_equal(x, y)

    def test_hessian_blocks_match_central_differences_of_total(self):
        N = 3
        cost, z, u, approx = random_expansion(np.random.default_rng(4), N)
        h = 1e-3
        flat0 = np.concatenate([z.ravel(), u.ravel()])

        def J(flat):
            return cost.total(flat[: z.size].reshape(z.shape), flat[z.size:].reshape(u.shape))

        def second(a, b):
            e_a, e_b = np.zeros_like(flat0), np.zeros_like(flat0)
            e_a[a], e_b[b] = h, h
            return (J(flat0 + e_a + e_b) - J(flat0 + e_a - e_b) - J(flat0 - e_a + e_b)
                    + J(flat0 - e_a - e_b)) / (4 * h * h)

        zi = lambda i, n: i * (N + 1) + n  # noqa: E731  index of z[i, n] in flat
        ui = lambda i, n: z.size + i * N + n  # noqa: E731
        for n in range(N + 1):
            H = np.array([[second(zi(i, n), zi(j, n)) for j in range(6)] for i in range(6)])
            np.testing.assert_allclose(2 * approx.Q[n], H, rtol=1e-6, atol=1e-6)  # Q: half the Hessian
            np.testing.assert_allclose(approx.Q[n], cost.Q[n], rtol=1e-12, atol=1e-12)
        for n in range(N):
            H = np.array([[second(ui(i, n), ui(j, n)) for j in range(2)] for i in range(2)])
            np.testing.assert_allclose(2 * approx.R[n], H, rtol=1e-6, atol=1e-6)
            # the cost has no z-u cross terms and no coupling between steps
            assert abs(second(zi(0, n), ui(1, n))) < 1e-6
            assert abs(second(zi(2, n), zi(2, n + 1))) < 1e-6

    def test_second_order_expansion_is_exact(self):
        rng = np.random.default_rng(5)
        N = 5
        cost = ilqr.QuadraticCost(*random_cost_args(rng, N))
        z, u = rng.standard_normal((6, N + 1)), rng.standard_normal((2, N))
        dz, du = rng.standard_normal((6, N + 1)), rng.standard_normal((2, N))
        a = cost.quadratic_approximation(z, u)
        predicted = (cost.total(z, u) + 2 * np.sum(a.q * dz.T) + 2 * np.sum(a.r * du.T)
                     + np.einsum("ni,nij,nj->", dz.T, a.Q, dz.T) + np.einsum("ni,nij,nj->", du.T, a.R, du.T))
        assert cost.total(z + dz, u + du) == pytest.approx(predicted, rel=1e-11)

    @pytest.mark.parametrize(
        "override, name",
        [
            (dict(z_ref=np.zeros((6, 2, 2))), "z_ref"),
            (dict(z_ref=0.0), "z_ref"),
            (dict(Q=np.eye(5)), "Q"),
            (dict(Q=np.zeros((4, 6, 5))), "Q"),
            (dict(Q=np.eye(6)[None, None]), "Q"),
            (dict(u_ref=np.zeros((2, 3, 1))), "u_ref"),
            (dict(R=np.eye(3)), "R"),
            (dict(R=np.ones(2)), "R"),
            (dict(z_ref=np.full(6, np.nan)), "z_ref"),
            (dict(Q=np.diag([1.0, 1, 1, 1, 1, np.nan])), "Q"),
            (dict(u_ref=[np.inf, 0.0]), "u_ref"),
            (dict(R=np.diag([np.nan, 1.0])), "R"),
            (dict(R=np.diag([1.0, 0.0])), "R"),  # PSD, not PD
            (dict(R=np.array([[1.0, 2.0], [2.0, 1.0]])), "R"),  # indefinite
            (dict(R=np.array([[1.0, 0.5], [0.0, 1.0]])), "R"),  # not symmetric
            (dict(R=np.array([np.eye(2), -np.eye(2)])), "R"),  # one bad step
            (dict(Q=np.diag([1.0, 1, 1, 1, 1, -1e-3])), "Q"),  # indefinite
            (dict(Q=np.array([np.eye(6), np.eye(6), np.diag([1.0, 1, 1, -1, 1, 1])])), "Q"),
            (dict(Q=np.triu(np.ones((6, 6)))), "Q"),  # not symmetric
            pytest.param(dict(z_ref="abc"), "z_ref", id="z_ref-not-numeric"),
        ],
    )
    def test_bad_arguments_raise_naming_the_argument(self, override, name):
        args = dict(z_ref=np.zeros(6), Q=np.eye(6), u_ref=np.zeros(2), R=np.eye(2))
        args.update(override)
        with pytest.raises(ValueError, match=rf"\b{name}\b"):
            ilqr.QuadraticCost(**args)

    def test_psd_singular_q_is_accepted(self):
        cost = ilqr.QuadraticCost(np.zeros(6), np.zeros((6, 6)), np.zeros(2), np.eye(2))
        assert cost.total(np.ones((6, 3)), np.zeros((2, 2))) == 0.0

    @pytest.mark.parametrize(
        "args",
        [
            dict(z_ref=np.zeros((6, 11)), Q=np.zeros((12, 6, 6))),  # N = 10 vs 11
            dict(z_ref=np.zeros((6, 11)), u_ref=np.zeros((2, 11))),  # N = 10 vs 11
            dict(Q=np.zeros((11, 6, 6)), R=np.tile(np.eye(2), (9, 1, 1))),  # 10 vs 9
            dict(u_ref=np.zeros((2, 5)), R=np.tile(np.eye(2), (6, 1, 1))),  # 5 vs 6
        ],
    )
    def test_time_varying_arguments_disagreeing_on_horizon_raise(self, args):
        full = dict(z_ref=np.zeros(6), Q=np.eye(6), u_ref=np.zeros(2), R=np.eye(2))
        full.update(args)
        names = "|".join(args)
        with pytest.raises(ValueError, match=r"horizon") as info:
            ilqr.QuadraticCost(**full)
        assert all(name in str(info.value) for name in args), (names, str(info.value))

    def test_time_varying_cost_rejects_other_horizons(self):
        N = 6
        cost = ilqr.QuadraticCost(np.zeros((6, N + 1)), np.eye(6), np.zeros(2), np.eye(2))
        with pytest.raises(ValueError, match="horizon_length"):
            cost.total(np.zeros((6, N + 2)), np.zeros((2, N + 1)))

    def test_compute_cost_with_wrong_horizon_length_raises(self):
        N = 5
        cost = ilqr.QuadraticCost(np.zeros(6), np.eye(6), np.zeros(2), np.eye(2))
        z, u = np.ones((6, N + 1)), np.ones((2, N))
        assert cost.compute_cost(z, u, N) == pytest.approx(6.0 * (N + 1) + 2.0 * N)
        for wrong in (N - 1, N + 1, 0):
            with pytest.raises(ValueError, match="horizon_length"):
                cost.compute_cost(z, u, wrong)
            with pytest.raises(ValueError, match="horizon_length"):
                cost.get_quadratic_approximation_cost(z, u, wrong)

    @pytest.mark.parametrize(
        "z_shape, u_shape, name",
        [((6, 5), (2, 5), "u"), ((5, 6), (2, 5), "z"), ((6,), (2, 5), "z"), ((6, 6), (3, 5), "u")],
    )
    def test_total_rejects_inconsistent_trajectories(self, z_shape, u_shape, name):
        cost = ilqr.QuadraticCost(np.zeros(6), np.eye(6), np.zeros(2), np.eye(2))
        with pytest.raises(ValueError, match=rf"\b{name}\b"):
            cost.total(np.zeros(z_shape), np.zeros(u_shape))
        with pytest.raises(ValueError, match=rf"\b{name}\b"):
            cost.quadratic_approximation(np.zeros(z_shape), np.zeros(u_shape))

    def test_total_rejects_nan_trajectory(self):
        cost = ilqr.QuadraticCost(np.zeros(6), np.eye(6), np.zeros(2), np.eye(2))
        z = np.zeros((6, 4))
        z[3, 2] = np.nan
        with pytest.raises(ValueError, match=r"\bz\b"):
            cost.total(z, np.zeros((2, 3)))


# ===========================================================================
# 2. gradient of the rollout cost: adjoint vs finite differences
# ===========================================================================
class TestRolloutGradient:
    N = 30

    @pytest.fixture(scope="class")
    @classmethod
    def problem(cls):
        rng = np.random.default_rng(6)
        N = cls.N
        z0 = 0.1 * rng.standard_normal(6)
        u = quadrotor.U_HOVER[:, None] + 0.3 * rng.standard_normal((2, N))
        z_ref = rng.standard_normal((6, N + 1))
        Q = np.array([random_psd(rng, 6, shift=0.05) for _ in range(N + 1)])
        cost = ilqr.QuadraticCost(z_ref, Q, quadrotor.U_HOVER + rng.standard_normal(2), random_psd(rng, 2, shift=0.1))
        return z0, u, cost

    @staticmethod
    def rollout_cost(cost, z0, u):
        return cost.total(quadrotor.rollout(z0, u), u)

    def test_adjoint_gradient_matches_central_differences(self, problem):
        z0, u, cost = problem
        N = self.N
        grad, grad_z0 = ilqr.cost_gradient(z0, u, cost)  # dJ/du_n = r_n + B_n' lam_{n+1}
        assert grad.shape == (2, N) and grad_z0.shape == (6,)
        grad = grad.T
        h = 1e-6
        fd = central_differences(lambda uu: self.rollout_cost(cost, z0, uu), u, h).T
        scale = np.abs(fd).max()
        assert scale > 1.0  # a non-trivial gradient
        np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-6 * scale)
        # lam_0 is dJ/dz0
        fd0 = central_differences(lambda zz: self.rollout_cost(cost, zz, u), z0, h)
        np.testing.assert_allclose(grad_z0, fd0, rtol=1e-5, atol=1e-6 * np.abs(fd0).max())

    def test_first_backward_pass_gains_and_expected_decrease(self, problem):
        """With max_iterations=0 the result holds the unregularized backward pass
        around the initial rollout: it equals the Riccati pass on the cost's
        expansion (2Q, 2R, q, r), and the slope of J along the line search
        alpha -> rollout(u + alpha k + K dz) at alpha = 0 is d1 = sum Qu'k < 0."""
        z0, u, cost = problem
        N = self.N
        result = solve(z0, u, cost, max_iterations=0)
        assert result.iterations == 0 and not result.converged
        assert result.reason == "maximum iterations reached"
        z = quadrotor.rollout(z0, u)
        np.testing.assert_allclose(result.z, z, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(result.u, u)
        assert result.costs == [pytest.approx(cost.total(z, u), rel=1e-13)]
        A, B = quadrotor.get_linearization(z[:, :N], u)
        a = cost.quadratic_approximation(z, u)
        # one convention: the cost's quadratic model is what lqr takes, as it is
        sol = lqr.finite_horizon_lqr(A, B, a.Q, a.R, q=a.q, r=a.r)
        np.testing.assert_allclose(result.K, sol.K, rtol=1e-9, atol=1e-9 * np.abs(sol.K).max())
        np.testing.assert_allclose(result.k, sol.k, rtol=1e-9, atol=1e-9 * np.abs(sol.k).max())
        d1, d2 = sol.expected
        assert d1 < 0 and d2 > 0
        assert d1 == pytest.approx(-2 * d2, rel=1e-9)  # Newton step of the model: Qu'k = -k'Quu k
        eps = 1e-5

        def J(alpha):
            zz, uu = closed_loop_rollout(quadrotor.step, z0, result.z, result.u, result.K, result.k, alpha)
            return cost.total(zz, uu)

        slope = (J(eps) - J(-eps)) / (2 * eps)
        assert slope == pytest.approx(d1, rel=1e-5)


# ===========================================================================
# 3. linear dynamics + quadratic cost: one Newton step is the LQR optimum
# ===========================================================================
class TestLinearQuadratic:
    n, m, N = 4, 2, 15

    @pytest.fixture(scope="class", params=[7, 8, 9])
    @classmethod
    def lq(cls, request):
        rng = np.random.default_rng(request.param)
        n, m, N = cls.n, cls.m, cls.N
        A = np.eye(n) + 0.15 * rng.standard_normal((n, n))  # generic, possibly unstable
        B = 0.5 * rng.standard_normal((n, m))
        z_ref = rng.standard_normal((n, N + 1))
        Q = np.array([random_psd(rng, n, rank=1 + i % n) for i in range(N + 1)])  # time-varying PSD
        u_ref = rng.standard_normal((m, N))
        R = np.array([random_psd(rng, m, shift=0.2) for _ in range(N)])
        z0 = rng.standard_normal(n)
        u_init = 3.0 * rng.standard_normal((m, N))
        return SimpleNamespace(A=A, B=B, z_ref=z_ref, Q=Q, u_ref=u_ref, R=R, z0=z0, u_init=u_init)

    def dense_optimum(self, p):
        """Eliminate the dynamics, z = Phi z0 + Gamma u, and solve the normal equations."""
        n, m, N = self.n, self.m, self.N
        Phi = np.zeros(((N + 1) * n, n))
        Gamma = np.zeros(((N + 1) * n, N * m))
        Ak = np.eye(n)
        for i in range(N + 1):
            Phi[i * n:(i + 1) * n] = Ak
            Ak = p.A @ Ak
        for i in range(1, N + 1):  # z_i = A^i z0 + sum_{j<i} A^{i-1-j} B u_j
            for j in range(i):
                Gamma[i * n:(i + 1) * n, j * m:(j + 1) * m] = np.linalg.matrix_power(p.A, i - 1 - j) @ p.B
        Qbar = np.zeros(((N + 1) * n,) * 2)
        Rbar = np.zeros((N * m,) * 2)
        for i in range(N + 1):
            Qbar[i * n:(i + 1) * n, i * n:(i + 1) * n] = p.Q[i]
        for i in range(N):
            Rbar[i * m:(i + 1) * m, i * m:(i + 1) * m] = p.R[i]
        zr = p.z_ref.T.ravel()
        ur = p.u_ref.T.ravel()
        H = Gamma.T @ Qbar @ Gamma + Rbar
        g = Gamma.T @ Qbar @ (zr - Phi @ p.z0) + Rbar @ ur
        U = np.linalg.solve(H, g)
        u = U.reshape(N, m).T
        z = (Phi @ p.z0 + Gamma @ U).reshape(N + 1, n).T
        return z, u, reference_cost(z, u, p.z_ref, p.Q, p.u_ref, p.R)

    def test_one_iteration_reaches_the_dense_optimum(self, lq):
        z_opt, u_opt, J_opt = self.dense_optimum(lq)
        cost = ilqr.QuadraticCost(lq.z_ref, lq.Q, lq.u_ref, lq.R)
        result = solve(lq.z0, lq.u_init, cost, model=ilqr.linear_model(lq.A, lq.B))
        J_init = reference_cost(self._linear_rollout(lq, lq.u_init), lq.u_init, lq.z_ref, lq.Q, lq.u_ref, lq.R)
        assert result.costs[0] == pytest.approx(J_init, rel=1e-10)
        assert J_init > 2 * J_opt  # the initial guess is far from the optimum
        assert result.costs[1] == pytest.approx(J_opt, rel=1e-9)
        assert result.history[0][4] == 1.0  # the first accepted step is the full step
        np.testing.assert_allclose(result.u, u_opt, rtol=1e-6, atol=1e-6 * np.abs(u_opt).max())
        np.testing.assert_allclose(result.z, z_opt, rtol=1e-6, atol=1e-6 * np.abs(z_opt).max())
        assert result.cost == pytest.approx(J_opt, rel=1e-9)
        assert result.converged
        assert result.iterations <= 2

    def test_linear_model(self, lq):
        model = ilqr.linear_model(lq.A, lq.B)
        rng = np.random.default_rng(10)
        z, u = rng.standard_normal(self.n), rng.standard_normal(self.m)
        np.testing.assert_allclose(model.step(z, u), lq.A @ z + lq.B @ u, rtol=1e-14)
        A, B = model.linearize(rng.standard_normal((self.n, 5)), rng.standard_normal((self.m, 5)))
        assert A.shape == (5, self.n, self.n) and B.shape == (5, self.n, self.m)
        np.testing.assert_array_equal(A[3], lq.A)
        np.testing.assert_array_equal(B[4], lq.B)

    @staticmethod
    def _linear_rollout(p, u):
        z = [p.z0]
        for i in range(u.shape[1]):
            z.append(p.A @ z[-1] + p.B @ u[:, i])
        return np.column_stack(z)


# ===========================================================================
# 4./5. benchmark tasks: monotone, consistent, converged, optimal, waypoints
# ===========================================================================
BEST_KNOWN = {"vertical": 512.993, "flip": 3197.307}


@pytest.mark.slow
class TestBenchmarks:
    def test_result_shapes(self, task):
        r = task.result
        assert r.z.shape == (6, N_BENCH + 1) and r.u.shape == (2, N_BENCH)
        assert r.K.shape == (N_BENCH, 2, 6) and r.k.shape == (N_BENCH, 2)
        for arr in (r.z, r.u, r.K, r.k):
            assert np.all(np.isfinite(arr))

    def test_accepted_costs_never_increase(self, task):
        costs = np.asarray(task.result.costs)
        assert len(costs) >= 2 and np.all(np.isfinite(costs))
        assert np.all(np.diff(costs) <= 0.0)
        assert costs[-1] == task.result.cost

    def test_initial_cost_is_the_hover_cost(self, task):
        # independent value from the task descriptions: the hover rollout stays at z = 0
        if task.name == "vertical":
            expected = 1e5 * (3.0**2 + 3.0**2 + (math.pi / 2) ** 2)
        else:
            running = sum((2 * math.pi * n / N_BENCH) ** 2 for n in range(N_BENCH) if n != N_WP)
            expected = running + 1e4 * (1.5**2 + 3.0**2 + math.pi**2) + 1e4 * (3.0**2 + (2 * math.pi) ** 2)
        assert task.result.costs[0] == pytest.approx(expected, rel=1e-9)

    def test_cost_is_the_cost_of_the_trajectory(self, task):
        r = task.result
        assert r.cost == pytest.approx(task.cost.total(r.z, r.u), rel=1e-12)

    def test_solution_is_dynamically_consistent(self, task):
        r = task.result
        np.testing.assert_allclose(r.z, quadrotor.rollout(Z0, r.u), rtol=0, atol=1e-10)

    def test_converges_to_best_known_optimum(self, task):
        r = task.result
        assert r.converged, r.reason
        assert r.cost == pytest.approx(BEST_KNOWN[task.name], abs=1e-3)
        reasons, _ = converged_reasons()
        assert r.reason in reasons

    def test_vertical_waypoints(self, vertical):
        # measured: |dx|, |dy| ~ 3e-4 m, |dtheta| ~ 1.9e-3 rad at n = 500; |z_1000| <= 3.5e-4
        z = vertical.result.z
        np.testing.assert_allclose(z[[0, 2, 4], N_WP], [3.0, 3.0, math.pi / 2], rtol=0, atol=0.05)
        np.testing.assert_allclose(z[[0, 2, 4], N_BENCH], 0.0, rtol=0, atol=0.05)
        np.testing.assert_allclose(z[[1, 3, 5], N_BENCH], 0.0, rtol=0, atol=0.05)

    def test_flip_waypoints(self, flip):
        # measured: errors <= 3.3e-4 at n = 500; <= 3.5e-3 (theta) and <= 1e-3 (velocities) at n = 1000
        z = flip.result.z
        np.testing.assert_allclose(z[[0, 2, 4], N_WP], [1.5, 3.0, math.pi], rtol=0, atol=0.05)
        np.testing.assert_allclose(z[[0, 2, 4], N_BENCH], [3.0, 0.0, 2 * math.pi], rtol=0, atol=0.05)
        np.testing.assert_allclose(z[[1, 3, 5], N_BENCH], 0.0, rtol=0, atol=0.05)
        # it really turns through the flip (theta passes pi around the waypoint, monotone-ish)
        assert z[4].max() > 2 * math.pi - 0.1 and z[4].min() > -0.5

    def test_result_gains_are_the_backward_pass_at_the_solution(self, task):
        # K, k are the gains of one backward pass around the returned (z, u): the same numbers as a
        # fresh pass of the problem there, and at a converged solution the feedforward k is ~ zero
        res = task.result
        fresh = ilqr.Problem(ilqr.QUADROTOR, task.cost, Z0).gains(res.z, res.u)
        np.testing.assert_allclose(res.K, fresh.K, rtol=1e-9, atol=1e-9 * np.abs(fresh.K).max())
        np.testing.assert_allclose(res.k, fresh.k, rtol=1e-6, atol=1e-9 * max(1.0, np.abs(fresh.k).max()))
        assert np.abs(res.k).max() < 1e-2


def _spec_json():
    with open(SPEC_FILE, encoding="utf-8") as fh:
        return json.load(fh)


class TestSpec:
    # (n, expected diagonal of Q_n, expected z_ref_n) from the task docstrings / the spec text
    VERTICAL = {
        0: ([0.1, 0.01, 0.1, 0.01, 0.1, 0.01], [0, 0, 0, 0, 0, 0]),
        250: ([0.1, 0.01, 0.1, 0.01, 0.1, 0.01], [0, 0, 0, 0, 0, 0]),
        500: ([1e5, 0, 1e5, 0, 1e5, 0], [3, 0, 3, 0, math.pi / 2, 0]),
        1000: ([1e4] * 6, [0, 0, 0, 0, 0, 0]),
    }
    FLIP = {
        0: ([0, 0.1, 0, 0.1, 1, 0.1], [0, 0, 0, 0, 0, 0]),
        250: ([0, 0.1, 0, 0.1, 1, 0.1], [0, 0, 0, 0, math.pi / 2, 0]),
        499: ([0, 0.1, 0, 0.1, 1, 0.1], [0, 0, 0, 0, 2 * math.pi * 499 / 1000, 0]),
        500: ([1e4, 0, 1e4, 0, 1e4, 0], [1.5, 0, 3, 0, math.pi, 0]),
        999: ([0, 0.1, 0, 0.1, 1, 0.1], [0, 0, 0, 0, 2 * math.pi * 999 / 1000, 0]),
        1000: ([1e4] * 6, [3, 0, 0, 0, 2 * math.pi, 0]),
    }

    @pytest.mark.parametrize("name", ["vertical", "flip"])
    def test_cost_from_spec_matches_the_task_description(self, name):
        cost = ilqr.cost_from_spec(name)
        expected = self.VERTICAL if name == "vertical" else self.FLIP
        assert cost.horizon_length == N_BENCH
        # behaviour, not storage: the expansion at z = 0, u = 0 gives 2 Q_n and q_n = -2 Q_n zref_n
        a = cost.quadratic_approximation(np.zeros((6, N_BENCH + 1)), np.zeros((2, N_BENCH)))
        for n, (q_diag, zref) in expected.items():
            np.testing.assert_allclose(a.Q[n], np.diag(q_diag), rtol=1e-14, atol=0)
            np.testing.assert_allclose(-a.q[n], np.diag(q_diag) @ np.array(zref, float), rtol=1e-12, atol=1e-12)
        for n in (0, 250, 500, 999):
            np.testing.assert_allclose(a.R[n], np.diag([0.1, 0.1]), rtol=1e-14)
            np.testing.assert_allclose(-a.r[n], 0.1 * np.array([2.943, 2.943]), rtol=1e-12)

    @pytest.mark.parametrize("name", ["vertical", "flip"])
    def test_cost_from_spec_matches_the_json(self, name):
        spec = _spec_json()
        assert spec["N"] == N_BENCH and spec["n_waypoint"] == N_WP
        pb = spec["problems"][name]
        cost = ilqr.cost_from_spec(name)
        a = cost.quadratic_approximation(np.zeros((6, N_BENCH + 1)), np.zeros((2, N_BENCH)))
        for n in (0, 250, 500, 1000):
            if n == N_WP:
                qd, zr = pb["Q_wp"], np.array(pb["z_wp"], float)
            elif n == N_BENCH:
                qd, zr = pb["Q_N"], np.array(pb["z_N"], float)
            else:
                qd = pb["Q_run"]
                zr = np.array(pb["zref_run"], float) + np.array([0, 0, 0, 0, pb["theta_ramp"] * n, 0])
            np.testing.assert_allclose(a.Q[n], np.diag(qd), rtol=1e-14)
            np.testing.assert_allclose(-a.q[n], np.diag(qd) @ zr, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(a.R[0], np.diag(pb["R"]), rtol=1e-14)
        np.testing.assert_allclose(-a.r[0], np.diag(pb["R"]) @ spec["model"]["u_hover"], rtol=1e-12)
        # the model constants of the spec are the quadrotor's
        mdl = spec["model"]
        assert (mdl["m"], mdl["I"], mdl["r"], mdl["g"], mdl["dt"]) == (
            quadrotor.MASS, quadrotor.INERTIA, quadrotor.LENGTH, quadrotor.GRAVITY, quadrotor.DELTA_T)
        np.testing.assert_allclose(mdl["u_hover"], quadrotor.U_HOVER, rtol=1e-12)

    def test_named_task_costs_are_the_spec_costs(self):
        rng = np.random.default_rng(11)
        z, u = rng.standard_normal((6, N_BENCH + 1)), rng.standard_normal((2, N_BENCH))
        assert ilqr.vertical_pose_cost().total(z, u) == ilqr.cost_from_spec("vertical").total(z, u)
        assert ilqr.flip_cost().total(z, u) == ilqr.cost_from_spec("flip").total(z, u)
        assert ilqr.load_spec() == _spec_json()

    def test_unknown_problem_raises(self):
        with pytest.raises(ValueError, match="bogus"):
            ilqr.cost_from_spec("bogus")

    def test_hover_guess(self):
        u = ilqr.hover_guess(7)
        assert u.shape == (2, 7)
        np.testing.assert_array_equal(u, np.tile(quadrotor.U_HOVER[:, None], (1, 7)))
        # "u_n = u_hover for all n (rollout stays at z=0)"
        np.testing.assert_allclose(quadrotor.rollout(Z0, ilqr.hover_guess(N_BENCH)), 0.0, atol=1e-10)


# ===========================================================================
# 6. policy and closed-loop simulation
# ===========================================================================
@pytest.mark.slow
class TestPolicy:
    def test_policy_on_the_trajectory_is_the_nominal_control(self, task):
        r = task.result
        for i in range(N_BENCH):
            np.testing.assert_allclose(r.policy(r.z[:, i], i), r.u[:, i], rtol=1e-14, atol=1e-14)

    def test_policy_is_affine_with_gain_K(self, vertical):
        r = vertical.result
        dz = np.array([0.01, -0.02, 0.03, 0.0, -0.01, 0.02])
        for i in (0, 321, 999):
            np.testing.assert_allclose(r.policy(r.z[:, i] + dz, i), r.u[:, i] + r.K[i] @ dz, rtol=1e-12)

    def test_undisturbed_simulation_reproduces_the_solution(self, task):
        r = task.result
        t, z, u = quadrotor.simulate(Z0, r.policy, N_BENCH)
        np.testing.assert_allclose(z, r.z, rtol=0, atol=1e-8)
        np.testing.assert_allclose(u, r.u, rtol=0, atol=1e-8)

    # Measured (seeds 0-3), final |position error| / |theta error| / speed, max position deviation:
    #   vertical: 0.109/0.082/0.067, 0.040/0.039/0.028, 0.019/0.035/0.026, 0.046/0.045/0.044; max dev 0.84-1.09 m
    #   flip:     0.131/0.043/0.010, 0.017/0.053/0.079, 0.037/0.019/0.006, 0.021/0.077/0.031; max dev 0.61-1.57 m
    #   waypoint (n = 500) position error <= 0.007 m for all of them.
    @pytest.mark.parametrize("seed", [0, 1, 2, 3])
    def test_disturbed_simulation_completes_the_task(self, task, seed):
        r = task.result
        t, z, u = quadrotor.simulate(Z0, r.policy, N_BENCH, disturbance=True, seed=seed)
        assert np.all(np.isfinite(z))
        assert np.abs(z - r.z).max() > 1e-3  # the pushes did happen
        wp, goal = (([3.0, 3.0, math.pi / 2], [0.0, 0.0, 0.0]) if task.name == "vertical"
                    else ([1.5, 3.0, math.pi], [3.0, 0.0, 2 * math.pi]))
        assert math.hypot(z[0, N_WP] - wp[0], z[2, N_WP] - wp[1]) < 0.1
        assert abs(z[4, N_WP] - wp[2]) < 0.1
        assert math.hypot(z[0, -1] - goal[0], z[2, -1] - goal[1]) < 0.5
        assert abs(z[4, -1] - goal[2]) < 0.3
        assert math.hypot(z[1, -1], z[3, -1]) < 0.5
        assert np.hypot(z[0] - r.z[0], z[2] - r.z[2]).max() < 2.5


# ===========================================================================
# 7. verbose output
# ===========================================================================
@pytest.mark.slow
def test_verbose_prints_header_and_one_row_per_iteration(vertical, capsys):
    result = solve(Z0, ilqr.hover_guess(N_BENCH), vertical.cost, verbose=True)
    out = capsys.readouterr().out
    # verbose does not change the computation
    assert result.costs == vertical.result.costs
    np.testing.assert_array_equal(result.u, vertical.result.u)
    lines = [line for line in out.splitlines() if line.strip()]
    header = lines[0].lower()
    assert "iter" in header and "cost" in header
    rows = [line.split() for line in lines[1:] if re.match(r"^\s*\d+\s", line)]
    assert [int(row[0]) for row in rows] == [record.iteration for record in result.history]  # a row a record
    assert rows[-1][0] in (str(result.iterations), str(result.iterations - 1))  # the last pass may take no step
    # every accepted cost is printed in its row
    accepted = [row for row in rows if "rejected" not in row]
    assert len(accepted) == len(result.costs) - 1
    for row, J in zip(accepted, result.costs[1:]):
        assert float(row[1]) == pytest.approx(J, abs=1e-6, rel=1e-12)
    assert str(result.iterations) in lines[-1] and result.reason in out
    assert f"{result.costs[0]:.6f}" in lines[-1]  # the initial cost, in the summary line
    assert np.all(np.diff(result.costs) <= 0)


def test_verbose_false_prints_nothing(capsys):
    solve(Z0, ilqr.hover_guess(50), short_task(50))
    assert capsys.readouterr().out == ""


def test_verbose_run_with_rejected_steps(capsys):
    """A model that returns NaN for large thrusts forces rejected line searches."""
    N = 100

    def step(z, u):
        return np.full(6, np.nan) if np.abs(u).max() > 6.0 else quadrotor.step(z, u)

    result = solve(Z0, ilqr.hover_guess(N), short_task(N), model=ilqr.Model(step, quadrotor.get_linearization),
                        verbose=True)
    out = capsys.readouterr().out
    assert "cost" in out.splitlines()[0].lower()
    assert f"{result.costs[0]:.6f}" in out and f"{result.cost:.6f}" in out
    assert np.all(np.diff(result.costs) <= 0)


# ===========================================================================
# 8. no silent NaN; input validation
# ===========================================================================
def _check_finite_result(result, cost, step):
    for arr in (result.z, result.u, result.K, result.k):
        assert np.all(np.isfinite(arr))
    assert math.isfinite(result.cost) and all(math.isfinite(c) for c in result.costs)
    assert result.cost == pytest.approx(cost.total(result.z, result.u), rel=1e-12)
    z = [result.z[:, 0]]
    for i in range(result.u.shape[1]):
        z.append(step(z[-1], result.u[:, i]))
    np.testing.assert_allclose(result.z, np.column_stack(z), rtol=0, atol=1e-12)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_model_returning_nan_for_large_controls(bad):
    N = 100
    limit = 6.0  # the unconstrained optimum of the short task needs more (measured max |u| ~ 7.8)

    def step(z, u):
        return np.full(6, bad) if np.abs(u).max() > limit else quadrotor.step(z, u)

    cost = short_task(N)
    free = solve(Z0, ilqr.hover_guess(N), cost)
    assert np.abs(free.u).max() > limit  # the limit matters
    try:
        result = solve(Z0, ilqr.hover_guess(N), cost, model=ilqr.Model(step, quadrotor.get_linearization))
    except ValueError:
        return
    _check_finite_result(result, cost, step)
    assert np.abs(result.u).max() <= limit
    assert result.cost >= free.cost - 1e-9
    assert np.all(np.diff(result.costs) <= 0)


def test_model_with_nan_jacobian_does_not_return_nan_gains():
    """A Jacobian with a NaN entry must not end in a result with NaN gains
    (currently: reason "regularization above 1e10", K and k NaN, so
    ``result.policy`` returns NaN)."""
    N = 50

    def linearize(z, u):
        A, B = quadrotor.get_linearization(z, u)
        A = A.copy()
        A[5, 0, 0] = np.nan
        return A, B

    cost = short_task(N)
    try:
        result = solve(Z0, ilqr.hover_guess(N), cost, model=ilqr.Model(quadrotor.step, linearize))
    except ValueError:
        return
    _check_finite_result(result, cost, quadrotor.step)


@pytest.mark.parametrize(
    "u_value, model",
    [
        (1e308, None),  # the thrust overflows in the first step (raises)
        # the states stay finite (~1e200) but J overflows to inf: currently the
        # backward pass then overflows (RuntimeWarning; without filterwarnings=error
        # solve returns cost=inf with NaN gains)
        (1e200, None),
        (0.0, ilqr.linear_model(10.0 * np.eye(6), np.ones((6, 2)))),  # unstable: 10^400
    ],
    ids=["thrust-overflow", "cost-overflow", "unstable-linear"],
)
def test_overflowing_initial_guess_raises(u_value, model):
    N = 400
    cost = ilqr.QuadraticCost(np.zeros(6), np.eye(6), quadrotor.U_HOVER, 0.1 * np.eye(2))
    kwargs = {} if model is None else {"model": model}
    with pytest.raises(ValueError, match="u_init"):
        solve(np.ones(6), np.full((2, N), u_value), cost, **kwargs)


_GOOD = dict(z0=np.zeros(6), u_init=ilqr.hover_guess(20))


@pytest.mark.parametrize(
    "override, name",
    [
        (dict(z0=np.zeros(5)), "z0"),
        (dict(z0=np.zeros((6, 1))), "z0"),
        (dict(z0=np.array([0, 0, np.nan, 0, 0, 0])), "z0"),
        (dict(u_init=np.zeros((3, 20))), "u_init"),
        (dict(u_init=np.zeros(20)), "u_init"),
        (dict(u_init=np.zeros((2, 0))), "u_init"),
        (dict(u_init=np.where(np.arange(20) == 7, np.nan, 2.943) * np.ones((2, 1))), "u_init"),
        (dict(u_init=np.full((2, 20), np.inf)), "u_init"),
        (dict(cost="quadratic"), "cost"),
        (dict(cost=None), "cost"),
        (dict(cost=lambda z, u: 0.0), "cost"),
        (dict(tolerance=0.0), "tolerance"),
        (dict(tolerance=-1e-8), "tolerance"),
        (dict(tolerance=np.nan), "tolerance"),
        (dict(max_iterations=-1), "max_iterations"),
        (dict(max_iterations=2.5), "max_iterations"),
    ],
)
def test_bad_solve_arguments_raise_naming_the_argument(override, name):
    args = dict(_GOOD, cost=short_task(20))
    args.update(override)
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        solve(**args)


def test_solve_rejects_a_cost_for_another_horizon():
    with pytest.raises(ValueError, match="horizon_length"):
        solve(np.zeros(6), ilqr.hover_guess(21), short_task(20))


def test_solve_does_not_modify_its_inputs():
    rng = np.random.default_rng(12)
    z0 = 0.1 * rng.standard_normal(6)
    u_init = ilqr.hover_guess(40) + 0.1 * rng.standard_normal((2, 40))
    z0_copy, u_copy = z0.copy(), u_init.copy()
    solve(z0, u_init, short_task(40), max_iterations=3)
    np.testing.assert_array_equal(z0, z0_copy)
    np.testing.assert_array_equal(u_init, u_copy)


# ===========================================================================
# 10. stopping reasons
# ===========================================================================
def test_docstring_lists_the_stopping_reasons():
    converged, all_reasons = converged_reasons()
    assert {"cost change below tolerance", "expected reduction below tolerance"} <= converged
    assert "maximum iterations reached" in all_reasons - converged
    assert "regularization above 1e10" in all_reasons - converged


def test_max_iterations_one_does_not_converge():
    N = 100
    result = solve(Z0, ilqr.hover_guess(N), short_task(N), max_iterations=1)
    assert result.converged is False
    assert result.reason == "maximum iterations reached"
    assert result.iterations == 1
    assert len(result.costs) == 2 and result.costs[1] < result.costs[0]
    assert result.cost == result.costs[-1]


def test_converged_flag_matches_the_reason():
    """``converged`` is True exactly for the reasons the docstring calls converged,
    including "cost change below tolerance" (reached here through a model whose
    step is NaN above 6 N of thrust, so that line searches backtrack)."""
    converged, all_reasons = converged_reasons()
    N = 100
    cost = short_task(N)

    def step(z, u):
        return np.full(6, np.nan) if np.abs(u).max() > 6.0 else quadrotor.step(z, u)

    results = [solve(Z0, ilqr.hover_guess(N), cost, model=ilqr.Model(step, quadrotor.get_linearization))]
    results += [solve(Z0, ilqr.hover_guess(N), cost, tolerance=tol, max_iterations=it)
                for tol, it in ((1e-2, 500), (1e-12, 500), (1e-10, 3))]
    seen = set()
    for r in results:
        assert r.reason in all_reasons
        assert r.converged == (r.reason in converged), r.reason
        seen.add(r.reason)
    assert {"cost change below tolerance", "expected reduction below tolerance", "maximum iterations reached"} <= seen


def test_converged_reason_is_a_converged_reason():
    N = 100
    cost = short_task(N)
    result = solve(Z0, ilqr.hover_guess(N), cost)
    converged, _ = converged_reasons()
    assert result.converged is True
    assert result.reason in converged
    assert result.iterations < 500
    # a looser tolerance stops earlier, at a cost no better
    loose = solve(Z0, ilqr.hover_guess(N), cost, tolerance=1e-3)
    assert loose.converged and loose.reason in converged
    assert loose.iterations <= result.iterations
    assert loose.cost >= result.cost - 1e-9


# ===========================================================================
# 9. the callback: every iteration's record, and a way to stop
# ===========================================================================
@pytest.mark.parametrize("method", ["ilqr", "sqp"])
def test_the_callback_sees_every_record_and_can_stop_the_run(method):
    cost = short_task(80)
    seen = []
    full = ilqr.solve(Z0, cost=cost, method=method, callback=seen.append)
    assert full.converged and seen == full.history  # once per iteration, the record of the history
    def raise_at_2(record):
        if record.iteration == 2:
            raise StopIteration

    for stop in (lambda record: record.iteration == 2, raise_at_2):
        stopped = ilqr.solve(Z0, cost=cost, method=method, callback=stop)
        assert stopped.reason == ilqr.STOPPED and not stopped.converged
        assert stopped.history == full.history[:2]
        assert np.isfinite(stopped.cost) and stopped.z.shape == full.z.shape  # a usable result all the same
    with pytest.raises(TypeError, match="callback"):
        ilqr.solve(Z0, cost=cost, method=method, callback="print")


def test_verbose_is_the_table_callback(capsys):
    cost = short_task(80)
    lines = []
    quiet = ilqr.solve(Z0, cost=cost, callback=ilqr.IterationTable(lines.append))
    loud = ilqr.solve(Z0, cost=cost, verbose=True)
    out = capsys.readouterr().out.splitlines()
    assert out[:-1] == lines and quiet.history == loud.history  # the same table; the summary line besides


# ===========================================================================
# 11. the line search: the step sizes it tries, and only descent accepted
# ===========================================================================
#: The module docstring's schedule, written out: alpha = 1, 1/2, ... while alpha >= 0.01.
SCHEDULE = [1.0, 1 / 2, 1 / 4, 1 / 8, 1 / 16, 1 / 32, 1 / 64]


class RecordingProblem(ilqr.Problem):
    """An ``ilqr.Problem`` that notes the step size of every line-search rollout (those with gains)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.alphas = []

    def rollout(self, u, K=None, k=None, alpha=1.0, z=None):
        if K is not None:
            self.alphas.append(alpha)
        return super().rollout(u, K, k, alpha, z)


def line_searches(alphas):
    """The step sizes tried, split into one list per line search (each starts at alpha = 1)."""
    searches = []
    for alpha in alphas:
        if alpha == 1.0:
            searches.append([])
        searches[-1].append(alpha)
    return searches


def scalar_problem(B_model, b_true, r=1e-6, problem=ilqr.Problem):
    """One step of ``z+ = z + b_true u`` from ``z0 = 1``, ``J = z0^2 + u'R u + z1^2`` (``R = r I``), for a
    model whose Jacobian ``dz+/du`` claims ``B_model`` (1, m) instead: its Newton step is misled."""
    b_true, B_model = np.atleast_2d(b_true).astype(float), np.atleast_2d(B_model).astype(float)
    m = B_model.shape[1]

    def step(z, u):
        return z + b_true @ u

    def linearize(z, u):
        N = z.shape[1]
        return np.ones((N, 1, 1)), np.broadcast_to(B_model, (N, 1, m)).copy()

    cost = ilqr.QuadraticCost(np.zeros(1), np.eye(1), np.zeros(m), r * np.eye(m))
    return problem(ilqr.Model(step, linearize), cost, np.ones(1), horizon_length=1)


@pytest.mark.parametrize("scale, lowering", [(100, [1 / 64]), (1000, [])], ids=["only-1/64-descends", "none-descends"])
def test_the_line_search_tries_1_to_1_64_and_nothing_below_0_01(scale, lowering):
    # z+ = z + u, but the model claims dz+/du = 1/scale: its step k is ~scale times too long, and
    # J(alpha) = 1 + r (alpha k)^2 + (1 + alpha k)^2 falls only for alpha k in (-2, 0), alpha < ~2/scale
    r = 1e-6
    problem = scalar_problem(1.0 / scale, 1.0, r, problem=RecordingProblem)
    k = -(1.0 / scale) / (r + (1.0 / scale) ** 2)  # the model's minimizer of r u^2 + (1 + u/scale)^2

    def J(alpha):
        return 1.0 + r * (alpha * k) ** 2 + (1.0 + alpha * k) ** 2

    assert [a for a in SCHEDULE if J(a) < J(0.0)] == lowering  # the problem is what the test says
    assert ilqr.ALPHA_MIN == 0.01
    result = ilqr.iterative_lqr(problem, np.zeros((1, 1)), max_iterations=1)
    assert problem.alphas == SCHEDULE  # 1, 1/2, ..., 1/64: halving from 1, nothing under 0.01
    first = result.history[0]
    if lowering:  # the first step size of the schedule that lowers J is taken
        assert first.alpha == 1 / 64
        assert result.costs == [2.0, pytest.approx(J(1 / 64), rel=1e-12)]
        np.testing.assert_allclose(result.u, [[k / 64]], rtol=1e-12)
    else:  # none does: the step is rejected and the controls stay
        assert first.alpha == 0.0 and result.costs == [2.0] and result.u.tolist() == [[0.0]]


def test_every_line_search_of_a_run_is_a_prefix_of_the_schedule():
    # a model that is NaN above 6 N of thrust: the line searches backtrack, some to the end
    N = 100

    def step(z, u):
        return np.full(6, np.nan) if np.abs(u).max() > 6.0 else quadrotor.step(z, u)

    problem = RecordingProblem(ilqr.Model(step, quadrotor.get_linearization), short_task(N), Z0)
    result = ilqr.iterative_lqr(problem, ilqr.hover_guess(N))
    searches = line_searches(problem.alphas)
    assert len(searches) == len(result.history)  # one line search a record
    assert min(problem.alphas) == 1 / 64
    for tried, record in zip(searches, result.history):
        if record.alpha == 0.0:  # rejected: every step size of the schedule was tried
            assert tried == SCHEDULE
        else:  # accepted: the schedule up to the step taken
            assert tried == SCHEDULE[: len(tried)] and tried[-1] == record.alpha
    alphas = {record.alpha for record in result.history}
    assert 0.0 in alphas and 1 / 64 in alphas  # both ends of the schedule were reached


@pytest.mark.parametrize(
    "B_model, b_true",
    [(-1.0, 1.0), ([[0.0, 1.0]], [[1.0, 0.0]])],
    ids=["wrong-sign", "wrong-input"],  # every step raises J: by ~ the predicted decrease / by r alpha^2 only
)
def test_a_step_that_raises_the_cost_is_never_accepted(B_model, b_true):
    # wrong-sign: the model's descent is the true ascent, J(alpha) = 1 + r a^2 + (1 + a)^2 > 2;
    # wrong-input: the step moves only the control the state ignores, J rises by its weight r u^2 alone
    problem = scalar_problem(B_model, b_true)
    m = problem.m
    result = ilqr.iterative_lqr(problem, np.zeros((m, 1)))
    assert result.reason == "regularization above 1e10" and not result.converged
    assert result.costs == [2.0] and result.cost == 2.0  # J at the guess: z0^2 + z1^2 = 1 + 1
    np.testing.assert_array_equal(result.u, np.zeros((m, 1)))
    assert len(result.history) > 1 and all(record.alpha == 0.0 for record in result.history)
    assert all(record.cost == 2.0 for record in result.history)


@pytest.mark.parametrize("case", ["nan-above-6N", "bounded", "free"])
def test_accepted_costs_decrease_strictly_from_iteration_to_iteration(case):
    N = 100
    cost = short_task(N)

    def step(z, u):
        return np.full(6, np.nan) if np.abs(u).max() > 6.0 else quadrotor.step(z, u)

    kwargs = {"nan-above-6N": dict(model=ilqr.Model(step, quadrotor.get_linearization)),
              "bounded": dict(u_min=1.0, u_max=4.0), "free": {}}[case]
    result = solve(Z0, ilqr.hover_guess(N), cost, **kwargs)
    costs = np.asarray(result.costs)
    assert len(costs) >= 3 and np.all(np.diff(costs) < 0)  # every accepted step lowered J
    J = costs[0]
    for record in result.history:  # J of each iteration: lower after a step, the same after a rejection
        if record.alpha > 0:
            assert record.cost < J and record.actual == pytest.approx(J - record.cost, rel=1e-12)
            assert record.actual > 0 and record.actual >= ilqr.ACCEPT * record.expected
        else:
            assert record.cost == J
        J = record.cost
    assert J == result.cost == pytest.approx(reference_cost(quadrotor.rollout(Z0, result.u), result.u, cost.z_ref,
                                                            cost.Q, cost.u_ref, cost.R), rel=1e-12)
