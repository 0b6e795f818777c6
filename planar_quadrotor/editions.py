"""The course's editions: a handout's quadrotor module as a thin view of the model.

Each edition of the course shipped its own ``quadrotor.py``, with its names, its
robot and its time step.  ``quadrotor_2024.py`` and ``quadrotor_2025.py`` at the
top of the repository are drop-ins for those modules: each sets its constants and
takes its functions from one :class:`Edition`, so the dynamics stay those of
``quadrotor.model(...)``, written once.  What an edition adds to the model:

* the handout's calls and behaviour: ``next_state(z, u)``,
  ``simulate(z0, controller, horizon_length, disturbance=False)`` (a push once a
  second, drawn from NumPy's global generator as the handout draws it, so
  ``np.random.seed(k)`` reproduces the handout's run), ``animate_robot(x, u, dt)``
  (one frame per step, on the handout's fixed +-4 m axes, shown inline without
  ffmpeg);
* what a student of that edition plots with (``plot_trajectory``, ``plot_costs``,
  ``plot_history``) and the tasks on its grid (``flip_cost()``, ``looping_cost()``,
  ``vertical_pose_cost()``), each cost carrying the edition's model, so that
  ``ilqr.solve(z0, cost=quadrotor.looping_cost())`` flies this robot without a
  ``model=``.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

from . import ocp, quadrotor, tasks
from .checks import as_array

__all__ = ["HANDOUT_LIMITS", "Edition", "HandoutFunctions"]

#: The handouts' animation axes, in m (both axes).
HANDOUT_LIMITS = (-4.0, 4.0)


class Edition:
    """One edition's robot and the handout functions over it (module docstring).

    Parameters
    ----------
    mass, inertia, length, dt, gravity : the edition's constants (kg, kg m^2, m, s, m/s^2).
    """

    def __init__(self, mass, inertia, length, dt, gravity):
        self.model = quadrotor.model(mass=mass, inertia=inertia, length=length, gravity=gravity, dt=dt)

    def next_state(self, z, u):
        """Next state after one explicit Euler step of ``DT`` with this edition's robot.

        ``z (6,)``: the state ``[x, vx, y, vy, theta, omega]``; ``u (2,)``: the rotor thrusts in N.
        Returns the next state ``(6,)``; ``ValueError`` names a ``z`` or ``u`` of the wrong shape,
        not numbers or not finite.
        """
        z = as_array(z, "z", (quadrotor.NUMBER_STATES,))
        u = as_array(u, "u", (quadrotor.NUMBER_CONTROLS,))
        return self.model.step(z, u)

    def get_linearization(self, z, u):
        """The Jacobians ``A (6, 6)``, ``B (6, 2)`` of :meth:`next_state` (or ``(N, 6, 6)``,
        ``(N, 6, 2)`` along ``z (6, N)``, ``u (2, N)``)."""
        return self.model.linearize(z, u)

    def simulate(self, z0, controller, horizon_length, disturbance=False, seed=None, **options):
        """Simulate ``u_i = controller(z_i, i)`` for ``horizon_length`` steps of ``DT`` on this robot.

        As the handout: with ``disturbance=True`` uniform(-1, 1) pushes hit vx, vy and omega
        after every step ``i`` that is a whole second (``i % round(1 / DT) == 0``), drawn from
        NumPy's global generator exactly as the handout draws them, so after
        ``np.random.seed(k)`` the run equals the handout's; a controller may return one number,
        which both rotors get.  ``seed`` (an int or a ``numpy.random.Generator``) draws the
        pushes from a generator of its own instead, reproducible and independent of the global
        one; the other options (``measurement_std``, ``delay_steps``, ``fault``, ``push_every``)
        are those of :func:`quadrotor.simulate`.

        Returns ``t (N+1,)``, ``z (6, N+1)``, ``u (2, N)`` (a :class:`quadrotor.Simulation`),
        ``t[-1] == N * DT``.
        """
        return quadrotor.simulate(z0, controller, horizon_length, disturbance=disturbance, seed=seed,
                                  plant=self.model, **options)

    def animate_robot(self, x, u, dt=None, filename=None, max_frames=None, limits=HANDOUT_LIMITS):
        """Animate a trajectory of this robot as the handout does: one frame per step on fixed
        +-4 m axes, shown once inline in Jupyter as a JavaScript player (no ffmpeg needed), the
        ``FuncAnimation`` elsewhere.  ``dt`` defaults to ``DT``; ``max_frames`` caps the frames
        and ``limits=None`` fits the axes to the path; ``filename`` as in
        :func:`quadrotor.animate_robot` (``.gif``, ``.html``, ``.mp4``)."""
        dt = self.model.dt if dt is None else dt
        return quadrotor.animate_robot(x, u, dt=dt, filename=filename, max_frames=max_frames,
                                       length=self.model.length, limits=limits)

    def flip_cost(self):
        """The flip (the 2024 and 2025 assignments' looping) on this edition's grid and robot:
        :func:`tasks.flip_cost` of :attr:`model`, a cost that carries the model."""
        return tasks.flip_cost(self.model)

    looping_cost = flip_cost

    def vertical_pose_cost(self):
        """The vertical pose on this edition's grid and robot (:func:`tasks.vertical_pose_cost`)."""
        return tasks.vertical_pose_cost(self.model)

    plot_trajectory = staticmethod(quadrotor.plot_trajectory)
    plot_costs = staticmethod(quadrotor.plot_costs)
    plot_history = staticmethod(ocp.plot_history)

    def functions(self):
        """What an edition module exports besides its constants, as a :class:`HandoutFunctions`."""
        return HandoutFunctions(*(getattr(self, name) for name in HandoutFunctions._fields))


class HandoutFunctions(NamedTuple):
    """An edition module's functions: the handout's, the plots, the tasks as costs made for its robot."""

    next_state: Callable
    get_linearization: Callable
    simulate: Callable
    animate_robot: Callable
    plot_trajectory: Callable
    plot_costs: Callable
    plot_history: Callable
    looping_cost: Callable
    flip_cost: Callable
    vertical_pose_cost: Callable
