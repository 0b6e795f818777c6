"""Regenerate the figures of docs/ from the project's code.

    python scripts/make_figures.py

writes

* ``docs/flip.png``   -- the iLQR flip: x-y path with its waypoints, and the thrusts;
* ``docs/circle.png`` -- circle tracking with theta_ref = 0 and pi/4 (paths and errors);
* ``docs/flip.gif``   -- an animation of the flip (Pillow, no ffmpeg).

Same problems and weights as project1.ipynb.  No pyplot: figures are
``matplotlib.figure.Figure`` objects saved directly.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import ilqr  # noqa: E402
import lqr  # noqa: E402
import quadrotor  # noqa: E402

DOCS = ROOT / "docs"
N = 1000
Q_TRACK = np.diag([100.0, 10, 100, 10, 1, 1])  # the weights used in the notebook
R_TRACK = np.eye(2)
GIF_FRAMES = 100


def flip_figure(result, path):
    t = np.arange(N + 1) * quadrotor.DELTA_T
    fig = Figure(figsize=(8, 3.4), dpi=90, layout="constrained")
    ax_xy, ax_u = fig.subplots(1, 2, width_ratios=(1, 1.3))
    ax_xy.plot(result.z[0], result.z[2], label="iLQR path")
    ax_xy.plot([1.5, 3.0], [3.0, 0.0], "k*", ms=10, label="waypoints")
    ax_xy.plot(0, 0, "go", label="start")
    ax_xy.set(xlabel="x [m]", ylabel="y [m]", title="flip: path")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.legend(fontsize="small", loc="center")
    ax_u.plot(t[:-1], result.u[0], label="u1")
    ax_u.plot(t[:-1], result.u[1], label="u2")
    ax_u.axhline(0.0, color="k", lw=0.5)
    ax_u.set(xlabel="time [s]", ylabel="thrust [N]", title=f"controls (min {result.u.min():.2f} N)")
    ax_u.legend(fontsize="small")
    fig.savefig(path)


def circle_figure(path):
    fig = Figure(figsize=(8, 3.4), dpi=90, layout="constrained")
    ax_xy, ax_err = fig.subplots(1, 2, width_ratios=(1, 1.3))
    for theta, name in ((0.0, "theta_ref = 0"), (np.pi / 4, "theta_ref = pi/4")):
        z_ref, u_ref = lqr.circle_reference(theta, horizon_length=N)
        tracker = lqr.tracking_controller(z_ref, u_ref, Q_TRACK, R_TRACK)
        t, z, _ = quadrotor.simulate(z_ref[:, 0], tracker, N)
        ax_xy.plot(z[0], z[2], label=name)
        ax_err.plot(t, np.hypot(z[0] - z_ref[0], z[2] - z_ref[2]), label=name)
    ax_xy.plot(z_ref[0], z_ref[2], "k--", lw=1, label="reference")
    ax_xy.set(xlabel="x [m]", ylabel="y [m]", title="circle tracking (LQR)")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.legend(fontsize="x-small", loc="center")
    ax_err.set(xlabel="time [s]", ylabel="position error [m]", title="distance to the reference point")
    ax_err.legend(fontsize="small")
    fig.savefig(path)


def main():
    DOCS.mkdir(exist_ok=True)
    result = ilqr.solve(np.zeros(6), ilqr.hover_guess(N), ilqr.flip_cost())
    flip_figure(result, DOCS / "flip.png")
    circle_figure(DOCS / "circle.png")
    quadrotor.animate_robot(result.z, result.u, filename=DOCS / "flip.gif", max_frames=GIF_FRAMES)
    for name in ("flip.png", "circle.png", "flip.gif"):
        print(f"{DOCS / name}: {(DOCS / name).stat().st_size / 1024:.0f} kB")


if __name__ == "__main__":
    main()
