"""Robustness study: the flip under random pushes, inside the robot's limits, every call timed.

Run from the repository root (about 15 minutes on 2 cores)::

    python benchmarks/robustness.py [--seeds 100] [--workers 2] [--output docs/robustness.json]

For seeds 0..S-1, ``quadrotor.simulate(0, controller, N, disturbance=True,
seed=s, plant=...)`` (pushes uniform(-1, 1) on vx, vy, omega after every step
i % 100 == 0) and the flip's checks (``study.task_checks``: within 10 cm and
0.1 rad of the waypoint at t = 5 s and of the final state at t = 10 s, every
final velocity within 0.1).  A run of a constrained controller *succeeds* when
those checks pass, every thrust lies in 0..10 N and the robot never goes below
y = -0.05 m.  Controllers:

* ``real-time MPC``: ``mpc.mpc_controller(flip_cost(), u_min=0, u_max=10,
  z_min=ground)`` at its defaults (real-time iteration, 100-step window, three
  Newton steps per call), the offline reference built once (timed) and shared;
  flown on the model itself and on a plant 10 % heavier with 20 % more inertia;
  also without constraints, and on the 2025 course's robot (0.45 kg,
  0.09 kg m^2, 0.14 m, dt = 0.04 s);
* the previous controllers for comparison: the fixed-gain policy of the
  offline plan and the re-planning iLQR MPC (``mpc.replanning_controller``,
  ``replan_every=10``), without and with the thrust limits (they know no ground).

Real-time controllers run one seed after the other in this process, so that
their per-call times (p50, p99, max over every call) are not disturbed by the
other core; the others run on a ``ProcessPoolExecutor`` (``--workers``).  The
speed-up of the pool is measured on the nominal real-time study (the same
seeds serially and on the pool, results compared seed by seed).  For every
failed run of the nominal real-time controller an oracle checks whether any
controller could have met the failed check from the state right after the
last push before it (``ilqr.solve`` with the check's tolerance box as hard
state bounds: feasible or not).  The same test bounds the success of *any*
controller (``push_bound``): from rest on the target just before the push at
t = 9 s (the best a controller that cannot foresee the push can do), which
of the seeds' pushes can still be corrected, on the model and on the heavier
plant (known exactly); CasADi + IPOPT, if installed, confirms each verdict
of "no" independently (the smallest achievable check error, scaled by the
tolerances, above 1).  Writes ``docs/robustness.json``, which Part 5 of
``project1.ipynb`` reads.
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import ilqr  # noqa: E402
import mpc  # noqa: E402
import quadrotor  # noqa: E402
import study  # noqa: E402

INF = np.inf
GROUND = np.array([-INF, -INF, 0.0, -INF, -INF, -INF])
LIMITS = {"u_min": 0.0, "u_max": 10.0}
FLOOR = -0.05  # m: lowest altitude a run may reach
HEAVY = {"mass": 1.1 * quadrotor.MASS, "inertia": 1.2 * quadrotor.INERTIA}
COURSE_2025 = {"mass": 0.45, "inertia": 0.09, "length": 0.14, "dt": 0.04}
CALL_BINS_MS = np.concatenate([np.arange(0.0, 5.0, 0.1), np.arange(5.0, 20.01, 0.5)])


def git_commit():
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                               capture_output=True, text=True).stdout.strip()
        return out.stdout.strip() + ("+uncommitted changes" if dirty else "")
    except OSError:
        return None


def run(name, factory, seeds, checks, constrained, executor=None, plant=None, horizon_length=None, keep=False):
    """One study: its summary (JSON-ready) with success counting the limits and the ground."""
    started = time.perf_counter()
    res = study.robustness_study(factory, seeds, checks, executor=executor, plant=plant,
                                 horizon_length=horizon_length, keep_trajectories=keep)
    wall = time.perf_counter() - started
    bounded, inside, above = res.within(LIMITS["u_min"], LIMITS["u_max"], FLOOR)
    success = bounded if constrained else res.success
    summary = res.summary()
    summary.update({
        "wall_s": wall, "constrained": constrained,
        "success_rate": float(np.mean(success)), "checks_rate": res.success_rate,
        "thrust_inside_rate": float(np.mean(inside)), "above_floor_rate": float(np.mean(above)),
        "failed_seeds": [int(s) for s, ok in zip(seeds, success) if not ok],
        "per_seed": {"success": success.tolist(), "lowest_altitude_m": np.round(res.lowest_altitude, 5).tolist(),
                     "thrust_min_N": np.round(res.u_min, 5).tolist(), "thrust_max_N": np.round(res.u_max, 5).tolist(),
                     "errors": {c: {k: np.round(v, 6).tolist() for k, v in e.items()} for c, e in res.errors.items()}},
        "call_ms_histogram": {"bins": CALL_BINS_MS.tolist(),
                              "counts": np.histogram(np.minimum(1e3 * res.step_times.ravel(), CALL_BINS_MS[-1]),
                                                     CALL_BINS_MS)[0].tolist()},
    })
    ms = summary["ms_per_call"]
    print(f"{name:44s} {100 * summary['success_rate']:5.0f}% {100 * summary['checks_rate']:5.0f}% "
          f"{summary['lowest_altitude_m']['min']:8.3f} {ms['p50']:6.2f} {ms['p99']:6.2f} {ms['max']:6.2f} "
          f"{wall:7.1f}", flush=True)
    return res, summary


def last_push_step(check):
    """The first step after the last push before ``check`` (pushes follow steps i % 100 == 0)."""
    return (check.step - 1) // 100 * 100 + 1


def correctable(cost, check, z_start, start, model, floor=FLOOR):
    """Could any thrust in 0..10 N, keeping y >= ``floor``, take the robot from ``z_start`` at step
    ``start`` into the box around ``check`` at its step?  ``(feasible, reason)`` of ``ilqr.solve``
    with that box as hard state bounds at the check's step.

    The box (every tolerance of the check on its component, the position disc inside
    x +- tol, y +- tol) contains the check, so an infeasible box is a check no
    controller could have met from there.  The solver is local: its "infeasible"
    is a verdict, which :func:`ipopt_cross_check` confirms independently.
    """
    window = cost.window(start, check.step)
    L = window.horizon_length
    tol = np.full(6, INF)
    tol[[0, 2]], tol[4] = check.position_tol, check.angle_tol
    if check.velocity_tol is not None:
        tol[[1, 3, 5]] = check.velocity_tol
    z_min, z_max = np.full((6, L + 1), -INF), np.full((6, L + 1), INF)
    z_min[2] = floor
    z_min[:, -1] = np.maximum(z_min[:, -1], check.target - tol)
    z_max[:, -1] = check.target + tol
    res = ilqr.solve(z_start, ilqr.hover_guess(L, model), window, model=model, z_min=z_min, z_max=z_max, **LIMITS)
    return bool(res.converged), res.reason


def oracle(cost, res, checks, seeds):
    """For every failed run: could any controller have met its (last) failed check from the state
    right after the last push before it (:func:`correctable`)?"""
    verdicts = {}
    for seed, (t, z, u), ok in zip(seeds, res.trajectories, res.success):
        if ok:
            continue
        failed = [c for c in checks if not c.evaluate(z)[1]]
        check = failed[-1] if failed else checks[-1]
        start = last_push_step(check)
        reachable, reason = correctable(cost, check, z[:, start], start, ilqr.QUADROTOR)
        verdicts[int(seed)] = {"check": check.name, "from_step": int(start), "reachable": reachable,
                               "reason": reason}
    return verdicts


def pushes(seeds, step, N, plant):
    """The push ``quadrotor.simulate`` adds after step ``step - 1`` for every seed: flown at hover
    thrust, read off as the jump of the state beyond one step of the plant."""
    out = {}
    for seed in seeds:
        _, z, _ = quadrotor.simulate(np.zeros(6), lambda zi, i: plant.u_hover, N, disturbance=True, seed=seed,
                                     plant=plant)
        out[seed] = z[:, step] - plant.step(z[:, step - 1], plant.u_hover)
    return out


def push_bound(cost, check, seeds, plant, heights=(0.0, 0.05, 0.1, 0.2)):
    """How many seeds' last push before ``check`` any controller could correct, from rest above the
    check's target at each of ``heights`` (m) right before the push, knowing the plant exactly.

    A controller cannot foresee the push, so the best it can do before it is to wait at
    rest on the target; the share of correctable pushes from there bounds its success.
    """
    start = last_push_step(check)
    drawn = pushes(seeds, start, cost.horizon_length, plant)
    out = {"check": check.name, "push_after_step": start - 1, "heights_m": {}}

    def rest(h):
        z = check.target.copy()
        z[[1, 3, 5]] = 0.0
        z[2] += h
        return z

    for h in heights:
        missed = [int(s) for s in seeds if not correctable(cost, check, rest(h) + drawn[s], start, plant)[0]]
        out["heights_m"][f"{h:g}"] = {"correctable_rate": 1 - len(missed) / len(seeds), "uncorrectable_seeds": missed}
    best = max(heights, key=lambda h: out["heights_m"][f"{h:g}"]["correctable_rate"])
    missed = out["heights_m"][f"{best:g}"]["uncorrectable_seeds"]
    out["best_height_m"], out["bound"] = best, out["heights_m"][f"{best:g}"]["correctable_rate"]
    out["ipopt_worst_scaled_error"] = ipopt_cross_check(check, start, plant, {s: rest(best) + drawn[s] for s in missed})
    return out


def ipopt_cross_check(check, start, plant, starts):
    """An independent verdict on the uncorrectable pushes: CasADi + IPOPT minimizes the largest
    check error, each scaled by its tolerance, from each start (> 1: the check cannot be met).
    None if CasADi is not installed (it is optional)."""
    try:
        import casadi as ca
    except ImportError:
        return None
    L = check.step - start
    m, inertia, r, g, dt = plant.mass, plant.inertia, plant.length, plant.gravity, plant.dt
    out = {}
    for seed, z0 in starts.items():
        opti = ca.Opti()
        Z, U, s = opti.variable(6, L + 1), opti.variable(2, L), opti.variable()
        opti.subject_to(Z[:, 0] == z0)
        thrust = U[0, :] + U[1, :]
        th = Z[4, :L]
        f = ca.vertcat(Z[1, :L], -thrust * ca.sin(th) / m, Z[3, :L], thrust * ca.cos(th) / m - g, Z[5, :L],
                       r * (U[0, :] - U[1, :]) / inertia)
        opti.subject_to(Z[:, 1:] == Z[:, :L] + dt * f)
        opti.subject_to(opti.bounded(LIMITS["u_min"], U, LIMITS["u_max"]))
        opti.subject_to(Z[2, 1:] >= FLOOR)
        zN, target = Z[:, L], check.target
        opti.subject_to((zN[0] - target[0]) ** 2 + (zN[2] - target[2]) ** 2 <= (s * check.position_tol) ** 2)
        opti.subject_to(opti.bounded(-s * check.angle_tol, zN[4] - target[4], s * check.angle_tol))
        if check.velocity_tol is not None:
            for j in (1, 3, 5):
                opti.subject_to(opti.bounded(-s * check.velocity_tol, zN[j] - target[j], s * check.velocity_tol))
        opti.subject_to(s >= 0)
        opti.minimize(s)
        opti.set_initial(U, plant.u_hover[0])
        opti.set_initial(Z, np.tile(np.asarray(z0)[:, None], (1, L + 1)))
        opti.set_initial(s, 2.0)
        opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes", "max_iter": 3000})
        try:
            out[int(seed)] = round(float(opti.solve().value(s)), 4)
        except RuntimeError:
            out[int(seed)] = None  # IPOPT did not converge
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=100, help="seeds 0..S-1 (default 100)")
    parser.add_argument("--workers", type=int, default=2, help="processes for the non-real-time studies")
    parser.add_argument("--output", type=Path, default=ROOT / "docs" / "robustness.json")
    args = parser.parse_args(argv)
    commit = git_commit()  # the code this run uses, read before anyone can commit during it
    seeds = list(range(args.seeds))
    cost = ilqr.flip_cost()
    checks = study.task_checks(cost)
    constrained = dict(LIMITS, z_min=GROUND)

    offline = {}

    def timed(label, fn):
        started = time.perf_counter()
        out = fn()
        offline[label] = time.perf_counter() - started
        return out

    free_plan = timed("free plan (ilqr.solve)", lambda: ilqr.solve(np.zeros(6), ilqr.hover_guess(1000), cost))
    bounded_plan = timed("bounded plan (ilqr.solve, 0 <= u <= 10)",
                         lambda: ilqr.solve(np.zeros(6), ilqr.hover_guess(1000), cost, **LIMITS))
    reference = timed("real-time reference (mpc.reference_plan, limits + ground)",
                      lambda: mpc.reference_plan(cost, **constrained))
    free_reference = timed("real-time reference, no constraints", lambda: mpc.reference_plan(cost))
    model_2025 = quadrotor.model(**COURSE_2025)
    cost_2025 = ilqr.flip_cost(model_2025)
    reference_2025 = timed("real-time reference, 2025 robot",
                           lambda: mpc.reference_plan(cost_2025, model=model_2025, **constrained))
    for label, seconds in offline.items():
        print(f"offline: {label}: {seconds:.2f} s", flush=True)
    print(f"reference plan: J = {reference.plan.cost:.3f} ({reference.plan.iterations} iterations), "
          f"thrust {reference.u.min():.2f}..{reference.u.max():.2f} N", flush=True)

    realtime = functools.partial(mpc.mpc_controller, cost, reference=reference, **constrained)
    print(f"\n{len(seeds)} seeds\n{'controller':44s} {'succ':>6} {'checks':>6} {'lowest':>8} {'p50':>6} {'p99':>6} "
          f"{'max':>6} {'wall s':>7}\n{'':44s} {'':>6} {'':>6} {'[m]':>8} {'[ms per call]':>20}", flush=True)
    results, studies = {}, {}
    studies["real-time MPC"], results["real-time MPC"] = run(
        "real-time MPC, 0 <= u <= 10 N, y >= 0", realtime, seeds, checks, True, keep=True)
    _, results["real-time MPC, heavier plant"] = run(
        "real-time MPC, plant +10% mass, +20% inertia", realtime, seeds, checks, True,
        plant=quadrotor.model(**HEAVY))
    _, results["real-time MPC, no constraints"] = run(
        "real-time MPC, no constraints", functools.partial(mpc.mpc_controller, cost, reference=free_reference),
        seeds, checks, False)
    _, results["real-time MPC, 2025 robot"] = run(
        "real-time MPC, 2025 robot (dt = 0.04 s)",
        functools.partial(mpc.mpc_controller, cost_2025, reference=reference_2025, model=model_2025,
                          **constrained),
        seeds, study.task_checks(cost_2025), True, plant=model_2025, horizon_length=cost_2025.horizon_length)

    with ProcessPoolExecutor(args.workers) as pool:
        pooled, summary = run(f"real-time MPC again, on {args.workers} processes", realtime, seeds, checks, True,
                              executor=pool)
        same = all(np.array_equal(studies["real-time MPC"].errors[c][k], pooled.errors[c][k])
                   for c in pooled.errors for k in pooled.errors[c])
        speedup = {"serial_s": results["real-time MPC"]["wall_s"], "pool_s": summary["wall_s"],
                   "workers": args.workers, "speedup": results["real-time MPC"]["wall_s"] / summary["wall_s"],
                   "identical_results": bool(same)}
        print(f"process pool: {speedup['serial_s']:.1f} s serial, {speedup['pool_s']:.1f} s on "
              f"{args.workers} processes ({speedup['speedup']:.2f}x), identical results: {same}", flush=True)
        for name, factory, bounds in (
                ("fixed-gain", study.policy_factory(free_plan), False),
                ("re-planning MPC", functools.partial(mpc.replanning_controller, cost, replan_every=10,
                                                      u_init=free_plan.u), False),
                ("fixed-gain, 0 <= u <= 10 N", study.policy_factory(bounded_plan), True),
                ("re-planning MPC, 0 <= u <= 10 N", functools.partial(
                    mpc.replanning_controller, cost, replan_every=10, u_init=bounded_plan.u, **LIMITS), True)):
            _, results[name] = run(name, factory, seeds, checks, bounds, executor=pool)

    verdicts = oracle(cost, studies["real-time MPC"], checks, seeds)
    unreachable = sum(not v["reachable"] for v in verdicts.values())
    print(f"oracle: of {len(verdicts)} failed nominal real-time runs, {unreachable} could not have met the failed "
          "check from the state after the last push (any thrust in 0..10 N, above the floor)", flush=True)
    bounds = {}
    for name, plant in (("real-time MPC", quadrotor.model()),
                        ("real-time MPC, heavier plant", quadrotor.model(**HEAVY))):
        bounds[name] = bound = push_bound(cost, checks[-1], seeds, plant)
        print(f"bound ({name}): from rest {bound['best_height_m']:g} m above the target before the push at "
              f"t = 9 s, {100 * bound['bound']:.0f}% of the pushes can be corrected; IPOPT's smallest scaled "
              f"error on the others: {bound['ipopt_worst_scaled_error']}", flush=True)

    report = {
        "generated_by": "benchmarks/robustness.py",
        "commit": commit,
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
                    "numpy": np.__version__},
        "task": "flip (ilqr.flip_cost), z0 = 0, N = 1000, simulate(..., disturbance=True, seed=s)",
        "seeds": [seeds[0], seeds[-1]],
        "checks": [{"name": c.name, "step": c.step, "target": c.target.tolist(), "position_tol_m": c.position_tol,
                    "angle_tol_rad": c.angle_tol, "velocity_tol": c.velocity_tol} for c in checks],
        "limits_N": [LIMITS["u_min"], LIMITS["u_max"]], "floor_m": FLOOR,
        "heavier_plant": HEAVY, "course_2025": COURSE_2025,
        "offline_s": offline,
        "reference": {"J": reference.plan.cost, "iterations": reference.plan.iterations,
                      "thrust_range_N": [float(reference.u.min()), float(reference.u.max())]},
        "process_pool": speedup,
        "oracle": {"failed": len(verdicts), "unreachable": unreachable, "per_seed": verdicts},
        "push_bound": bounds,
        "controllers": results,
        "notes": "success of a constrained controller = the checks pass, every thrust in 0..10 N and the lowest "
                 "altitude >= -0.05 m; checks_rate = the checks alone; per_seed lists follow the seeds; "
                 "ms_per_call = p50/p99/max over every call of every run (real-time controllers serially, the "
                 "others on the process pool); call_ms_histogram: counts per bin in ms (the last bin holds "
                 "everything slower).",
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
    print(f"\nwrote {args.output}")


if __name__ == "__main__":
    main()
