"""The quadrotor module of the course's 2025 edition ("looping" project), as a drop-in.

A 2025 notebook imports it in place of the course's module::

    import quadrotor_2025 as quadrotor

and finds that edition's names and robot: ``MASS = 0.45`` kg, ``INERTIA = 0.09``
kg m^2, ``LENGTH = 0.14`` m, ``DT = 0.04`` s (25 Hz), ``GRAVITY_CONSTANT = 9.81``,
``DIM_STATE = 6``, ``DIM_CONTROL = 2``; :func:`next_state`, :func:`simulate`
(a push after every step ``i % 25 == 0``: once a second, as that edition's
module does) and :func:`animate_robot` (shown inline, no ffmpeg needed).

It is a thin view of :mod:`quadrotor`, not a second copy of the dynamics:
``MODEL = quadrotor.model(mass=0.45, inertia=0.09, length=0.14, dt=0.04)``
steps, linearizes and animates this robot, and is the ``model=`` (and
``plant=``) to give everything of this project that takes one::

    cost = ilqr.flip_cost(quadrotor_2025.MODEL)                  # the loop on the 25 Hz grid
    plan = ilqr.solve(np.zeros(6), cost=cost, model=quadrotor_2025.MODEL, u_min=0, u_max=10)
    ctrl = mpc.mpc_controller(cost, model=quadrotor_2025.MODEL, u_min=0, u_max=10)

The state ``z = [x, vx, y, vy, theta, omega]`` and the controls ``u = [u1, u2]``
(N) are those of :mod:`quadrotor`.
"""
from __future__ import annotations

from planar_quadrotor import quadrotor

MASS = 0.45
INERTIA = 0.09
LENGTH = 0.14
DT = 0.04
GRAVITY_CONSTANT = 9.81
DIM_STATE = quadrotor.NUMBER_STATES
DIM_CONTROL = quadrotor.NUMBER_CONTROLS

#: The 2025 robot as a model (``model=``, ``plant=`` of the solvers, the controllers and the study).
MODEL = quadrotor.model(mass=MASS, inertia=INERTIA, length=LENGTH, gravity=GRAVITY_CONSTANT, dt=DT)

#: Rotor thrusts that hold the robot at rest with theta = 0: ``[m g / 2, m g / 2]`` (2.207 N each).
U_HOVER = MODEL.u_hover


def next_state(z, u):
    """Next state after one explicit Euler step of ``DT`` with this edition's robot.

    Parameters
    ----------
    z : array_like, shape (6,)
        Current state ``[x, vx, y, vy, theta, omega]``.
    u : array_like, shape (2,)
        Rotor thrusts ``[u1, u2]`` in newtons.

    Returns
    -------
    ndarray, shape (6,)

    Raises
    ------
    ValueError
        ``z`` or ``u`` of the wrong shape, not numbers or not finite (named).
    """
    z = quadrotor.as_array(z, "z", (DIM_STATE,))
    u = quadrotor.as_array(u, "u", (DIM_CONTROL,))
    return MODEL.step(z, u)


def get_linearization(z, u):
    """The Jacobians ``A (6, 6)``, ``B (6, 2)`` of :func:`next_state` (or ``(N, 6, 6)``, ``(N, 6, 2)``
    along ``z (6, N)``, ``u (2, N)``)."""
    return MODEL.linearize(z, u)


def simulate(z0, controller, horizon_length, disturbance=False, seed=None, **options):
    """Simulate ``u_i = controller(z_i, i)`` for ``horizon_length`` steps of ``DT`` on this robot.

    As the 2025 module: with ``disturbance=True`` independent uniform(-1, 1) pushes hit
    vx, vy and omega after every step ``i % 25 == 0`` (once a second).  ``seed`` (None,
    an int or a ``numpy.random.Generator``) makes a run reproducible; the other options
    (``measurement_std``, ``delay_steps``, ``fault``, ``push_every``) are those of
    :func:`quadrotor.simulate`.

    Returns
    -------
    t (N+1,), z (6, N+1), u (2, N)
        (a :class:`quadrotor.Simulation`, which unpacks so), ``t[-1] == N * DT``.
    """
    return quadrotor.simulate(z0, controller, horizon_length, disturbance=disturbance, seed=seed, plant=MODEL,
                              **options)


def animate_robot(x, u, dt=DT, filename=None, max_frames=80):
    """Animate a trajectory of this robot (its 0.14 m arms): shown once inline in Jupyter as a
    JavaScript player (no ffmpeg needed), the ``FuncAnimation`` elsewhere; ``filename`` as in
    :func:`quadrotor.animate_robot` (``.gif``, ``.html``, ``.mp4``)."""
    return quadrotor.animate_robot(x, u, dt=dt, filename=filename, max_frames=max_frames, length=LENGTH)
