"""A student's folder that holds a handout's own ``quadrotor.py``: nothing of ours is shadowed.

The 2025 handout's module (its names and values, written here) is saved as ``quadrotor.py`` in a
fresh folder, which Python puts first on ``sys.path``; the script there imports the handout's file,
then ``quadrotor_2025 as quadrotor`` and ``ilqr`` from this checkout, solves the looping with the
2025 model and flies the real-time controller.  ``.ci/run`` runs the same script against the
installed wheel.
"""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

HANDOUT = textwrap.dedent('''\
    """The 2025 handout's quadrotor module (its names and values; not ours)."""
    import numpy as np
    MASS, INERTIA, LENGTH, DT, GRAVITY_CONSTANT = 0.45, 0.09, 0.14, 0.04, 9.81
    DIM_STATE, DIM_CONTROL = 6, 2
    HANDOUT = True

    def next_state(z, u):
        x, vx, y, vy, theta, omega = z
        dz = np.array([vx, -(u[0] + u[1]) * np.sin(theta) / MASS, vy,
                       (u[0] + u[1]) * np.cos(theta) / MASS - GRAVITY_CONSTANT, omega,
                       LENGTH * (u[0] - u[1]) / INERTIA])
        return z + DT * dz
    ''')

SCRIPT = textwrap.dedent('''\
    import pickle
    import numpy as np
    import quadrotor as handout
    assert handout.HANDOUT and not hasattr(handout, "NUMBER_STATES"), handout.__file__
    import quadrotor_2025 as quadrotor
    import ilqr
    import lqr
    from planar_quadrotor import mpc
    background = mpc.compile_in_background()  # None where the kernels are cached; else it compiles them
    assert background is None or background.wait() == 0, "the background compilation failed"
    import planar_quadrotor.quadrotor as ours
    assert ours is not handout and ours.__name__ == "planar_quadrotor.quadrotor" and hasattr(ours, "NUMBER_STATES")
    assert pickle.loads(pickle.dumps(quadrotor.MODEL)) == quadrotor.MODEL  # a model pickles in this folder
    K, _ = lqr.infinite_horizon_lqr(*ours.get_linearization(np.zeros(6), ours.U_HOVER), np.eye(6), np.eye(2))
    cost = ilqr.flip_cost(quadrotor.MODEL)
    plan = ilqr.solve(np.zeros(6), cost=cost, model=quadrotor.MODEL, u_min=0, u_max=10)
    assert plan.converged, plan.reason
    controller = mpc.mpc_controller(cost, model=quadrotor.MODEL, u_min=0, u_max=10)
    assert type(controller).__name__ == "RealTimeController", type(controller)  # the real-time call users get
    t, z, u = quadrotor.simulate(np.zeros(6), controller, cost.horizon_length)
    assert abs(z[4, -1] - 2 * np.pi) < 0.1 and u.min() >= 0 and u.max() <= 10, z[:, -1]
    z_next = handout.next_state(np.zeros(6), np.full(2, 2.0))
    assert np.allclose(z_next, quadrotor.next_state(np.zeros(6), np.full(2, 2.0)))
    print("handout folder OK", round(plan.cost, 3), plan.iterations, K.shape)
    ''')


def test_a_handout_quadrotor_py_in_the_folder_shadows_nothing_of_ours(tmp_path):
    (tmp_path / "quadrotor.py").write_text(HANDOUT, encoding="utf-8")
    (tmp_path / "student.py").write_text(SCRIPT, encoding="utf-8")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "student.py"], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "handout folder OK" in out.stdout


def test_a_model_pickled_in_the_checkout_loads_in_the_handouts_folder(tmp_path):
    # made by the checkout's own ``import quadrotor`` (the course file) beside the package, pickled, then loaded
    # where ``import quadrotor`` is the handout's file, which has no QuadrotorModel: pickled as the package's class
    made = subprocess.run([sys.executable, "-c", "import pickle, sys, quadrotor, ilqr; "
                           "sys.stdout.buffer.write(pickle.dumps(quadrotor.model(mass=0.5, efficiency=(1.0, 0.9))))"],
                          cwd=ROOT, capture_output=True, timeout=120, check=True).stdout
    (tmp_path / "quadrotor.py").write_text(HANDOUT, encoding="utf-8")
    (tmp_path / "model.pkl").write_bytes(made)
    load = ("import pickle, quadrotor as handout; assert handout.HANDOUT; "
            "m = pickle.load(open('model.pkl', 'rb')); print(m.mass, m.efficiency, m.u_hover.round(4).tolist())")
    out = subprocess.run([sys.executable, "-c", load], cwd=tmp_path, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.split() == ["0.5", "(1.0,", "0.9)", "[2.4525,", "2.725]"]


def test_quadrotor_py_copied_alone_still_pickles_its_models(tmp_path):
    (tmp_path / "quadrotor.py").write_text((ROOT / "quadrotor.py").read_text(encoding="utf-8"), encoding="utf-8")
    code = ("import sys; sys.path.insert(0, ''); import pickle, quadrotor; m = quadrotor.model(mass=0.5); "
            "assert pickle.loads(pickle.dumps(m)) == m; print('ok')")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run([sys.executable, "-I", "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-3000:]
