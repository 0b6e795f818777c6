"""The course's benchmark tasks: the vertical pose and the flip of ``ocp_spec.json``."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .checks import as_positive
from .ocp import QuadraticCost

__all__ = ["GROUND", "SPEC_PATH", "cost_from_spec", "flip_cost", "load_spec", "task_grid", "vertical_pose_cost"]

SPEC_PATH = Path(__file__).with_name("ocp_spec.json")

#: The ground as a state bound, ``z_min=GROUND``: ``y >= 0``, every other state free (read-only; the README
#: and the notebook write it out, as a student does).
GROUND = np.array([-np.inf, -np.inf, 0.0, -np.inf, -np.inf, -np.inf])
GROUND.setflags(write=False)


def load_spec():
    """The benchmark problems (``ocp_spec.json``, shipped beside this module)."""
    with open(SPEC_PATH, encoding="utf-8") as fh:
        return json.load(fh)


def task_grid(model=None, spec=None):
    """``(N, n_waypoint, scale)`` of the benchmark tasks on the time grid of ``model``.

    The spec's tasks are defined in time: the waypoint at ``n_waypoint * dt``
    (5 s) and the end at ``N * dt`` (10 s) with the spec's ``dt`` (0.01 s).
    With ``model.dt`` they fall at steps ``round(5 s / model.dt)`` and
    ``round(10 s / model.dt)`` (125 and 250 at dt = 0.04 s); ``scale`` is
    ``model.dt / spec dt``, the factor applied to per-step rates such as the
    theta ramp.  ``model=None``: the spec's own grid, ``scale = 1``.

    Raises
    ------
    ValueError
        ``model`` without a positive ``dt``, or a ``dt`` that does not divide
        both times into whole steps (to 1e-9 relative).
    """
    spec = load_spec() if spec is None else spec
    N, n_wp = spec["N"], spec["n_waypoint"]
    if model is None:
        return N, n_wp, 1.0
    dt = as_positive(getattr(model, "dt", None), "model.dt (the time step, e.g. quadrotor.model(dt=0.04))")
    scale = dt / spec["model"]["dt"]
    steps = []
    for count in (N, n_wp):
        exact = count / scale
        if abs(exact - round(exact)) > 1e-9 * exact:
            raise ValueError(f"model.dt = {dt} s does not divide the task's times ({n_wp * spec['model']['dt']:g} s "
                             f"and {N * spec['model']['dt']:g} s) into whole steps")
        steps.append(int(round(exact)))
    return steps[0], steps[1], scale


def cost_from_spec(name, spec=None, model=None):
    """:class:`QuadraticCost` of problem ``name`` (``"vertical"`` or ``"flip"``) of the spec.

    Parameters
    ----------
    name : str
    spec : dict, default :func:`load_spec`.
    model : None or a model with ``dt`` and ``u_hover`` (``quadrotor.model(...)``)
        None: the spec's problem as written (``N`` = 1000 steps of 0.01 s,
        ``u_ref`` the spec's ``u_hover``).  Otherwise the same task in time on
        the model's grid (:func:`task_grid`): waypoint at 5 s, end at 10 s,
        the theta ramp per step scaled by ``model.dt / 0.01`` so that it
        still reaches its end value at 10 s, and ``u_ref = model.u_hover``.
        The weights stay the spec's per-step weights (not scaled by ``dt``),
        so with a coarser grid the running terms count fewer times against
        the waypoint and terminal terms.

    Returns
    -------
    QuadraticCost with ``z_ref (6, N+1)``, ``Q (N+1, 6, 6)``, ``u_ref (2,)``, ``R (2, 2)``;
    its ``model`` is ``model`` (so the solvers default to it); without a model its ``dt`` is the
    spec's 0.01 s, so that a robot of another step is refused, not given a plan of another length.
    """
    spec = load_spec() if spec is None else spec
    if name not in spec["problems"]:
        raise ValueError(f"unknown problem {name!r}; the spec has {sorted(spec['problems'])}")
    pb = spec["problems"][name]
    N, n_wp, scale = task_grid(model, spec)
    if model is None:
        u_ref = np.asarray(spec["model"]["u_hover"], float)
    else:
        u_ref = getattr(model, "u_hover", None)
        if u_ref is None:
            raise ValueError(f"model must have u_hover (e.g. quadrotor.model(...)), got {model!r}")
    z_ref = np.tile(np.asarray(pb["zref_run"], float)[:, None], (1, N + 1))
    z_ref[4] += (pb["theta_ramp"] if scale == 1.0 else pb["theta_ramp"] * scale) * np.arange(N + 1)
    z_ref[:, n_wp] = pb["z_wp"]
    z_ref[:, N] = pb["z_N"]
    Q = np.tile(np.diag(pb["Q_run"]), (N + 1, 1, 1))
    Q[n_wp] = np.diag(pb["Q_wp"])
    Q[N] = np.diag(pb["Q_N"])
    # the spec's task (no model) is laid on the spec's grid: a model of another step raises (ocp.model_for)
    dt = spec["model"]["dt"] if model is None else None
    return QuadraticCost(z_ref, Q, u_ref, np.diag(pb["R"]), model=model, dt=dt)


def vertical_pose_cost(model=None):
    """Vertical pose: (x, y, theta) = (3, 3, pi/2) at t = 5 s, at rest at the origin at t = 10 s.

    Running weights 0.1 on positions and angle, 0.01 on velocities, towards
    the origin; 1e5 on x, y, theta at n = 500; 1e4 on the whole state at
    n = N = 1000; R = 0.1 I around hover thrust.  ``model``: build the task
    for another robot and time step (:func:`cost_from_spec`), e.g.
    ``quadrotor.model(mass=0.45, inertia=0.09, length=0.14, dt=0.04)``
    (waypoint at n = 125, N = 250).
    """
    return cost_from_spec("vertical", model=model)


def flip_cost(model=None):
    """Full flip: (1.5, 3, pi) at t = 5 s, upright at rest at (3, 0, 2 pi) at t = 10 s.

    The running reference for theta ramps from 0 to 2 pi (weight 1) so the
    robot turns *through* the flip instead of back; velocities are weighted
    0.1, positions not at all between the waypoints; 1e4 on x, y, theta at
    n = 500 and on the whole state at n = 1000; R = 0.1 I around hover.
    ``model``: build the task for another robot and time step
    (:func:`cost_from_spec`: same times, the ramp per step scaled, ``u_ref``
    the model's hover), e.g. the 2025 course's
    ``quadrotor.model(mass=0.45, inertia=0.09, length=0.14, dt=0.04)``
    (waypoint at n = 125, N = 250).
    """
    return cost_from_spec("flip", model=model)

