"""Benchmark: our iLQR against CasADi + IPOPT on the problems of ocp_spec.json.

Run from the repository root (CasADi is a benchmark-only dependency):

    pip install -r benchmarks/requirements.txt
    python benchmarks/benchmark.py [--runs 5] [--bounds]

All solvers get the identical problem: the Euler model, the cost of
``ilqr.cost_from_spec`` (no factor 1/2), ``z0 = 0``.  Ours is called with
the hover guess and default options (it builds its state guess through the
waypoints itself, ``ilqr.state_guess``); IPOPT runs twice, from the hover
guess and from that same state guess.  Every J is the cost of a rollout of
the returned controls.  Timed runs are interleaved after one warm-up each;
the table gives medians, min-max, the ratio to the faster IPOPT start measured
in the same run, and the gap to the best J found.  ``--bounds`` solves with ``0 <= u <= 10`` N.
Also times the DARE against ``scipy.linalg.solve_discrete_are`` (50
interleaved samples of 20 back-to-back calls each, median per call) and a
10 s closed-loop ``simulate`` with the iLQR policy.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import scipy.linalg

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import ilqr  # noqa: E402
import lqr  # noqa: E402
import quadrotor  # noqa: E402


def casadi_solver(name, spec, u_min=None, u_max=None, state_guess=False):
    """Multiple-shooting NLP of problem ``name`` for IPOPT (exact Hessian); returns ``solve()``.

    ``state_guess=True`` starts IPOPT from the states of ``ilqr.state_guess``
    (through the waypoints), the guess our SQP builds for itself; else from
    the hover guess (z = 0).
    """
    import casadi as ca

    cost = ilqr.cost_from_spec(name, spec)
    N = spec["N"]
    zr, Q, ur, R = cost.expanded(N)
    q_diag = np.einsum("nii->in", Q)  # (6, N+1); all weights of the spec are diagonal
    r_diag = np.einsum("nii->in", R)
    m, I, r, g, dt = (quadrotor.MASS, quadrotor.INERTIA, quadrotor.LENGTH, quadrotor.GRAVITY, quadrotor.DELTA_T)
    z, u = ca.SX.sym("z", 6), ca.SX.sym("u", 2)
    f = ca.vertcat(z[1], -(u[0] + u[1]) * ca.sin(z[4]) / m, z[3], (u[0] + u[1]) * ca.cos(z[4]) / m - g,
                   z[5], r * (u[0] - u[1]) / I)
    step = ca.Function("step", [z, u], [z + dt * f]).map(N)
    Z, U = ca.SX.sym("Z", 6, N + 1), ca.SX.sym("U", 2, N)
    J = ca.sum1(ca.sum2(q_diag * (Z - zr.T) ** 2)) + ca.sum1(ca.sum2(r_diag * (U - ur.T) ** 2))
    gaps = ca.vertcat(Z[:, 0], ca.vec(step(Z[:, :N], U) - Z[:, 1:]))
    x = ca.vertcat(ca.vec(Z), ca.vec(U))
    nlp = ca.nlpsol("ocp", "ipopt", {"x": x, "f": J, "g": gaps},
                    {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes"})
    lbx = np.full(x.shape[0], -np.inf)
    ubx = np.full(x.shape[0], np.inf)
    nz = 6 * (N + 1)
    if u_min is not None:
        lbx[nz:] = u_min
        ubx[nz:] = u_max
    z_guess = ilqr.state_guess(cost, np.zeros(6), N) if state_guess else np.zeros((6, N + 1))
    x0 = np.concatenate([z_guess.T.ravel(), np.tile(quadrotor.U_HOVER, N)])

    def solve():
        sol = nlp(x0=x0, lbg=0, ubg=0, lbx=lbx, ubx=ubx)
        stats = nlp.stats()
        xs = np.asarray(sol["x"]).ravel()
        u_opt = xs[nz:].reshape(N, 2).T
        # judge every solver by the same rollout of its controls
        z_roll = quadrotor.rollout(np.zeros(6), u_opt)
        return cost.total(z_roll, u_opt), stats["iter_count"], stats["success"]

    return solve


def ilqr_solver(name, spec, u_min=None, u_max=None, method="auto"):
    """Our ``ilqr.solve`` from the hover guess (default options unless ``method`` is given)."""
    cost = ilqr.cost_from_spec(name, spec)
    guess = ilqr.hover_guess(spec["N"])

    def solve():
        res = ilqr.solve(np.zeros(6), guess, cost, u_min=u_min, u_max=u_max, method=method)
        return cost.total(quadrotor.rollout(np.zeros(6), res.u), res.u), res.iterations, res.converged

    return solve


def timed(fn):
    start = time.perf_counter()
    out = fn()
    return time.perf_counter() - start, out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--bounds", action="store_true", help="solve with 0 <= u <= 10 N")
    parser.add_argument("--problems", nargs="+", default=["vertical", "flip"])
    args = parser.parse_args()
    spec = ilqr.load_spec()
    bounds = (0.0, 10.0) if args.bounds else (None, None)
    print(f"problems of ocp_spec.json, N = {spec['N']}, z0 = 0, hover guess, bounds = {bounds}, "
          f"{args.runs} timed runs each after a warm-up, interleaved")
    header = (f"{'problem':<9} {'solver':<22} {'iters':>5} {'J':>12} {'gap to best':>11} {'median s':>9} "
              f"{'min-max s':>15} {'ratio':>6}")
    print(header)
    print("ratio: median time over the median of the faster CasADi+IPOPT start, same run")
    for name in args.problems:
        solvers = {"ilqr.solve (default)": ilqr_solver(name, spec, *bounds)}
        if not args.bounds:
            solvers["ilqr.solve method=ilqr"] = ilqr_solver(name, spec, method="ilqr")
        try:
            solvers["ipopt, hover guess"] = casadi_solver(name, spec, *bounds)
            solvers["ipopt, state guess"] = casadi_solver(name, spec, *bounds, state_guess=True)
        except ImportError:
            print("(casadi not installed: pip install -r benchmarks/requirements.txt)")
        times = {k: [] for k in solvers}
        results = {}
        for key, fn in solvers.items():
            results[key] = fn()  # warm-up
        for _ in range(args.runs):
            for key, fn in solvers.items():
                dt, results[key] = timed(fn)
                times[key].append(dt)
        best = min(res[0] for res in results.values())
        ipopt = [statistics.median(times[k]) for k in times if k.startswith("ipopt")]
        ref = min(ipopt) if ipopt else float("nan")
        for key in solvers:
            J, iters, ok = results[key]
            med = statistics.median(times[key])
            flag = "" if ok else " (not converged)"
            print(f"{name:<9} {key:<22} {iters:>5} {J:12.6f} {(J - best) / best:11.1e} {med:9.3f} "
                  f"{min(times[key]):7.3f}-{max(times[key]):<7.3f} {med / ref:6.2f}{flag}")

    A, B = quadrotor.get_linearization(np.zeros(6), quadrotor.U_HOVER)
    Q, R = np.eye(6), np.eye(2)
    ours, ref = [], []
    batch = 20  # calls per timed sample: a single call (~0.3 ms) is too close to the timer's resolution
    for _ in range(50):
        ours.append(timed(lambda: [lqr.infinite_horizon_lqr(A, B, Q, R) for _ in range(batch)])[0] / batch)
        ref.append(timed(lambda: [scipy.linalg.solve_discrete_are(A, B, Q, R) for _ in range(batch)])[0] / batch)
    K, P = lqr.infinite_horizon_lqr(A, B, Q, R)
    Ps = scipy.linalg.solve_discrete_are(A, B, Q, R)
    Ks = -np.linalg.solve(R + B.T @ Ps @ B, B.T @ Ps @ A)
    print(f"DARE at hover, Q = I, R = I: ours {statistics.median(ours) * 1e3:.3f} ms, scipy "
          f"{statistics.median(ref) * 1e3:.3f} ms, ratio {statistics.median(ours) / statistics.median(ref):.2f}, "
          f"K relative difference {np.abs(K - Ks).max() / np.abs(Ks).max():.1e}")

    res = ilqr.solve(np.zeros(6), ilqr.hover_guess(spec["N"]), ilqr.flip_cost())
    sims = [timed(lambda: quadrotor.simulate(np.zeros(6), res.policy, spec["N"]))[0] for _ in range(5 * args.runs)]
    print(f"closed-loop simulate, 10 s with the flip policy: median {statistics.median(sims) * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
