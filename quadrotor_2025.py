"""The quadrotor module of the course's 2025 edition ("looping" project), as a drop-in.

A 2025 notebook imports it in place of the course's module::

    import quadrotor_2025 as quadrotor

and finds that edition's names and robot: ``MASS = 0.45`` kg, ``INERTIA = 0.09``
kg m^2, ``LENGTH = 0.14`` m, ``DT = 0.04`` s (25 Hz), ``GRAVITY_CONSTANT = 9.81``,
``DIM_STATE = 6``, ``DIM_CONTROL = 2``; :func:`next_state`, :func:`simulate`
(a push after every step ``i % 25 == 0``, once a second, drawn from NumPy's
global generator as the handout draws it: after ``np.random.seed(k)`` a run
is the handout's) and :func:`animate_robot` (one frame per step on the
handout's +-4 m axes, shown inline, no ffmpeg needed); also
:func:`plot_trajectory`, :func:`plot_costs`, :func:`plot_history`.

It is a thin view of the model, not a second copy of the dynamics
(:mod:`planar_quadrotor.editions`): ``MODEL`` is
``quadrotor.model(mass=0.45, inertia=0.09, length=0.14, dt=0.04)``, and the
assignment's tasks come as costs made for it, which every solver and
controller then uses without a ``model=``::

    cost = quadrotor_2025.looping_cost()                     # the loop on the 25 Hz grid
    plan = ilqr.solve(np.zeros(6), cost=cost, u_min=0, u_max=10)
    ctrl = ilqr.mpc_controller(cost, u_min=0, u_max=10)

The state ``z = [x, vx, y, vy, theta, omega]`` and the controls ``u = [u1, u2]``
(N) are those of the course's ``quadrotor``.
"""
from __future__ import annotations

from planar_quadrotor import editions, quadrotor

__all__ = ["MASS", "INERTIA", "LENGTH", "DT", "GRAVITY_CONSTANT", "DIM_STATE", "DIM_CONTROL", "EDITION", "MODEL",
           "U_HOVER", "next_state", "get_linearization", "simulate", "animate_robot", "plot_trajectory", "plot_costs",
           "plot_history", "looping_cost", "flip_cost", "vertical_pose_cost"]

MASS = 0.45
INERTIA = 0.09
LENGTH = 0.14
DT = 0.04
GRAVITY_CONSTANT = 9.81
DIM_STATE = quadrotor.NUMBER_STATES
DIM_CONTROL = quadrotor.NUMBER_CONTROLS

EDITION = editions.Edition(MASS, INERTIA, LENGTH, DT, GRAVITY_CONSTANT)

#: The 2025 robot as a model (``model=``, ``plant=`` of the solvers, the controllers and the study).
MODEL = EDITION.model

#: Rotor thrusts that hold the robot at rest with theta = 0: ``[m g / 2, m g / 2]`` (2.207 N each).
U_HOVER = MODEL.u_hover

# The handout's functions, the plots of this edition and its tasks as costs that carry MODEL (no model=
# needed anywhere): planar_quadrotor.editions.HandoutFunctions.
(next_state, get_linearization, simulate, animate_robot, plot_trajectory, plot_costs, plot_history,
 looping_cost, flip_cost, vertical_pose_cost) = EDITION.functions()
