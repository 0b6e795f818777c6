"""Robustness study: the flip under random pushes, inside the robot's limits, every call timed.

Run from the repository root (about 25 minutes on 2 cores)::

    python benchmarks/robustness.py [--seeds 100] [--workers 2] [--output docs/robustness.json]
                                    [--rows NAME ...] [--no-bounds]

or in parts on two processes (the rows' timings then share the machine), and
one report from them::

    python benchmarks/robustness.py --rows NAME ... --output a.json &
    python benchmarks/robustness.py --rows NAME ... --output b.json
    python benchmarks/robustness.py --merge a.json b.json

or on a dask cluster (``pip install ".[cluster]"``; every row's seeds on the scheduler's
workers, so the per-call times are the workers')::

    python benchmarks/robustness.py --scheduler tcp://HOST:8786

For seeds 0..S-1 (``--first-seed F``: F..F+S-1, say seeds the study does not use),
``quadrotor.simulate(0, controller, N, disturbance=True,
seed=s, plant=..., measurement_std=..., delay_steps=..., fault=...)`` (pushes
uniform(-1, 1) on vx, vy, omega once a second: after every step i % 100 == 0
at the course's dt, i % 25 == 0 on the 2024 and 2025 robots) and the flip's checks
(``study.task_checks``: within 10 cm and 0.1 rad of the waypoint at t = 5 s
and of the final state at t = 10 s, every final velocity within 0.1).  A run
of a constrained controller *succeeds* when those checks pass, every thrust
lies in 0..10 N and the robot never goes below y = -0.05 m.

Rows (:func:`realtime_rows`): the real-time MPC, ``mpc.mpc_controller(cost,
u_min=0, u_max=10, z_min=ground, checks=study.task_checks(cost),
measurement_std=..., delay_steps=...)`` at its defaults otherwise, the
offline reference built once (timed) and shared, flown

* with the exact state and no delay, on the model and on a plant 10 % heavier
  with 20 % more inertia (the controller not told);
* with measurement noise of std (2 mm, 5 cm/s, 2 mm, 5 cm/s, 0.005 rad,
  0.05 rad/s) and each control acting one step late, on both plants (the
  controller told the noise and the delay);
* on a plant whose rotor 2 gives 80 % of its command from t = 3 s (not told);
* without constraints, and on the 2024 and the 2025 course's robots
  (``quadrotor_2024.MODEL``: 0.5 kg, 0.1 kg m^2, 0.15 m; ``quadrotor_2025.MODEL``:
  0.45 kg, 0.09 kg m^2, 0.14 m; both dt = 0.04 s, pushed every 25 steps), each on
  its edition's looping task (``looping_cost()``, a cost that carries the model);

and, for comparison, the previous controllers on a process pool: the
fixed-gain policy of the offline plan and the re-planning iLQR MPC
(``replanning.replanning_controller``, ``replan_every=10``), without and with
the thrust limits (they know no ground).

Every real-time row is stated against its own bound (:func:`push_bound`):
from rest on the target just before the last push before the final check (the
best a controller that cannot foresee that push can do), which of the seeds'
pushes any controller could still correct on that row's plant (known exactly;
for the noise rows the noise-free bound), decided by ``ilqr.solve`` with the
check's box as hard bounds and each "no" confirmed by CasADi + IPOPT if
installed.

Real-time controllers run one seed after the other in this process, so that
their per-call times are not disturbed by the other core; every call's wall
time and thread CPU time (``time.thread_time``) are kept: p50, p99 and max of
both, and the calls of 10 ms wall or more counted apart (the machine stalls a
process now and then, which no code controls; CPU time is what the code
controls).  For every failed run of the nominal real-time controller an
oracle checks whether any controller could have met the failed check from the
state right after the last push before it.  Writes ``docs/robustness.json``,
which Part 5 of ``project1.ipynb`` reads.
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
from planar_quadrotor import mpc  # noqa: E402
import quadrotor  # noqa: E402
import quadrotor_2024  # noqa: E402
import quadrotor_2025  # noqa: E402
from planar_quadrotor import replanning  # noqa: E402
from planar_quadrotor import study, tasks  # noqa: E402

INF = np.inf
GROUND = tasks.GROUND  # y >= 0
LIMITS = {"u_min": 0.0, "u_max": 10.0}
FLOOR = -0.05  # m: lowest altitude a run may reach
HEAVY = {"mass": 1.1 * quadrotor.MASS, "inertia": 1.2 * quadrotor.INERTIA}
#: The editions' robots flown on their own looping task: row label -> the edition's module.
EDITIONS = {"2024 robot": quadrotor_2024, "2025 robot": quadrotor_2025}
NOISE = (0.002, 0.05, 0.002, 0.05, 0.005, 0.05)  # std of x, vx, y, vy, theta, omega: m, m/s, rad, rad/s
WEAK_ROTOR = quadrotor.RotorFault(rotor=2, efficiency=0.8, time=3.0)
#: The real-time controller's options beyond its defaults (none: the defaults are what is measured).
CONTROLLER = {}
CALL_BINS_MS = np.concatenate([np.arange(0.0, 5.0, 0.1), np.arange(5.0, 20.01, 0.5)])


def machine():
    """The machine a report was measured on."""
    return {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
            "numpy": np.__version__}


def git_commit():
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                               capture_output=True, text=True).stdout.strip()
        return out.stdout.strip() + ("+uncommitted changes" if dirty else "")
    except OSError:
        return None


def run(name, factory, seeds, checks, constrained, executor=None, plant=None, horizon_length=None, keep=False,
        **sensors):
    """One study: its summary (JSON-ready) with success counting the limits and the ground."""
    started = time.perf_counter()
    res = study.robustness_study(factory, seeds, checks, executor=executor, plant=plant,
                                 horizon_length=horizon_length, keep_trajectories=keep, **sensors)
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
                     "thrust_min_N": np.round(res.thrust_min, 5).tolist(), "thrust_max_N": np.round(res.thrust_max, 5).tolist(),
                     "errors": {c: {k: np.round(v, 6).tolist() for k, v in e.items()} for c, e in res.errors.items()}},
        "call_ms_histogram": {"bins": CALL_BINS_MS.tolist(),
                              "counts": np.histogram(np.minimum(1e3 * res.step_times.ravel(), CALL_BINS_MS[-1]),
                                                     CALL_BINS_MS)[0].tolist()},
    })
    ms, cpu = summary["ms_per_call"], summary["cpu_ms_per_call"]
    print(f"{name:44s} {100 * summary['success_rate']:5.0f}% {100 * summary['checks_rate']:5.0f}% "
          f"{summary['lowest_altitude_m']['min']:8.3f} {ms['p50']:8.2f} {ms['p99']:6.2f} {ms['max']:6.2f} "
          f"{cpu['p50']:7.2f} {cpu['p99']:6.2f} {cpu['max']:6.2f} {summary['calls_over_10ms']:5d} {wall:7.1f}",
          flush=True)
    return res, summary


def last_push_step(check, dt=quadrotor.DELTA_T):
    """The first step after the last push before ``check`` (pushes follow the steps i % every == 0, one a
    second: ``quadrotor.push_interval(dt)``)."""
    every = quadrotor.push_interval(dt)
    return (check.step - 1) // every * every + 1


def correctable(cost, check, z_start, start, model, floor=FLOOR):
    """Could any thrust in 0..10 N, keeping y >= ``floor``, take the robot from ``z_start`` at step
    ``start`` into the box around ``check`` at its step?  ``(feasible, reason)`` of ``ilqr.solve``
    with that box as hard state bounds at the check's step.

    The box (every tolerance of the check on its component, the position disc inside
    x +- tol, y +- tol) contains the check, so an infeasible box is a check no
    controller could have met from there.  The solver is local: its "infeasible"
    is a verdict, which :func:`ipopt_cross_check` confirms independently.  A feasible
    box is a "yes" only with a witness: the solution's final state meets the check
    itself (the box's corners lie outside the position disc); where it does not,
    IPOPT's smallest scaled check error decides (at most 1: yes), and without CasADi
    the "yes" stands (then the bound is an upper bound, as the box is).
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
    if not res.converged:
        return False, res.reason
    if check._replace(step=L).evaluate(res.z)[1]:
        return True, "converged: a flight that meets the check"
    scaled = ipopt_cross_check(check, start, model, {0: z_start})
    if scaled is None:
        return True, "converged inside the box, outside the check's disc (no CasADi to decide)"
    return scaled[0] is not None and scaled[0] <= 1.0, f"IPOPT's smallest scaled check error: {scaled[0]}"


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
    start = last_push_step(check, plant.dt)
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
    e1, e2 = plant.efficiency  # the share of its command each rotor delivers (a weakened rotor)
    out = {}
    for seed, z0 in starts.items():
        opti = ca.Opti()
        Z, U, s = opti.variable(6, L + 1), opti.variable(2, L), opti.variable()
        opti.subject_to(Z[:, 0] == z0)
        T1, T2 = e1 * U[0, :], e2 * U[1, :]  # the delivered thrusts
        th = Z[4, :L]
        f = ca.vertcat(Z[1, :L], -(T1 + T2) * ca.sin(th) / m, Z[3, :L], (T1 + T2) * ca.cos(th) / m - g, Z[5, :L],
                       r * (T1 - T2) / inertia)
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


def realtime_rows(cost, reference, free_reference, editions):
    """The real-time rows: ``name -> (factory, simulate options, bound key, constrained)``;
    ``editions``: ``label -> (cost, reference)`` of each edition's robot (:data:`EDITIONS`)."""
    constrained = dict(LIMITS, z_min=GROUND)
    checks = study.task_checks(cost)
    realtime = functools.partial(mpc.mpc_controller, cost, reference=reference, checks=checks,
                                 **CONTROLLER, **constrained)
    sensed = functools.partial(realtime, measurement_std=NOISE, delay_steps=1)
    heavy = quadrotor.model(**HEAVY)
    rows = {
        "real-time MPC": (realtime, {}, "model", True),
        "real-time MPC, heavier plant": (realtime, {"plant": heavy}, "heavier plant", True),
        "real-time MPC, noise and delay": (sensed, {"measurement_std": NOISE, "delay_steps": 1}, "model", True),
        "real-time MPC, heavier plant, noise and delay": (
            sensed, {"plant": heavy, "measurement_std": NOISE, "delay_steps": 1}, "heavier plant", True),
        "real-time MPC, rotor 2 at 80 % from t = 3 s": (realtime, {"fault": WEAK_ROTOR}, "rotor 2 at 80 %", True),
        "real-time MPC, no constraints": (functools.partial(mpc.mpc_controller, cost, reference=free_reference,
                                                            checks=checks, **CONTROLLER), {},
                                          None, False),
    }
    for label, (edition_cost, edition_reference) in editions.items():
        edition_checks = study.task_checks(edition_cost)  # knows the edition's model: the plant flown
        rows[f"real-time MPC, {label}"] = (
            functools.partial(mpc.mpc_controller, edition_cost, reference=edition_reference, checks=edition_checks,
                              **CONTROLLER, **constrained),
            {"horizon_length": edition_cost.horizon_length, "checks": edition_checks}, label, True)
    return rows


def merge(paths):
    """One report from parts run on separate processes (``--rows`` each, the same seeds and settings):
    their real-time rows in the order of :func:`realtime_rows` (the parts' ``row_order``), their
    bounds, the oracle of the part that flew the nominal row, and the pooled rows of a part that has
    them; ``commit`` lists each part's commit (``parts`` says which rows each flew)."""
    parts = [json.loads(Path(p).read_text(encoding="utf-8")) for p in paths]
    first = parts[0]
    for key in ("seeds", "measurement_std", "delay_steps", "limits_N", "floor_m"):
        differ = [str(p) for p, part in zip(paths, parts) if part[key] != first[key]]
        if differ:
            raise SystemExit(f"the parts differ in {key!r}: {differ} against {paths[0]}")
    report = dict(first)
    rows = [name for part in parts for name in part["controllers"]]
    if len(rows) != len(set(rows)):
        raise SystemExit(f"a row is in two parts: {sorted({r for r in rows if rows.count(r) > 1})}")
    # the script's rows as realtime_rows lists them (the newest part that records them; older parts: as given)
    order = next((part["row_order"] for part in reversed(parts) if part.get("row_order")), rows)
    controllers = {name: row for part in parts for name, row in part["controllers"].items()}
    report["controllers"] = {name: controllers[name] for name in sorted(controllers, key=lambda r: (
        order.index(r) if r in order else len(order), rows.index(r)))}
    report["push_bound"] = {k: v for part in parts for k, v in (part.get("push_bound") or {}).items()}
    report["oracle"] = next((part["oracle"] for part in parts if "real-time MPC" in part["controllers"]),
                            first["oracle"])
    report["process_pool"] = next((part["process_pool"] for part in parts if part.get("process_pool")), None)
    report["date"] = max(part["date"] for part in parts)
    report["commit"] = ", ".join(dict.fromkeys(part["commit"] for part in parts))
    report["parts"] = [entry for part in parts  # a merged part keeps the parts it was merged from
                       for entry in part.get("parts") or [{"rows": list(part["controllers"]), "date": part["date"],
                                                           "commit": part["commit"]}]]
    report["row_order"] = order
    return report


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=100, help="seeds 0..S-1 (default 100)")
    parser.add_argument("--first-seed", type=int, default=0, metavar="F",
                        help="seeds F..F+S-1 instead (say 100: seeds the study does not use)")
    parser.add_argument("--workers", type=int, default=2, help="processes for the non-real-time studies")
    parser.add_argument("--output", type=Path, default=ROOT / "docs" / "robustness.json")
    parser.add_argument("--rows", nargs="*", help="only these real-time rows (default all); no pooled rows then")
    parser.add_argument("--no-bounds", action="store_true", help="skip the bounds (push_bound) and the oracle")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="run every study on this dask.distributed scheduler (extra 'cluster')")
    parser.add_argument("--merge", nargs="+", type=Path, metavar="PART",
                        help="write one report from the JSON of runs with --rows (say on two processes) and exit")
    args = parser.parse_args(argv)
    if args.merge:
        report = merge(args.merge)
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {args.output} from {len(args.merge)} parts: {list(report['controllers'])}")
        return
    commit = git_commit()  # the code this run uses, read before anyone can commit during it
    if args.first_seed < 0:
        parser.error("--first-seed must be >= 0")
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    cost = ilqr.flip_cost()
    checks = study.task_checks(cost)
    constrained = dict(LIMITS, z_min=GROUND)

    offline = {}

    def timed(label, fn):
        started = time.perf_counter()
        out = fn()
        offline[label] = time.perf_counter() - started
        return out

    free_plan = timed("free plan (ilqr.solve)", lambda: ilqr.solve(np.zeros(6), cost=cost))
    bounded_plan = timed("bounded plan (ilqr.solve, 0 <= u <= 10)", lambda: ilqr.solve(np.zeros(6), cost=cost, **LIMITS))
    reference = timed("real-time reference (mpc.reference_plan, limits + ground)",
                      lambda: mpc.reference_plan(cost, **constrained))
    free_reference = timed("real-time reference, no constraints", lambda: mpc.reference_plan(cost))
    editions = {}
    for label, module in EDITIONS.items():
        edition_cost = module.looping_cost()
        editions[label] = (edition_cost, timed(f"real-time reference, {label}",
                                               lambda: mpc.reference_plan(edition_cost, **constrained)))
    for label, seconds in offline.items():
        print(f"offline: {label}: {seconds:.2f} s", flush=True)
    print(f"reference plan: J = {reference.plan.cost:.3f} ({reference.plan.iterations} iterations), "
          f"thrust {reference.u.min():.2f}..{reference.u.max():.2f} N", flush=True)

    rows = realtime_rows(cost, reference, free_reference, editions)
    row_order = list(rows)
    if args.rows:
        unknown = set(args.rows) - set(rows)
        if unknown:
            parser.error(f"unknown rows {sorted(unknown)}; rows: {list(rows)}")
        rows = {name: rows[name] for name in args.rows}
    print(f"\n{len(seeds)} seeds\n{'controller':44s} {'succ':>6} {'checks':>6} {'lowest':>8} {'wall p50':>8} "
          f"{'p99':>6} {'max':>6} {'cpu p50':>7} {'p99':>6} {'max':>6} {'>10ms':>5} {'wall s':>7}\n"
          f"{'':44s} {'':>6} {'':>6} {'[m]':>8} {'[ms per call]':>50}", flush=True)
    cluster = None
    if args.scheduler:
        from dask.distributed import Client  # the optional extra 'cluster'

        cluster = Client(args.scheduler)
        print(f"on the dask scheduler {args.scheduler}: {len(cluster.scheduler_info()['workers'])} workers",
              flush=True)
    executor = None if cluster is None else cluster.get_executor()
    results, studies, bound_of = {}, {}, {}
    for name, (factory, options, bound, constrained_row) in rows.items():
        options = dict(options)
        row_checks = options.pop("checks", checks)
        studies[name], results[name] = run(name, factory, seeds, row_checks, constrained_row, executor=executor,
                                           keep=name == "real-time MPC", **options)
        results[name]["bound"] = bound
        bound_of[name] = bound
    if cluster is not None:
        cluster.close()

    speedup = None
    if not args.rows and cluster is None:
        realtime = rows["real-time MPC"][0]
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
                    ("re-planning MPC", functools.partial(replanning.replanning_controller, cost, replan_every=10,
                                                          u_init=free_plan.u), False),
                    ("fixed-gain, 0 <= u <= 10 N", study.policy_factory(bounded_plan), True),
                    ("re-planning MPC, 0 <= u <= 10 N", functools.partial(
                        replanning.replanning_controller, cost, replan_every=10, u_init=bounded_plan.u, **LIMITS),
                     True)):
                _, results[name] = run(name, factory, seeds, checks, bounds, executor=pool)
                results[name]["bound"] = None

    verdicts, unreachable, bounds = {}, 0, {}
    if not args.no_bounds:
        if "real-time MPC" in studies:
            verdicts = oracle(cost, studies["real-time MPC"], checks, seeds)
            unreachable = sum(not v["reachable"] for v in verdicts.values())
            print(f"oracle: of {len(verdicts)} failed nominal real-time runs, {unreachable} could not have met the "
                  "failed check from the state after the last push (any thrust in 0..10 N, above the floor)",
                  flush=True)
        plants = {"model": (cost, quadrotor.model()), "heavier plant": (cost, quadrotor.model(**HEAVY)),
                  "rotor 2 at 80 %": (cost, WEAK_ROTOR.apply(quadrotor.model())),
                  **{label: (edition_cost, edition_cost.model) for label, (edition_cost, _) in editions.items()}}
        for key in sorted({b for b in bound_of.values() if b is not None}, key=list(plants).index):
            task, plant = plants[key]
            bounds[key] = bound = push_bound(task, study.task_checks(task)[-1], seeds, plant)
            print(f"bound ({key}): from rest {bound['best_height_m']:g} m above the target before the push at "
                  f"step {bound['push_after_step']}, {100 * bound['bound']:.0f}% of the pushes can be corrected; "
                  f"IPOPT's smallest scaled error on the others: {bound['ipopt_worst_scaled_error']}", flush=True)
        print("\nsuccess against the bound of each row:")
        for name, bound in bound_of.items():
            if bound is not None:
                print(f"  {name:50s} {100 * results[name]['success_rate']:5.0f}%  bound {100 * bounds[bound]['bound']:5.0f}%")

    report = {
        "generated_by": "benchmarks/robustness.py",
        "commit": commit,
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "machine": machine(),
        "task": "flip (ilqr.flip_cost), z0 = 0, N = 1000, simulate(..., disturbance=True, seed=s)",
        "seeds": [seeds[0], seeds[-1]],
        "checks": [{"name": c.name, "step": c.step, "target": c.target.tolist(), "position_tol_m": c.position_tol,
                    "angle_tol_rad": c.angle_tol, "velocity_tol": c.velocity_tol} for c in checks],
        "limits_N": [LIMITS["u_min"], LIMITS["u_max"]], "floor_m": FLOOR,
        "heavier_plant": HEAVY,
        "editions": {label: dict(zip(("mass", "inertia", "length", "gravity", "dt"), module.MODEL.parameters))
                     for label, module in EDITIONS.items()}, "measurement_std": list(NOISE), "delay_steps": 1,
        "weak_rotor": WEAK_ROTOR._asdict(),
        "offline_s": offline,
        "reference": {"J": reference.plan.cost, "iterations": reference.plan.iterations,
                      "thrust_range_N": [float(reference.u.min()), float(reference.u.max())]},
        "process_pool": speedup,
        "scheduler": args.scheduler,
        "oracle": {"failed": len(verdicts), "unreachable": unreachable, "per_seed": verdicts},
        "push_bound": bounds,
        "controllers": results,
        "row_order": row_order,
        "notes": "success of a constrained controller = the checks pass, every thrust in 0..10 N and the lowest "
                 "altitude >= -0.05 m; checks_rate = the checks alone; per_seed lists follow the seeds; "
                 "ms_per_call / cpu_ms_per_call = p50/p99/max of the wall / thread CPU time over every call of every "
                 "run (real-time controllers serially, the others on the process pool); calls_over_10ms counts the "
                 "calls of 10 ms wall or more; call_ms_histogram: counts per bin in ms (the last bin holds "
                 "everything slower); bound: the key of push_bound the row is stated against (None: no bound).",
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
    print(f"\nwrote {args.output}")


if __name__ == "__main__":
    main()
