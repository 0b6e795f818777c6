"""The first run after an install: what Numba's compilation adds, cold cache against warm, back to back.

Each measurement runs in a fresh process with ``NUMBA_CACHE_DIR`` set to a new, empty folder
(cold: the kernels are compiled and cached there) and then again in another fresh process on the
same folder (warm: they are loaded).  Measured, for each of ``--runs`` pairs:

* the first ``ilqr.solve`` of the flip (imports included);
* the first real-time controller: ``mpc_controller`` on the flip with ``0 <= u <= 10`` N and
  the ground, and its first call (imports included);
* with ``--notebook``, ``project1.ipynb`` executed top to bottom in a fresh kernel.

Run from the repository root::

    python benchmarks/first_run.py                 # solve and controller, 3 pairs
    python benchmarks/first_run.py --notebook      # also the notebook (minutes)
    python benchmarks/first_run.py --json docs/first_run.json

The figure that matters is the difference ``cold - warm`` (the compilation), reported with its
median over the pairs; a busy machine stretches both, so read the machine's load beside it.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from benchmarks.robustness import git_commit  # noqa: E402  (the study's record of the commit)

SOLVE = """
import time
started = time.perf_counter()
import numpy as np
import ilqr
result = ilqr.solve(np.zeros(6), cost=ilqr.flip_cost())
assert result.converged, result.reason
print(time.perf_counter() - started)
"""

CONTROLLER = """
import time
started = time.perf_counter()
import numpy as np
import ilqr
from planar_quadrotor import mpc
ground = [-np.inf, -np.inf, 0.0, -np.inf, -np.inf, -np.inf]
controller = mpc.mpc_controller(ilqr.flip_cost(), u_min=0.0, u_max=10.0, z_min=ground)
controller(np.zeros(6), 0)
assert type(controller).__name__ == "RealTimeController", type(controller)
print(time.perf_counter() - started)
"""


def timed(code, cache):
    """Seconds that ``code`` reports, run in a fresh interpreter on the Numba cache folder ``cache``."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                         check=True)
    return float(out.stdout.strip().splitlines()[-1])


def notebook_seconds(cache):
    """Seconds to execute project1.ipynb in a fresh kernel that uses the Numba cache ``cache``."""
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(ROOT / "project1.ipynb", as_version=4)
    previous = os.environ.get("NUMBA_CACHE_DIR")
    os.environ["NUMBA_CACHE_DIR"] = str(cache)  # the kernel inherits it
    try:
        started = time.perf_counter()
        NotebookClient(nb, timeout=3600, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}).execute()
        return time.perf_counter() - started
    finally:
        if previous is None:
            os.environ.pop("NUMBA_CACHE_DIR", None)
        else:
            os.environ["NUMBA_CACHE_DIR"] = previous


def pairs(measure, runs, label):
    """``runs`` (cold, warm) pairs of ``measure(cache)``, each on a new cache folder; prints each."""
    out = []
    for r in range(runs):
        with tempfile.TemporaryDirectory(prefix="numba-cache-") as cache:
            cold = measure(cache)
            warm = measure(cache)
        out.append((cold, warm))
        print(f"{label:22s} run {r + 1}: cold {cold:7.2f} s  warm {warm:7.2f} s  compilation {cold - warm:6.2f} s",
              flush=True)
    return out


def summary(rows):
    cold, warm = [c for c, _ in rows], [w for _, w in rows]
    extra = [c - w for c, w in rows]
    return {"cold_s": cold, "warm_s": warm, "median_cold_s": statistics.median(cold),
            "median_warm_s": statistics.median(warm), "median_extra_s": statistics.median(extra)}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3, help="cold/warm pairs per measurement (default 3)")
    parser.add_argument("--notebook", action="store_true", help="also execute the notebook cold and warm")
    parser.add_argument("--notebook-runs", type=int, default=1)
    parser.add_argument("--json", type=Path, help="write the results to this file")
    args = parser.parse_args(argv)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    report = {"machine": {"date": time.strftime("%Y-%m-%d"), "platform": platform.platform(),
                          "cpus": os.cpu_count(), "python": platform.python_version(), "load_1min_at_start": load,
                          "commit": git_commit()}}
    report["first_solve"] = summary(pairs(lambda cache: timed(SOLVE, cache), args.runs, "first ilqr.solve"))
    report["first_controller"] = summary(pairs(lambda cache: timed(CONTROLLER, cache), args.runs,
                                               "first real-time call"))
    if args.notebook:
        report["notebook"] = summary(pairs(notebook_seconds, args.notebook_runs, "project1.ipynb"))
    for name, row in report.items():
        if name != "machine":
            print(f"{name:18s} median cold {row['median_cold_s']:7.2f} s, warm {row['median_warm_s']:7.2f} s, "
                  f"compilation {row['median_extra_s']:6.2f} s")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
