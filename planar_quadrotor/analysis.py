"""Metrics, printed tables and figure descriptions for the course notebook's parts.

The notebook's cells call these so that each shows one scenario: a call, its
numbers, its figure. Conventions as everywhere in the project: a state
trajectory ``z`` is ``(6, N+1)`` (``[x, vx, y, vy, theta, omega]``), a control
trajectory ``u`` is ``(2, N)``, times ``t`` are ``(N+1,)`` in s.

* metrics: :func:`rms`, :func:`distance_to`, :func:`position_error`,
  :func:`settle_time`, :func:`reference_mismatch`, :func:`quadratic_model_error`;
* tables (a :class:`Table` prints as aligned text): :func:`compare_hover_weights`
  (Part 2), :func:`circle_linearization`, :func:`tracking_table`,
  :func:`seed_study` (Part 3), :func:`replay_table`, :func:`solver_table` (Part 4),
  :func:`constrained_plans_table`, :func:`flight_table`, :func:`study_table`,
  :func:`stored_study_summary` (Part 5), :func:`plan_table` (Part 6, with
  :func:`check_errors`; call times through ``study.call_time_statistics``);
* Part 5 figures: :func:`plot_paths`, :func:`plot_thrusts`, :func:`plot_estimation`,
  :func:`plot_estimation_error` (the study's figure is ``study.plot_study``);
* figures: :func:`figure_description` and :func:`enable_figure_alt_text`
  (alternative text of the figures in the HTML report, see ``html_report``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import quadrotor, study

__all__ = ["check_errors", "circle_linearization", "Column", "compare_hover_weights", "constrained_plans_table",
           "distance_to", "enable_figure_alt_text", "figure_description", "flight_table", "plan_table",
           "plot_estimation", "plot_estimation_error", "plot_paths", "plot_thrusts", "position_error",
           "quadratic_model_error", "reference_mismatch", "replay_table", "replay_under_disturbance", "rms",
           "seed_study", "settle_time", "solver_table", "stored_study_summary", "study_table", "Table",
           "tracking_metrics", "tracking_table"]


# --------------------------------------------------------------------------- metrics
def rms(e):
    """Root mean square of all entries of ``e`` (any shape), as a float."""
    return float(np.sqrt(np.mean(np.square(e))))


def distance_to(z, point):
    """Distance in the plane from ``point = (x, y)`` [m] at every step: ``(N+1,)`` for ``z (6, N+1)``."""
    z = np.asarray(z, dtype=float)
    return np.hypot(z[0] - point[0], z[2] - point[1])


def position_error(z, z_ref):
    """Planar position error ``|(x, y) - (x_ref, y_ref)|`` [m] per step, ``(N+1,)``; ``z, z_ref (6, N+1)``."""
    z, z_ref = np.asarray(z, dtype=float), np.asarray(z_ref, dtype=float)
    return np.hypot(z[0] - z_ref[0], z[2] - z_ref[2])


def settle_time(t, z, target, tol=0.05):
    """First time after which the robot stays within ``tol`` [m] of ``target = (x, y)``.

    Parameters
    ----------
    t : (N+1,) array
        Times [s].
    z : (6, N+1) array
        States.
    target : (2,) sequence
        Target position ``(x, y)`` [m].
    tol : float
        Distance [m].

    Returns
    -------
    float
        ``0.0`` if it is never farther, ``inf`` if it is still farther at the last step,
        else the time of the step after the last one farther than ``tol``.
    """
    far = np.nonzero(distance_to(z, target) > tol)[0]
    return 0.0 if far.size == 0 else (np.inf if far[-1] == len(t) - 1 else float(t[far[-1] + 1]))


def reference_mismatch(z_ref, u_ref, step=quadrotor.step):
    """How far a reference is from being a trajectory: ``c_n = F(z_ref_n, u_ref_n) - z_ref_{n+1}``.

    Parameters
    ----------
    z_ref : (6, N+1) array
    u_ref : (2, N) array
    step : callable
        One step of the model, ``step(z (6,), u (2,)) -> (6,)``.

    Returns
    -------
    (6, N) array
        The affine term of the tracking LQR's linearization (zero for a feasible reference).
    """
    z_ref, u_ref = np.asarray(z_ref, dtype=float), np.asarray(u_ref, dtype=float)
    nxt = np.array([step(z_ref[:, n], u_ref[:, n]) for n in range(u_ref.shape[1])]).T
    return nxt - z_ref[:, 1:]


def quadratic_model_error(cost, z, u, seed=0):
    """``J(z + dz, u + du)`` minus the cost's quadratic model around ``(z, u)``, for a random ``(dz, du)``.

    ``dz, du`` are standard normal (``numpy.random.default_rng(seed)``), drawn in that order.
    The model is ``J + 2 q.dz + 2 r.du + dz'Q dz + du'R du`` from ``cost.quadratic_approximation``
    (the project's one convention, no factor 1/2); for a quadratic cost the difference is rounding only.

    Parameters
    ----------
    cost : ocp.QuadraticCost
    z : (6, N+1) array
    u : (2, N) array
    seed : int

    Returns
    -------
    float
    """
    qa = cost.quadratic_approximation(z, u)
    rng = np.random.default_rng(seed)
    dz, du = rng.normal(size=z.shape), rng.normal(size=u.shape)
    model = (cost.total(z, u) + 2 * np.sum(qa.q.T * dz) + 2 * np.sum(qa.r.T * du)
             + np.einsum("in,nij,jn->", dz, qa.Q, dz) + np.einsum("in,nij,jn->", du, qa.R, du))
    return cost.total(z + dz, u + du) - model


# --------------------------------------------------------------------------- tables
@dataclass(frozen=True)
class Column:
    """One column of a :class:`Table`.

    ``key`` names the row entry; ``fmt`` is a format spec (``".3f"``; ``""`` for ``str``);
    text columns are left-aligned unless ``align=">"``.
    """

    key: str
    header: str
    width: int
    fmt: str = ""
    align: str = ""

    def cell(self, value):
        """The formatted entry, ``width`` characters (or more)."""
        text = format(value, self.fmt) if self.fmt else str(value)
        align = self.align or ("<" if self.fmt in ("", "s") and not isinstance(value, (int, float)) else ">")
        return format(text, f"{align}{self.width}")

    def head(self):
        """The header, aligned like the entries."""
        align = self.align or ("<" if self.fmt in ("", "s") else ">")
        return format(self.header, f"{align}{self.width}")


@dataclass
class Table:
    """Rows (dicts) under columns; ``print(table)`` shows them aligned, ``title`` first if given."""

    columns: list
    rows: list = field(default_factory=list)
    title: str = ""

    def __str__(self):
        lines = [self.title] if self.title else []
        lines.append(" ".join(c.head() for c in self.columns).rstrip())
        lines += [" ".join(c.cell(row[c.key]) for c in self.columns).rstrip() for row in self.rows]
        return "\n".join(lines)

    def column(self, key):
        """The entries of column ``key``, as a list."""
        return [row[key] for row in self.rows]


def compare_hover_weights(choices, target=(1.0, 1.0), horizon_length=1000, seed=1):
    """Part 2: the hover LQR for several weights, a step from the origin and a disturbed hold.

    Parameters
    ----------
    choices : dict
        ``label -> (Q (6, 6), R (2, 2))``.
    target : (2,) sequence
        Hover position ``(x0, y0)`` [m].
    horizon_length : int
        Steps of each simulation.
    seed : int
        Disturbance seed of the hold run (started at the target).

    Returns
    -------
    Table
        Per weight: 5 cm settle time of the step [s], its thrust range [N], and the
        largest distance from the target in the disturbed run [m].
    """
    from . import lqr

    table = Table([Column("label", "weights", 34), Column("settle", "settle [s]", 10, ".2f"),
                   Column("u_max", "max u [N]", 9, ".2f"), Column("u_min", "min u [N]", 9, ".2f"),
                   Column("max_dist", "disturbed max dist [m]", 22, ".3f")])
    for label, (Q, R) in choices.items():
        ctrl = lqr.hover_controller(target[0], target[1], Q, R)
        t, z, u = quadrotor.simulate(np.zeros(6), ctrl, horizon_length)
        _, zd, _ = quadrotor.simulate(ctrl.z_target, ctrl, horizon_length, disturbance=True, seed=seed)
        table.rows.append(dict(label=label, settle=settle_time(t, z, target), u_max=u.max(), u_min=u.min(),
                               max_dist=distance_to(zd, target).max()))
    return table


def circle_linearization(thetas, horizon_length=1000):
    """Part 3: the Jacobians and the mismatch ``c_n`` along ``lqr.circle_reference(theta)``.

    Parameters
    ----------
    thetas : sequence of float
        Constant reference angles [rad].
    horizon_length : int

    Returns
    -------
    Table
        Per angle: the largest change of ``A_n``, ``B_n`` along the circle, the entries of
        ``A`` and ``B`` that the tilt sets, and the range of ``c_n`` on vx and vy [m/s].
    """
    from . import lqr

    table = Table([Column("theta", "theta_ref", 9, ".4f"), Column("dA", "max|A_n - A_0|", 14),
                   Column("dB", "max|B_n - B_0|", 14), Column("A_vx", "A[vx, th]", 9, ".4f"),
                   Column("A_vy", "A[vy, th]", 9, ".4f"), Column("B_vx", "B[vx]", 17, align=">"),
                   Column("B_vy", "B[vy]", 17, align=">"),
                   Column("c_vx_min", "c_n vx min", 10, ".4f"), Column("c_vx_max", "c_n vx max", 10, ".4f"),
                   Column("c_vy_min", "c_n vy min", 10, ".4f"), Column("c_vy_max", "c_n vy max", 10, ".4f")],
                  title="along lqr.circle_reference(theta_ref): A_n, B_n and the mismatch c_n (vx, vy in m/s)")
    for theta in thetas:
        z_ref, u_ref = lqr.circle_reference(theta, horizon_length=horizon_length)
        A_n, B_n = quadrotor.get_linearization(z_ref[:, :-1], u_ref)
        c = reference_mismatch(z_ref, u_ref)
        table.rows.append(dict(theta=theta, dA=np.abs(A_n - A_n[0]).max(), dB=np.abs(B_n - B_n[0]).max(),
                               A_vx=A_n[0, 1, 4], A_vy=A_n[0, 3, 4], B_vx=B_n[0, 1], B_vy=B_n[0, 3],
                               c_vx_min=c[1].min(), c_vx_max=c[1].max(), c_vy_min=c[3].min(), c_vy_max=c[3].max()))
    return table


def tracking_metrics(z_ref, z, u, second_half_from=None):
    """Errors of one tracking run.

    Parameters
    ----------
    z_ref, z : (6, N+1) arrays
    u : (2, N) array
    second_half_from : int, optional
        First step of the window of ``mean_theta`` (default ``(N+1) // 2``: 500 for N = 1000).

    Returns
    -------
    dict
        ``rms_pos``, ``max_pos`` [m], ``rms_theta`` [rad], ``mean_theta`` (mean theta from
        step ``second_half_from`` on) [rad], ``u_min``, ``u_max`` [N].
    """
    pos = position_error(z, z_ref)
    second_half_from = z.shape[1] // 2 if second_half_from is None else second_half_from
    return dict(rms_pos=rms(pos), max_pos=pos.max(), rms_theta=rms(z[4] - z_ref[4]),
                mean_theta=z[4, second_half_from:].mean(), u_min=u.min(), u_max=u.max())


def tracking_table(runs):
    """Part 3: :func:`tracking_metrics` of runs ``(theta_ref, disturbed) -> (z_ref, t, z, u)``, as a :class:`Table`."""
    table = Table([Column("theta", "theta_ref", 9, ".4f"), Column("disturbed", "disturbed", 9, align=">"),
                   Column("rms_pos", "RMS pos [m]", 11, ".3f"), Column("max_pos", "max pos [m]", 11, ".3f"),
                   Column("rms_theta", "RMS theta err [rad]", 19, ".3f"),
                   Column("mean_theta", "mean theta, t>5 s [rad]", 23, ".3f"),
                   Column("u_min", "u min [N]", 9, ".2f"), Column("u_max", "u max [N]", 9, ".2f")])
    for (theta, disturbed), (z_ref, t, z, u) in runs.items():
        table.rows.append(dict(theta=theta, disturbed=str(disturbed), **tracking_metrics(z_ref, z, u)))
    return table


def seed_study(z_ref, u_ref, weights, R, seeds=range(10)):
    """Part 3: the tracking LQR under the disturbance of several seeds, per state weight.

    Parameters
    ----------
    z_ref : (6, N+1) array
    u_ref : (2, N) array
    weights : dict
        ``label -> Q (6, 6)``.
    R : (2, 2) array
    seeds : iterable of int

    Returns
    -------
    Table
        Per weight: median and largest RMS position error [m] over the seeds, the number
        of runs that turn over (``|theta| > pi`` at some step) and the RMS error per seed.
    """
    from . import lqr

    seeds = list(seeds)
    table = Table([Column("label", "weights", 27), Column("median", "median RMS pos [m]", 18, ".3f"),
                   Column("max", "max RMS pos [m]", 15, ".3f"), Column("flipped", "runs with |theta| > pi", 22, "d"),
                   Column("per_seed", "RMS pos per seed [m]", 20)])
    for label, Q in weights.items():
        tracker = lqr.tracking_controller(z_ref, u_ref, Q, R)
        zs = [quadrotor.simulate(z_ref[:, 0], tracker, u_ref.shape[1], disturbance=True, seed=s)[1] for s in seeds]
        errs = [rms(position_error(z, z_ref)) for z in zs]
        table.rows.append(dict(label=label, median=np.median(errs), max=max(errs),
                               flipped=int(sum(np.abs(z[4]).max() > np.pi for z in zs)),
                               per_seed=np.round(errs, 2)))
    return table


def replay_under_disturbance(result, seed, horizon_length=1000, z0=None):
    """Part 4: a plan's feedback policy and its open-loop controls, both under the pushes of ``seed``.

    Parameters
    ----------
    result : ilqr solve result
        Has ``u (2, N)`` and ``policy(z, i)``.
    seed : int
    horizon_length : int
    z0 : (6,) array, optional
        Start (default: the origin at rest).

    Returns
    -------
    dict
        ``"feedback policy"`` and ``"open loop"`` -> ``(t, z, u)`` of ``quadrotor.simulate``.
    """
    z0 = np.zeros(6) if z0 is None else z0
    return {"feedback policy": quadrotor.simulate(z0, result.policy, horizon_length, disturbance=True, seed=seed),
            "open loop": quadrotor.simulate(z0, lambda z, i: result.u[:, i], horizon_length, disturbance=True,
                                            seed=seed)}


def replay_table(replays, n_waypoint=500, final="state"):
    """Part 4: where the runs of :func:`replay_under_disturbance` are at the waypoint and at the end.

    Parameters
    ----------
    replays : dict
        ``name -> (t, z, u)``.
    n_waypoint : int
        Step of the waypoint.
    final : {"state", "distance"}
        At the last step show ``(x, y, theta)`` or the distance from the origin [m].

    Returns
    -------
    Table
    """
    last = Column("final", "(x, y, theta) at n = N", 30, align=">") if final == "state" else \
        Column("final", "distance from origin at n = N [m]", 33, ".3f")
    table = Table([Column("name", "run", 15), Column("wp", f"(x, y, theta) at n = {n_waypoint}", 30, align=">"), last])
    for name, (t, z, u) in replays.items():
        table.rows.append(dict(name=name, wp=z[[0, 2, 4], n_waypoint],
                               final=z[[0, 2, 4], -1] if final == "state" else np.hypot(z[0, -1], z[2, -1])))
    return table


def solver_table(results):
    """Part 4: method, iterations, cost and solve time of several solve results, as a :class:`Table`."""
    table = Table([Column("method", "method", 8), Column("iterations", "iterations", 10, "d"),
                   Column("cost", "J", 14, ".6f"), Column("time", "time [s]", 9, ".3f")])
    for res in results:
        table.rows.append(dict(method=res.method, iterations=res.iterations, cost=res.cost, time=res.solve_time))
    return table


# --------------------------------------------------------------------------- figures
def figure_description(fig):
    """Alternative text for a matplotlib figure, from its titles and axis labels.

    Parameters
    ----------
    fig : matplotlib.figure.Figure

    Returns
    -------
    str
        E.g. ``"Figure: LQR hover. Panels: path (x [m] against y [m]); ..."``.
    """
    parts = []
    suptitle = fig._suptitle.get_text() if getattr(fig, "_suptitle", None) is not None else ""
    if suptitle:
        parts.append(suptitle)
    panels = []
    for ax in fig.get_axes():
        if not ax.get_visible() or not ax.axison:
            continue
        title = ax.get_title() or ax.get_title("left") or ax.get_title("right")
        xl, yl = ax.get_xlabel(), ax.get_ylabel()
        axes = f"{yl} against {xl}" if xl and yl else (yl or xl)
        text = ", ".join(p for p in (title, axes) if p)
        if text:
            panels.append(text)
    if panels:
        parts.append(("Panels: " if len(panels) > 1 else "Plot: ") + "; ".join(panels))
    return "Figure: " + ". ".join(parts) if parts else "Figure"


def enable_figure_alt_text(shell=None):
    """Give every figure displayed in this IPython kernel a description in its output metadata.

    Wraps the PNG formatter of :class:`matplotlib.figure.Figure` that ``%matplotlib inline``
    installed, so the image bytes stay the same, and adds
    ``metadata["image/png"]["alt"] = figure_description(fig)``, which ``html_report``
    writes as the image's ``alt`` attribute. Call it after ``%matplotlib inline``.
    Does nothing outside IPython.

    Returns
    -------
    bool
        Whether a formatter was wrapped.
    """
    from matplotlib.figure import Figure

    if shell is None:
        try:
            from IPython import get_ipython
        except ImportError:
            return False
        shell = get_ipython()
    if shell is None:
        return False
    png = shell.display_formatter.formatters["image/png"]
    try:
        draw = png.lookup_by_type(Figure)
    except KeyError:
        return False
    if getattr(draw, "_adds_alt_text", False):
        return True

    def draw_with_alt(fig):
        data = draw(fig)
        return None if data is None else (data, {"alt": figure_description(fig)})

    draw_with_alt._adds_alt_text = True
    png.for_type(Figure, draw_with_alt)
    return True


# --------------------------------------------------------------------------- Part 5
def check_errors(z, check):
    """How far a run is from one success check, with the rule of ``study.robustness_study``.

    Parameters
    ----------
    z : (6, N+1) array
        States of the run.
    check : study.SuccessCheck
        ``step``, ``target``, ``position_tol``, ``angle_tol``, ``velocity_tol`` (None: not checked).

    Returns
    -------
    dict
        ``position`` [m], ``angle`` [rad], ``velocity`` (largest of the three velocity errors,
        m/s or rad/s; NaN when not checked) and ``passed`` (bool).
    """
    errors, passed = check._replace(target=np.asarray(check.target, dtype=float)).evaluate(np.asarray(z, dtype=float))
    return {"position": float(errors["position"]), "angle": float(errors["angle"]),
            "velocity": errors.get("velocity", float("nan")), "passed": passed}


def constrained_plans_table(results):
    """Part 5: offline solves of one task with different bounds, side by side.

    Parameters
    ----------
    results : dict
        ``label -> ILQRResult`` (``ilqr.solve``).

    Returns
    -------
    Table
        Per solve: J, iterations, solve time [s], the smallest and largest thrust [N] and the
        lowest altitude ``min y`` [m] of the returned trajectory (its rollout).
    """
    table = Table([Column("label", "bounds", 26), Column("J", "J", 10, ".3f"),
                   Column("iterations", "iterations", 10, "d"), Column("time", "time [s]", 8, ".2f"),
                   Column("u_min", "u min [N]", 9, ".2f"), Column("u_max", "u max [N]", 9, ".2f"),
                   Column("lowest", "lowest y [m]", 12, ".3f")])
    for label, res in results.items():
        table.rows.append(dict(label=label, J=res.cost, iterations=res.iterations, time=res.solve_time,
                               u_min=res.u.min(), u_max=res.u.max(), lowest=res.z[2].min()))
    return table


def flight_table(flights, checks):
    """Part 5: closed-loop flights scored against a task's checks, with their per-call times.

    Parameters
    ----------
    flights : dict
        ``label -> (z (6, N+1), u (2, N), call_times)``; ``call_times`` in s, or None.
    checks : list of study.SuccessCheck
        E.g. ``study.task_checks(cost)``.

    Returns
    -------
    Table
        Per flight: for each check the position error [m] and whether it passed (and, where
        the check has one, the largest velocity error), the lowest altitude [m], the thrust
        range [N] and the p50/p99/max time per call [ms] (NaN without call times).
    """
    columns = [Column("label", "flight", 24)]
    for c in checks:
        columns.append(Column(f"{c.name}_pos", f"{c.name} pos [m]"[:18], max(12, len(c.name) + 8), ".3f"))
        if c.velocity_tol is not None:
            columns.append(Column(f"{c.name}_vel", "vel err", 7, ".3f"))
        columns.append(Column(f"{c.name}_ok", "ok", 5, align=">"))
    columns += [Column("lowest", "lowest y [m]", 12, ".3f"), Column("u_min", "u min [N]", 9, ".2f"),
                Column("u_max", "u max [N]", 9, ".2f"), Column("p50", "p50 [ms]", 8, ".2f"),
                Column("p99", "p99 [ms]", 8, ".2f"), Column("max", "max [ms]", 8, ".2f")]
    table = Table(columns)
    for label, (z, u, call_times) in flights.items():
        row = dict(label=label, lowest=float(np.min(z[2])), u_min=float(np.min(u)), u_max=float(np.max(u)))
        for c in checks:
            e = check_errors(z, c)
            row.update({f"{c.name}_pos": e["position"], f"{c.name}_vel": e["velocity"], f"{c.name}_ok": str(e["passed"])})
        times = study.call_time_statistics(call_times) if call_times is not None and len(call_times) else \
            dict.fromkeys(("p50", "p99", "max"), float("nan"))
        row.update(times)
        table.rows.append(row)
    return table


def study_table(report, wide=False):
    """Part 5: every controller of a stored robustness study (``docs/robustness.json``).

    Parameters
    ----------
    report : dict
        The JSON written by ``benchmarks/robustness.py``.
    wide : bool
        Also the thrust and floor columns and the median lowest altitude.

    Returns
    -------
    Table
        Per controller: success [%] (checks, thrust limits and floor for a constrained
        controller; the checks alone otherwise), the bound on any controller's success on
        that row's plant (``push_bound``; "-" where there is none), the lowest altitude over
        the runs [m], the p50/p99/max wall time per controller call [ms], the largest
        thread CPU time of a call [ms] and the calls of 10 ms wall or more; ``wide`` adds the
        checks alone, thrust inside the limits and above the floor [%].
    """
    floor, (lo, hi) = report["floor_m"], report["limits_N"]
    columns = [Column("name", "controller", 46), Column("success", "success", 7, ".0%"),
               Column("bound", "bound", 6, align=">")]
    if wide:
        columns += [Column("checks", "checks", 6, ".0%"), Column("inside", f"{lo:g}..{hi:g} N", 8, ".0%"),
                    Column("above", f"y>={floor:g}", 8, ".0%"), Column("median", "median y [m]", 12, ".3f")]
    columns += [Column("lowest", "lowest y [m]", 12, ".3f"), Column("p50", "p50 [ms]", 8, ".2f"),
                Column("p99", "p99 [ms]", 8, ".2f"), Column("max", "max [ms]", 8, ".1f"),
                Column("cpu", "CPU max [ms]", 12, ".1f"), Column("slow", ">=10 ms", 7, "d")]
    table = Table(columns, title=f"{report['seeds'][1] - report['seeds'][0] + 1} seeds "
                                 f"({report['seeds'][0]}..{report['seeds'][1]}); success of a constrained controller "
                                 f"needs the checks, every thrust in {lo:g}..{hi:g} N and y >= {floor:g} m")
    bounds = report.get("push_bound") or {}
    for name, s in report["controllers"].items():
        ms, cpu = s["ms_per_call"], s.get("cpu_ms_per_call", {"max": float("nan")})
        key = s.get("bound")
        bound = f"{bounds[key]['bound']:.0%}" if key in bounds else "-"
        table.rows.append(dict(name=name, success=s["success_rate"], bound=bound, checks=s["checks_rate"],
                               inside=s["thrust_inside_rate"], above=s["above_floor_rate"],
                               lowest=s["lowest_altitude_m"]["min"], median=s["lowest_altitude_m"]["median"],
                               p50=ms["p50"], p99=ms["p99"], max=ms["max"], cpu=cpu["max"],
                               slow=s.get("calls_over_10ms", 0)))
    return table


def stored_study_summary(report):
    """Part 5: where a stored robustness study comes from, its bounds and its process-pool and oracle results.

    Parameters
    ----------
    report : dict
        ``docs/robustness.json``.

    Returns
    -------
    str
        Lines: date, commit and machine; the real-time reference plan; each bound on any
        controller's success (``push_bound``: the plant, the push it is taken before, the
        share of correctable pushes and the seeds that are not); the oracle's verdict on the
        failed runs of the nominal real-time controller; the process pool's speed-up.
    """
    m, oracle, ref = report["machine"], report["oracle"], report["reference"]
    lines = [f"docs/robustness.json: {report['date']}, commit {report['commit']}, {m['cpus']} CPUs, "
             f"Python {m['python']}, numpy {m['numpy']}"
             + (f"; flown in {len(report['parts'])} parts, two at a time" if report.get("parts") else ""),
             f"real-time reference plan: J = {ref['J']:.3f} ({ref['iterations']} iterations), thrust "
             f"{ref['thrust_range_N'][0]:.2f}..{ref['thrust_range_N'][1]:.2f} N"]
    for name, bound in (report.get("push_bound") or {}).items():
        best = bound["heights_m"][f"{bound['best_height_m']:g}"]
        lines.append(f"bound ({name}): from rest on the target before the push after step {bound['push_after_step']}, "
                     f"{100 * bound['bound']:.0f}% of the seeds' pushes can be corrected; not seeds "
                     f"{best['uncorrectable_seeds']}")
    if oracle["failed"]:
        reached = [int(s) for s, v in oracle["per_seed"].items() if v["reachable"]]
        lines.append(f"oracle: {oracle['failed']} failed nominal real-time runs; from the state after the last push, "
                     f"no thrust in the limits could have met the failed check in {oracle['unreachable']}, some could "
                     f"in {len(reached)}" + (f" (seeds {reached})" if reached else ""))
    pool = report.get("process_pool")
    if pool:
        lines.append(f"process pool: {pool['serial_s']:.1f} s serial, {pool['pool_s']:.1f} s on {pool['workers']} "
                     f"processes, identical results: {pool['identical_results']}")
    return "\n".join(lines)


def plot_estimation(flight, controller, title="what the controller sees", fig=None):
    """Part 5: the true flight, the measurements the controller got and its filter's estimate.

    Parameters
    ----------
    flight : quadrotor.Simulation
        ``quadrotor.simulate(..., measurement_std=...)`` (``z``, ``measurements``, ``t``).
    controller : realtime.RealTimeController (or anything with ``estimates (6, N)``)
    title : str
    fig : matplotlib.figure.Figure, optional

    Returns
    -------
    matplotlib.figure.Figure
        (a) the x-y path: true, measured (dots), estimated; (b) vx and (c) omega against time,
        the components the sensors measure worst.
    """
    t, z, y, est = flight.t[:-1], flight.z[:, :-1], flight.measurements, controller.estimates
    fig = quadrotor.new_figure((13, 3.8)) if fig is None else fig
    fig.clear()
    ax_xy, ax_v, ax_w = fig.subplots(1, 3, width_ratios=(1.1, 1, 1))
    ax_xy.plot(y[0], y[2], ".", ms=1.5, color="0.6", label="measured")
    ax_xy.plot(z[0], z[2], "k", lw=1.2, label="true")
    ax_xy.plot(est[0], est[2], "C1--", lw=1.2, label="estimate")
    ax_xy.set(xlabel="x [m]", ylabel="y [m]", title="(a) path")
    ax_xy.set_aspect("equal", adjustable="datalim")
    for ax, j, name, unit in ((ax_v, 1, "vx", "m/s"), (ax_w, 5, "omega", "rad/s")):
        ax.plot(t, y[j], ".", ms=1.5, color="0.6", label="measured")
        ax.plot(t, z[j], "k", lw=1.0, label="true")
        ax.plot(t, est[j], "C1--", lw=1.0, label="estimate")
        ax.set(xlabel="time [s]", ylabel=f"{name} [{unit}]", title=f"({'b' if j == 1 else 'c'}) {name}")
    ax_xy.legend(fontsize="small")
    for ax in (ax_xy, ax_v, ax_w):
        ax.grid(True, alpha=0.3)
    fig.suptitle(title)
    return fig


def plot_estimation_error(flight, controller, title="estimation error and its 3-sigma band", fig=None):
    """Part 5: the filter's error on each state component with the band of three of its standard deviations.

    Parameters
    ----------
    flight : quadrotor.Simulation
    controller : realtime.RealTimeController (``estimates``, ``estimate_std`` ``(6, N)``)

    Returns
    -------
    matplotlib.figure.Figure
        One panel per component: ``estimate - true`` and ``+-3 std`` against time; each
        panel's title gives the share of steps inside the band.
    """
    t, error, std = flight.t[:-1], controller.estimates - flight.z[:, :-1], controller.estimate_std
    fig = quadrotor.new_figure((13, 5.2)) if fig is None else fig
    fig.clear()
    axes = fig.subplots(2, 3, sharex=True).ravel()
    for j, ax in enumerate(axes):
        ax.fill_between(t, -3 * std[j], 3 * std[j], color="C0", alpha=0.25, lw=0, label="3 std")
        ax.plot(t, error[j], "k", lw=0.6, label="estimate - true")
        inside = np.mean(np.abs(error[j]) <= 3 * std[j])
        ax.set(ylabel=f"{quadrotor.STATE_NAMES[j]} [{quadrotor.STATE_UNITS[j]}]",
               title=f"{quadrotor.STATE_NAMES[j]}: {100 * inside:.1f} % inside")
        ax.grid(True, alpha=0.3)
        if j >= 3:
            ax.set_xlabel("time [s]")
    axes[0].legend(fontsize="small", loc="upper right")
    fig.suptitle(title)
    return fig


def plan_table(results, bounds=(0.0, 10.0), floor=0.0):
    """Part 6: solves side by side, as the 2025 assignment asks: iterations, J, time and violation.

    Parameters
    ----------
    results : dict
        ``label -> ILQRResult``.
    bounds : (float, float)
        The thrust limits [N] the violation is measured against.
    floor : float or None
        The lowest allowed altitude [m] (None: not a constraint).

    Returns
    -------
    Table
        Per solve: method, iterations, J, solve time [s], whether it converged, and the
        constraint violation of the returned trajectory: the largest excess of a thrust over
        its limits [N] and of the ground over the altitude [m] (0 where met).
    """
    table = Table([Column("label", "solve", 26), Column("method", "method", 6), Column("iterations", "iterations", 10, "d"),
                   Column("J", "J", 10, ".3f"), Column("time", "time [s]", 8, ".2f"),
                   Column("converged", "converged", 9, align=">"), Column("thrust", "thrust viol. [N]", 16, ".1e"),
                   Column("ground", "ground viol. [m]", 16, ".1e")])
    for label, res in results.items():
        thrust = max(0.0, float(np.max(bounds[0] - res.u)), float(np.max(res.u - bounds[1])))
        ground = 0.0 if floor is None else max(0.0, float(np.max(floor - res.z[2, 1:])))
        table.rows.append(dict(label=label, method=res.method, iterations=res.iterations, J=res.cost,
                               time=res.solve_time, converged=str(res.converged), thrust=thrust, ground=ground))
    return table


def plot_paths(results, ground=0.0, waypoints=((1.5, 3.0), (3.0, 0.0)), title="flip: planned paths", fig=None):
    """Part 5: the x-y paths of several plans or flights, with the ground line.

    Parameters
    ----------
    results : dict
        ``label -> ILQRResult`` or ``label -> z (6, N+1)``.
    ground : float or None
        Altitude of the ground [m] (drawn, the region below shaded); None: not drawn.
    waypoints : sequence of (x, y)
        Marked with stars.
    title : str
    fig : matplotlib.figure.Figure, optional
        Drawn into (cleared).

    Returns
    -------
    matplotlib.figure.Figure
        Made by ``quadrotor.new_figure`` (pyplot's; shown once in Jupyter).
    """
    fig = quadrotor.new_figure((9, 4.4)) if fig is None else fig
    fig.clear()
    ax = fig.subplots()
    for label, res in results.items():
        z = np.asarray(getattr(res, "z", res), dtype=float)
        ax.plot(z[0], z[2], label=f"{label} (lowest y {z[2].min():.2f} m)")
    if waypoints:
        w = np.asarray(waypoints, dtype=float)
        ax.plot(w[:, 0], w[:, 1], "k*", ms=11, label="waypoints")
    if ground is not None:
        ax.axhline(ground, color="saddlebrown", lw=1.5, label=f"ground y = {ground:g} m")
        ax.axhspan(ax.get_ylim()[0], ground, color="saddlebrown", alpha=0.12)
    ax.set(xlabel="x [m]", ylabel="y [m]", title=title, aspect="equal")
    ax.legend(fontsize="small", loc="center left", bbox_to_anchor=(1.02, 0.5))
    ax.grid(True, alpha=0.3)
    return fig


def plot_thrusts(results, dt=quadrotor.DELTA_T, limits=(0.0, 10.0), title="flip: planned thrusts", fig=None):
    """Part 5: the thrust of each rotor against time for several plans, with the limits drawn.

    Parameters
    ----------
    results : dict
        ``label -> ILQRResult`` or ``label -> u (2, N)``.
    dt : float
        Time step [s].
    limits : (float, float) or None
        Thrust limits [N] drawn as dotted lines.
    title : str
    fig : matplotlib.figure.Figure, optional

    Returns
    -------
    matplotlib.figure.Figure
        One panel per rotor; made by ``quadrotor.new_figure`` (pyplot's; shown once in Jupyter).
    """
    fig = quadrotor.new_figure((11, 3.6)) if fig is None else fig
    fig.clear()
    axes = fig.subplots(1, 2, sharey=True)
    for label, res in results.items():
        u = np.asarray(getattr(res, "u", res), dtype=float)
        t = np.arange(u.shape[1]) * dt
        for j, ax in enumerate(axes):
            ax.plot(t, u[j], lw=1.2, label=label)
    for j, ax in enumerate(axes):
        if limits is not None:
            for k, bound in enumerate(limits):
                ax.axhline(bound, color="k", lw=0.9, ls=":", label="thrust limits" if k == 0 else None)
        ax.set(xlabel="time [s]", ylabel=f"u{j + 1} [N]", title=f"{title}: rotor {j + 1}")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize="small")
    return fig
