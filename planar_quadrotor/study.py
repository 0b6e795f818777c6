"""Robustness study: a controller flown over many disturbance seeds, scored against success checks.

The runs are independent, so :func:`robustness_study` can hand them to any
:class:`concurrent.futures.Executor` (``executor=``): a local
``ProcessPoolExecutor``, or a cluster's, e.g. ``dask.distributed``'s
``Client(...).get_executor()`` (dask is optional and never imported here).
The controller factory then travels to the workers by pickle: use a
module-level function, a ``functools.partial`` of one (e.g.
``functools.partial(mpc.mpc_controller, cost, reference=plan)``)
or :func:`policy_factory`, not a lambda or a nested function.
"""
from __future__ import annotations

import functools
import math
import pickle
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import NamedTuple, Optional

import numpy as np

from . import quadrotor
from .checks import as_array, as_count, as_positive
from .ocp import QuadraticCost
from .tasks import load_spec

__all__ = ["FLIGHT_OPTIONS", "call_time_statistics", "plot_study", "policy_factory", "robustness_study",
           "RobustnessResult", "SuccessCheck", "task_checks", "TaskChecks"]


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

    def evaluate(self, z):
        """``(errors, passed)`` of the states ``z (6, N+1)`` at ``step``: ``errors`` has ``position``
        (m), ``angle`` (rad) and, where checked, ``velocity`` (the largest of the three, m/s or rad/s)."""
        zn = z[:, self.step]
        errors = {"position": math.hypot(zn[0] - self.target[0], zn[2] - self.target[2]),
                  "angle": abs(zn[4] - self.target[4])}
        passed = errors["position"] <= self.position_tol and errors["angle"] <= self.angle_tol
        if self.velocity_tol is not None:
            errors["velocity"] = float(np.abs(zn[1::2] - self.target[1::2]).max())
            passed = passed and errors["velocity"] <= self.velocity_tol
        return errors, bool(passed)


class TaskChecks(list):
    """The success checks of a task (a list of :class:`SuccessCheck`), with ``model``, the robot its
    cost was made for (``cost.model``; None: the course robot), the plant
    :func:`robustness_study` flies by default."""

    def __init__(self, checks, model=None):
        super().__init__(checks)
        self.model = model


def task_checks(cost, waypoints=None, position_tol=0.1, angle_tol=0.1, velocity_tol=0.1):
    """Success checks of a benchmark task, read from its cost.

    One check ``"waypoint"`` (``"waypoint <n>"`` if several) per waypoint step
    (default: the spec's ``n_waypoint`` scaled to the cost's horizon, i.e. at
    the same fraction of it: 500 of 1000 steps, 125 of 250 for a task on a
    0.04 s grid, ``tasks.flip_cost(model)``) against ``z_ref[:, n]``, on
    position and angle only (the tasks put no weight on the velocities
    there), and ``"final"`` at ``N`` against ``z_ref[:, N]``, on position,
    angle and velocities.  Tolerances default to 10 cm, 0.1 rad, 0.1 m/s and rad/s.
    Returns a :class:`TaskChecks` (a list) that knows the cost's ``model``.
    """
    if not isinstance(cost, QuadraticCost) or cost.horizon_length is None or cost.z_ref.ndim != 2:
        raise ValueError("cost must be a QuadraticCost with a time-varying z_ref (a task with a horizon)")
    N = cost.horizon_length
    if waypoints is None:
        spec = load_spec()
        waypoints = [spec["n_waypoint"] if N == spec["N"] else round(spec["n_waypoint"] * N / spec["N"])]
    else:
        waypoints = list(waypoints)
    for n in waypoints:
        if as_count(n, "waypoints", 0) >= N:
            raise ValueError(f"waypoints must lie in 0..{N - 1}, got {n}")
    position_tol, angle_tol, velocity_tol = (as_positive(tol, name) for name, tol in (
        ("position_tol", position_tol), ("angle_tol", angle_tol), ("velocity_tol", velocity_tol)))
    checks = [SuccessCheck("waypoint" if len(waypoints) == 1 else f"waypoint {n}", int(n),
                           cost.z_ref[:, n].copy(), float(position_tol), float(angle_tol), None)
              for n in waypoints]
    checks.append(SuccessCheck("final", N, cost.z_ref[:, N].copy(), float(position_tol), float(angle_tol),
                               float(velocity_tol)))
    return TaskChecks(checks, cost.model)


def call_time_statistics(seconds):
    """``{"p50", "p99", "max"}`` in **ms** of controller call times given in seconds (any shape;
    numpy's default linear interpolation).  Raises ``ValueError`` if there are none."""
    times = np.asarray(seconds, dtype=float).ravel()
    if times.size == 0:
        raise ValueError("call_times is empty: the controller was never called")
    p50, p99 = np.percentile(times, [50, 99])
    return {"p50": 1e3 * float(p50), "p99": 1e3 * float(p99), "max": 1e3 * float(times.max())}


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
    (``(seeds, N)``), wall clock;  ``cpu_times``: the same calls' thread CPU
    time (``time.thread_time``; the wall time minus what the machine took
    away);  ``thrust_min``/``thrust_max``: the smallest and largest thrust
    of each run (N);  ``replans``: re-plans per run (None for a controller
    without ``replan_steps``);  ``trajectories``: ``(t, z, u)`` of every run
    if the study kept them, else None;  ``lowest_altitude``: the smallest
    ``y`` (m) of each run's states, ``z0`` included.
    """

    seeds: list
    checks: list
    success: np.ndarray
    passed: dict
    errors: dict
    step_times: np.ndarray
    thrust_min: np.ndarray
    thrust_max: np.ndarray
    replans: Optional[np.ndarray] = None
    trajectories: Optional[list] = field(default=None, repr=False)
    lowest_altitude: Optional[np.ndarray] = None
    cpu_times: Optional[np.ndarray] = None

    @property
    def success_rate(self):
        return float(np.mean(self.success))

    def within(self, u_min, u_max, floor):
        """Per seed: ``(success, thrust_inside, above_floor)`` of a constrained controller, whose
        run succeeds when the checks pass, every thrust lies in ``u_min..u_max`` and the lowest
        altitude is at least ``floor`` (m)."""
        inside = (self.thrust_min >= u_min) & (self.thrust_max <= u_max)
        above = self.lowest_altitude >= floor
        return self.success & inside & above, inside, above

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
        """JSON-ready dict of the rates, error statistics, lowest altitudes (m) and timings (ms)."""
        out = {
            "seeds": len(self.seeds),
            "success_rate": self.success_rate,
            "passed": {name: float(np.mean(p)) for name, p in self.passed.items()},
            "failed_seeds": [int(s) for s, ok in zip(self.seeds, self.success) if not ok],
            "errors": self.error_statistics,
            "mean_ms_per_step": 1e3 * self.mean_step_time,
            "worst_ms_per_call": 1e3 * self.worst_step_time,
            "thrust_range_N": [float(self.thrust_min.min()), float(self.thrust_max.max())],
            "ms_per_call": call_time_statistics(self.step_times),
            "calls_over_10ms": int(np.sum(self.step_times >= 0.01)),
        }
        if self.cpu_times is not None:
            out["cpu_ms_per_call"] = call_time_statistics(self.cpu_times)
        if self.lowest_altitude is not None:
            out["lowest_altitude_m"] = {"min": float(self.lowest_altitude.min()),
                                        "median": float(np.median(self.lowest_altitude))}
        if self.replans is not None:
            out["mean_replans_per_run"] = float(np.mean(self.replans))
        return out


class _Run(NamedTuple):
    """What one run of the study reports back (from a worker process, possibly)."""

    times: np.ndarray
    cpu_times: np.ndarray
    thrust_min: float
    thrust_max: float
    lowest_altitude: float
    replans: Optional[int]
    errors: dict
    passed: dict
    trajectory: Optional[tuple]


def _fly(make_controller, z0, N, seed, checks, keep_trajectory, flight):
    """One run of the study: a fresh controller, every call timed, the checks evaluated (picklable, module level);
    ``flight``: the options of ``quadrotor.simulate`` (the plant, the pushes, the sensors, a fault)."""
    controller = make_controller()
    if not callable(controller):
        raise ValueError("make_controller() must return a callable controller(z, i)")
    run_times, cpu_times = [], []

    def timed(z, i):
        started, cpu = time.perf_counter(), time.thread_time()
        u = controller(z, i)
        cpu_times.append(time.thread_time() - cpu)
        run_times.append(time.perf_counter() - started)
        return u

    t, z, u = quadrotor.simulate(z0, timed, N, seed=seed, **flight)
    steps = getattr(controller, "replan_steps", None)
    errors, passed = {}, {}
    for c in checks:
        errors[c.name], passed[c.name] = c.evaluate(z)
    return _Run(np.array(run_times), np.array(cpu_times), float(u.min()), float(u.max()), float(z[2].min()),
                None if steps is None else len(steps), errors, passed, (t, z, u) if keep_trajectory else None)


def policy_factory(result):
    """A picklable ``make_controller`` for :func:`robustness_study`: returns ``result.policy``.

    ``result``: an :class:`ILQRResult` (anything with a ``policy(z, i)``
    method); the fixed-gain law needs no state, so every run may share it.
    ``lambda: result.policy`` does the same but cannot be sent to worker
    processes (``executor=``).
    """
    if not callable(getattr(result, "policy", None)):
        raise ValueError(f"result must have a policy(z, i) method (an ILQRResult), got {type(result).__name__}")
    return functools.partial(getattr, result, "policy")


#: The options of ``quadrotor.simulate`` a study passes on (``flight``), with the study's defaults.
FLIGHT_OPTIONS = {"disturbance": True, "plant": None, "measurement_std": None, "delay_steps": 0, "fault": None,
                  "push_every": None}


def robustness_study(make_controller, seeds, checks, z0=None, horizon_length=None, keep_trajectories=False,
                     executor=None, **flight):
    """Run a controller over many disturbance seeds and score it against ``checks``.

    For each seed ``s``: ``quadrotor.simulate(z0, make_controller(), N, seed=s,
    **flight)`` with a fresh controller
    (a stateful MPC controller must not carry one run's plan into the next),
    every call timed; then each :class:`SuccessCheck` is evaluated on the
    states.  The runs are independent: with an ``executor`` they run there,
    concurrently, and the result is the same as the serial one, seed by seed
    and in seed order (every field but the timings).

    Parameters
    ----------
    make_controller : callable ``() -> controller(z, i)``.  Picklable if an
        ``executor`` is given: a module-level function, a ``functools.partial``
        of one (``functools.partial(mpc.mpc_controller, cost, **options)``,
        ``functools.partial(lqr.hover_controller, 1.0, 1.0)``) or
        :func:`policy_factory` -- not a lambda or a closure.
    seeds : iterable of ints (at least one).
    checks : list of :class:`SuccessCheck` (e.g. :func:`task_checks`).
    z0 : (6,), default the origin at rest.
    horizon_length : int, default the largest check step.
    keep_trajectories : bool, keep ``(t, z, u)`` of every run in ``result.trajectories``.
    executor : None or :class:`concurrent.futures.Executor`
        None: the runs one after the other in this process.  Otherwise one
        ``executor.submit`` per seed (e.g. ``ProcessPoolExecutor(2)``, or
        ``dask.distributed.Client(...).get_executor()`` on a cluster); the
        executor is not shut down.  Threads give no speed-up (the runs are
        Python-bound) and their timings include waiting for the GIL (with a
        ``ThreadPoolExecutor`` nothing is pickled, so any factory works).
    **flight : the options of ``quadrotor.simulate`` for every run (:data:`FLIGHT_OPTIONS`):
        ``disturbance`` (default True; False: every seed gives the same run), ``plant`` (the
        robot that flies: default the robot the checks' task was made for,
        ``task_checks(cost).model``, else the course robot; the controller keeps whatever
        model it was built with), ``measurement_std``, ``delay_steps``, ``fault`` (noisy
        measurements, a late actuator, a rotor that weakens in flight; default none),
        ``push_every``.  Any other name raises ``TypeError``.

    Returns
    -------
    RobustnessResult

    Raises
    ------
    ValueError
        Bad arguments (named), a ``make_controller`` or ``plant`` that cannot
        be pickled for an ``executor``; whatever a run raises is raised here.
    """
    if not callable(make_controller):
        raise TypeError("make_controller must be callable as make_controller() -> controller(z, i)")
    seeds = list(seeds)
    if not seeds:
        raise ValueError("seeds must contain at least one seed")
    unknown = sorted(set(flight) - set(FLIGHT_OPTIONS))
    if unknown:
        raise TypeError(f"robustness_study() got unexpected argument(s) {', '.join(unknown)} (the flight's options "
                        f"are simulate's {', '.join(FLIGHT_OPTIONS)})")
    flight = {**FLIGHT_OPTIONS, **flight}
    if flight["plant"] is None:
        flight["plant"] = getattr(checks, "model", None)  # the robot the task was made for (task_checks)
    plant = flight["plant"]
    checks = list(checks)
    if not checks or not all(isinstance(c, SuccessCheck) for c in checks):
        raise ValueError("checks must be a non-empty list of SuccessCheck")
    z0 = np.zeros(quadrotor.NUMBER_STATES) if z0 is None else as_array(z0, "z0", (quadrotor.NUMBER_STATES,))
    for c in checks:
        as_count(c.step, f"step of check {c.name!r}", 0)
    N = as_count(max(c.step for c in checks) if horizon_length is None else horizon_length,
                           "horizon_length", 1)
    if any(not 0 <= c.step <= N for c in checks):
        raise ValueError(f"every check step must lie in 0..horizon_length ({N})")
    if len({c.name for c in checks}) != len(checks):
        raise ValueError("check names must be distinct")
    checks = [c._replace(target=as_array(c.target, f"target of check {c.name!r}", (quadrotor.NUMBER_STATES,)))
              for c in checks]
    if plant is not None and not callable(getattr(plant, "step", None)):
        raise ValueError(f"plant must be a model with step(z, u) (e.g. quadrotor.model(...)), got {plant!r}")
    if executor is not None and not callable(getattr(executor, "submit", None)):
        raise ValueError(f"executor must be a concurrent.futures.Executor (with submit), got {executor!r}")

    if executor is None:
        runs = [_fly(make_controller, z0, N, seed, checks, keep_trajectories, flight) for seed in seeds]
    else:
        if not isinstance(executor, ThreadPoolExecutor):  # threads share the objects, others pickle them
            for name, value in (("make_controller", make_controller), ("plant", plant)):
                try:
                    pickle.dumps(value)
                except Exception as exc:  # lambdas, closures, local classes: PicklingError, AttributeError, ...
                    raise ValueError(f"{name} must be picklable to run on an executor (a module-level function "
                                     f"or a functools.partial of one, not a lambda or a closure): {exc}") from None
        futures = [executor.submit(_fly, make_controller, z0, N, seed, checks, keep_trajectories, flight)
                   for seed in seeds]
        try:
            runs = [future.result() for future in futures]
        except BaseException:
            for future in futures:
                future.cancel()
            raise

    passed = {c.name: np.array([run.passed[c.name] for run in runs], dtype=bool) for c in checks}
    success = np.logical_and.reduce([passed[c.name] for c in checks])
    errors = {c.name: {metric: np.array([run.errors[c.name][metric] for run in runs])
                       for metric in runs[0].errors[c.name]}
              for c in checks}
    replans = [run.replans for run in runs]
    return RobustnessResult(
        seeds=seeds, checks=checks, success=success, passed=passed, errors=errors,
        step_times=np.array([run.times for run in runs]), cpu_times=np.array([run.cpu_times for run in runs]),
        thrust_min=np.array([run.thrust_min for run in runs]), thrust_max=np.array([run.thrust_max for run in runs]),
        lowest_altitude=np.array([run.lowest_altitude for run in runs]),
        replans=None if None in replans else np.array(replans),
        trajectories=[run.trajectory for run in runs] if keep_trajectories else None)


# ---------------------------------------------------------------------------
# the stored study as a figure
# ---------------------------------------------------------------------------
def _short(name):
    """A controller's name on a few lines, for tick labels."""
    return name.replace(", ", "\n")


def plot_study(report, fig=None, realtime=None, period_ms=10.0):
    """The stored robustness study (``docs/robustness.json``) in three panels.

    (a) success per controller (bars; hatched: unconstrained controllers, whose
    success is the checks alone), with the bound on any controller's success
    (``report["push_bound"][name]["bound"]``, a black tick) where the report has one;
    (b) the lowest altitude of every run of each constrained controller (one dot per seed, a symmetric-log axis) against the
    study's floor ``report["floor_m"]`` and the ground; (c) the distribution of
    the per-call time of the real-time controllers: the share of calls slower
    than ``t`` against ``t`` on log axes (from ``call_ms_histogram``, at the
    bins' upper edges; its last bin holds every slower call) with the control
    period drawn.

    Parameters
    ----------
    report : dict
        The JSON of ``benchmarks/robustness.py`` (``controllers[name]`` with
        ``success_rate``, ``constrained``, ``per_seed["lowest_altitude_m"]``,
        ``call_ms_histogram``; ``floor_m``).
    fig : matplotlib.figure.Figure, optional
        Drawn into (cleared); default a new one (quadrotor.new_figure: pyplot's, shown once in Jupyter).
    realtime : list of str, optional
        Controllers of panel (c); default those whose name starts with ``"real-time"``.
    period_ms : float
        The control period [ms] drawn in (c).

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    ValueError
        A report without controllers, or a ``realtime`` name it does not have.
    """
    controllers = report.get("controllers") or {}
    if not controllers:
        raise ValueError("report has no controllers")
    names = list(controllers)
    realtime = [n for n in names if n.startswith("real-time")] if realtime is None else list(realtime)
    unknown = [n for n in realtime if n not in controllers]
    if unknown:
        raise ValueError(f"realtime names {unknown} are not controllers of the report ({names})")
    fig = quadrotor.new_figure((14, 4.8)) if fig is None else fig
    fig.clear()
    ax_s, ax_y, ax_t = fig.subplots(1, 3, width_ratios=(1.2, 1.5, 1))
    seeds = report["seeds"][1] - report["seeds"][0] + 1

    rates = [100 * controllers[n]["success_rate"] for n in names]
    colors = [f"C{k % 10}" for k in range(len(names))]
    bars = ax_s.barh(range(len(names)), rates, color=colors,
                     hatch=["" if controllers[n].get("constrained") else "//" for n in names])
    bounds = {n: 100 * b["bound"] for n, b in (report.get("push_bound") or {}).items() if n in controllers}
    ax_s.bar_label(bars, labels=["" if n in bounds else f"{r:.0f}%" for n, r in zip(names, rates)],
                   fontsize="small", padding=2)
    for k, n in enumerate(names):
        if n in bounds:  # the bound as a tick on the bar's row, both numbers right of it
            ax_s.text(max(rates[k], bounds[n]) + 2, k, f"{rates[k]:.0f}% (bound {bounds[n]:.0f}%)",
                      va="center", fontsize="small")
    if bounds:
        ax_s.plot(list(bounds.values()), [names.index(n) for n in bounds], "k|", ms=16, mew=2.5,
                  label="bound for any controller")
        ax_s.legend(fontsize="small", loc="lower right")
    ax_s.set_yticks(range(len(names)), names, fontsize="small")
    ax_s.invert_yaxis()
    ax_s.set(xlabel="runs that succeed [%]", xlim=(0, 135),
             title=f"(a) success, {seeds} seeds (hatched: unconstrained)")

    constrained = [n for n in names if controllers[n].get("constrained")]
    rng = np.random.default_rng(0)  # jitter only
    for k, n in enumerate(constrained):
        low = np.asarray(controllers[n]["per_seed"]["lowest_altitude_m"], dtype=float)
        ax_y.plot(k + rng.uniform(-0.25, 0.25, low.size), low, "o", ms=3, color=colors[names.index(n)], alpha=0.6)
    floor = report["floor_m"]
    ax_y.axhline(floor, color="r", lw=1.0, ls="--", label=f"floor y = {floor:g} m")
    ax_y.axhline(0.0, color="saddlebrown", lw=1.0, label="ground y = 0")
    ax_y.set_yscale("symlog", linthresh=0.01)
    ax_y.set_ylim(top=0.01)
    ax_y.set_xticks(range(len(constrained)), [_short(n) for n in constrained], fontsize="x-small")
    ax_y.set(ylabel="lowest altitude of the run [m] (symlog)", xlabel="constrained controller",
             title="(b) lowest altitude per run")
    ax_y.legend(fontsize="small")

    for n in realtime:
        hist = controllers[n]["call_ms_histogram"]
        edges, counts = np.asarray(hist["bins"], dtype=float), np.asarray(hist["counts"], dtype=float)
        slower = 100 * (1 - np.cumsum(counts) / counts.sum())  # share of calls above each bin's upper edge
        shown = slower > 0
        ax_t.step(edges[1:][shown], slower[shown], where="post", color=colors[names.index(n)], label=n)
    ax_t.axvline(period_ms, color="k", lw=1.0, ls="--", label=f"control period {period_ms:g} ms")
    ax_t.set(xscale="log", yscale="log", xlabel="time per controller call t [ms]", ylabel="calls slower than t [%]",
             title="(c) time per call (real-time MPC)", xlim=(0.1, max(30.0, 2 * period_ms)))
    ax_t.legend(fontsize="x-small")
    for ax in (ax_s, ax_y, ax_t):
        ax.grid(True, which="major", alpha=0.3)
    return fig
