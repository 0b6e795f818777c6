"""Per-call cost of the drop-in functions students loop over, against the course module's way.

Run from the repository root::

    python benchmarks/drop_in.py [--calls 20000] [--repeats 7] [--json docs/drop_in.json]

The peer is the course module's ``get_next_state`` (and a ``get_linearization``
in the same style), written here from its formulas: unpack ``z``, fill a
``np.zeros`` derivative entry by entry, return ``z + dydt * DELTA_T``.  Both
are timed in this process, interleaved, ``--repeats`` times over ``--calls``
calls each; the table gives the median microseconds per call and the ratio
ours / peer (below 1: ours is faster).  Every call of ours checks its inputs
(shape, dtype, finiteness); the peer checks nothing.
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
import quadrotor  # noqa: E402

MASS, INERTIA, LENGTH, GRAVITY, DT = 0.6, 0.15, 0.2, 9.81, 0.01


def course_next_state(z, u):
    """The course module's step: a derivative filled entry by entry, one Euler step."""
    vx, vy, theta, omega = z[1], z[3], z[4], z[5]
    dydt = np.zeros([6])
    dydt[0] = vx
    dydt[1] = (-(u[0] + u[1]) * np.sin(theta)) / MASS
    dydt[2] = vy
    dydt[3] = ((u[0] + u[1]) * np.cos(theta) - MASS * GRAVITY) / MASS
    dydt[4] = omega
    dydt[5] = (LENGTH * (u[0] - u[1])) / INERTIA
    return z + dydt * DT


def course_linearization(z, u):
    """Jacobians in the same style: zero matrices filled entry by entry."""
    A = np.zeros([6, 6])
    B = np.zeros([6, 2])
    A[0, 0] = A[1, 1] = A[2, 2] = A[3, 3] = A[4, 4] = A[5, 5] = 1.0
    A[0, 1] = A[2, 3] = A[4, 5] = DT
    A[1, 4] = -DT * (u[0] + u[1]) * np.cos(z[4]) / MASS
    A[3, 4] = -DT * (u[0] + u[1]) * np.sin(z[4]) / MASS
    B[1, 0] = B[1, 1] = -DT * np.sin(z[4]) / MASS
    B[3, 0] = B[3, 1] = DT * np.cos(z[4]) / MASS
    B[5, 0] = DT * LENGTH / INERTIA
    B[5, 1] = -DT * LENGTH / INERTIA
    return A, B


def per_call(fn, z, u, calls):
    started = time.perf_counter()
    for _ in range(calls):
        fn(z, u)
    return (time.perf_counter() - started) / calls * 1e6


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--json", type=Path, help="write the results to this file")
    args = parser.parse_args(argv)
    z, u = np.array([0.3, -1.0, 2.0, 0.5, 0.7, -0.2]), np.array([2.0, 3.5])
    np.testing.assert_allclose(quadrotor.get_next_state(z, u), course_next_state(z, u), rtol=1e-14)
    for a, b in zip(quadrotor.get_linearization(z, u), course_linearization(z, u)):
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-16)
    pairs = {"get_next_state": (quadrotor.get_next_state, course_next_state),
             "get_linearization": (quadrotor.get_linearization, course_linearization)}
    print(f"{platform.processor() or platform.machine()}, Python {platform.python_version()}, numpy {np.__version__}; "
          f"median of {args.repeats} x {args.calls} calls, interleaved")
    print(f"{'function':18s} {'ours [us]':>10} {'course [us]':>12} {'ratio':>6}")
    out = {"machine": {"date": time.strftime("%Y-%m-%d"), "platform": platform.platform(), "cpus": os.cpu_count(),
                       "python": platform.python_version(), "numpy": np.__version__},
           "calls": args.calls, "repeats": args.repeats, "functions": {}}
    for name, (ours, peer) in pairs.items():
        times = {"ours": [], "peer": []}
        for _ in range(args.repeats):
            times["ours"].append(per_call(ours, z, u, args.calls))
            times["peer"].append(per_call(peer, z, u, args.calls))
        a, b = statistics.median(times["ours"]), statistics.median(times["peer"])
        out["functions"][name] = {"ours_us": a, "course_us": b}
        print(f"{name:18s} {a:10.2f} {b:12.2f} {a / b:6.2f}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
