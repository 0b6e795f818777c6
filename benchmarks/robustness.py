"""Robustness study: the flip under random pushes, fixed-gain iLQR policy against MPC.

Run from the repository root (several minutes; one process, one core at a time):

    python benchmarks/robustness.py [--seeds 100] [--skip-bounded] [--output docs/robustness.json]

For seeds 0..S-1, ``quadrotor.simulate(0, controller, 1000, disturbance=True,
seed=s)`` and the flip's success checks (``ilqr.task_checks``: within 10 cm
and 0.1 rad of the waypoint at t = 5 s, and of the final state at t = 10 s
with every velocity within 0.1 m/s or rad/s).  Controllers:

* ``fixed-gain``: ``ilqr.solve(0, hover_guess(1000), flip_cost()).policy``,
  the offline plan with its time-varying LQR gains;
* ``MPC``: ``ilqr.mpc_controller(flip_cost(), replan_every=10, max_iterations=1,
  u_init=<the offline plan>)``: shrinking horizon to t = 10 s, one iLQR
  iteration every 10 steps (10 Hz re-planning, 100 Hz control), warm-started
  from the shifted previous plan, the plan's gains in between;
* with ``0 <= u <= 10`` N (unless ``--skip-bounded``): the same two around
  the bounded offline plan (control-limited iLQR started from the clipped
  unbounded optimum, a few seconds), the policy clamped to the bounds.

Time per control step = all time spent in the controller / all control steps
(every seed), measured around each call; "worst" is the slowest single call.
The offline plan is solved once, outside the timed loop, and shared by both
controllers (MPC's first call re-solves from it, timed).  Prints the table
and writes ``docs/robustness.json`` (read by Part 5 of ``project1.ipynb``).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import ilqr  # noqa: E402

N = 1000
BOUNDS = (0.0, 10.0)
MPC_SETTINGS = {"horizon": None, "replan_every": 10, "max_iterations": 1}


def timed_solve(cost, **bounds):
    started = time.perf_counter()
    result = ilqr.solve(np.zeros(6), ilqr.hover_guess(N), cost, **bounds)
    wall = time.perf_counter() - started
    return result, {
        "J": result.cost, "iterations": result.iterations, "converged": result.converged, "reason": result.reason,
        "method": result.method, "wall_s": wall,
        "thrust_range_N": [float(result.u.min()), float(result.u.max())],
        "waypoint_state": result.z[:, 500].tolist(), "final_state": result.z[:, N].tolist(),
    }


def row(name, summary):
    wp, fin = summary["errors"]["waypoint"], summary["errors"]["final"]
    return (f"{name:24s} {100 * summary['success_rate']:6.0f}% {100 * summary['passed']['waypoint']:5.0f}% "
            f"{100 * summary['passed']['final']:5.0f}%  "
            f"{wp['position']['median']:6.3f} {wp['position']['max']:6.3f}  "
            f"{fin['position']['median']:6.3f} {fin['position']['p90']:6.3f} {fin['position']['max']:6.3f}  "
            f"{fin['angle']['median']:6.3f} {fin['angle']['max']:6.3f}  "
            f"{fin['velocity']['median']:6.3f} {fin['velocity']['max']:6.3f}  "
            f"{summary['mean_ms_per_step']:7.3f} {summary['worst_ms_per_call']:7.1f}")


HEADER = (f"{'controller':24s} {'success':>7} {'wp':>6} {'final':>6}  {'wp pos [m]':^13}  "
          f"{'final pos [m]':^20}  {'fin ang [rad]':^13}  {'fin vel':^13}  {'ms/step':>7} {'worst':>7}\n"
          f"{'':24s} {'':>7} {'':>6} {'':>6}  {'median':>6} {'max':>6}  {'median':>6} {'p90':>6} {'max':>6}  "
          f"{'median':>6} {'max':>6}  {'median':>6} {'max':>6}  {'mean':>7} {'ms':>7}")


def git_commit():
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                               capture_output=True, text=True).stdout.strip()
        return out.stdout.strip() + ("+uncommitted changes" if dirty else "")
    except OSError:
        return None


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=100, help="seeds 0..S-1 (default 100)")
    parser.add_argument("--skip-bounded", action="store_true", help="leave out the 0 <= u <= 10 N controllers")
    parser.add_argument("--output", type=Path, default=ROOT / "docs" / "robustness.json")
    args = parser.parse_args(argv)
    seeds = list(range(args.seeds))

    cost = ilqr.flip_cost()
    checks = ilqr.task_checks(cost)
    solves, plans = {}, {}
    plans["unbounded"], solves["flip_unbounded"] = timed_solve(cost)
    print(f"flip, unbounded: J = {solves['flip_unbounded']['J']:.2f} in {solves['flip_unbounded']['wall_s']:.2f} s "
          f"({solves['flip_unbounded']['iterations']} iterations, {solves['flip_unbounded']['method']})", flush=True)
    if not args.skip_bounded:
        plans["bounded"], solves["flip_bounded"] = timed_solve(cost, u_min=BOUNDS[0], u_max=BOUNDS[1])
        print(f"flip, {BOUNDS[0]:g} <= u <= {BOUNDS[1]:g} N: J = {solves['flip_bounded']['J']:.2f} in "
              f"{solves['flip_bounded']['wall_s']:.2f} s ({solves['flip_bounded']['iterations']} iterations, "
              f"{solves['flip_bounded']['reason']})", flush=True)

    controllers = {}
    for key, plan in plans.items():
        bounds = {} if key == "unbounded" else {"u_min": BOUNDS[0], "u_max": BOUNDS[1]}
        suffix = "" if key == "unbounded" else f", {BOUNDS[0]:g} <= u <= {BOUNDS[1]:g} N"
        controllers["fixed-gain" + suffix] = (lambda plan=plan: plan.policy)
        controllers["MPC" + suffix] = (lambda plan=plan, bounds=bounds:
                                       ilqr.mpc_controller(cost, u_init=plan.u, **MPC_SETTINGS, **bounds))

    results = {}
    print(f"\n{len(seeds)} seeds, flip with disturbance\n" + HEADER, flush=True)
    for name, make in controllers.items():
        started = time.perf_counter()
        study = ilqr.robustness_study(make, seeds, checks)
        summary = study.summary()
        summary["wall_s"] = time.perf_counter() - started
        summary["per_seed"] = {"success": study.success.tolist(),
                               "errors": {name: {metric: np.round(values, 6).tolist() for metric, values in errs.items()}
                                          for name, errs in study.errors.items()}}
        results[name] = summary
        print(row(name, summary), flush=True)

    report = {
        "generated_by": "benchmarks/robustness.py",
        "commit": git_commit(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
                    "numpy": np.__version__},
        "task": "flip (ilqr.flip_cost), z0 = 0, N = 1000, simulate(..., disturbance=True, seed=s)",
        "seeds": [seeds[0], seeds[-1]],
        "checks": [{"name": c.name, "step": c.step, "target": c.target.tolist(), "position_tol_m": c.position_tol,
                    "angle_tol_rad": c.angle_tol, "velocity_tol": c.velocity_tol} for c in checks],
        "mpc_settings": MPC_SETTINGS,
        "bounds_N": list(BOUNDS),
        "offline_solves": solves,
        "controllers": results,
        "notes": "per_seed lists follow the seeds in order; errors: position = distance in (x, y) [m], angle = |theta - theta_target| [rad], velocity = "
                 "largest of |vx|, |vy| [m/s], |omega| [rad/s]; ms per step = total controller time / control "
                 "steps; worst = slowest single call; the offline plan is not included in either.",
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
    print(f"\nwrote {args.output}")


if __name__ == "__main__":
    main()
