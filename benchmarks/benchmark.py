"""Benchmark: ``ilqr.solve`` against CasADi + IPOPT, the same problems and constraints, in the same run.

Run from the repository root (CasADi is a benchmark-only dependency)::

    pip install -r benchmarks/requirements.txt
    python benchmarks/benchmark.py                 # everything (about 15 minutes)
    python benchmarks/benchmark.py --quick         # spec problems only, 3 runs
    python benchmarks/benchmark.py --json docs/benchmark.json
    python benchmarks/benchmark.py --check docs/benchmark.json   # ours only: the same iterations and J?

Every solver gets the identical problem: the Euler model, the cost of the
task (no factor 1/2), ``z0 = 0``, and the same constraints (``0 <= u <= 10`` N,
the ground ``y >= 0`` at steps 1..N).  Ours is called with the hover guess
and default options.  IPOPT (multiple shooting, exact Hessian, MUMPS) gets
its best setup: four variants, each timed, and the ratio is taken against
the fastest of them that converged to the best J any of them reached (within 1e-6
relative; a variant stopping at a worse local optimum is no fair peer, its ratio
is reported too):

* start: the hover guess (z = 0, u = hover) or the best state guess we could
  build (positions and theta piecewise linear in time through z0, the
  waypoint and the final state, velocities their forward differences, the
  last velocity 0, controls at hover);
* barrier update: IPOPT's default monotone rule or ``mu_strategy=adaptive``.

Every J is the cost of a rollout of the returned controls; for constrained
problems the rollout's worst ground violation and the controls' worst bound
violation are reported too.  Timed runs are interleaved after one warm-up
(the stretched flips, seconds to minutes each: one run, no warm-up); the
tables give medians.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import ilqr  # noqa: E402
import quadrotor  # noqa: E402
from benchmarks.robustness import git_commit  # noqa: E402  (the study's record of the commit)
from planar_quadrotor import tasks  # noqa: E402

INF = np.inf
GROUND = tasks.GROUND  # y >= 0
CONSTRAINTS = {
    "free": {},
    "0<=u<=10": {"u_min": 0.0, "u_max": 10.0},
    "0<=u<=10, y>=0": {"u_min": 0.0, "u_max": 10.0, "z_min": GROUND},
}


# ---------------------------------------------------------------------------
# problems
# ---------------------------------------------------------------------------
def waypoint_cost(z_wp, z_end, N):
    """A task with the flip's weights: ``z_wp`` at N/2, ``z_end`` at N, theta's reference ramped to z_end's."""
    pb = tasks.load_spec()["problems"]["flip"]
    n_wp = N // 2
    z_ref = np.zeros((6, N + 1))
    z_ref[4] = np.linspace(0.0, z_end[4], N + 1)
    z_ref[:, n_wp], z_ref[:, N] = z_wp, z_end
    Q = np.tile(np.diag(pb["Q_run"]), (N + 1, 1, 1))
    Q[n_wp], Q[N] = np.diag(pb["Q_wp"]), np.diag(pb["Q_N"])
    return ilqr.QuadraticCost(z_ref, Q, quadrotor.U_HOVER, np.diag(pb["R"]))


def stretched_flip(N):
    """The flip stretched to N steps: waypoint weight at N/2, final weight at N, theta ramped 0..2 pi."""
    return waypoint_cost([1.5, 0, 3, 0, np.pi, 0], [3, 0, 0, 0, 2 * np.pi, 0], N)


def random_tasks(count, seed=0, N=1000):
    """Random waypoint and final poses with the flip's weights (positions above the ground)."""
    rng = np.random.default_rng(seed)
    out = []
    for j in range(count):
        wp = [rng.uniform(-3, 3), 0, rng.uniform(0.5, 4), 0, rng.uniform(-np.pi, np.pi), 0]
        end = [rng.uniform(-3, 3), 0, rng.uniform(0, 2), 0, rng.choice([0.0, 2 * np.pi, -2 * np.pi]), 0]
        out.append((f"random {j}", waypoint_cost(wp, end, N)))
    return out


def best_state_guess(cost, N):
    """Positions and theta linear through the knots, velocities forward differences, the last one 0."""
    Z = ilqr.state_guess(cost, np.zeros(6), N)
    Z[1::2, -1] = 0.0
    return Z


# ---------------------------------------------------------------------------
# solvers
# ---------------------------------------------------------------------------
def rollout_report(cost, u, constraints):
    """J of the rollout of ``u``, and the worst violation of the constraints by ``u`` and the rollout."""
    z = quadrotor.rollout(np.zeros(6), u)
    worst = 0.0
    if "u_min" in constraints:
        worst = max(worst, float(np.max(constraints["u_min"] - u)), float(np.max(u - constraints["u_max"])))
    if "z_min" in constraints:
        worst = max(worst, float(np.max(-z[2, 1:])))
    return cost.total(z, u), max(worst, 0.0)


def ours(cost, N, constraints):
    guess = ilqr.hover_guess(N)

    def solve():
        res = ilqr.solve(np.zeros(6), guess, cost, **constraints)
        J, violation = rollout_report(cost, res.u, constraints)
        return J, res.iterations, res.converged, violation

    return solve


def ipopt_variants(cost, N, constraints):
    """``{label: solve()}`` for IPOPT's starts and barrier rules on one NLP."""
    import casadi as ca

    zr, Q, ur, R = cost.expanded(N)
    q_diag, r_diag = np.einsum("nii->in", Q), np.einsum("nii->in", R)
    m, I, r, g, dt = quadrotor.MASS, quadrotor.INERTIA, quadrotor.LENGTH, quadrotor.GRAVITY, quadrotor.DELTA_T
    z, u = ca.SX.sym("z", 6), ca.SX.sym("u", 2)
    f = ca.vertcat(z[1], -(u[0] + u[1]) * ca.sin(z[4]) / m, z[3], (u[0] + u[1]) * ca.cos(z[4]) / m - g,
                   z[5], r * (u[0] - u[1]) / I)
    step = ca.Function("step", [z, u], [z + dt * f]).map(N)
    Z, U = ca.SX.sym("Z", 6, N + 1), ca.SX.sym("U", 2, N)
    J = ca.sum1(ca.sum2(q_diag * (Z - zr.T) ** 2)) + ca.sum1(ca.sum2(r_diag * (U - ur.T) ** 2))
    gaps = ca.vertcat(Z[:, 0], ca.vec(step(Z[:, :N], U) - Z[:, 1:]))
    x = ca.vertcat(ca.vec(Z), ca.vec(U))
    nz = 6 * (N + 1)
    lbx, ubx = np.full(x.shape[0], -INF), np.full(x.shape[0], INF)
    if "u_min" in constraints:
        lbx[nz:], ubx[nz:] = constraints["u_min"], constraints["u_max"]
    if "z_min" in constraints:
        lbx[6:nz] = np.tile(constraints["z_min"], N)
    starts = {"hover": np.zeros((6, N + 1)), "state": best_state_guess(cost, N)}
    variants = {}
    for rule in ("monotone", "adaptive"):
        nlp = ca.nlpsol("ocp", "ipopt", {"x": x, "f": J, "g": gaps},
                        {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes", "ipopt.mu_strategy": rule,
                         "ipopt.max_iter": 3000})
        for start, z_guess in starts.items():
            x0 = np.concatenate([z_guess.T.ravel(), np.tile(quadrotor.U_HOVER, N)])

            def solve(nlp=nlp, x0=x0):
                sol = nlp(x0=x0, lbg=0, ubg=0, lbx=lbx, ubx=ubx)
                stats = nlp.stats()
                u_opt = np.asarray(sol["x"]).ravel()[nz:].reshape(N, 2).T
                Jr, violation = rollout_report(cost, u_opt, constraints)
                return Jr, stats["iter_count"], bool(stats["success"]), violation

            variants[f"ipopt {start}, {rule}"] = solve
    return variants


def race(cost, N, constraints, runs, warmup=True):
    """Interleaved timing of ours and the IPOPT variants; returns ``{label: (J, iters, ok, viol, median s)}``.
    Without ``warmup`` (the long stretched solves) the first run is the timed one."""
    solvers = {"ours": ours(cost, N, constraints)}
    solvers.update(ipopt_variants(cost, N, constraints))
    results, times = {}, {k: [] for k in solvers}
    for key, fn in solvers.items():
        if warmup:
            results[key] = fn()
    for _ in range(runs):
        for key, fn in solvers.items():
            started = time.perf_counter()
            results[key] = fn()
            times[key].append(time.perf_counter() - started)
    return {k: results[k] + (statistics.median(times[k]),) for k in solvers}


SAME_J = 1e-6  # relative: IPOPT variants within this of the best IPOPT J reached the same optimum


def verdict(rows):
    """The fair peer and our ratio to it, the fastest converged IPOPT variant and our ratio to that,
    and our J against the best converged IPOPT J.

    The fair peer is the fastest IPOPT variant that converged to the best J any IPOPT variant
    reached (within ``SAME_J`` relative): a variant stopping at a worse local optimum is not a
    fair comparison, however fast.  Returns ``(fair, ratio, fastest_any, ratio_any, gap)``.
    """
    peers = {k: v for k, v in rows.items() if k != "ours" and v[2]}
    ours_row = rows["ours"]
    if not peers:
        return None, float("nan"), None, float("nan"), float("nan")
    best_J = min(v[0] for v in peers.values())
    optimal = {k: v for k, v in peers.items() if v[0] <= best_J + SAME_J * abs(best_J)}
    fair = min(optimal, key=lambda k: optimal[k][4])
    fastest_any = min(peers, key=lambda k: peers[k][4])
    gap = (ours_row[0] - best_J) / abs(best_J)
    return fair, ours_row[4] / peers[fair][4], fastest_any, ours_row[4] / peers[fastest_any][4], gap


def print_race(name, label, rows):
    fair, ratio, fastest_any, ratio_any, gap = verdict(rows)
    for key, (J, iters, ok, viol, med) in rows.items():
        mark = " <- fair peer" if key == fair else ""
        if key == fastest_any and key != fair:
            mark = " <- fastest converged (worse J)"
        print(f"{name:16s} {label:15s} {key:26s} {iters:5d} {J:14.6f} {viol:8.1e} {med:8.3f}"
              f"{'' if ok else ' (not converged)'}{mark}")
    print(f"{'':16s} {label:15s} ratio {ratio:.2f} to the fair peer ({ratio_any:.2f} to the fastest converged), "
          f"J gap to IPOPT's best {gap:+.1e}")
    return {"rows": {k: dict(zip(("J", "iterations", "converged", "violation", "median_s"), v))
                     for k, v in rows.items()},
            "fastest_peer": fair, "ratio": ratio, "fastest_converged": fastest_any,
            "ratio_fastest_converged": ratio_any, "J_gap": gap}


def extras(runs):
    """The DARE at hover against ``scipy.linalg.solve_discrete_are`` and a 10 s closed-loop ``simulate``."""
    import scipy.linalg

    import lqr

    def timed(fn):
        start = time.perf_counter()
        fn()
        return time.perf_counter() - start

    A, B = quadrotor.get_linearization(np.zeros(6), quadrotor.U_HOVER)
    Q, R = np.eye(6), np.eye(2)
    batch = 20  # calls per timed sample: one call is too close to the timer's resolution
    ours_t, ref_t = [], []
    for _ in range(30):
        ours_t.append(timed(lambda: [lqr.infinite_horizon_lqr(A, B, Q, R) for _ in range(batch)]) / batch)
        ref_t.append(timed(lambda: [scipy.linalg.solve_discrete_are(A, B, Q, R) for _ in range(batch)]) / batch)
    K, _ = lqr.infinite_horizon_lqr(A, B, Q, R)
    Ps = scipy.linalg.solve_discrete_are(A, B, Q, R)
    Ks = -np.linalg.solve(R + B.T @ Ps @ B, B.T @ Ps @ A)
    dare = {"ours_ms": 1e3 * statistics.median(ours_t), "scipy_ms": 1e3 * statistics.median(ref_t),
            "K_relative_difference": float(np.abs(K - Ks).max() / np.abs(Ks).max())}
    print(f"DARE at hover, Q = I, R = I: ours {dare['ours_ms']:.3f} ms, scipy {dare['scipy_ms']:.3f} ms, "
          f"ratio {dare['ours_ms'] / dare['scipy_ms']:.2f}, K relative difference {dare['K_relative_difference']:.1e}")
    res = ilqr.solve(np.zeros(6), ilqr.hover_guess(1000), ilqr.flip_cost())
    res.K  # noqa: B018  (the gains are computed on first use: before timing)
    sims = [timed(lambda: quadrotor.simulate(np.zeros(6), res.policy, 1000)) for _ in range(5 * runs)]
    sim_ms = 1e3 * statistics.median(sims)
    print(f"closed-loop simulate, 10 s with the flip policy: median {sim_ms:.1f} ms")
    return {"dare": dare, "simulate_10s_ms": sim_ms}


def course_ilqr_with_limits():
    """The course's iLQR (control-limited DDP) on the flip with 0..10 N from the hover guess: where it
    stops (a local optimum above the interior point's), in how many iterations and how long (one run)."""
    started = time.perf_counter()
    res = ilqr.solve(np.zeros(6), cost=ilqr.flip_cost(), method="ilqr", **CONSTRAINTS["0<=u<=10"])
    seconds = time.perf_counter() - started
    best = ilqr.solve(np.zeros(6), cost=ilqr.flip_cost(), **CONSTRAINTS["0<=u<=10"])
    print(f"course iLQR with 0..10 N from hover: J = {res.cost:.2f} after {res.iterations} iterations "
          f"({seconds:.1f} s), {res.reason}; the interior point's J = {best.cost:.2f}")
    return {"J": res.cost, "iterations": res.iterations, "seconds": seconds, "converged": res.converged,
            "reason": res.reason, "interior_point_J": best.cost}


def check(stored):
    """Ours alone on every spec and random problem of a stored report: the iterations and J against
    the stored ones (a change of behaviour shows here; no peer is run, nothing is timed).  Returns
    the number of problems whose iterations differ."""
    problems = [(key, tasks.cost_from_spec(key.split(", ", 1)[0]), key.split(", ", 1)[1]) for key in stored["spec"]]
    problems += [(task, cost, "0<=u<=10, y>=0") for task, cost in random_tasks(len(stored["random"]))]
    moved = []
    print(f"{'problem':30s} {'iters':>5s} {'stored':>6s} {'J':>22s} {'J - stored':>11s} {'relative':>9s}")
    for key, cost, label in problems:
        row = stored["spec" if key in stored["spec"] else "random"][key]["rows"]["ours"]
        J, iterations, _, _ = ours(cost, 1000, CONSTRAINTS[label])()
        if iterations != row["iterations"]:
            moved.append(key)
        print(f"{key:30s} {iterations:5d} {row['iterations']:6d} {J!r:>22s} {J - row['J']:11.2e} "
              f"{abs(J - row['J']) / abs(row['J']):9.1e}")
    print(f"iterations differ on {len(moved)} of {len(problems)} problems{': ' + ', '.join(moved) if moved else ''}")
    return len(moved)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="timed runs per solver (spec problems)")
    parser.add_argument("--quick", action="store_true", help="spec problems only, 3 runs")
    parser.add_argument("--random", type=int, default=20, help="random waypoint tasks")
    parser.add_argument("--stretched", type=int, nargs="*", default=[2000, 4000, 8000])
    parser.add_argument("--json", type=Path, help="write the results to this file")
    parser.add_argument("--check", type=Path, metavar="REPORT",
                        help="only re-solve the problems of this stored report with ours and compare")
    args = parser.parse_args()
    if args.check:
        raise SystemExit(1 if check(json.loads(args.check.read_text(encoding="utf-8"))) else 0)
    runs = 3 if args.quick else args.runs
    out = {"machine": {"date": time.strftime("%Y-%m-%d"), "platform": platform.platform(), "cpus": os.cpu_count(),
                       "python": platform.python_version(), "numpy": np.__version__,
                       "processor": platform.processor() or platform.machine(), "commit": git_commit()},
           "spec": {}, "random": {},
           "stretched": {}}
    print(f"{'problem':16s} {'constraints':15s} {'solver':26s} {'iters':>5s} {'J (rollout)':>14s} "
          f"{'viol':>8s} {'median s':>8s}")
    for name in ("flip", "vertical"):
        cost = tasks.cost_from_spec(name)
        for label, constraints in CONSTRAINTS.items():
            out["spec"][f"{name}, {label}"] = print_race(name, label, race(cost, 1000, constraints, runs))
    if not args.quick:
        label = "0<=u<=10, y>=0"
        for task, cost in random_tasks(args.random):
            out["random"][task] = print_race(task, label, race(cost, 1000, CONSTRAINTS[label], 1))
        ratios = [v["ratio"] for v in out["random"].values()]
        good = [v["J_gap"] <= 1e-6 for v in out["random"].values()]
        print(f"random tasks: as good as IPOPT's best in {sum(good)}/{len(good)}, median ratio "
              f"{statistics.median(ratios):.2f}")
        out["random_summary"] = {"as_good": sum(good), "count": len(good), "median_ratio": statistics.median(ratios)}
        for N in args.stretched:
            for label in ("free", "0<=u<=10, y>=0"):
                rows = race(stretched_flip(N), N, CONSTRAINTS[label], 1, warmup=False)
                out["stretched"][f"{N}, {label}"] = print_race(f"stretched {N}", label, rows)
        print(f"{'N':>6s} {'constraints':15s} {'ours it':>7s} {'ms/it':>6s} {'ipopt it':>8s} {'ms/it':>6s}")
        for key, v in out["stretched"].items():
            N, label = key.split(", ", 1)
            o, p = v["rows"]["ours"], v["rows"][v["fastest_peer"]] if v["fastest_peer"] else None
            print(f"{N:>6s} {label:15s} {o['iterations']:7d} {1e3 * o['median_s'] / max(o['iterations'], 1):6.2f}"
                  + (f" {p['iterations']:8d} {1e3 * p['median_s'] / max(p['iterations'], 1):6.2f}" if p else ""))
    out["extras"] = extras(runs)
    if not args.quick:
        out["course_ilqr_with_limits"] = course_ilqr_with_limits()
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
