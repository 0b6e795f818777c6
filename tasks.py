"""The course's benchmark tasks: the vertical pose and the flip of ``ocp_spec.json``."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ocp import QuadraticCost

SPEC_PATH = Path(__file__).with_name("ocp_spec.json")


def load_spec(path=SPEC_PATH):
    """The benchmark problems (``ocp_spec.json``, shipped beside this module)."""
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def cost_from_spec(name, spec=None):
    """:class:`QuadraticCost` of problem ``name`` (``"vertical"`` or ``"flip"``) of the spec."""
    spec = load_spec() if spec is None else spec
    if name not in spec["problems"]:
        raise ValueError(f"unknown problem {name!r}; the spec has {sorted(spec['problems'])}")
    pb = spec["problems"][name]
    N, n_wp = spec["N"], spec["n_waypoint"]
    z_ref = np.tile(np.asarray(pb["zref_run"], float)[:, None], (1, N + 1))
    z_ref[4] += pb["theta_ramp"] * np.arange(N + 1)
    z_ref[:, n_wp] = pb["z_wp"]
    z_ref[:, N] = pb["z_N"]
    Q = np.tile(np.diag(pb["Q_run"]), (N + 1, 1, 1))
    Q[n_wp] = np.diag(pb["Q_wp"])
    Q[N] = np.diag(pb["Q_N"])
    return QuadraticCost(z_ref, Q, np.asarray(spec["model"]["u_hover"], float), np.diag(pb["R"]))


# Closed-loop behaviour of ``solve(...).policy`` (fixed time-varying gains around
# the optimal trajectory) under ``simulate(..., disturbance=True)``, seeds 0-19:
#   vertical: waypoint (t = 5 s) position error median 0.001 m, worst 0.034 m;
#             final position error median 0.043 m, worst 0.15 m.
#   flip:     waypoint error median 0.004 m, worst 0.009 m; final error median
#             0.034 m, worst 0.16 m; largest deviation from the plan 1.9 m in x.
# The policy absorbs pushes but does not re-plan: a push late in the horizon
# leaves an error the fixed gains only partly correct, and the plan asks for
# negative thrust (min(u) = -3.05 N vertical, -3.36 N flip), which real rotors
# cannot give (see ``u_min``/``u_max``).


def vertical_pose_cost():
    """Vertical pose: (x, y, theta) = (3, 3, pi/2) at t = 5 s, at rest at the origin at t = 10 s.

    Running weights 0.1 on positions and angle, 0.01 on velocities, towards
    the origin; 1e5 on x, y, theta at n = 500; 1e4 on the whole state at
    n = N = 1000; R = 0.1 I around hover thrust.
    """
    return cost_from_spec("vertical")


def flip_cost():
    """Full flip: (1.5, 3, pi) at t = 5 s, upright at rest at (3, 0, 2 pi) at t = 10 s.

    The running reference for theta ramps from 0 to 2 pi (weight 1) so the
    robot turns *through* the flip instead of back; velocities are weighted
    0.1, positions not at all between the waypoints; 1e4 on x, y, theta at
    n = 500 and on the whole state at n = 1000; R = 0.1 I around hover.
    """
    return cost_from_spec("flip")

