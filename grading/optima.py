"""Compute the optimal costs of the two iLQR tasks that the hidden tests compare against; write optima.json.

    python grading/optima.py            # writes grading/optima.json

The optimum of each task (``tasks.json``, a copy of ``planar_quadrotor/ocp_spec.json``) is computed with
this repository's ``ilqr.solve`` (multiple shooting, exact Hessian) and, where ``import casadi`` works,
cross-checked with CasADi + IPOPT on the same problem written from the equations of motion, started
cold from the hover guess (an independent solve) and warm from ``ilqr.solve``'s solution.  The tests accept a student's cost ``J <= J* (1 + margin)``.
"""
from __future__ import annotations

import json
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import oracles  # noqa: E402

MARGIN = 0.01  # a student's J may exceed the optimum by 1 %


def with_ilqr_solve(name):
    import ilqr

    cost = ilqr.vertical_pose_cost() if name == "vertical" else ilqr.flip_cost()
    started = time.perf_counter()
    result = ilqr.solve(np.zeros(6), cost=cost)
    J = oracles.task_cost(name, result.z, result.u)  # the kit's own cost of the returned trajectory
    residual = np.abs(oracles.euler_step(result.z[:, :-1], result.u) - result.z[:, 1:]).max()
    return {"J": J, "solver_cost": float(result.cost), "converged": bool(result.converged),
            "iterations": int(result.iterations), "dynamics_residual": float(residual),
            "seconds": round(time.perf_counter() - started, 2)}, result


def with_ipopt(name, warm):
    import casadi as ca

    z_ref, Q, u_ref, R = oracles.task(name)
    N = oracles.N
    opti = ca.Opti()
    Z, U = opti.variable(6, N + 1), opti.variable(2, N)
    J = 0
    for n in range(N + 1):
        d = Z[:, n] - z_ref[:, n]
        J += ca.dot(d, ca.mtimes(ca.DM(Q[n]), d))
    du = U - ca.repmat(ca.DM(u_ref), 1, N)
    J += ca.sum2(ca.sum1(du * ca.mtimes(ca.DM(R), du)))
    opti.minimize(J)
    m, I, r, g, dt = oracles.MASS, oracles.INERTIA, oracles.LENGTH, oracles.GRAVITY, oracles.DT
    x, vx, y, vy, th, om = (Z[i, :-1] for i in range(6))
    total = U[0, :] + U[1, :]
    f = ca.vertcat(vx, -total * ca.sin(th) / m, vy, total * ca.cos(th) / m - g, om, r * (U[0, :] - U[1, :]) / I)
    opti.subject_to(Z[:, 1:] == Z[:, :-1] + dt * f)
    opti.subject_to(Z[:, 0] == np.zeros(6))
    if warm is not None:  # started from ilqr.solve's solution: checks it is a (local) optimum
        opti.set_initial(Z, warm.z)
        opti.set_initial(U, warm.u)
    else:  # started cold from the hover guess (z = 0, u = u_hover): an independent solve
        opti.set_initial(U, np.tile(u_ref[:, None], (1, N)))
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "tol": 1e-10, "max_iter": 500})
    started = time.perf_counter()
    sol = opti.solve()
    z, u = np.array(sol.value(Z)), np.array(sol.value(U))
    return {"J": oracles.task_cost(name, z, u), "seconds": round(time.perf_counter() - started, 2),
            "casadi": ca.__version__, "status": sol.stats()["return_status"]}


def main():
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=HERE, capture_output=True, text=True,
                                check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    out = {"command": "python grading/optima.py", "commit": commit, "python": platform.python_version(),
           "margin": MARGIN, "note": "J without factor 1/2, as tasks.json; the hidden tests accept J <= J (1 + margin)",
           "tasks": {}}
    for name in ("vertical", "flip"):
        entry, result = with_ilqr_solve(name)
        try:
            entry["ipopt_cold"] = with_ipopt(name, None)
            entry["ipopt_warm"] = with_ipopt(name, result)
            entry["relative_difference_to_ipopt"] = abs(entry["J"] - entry["ipopt_cold"]["J"]) / entry["J"]
        except ImportError:
            entry["ipopt_cold"] = "casadi is not installed: no cross-check"
        out["tasks"][name] = entry
        print(name, json.dumps(entry))
    (HERE / "optima.json").write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
