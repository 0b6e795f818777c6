"""Benchmark: ``ilqr.solve`` and the real-time MPC against the solvers a DDP user reaches for, on our problem.

Run from the repository root (the peers are benchmark-only dependencies)::

    pip install -r benchmarks/requirements.txt     # crocoddyl, mim-solvers
    pip install --no-deps "tinympc>=0.0.8"         # a source build; its scipy<1.12 pin is unused (see there)
    python benchmarks/peers.py                     # everything (several minutes)
    python benchmarks/peers.py --quick             # the 2025 robot's flip (N = 250), 3 seeds (under a minute)
    python benchmarks/peers.py --json docs/peers.json

1. **Offline trajectory optimization**: the flip (``ilqr.flip_cost()``, N = 1000, dt = 0.01 s, z0 = 0),
   ``J = sum_{n<N} dz_n'Q_n dz_n + du_n'R du_n + dz_N'Q_N dz_N`` (no factor 1/2), the explicit Euler
   step of ``quadrotor.py``.  The peers see exactly this problem: :func:`action_model_class` is the
   quadrotor as a crocoddyl Python action model (``crocoddyl.ActionModelAbstract`` with ``calc`` and
   ``calcDiff``, the way a crocoddyl user adds a model without C++), one per time step (each has its
   reference and weights) and a terminal one, calling ``quadrotor.model()``'s ``step`` and
   ``linearize`` and the cost's arrays.

   * crocoddyl: FDDP (free), BoxFDDP with 0 <= u <= 10 N (the model's ``u_lb``/``u_ub``);
   * mim-solvers: SQP (free), CSQP with 0 <= u <= 10 N, and with 0..10 N plus y >= 0 (at steps 1..N),
     both as the model's inequality constraints ``g``;
   * each from two starts: the hover guess (controls at hover, states rolled out) and our state guess
     (``ilqr.state_guess``, controls at hover); both are reported and the better one counted;
   * ours: ``ilqr.solve(z0, cost=cost)``, with ``u_min=0, u_max=10`` and with the ground too.  Our J
     are the optima the others are compared with.

   **Cost convention.**  crocoddyl minimizes the sum of the nodes' ``data.cost`` and takes ``Lx``,
   ``Lu``, ``Lxx``, ``Luu``, ``Lxu`` as the exact first and second derivatives of that ``data.cost``
   (its second-order model is ``cost + Lx'dx + 1/2 dx'Lxx dx + ...``).  A factor 1/2 appears only
   where a model *writes* its cost so: ``crocoddyl.ActionModelLQR`` has ``data.cost = 1/2 x'Qx + ...``
   and ``Lxx = Q``; a residual cost with ``ActivationModelQuad`` has ``1/2 |r|^2``.  Our action model
   sets ``data.cost`` to our stage cost, no 1/2, so ``Lx = 2 Q_n dz``, ``Lxx = 2 Q_n``,
   ``Lu = 2 R du``, ``Luu = 2 R``, ``Lxu = 0``, and crocoddyl's total cost is our J.  Every J in the
   output is nevertheless recomputed in our convention, ``cost.total`` of the rollout of the
   returned controls (the solvers' own ``cost`` is reported beside it, with the largest dynamics gap
   of their state trajectory).

   **Time.**  Wall time of one solve (after a warm-up for ours, whose first solve compiles).  The
   action model accumulates the ``time.perf_counter`` time spent inside its ``calc`` and
   ``calcDiff``; the crossing from C++ into Python per call is measured separately (a
   ``problem.calc``/``problem.calcDiff`` pass over all nodes minus the time inside), and the
   callbacks' share of a solve counts both.  The **estimate** of the solver's time with a compiled
   model is ``wall - callback time + calls * (a compiled model's time per call)``, the latter
   measured on ``crocoddyl.ActionModelLQR(6, 2)`` nodes (C++, the same sizes; without the
   constraint rows, so a slight underestimate for CSQP).  It is an estimate, not a measurement.

2. **The real-time call against TinyMPC** (compiled ADMM), on a task both can fly: holding the
   course robot at rest at (0, 1) with 0 <= u <= 10 N, pushed once a second
   (``quadrotor.simulate(..., disturbance=True, seed=s)``, seeds 0..19, 1000 steps).  TinyMPC: the
   model linearized at hover, a window of 100 steps (101 knot points), thrust bounds as deviations
   from hover, default settings.  Ours: ``mpc.mpc_controller`` on a hover ``QuadraticCost`` with the
   same Q and R and a horizon of the flight plus a window (so no window shrinks), default settings.
   Per call: wall (``time.perf_counter``) and thread CPU (``time.thread_time``) times, p50, p99 and
   max; the calls over 10 ms wall are counted separately (this VM stalls now and then).  Both fly
   every seed in the same run, alternating which goes first.  TinyMPC 0.0.8 prints a line to stdout
   at every converged solve: the flights run with file descriptor 1 sent to /dev/null.  **Success**
   of a flight (the same test for both): every thrust within [0, 10] N, and the position within
   ``SUCCESS_RADIUS`` (0.3 m) of the target from ``SETTLE_STEPS`` (0.8 s) after each push until
   the next one lands (and to the end of the flight).
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import importlib
import importlib.metadata
import json
import math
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
import quadrotor  # noqa: E402
from planar_quadrotor import tasks  # noqa: E402

INF = np.inf
U_MIN, U_MAX = 0.0, 10.0
GROUND = tasks.GROUND  # y >= 0
CONSTRAINTS = {
    "free": {},
    "0<=u<=10": {"u_min": U_MIN, "u_max": U_MAX},
    "0<=u<=10, y>=0": {"u_min": U_MIN, "u_max": U_MAX, "z_min": GROUND},
}
#: Our optima of the full flip (checked by the run, printed beside what it finds).
EXPECTED_OPTIMA = {"free": 3197.307, "0<=u<=10": 3310.925}
#: The 2025 robot of ``--quick`` (``quadrotor_2025``'s), its flip on the 25 Hz grid (N = 250).
QUICK_ROBOT = {"mass": 0.45, "inertia": 0.09, "length": 0.14, "dt": 0.04}
MAX_ITERATIONS = 500  # the peers' iteration limit (ours: ilqr.solve's default, also 500)
QUICK_MAX_ITERATIONS = 100
STALL = 0.010  # s: calls slower than this (wall) are counted separately
FLIGHT_STEPS, WINDOW = 1000, 100
HOVER_TARGET = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
#: The hover weights of both controllers (diagonal: TinyMPC requires it).  Stiff on position and
#: velocity: with Q = I, R = I a push carries either controller about 0.9 m away; stiffer still and
#: TinyMPC's ADMM (default rho = 1) runs into its iteration limit in many calls.
HOVER_Q = np.diag([1000.0, 100.0, 1000.0, 100.0, 10.0, 1.0])
HOVER_R = np.eye(2)
SUCCESS_RADIUS = 0.3  # m
SETTLE_STEPS = 80  # steps after a push before the success radius applies (0.8 s)
PUSH_EVERY = 100

#: The peers: pip distribution, import name, what is run with it.
PEERS = {
    "crocoddyl": ("crocoddyl", "crocoddyl", "FDDP, BoxFDDP"),
    "mim_solvers": ("mim-solvers", "mim_solvers", "SQP, CSQP"),
    "tinympc": ("tinympc", "tinympc", "ADMM MPC"),
}


# ---------------------------------------------------------------------------
# the peers, imported on first use
# ---------------------------------------------------------------------------
def import_peer(name):
    """The peer's module; ``ImportError`` with the reason if it cannot be imported.

    mim_solvers' extension links against the Boost libraries that crocoddyl's import loads, so
    crocoddyl is imported first (alone, ``import mim_solvers`` fails to find libboost)."""
    if name == "mim_solvers":
        import_peer("crocoddyl")
    return importlib.import_module(PEERS[name][1])


def peer_status():
    """``{name: {"available", "version" or "reason", "distribution"}}`` for every peer."""
    out = {}
    for name, (dist, _, role) in PEERS.items():
        entry = {"distribution": dist, "runs": role}
        try:
            import_peer(name)
        except Exception as exc:  # noqa: BLE001 (any failure to load is a reason to skip)
            entry.update(available=False, reason=f"{type(exc).__name__}: {exc}")
        else:
            entry["available"] = True
            try:
                entry["version"] = importlib.metadata.version(dist)
            except importlib.metadata.PackageNotFoundError:
                entry["version"] = getattr(sys.modules[PEERS[name][1]], "__version__", "unknown")
        out[name] = entry
    return out


# ---------------------------------------------------------------------------
# statistics
# ---------------------------------------------------------------------------
def time_statistics(seconds, stall=STALL):
    """``{"calls", "p50", "p99", "max", "over_stall"}`` of call times given in seconds; the
    percentiles and max in **ms** (numpy's default linear interpolation), ``over_stall`` the number
    of calls slower than ``stall`` seconds.  ``ValueError`` if there are none."""
    times = np.asarray(seconds, dtype=float).ravel()
    if times.size == 0:
        raise ValueError("no call times")
    p50, p99 = np.percentile(times, [50, 99])
    return {"calls": int(times.size), "p50": 1e3 * float(p50), "p99": 1e3 * float(p99),
            "max": 1e3 * float(times.max()), "over_stall": int(np.count_nonzero(times > stall))}


# ---------------------------------------------------------------------------
# the problem
# ---------------------------------------------------------------------------
class FlipProblem:
    """The flip as every solver gets it: ``cost``, ``model``, ``z0``, ``N`` and the starts."""

    def __init__(self, quick=False):
        self.quick = quick
        self.model = quadrotor.model(**QUICK_ROBOT) if quick else quadrotor.model()
        self.cost = ilqr.flip_cost(self.model) if quick else ilqr.flip_cost()
        self.N = self.cost.horizon_length
        self.z0 = np.zeros(6)
        self.label = (f"flip, 2025 robot (m {QUICK_ROBOT['mass']}, dt {QUICK_ROBOT['dt']}), N = {self.N}" if quick
                      else f"flip, course robot, N = {self.N}, dt = {self.model.dt}")

    def rollout(self, u):
        """States ``(6, N+1)`` of the Euler step from ``z0`` under ``u (2, N)``."""
        z = np.empty((6, u.shape[1] + 1))
        z[:, 0] = self.z0
        for n in range(u.shape[1]):
            z[:, n + 1] = self.model.step(z[:, n], u[:, n])
        return z

    def starts(self):
        """``{"hover": (z, u, feasible), "state": (z, u, feasible)}``."""
        u = ilqr.hover_guess(self.N, self.model)
        return {"hover": (self.rollout(u), u, True),
                "state": (ilqr.state_guess(self.cost, self.z0, self.N, model=self.model), u.copy(), False)}

    def report(self, u, constraints):
        """J of the rollout of ``u`` (our convention) and the worst bound violation of ``u`` and it."""
        z = self.rollout(u)
        worst = 0.0
        if "u_min" in constraints:
            worst = max(worst, float(np.max(constraints["u_min"] - u)), float(np.max(u - constraints["u_max"])))
        if "z_min" in constraints:
            worst = max(worst, float(np.max(-z[2, 1:])))
        return float(self.cost.total(z, u)), max(worst, 0.0)

    def gap(self, z, u):
        """The largest dynamics defect ``|F(z_n, u_n) - z_{n+1}|`` of a state and control trajectory."""
        return float(max(np.abs(self.model.step(z[:, n], u[:, n]) - z[:, n + 1]).max() for n in range(u.shape[1])))


def relative(J, optimum):
    return (J - optimum) / abs(optimum)


# ---------------------------------------------------------------------------
# ours
# ---------------------------------------------------------------------------
def ours_rows(problem, runs=3):
    """``{label: row}`` of ``ilqr.solve`` on the three constraint sets (hover guess, default options);
    one warm-up, then the median wall time of ``runs`` solves."""
    rows = {}
    ilqr.solve(problem.z0, cost=problem.cost)  # compiles or loads the kernels
    for label, constraints in CONSTRAINTS.items():
        times = []
        for _ in range(max(runs, 1)):
            started = time.perf_counter()
            res = ilqr.solve(problem.z0, cost=problem.cost, **constraints)
            times.append(time.perf_counter() - started)
        J, violation = problem.report(res.u, constraints)
        rows[label] = {"solver": "ours (ilqr.solve)", "constraints": label, "start": "hover",
                       "iterations": int(res.iterations), "J": J, "J_solver": float(res.cost),
                       "converged": bool(res.converged), "reason": res.reason, "method": res.method,
                       "violation": violation, "wall_s": float(np.median(times)), "runs": len(times),
                       "callback_share": None, "gap": 0.0}
    return rows


# ---------------------------------------------------------------------------
# the quadrotor as a crocoddyl action model
# ---------------------------------------------------------------------------
class CallbackTimer:
    """Seconds spent inside the action models' ``calc`` and ``calcDiff`` and the number of calls."""

    __slots__ = ("calc_s", "diff_s", "calc_calls", "diff_calls")

    def __init__(self):
        self.reset()

    def reset(self):
        self.calc_s = self.diff_s = 0.0
        self.calc_calls = self.diff_calls = 0


@functools.lru_cache(maxsize=1)
def action_model_class():
    """``QuadrotorAction``, the quadrotor as a ``crocoddyl.ActionModelAbstract`` (defined on first use,
    so that this module imports without crocoddyl).

    ``QuadrotorAction(model, z_ref, Q, u_ref=None, R=None, *, u_limits=None, u_constraints=None,
    ground=False, timer=None)``: one node of the problem.  ``model``: a ``quadrotor.model()``;
    ``z_ref (6,)``, ``Q (6, 6)``: the state reference and weight of the node; ``u_ref (2,)``,
    ``R (2, 2)``: those of its control, None for the terminal node.  Bounds: ``u_limits=(lo, hi)``
    sets crocoddyl's control box ``u_lb``/``u_ub`` (BoxFDDP's); ``u_constraints=(lo, hi)`` adds ``u``
    to the inequality constraints ``g_lb <= g <= g_ub`` (mim-solvers' CSQP); ``ground=True`` adds
    ``y >= 0`` of the node's state to them.  ``timer``: a :class:`CallbackTimer` the calls add to.

    ``calc`` sets ``data.cost`` (our stage cost, no factor 1/2), ``data.xnext`` (``model.step``),
    ``data.g``; ``calcDiff`` sets ``Fx``, ``Fu`` (``model.linearize``), ``Lx = 2 Q dz``,
    ``Lu = 2 R du`` and ``Gx``, ``Gu``.  The constant derivatives (``Lxx = 2 Q``, ``Luu = 2 R``,
    ``Lxu = 0``, ``Gx``, ``Gu``) are written once, when the node's data is created.  The terminal
    node is called as ``calc(data, x)`` (no control).  mim-solvers 0.3 reads a terminal node's
    constraints from ``ng`` (not crocoddyl's ``ng_T``), so the terminal node declares them there.
    """
    crocoddyl = import_peer("crocoddyl")
    perf_counter = time.perf_counter

    class QuadrotorAction(crocoddyl.ActionModelAbstract):
        def __init__(self, model, z_ref, Q, u_ref=None, R=None, *, u_limits=None, u_constraints=None,
                     ground=False, timer=None):
            self.terminal = u_ref is None
            rows_u = 0 if (u_constraints is None or self.terminal) else 2
            ng = rows_u + (1 if ground else 0)
            crocoddyl.ActionModelAbstract.__init__(self, crocoddyl.StateVector(6), 2, 0, ng, 0)
            self.model = model
            self.z_ref = np.array(z_ref, dtype=float)
            self.Q = np.array(Q, dtype=float)
            self.u_ref = None if self.terminal else np.array(u_ref, dtype=float)
            self.R = None if self.terminal else np.array(R, dtype=float)
            self.timer = CallbackTimer() if timer is None else timer
            self.rows_u, self.ground, self.n_g = rows_u, bool(ground), ng
            if u_limits is not None and not self.terminal:
                self.u_lb = np.broadcast_to(np.asarray(u_limits[0], dtype=float), (2,)).copy()
                self.u_ub = np.broadcast_to(np.asarray(u_limits[1], dtype=float), (2,)).copy()
            if ng:
                lo, hi = [], []
                if rows_u:
                    lo += list(np.broadcast_to(np.asarray(u_constraints[0], dtype=float), (2,)))
                    hi += list(np.broadcast_to(np.asarray(u_constraints[1], dtype=float), (2,)))
                if ground:
                    lo.append(0.0)
                    hi.append(INF)
                self.g_lb, self.g_ub = np.array(lo), np.array(hi)
            self._Q2 = 2.0 * self.Q
            self._R2 = None if self.terminal else 2.0 * self.R

        def createData(self):
            data = crocoddyl.ActionDataAbstract(self)
            data.Lxx = self._Q2
            if not self.terminal:
                data.Luu = self._R2
                data.Lxu = np.zeros((6, 2))
            if self.n_g:
                Gx, Gu = np.zeros((self.n_g, 6)), np.zeros((self.n_g, 2))
                if self.rows_u:
                    Gu[:2] = np.eye(2)
                if self.ground:
                    Gx[-1, 2] = 1.0
                data.Gx, data.Gu = Gx, Gu
            return data

        def calc(self, data, x, u=None):
            started = perf_counter()
            dz = x - self.z_ref
            if self.terminal or u is None:
                data.cost = float(dz @ self.Q @ dz)
            else:
                du = u - self.u_ref
                data.cost = float(dz @ self.Q @ dz + du @ self.R @ du)
                data.xnext = self.model.step(x, u)
            if self.n_g:
                g = [u[0], u[1]] if (self.rows_u and u is not None) else [0.0, 0.0][:self.rows_u]
                if self.ground:
                    g.append(x[2])
                data.g = np.array(g)
            timer = self.timer
            timer.calc_s += perf_counter() - started
            timer.calc_calls += 1

        def calcDiff(self, data, x, u=None):
            started = perf_counter()
            data.Lx = self._Q2 @ (x - self.z_ref)
            if not (self.terminal or u is None):
                A, B = self.model.linearize(x, u)
                data.Fx, data.Fu = A, B
                data.Lu = self._R2 @ (u - self.u_ref)
            timer = self.timer
            timer.diff_s += perf_counter() - started
            timer.diff_calls += 1

    return QuadrotorAction


def shooting_problem(problem, constraints, bounds_as, timer):
    """The crocoddyl ``ShootingProblem`` of ``problem`` with one :func:`action_model_class` node per
    step; the control bounds of ``constraints`` as crocoddyl's box (``bounds_as="limits"``) or as
    inequality constraints (``"constraints"``), the ground as constraints."""
    crocoddyl = import_peer("crocoddyl")
    Action = action_model_class()
    zr, Q, ur, R = problem.cost.expanded(problem.N)
    bounds = (constraints["u_min"], constraints["u_max"]) if "u_min" in constraints else None
    ground = "z_min" in constraints
    if ground and bounds_as != "constraints":
        raise ValueError("the ground is a state constraint: bounds_as must be 'constraints'")
    limits = bounds if bounds_as == "limits" else None
    rows = bounds if bounds_as == "constraints" else None
    running = [Action(problem.model, zr[n], Q[n], ur[n], R[n], u_limits=limits, u_constraints=rows,
                      ground=ground and n >= 1, timer=timer) for n in range(problem.N)]
    terminal = Action(problem.model, zr[problem.N], Q[problem.N], ground=ground, timer=timer)
    return crocoddyl.ShootingProblem(problem.z0, running, terminal)


@functools.lru_cache(maxsize=4)
def compiled_call_seconds(N, passes=20):
    """Seconds per node of ``problem.calc`` and ``problem.calcDiff`` on ``crocoddyl.ActionModelLQR(6, 2)``
    nodes (C++): a compiled model's cost per call, for the estimate.  The median of ``passes``."""
    crocoddyl = import_peer("crocoddyl")
    lqr = crocoddyl.ActionModelLQR(6, 2, False)
    prob = crocoddyl.ShootingProblem(np.zeros(6), [lqr] * N, lqr)
    xs, us = [np.ones(6)] * (N + 1), [np.ones(2)] * N
    calc, diff = [], []
    for _ in range(passes):
        started = time.perf_counter()
        prob.calc(xs, us)
        calc.append(time.perf_counter() - started)
        started = time.perf_counter()
        prob.calcDiff(xs, us)
        diff.append(time.perf_counter() - started)
    return float(np.median(calc)) / (N + 1), float(np.median(diff)) / (N + 1)


def crossing_seconds(prob, timer, xs, us, passes=5):
    """The time per call spent outside our ``calc``/``calcDiff`` bodies in a pass over the nodes (the
    C++ to Python crossing, argument conversion and crocoddyl's loop): the smallest of ``passes``
    after a warm-up pass (the first passes of a process are slower)."""
    prob.calc(xs, us)
    prob.calcDiff(xs, us)
    calc, diff = [], []
    for _ in range(passes):
        timer.reset()
        started = time.perf_counter()
        prob.calc(xs, us)
        calc.append((time.perf_counter() - started - timer.calc_s) / timer.calc_calls)
        started = time.perf_counter()
        prob.calcDiff(xs, us)
        diff.append((time.perf_counter() - started - timer.diff_s) / timer.diff_calls)
    timer.reset()
    return max(min(calc), 0.0), max(min(diff), 0.0)


#: (peer, solver label, solver class name, constraint set, how the control bounds are given)
PEER_SOLVERS = (
    ("crocoddyl", "crocoddyl FDDP", "SolverFDDP", "free", None),
    ("crocoddyl", "crocoddyl BoxFDDP", "SolverBoxFDDP", "0<=u<=10", "limits"),
    ("mim_solvers", "mim-solvers SQP", "SolverSQP", "free", None),
    ("mim_solvers", "mim-solvers CSQP", "SolverCSQP", "0<=u<=10", "constraints"),
    ("mim_solvers", "mim-solvers CSQP", "SolverCSQP", "0<=u<=10, y>=0", "constraints"),
)
#: The solvers' settings reported with their results (all left at their defaults).
SETTING_NAMES = ("th_stop", "termination_tolerance", "eps_abs", "eps_rel", "max_qp_iters", "use_filter_line_search")


def solve_peer(problem, peer, class_name, label, bounds_as, start, max_iterations):
    """One peer solve from one start: a row of iterations, J (ours, of the rollout), the solver's own
    cost, the gap, convergence, wall time, the callbacks' share and the compiled-model estimate."""
    module = import_peer(peer)
    constraints = CONSTRAINTS[label]
    timer = CallbackTimer()
    prob = shooting_problem(problem, constraints, bounds_as or "limits", timer)
    z, u, feasible = problem.starts()[start]
    xs, us = [c.copy() for c in z.T], [c.copy() for c in u.T]
    cross_calc, cross_diff = crossing_seconds(prob, timer, xs, us)
    solver = getattr(module, class_name)(prob)
    settings = {k: getattr(solver, k) for k in SETTING_NAMES if hasattr(solver, k)}
    timer.reset()
    started = time.perf_counter()
    if peer == "crocoddyl":
        converged = solver.solve(xs, us, max_iterations, feasible)
    else:
        converged = solver.solve(xs, us, max_iterations, False)  # mim-solvers ignores is_feasible
    wall = time.perf_counter() - started
    inside = timer.calc_s + timer.diff_s
    callbacks = inside + timer.calc_calls * cross_calc + timer.diff_calls * cross_diff
    lqr_calc, lqr_diff = compiled_call_seconds(problem.N)
    compiled = wall - callbacks + timer.calc_calls * lqr_calc + timer.diff_calls * lqr_diff
    u_opt = np.array(solver.us).T
    z_opt = np.array(solver.xs).T
    final = {k: float(getattr(solver, k)) for k in ("stop", "KKT") if hasattr(solver, k)}
    J, violation = problem.report(u_opt, constraints)
    return {"solver": f"{peer_label(peer)} {class_name[6:]}", "constraints": label, "start": start,
            "iterations": int(solver.iter), "J": J, "J_solver": float(solver.cost), "converged": bool(converged),
            "violation": violation, "gap": problem.gap(z_opt, u_opt), "wall_s": wall,
            "calc_calls": timer.calc_calls, "calcDiff_calls": timer.diff_calls,
            "inside_callbacks_s": inside, "crossing_per_call_us": [1e6 * cross_calc, 1e6 * cross_diff],
            "callbacks_s": callbacks, "callback_share": callbacks / wall, "inside_share": inside / wall,
            "compiled_estimate_s": compiled, "compiled_per_call_us": [1e6 * lqr_calc, 1e6 * lqr_diff],
            "settings": settings, "final_criteria": final, "max_iterations": max_iterations}


def peer_label(peer):
    return PEERS[peer][0]


def peer_rows(problem, peer, max_iterations, optima):
    """Every solver of ``peer`` from both starts: ``{key: {"hover": row, "state": row, "better": start}}``,
    each row with its J relative to our optimum of the same constraints (``optima[label]``)."""
    out = {}
    warm_up(problem, peer)
    for owner, name, class_name, label, bounds_as in PEER_SOLVERS:
        if owner != peer:
            continue
        key = f"{name}, {label}"
        entry = {}
        for start in ("hover", "state"):
            row = solve_peer(problem, peer, class_name, label, bounds_as, start, max_iterations)
            row["J_relative"] = relative(row["J"], optima[label])
            entry[start] = row
        entry["better"] = better_start(entry["hover"], entry["state"])
        out[key] = entry
    return out


def warm_up(problem, peer, iterations=3):
    """A few untimed iterations of the peer's first solver on ``problem`` (the first solve of a process
    runs slower: its callbacks take about 1.4 times as long per call)."""
    owner, _, class_name, label, bounds_as = next(entry for entry in PEER_SOLVERS if entry[0] == peer)
    prob = shooting_problem(problem, CONSTRAINTS[label], bounds_as or "limits", CallbackTimer())
    z, u, feasible = problem.starts()["hover"]
    solver = getattr(import_peer(peer), class_name)(prob)
    solver.solve([c.copy() for c in z.T], [c.copy() for c in u.T], iterations, feasible)


def better_start(hover, state):
    """The start whose solve is better: converged before not converged, then the lower J (rollout,
    our convention; within 1e-9 relative they tie and the faster wins)."""
    if hover["converged"] != state["converged"]:
        return "hover" if hover["converged"] else "state"
    if abs(hover["J"] - state["J"]) > 1e-9 * max(abs(hover["J"]), abs(state["J"]), 1.0):
        return "hover" if hover["J"] < state["J"] else "state"
    return "hover" if hover["wall_s"] <= state["wall_s"] else "state"


# ---------------------------------------------------------------------------
# part 2: the real-time call
# ---------------------------------------------------------------------------
@contextlib.contextmanager
def quiet_stdout():
    """File descriptor 1 to /dev/null (TinyMPC's C++ solve prints a line at every converged solve)."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(devnull)
        os.close(saved)


class TimedController:
    """``controller(z, i)`` timed per call: ``wall`` (perf_counter) and ``cpu`` (thread_time) seconds."""

    def __init__(self, controller):
        self.controller, self.wall, self.cpu = controller, [], []

    def __call__(self, z, i):
        wall0, cpu0 = time.perf_counter(), time.thread_time()
        u = self.controller(z, i)
        cpu1, wall1 = time.thread_time(), time.perf_counter()
        self.wall.append(wall1 - wall0)
        self.cpu.append(cpu1 - cpu0)
        return u


class TinyMPCHover:
    """TinyMPC holding ``target`` at hover: the course model linearized there, ``window`` steps
    (``window + 1`` knot points), the thrust bounds as deviations from hover, default settings.
    ``iterations``, ``solved``: TinyMPC's ADMM iterations and convergence flag of every call."""

    def __init__(self, target=HOVER_TARGET, Q=HOVER_Q, R=HOVER_R, window=WINDOW, u_min=U_MIN, u_max=U_MAX):
        tinympc = import_peer("tinympc")
        self.target, self.u_star = np.asarray(target, float), quadrotor.U_HOVER.copy()
        A, B = quadrotor.get_linearization(self.target, self.u_star)
        self.solver = tinympc.TinyMPC()
        self.solver.setup(A, B, np.asarray(Q, float), np.asarray(R, float), window + 1,
                          u_min=np.full(2, float(u_min)) - self.u_star, u_max=np.full(2, float(u_max)) - self.u_star)
        self.iterations, self.solved = [], []
        settings = self.solver.settings
        self.settings = {"rho": float(self.solver.rho), **{k: getattr(settings, k) for k in dir(settings)
                                                            if not k.startswith("_")}}

    def __call__(self, z, i):
        self.solver.set_x0(np.asarray(z, float) - self.target)
        controls = self.solver.solve()["controls"]
        solution = self.solver._solver.solution
        self.iterations.append(int(solution.iter))
        self.solved.append(bool(solution.solved))
        return self.u_star + controls


def hover_cost(steps=FLIGHT_STEPS + WINDOW, target=HOVER_TARGET, Q=HOVER_Q, R=HOVER_R):
    """The hover task as a ``QuadraticCost`` with a horizon: ``target`` tiled over ``steps + 1`` states."""
    return ilqr.QuadraticCost(np.tile(np.asarray(target, float)[:, None], (1, steps + 1)), Q, quadrotor.U_HOVER, R)


def ours_hover(cost=None, window=WINDOW, target=HOVER_TARGET):
    """Our real-time MPC on the hover cost, thrust limits 0..10 N, default settings."""
    from planar_quadrotor import mpc

    cost = hover_cost(target=target) if cost is None else cost
    # the offline plan starts at the target
    return mpc.mpc_controller(cost, horizon_length=window, u_min=U_MIN, u_max=U_MAX, z0=np.asarray(target, float))


def flight_success(z, u, target=HOVER_TARGET, radius=SUCCESS_RADIUS, settle=SETTLE_STEPS, every=PUSH_EVERY,
                   u_min=U_MIN, u_max=U_MAX):
    """``(success, worst settled error in m, thrust range)`` of a pushed hover flight ``z (6, N+1)``,
    ``u (2, N)``.  The pushes land on the states ``1, 1 + every, ...``; from ``settle`` steps after
    each until the next lands (and to the end) the distance to ``target`` in (x, y) must stay within
    ``radius``, and every thrust within ``[u_min, u_max]`` (to 1e-9)."""
    steps = np.arange(z.shape[1])
    settled = (steps >= 1) & ((steps - 1) % every >= settle)
    error = np.hypot(z[0] - target[0], z[2] - target[2])
    worst = float(error[settled].max()) if settled.any() else 0.0
    in_bounds = bool(u.min() >= u_min - 1e-9 and u.max() <= u_max + 1e-9)
    return bool(worst <= radius and in_bounds), worst, [float(u.min()), float(u.max())]


def realtime_rows(seeds, steps=FLIGHT_STEPS):
    """Ours and TinyMPC over the pushed hover flights of ``seeds`` in one run (alternating which flies
    first): per controller the per-call wall and CPU statistics, the successes and the flights."""
    makers = {"ours (mpc_controller)": ours_hover, "TinyMPC": TinyMPCHover}
    records = {name: {"wall": [], "cpu": [], "flights": [], "settings": None} for name in makers}
    for k, seed in enumerate(seeds):
        order = list(makers) if k % 2 == 0 else list(makers)[::-1]
        for name in order:
            inner = makers[name]()
            timed = TimedController(inner)
            with quiet_stdout():
                _, z, u = quadrotor.simulate(HOVER_TARGET, timed, steps, disturbance=True, seed=seed)[:3]
            ok, worst, thrust = flight_success(z, u)
            flight = {"seed": int(seed), "success": ok, "worst_settled_error_m": worst, "thrust": thrust,
                      "max_error_m": float(np.hypot(z[0] - HOVER_TARGET[0], z[2] - HOVER_TARGET[2]).max())}
            if isinstance(inner, TinyMPCHover):
                flight["admm_iterations_max"] = int(max(inner.iterations))
                flight["admm_iterations_median"] = float(np.median(inner.iterations))
                flight["not_solved_calls"] = int(len(inner.solved) - sum(inner.solved))
            records[name]["wall"].append(timed.wall)
            records[name]["cpu"].append(timed.cpu)
            records[name]["flights"].append(flight)
            records[name]["settings"] = controller_settings(inner)
    out = {}
    for name, rec in records.items():
        flights = rec["flights"]
        out[name] = {"wall_ms": time_statistics(rec["wall"]), "cpu_ms": time_statistics(rec["cpu"]),
                     "successes": sum(f["success"] for f in flights), "flights": len(flights),
                     "worst_settled_error_m": max(f["worst_settled_error_m"] for f in flights),
                     "settings": rec["settings"], "per_flight": flights}
    return out


def controller_settings(controller):
    """A controller's tuning for the record: TinyMPC's settings, our ``RealTimeSettings`` as a dict."""
    settings = getattr(controller, "settings", None)
    if isinstance(settings, dict) or settings is None:
        return settings
    try:
        return dataclasses.asdict(settings)
    except TypeError:
        return repr(settings)


# ---------------------------------------------------------------------------
# output
# ---------------------------------------------------------------------------
def commit():
    """``git rev-parse --short HEAD`` of the checkout, whether its tree has local changes and their
    paths (``git status --porcelain``; read-only)."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
        status = subprocess.run(["git", "status", "--porcelain"], cwd=ROOT, capture_output=True, text=True,
                                check=True).stdout.splitlines()
    except (OSError, subprocess.CalledProcessError):
        return {"commit": None, "dirty": None, "local_changes": None}
    return {"commit": head, "dirty": bool(status), "local_changes": [line.strip() for line in status]}


def machine():
    return {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
            "numpy": np.__version__, "processor": platform.processor() or platform.machine()}


def plain(value):
    """``value`` with numpy scalars and arrays as JSON types, non-finite floats as None."""
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return plain(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer, int)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    return value


def fmt_share(row):
    share = row.get("callback_share")
    return "    -" if share is None else f"{100 * share:4.0f}%"


def print_trajectory_row(row, optimum):
    compiled = row.get("compiled_estimate_s")
    print(f"{row['solver']:22s} {row['constraints']:15s} {row['start']:6s} {row['iterations']:5d} "
          f"{row['J']:13.4f} {relative(row['J'], optimum):+10.2e} {'yes' if row['converged'] else 'no':>4s} "
          f"{row['gap']:8.1e} {row['violation']:8.1e} {row['wall_s']:8.2f} {fmt_share(row)} "
          + (f"{compiled:8.2f}" if compiled is not None else f"{'-':>8s}"))


def trajectory_part(problem, status, max_iterations, runs):
    """Ours and every available peer on ``problem``; prints the table and returns the JSON part."""
    print(f"\n1. offline trajectory optimization: {problem.label}; J in our convention (no 1/2), "
          f"of the rollout; peers at most {max_iterations} iterations")
    print(f"{'solver':22s} {'constraints':15s} {'start':6s} {'iters':>5s} {'J':>13s} {'J-J* rel':>10s} "
          f"{'conv':>4s} {'gap':>8s} {'viol':>8s} {'wall s':>8s} {'cb %':>5s} {'compiled':>8s}")
    ours = ours_rows(problem, runs)
    optima = {label: row["J"] for label, row in ours.items()}
    for label, row in ours.items():
        print_trajectory_row(row, optima[label])
    out = {"problem": problem.label, "N": problem.N, "dt": problem.model.dt, "max_iterations": max_iterations,
           "optima": optima, "ours": ours, "peers": {}, "skipped": {}}
    if not problem.quick:
        out["expected_optima"] = EXPECTED_OPTIMA
        out["optima_match_expected"] = {k: abs(optima[k] - v) < 1e-3 for k, v in EXPECTED_OPTIMA.items()}
    for peer in ("crocoddyl", "mim_solvers"):
        if not status[peer]["available"]:
            out["skipped"][peer] = status[peer]["reason"]
            print(f"{peer_label(peer)}: skipped ({status[peer]['reason']})")
            continue
        rows = peer_rows(problem, peer, max_iterations, optima)
        for entry in rows.values():
            for start in ("hover", "state"):
                print_trajectory_row(entry[start], optima[entry[start]["constraints"]])
        out["peers"].update(rows)
    if out["peers"]:
        counts = {"hover": 0, "state": 0}
        for entry in out["peers"].values():
            counts[entry["better"]] += 1
        out["better_start_count"] = counts
        lqr_calc, lqr_diff = compiled_call_seconds(problem.N)
        out["compiled_model_per_call_us"] = {"calc": 1e6 * lqr_calc, "calcDiff": 1e6 * lqr_diff,
                                             "model": "crocoddyl.ActionModelLQR(6, 2), problem.calc/calcDiff"}
        print(f"better start per peer solver: hover {counts['hover']}, state guess {counts['state']}")
        print(f"cb %: share of the wall time in the action model's Python calc/calcDiff (inside plus the "
              f"C++-to-Python crossing); compiled: ESTIMATED wall time with a compiled model (wall - "
              f"callbacks + calls x {1e6 * lqr_calc:.2f}/{1e6 * lqr_diff:.2f} us per calc/calcDiff of "
              f"crocoddyl.ActionModelLQR(6, 2))")
    return out


def realtime_part(status, seeds, steps):
    """Ours against TinyMPC on the pushed hover; prints the table and returns the JSON part."""
    setup = {"task": "hold the course robot at rest at (0, 1), pushed once a second", "seeds": list(seeds),
             "steps": steps, "window": WINDOW, "Q_diagonal": np.diag(HOVER_Q), "R_diagonal": np.diag(HOVER_R),
             "u_bounds": [U_MIN, U_MAX], "stall_s": STALL,
             "success": f"every thrust in [{U_MIN:g}, {U_MAX:g}] N and |(x, y) - (0, 1)| <= {SUCCESS_RADIUS} m "
                        f"from {SETTLE_STEPS} steps after each push until the next lands (and to the end)"}
    if not status["tinympc"]["available"]:
        print(f"\n2. real-time call: TinyMPC skipped ({status['tinympc']['reason']})")
        return {"setup": setup, "skipped": status["tinympc"]["reason"]}
    print(f"\n2. real-time call, pushed hover at (0, 1), 0..10 N, window {WINDOW}, {len(seeds)} flights of {steps} "
          f"steps each (times in ms per call)")
    rows = realtime_rows(seeds, steps)
    print(f"{'controller':22s} {'success':>8s} {'wall p50':>8s} {'p99':>7s} {'max':>7s} {'>10ms':>6s} "
          f"{'cpu p50':>8s} {'p99':>7s} {'max':>7s} {'>10ms':>6s} {'worst err m':>11s}")
    for name, row in rows.items():
        w, c = row["wall_ms"], row["cpu_ms"]
        print(f"{name:22s} {row['successes']:>3d}/{row['flights']:<4d} {w['p50']:8.3f} {w['p99']:7.3f} "
              f"{w['max']:7.2f} {w['over_stall']:6d} {c['p50']:8.3f} {c['p99']:7.3f} {c['max']:7.2f} "
              f"{c['over_stall']:6d} {row['worst_settled_error_m']:11.3f}")
    print(f"success: {setup['success']}")
    return {"setup": setup, "controllers": rows}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="the 2025 robot's flip (N = 250), peers at most 100 iterations, 3 seeds")
    parser.add_argument("--seeds", type=int, default=None, help="pushed flights (default 20, quick 3)")
    parser.add_argument("--json", type=Path, help="write the results to this file")
    args = parser.parse_args(argv)
    seeds = range(args.seeds if args.seeds is not None else (3 if args.quick else 20))
    status = peer_status()
    out = {"machine": machine(), "date": time.strftime("%Y-%m-%d %H:%M:%S"), **commit(), "quick": args.quick,
           "peers": status}
    print(f"{out['date']}, commit {out['commit']}{' (local changes)' if out['dirty'] else ''}, "
          f"{out['machine']['cpus']} CPUs, {out['machine']['platform']}, numpy {np.__version__}")
    for name, entry in status.items():
        print(f"  {entry['distribution']}: " + (entry["version"] if entry["available"] else f"unavailable ({entry['reason']})"))
    problem = FlipProblem(quick=args.quick)
    max_iterations = QUICK_MAX_ITERATIONS if args.quick else MAX_ITERATIONS
    out["trajectory"] = trajectory_part(problem, status, max_iterations, runs=1 if args.quick else 3)
    out["realtime"] = realtime_part(status, seeds, FLIGHT_STEPS)
    if args.json:
        args.json.write_text(json.dumps(plain(out), indent=1) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")
    return out


if __name__ == "__main__":
    main()
