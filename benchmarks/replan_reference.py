"""Does re-planning the reference with the learned model bring the heavier plant's rows to their bound?

Run from the repository root (about 12 minutes for 300 seeds)::

    python benchmarks/replan_reference.py [--seeds 300] [--first-seed 0] [--at 100]
                                          [--json docs/replan_reference.json]

The real-time controller plans its windows with the filter's model (it learns the plant's mass and
inertia within a second), but the reference it tracks beyond the window, and whose cost-to-go ends each
window, is planned offline on the nominal robot.  This flies the two heavier-plant rows of
``benchmarks/robustness.py`` (10 % heavier, 20 % more inertia; exact state, and noise with one step of
delay) with three references, on the same seeds:

* **nominal**: ``mpc.reference_plan`` on the course robot (what the study flies);
* **re-planned**: the nominal one until step ``--at``, then ``mpc.reference_plan`` on
  ``controller.prediction_model`` (the filter's robot at that call), set by
  ``RealTimeController.set_reference``;
* **true plant**: ``mpc.reference_plan`` on the heavier plant itself, known before take-off: the most
  any re-plan of the reference can bring.

Success counts the checks, the thrust limits and the ground, as in the study.  The re-plan is a full
offline solve (its seconds are reported); in flight it belongs to a planner beside the control loop, and
this script measures success, not time per call.  Beside them, the heavier plant's bound on the same
seeds (``robustness.push_bound``: the share of the last pushes any thrust within the limits could still
correct from rest on the target; the noise row is stated against it too).  Writes the JSON and prints a
table.
"""
from __future__ import annotations

import argparse
import functools
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import ilqr  # noqa: E402
import quadrotor  # noqa: E402
from planar_quadrotor import mpc, study  # noqa: E402
from robustness import GROUND, HEAVY, LIMITS, NOISE, git_commit, machine, push_bound, run  # noqa: E402

CONSTRAINED = dict(LIMITS, z_min=GROUND)


class ReplannedAt:
    """``controller(y, i)``: the real-time MPC on the nominal reference, which after its call at step ``at``
    re-plans the reference on the model its filter has learned and tracks that one from then on; the offline
    seconds of the re-plan are appended to ``seconds`` (a list the study's runs share: it keeps no controller)."""

    def __init__(self, controller, cost, at, seconds):
        self.controller, self.cost, self.at, self.seconds = controller, cost, at, seconds

    def __call__(self, y, i):
        u = self.controller(y, i)
        if i == self.at:
            reference = mpc.reference_plan(self.cost, model=self.controller.prediction_model, **CONSTRAINED)
            self.controller.set_reference(reference)
            self.seconds.append(reference.seconds)
        return u


def replanned(tracking, cost, at, seconds):
    """A fresh :class:`ReplannedAt` around ``tracking()`` (the study's factory)."""
    return ReplannedAt(tracking(), cost, at, seconds)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=300, help="how many seeds (default 300)")
    parser.add_argument("--first-seed", type=int, default=0, metavar="F", help="seeds F..F+S-1 (default 0)")
    parser.add_argument("--at", type=int, default=100, help="the step after whose call the reference is re-planned")
    parser.add_argument("--json", type=Path, default=ROOT / "docs" / "replan_reference.json")
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.first_seed < 0 or not 0 <= args.at < 1000:
        parser.error("--seeds >= 1, --first-seed >= 0 and 0 <= --at < 1000")
    commit = git_commit()
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    cost = ilqr.flip_cost()
    checks = study.task_checks(cost)
    heavy = quadrotor.model(**HEAVY)
    nominal = mpc.reference_plan(cost, **CONSTRAINED)
    true_plant = mpc.reference_plan(cost, model=heavy, **CONSTRAINED)
    sensed = {"measurement_std": NOISE, "delay_steps": 1}
    rows = {"heavier plant": {}, "heavier plant, noise and delay": sensed}
    print(f"{len(seeds)} seeds {seeds[0]}..{seeds[-1]}, re-plan after the call at step {args.at}", flush=True)
    out = {}
    for row, sensors in rows.items():
        def tracking(reference):
            return functools.partial(mpc.mpc_controller, cost, reference=reference, checks=checks, **CONSTRAINED,
                                     **sensors)

        seconds = []
        factories = {"nominal": tracking(nominal),
                     "re-planned": functools.partial(replanned, tracking(nominal), cost, args.at, seconds),
                     "true plant": tracking(true_plant)}
        out[row] = {}
        for name, factory in factories.items():
            _, summary = run(f"{row}: {name}", factory, seeds, checks, True, plant=heavy, **sensors)
            out[row][name] = {"success_rate": summary["success_rate"], "failed_seeds": summary["failed_seeds"],
                              "lowest_altitude_m": summary["lowest_altitude_m"]["min"]}
        out[row]["re-planned"]["replan_s"] = {"median": float(np.median(seconds)), "max": float(np.max(seconds))}
    bound = push_bound(cost, checks[-1], seeds, heavy)
    print(f"\nsuccess on seeds {seeds[0]}..{seeds[-1]} (checks, 0..10 N, y >= -0.05 m):")
    print(f"{'row':32s} {'nominal':>8s} {'re-planned':>10s} {'true plant':>10s} {'bound':>7s}")
    for row, results in out.items():
        print(f"{row:32s} " + " ".join(f"{100 * results[k]['success_rate']:>{w}.1f}%"
                                       for k, w in (("nominal", 7), ("re-planned", 9), ("true plant", 9)))
              + f" {100 * bound['bound']:6.1f}%")
    report = {"generated_by": "benchmarks/replan_reference.py", "commit": commit,
              "date": time.strftime("%Y-%m-%d %H:%M:%S"), "machine": machine(), "seeds": [seeds[0], seeds[-1]],
              "replan_after_step": args.at, "heavier_plant": HEAVY, "rows": out, "bound": bound}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
