"""The real-time controller per call: the compiled one users get beside its NumPy oracle.

Run from the repository root::

    python benchmarks/realtime.py [--seeds 20] [--json PATH]

Both controllers are the default real-time MPC of the flip, ``mpc.mpc_controller(cost, u_min=0,
u_max=10, z_min=ground, checks=study.task_checks(cost))`` on ``ilqr.flip_cost()`` (course robot,
dt = 0.01 s, window 100 steps), one offline reference shared: the compiled controller
(``realtime.RealTimeController``, what ``mpc_controller`` returns) and the readable NumPy one the
tests hold it to (``tests/realtime_oracle.py``, "python" below: the baseline).  For each seed
``s = 0..K-1`` both fly ``quadrotor.simulate(np.zeros(6), controller, 1000, disturbance=True,
seed=s)``, one after the other in this process (construction excluded, Numba's cache warm: one
compiled controller is made before any timing).  Reported per controller, over all calls:

* wall (``time.perf_counter``) and thread CPU (``time.thread_time``) p50, p99 and max per call, as
  each controller records them (``call_times``, ``cpu_times``); the boosted calls after a push
  (more than ``iterations`` Newton steps, at most ``push_iterations``) apart; the calls of 10 ms wall
  or more counted apart (the VM stalls a process now and then: CPU time is what the code controls);
* a separate pass under ``tracemalloc`` (it slows everything; not timed): the bytes each call leaves
  allocated (net, mean) and the largest transient peak of one call;
* success of each flight as ``benchmarks/robustness.py`` counts it: the task's checks pass, every
  thrust in 0..10 N, y >= -0.05 m;
* whether every thrust of the compiled controller equals the Python one's to 1e-9 (the largest
  difference, per seed).

Targets (the issue): compiled wall p50 <= 0.25 ms, p99 <= 0.5 ms, CPU max <= 2 ms; on a slow day
(Python p50 > 1 ms in the same run) the ratios instead: p50 and p99 at most a quarter of the
Python controller's, CPU max at most a third.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import ilqr  # noqa: E402
import quadrotor  # noqa: E402
from benchmarks.robustness import git_commit  # noqa: E402  (the study's record of the commit)
from planar_quadrotor import mpc, realtime, study, tasks  # noqa: E402

sys.path.insert(0, str(ROOT / "tests"))
import realtime_oracle  # noqa: E402  (the NumPy controller the tests hold the compiled one to)

GROUND = tasks.GROUND  # y >= 0
LIMITS = {"u_min": 0.0, "u_max": 10.0, "z_min": GROUND}
FLOOR = -0.05  # m
STALL = 10e-3  # s: a call this slow is the machine, counted apart
STEPS = 1000
AGREE = 1e-9


def machine():
    import numba

    return {"node": platform.node(), "platform": platform.platform(), "processor": platform.processor(),
            "cpus": os.cpu_count(), "python": platform.python_version(), "numpy": np.__version__,
            "numba": numba.__version__, "load_average": list(os.getloadavg())}


def stats_ms(seconds):
    s = np.asarray(seconds, dtype=float) * 1e3
    if s.size == 0:
        return {"calls": 0}
    return {"calls": int(s.size), "p50": float(np.percentile(s, 50)), "p99": float(np.percentile(s, 99)),
            "max": float(s.max())}


def success(cost, checks, flight):
    passed = all(check.evaluate(flight.z)[1] for check in checks)
    inside = bool(flight.u.min() >= LIMITS["u_min"] and flight.u.max() <= LIMITS["u_max"])
    above = bool(flight.z[2].min() >= FLOOR)
    return bool(passed and inside and above)


def timed_flights(make, seeds, cost, checks, settings):
    """Per controller kind: all calls' wall, CPU, boosted flags; thrusts and success per seed."""
    out = {kind: {"wall": [], "cpu": [], "boosted": [], "commanded": [], "success": [], "fallbacks": 0}
           for kind in make}
    for seed in seeds:
        for kind, factory in make.items():  # the two controllers fly each seed one after the other
            controller = factory()
            flight = quadrotor.simulate(np.zeros(6), controller, STEPS, disturbance=True, seed=seed)
            rec = out[kind]
            rec["wall"].append(np.array(controller.call_times))
            rec["cpu"].append(np.array(controller.cpu_times))
            steps = np.array(controller.newton_steps)
            rec["boosted"].append(steps > settings.iterations)  # the calls after a push that took more steps
            rec["commanded"].append(flight.commanded)
            rec["success"].append(success(cost, checks, flight))
            rec["fallbacks"] += getattr(controller, "fallbacks", 0)
    return out


def allocation_pass(factory, seed):
    """Bytes each call leaves allocated (net) and the largest transient peak of one call, under tracemalloc."""
    controller = factory()
    net, peaks = [], []

    def traced(y, i):
        before = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        u = controller(y, i)
        current, peak = tracemalloc.get_traced_memory()
        net.append(current - before)
        peaks.append(peak - before)
        return u

    tracemalloc.start()
    try:
        quadrotor.simulate(np.zeros(6), traced, STEPS, disturbance=True, seed=seed)
    finally:
        tracemalloc.stop()
    net, peaks = np.array(net[1:]), np.array(peaks[1:])  # the first call starts the filter
    return {"net_bytes_per_call_mean": float(net.mean()), "net_bytes_per_call_max": float(net.max()),
            "peak_bytes_per_call_p50": float(np.percentile(peaks, 50)), "peak_bytes_per_call_max": float(peaks.max())}


def summary(rec):
    wall, cpu = np.concatenate(rec["wall"]), np.concatenate(rec["cpu"])
    boosted = np.concatenate(rec["boosted"])
    stalled = wall >= STALL
    normal = ~boosted
    return {
        "wall_ms": stats_ms(wall), "cpu_ms": stats_ms(cpu),
        "wall_ms_normal": stats_ms(wall[normal]), "cpu_ms_normal": stats_ms(cpu[normal]),
        "wall_ms_boosted": stats_ms(wall[boosted]), "cpu_ms_boosted": stats_ms(cpu[boosted]),
        "wall_ms_without_stalls": stats_ms(wall[~stalled]),
        "calls_over_10ms_wall": int(stalled.sum()),
        "calls_over_10ms_cpu": int((cpu >= STALL).sum()),
        "success": rec["success"], "success_rate": float(np.mean(rec["success"])),
        "fallbacks": int(rec["fallbacks"]),
    }


def targets(python, compiled):
    slow_day = python["wall_ms"]["p50"] > 1.0
    c, p = compiled, python
    if slow_day:
        checks = {"p50 <= p50_python / 4": c["wall_ms"]["p50"] <= p["wall_ms"]["p50"] / 4,
                  "p99 <= p99_python / 4": c["wall_ms"]["p99"] <= p["wall_ms"]["p99"] / 4,
                  "cpu max <= cpu max_python / 3": c["cpu_ms"]["max"] <= p["cpu_ms"]["max"] / 3}
    else:
        checks = {}
    checks.update({"p50 <= 0.25 ms": c["wall_ms"]["p50"] <= 0.25, "p99 <= 0.5 ms": c["wall_ms"]["p99"] <= 0.5,
                   "cpu max <= 2 ms": c["cpu_ms"]["max"] <= 2.0})
    return {"slow_day": slow_day, "met": {k: bool(v) for k, v in checks.items()}}


def row(name, s, key):
    w = s[key]
    return f"{name:34s} {w.get('calls', 0):7d} {w.get('p50', np.nan):8.3f} {w.get('p99', np.nan):8.3f} " \
           f"{w.get('max', np.nan):8.3f}"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20, help="flights: seeds 0..K-1 (default 20)")
    parser.add_argument("--json", type=Path, default=None, help="write the results as JSON here")
    args = parser.parse_args(argv)
    seeds = list(range(args.seeds))
    started = time.perf_counter()
    cost = ilqr.flip_cost()
    checks = study.task_checks(cost)
    reference = mpc.reference_plan(cost, **LIMITS)
    settings = mpc.DEFAULT_SETTINGS
    options = dict(reference=reference, checks=checks, **LIMITS)
    make = {"python": lambda: realtime_oracle.controllers(cost, **options)[0],
            "compiled": lambda: mpc.mpc_controller(cost, **options)}
    warm = make["compiled"]()  # Numba's cache loaded (or the kernels compiled) before any timing
    assert isinstance(warm, realtime.RealTimeController)
    flights = timed_flights(make, seeds, cost, checks, settings)
    differences = [float(np.abs(a - b).max()) for a, b in zip(flights["python"]["commanded"],
                                                             flights["compiled"]["commanded"])]
    results = {kind: summary(flights[kind]) for kind in make}
    allocations = {kind: allocation_pass(make[kind], seeds[0]) for kind in make}
    report = {
        "benchmark": "benchmarks/realtime.py", "date": datetime.datetime.now(datetime.timezone.utc).isoformat(),
        "commit": git_commit(), "machine": machine(), "seeds": seeds, "steps": STEPS,
        "controllers": results, "tracemalloc": allocations,
        "agreement": {"max_thrust_difference_per_seed": differences, "max_thrust_difference": max(differences),
                      "tolerance": AGREE, "all_agree": bool(max(differences) <= AGREE),
                      "seeds_beyond_tolerance": [s for s, d in zip(seeds, differences) if d > AGREE],
                      "same_success": flights["python"]["success"] == flights["compiled"]["success"]},
        "targets": targets(results["python"], results["compiled"]),
        "seconds": time.perf_counter() - started,
    }
    print(f"{len(seeds)} pushed flights of {STEPS} steps, per call in ms (p50, p99, max)")
    print(f"{'':34s} {'calls':>7s} {'p50':>8s} {'p99':>8s} {'max':>8s}")
    for kind in make:
        s = results[kind]
        for key, label in (("wall_ms", "wall, all"), ("cpu_ms", "cpu, all"), ("wall_ms_normal", "wall, <= 3 steps"),
                           ("cpu_ms_normal", "cpu, <= 3 steps"), ("wall_ms_boosted", "wall, boosted"),
                           ("cpu_ms_boosted", "cpu, boosted"), ("wall_ms_without_stalls", "wall, < 10 ms")):
            print(row(f"{kind} {label}", s, key))
        print(f"{kind:10s} calls >= 10 ms wall: {s['calls_over_10ms_wall']}, cpu: {s['calls_over_10ms_cpu']}; "
              f"success {100 * s['success_rate']:.0f}%; fallbacks {s['fallbacks']}")
    for kind, a in allocations.items():
        print(f"tracemalloc {kind:9s} net {a['net_bytes_per_call_mean']:9.1f} B/call "
              f"(max {a['net_bytes_per_call_max']:.0f}), peak p50 {a['peak_bytes_per_call_p50']:.0f} B, "
              f"max {a['peak_bytes_per_call_max']:.0f} B")
    ag = report["agreement"]
    print(f"thrusts agree to {AGREE:g}: {ag['all_agree']} (max difference {ag['max_thrust_difference']:.2e}; "
          f"beyond: seeds {ag['seeds_beyond_tolerance']}); same successes: {ag['same_success']}")
    kind = "slow day: the ratios hold" if report["targets"]["slow_day"] else "absolute"
    print(f"targets ({kind}): {report['targets']['met']}")
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")
    return report


if __name__ == "__main__":
    main()
