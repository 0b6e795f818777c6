"""Planar (2D) quadrotor: the course's model, simulation and animation, in one file that works alone.

A drop-in for the course's module of the same name: the constants, ``get_next_state``,
``simulate`` and ``animate_robot`` keep their names and shapes (they come first below), and the
file needs only NumPy and Matplotlib, so it can be copied alone into a folder.

* state ``z = [x, vx, y, vy, theta, omega]`` (m, m/s, m, m/s, rad, rad/s), controls ``u = [u1, u2]``
  (N, the thrust of each rotor); a trajectory is ``z (6, N+1)``, ``u (2, N)``, ``t (N+1,)``;
* rotor 1 sits at ``+LENGTH`` along the body axis, rotor 2 at ``-LENGTH`` (``u1 > u2`` turns the
  robot counter-clockwise);
* the dynamics, discretized by one explicit Euler step of ``DELTA_T`` (:func:`euler_terms`, their
  one source)::

      m vx'    = -(u1 + u2) sin(theta)
      m vy'    =  (u1 + u2) cos(theta) - m g          z_{n+1} = z_n + DELTA_T f(z_n, u_n)
      I omega' =  r (u1 - u2)

``get_linearization`` gives the exact Jacobians of that discrete step, for the LQR gains;
simulations always integrate the nonlinear step (the source report rolled its trajectory out
through ``A z + B u``, a different and wrong model away from the linearization point).
"""
from __future__ import annotations

import collections
import functools
import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

MASS = 0.6
INERTIA = 0.15
LENGTH = 0.2
GRAVITY = 9.81
DELTA_T = 0.01
NUMBER_STATES = 6
NUMBER_CONTROLS = 2

#: Rotor thrusts that hold the robot at rest with theta = 0: ``[m g / 2, m g / 2]``.
U_HOVER = np.full(NUMBER_CONTROLS, MASS * GRAVITY / 2.0)

STATE_NAMES = ("x", "vx", "y", "vy", "theta", "omega")
STATE_UNITS = ("m", "m/s", "m", "m/s", "rad", "rad/s")

__all__ = [
    # the course's module
    "MASS", "INERTIA", "LENGTH", "GRAVITY", "DELTA_T", "NUMBER_STATES", "NUMBER_CONTROLS", "get_next_state",
    "simulate", "animate_robot",
    # the rest of the model
    "U_HOVER", "STATE_NAMES", "STATE_UNITS", "get_linearization", "euler_terms", "jacobian_terms", "step",
    "next_states", "second_order_terms", "quadrotor_parameters", "QuadrotorModel", "model", "rollout", "Flight",
    "flight_setup", "RotorFault", "Simulation", "push_interval", "new_figure", "plot_trajectory",
    "plot_tracking_errors", "plot_costs", "THRUST_SCALE", "make_animation", "PLAYER_CSS", "player_html",
    "ANIMATION_FORMATS", "ArgumentTypeError", "as_array", "as_count", "as_positive",
]


# ---------------------------------------------------------------------------
# the course's module: one step, a closed-loop flight, an animation
# ---------------------------------------------------------------------------
def get_next_state(z, u):
    """The state after one explicit Euler step of ``DELTA_T`` from ``z (6,)`` under the thrusts ``u (2,)``.

    Returns a new ``(6,)`` array; ``ValueError`` names an argument of the wrong shape or a value
    that is not a finite number.  The step itself is :func:`euler_terms` (below), the one source of
    the dynamics; :func:`model` makes robots with other parameters.
    """
    values = _plain_point(z, u)
    if values is None:
        values = as_array(z, "z", _STATE_SHAPE).tolist() + as_array(u, "u", _CONTROL_SHAPE).tolist()
    return np.array(_euler(*values, MASS, INERTIA, LENGTH, GRAVITY, DELTA_T))


def simulate(z0, controller, horizon_length, disturbance=False, seed=None, plant=None, measurement_std=None,
             delay_steps=0, fault=None, push_every=None):
    """Fly ``u_i = controller(z_i, i)`` for ``horizon_length`` steps from ``z0``: ``t, z, u = simulate(...)``.

    ``controller`` gets a copy of the state and the step index and returns the two thrusts (or one
    number that both rotors get, as in the course's module).  ``disturbance=True`` pushes the robot
    once a second as the course's module does (after ``np.random.seed(k)`` a run is the handout's,
    bit for bit).  Returns ``t (N+1,)`` in s, ``z (6, N+1)``, ``u (2, N)`` (a :class:`Simulation`,
    which also holds what the controller was given and what it returned).

    The options of a real robot (``seed``, ``plant``, ``measurement_std``, ``delay_steps``,
    ``fault``, ``push_every``) are described at :func:`flight_setup`, which checks them.
    """
    f = flight_setup(z0, controller, horizon_length, disturbance, seed, plant, measurement_std, delay_steps,
                     fault, push_every)
    N, pending, std = f.steps, f.pending, f.std
    t = np.linspace(0.0, N * f.dt, N + 1)
    z = np.empty((N + 1, NUMBER_STATES))  # time-major while running: rows are contiguous
    u = np.empty((N, NUMBER_CONTROLS))
    y = np.empty((N, NUMBER_STATES))
    commanded = u if pending is None else np.empty((N, NUMBER_CONTROLS))
    z[0] = f.z0
    for i in range(N):
        y[i] = z[i] if f.noise is None else z[i] + std * f.noise.standard_normal(NUMBER_STATES)
        commanded[i] = _control(controller(y[i].copy(), i), i)
        if pending is not None:
            pending.append(commanded[i].copy())
            u[i] = pending.popleft()
        z[i + 1] = (f.plant_step if i < f.fault_step else f.faulty_step)(z[i], u[i])
        if f.draw is not None and i % f.push_every == 0:
            z[i + 1, 1::2] += f.draw(-1.0, 1, (3,))
    return Simulation(t, z.T.copy(), u.T.copy(), y.T.copy(), commanded.T.copy())


def animate_robot(x, u, dt=DELTA_T, filename=None, max_frames=80, length=LENGTH, limits=None):
    """Animate a trajectory ``x (6, N+1)``, ``u (2, N)``: in Jupyter it is shown once, inline (no ffmpeg),
    after the figures of the plots the cell made before it.

    ``max_frames`` frames at most (None: one per step), played in real time; ``filename`` writes a
    ``*.gif``, an offline ``*.html`` or an ``*.mp4`` (with ffmpeg) as well; ``limits=(low, high)``
    fixes both axes in m (default: fit the path); ``length`` is the drawn rotor distance.  Returns
    None inside Jupyter (so a call on a cell's last line is not shown twice), else the
    ``FuncAnimation`` (its figure is pyplot's: ``plt.show()`` plays it).  :func:`make_animation`
    builds it without showing it.
    """
    suffix = None if filename is None else Path(filename).suffix.lower()
    if suffix is not None and suffix not in ANIMATION_FORMATS:
        raise ValueError(f"filename must end in one of {', '.join(ANIMATION_FORMATS)} (the format written), "
                         f"got {str(filename)!r}")
    if suffix == ".mp4":
        from matplotlib.animation import writers

        if not writers.is_available("ffmpeg"):
            raise ValueError(f"writing {str(filename)!r} needs ffmpeg, which is not installed: "
                             "write a .gif or an .html instead")
    anim = make_animation(x, u, dt, max_frames=max_frames, length=length, limits=limits)
    if filename is not None:
        fps = max(1, round(1000.0 / _frame_plan(np.shape(x)[1] - 1, dt, max_frames)[1]))
        if suffix == ".gif":
            from matplotlib.animation import PillowWriter

            anim.save(filename, writer=PillowWriter(fps=fps))
        elif suffix == ".mp4":
            anim.save(filename, writer="ffmpeg", fps=fps)
        else:
            Path(filename).write_text(f"<!DOCTYPE html>\n<html><head><meta charset='utf-8'></head><body>\n"
                                      f"{player_html(anim, fps)}\n</body></html>\n", encoding="utf-8")
    if _in_notebook():
        from IPython.display import HTML, display

        page = player_html(anim)
        _show_waiting_figures()  # the figures of the cell's plots before it, in order
        display(HTML(page))
        return None
    return anim


# ---------------------------------------------------------------------------
# linearization
# ---------------------------------------------------------------------------
def get_linearization(z, u, mass=MASS, inertia=INERTIA, length=LENGTH, gravity=GRAVITY, dt=DELTA_T):
    """Exact Jacobians of the discrete step ``z_{n+1} = z_n + DELTA_T f(z_n, u_n)``.

    Parameters
    ----------
    z : array_like, shape (6,) or (6, N)
    u : array_like, shape (2,) or (2, N)
    mass, inertia, length, gravity, dt : float, the robot (default the course's)

    Returns
    -------
    A : ndarray, shape (6, 6) or (N, 6, 6)
        ``d z_{n+1} / d z_n``.
    B : ndarray, shape (6, 2) or (N, 6, 2)
        ``d z_{n+1} / d u_n``.
    """
    values = _plain_point(z, u)
    if values is not None:
        return _jacobian_point(values[4], values[6] + values[7], mass, inertia, length, dt)
    z = np.asarray(z, dtype=float)
    if z.ndim == 1:
        values = as_array(z, "z", _STATE_SHAPE).tolist() + as_array(u, "u", _CONTROL_SHAPE).tolist()
        return _jacobian_point(values[4], values[6] + values[7], mass, inertia, length, dt)
    z = as_array(z, "z", (NUMBER_STATES, "N"))
    u = as_array(u, "u", (NUMBER_CONTROLS, "N"))
    if z.shape[1] != u.shape[1]:
        hint = " (a trajectory's states are (6, N+1): pass z[:, :-1])" if z.shape[1] == u.shape[1] + 1 else ""
        raise ValueError(f"z {z.shape} and u {u.shape} must have the same number of steps{hint}")
    return _jacobians(z, u, mass, inertia, length, gravity, dt)


# ---------------------------------------------------------------------------
# the one source of the dynamics (Numba compiles euler_terms and jacobian_terms for the package)
# ---------------------------------------------------------------------------
def euler_terms(x, vx, y, vy, theta, omega, u1, u2, sin_theta, cos_theta, mass, inertia, length, gravity, dt):
    """The one source of the dynamics: the next ``(x, vx, y, vy, theta, omega)`` after one Euler step.

    Plain arithmetic, so the same lines serve floats (:func:`step`), rows of arrays
    (:func:`next_states`) and the package's compiled kernels (Numba compiles this function);
    ``sin_theta``, ``cos_theta`` are given, so each caller takes them from its own library.
    """
    thrust = (u1 + u2) / mass
    return (x + dt * vx, vx + dt * (-thrust * sin_theta), y + dt * vy, vy + dt * (thrust * cos_theta - gravity),
            theta + dt * omega, omega + dt * (length * (u1 - u2) / inertia))


def jacobian_terms(sin_theta, cos_theta, total, mass, inertia, length, dt):
    """The one source of the Jacobians: the entries of ``A``, ``B`` that are not constants,
    ``(A[1, 4], A[3, 4], B[1, :], B[3, :], B[5, 0])`` (``B[5, 1] = -B[5, 0]``), at the angle's
    sine and cosine and the total thrust ``total``; plain arithmetic like :func:`euler_terms`."""
    thrust = total / mass
    return (-dt * thrust * cos_theta, -dt * thrust * sin_theta, -dt / mass * sin_theta, dt / mass * cos_theta,
            dt * length / inertia)


def step(z, u, mass=MASS, inertia=INERTIA, length=LENGTH, gravity=GRAVITY, dt=DELTA_T):
    """One Euler step without input checking (for inner loops): ``z (6,)``, ``u (2,)`` float arrays.

    The parameters default to the course robot; :func:`model` binds others.
    """
    return np.array(_euler(*z.tolist(), *u.tolist(), mass, inertia, length, gravity, dt))


def _euler(x, vx, y, vy, theta, omega, u1, u2, mass, inertia, length, gravity, dt):
    """The explicit Euler step on plain floats: the next ``(x, vx, y, vy, theta, omega)``."""
    return euler_terms(x, vx, y, vy, theta, omega, u1, u2, math.sin(theta), math.cos(theta), mass, inertia, length,
                       gravity, dt)


def next_states(z, u, mass=MASS, inertia=INERTIA, length=LENGTH, gravity=GRAVITY, dt=DELTA_T):
    """Euler steps of a whole trajectory at once: ``z (6, N)``, ``u (2, N)`` -> ``(6, N)``, no checks."""
    return np.array(euler_terms(*z, *u, np.sin(z[4]), np.cos(z[4]), mass, inertia, length, gravity, dt))


def _plain_point(z, u):
    """``z`` and ``u`` as one list of 8 finite floats if they are float arrays ``(6,)`` and ``(2,)``
    (the common case, checked without building arrays), else None (then the full checks run)."""
    if (type(z) is np.ndarray and type(u) is np.ndarray and z.shape == _STATE_SHAPE and u.shape == _CONTROL_SHAPE
            and z.dtype == _FLOAT and u.dtype == _FLOAT):
        values = z.tolist() + u.tolist()
        if all(map(math.isfinite, values)):
            return values
    return None


_STATE_SHAPE, _CONTROL_SHAPE, _FLOAT = (NUMBER_STATES,), (NUMBER_CONTROLS,), np.dtype(float)


@functools.lru_cache(maxsize=8)
def _kinematics(dt):
    """The constant part of ``A``: the identity plus ``dt`` where a position integrates its velocity."""
    A = np.eye(NUMBER_STATES)
    A[0, 1] = A[2, 3] = A[4, 5] = dt
    A.setflags(write=False)
    return A


def _jacobian_point(theta, total, mass, inertia, length, dt):
    """``A (6, 6)``, ``B (6, 2)`` at one point: the angle ``theta`` and the total thrust ``total``."""
    a14, a34, b1, b3, b5 = jacobian_terms(math.sin(theta), math.cos(theta), total, mass, inertia, length, dt)
    A = _kinematics(dt).copy()  # the identity plus dt on (x, vx), (y, vy), (theta, omega)
    A[1, 4], A[3, 4] = a14, a34
    B = np.zeros((NUMBER_STATES, NUMBER_CONTROLS))
    B[1], B[3], B[5] = b1, b3, (b5, -b5)
    return A, B


def _jacobians(z, u, mass=MASS, inertia=INERTIA, length=LENGTH, gravity=GRAVITY, dt=DELTA_T):
    """Batched Jacobians for ``z (6, N)``, ``u (2, N)`` without checks (``gravity`` does not enter)."""
    a14, a34, b1, b3, b5 = jacobian_terms(np.sin(z[4]), np.cos(z[4]), u[0] + u[1], mass, inertia, length, dt)
    A = np.broadcast_to(_kinematics(dt), (z.shape[1], NUMBER_STATES, NUMBER_STATES)).copy()
    A[:, 1, 4], A[:, 3, 4] = a14, a34
    B = np.zeros((z.shape[1], NUMBER_STATES, NUMBER_CONTROLS))
    B[:, 1, :], B[:, 3, :] = b1[:, None], b3[:, None]
    B[:, 5, 0], B[:, 5, 1] = b5, -b5
    return A, B


def second_order_terms(z, u, lam, mass=MASS, inertia=INERTIA, length=LENGTH, gravity=GRAVITY, dt=DELTA_T):
    """Dynamics curvature contracted with a costate, along a trajectory.

    For ``F(z, u)`` the discrete step and ``lam (N, 6)`` one costate per step,
    returns ``(Fzz, Fuz, Fuu)`` of shapes ``(N, 6, 6)``, ``(N, 2, 6)``,
    ``(N, 2, 2)``: the Hessians of ``lam_n . F(z_n, u_n)``.  Only ``vx`` and
    ``vy`` are nonlinear (in theta and in the total thrust):

    ``d2 vx+/dtheta2 = dt T sin/m``, ``d2 vx+/dtheta du_i = -dt cos/m``,
    ``d2 vy+/dtheta2 = -dt T cos/m``, ``d2 vy+/dtheta du_i = -dt sin/m``
    (``inertia``, ``length`` and ``gravity`` do not enter; they are accepted
    so that every model function takes the same parameters).
    """
    n = z.shape[1]
    s, c = np.sin(z[4]), np.cos(z[4])
    total = u[0] + u[1]
    lx, ly = lam[:, 1], lam[:, 3]
    Fzz = np.zeros((n, 6, 6))
    Fzz[:, 4, 4] = dt / mass * total * (lx * s - ly * c)
    Fuz = np.zeros((n, 2, 6))
    Fuz[:, :, 4] = (-dt / mass * (lx * c + ly * s))[:, None]
    return Fzz, Fuz, np.zeros((n, 2, 2))


# ---------------------------------------------------------------------------
# robots with other parameters
# ---------------------------------------------------------------------------
def quadrotor_parameters(model):
    """``(mass, inertia, length, gravity, dt, (e1, e2))`` that ``model`` declares as a planar quadrotor
    of these dynamics, or None for any other model.

    A check by protocol, not by class: a :class:`QuadrotorModel` from a student's edited copy of this
    file, from the package's copy, or unpickled elsewhere declares the same parameters and is the
    same robot.  A model declares itself by a ``quadrotor_parameters`` attribute.
    """
    declared = getattr(model, "quadrotor_parameters", None)
    if declared is None or callable(declared):
        return None
    return tuple(declared)


@dataclass(frozen=True, eq=False)
class QuadrotorModel:
    """The planar quadrotor with given parameters, as a discrete model for the solvers.

    Usable as ``model=`` of ``ilqr.solve`` and ``mpc.mpc_controller`` and as
    ``plant=`` of :func:`simulate`: it has the attributes the solvers call,

    * ``step(z (6,), u (2,)) -> (6,)``: one Euler step, no checks (:func:`step`);
    * ``linearize(z (6, N), u (2, N)) -> A (N, 6, 6), B (N, 6, 2)``
      (:func:`get_linearization`, so checked, and ``(6,)``, ``(2,)`` also work);
    * ``step_batch(z (6, N), u (2, N)) -> (6, N)`` (:func:`next_states`);
    * ``second_order(z (6, N), u (2, N), lam (N, 6)) -> Fzz (N, 6, 6), Fuz (N, 2, 6), Fuu (N, 2, 2)``
      (:func:`second_order_terms`);

    all the module's functions with this model's parameters, plus
    ``u_hover (2,)``, the thrusts that hold it at rest.  Build it with
    :func:`model` (or directly: the parameters are checked either way).
    Frozen, hashable, compared by the parameters it declares (:func:`quadrotor_parameters`, so
    equal to the same robot made by another copy of this file), and picklable (so it can travel
    to worker processes).

    Attributes
    ----------
    mass : float, kg (> 0);  inertia : float, kg m^2 (> 0);  length : float, m,
    rotor distance from the centre (> 0);  gravity : float, m/s^2 (>= 0);
    dt : float, s, the Euler step (> 0);  efficiency : (float, float), the share of
    its command each rotor delivers (> 0; ``(1, 1)``: ideal rotors, ``(1, 0.8)``: rotor 2
    chipped, it gives 80 % of the thrust asked of it).  Rotor ``i`` pushes with
    ``efficiency[i] * u_i``: every function of the model sees the controls scaled so.
    """

    mass: float = MASS
    inertia: float = INERTIA
    length: float = LENGTH
    gravity: float = GRAVITY
    dt: float = DELTA_T
    efficiency: tuple = (1.0, 1.0)

    def __post_init__(self):
        for name in ("mass", "inertia", "length", "dt"):
            object.__setattr__(self, name, as_positive(getattr(self, name), name))
        object.__setattr__(self, "gravity", as_positive(self.gravity, "gravity", allow_zero=True))
        try:
            pair = tuple(self.efficiency)
        except TypeError:
            pair = ()
        if len(pair) != NUMBER_CONTROLS:
            raise ValueError(f"efficiency must be two numbers (one per rotor), got {self.efficiency!r}")
        pair = tuple(as_positive(e, f"efficiency[{i}]") for i, e in enumerate(pair))
        object.__setattr__(self, "efficiency", pair)
        # the controls' scale, None for ideal rotors (no multiplication in the inner loops)
        object.__setattr__(self, "_scale", None if pair == (1.0, 1.0) else np.array(pair))

    @property
    def parameters(self):
        """``(mass, inertia, length, gravity, dt)``."""
        return (self.mass, self.inertia, self.length, self.gravity, self.dt)

    @property
    def quadrotor_parameters(self):
        """What this model declares (:func:`quadrotor_parameters`): ``(*parameters, efficiency)``."""
        return (*self.parameters, self.efficiency)

    def __eq__(self, other):
        if other is self:
            return True
        theirs = quadrotor_parameters(other)
        return NotImplemented if theirs is None else self.quadrotor_parameters == theirs

    def __hash__(self):
        return hash(self.quadrotor_parameters)

    def __reduce__(self):
        # pickled as the package's class (this file, loaded by the package as planar_quadrotor.quadrotor) when
        # the package is loaded, so that it loads in any folder (a handout's own quadrotor.py there would not
        # have this class); as this file's class otherwise (this file imports nothing of the package)
        packaged = sys.modules.get("planar_quadrotor.quadrotor")
        kind = type(self) if packaged is None else packaged.QuadrotorModel
        return kind, (self.mass, self.inertia, self.length, self.gravity, self.dt, self.efficiency)

    @property
    def u_hover(self):
        """Thrusts ``(2,)`` that hold the robot at rest with theta = 0 (a new array): each rotor
        delivers ``m g / 2``, so the command is ``m g / (2 efficiency_i)``."""
        return np.array([self.mass * self.gravity / (2.0 * e) for e in self.efficiency])

    def step(self, z, u):
        """:func:`step` with this model's parameters (no checks)."""
        if self._scale is not None:
            u = u * self._scale
        return step(z, u, self.mass, self.inertia, self.length, self.gravity, self.dt)

    def linearize(self, z, u):
        """:func:`get_linearization` with this model's parameters."""
        if self._scale is None:
            return get_linearization(z, u, self.mass, self.inertia, self.length, self.gravity, self.dt)
        scale = self._scale if np.ndim(u) == 1 else self._scale[:, None]
        A, B = get_linearization(z, np.asarray(u, dtype=float) * scale, self.mass, self.inertia, self.length,
                                 self.gravity, self.dt)
        return A, B * self._scale

    def step_batch(self, z, u):
        """:func:`next_states` with this model's parameters (no checks)."""
        if self._scale is not None:
            u = u * self._scale[:, None]
        return next_states(z, u, self.mass, self.inertia, self.length, self.gravity, self.dt)

    def second_order(self, z, u, lam):
        """:func:`second_order_terms` with this model's parameters (no checks)."""
        if self._scale is None:
            return second_order_terms(z, u, lam, self.mass, self.inertia, self.length, self.gravity, self.dt)
        Fzz, Fuz, Fuu = second_order_terms(z, u * self._scale[:, None], lam, self.mass, self.inertia, self.length,
                                           self.gravity, self.dt)
        return Fzz, Fuz * self._scale[None, :, None], Fuu


def model(mass=MASS, inertia=INERTIA, length=LENGTH, gravity=GRAVITY, dt=DELTA_T, efficiency=(1.0, 1.0)):
    """A :class:`QuadrotorModel` of a robot with other parameters (default: the course robot).

    Parameters
    ----------
    mass : float, kg, > 0
    inertia : float, kg m^2, > 0
    length : float, m, > 0 (each rotor's distance from the centre)
    gravity : float, m/s^2, >= 0
    dt : float, s, > 0 (the Euler step)
    efficiency : (float, float), > 0: the share of its command each rotor delivers

    Returns
    -------
    QuadrotorModel
        E.g. ``model(mass=0.45, inertia=0.09, length=0.14, dt=0.04)`` for the
        2025 edition of the course; ``model()`` steps exactly like :func:`step`.

    Raises
    ------
    ValueError
        A parameter that is not a finite real number in its range (bools are
        rejected); the message names it.
    """
    return QuadrotorModel(mass, inertia, length, gravity, dt, efficiency)


def rollout(z0, u):
    """States ``(6, N+1)`` the course robot reaches from ``z0`` under the open-loop controls ``u (2, N)``
    (:func:`simulate` with the controls replayed)."""
    u = as_array(u, "u", (NUMBER_CONTROLS, "N"))
    return simulate(z0, _Replay(u), u.shape[1])[1]


class _Replay:
    """The controller that replays ``u (2, N)``: ``u[:, i]`` at step ``i``."""

    def __init__(self, u):
        self.u = u

    def __call__(self, z, i):
        return self.u[:, i]


# ---------------------------------------------------------------------------
# simulation: the options of a real robot
# ---------------------------------------------------------------------------
class Flight(NamedTuple):
    """What :func:`flight_setup` makes of :func:`simulate`'s arguments (checked)."""

    z0: np.ndarray
    steps: int
    dt: float
    plant_step: object
    faulty_step: object
    fault_step: int
    push_every: int
    draw: object
    std: object
    noise: object
    pending: object


def flight_setup(z0, controller, horizon_length, disturbance=False, seed=None, plant=None, measurement_std=None,
                 delay_steps=0, fault=None, push_every=None):
    """:func:`simulate`'s arguments, checked, as a :class:`Flight`.

    Parameters
    ----------
    z0 : array_like, shape (6,)
        Initial state.
    controller : callable ``controller(z, i) -> u``
        Gets a copy of the state (mutating it does not change the log; with
        ``measurement_std`` the measured state) and the step index; returns two
        thrusts (a list or any array of two numbers), or one number that both rotors
        get (as in the course's module).
    horizon_length : int
        Number of steps N.
    disturbance : bool
        As in the course module: after every step ``i`` with ``i % push_every == 0``,
        independent uniform(-1, 1) pushes are added to vx, vy and omega of the
        next state.
    seed : None, int or numpy.random.Generator
        Source of the pushes.  ``None`` (the default): NumPy's global generator, drawn
        exactly as the course's module draws it (``np.random.uniform(-1., 1, (3,))`` after
        each push step, nothing else), so after ``np.random.seed(k)`` a run equals the
        handout's bit for bit and leaves the global generator where the handout's does.
        An int or a Generator: a generator of its own, independent of the global one and
        reproducible (what the robustness study and the tests use).  The measurement noise
        has a stream of its own derived from ``seed`` (fresh entropy for ``None``), so the
        pushes are the same draws with or without noise.
    plant : None or QuadrotorModel
        The robot that flies (default the course robot, :func:`step`), e.g.
        ``model(mass=0.7)`` to fly a controller designed for another model.
        Any object with ``step(z (6,), u (2,)) -> (6,)`` and a positive
        ``dt`` will do (and ``u_hover`` with ``delay_steps``).  The pushes
        follow the same random stream for a given seed, whatever the plant.
    measurement_std : None, float or (6,)
        Standard deviations of white Gaussian measurement noise on each state component
        (e.g. ``(0.002, 0.05, 0.002, 0.05, 0.005, 0.05)``: mm, cm/s, rad): the controller
        gets ``z_i + noise``.  None: the exact state.
    delay_steps : int >= 0
        The control returned at step ``i`` acts at step ``i + delay_steps``; before the first
        one arrives the plant gets its hover thrust ``plant.u_hover``.
    fault : None or RotorFault
        A rotor that loses thrust from ``fault.time`` on (the plant must be a QuadrotorModel).
    push_every : None or int >= 1
        Steps between pushes; default one a second, :func:`push_interval` of the plant's
        ``dt`` (100 steps for the course robot, 25 at ``dt = 0.04``).

    Raises
    ------
    ValueError
        Bad ``z0``, ``horizon_length``, ``measurement_std``, ``delay_steps``, ``fault``'s numbers
        or ``push_every`` (named); a controller made for a model of another time step than the
        plant's (its ``model``, or its object's for a plan's ``policy``); ``simulate`` also raises it
        for a controller output that is not two finite numbers (naming the step).
    TypeError
        A ``controller`` that is not callable, a ``plant`` without ``step``, a ``fault`` that is
        not a :class:`RotorFault`.
    """
    z0 = as_array(z0, "z0", (NUMBER_STATES,))
    N = as_count(horizon_length, "horizon_length", 0)
    if not callable(controller):
        raise TypeError("controller must be callable as controller(z, i)")
    if plant is None:
        plant = _COURSE
    plant_step, dt = getattr(plant, "step", None), getattr(plant, "dt", None)
    if not callable(plant_step):
        raise TypeError(f"plant must have a step(z, u) method (e.g. quadrotor.model(...)), got {plant!r}")
    dt = as_positive(dt, "plant.dt")
    # a controller made for a model (a plan's policy, an MPC) declares it; one of another time step
    # would fly the plant on the wrong clock (a 1000-step plan of 0.01 s over 40 s of a 0.04 s robot)
    made_for = getattr(getattr(controller, "__self__", controller), "model", None)
    if getattr(made_for, "dt", None) not in (None, dt):
        raise ValueError(f"the controller was made for a model stepping {made_for.dt:g} s ({made_for!r}), and the "
                         f"plant steps {dt:g} s ({plant!r}): plan or build the controller for this plant's model "
                         f"(e.g. with the edition's own cost, quadrotor_2025.looping_cost())")
    every = push_interval(dt) if push_every is None else as_count(push_every, "push_every", 1)
    std = _measurement_std(measurement_std)
    delay = as_count(delay_steps, "delay_steps", 0)
    pending = None
    if delay:
        hover = as_array(getattr(plant, "u_hover", None), "plant.u_hover (the thrust before the first delayed "
                         "control)", (NUMBER_CONTROLS,))
        pending = collections.deque(hover.copy() for _ in range(delay))
    fault_step, faulty_step = N, None
    if fault is not None:
        if not all(hasattr(fault, name) for name in RotorFault._fields):
            raise TypeError(f"fault must be a quadrotor.RotorFault(rotor, efficiency, time), got {fault!r}")
        faulty_step = fault.apply(plant).step
        fault_step = math.ceil(as_positive(fault.time, "fault.time", allow_zero=True) / dt - 1e-9)
    draw = _push_source(seed) if disturbance else None
    noise = None if std is None else np.random.default_rng(_noise_seed(seed))
    return Flight(z0, N, dt, plant_step, faulty_step, fault_step, every, draw, std, noise, pending)


class RotorFault(NamedTuple):
    """A rotor that loses thrust in flight: from ``time`` (s) on, rotor ``rotor`` (1 or 2) delivers
    ``efficiency`` (0..1] of its command (a chipped propeller).  Give it to :func:`simulate`
    (``fault=``); :meth:`apply` is the plant after the fault."""

    rotor: int
    efficiency: float
    time: float

    def apply(self, plant):
        """The :class:`QuadrotorModel` ``plant`` with the fault (its other rotor unchanged)."""
        declared = quadrotor_parameters(plant)
        if declared is None:
            raise TypeError(f"a rotor fault needs a quadrotor.model(...) plant, got {type(plant).__name__}")
        if self.rotor not in (1, 2):
            raise ValueError(f"fault.rotor must be 1 or 2, got {self.rotor!r}")
        *parameters, efficiency = declared
        efficiency = list(efficiency)
        efficiency[self.rotor - 1] *= as_positive(self.efficiency, "fault.efficiency")
        return model(*parameters, efficiency=tuple(efficiency))


class Simulation(tuple):
    """What :func:`simulate` returns: the tuple ``(t, z, u)`` (so ``t, z, u = simulate(...)`` works),
    with the same as attributes and what the controller saw and said:

    * ``t (N+1,)``, ``z (6, N+1)`` the true states, ``u (2, N)`` the controls that acted;
    * ``measurements (6, N)``: the state the controller was given at each step (``z`` plus the
      measurement noise);
    * ``commanded (2, N)``: what the controller returned at each step (``u`` shifted by the delay).
    """

    def __new__(cls, t, z, u, measurements, commanded):
        self = super().__new__(cls, (t, z, u))
        self.t, self.z, self.u = t, z, u
        self.measurements, self.commanded = measurements, commanded
        return self


def push_interval(dt):
    """Steps between pushes of :func:`simulate`: one push a second of simulated time, ``round(1 s / dt)``
    (100 at the course's 0.01 s, as in the course module; 25 at the 2025 edition's 0.04 s)."""
    return max(1, round(1.0 / as_positive(dt, "dt")))


def _push_source(seed):
    """``draw(low, high, size)``: the pushes' uniform draws, from NumPy's global generator for
    ``seed=None`` (as the course's module), else from ``numpy.random.default_rng(seed)``."""
    if seed is None:
        return np.random.uniform
    return np.random.default_rng(seed).uniform


def _control(value, i):
    """A controller's output as two finite thrusts ``(2,)`` (one number: both rotors get it, as the
    course's module broadcasts it); ``ValueError`` naming the step otherwise."""
    if value is None:
        raise ValueError(f"controller returned None at step {i}: it must return the two thrusts [u1, u2]")
    try:
        ui = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"controller returned {value!r} at step {i}, not two numbers: {exc}") from None
    if ui.size == 1:
        ui = np.full(NUMBER_CONTROLS, ui.item())
    if ui.size != NUMBER_CONTROLS:
        raise ValueError(f"controller returned {ui.size} numbers at step {i}, expected {NUMBER_CONTROLS} "
                         "(or one for both rotors)")
    ui = ui.reshape(NUMBER_CONTROLS)
    if not (math.isfinite(ui[0]) and math.isfinite(ui[1])):
        raise ValueError(f"controller returned a non-finite control {ui} at step {i}")
    return ui


def _measurement_std(value):
    """``measurement_std`` as a ``(6,)`` array of non-negative numbers, or None (no noise)."""
    if value is None:
        return None
    try:
        std = np.broadcast_to(np.asarray(value, dtype=float), (NUMBER_STATES,)).copy()
    except (TypeError, ValueError):
        raise ValueError(f"measurement_std must be a number or {NUMBER_STATES} numbers (one per state), "
                         f"got {value!r}") from None
    if not (np.isfinite(std).all() and (std >= 0).all()):
        raise ValueError(f"measurement_std must be finite and >= 0, got {value!r}")
    return std


def _noise_seed(seed):
    """The measurement noise's own stream, derived from the push ``seed`` (the pushes stay the same draws)."""
    if isinstance(seed, np.random.Generator):
        return seed.bit_generator.seed_seq.spawn(1)[0]
    return np.random.SeedSequence(seed).spawn(1)[0]


# ---------------------------------------------------------------------------
# plots
# ---------------------------------------------------------------------------
def new_figure(figsize, layout="constrained", dpi=None):
    """A new pyplot Figure for a plot helper (``layout``, ``dpi`` as matplotlib's), shown once.

    In a script ``plt.show()`` shows it (and ``plt.savefig`` saves it).  In Jupyter (the inline
    backend) every helper's figure is shown once, in the order the helpers made them: at the end of
    the cell, as pyplot figures are; or earlier, when the cell displays it (it is the cell's last
    expression, or ``display(fig)``) or an animation comes after it.  Shown, it is closed from
    pyplot, so the end of the cell does not show it a second time; ``fig.savefig`` still works.
    """
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=figsize, layout=layout, dpi=dpi)
    if _in_notebook() and _inline_backend():
        fig._ipython_display_ = functools.partial(_display_in_order, fig)  # IPython's hook for display(fig)
    return fig


def _inline_backend():
    """Whether pyplot draws with Jupyter's inline backend (which shows the open figures at a cell's end)."""
    import matplotlib

    return matplotlib.get_backend() in ("inline", "module://matplotlib_inline.backend_inline",
                                        "module://ipykernel.pylab.backend_inline")


def _waiting_figures():
    """The helpers' figures still open in pyplot (not yet shown), in the order they were made: those
    with the hook of :func:`new_figure`, whichever copy of this file made them (the package runs it
    as ``planar_quadrotor.quadrotor`` beside ``import quadrotor``)."""
    from matplotlib._pylab_helpers import Gcf

    figures = [manager.canvas.figure for manager in Gcf.get_all_fig_managers()]
    return sorted((f for f in figures if "_ipython_display_" in vars(f)), key=lambda f: f.number)


def _display_in_order(fig):
    """IPython's ``_ipython_display_`` of a helper's figure, called for the cell's value, ``display(fig)``
    and the inline backend's own showing: show the waiting figures made up to ``fig`` (so the order
    stays that of the calls), each once, then close them from pyplot.  A figure no longer waiting
    (shown in an earlier cell) is shown again, as IPython shows any value."""
    waiting = _waiting_figures()
    if fig not in waiting:
        _show_figure(fig)
        return
    for f in waiting:
        if f.number <= fig.number:
            _show_figure(f)


def _show_waiting_figures():
    """Show the helpers' figures waiting for the end of the cell now (before an animation)."""
    for f in _waiting_figures():
        _show_figure(f)


def _show_figure(fig):
    """Display ``fig`` with IPython's formatters (its own hook set aside meanwhile), then close it from pyplot."""
    import matplotlib.pyplot as plt
    from IPython.display import display

    hook = vars(fig).pop("_ipython_display_", None)
    try:
        display(fig)  # IPython's own formatters (PNG, the alternative text of analysis)
    finally:
        if hook is not None:
            fig._ipython_display_ = hook
    plt.close(fig)


def plot_trajectory(t, z, u, z_ref=None, title=None, fig=None, label="robot", waypoints=None):
    """Plot a simulation: x-y path, positions, angle and thrusts against time.

    Parameters
    ----------
    t : (N+1,) time in s;  z : (6, N+1) states;  u : (2, N) controls.
    z_ref : optional (6, N+1) or (6,) reference drawn dashed.
    waypoints : optional sequence of (x, y) marked with stars on the path.
    fig : optional matplotlib Figure to draw into (it is cleared).

    Returns
    -------
    matplotlib.figure.Figure
    """
    z = as_array(z, "z", (NUMBER_STATES, "N+1"))
    t = as_array(t, f"t (one time per state of z {z.shape})", (z.shape[1],))
    u = as_array(u, f"u (one control per step of z {z.shape})", (NUMBER_CONTROLS, z.shape[1] - 1))
    if fig is None:
        fig = new_figure((11, 6.5))
    else:
        fig.clear()
    ax_xy, ax_pos, ax_th, ax_u = fig.subplots(2, 2).ravel()
    ref = None
    if z_ref is not None:
        z_ref = np.asarray(z_ref, dtype=float)
        ref = as_array(z_ref[:, None] if z_ref.ndim == 1 else z_ref, "z_ref", (NUMBER_STATES, "N+1"))
        if ref.shape[1] not in (1, z.shape[1]):
            raise ValueError(f"z_ref must have shape (6,) or (6, {z.shape[1]}), got {z_ref.shape}")
        ref = np.broadcast_to(ref, z.shape)

    ax_xy.plot(z[0], z[2], label=label)
    ax_xy.plot(z[0, 0], z[2, 0], "go", label="start")
    ax_xy.plot(z[0, -1], z[2, -1], "rs", label="end")
    if ref is not None:
        ax_xy.plot(ref[0], ref[2], "k--", lw=1, label="reference")
    if waypoints is not None:
        wp = np.asarray(waypoints, dtype=float).reshape(-1, 2)
        ax_xy.plot(wp[:, 0], wp[:, 1], "k*", ms=12, label="waypoints")
    ax_xy.set(xlabel="x [m]", ylabel="y [m]", title="path")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.legend(fontsize="small")

    for idx, style in ((0, "C0"), (2, "C1")):
        ax_pos.plot(t, z[idx], style, label=STATE_NAMES[idx])
        if ref is not None:
            ax_pos.plot(t, ref[idx], style + "--", lw=1, label=STATE_NAMES[idx] + " ref")
    ax_pos.set(xlabel="time [s]", ylabel="position [m]", title="position")
    ax_pos.legend(fontsize="small")

    ax_th.plot(t, z[4], "C2", label="theta")
    if ref is not None:
        ax_th.plot(t, ref[4], "C2--", lw=1, label="theta ref")
    ax_th.set(xlabel="time [s]", ylabel="theta [rad]", title="orientation")
    ax_th.legend(fontsize="small")

    ax_u.plot(t[:-1], u[0], label="u1")
    ax_u.plot(t[:-1], u[1], label="u2")
    ax_u.axhline(0.0, color="k", lw=0.5)
    ax_u.set(xlabel="time [s]", ylabel="thrust [N]", title="controls")
    ax_u.legend(fontsize="small")
    if title:
        fig.suptitle(title)
    return fig


def plot_tracking_errors(runs, fig=None):
    """Position and angle errors against time for several runs.

    ``runs`` maps a label to ``(t, z, z_ref)`` with ``t (N+1,)``,
    ``z, z_ref (6, N+1)``.  Returns the Figure.
    """
    fig = new_figure((11, 3.6)) if fig is None else fig
    fig.clear()
    ax_pos, ax_th = fig.subplots(1, 2)
    for label, (t, z, z_ref) in runs.items():
        ax_pos.plot(t, np.hypot(z[0] - z_ref[0], z[2] - z_ref[2]), label=label)
        ax_th.plot(t, z[4] - z_ref[4], label=label)
    ax_pos.set(xlabel="time [s]", ylabel="position error [m]", title="distance to the reference point")
    ax_th.set(xlabel="time [s]", ylabel="theta - theta_ref [rad]", title="angle error")
    ax_pos.legend(fontsize="small")
    return fig


def plot_costs(costs, iterations=None, title="cost against iteration", fig=None):
    """Plot of ``J - J_final`` against iteration, every point: a symmetric log axis (logarithmic
    away from zero, linear near it), so the last point (zero) and the points of a solver that
    passed below its final cost on the way (a filter line search may) are drawn too.

    ``plot_costs(result)`` with what ``ilqr.solve`` returns, or ``plot_costs(costs, iterations)``:
    ``costs``, J after the initial guess and after every accepted step (``result.costs``);
    ``iterations``, the iteration number of each entry (``result.cost_iterations``; default
    0, 1, 2, ...).  Returns the Figure.
    """
    if hasattr(costs, "cost_iterations") and hasattr(costs, "costs"):
        if iterations is not None:
            raise ValueError("plot_costs(result) takes the iterations from the result: give no iterations")
        costs, iterations = costs.costs, costs.cost_iterations
    costs = np.asarray(costs, dtype=float)
    if costs.ndim != 1:
        raise ValueError(f"costs must be a sequence of J values (result.costs), got shape {costs.shape}")
    if iterations is None:
        its = np.arange(costs.size)
    else:
        its = np.asarray(iterations)
        if its.shape != costs.shape:
            raise ValueError(f"iterations must give the iteration of each cost (result.cost_iterations, "
                             f"{costs.size} numbers), got {iterations!r}; or call plot_costs(result)")
    fig = new_figure((6, 3.4)) if fig is None else fig
    fig.clear()
    ax = fig.add_subplot()
    gap = costs - costs[-1]
    nonzero = np.abs(gap[gap != 0])
    ax.plot(its, gap, ".-")
    ax.set_yscale("symlog", linthresh=nonzero.min() if nonzero.size else 1.0)
    ax.set(xlabel="iteration", ylabel="J - J_final (cost units, symmetric log)", title=title)
    ax.grid(True, which="both", alpha=0.3)
    return fig


# ---------------------------------------------------------------------------
# animation
# ---------------------------------------------------------------------------
THRUST_SCALE = 0.06  # m of drawn thrust line per newton


def _frame_plan(n_steps, dt, max_frames):
    """Frame indices (at most ``max_frames``, evenly spaced; None: every step) and the real-time
    interval in ms."""
    count = n_steps + 1 if max_frames is None else min(as_count(max_frames, "max_frames", 1), n_steps + 1)
    frames = np.unique(np.linspace(0, n_steps, count).round().astype(int))
    interval = 1000.0 * dt * n_steps / max(len(frames) - 1, 1)
    return frames, max(interval, 1.0)


class _Drawing:
    """An animation's figure and how its frames differ: ``draw(n)`` sets the ``moving`` artists to
    step ``n``; ``above`` are the still artists drawn over them (the spines, the legend).  What
    :func:`player_html` needs to draw only what moves (:func:`_frame_pngs`)."""

    def __init__(self, figure, draw, frames, interval, moving, above):
        self.figure, self.draw, self.frames, self.interval = figure, draw, frames, interval
        self.moving, self.above = tuple(moving), tuple(above)
        self.pngs = None  # the frames once encoded (base64 PNG), as to_jshtml keeps its page


def make_animation(x, u, dt=DELTA_T, max_frames=80, length=LENGTH, limits=None):
    """Build (do not show) a matplotlib animation of a state trajectory.

    Parameters
    ----------
    x : (6, N+1) states;  u : (2, N) controls;  dt : time step in s.
    max_frames : upper bound on the number of frames (evenly spaced in time,
        played back in real time); None: one frame per step.
    length : the rotors' distance from the centre in m, as drawn (default the course robot's).
    limits : None (the axes fit the path) or ``(low, high)`` in m for both axes, e.g.
        ``(-4, 4)`` as the handouts draw.

    Returns
    -------
    matplotlib.animation.FuncAnimation
        Its figure is pyplot's outside Jupyter (``plt.show()`` plays it), a plain one in a
        notebook (no stray static copy is drawn there).  :func:`player_html` draws its frames
        without redrawing what does not move.
    """
    from matplotlib.animation import FuncAnimation

    x = as_array(x, "x", (NUMBER_STATES, "N+1"))
    u = as_array(u, "u", (NUMBER_CONTROLS, x.shape[1] - 1))
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt}")
    n_steps = x.shape[1] - 1
    frames, interval = _frame_plan(n_steps, dt, max_frames)
    u_full = np.concatenate([u, u[:, -1:]], axis=1) if n_steps else np.zeros((2, 1))

    if _in_notebook():
        from matplotlib.figure import Figure

        fig = Figure(figsize=(4.0, 4.0), dpi=60)
    else:
        import matplotlib.pyplot as plt

        fig = plt.figure(figsize=(4.0, 4.0), dpi=60)
    ax = fig.add_subplot()
    fig.subplots_adjust(left=0.16, right=0.97, bottom=0.12, top=0.92)
    if limits is None:
        margin = 0.6
        lo = min(x[0].min(), x[2].min()) - margin
        hi = max(x[0].max(), x[2].max()) + margin
        cx, cy = (x[0].min() + x[0].max()) / 2, (x[2].min() + x[2].max()) / 2
        half = max(hi - lo, 2.0) / 2
        xlim, ylim = (cx - half, cx + half), (cy - half, cy + half)
    else:
        lo, hi = (float(v) for v in limits)
        if not lo < hi:
            raise ValueError(f"limits must be (low, high) with low < high, got {limits!r}")
        xlim = ylim = (lo, hi)
    ax.set(xlim=xlim, ylim=ylim, xlabel="x [m]", ylabel="y [m]")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    (path,) = ax.plot([], [], color="0.6", lw=1)
    (body,) = ax.plot([], [], "k-", lw=3, solid_capstyle="round")
    (thrust1,) = ax.plot([], [], "r-", lw=2, label="u1")
    (thrust2,) = ax.plot([], [], "b-", lw=2, label="u2")
    legend = ax.legend(loc="upper right", fontsize="small")
    title = ax.set_title("")

    def draw(n):
        px, py, th = x[0, n], x[2, n], x[4, n]
        ax_dir = np.array([math.cos(th), math.sin(th)]) * length
        normal = np.array([-math.sin(th), math.cos(th)])
        r1 = np.array([px, py]) + ax_dir
        r2 = np.array([px, py]) - ax_dir
        body.set_data([r2[0], r1[0]], [r2[1], r1[1]])
        for line, rotor, thrust in ((thrust1, r1, u_full[0, n]), (thrust2, r2, u_full[1, n])):
            tip = rotor + THRUST_SCALE * thrust * normal
            line.set_data([rotor[0], tip[0]], [rotor[1], tip[1]])
        path.set_data(x[0, : n + 1], x[2, : n + 1])
        title.set_text(f"t = {n * dt:5.2f} s")
        return path, body, thrust1, thrust2, title

    anim = FuncAnimation(fig, draw, frames=frames, interval=interval, blit=False)
    anim._quadrotor_drawing = _Drawing(fig, draw, frames, interval, (path, body, thrust1, thrust2, title),
                                       (*ax.spines.values(), legend))
    return anim


def _in_notebook():
    try:
        from IPython import get_ipython
    except ImportError:
        return False
    shell = get_ipython()
    return shell is not None and hasattr(shell, "kernel")


# matplotlib's to_jshtml player draws its buttons with the Font Awesome icon font, which it loads
# from the network; these plain characters draw them offline instead.
PLAYER_CSS = """
.anim-buttons i.fa { font-style: normal; font-family: "DejaVu Sans", sans-serif; display: inline-block; }
.anim-buttons .fa-minus::before { content: "\\2212"; }
.anim-buttons .fa-plus::before { content: "+"; }
.anim-buttons .fa-fast-backward::before { content: "\\25C0\\25C0"; letter-spacing: -0.3em; }
.anim-buttons .fa-step-backward::before { content: "\\2223\\25C0"; }
.anim-buttons .fa-play::before { content: "\\25B6"; }
.anim-buttons .fa-flip-horizontal { transform: scaleX(-1); }
.anim-buttons .fa-pause::before { content: "\\2016"; font-weight: bold; }
.anim-buttons .fa-step-forward::before { content: "\\25B6\\2223"; }
.anim-buttons .fa-fast-forward::before { content: "\\25B6\\25B6"; letter-spacing: -0.3em; }
"""


_REMOTE_ICON_FONT = re.compile(r"<link[^>]*font-awesome[^>]*>", re.IGNORECASE)


def player_html(anim, fps=None):
    """The animation as matplotlib's JavaScript player (``to_jshtml``'s page), made offline: the
    remote icon-font link replaced by :data:`PLAYER_CSS`.  Needs no ffmpeg and fetches nothing.

    For an animation of :func:`make_animation` the frames are those ``to_jshtml`` embeds (the same
    PNG pixels), drawn faster: what does not move is drawn once and restored, and each frame draws
    only the robot, its path and the time (:func:`_frame_pngs`).  Any other animation goes through
    ``to_jshtml``.
    """
    drawing = getattr(anim, "_quadrotor_drawing", None)
    try:
        from matplotlib._animation_data import DISPLAY_TEMPLATE, JS_INCLUDE, STYLE_INCLUDE
    except ImportError:  # a matplotlib without to_jshtml's templates there
        drawing = None
    if drawing is None:
        page = anim.to_jshtml(fps=fps)
    else:
        import uuid

        if drawing.pngs is None:
            drawing.pngs = _frame_pngs(drawing)
        anim._draw_was_started = True  # rendered: no "deleted without rendering" warning (as Animation.save)
        fps = 1000.0 / drawing.interval if fps is None else fps
        mode = "loop" if getattr(anim, "_repeat", False) else "once"  # as to_jshtml
        checked = dict(once_checked="", loop_checked="", reflect_checked="")
        checked[f"{mode}_checked"] = "checked"
        frames = "\n" + "".join(f'  frames[{i}] = "data:image/png;base64,{png}"\n'
                                for i, png in enumerate(drawing.pngs))
        page = JS_INCLUDE + STYLE_INCLUDE + DISPLAY_TEMPLATE.format(
            id=uuid.uuid4().hex, Nframes=len(drawing.pngs), fill_frames=frames, interval=1000 // fps, **checked)
    return _REMOTE_ICON_FONT.sub("", page) + f'<style type="text/css">{PLAYER_CSS}</style>'


def _frame_pngs(drawing):
    """Every frame of a :class:`_Drawing` as base64 PNG: the pixels ``to_jshtml`` saves (an Agg
    canvas at the savefig dpi, the face colour on white), but what does not move is drawn once.
    Two backgrounds are kept, without and with the ``above`` artists: a frame whose moving artists
    stay clear of them is the full one plus the moving artists; one that comes near them (a path
    under the legend, at an edge) the bare one plus all of them in matplotlib's drawing order.
    Frames beyond ``animation.embed_limit`` MB are dropped with a warning, as matplotlib's HTML
    writer drops them."""
    import base64
    import logging

    import matplotlib
    from matplotlib import colors
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = drawing.figure
    dpi = matplotlib.rcParams["savefig.dpi"]
    face = matplotlib.rcParams["savefig.facecolor"]
    r, g, b, a = colors.to_rgba(fig.get_facecolor() if face == "auto" else face)
    original = fig.canvas, fig.dpi, fig.get_facecolor()
    canvas = FigureCanvasAgg(fig)  # the figure drawn off screen; its own canvas is given back below
    canvas._is_saving = True  # as Animation.save: drawing does not start the animation's timer
    limit = matplotlib.rcParams["animation.embed_limit"] * 1024 * 1024
    pngs, total = [], 0
    try:
        if dpi != "figure":
            fig.dpi = dpi
        fig.set_facecolor((a * r + 1 - a, a * g + 1 - a, a * b + 1 - a))  # pre-composited on white, as saved
        for artist in drawing.moving + drawing.above:
            artist.set_visible(False)
        canvas.draw()
        renderer = canvas.get_renderer()
        bare = canvas.copy_from_bbox(fig.bbox)
        for artist in drawing.above:
            artist.set_visible(True)
            artist.draw(renderer)
        full = canvas.copy_from_bbox(fig.bbox)
        for artist in drawing.moving:
            artist.set_visible(True)
        layers = sorted(drawing.moving + drawing.above, key=lambda artist: artist.get_zorder())  # as Axes.draw
        # for each moving artist, the boxes of the still artists matplotlib draws over it
        zones = [(artist.get_zorder(), _reach(artist, renderer)) for artist in drawing.above]
        over = [(artist, [zone for zorder, zone in zones if zorder > artist.get_zorder()]) for artist in drawing.moving]
        over = [(artist, tuple(np.concatenate(corner) for corner in zip(*boxes))) for artist, boxes in over if boxes]
        for n in drawing.frames:
            drawing.draw(n)
            clear = not any(_overlaps(_reach(artist, renderer), boxes) for artist, boxes in over)
            canvas.restore_region(full if clear else bare)
            for artist in drawing.moving if clear else layers:
                artist.draw(renderer)
            png = base64.b64encode(_png(np.asarray(canvas.buffer_rgba())[..., :3])).decode("ascii")
            total += len(png)
            if total >= limit:
                logging.getLogger("matplotlib.animation").warning(
                    "Animation size has reached %s bytes, exceeding the limit of %s. If you're sure you want a "
                    "larger animation embedded, set the animation.embed_limit rc parameter to a larger value "
                    "(in MB). This and further frames will be dropped.", total, limit)
                break
            pngs.append(png)
    finally:
        for artist in drawing.moving + drawing.above:
            artist.set_visible(True)
        fig.dpi = original[1]
        fig.set_facecolor(original[2])
        fig.set_canvas(original[0])
    return pngs


def _reach(artist, renderer):
    """Boxes ``lo, hi`` (``(k, 2)`` corners in pixels) that hold every pixel an artist may colour: a
    line's segments each in its own box, another artist its extent; padded by half the line width
    (1 pt if it has none) and two pixels (antialiasing, snapping)."""
    width = artist.get_linewidth() if hasattr(artist, "get_linewidth") else 1.0
    pad = 2.0 + width * artist.get_figure().dpi / 144.0
    if hasattr(artist, "get_xydata"):  # a line
        xy = artist.get_transform().transform(artist.get_xydata()).reshape(-1, 2)
        ends = np.stack([xy[:-1], xy[1:]]) if len(xy) > 1 else xy[None]
    else:
        ends = artist.get_window_extent(renderer).get_points()[:, None, :]
    return ends.min(axis=0) - pad, ends.max(axis=0) + pad


def _overlaps(a, b):
    """Whether a box of ``a`` meets a box of ``b`` (both as :func:`_reach` gives them)."""
    (alo, ahi), (blo, bhi) = a, b
    return bool(np.any(np.all(alo[:, None] < bhi[None], axis=2) & np.all(ahi[:, None] > blo[None], axis=2)))


def _png(rgb):
    """An ``(h, w, 3)`` uint8 image as PNG bytes, lossless: with a palette when it has at most 256
    colours (most frames on the handout's +-4 m axes have; about a third of the size), else RGB."""
    import io

    from PIL import Image

    packed = (rgb[..., 0].astype(np.uint32) << 16) | (rgb[..., 1].astype(np.uint32) << 8) | rgb[..., 2]
    palette, index = np.unique(packed.ravel(), return_inverse=True)
    if palette.size <= 256:
        image = Image.fromarray(index.reshape(rgb.shape[:2]).astype(np.uint8), "P")
        image.putpalette(np.stack([palette >> 16, (palette >> 8) & 255, palette & 255], axis=1)
                         .astype(np.uint8).tobytes())
    else:
        image = Image.fromarray(np.ascontiguousarray(rgb), "RGB")
    out = io.BytesIO()
    image.save(out, format="png")
    return out.getvalue()


ANIMATION_FORMATS = (".gif", ".html", ".mp4")


# ---------------------------------------------------------------------------
# input checking (here, so that this file works alone; the package takes them from here)
# ---------------------------------------------------------------------------
class ArgumentTypeError(TypeError, ValueError):
    """A wrong kind of argument (text where a number belongs, a float where a count does): a
    ``TypeError``, and a ``ValueError`` as well, so that code written when these checks raised
    ``ValueError`` for it still catches it (as NumPy's ``AxisError`` is both a ``ValueError`` and an
    ``IndexError``).  A value of the right kind that is out of range raises ``ValueError``."""


def as_array(value, name, shape):
    """Return ``value`` as a finite float array of the given shape.

    ``shape`` holds one entry per axis: an ``int`` (that size), ``None`` (any size) or a
    label such as ``"N"`` (any size, written so in the message; a label used twice
    must name equal sizes, e.g. ``("n", "n")`` for a square matrix).  Raises ``ValueError``
    naming ``name``, the expected and the found shape (or the values that are not finite), and
    :class:`ArgumentTypeError` when ``value`` is not numbers at all.
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ArgumentTypeError(f"{name} must be an array of numbers: {exc}") from None
    sizes = {}  # the size each label stands for
    fits = arr.ndim == len(shape)
    for expected, found in zip(shape, arr.shape) if fits else ():
        if isinstance(expected, str):
            expected = sizes.setdefault(expected, found)
        if expected is not None and expected != found:
            fits = False
    if not fits:
        text = ", ".join("*" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "")
        raise ValueError(f"{name} must have shape ({text}), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def as_count(value, name, minimum=0):
    """``value`` as an ``int >= minimum``; :class:`ArgumentTypeError` naming ``name`` for another kind
    (bools, floats and text rejected), ``ValueError`` for an integer below ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ArgumentTypeError(f"{name} must be an integer >= {minimum}, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def as_positive(value, name, allow_zero=False):
    """``value`` as a finite float ``> 0`` (``>= 0`` if ``allow_zero``); :class:`ArgumentTypeError` naming
    ``name`` for another kind (bools, strings, None and arrays), ``ValueError`` for a number out of range."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ArgumentTypeError(f"{name} must be a real number, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        raise ValueError(f"{name} must be a finite number {'>=' if allow_zero else '>'} 0, got {value!r}")
    return value


_COURSE = QuadrotorModel()  # the default plant of simulate: steps exactly like step()
