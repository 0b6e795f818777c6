"""The quadrotor module of the course's 2024 edition (Project 1: the looping with SQP and MPC), as a drop-in.

A 2024 notebook imports it in place of the handout's module, ``import quadrotor_2024 as quadrotor``, and
finds the 2024 robot under the handout's names: ``MASS = 0.5`` kg, ``INERTIA = 0.1`` kg m^2,
``LENGTH = 0.15`` m, ``DT = 0.04`` s, ``GRAVITY_CONSTANT = 9.81``, ``DIM_STATE = 6``, ``DIM_CONTROL = 2``,
with ``next_state``, ``simulate`` (a push after every step ``i % 25 == 0``, drawn from NumPy's global
generator as the handout draws it) and ``animate_robot`` (every step on +-4 m axes, inline, no ffmpeg).
The assignment is the 2025 one on another robot: ``quadrotor_2025``'s docstring says more, and the
calls are the same, e.g. ``ilqr.solve(np.zeros(6), cost=quadrotor_2024.looping_cost(), u_min=0,
u_max=10)``.  ``MODEL`` is ``quadrotor.model(mass=0.5, inertia=0.1, length=0.15, dt=0.04)``.
"""
from __future__ import annotations

from planar_quadrotor import editions, quadrotor

__all__ = ["MASS", "INERTIA", "LENGTH", "DT", "GRAVITY_CONSTANT", "DIM_STATE", "DIM_CONTROL", "EDITION", "MODEL",
           "U_HOVER", "next_state", "get_linearization", "simulate", "animate_robot", "plot_trajectory", "plot_costs",
           "plot_history", "looping_cost", "flip_cost", "vertical_pose_cost"]

MASS = 0.5
INERTIA = 0.1
LENGTH = 0.15
DT = 0.04
GRAVITY_CONSTANT = 9.81
DIM_STATE = quadrotor.NUMBER_STATES
DIM_CONTROL = quadrotor.NUMBER_CONTROLS

EDITION = editions.Edition(MASS, INERTIA, LENGTH, DT, GRAVITY_CONSTANT)

#: The 2024 robot as a model (``model=``, ``plant=`` of the solvers, the controllers and the study).
MODEL = EDITION.model

#: Rotor thrusts that hold the robot at rest with theta = 0: ``[m g / 2, m g / 2]`` (2.4525 N each).
U_HOVER = MODEL.u_hover

# The handout's functions, the plots of this edition and its tasks as costs that carry MODEL (no model=
# needed anywhere): planar_quadrotor.editions.HandoutFunctions.
(next_state, get_linearization, simulate, animate_robot, plot_trajectory, plot_costs, plot_history,
 looping_cost, flip_cost, vertical_pose_cost) = EDITION.functions()
