"""Robustness study: a controller flown over many disturbance seeds, scored against success checks."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import NamedTuple, Optional

import numpy as np

import quadrotor
from ocp import QuadraticCost
from tasks import load_spec


class SuccessCheck(NamedTuple):
    """A success criterion at one step of a run.

    ``step``: index into the simulated states;  ``target (6,)``;  the run
    passes when the distance in (x, y) is at most ``position_tol`` (m),
    ``|theta - theta_target|`` at most ``angle_tol`` (rad, not wrapped: the
    flip must end at 2 pi, turned once) and, unless ``velocity_tol`` is None,
    each of ``|vx - vx_target|``, ``|vy - vy_target|`` (m/s) and
    ``|omega - omega_target|`` (rad/s) at most ``velocity_tol``.
    """

    name: str
    step: int
    target: np.ndarray
    position_tol: float
    angle_tol: float
    velocity_tol: Optional[float] = None


def task_checks(cost, waypoints=None, position_tol=0.1, angle_tol=0.1, velocity_tol=0.1):
    """Success checks of a benchmark task, read from its cost.

    One check ``"waypoint"`` (``"waypoint <n>"`` if several) per waypoint step
    (default: the spec's ``n_waypoint``, 500) against ``z_ref[:, n]``, on
    position and angle only (the tasks put no weight on the velocities
    there), and ``"final"`` at ``N`` against ``z_ref[:, N]``, on position,
    angle and velocities.  Tolerances default to 10 cm, 0.1 rad, 0.1 m/s and rad/s.
    """
    if not isinstance(cost, QuadraticCost) or cost.horizon_length is None or cost.z_ref.ndim != 2:
        raise ValueError("cost must be a QuadraticCost with a time-varying z_ref (a task with a horizon)")
    N = cost.horizon_length
    waypoints = [load_spec()["n_waypoint"]] if waypoints is None else list(waypoints)
    for n in waypoints:
        if quadrotor.as_count(n, "waypoints", 0) >= N:
            raise ValueError(f"waypoints must lie in 0..{N - 1}, got {n}")
    for name, tol in (("position_tol", position_tol), ("angle_tol", angle_tol), ("velocity_tol", velocity_tol)):
        if not (isinstance(tol, (int, float, np.floating, np.integer)) and not isinstance(tol, bool)
                and np.isfinite(tol) and tol > 0):
            raise ValueError(f"{name} must be a positive number, got {tol!r}")
    checks = [SuccessCheck("waypoint" if len(waypoints) == 1 else f"waypoint {n}", int(n),
                           cost.z_ref[:, n].copy(), float(position_tol), float(angle_tol), None)
              for n in waypoints]
    checks.append(SuccessCheck("final", N, cost.z_ref[:, N].copy(), float(position_tol), float(angle_tol),
                               float(velocity_tol)))
    return checks


def _statistics(values):
    """``median``, ``p90`` (numpy's default linear interpolation) and ``max`` of a sample."""
    values = np.asarray(values, dtype=float)
    return {"median": float(np.median(values)), "p90": float(np.percentile(values, 90)),
            "max": float(values.max())}


@dataclass
class RobustnessResult:
    """Outcome of :func:`robustness_study`; arrays have one entry per seed.

    ``success``: every check passed;  ``passed[name]``: that check passed;
    ``errors[name]``: dict of ``position`` (m), ``angle`` (rad) and, where
    checked, ``velocity`` (largest of the three, m/s or rad/s) errors;
    ``step_times``: seconds per control step, every call of every run
    (``(seeds, N)``);  ``u_min``/``u_max``: the smallest and largest thrust
    of each run (N);  ``replans``: re-plans per run (None for a controller
    without ``replan_steps``);  ``trajectories``: ``(t, z, u)`` of every run
    if the study kept them, else None.
    """

    seeds: list
    checks: list
    success: np.ndarray
    passed: dict
    errors: dict
    step_times: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    replans: Optional[np.ndarray] = None
    trajectories: Optional[list] = field(default=None, repr=False)

    @property
    def success_rate(self):
        return float(np.mean(self.success))

    @property
    def error_statistics(self):
        """``{check: {metric: {"median", "p90", "max"}}}``."""
        return {name: {metric: _statistics(v) for metric, v in errs.items()} for name, errs in self.errors.items()}

    @property
    def mean_step_time(self):
        """Seconds per control step: all time spent in the controller / all control steps."""
        return float(self.step_times.mean())

    @property
    def worst_step_time(self):
        """Seconds of the slowest single controller call."""
        return float(self.step_times.max())

    def summary(self):
        """JSON-ready dict of the rates, error statistics and timings (ms)."""
        out = {
            "seeds": len(self.seeds),
            "success_rate": self.success_rate,
            "passed": {name: float(np.mean(p)) for name, p in self.passed.items()},
            "failed_seeds": [int(s) for s, ok in zip(self.seeds, self.success) if not ok],
            "errors": self.error_statistics,
            "mean_ms_per_step": 1e3 * self.mean_step_time,
            "worst_ms_per_call": 1e3 * self.worst_step_time,
            "thrust_range_N": [float(self.u_min.min()), float(self.u_max.max())],
        }
        if self.replans is not None:
            out["mean_replans_per_run"] = float(np.mean(self.replans))
        return out


def robustness_study(make_controller, seeds, checks, z0=None, horizon_length=None, disturbance=True,
                     keep_trajectories=False):
    """Run a controller over many disturbance seeds and score it against ``checks``.

    For each seed ``s``: ``quadrotor.simulate(z0, make_controller(), N,
    disturbance=disturbance, seed=s)`` with a fresh controller (a stateful
    MPC controller must not carry one run's plan into the next), every call
    timed; then each :class:`SuccessCheck` is evaluated on the states.

    Parameters
    ----------
    make_controller : callable ``() -> controller(z, i)``.
    seeds : iterable of ints (at least one).
    checks : list of :class:`SuccessCheck` (e.g. :func:`task_checks`).
    z0 : (6,), default the origin at rest.
    horizon_length : int, default the largest check step.
    disturbance : bool, passed to ``simulate`` (False: every seed gives the same run).
    keep_trajectories : bool, keep ``(t, z, u)`` of every run in ``result.trajectories``.

    Returns
    -------
    RobustnessResult
    """
    if not callable(make_controller):
        raise ValueError("make_controller must be callable as make_controller() -> controller(z, i)")
    seeds = list(seeds)
    if not seeds:
        raise ValueError("seeds must contain at least one seed")
    checks = list(checks)
    if not checks or not all(isinstance(c, SuccessCheck) for c in checks):
        raise ValueError("checks must be a non-empty list of SuccessCheck")
    z0 = np.zeros(quadrotor.NUMBER_STATES) if z0 is None else quadrotor.as_array(z0, "z0", (quadrotor.NUMBER_STATES,))
    for c in checks:
        quadrotor.as_count(c.step, f"step of check {c.name!r}", 0)
    N = quadrotor.as_count(max(c.step for c in checks) if horizon_length is None else horizon_length,
                           "horizon_length", 1)
    if any(not 0 <= c.step <= N for c in checks):
        raise ValueError(f"every check step must lie in 0..horizon_length ({N})")
    if len({c.name for c in checks}) != len(checks):
        raise ValueError("check names must be distinct")
    checks = [c._replace(target=quadrotor.as_array(c.target, f"target of check {c.name!r}", (quadrotor.NUMBER_STATES,)))
              for c in checks]

    errors = {c.name: {"position": [], "angle": []} | ({} if c.velocity_tol is None else {"velocity": []})
              for c in checks}
    passed = {c.name: [] for c in checks}
    times, lows, highs, replans, trajectories = [], [], [], [], []
    for seed in seeds:
        controller = make_controller()
        if not callable(controller):
            raise ValueError("make_controller() must return a callable controller(z, i)")
        run_times = []

        def timed(z, i, controller=controller, run_times=run_times):
            started = time.perf_counter()
            u = controller(z, i)
            run_times.append(time.perf_counter() - started)
            return u

        t, z, u = quadrotor.simulate(z0, timed, N, disturbance=disturbance, seed=seed)
        if keep_trajectories:
            trajectories.append((t, z, u))
        times.append(run_times)
        lows.append(u.min())
        highs.append(u.max())
        steps = getattr(controller, "replan_steps", None)
        replans.append(None if steps is None else len(steps))
        for c in checks:
            zn = z[:, c.step]
            e_pos = math.hypot(zn[0] - c.target[0], zn[2] - c.target[2])
            e_ang = abs(zn[4] - c.target[4])
            ok = e_pos <= c.position_tol and e_ang <= c.angle_tol
            errors[c.name]["position"].append(e_pos)
            errors[c.name]["angle"].append(e_ang)
            if c.velocity_tol is not None:
                e_vel = float(np.abs(zn[1::2] - c.target[1::2]).max())
                errors[c.name]["velocity"].append(e_vel)
                ok = ok and e_vel <= c.velocity_tol
            passed[c.name].append(ok)
    passed = {name: np.array(p, dtype=bool) for name, p in passed.items()}
    success = np.logical_and.reduce([passed[c.name] for c in checks])
    errors = {name: {k: np.array(v) for k, v in errs.items()} for name, errs in errors.items()}
    return RobustnessResult(seeds, checks, success, passed, errors, np.array(times), np.array(lows),
                            np.array(highs), None if None in replans else np.array(replans),
                            trajectories if keep_trajectories else None)
