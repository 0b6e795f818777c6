"""State estimation for the planar quadrotor: an extended Kalman filter with disturbance states.

The filter of offset-free MPC (Pannocchia & Rawlings 2003; Maeder, Borrelli &
Morari 2009), run the way the Crazyflie firmware and crazyflie_nmpc run theirs:
predict with the model and the thrust actually applied, update with each
measurement, and predict forward through the commands already sent to make up
for the actuation delay (:func:`observed`).

Model, measurements and noise
-----------------------------
State ``z (6,) = [x, vx, y, vy, theta, omega]``, controls ``u (2,)``, both as
in :mod:`quadrotor`.  The model error the controller can correct enters as
disturbance states ``d (p,)``, random walks estimated together with ``z``::

    z+ = F(z, u, d) + w_z,     w_z ~ N(0, diag(process_std^2))
    d+ = d + w_d,              w_d ~ N(0, diag(walk_std^2))
    y  = z + v,                v   ~ N(0, diag(measurement_std^2))

Three kinds of ``d`` (the ``disturbance`` argument):

* :class:`ModelFactors` (default for a :class:`quadrotor.QuadrotorModel` of
  mass ``m``, inertia ``I``, efficiencies ``(e1, e2)``): ``d = (k_T, k_R, k_2)``,
  nominally ``(1, 1, 1)``.  The plant is ``quadrotor.model(mass=m / k_T,
  inertia=I / k_R, efficiency=(e1, k_2 e2))`` with the model's arm, gravity and
  time step: ``k_T`` and ``k_R`` scale the translational and rotational
  accelerations per newton, ``k_2`` rotor 2's thrust against rotor 1's.  Any
  mass, inertia and pair of efficiencies is one of these (scaling mass,
  inertia and both efficiencies alike changes nothing, so ``e1`` may stay).
  A plant 10 % heavier with 20 % more inertia is ``(1/1.1, 1/1.2, 1)``, rotor 2
  at 80 % is ``k_2 = 0.8``.
* :class:`ControlOffset` (default for any other model with ``step`` and
  ``linearize``): ``d (2,)`` N added to the controls, ``F(z, u, d) = F(z, u + d)``.
* :class:`NoDisturbance` (``disturbance=None``): ``p = 0``, a plain EKF.

Filter (augmented state ``a = (z, d)``, ``q = 6 + p``, covariance ``P (q, q)``)
-----------------------------------------------------------------------------
Predict with the control ``u`` that acted over the last step::

    a+ = (F(z, u, d), d)
    P+ = Phi P Phi' + diag(process_std^2, walk_std^2),   Phi = [[A, F_d], [0, I]]

with ``A = dF/dz`` and ``F_d = dF/dd`` at the current estimate (analytic).
Update with a measurement ``y``; ``S`` are its finite components (NaN: a frame
the motion capture dropped; all NaN: predict only), ``H`` picks them::

    nu  = y_S - z_S                          innovation
    Sig = H P H' + diag(measurement_std_S^2) its covariance
    eps = nu' Sig^-1 nu                      normalized innovation squared (NIS)
    K   = P H' Sig^-1
    a  <- a + K nu
    P  <- P - K H P                          (then symmetrized)

``Sig`` is solved by Cholesky, or by its pseudo-inverse when singular (exact
components whose state is already known exactly).  A component with
``measurement_std = 0`` is a hard measurement: after the update it equals the
measurement and its rows and columns of ``P`` are zero.

Pushes
------
A push (a jump of ``vx``, ``vy``, ``omega``; the course pushes uniform(-1, 1)
once a second) is a large innovation, not model error, and must not teach ``d``.
Each update is gated: if ``eps`` exceeds the ``1 - false_alarm`` quantile of
the chi-square distribution with ``|S|`` degrees of freedom (``false_alarm =
1e-4``: one false alarm per 100 s of 100 Hz updates), a jump is declared
(``pushes`` counts them): the rows and columns of ``P`` of ``vx, vy, omega`` are
zeroed, their variances grow by ``push_std^2`` (``1/3``, the variance of
uniform(-1, 1)), and the update is done again.  With the cross-covariances
gone, the jump moves the velocities and nothing else.

Defaults, and why
-----------------
* ``process_std = (1e-4, 5e-3, 1e-4, 5e-3, 1e-4, 5e-3)`` per step: 0.5 m/s^2 and
  0.5 rad/s^2 of unmodelled acceleration; a tenth of a millimetre (milliradian)
  on the positions and angle, which keeps ``P`` definite.
* :class:`ModelFactors` ``walk_std = 0.005`` per step (about 0.015 N of a hover
  rotor's thrust), ``initial_std = 0.2`` (the mass known to 20 %).  For a random
  walk seen through an innovation of sensitivity ``h`` and noise ``W`` the
  filter's time constant is ``(1 + x) / x`` steps with ``x^2 = rho (1 + x)``,
  ``rho = (h walk_std / W)^2``; for ``k_2`` at hover (``h = 0.06`` through ``vy``
  and ``omega``, ``W`` the 0.005 of ``process_std``) about 17 steps: a rotor
  that loses a fifth of its thrust is tracked within a fraction of a second,
  and the jump of the innovation stays far below the push gate.  A larger
  ``walk_std`` tracks faster and wanders more under noisy measurements.
  ``k_R`` is seen only through the differential thrust ``u1 - u2``: at hover it
  is barely observable, its variance grows as a random walk does, and in a
  closed loop it drifts by about one standard deviation of the filter's own
  ``P``; with differential thrust to see it converges.  To hold a
  factor fixed give it ``walk_std`` and ``initial_std`` 0, e.g.
  ``ModelFactors(model, (0.005, 0, 0.005), (0.2, 0, 0.2))``.
* :class:`ControlOffset` ``walk_std = 0.015`` N per step (the same size per rotor),
  ``initial_std = 0.5`` N.
* No ``z0``: the estimate starts at 0 with a diffuse ``initial_std = 10``, so the
  first measurement sets it.

Use
---
::

    ekf = ExtendedKalmanFilter(quadrotor.model(), (0.002, 0.05, 0.002, 0.05, 0.005, 0.05))
    wrapped = observed(lqr.hover_controller(0.0, 1.0), ekf, delay_steps=2)
    for i in range(N):
        wrapped(measure(z), i)              # the measurement of step i (NaN: missing)
        z = plant.step(z, wrapped.acting)   # the control sent two calls ago (hover before)

``wrapped.estimates``, ``wrapped.estimate_std`` and ``wrapped.disturbances``
(``(6, calls)``, ``(6, calls)``, ``(3, calls)``) are there to plot, and
``ekf.prediction_model()`` is the robot an MPC should plan with.

Cost: one ``predict`` + ``update`` is NumPy on 9 x 9 matrices plus one
:func:`quadrotor.get_linearization`; nothing builds a model object in the loop
(``prediction_model`` builds one, once per call of a controller).
"""
from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple, Optional

import numpy as np
from scipy.linalg.lapack import dpotrf as _potrf, dpotrs as _potrs
from scipy.special import chdtri

from . import ocp, quadrotor
from .checks import as_array, as_count
from .quadrotor import NUMBER_CONTROLS, NUMBER_STATES

__all__ = ["DIFFUSE_STD", "FACTOR_RANGE", "FALSE_ALARM", "PROCESS_STD", "PUSH_STD", "PUSHED", "ControlOffset",
           "ExtendedKalmanFilter", "FilterArrays", "ModelFactors", "NoDisturbance", "observed", "ObservedController",
           "OffsetModel"]

#: Per-step process noise std on the state (see the module docstring).
PROCESS_STD = (1e-4, 5e-3, 1e-4, 5e-3, 1e-4, 5e-3)
#: The components a push jumps: ``vx``, ``vy``, ``omega``.
PUSHED = (1, 3, 5)
#: Std of a push per component: uniform(-1, 1) has variance 1/3.
PUSH_STD = math.sqrt(1.0 / 3.0)
#: Probability that the push gate fires on a measurement of the model.
FALSE_ALARM = 1e-4
#: Initial std of the state when no ``z0`` is given (a diffuse prior).
DIFFUSE_STD = 10.0
#: The range :meth:`ModelFactors.model_with` clips the factors to.
FACTOR_RANGE = (0.5, 2.0)


# ---------------------------------------------------------------------------
# argument checks
# ---------------------------------------------------------------------------
def _stds(value, name, size):
    """``value`` (a number or ``(size,)``) as ``(size,)`` finite floats ``>= 0``; ``ValueError`` naming ``name``."""
    if isinstance(value, (bool, np.bool_, str)) or value is None:
        raise ValueError(f"{name} must be a number or {size} numbers >= 0, got {value!r}")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number or {size} numbers >= 0, got {value!r}") from None
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    if arr.shape != (size,):
        raise ValueError(f"{name} must be a number or have shape ({size},), got shape {arr.shape}")
    if not (np.isfinite(arr).all() and (arr >= 0).all()):
        raise ValueError(f"{name} must be finite and >= 0, got {arr}")
    return arr


def _check_model(model):
    ocp.check_model(model)


# ---------------------------------------------------------------------------
# disturbance models
# ---------------------------------------------------------------------------
class NoDisturbance:
    """No disturbance states (``p = 0``): ``F(z, u, d) = model.step(z, u)``.

    Every disturbance model has ``size`` (p), ``nominal (p,)``, ``walk_std (p,)``,
    ``initial_std (p,)``, ``step(z, u, d) -> (6,)``, ``transition(z, u, d) ->
    (F (6,), A (6, 6), F_d (6, p))`` (no input checks) and ``model_with(d)``,
    the model with ``d`` applied.
    """

    size = 0

    def __init__(self, model):
        _check_model(model)
        self.model = model
        self.nominal = self.walk_std = self.initial_std = np.zeros(0)
        self._no_columns = np.zeros((NUMBER_STATES, 0))

    def _linearize(self, z, u):
        A, B = self.model.linearize(z[:, None], u[:, None])
        return A[0], B[0]

    def step(self, z, u, d):
        """``model.step(z, u)``."""
        return self.model.step(z, u)

    def transition(self, z, u, d):
        """``F (6,)``, ``A (6, 6)`` and the empty ``F_d (6, 0)``."""
        return self.model.step(z, u), self._linearize(z, u)[0], self._no_columns

    def model_with(self, d):
        """The model itself."""
        return self.model


class ControlOffset(NoDisturbance):
    """An offset ``d (2,)`` N on the controls: ``F(z, u, d) = model.step(z, u + d)``, ``F_d = B``.

    Parameters
    ----------
    model : any model with ``step`` and ``linearize`` (see :class:`NoDisturbance`).
    walk_std : float or (2,), N, random-walk std per step (default 0.015).
    initial_std : float or (2,), N, std of the initial ``d = 0`` (default 0.5).
    """

    size = NUMBER_CONTROLS

    def __init__(self, model, walk_std=0.015, initial_std=0.5):
        super().__init__(model)
        self.nominal = np.zeros(NUMBER_CONTROLS)
        self.walk_std = _stds(walk_std, "walk_std", NUMBER_CONTROLS)
        self.initial_std = _stds(initial_std, "initial_std", NUMBER_CONTROLS)

    def step(self, z, u, d):
        """``model.step(z, u + d)``."""
        return self.model.step(z, u + d)

    def transition(self, z, u, d):
        """``F (6,)``, ``A (6, 6)``, ``F_d = B (6, 2)`` at ``u + d``."""
        w = u + d
        A, B = self._linearize(z, w)
        return self.model.step(z, w), A, B

    def model_with(self, d):
        """:class:`OffsetModel` of the model and ``d``."""
        return OffsetModel(self.model, d)


class ModelFactors(NoDisturbance):
    """The factors ``d = (k_T, k_R, k_2)`` of a :class:`quadrotor.QuadrotorModel` (module docstring).

    The step is the model's Euler step (:func:`quadrotor.step` with its mass,
    inertia, arm, gravity, time step) driven by the effective commands ``v``
    that give the same thrust and torque as the factored robot::

        a1 = e1 u1,  a2 = k_2 e2 u2,  T = a1 + a2,  D = a1 - a2
        v  = ((k_T T + k_R D) / 2, (k_T T - k_R D) / 2)
        F(z, u, d) = step(z, v),   A = dF/dz (at v),   F_d = B dv/dd,

        dv/dd = 1/2 [[T,  D, e2 u2 (k_T - k_R)],
                     [T, -D, e2 u2 (k_T + k_R)]]

    with ``B`` the model's control Jacobian for unit efficiencies
    (:func:`quadrotor.get_linearization`).

    Parameters
    ----------
    model : quadrotor.QuadrotorModel
    walk_std : float or (3,), random-walk std per step (default 0.005; module docstring).
    initial_std : float or (3,), std of the initial ``d = (1, 1, 1)`` (default 0.2).
        A factor with both 0 stays at 1.
    """

    size = 3

    def __init__(self, model, walk_std=0.005, initial_std=0.2):
        if quadrotor.quadrotor_parameters(model) is None:
            raise TypeError(f"disturbance 'factors' needs a quadrotor.model(...), got {type(model).__name__}")
        super().__init__(model)
        self.nominal = np.ones(3)
        self.walk_std = _stds(walk_std, "walk_std", 3)
        self.initial_std = _stds(initial_std, "initial_std", 3)
        self._parameters = (model.mass, model.inertia, model.length, model.gravity, model.dt)

    def _commands(self, u, d):
        """Effective commands ``v (2,)`` and ``(T, D, e2 u2)``."""
        k_t, k_r, k_2 = d.tolist()
        e1, e2 = self.model.efficiency
        u1, u2 = u.tolist()
        rotor2 = e2 * u2
        total, difference = e1 * u1 + k_2 * rotor2, e1 * u1 - k_2 * rotor2
        v = np.array([0.5 * (k_t * total + k_r * difference), 0.5 * (k_t * total - k_r * difference)])
        return v, (total, difference, rotor2)

    def step(self, z, u, d):
        """``F(z, u, d)`` (6,)."""
        return quadrotor.step(z, self._commands(u, d)[0], *self._parameters)

    def transition(self, z, u, d):
        """``F (6,)``, ``A (6, 6)``, ``F_d = B dv/dd (6, 3)``."""
        v, (total, difference, rotor2) = self._commands(u, d)
        k_t, k_r = d[0], d[1]
        dv = np.array([[total, difference, rotor2 * (k_t - k_r)], [total, -difference, rotor2 * (k_t + k_r)]])
        dv *= 0.5
        A, B = quadrotor.get_linearization(z, v, *self._parameters)
        return quadrotor.step(z, v, *self._parameters), A, B @ dv

    def model_with(self, d):
        """``quadrotor.model(mass=m / k_T, inertia=I / k_R, efficiency=(e1, k_2 e2))``, the
        factors clipped to :data:`FACTOR_RANGE` (0.5 to 2) so that a wild estimate never
        hands the controller an absurd robot."""
        k_t, k_r, k_2 = np.clip(d, *FACTOR_RANGE).tolist()
        m = self.model
        return quadrotor.model(m.mass / k_t, m.inertia / k_r, m.length, m.gravity, m.dt,
                               (m.efficiency[0], k_2 * m.efficiency[1]))


class OffsetModel:
    """``base`` with its controls shifted by ``offset (2,)``: ``step(z, u) = base.step(z, u + offset)``.

    An :class:`ocp.DiscreteModel` like ``base``: ``step``, ``linearize``, ``step_batch``,
    ``second_order`` (None when ``base`` declares none), ``u_hover = base.u_hover - offset``
    (None when ``base`` has none) and ``dt``, so the solvers and the MPC take it as a model.
    """

    def __init__(self, base, offset):
        self.base = base
        self.offset = np.array(offset, dtype=float)
        self.offset.setflags(write=False)
        if base.second_order is None:
            self.second_order = None  # shadows the method below: declared, as the base declares it

    def step(self, z, u):
        """``base.step(z, u + offset)``: ``z (6,)``, ``u (2,)``."""
        return self.base.step(z, u + self.offset)

    def linearize(self, z, u):
        """``base.linearize(z, u + offset)``: ``z (6, N)``, ``u (2, N)`` (or ``(6,)``, ``(2,)``)."""
        u = np.asarray(u, dtype=float)
        return self.base.linearize(z, u + (self.offset if u.ndim == 1 else self.offset[:, None]))

    def step_batch(self, z, u):
        """``base.step_batch(z, u + offset)``: ``z (6, N)``, ``u (2, N)``."""
        return self.base.step_batch(z, u + self.offset[:, None])

    def second_order(self, z, u, lam):
        """``base.second_order(z, u + offset, lam)``."""
        return self.base.second_order(z, u + self.offset[:, None], lam)

    @property
    def u_hover(self):
        """``base.u_hover - offset`` (2,), or None if the base declares none."""
        return None if self.base.u_hover is None else self.base.u_hover - self.offset

    @property
    def dt(self):
        """``base.dt``."""
        return self.base.dt


def _disturbance_model(model, disturbance):
    """The disturbance model the ``disturbance`` argument names (see :class:`ExtendedKalmanFilter`)."""
    if disturbance is None:
        return NoDisturbance(model)
    if isinstance(disturbance, NoDisturbance):
        if disturbance.model is not model and disturbance.model != model:
            raise ValueError("disturbance must be built on the filter's model")
        return disturbance
    if isinstance(disturbance, str) and disturbance == "auto":
        disturbance = "factors" if quadrotor.quadrotor_parameters(model) is not None else "input"
    kinds = {"factors": ModelFactors, "input": ControlOffset}
    if isinstance(disturbance, str) and disturbance in kinds:
        return kinds[disturbance](model)
    raise ValueError(f"disturbance must be 'auto', 'factors', 'input', None or a disturbance model, "
                     f"got {disturbance!r}")


# ---------------------------------------------------------------------------
# the filter
# ---------------------------------------------------------------------------
def _solve_spd(S, rhs):
    """``S^-1 rhs`` for a symmetric positive semidefinite ``S (k, k)``, ``rhs (k, r)``: Cholesky, or the
    pseudo-inverse when ``S`` is singular."""
    factor, info = _potrf(S, lower=1, clean=0)
    if info == 0:
        return _potrs(factor, rhs, lower=1)[0]
    return np.linalg.pinv(S, rcond=1e-12, hermitian=True) @ rhs


class FilterArrays(NamedTuple):
    """The live arrays of an :class:`ExtendedKalmanFilter` (:meth:`ExtendedKalmanFilter.arrays`).

    ``state (q,)``: ``a = (z, d)``;  ``covariance (q, q)``: ``P``;  ``measurement_var (6,)``:
    ``measurement_std^2``;  ``exact (6,)`` bool: the components measured exactly;
    ``noise_var (q,)``: ``(process_std^2, walk_std^2)``;  ``threshold (7,)``: the push gate by the
    number of measured components (index 0 unused, inf);  ``push_var (3,)`` or None (no gate).
    """

    state: np.ndarray
    covariance: np.ndarray
    measurement_var: np.ndarray
    exact: np.ndarray
    noise_var: np.ndarray
    threshold: np.ndarray
    push_var: Optional[np.ndarray]


class ExtendedKalmanFilter:
    """Extended Kalman filter of the quadrotor state and disturbance states (module docstring).

    Parameters
    ----------
    model : quadrotor.QuadrotorModel, or any model with ``step(z (6,), u (2,)) -> (6,)``
        and ``linearize(z (6, N), u (2, N)) -> A (N, 6, 6), B (N, 6, 2)``.
    measurement_std : float or (6,), >= 0
        Std of the measurement noise per component (0: that component is exact),
        e.g. ``(0.002, 0.05, 0.002, 0.05, 0.005, 0.05)``.
    z0 : None or (6,)
        Initial estimate (None: zeros with the diffuse ``initial_std`` 10).
    initial_std : None, float or (6,), >= 0
        Std of ``z0`` (None: 10 without ``z0``, ``measurement_std`` with it).
    process_std : float or (6,), >= 0
        Std of the process noise on the state per step (default :data:`PROCESS_STD`).
    disturbance : ``"auto"``, ``"factors"``, ``"input"``, None or a disturbance model
        ``"auto"``: :class:`ModelFactors` for a ``QuadrotorModel``, else
        :class:`ControlOffset`; None: :class:`NoDisturbance`; an instance (built on
        ``model``) to set its ``walk_std`` and ``initial_std``.
    push_std : None, float or (3,), > 0
        Std of a push of ``vx, vy, omega`` (default :data:`PUSH_STD`); None: no push gate.
    false_alarm : float in (0, 1)
        Probability that the push gate fires without a push (default 1e-4).

    Attributes
    ----------
    estimate : (6,) the state estimate;  disturbance : (p,) the disturbance estimate;
    covariance : (6 + p, 6 + p) ``P``;  state_std : (6,) ``sqrt(diag(P))`` of the state;
    gain : (6 + p, k) the Kalman gain of the last update (None before one);
    nis : float, ``eps`` of the last update (before any push inflation; NaN without one);
    pushes : int, the pushes detected since the last :meth:`reset`;
    disturbance_model : the :class:`NoDisturbance` / :class:`ControlOffset` / :class:`ModelFactors`.

    Raises
    ------
    ValueError
        A bad argument; the message names it.
    """

    def __init__(self, model, measurement_std, z0=None, initial_std=None, process_std=PROCESS_STD,
                 disturbance="auto", push_std=PUSH_STD, false_alarm=FALSE_ALARM):
        _check_model(model)
        self.model = model
        self.disturbance_model = _disturbance_model(model, disturbance)
        self._r = _stds(measurement_std, "measurement_std", NUMBER_STATES) ** 2
        self._exact = self._r == 0
        self._any_exact = bool(self._exact.any())
        self._initial_std = None if initial_std is None else _stds(initial_std, "initial_std", NUMBER_STATES)
        w = np.concatenate([_stds(process_std, "process_std", NUMBER_STATES), self.disturbance_model.walk_std])
        self._w = w**2
        if push_std is None:
            self._push_var = None
        else:
            push_std = _stds(push_std, "push_std", len(PUSHED))
            if not (push_std > 0).all():
                raise ValueError(f"push_std must be > 0 (or None: no gate), got {push_std}")
            self._push_var = push_std**2
        if isinstance(false_alarm, (bool, np.bool_)) or not isinstance(false_alarm, (int, float, np.floating)) \
                or not 0 < false_alarm < 1:
            raise ValueError(f"false_alarm must be a probability in (0, 1), got {false_alarm!r}")
        self.false_alarm = float(false_alarm)
        #: gate thresholds by the number of measured components (index 0 unused)
        self._threshold = np.concatenate([[np.inf], chdtri(np.arange(1, NUMBER_STATES + 1), self.false_alarm)])
        q = NUMBER_STATES + self.disturbance_model.size
        self._phi = np.eye(q)
        self._pushed = np.array(PUSHED)
        self._a, self._P = np.zeros(q), np.zeros((q, q))  # the state, changed in place from here on
        self.reset(z0)

    # -- state ------------------------------------------------------------
    def reset(self, z0=None):
        """Start again from ``z0 (6,)`` (None: zeros, diffuse) with the nominal disturbance."""
        if z0 is None:
            z = np.zeros(NUMBER_STATES)
            std = np.full(NUMBER_STATES, DIFFUSE_STD) if self._initial_std is None else self._initial_std
        else:
            z = as_array(z0, "z0", (NUMBER_STATES,))
            std = np.sqrt(self._r) if self._initial_std is None else self._initial_std
        dm = self.disturbance_model
        self._a[:] = np.concatenate([z, dm.nominal])
        self._P[:] = np.diag(np.concatenate([std, dm.initial_std]) ** 2)
        self.gain, self.nis, self.pushes = None, math.nan, 0

    def arrays(self):
        """The filter's live state and its constants, :class:`FilterArrays` (no copies: the
        estimate and the covariance change in place with every ``predict``, ``update`` and
        ``reset``, and a compiled loop may run them in place, :mod:`realtime`)."""
        return FilterArrays(self._a, self._P, self._r, self._exact, self._w, self._threshold, self._push_var)

    @property
    def exact(self):
        """Every component is measured exactly (``measurement_std`` all 0)."""
        return bool(self._exact.all())

    @property
    def estimate(self):
        """State estimate ``z_hat (6,)`` (a copy)."""
        return self._a[:NUMBER_STATES].copy()

    @property
    def disturbance(self):
        """Disturbance estimate ``d_hat (p,)`` (a copy)."""
        return self._a[NUMBER_STATES:].copy()

    @property
    def covariance(self):
        """Covariance ``P (6 + p, 6 + p)`` of ``(z, d)`` (a copy)."""
        return self._P.copy()

    @property
    def state_std(self):
        """``sqrt(diag(P))`` of the state (6,)."""
        return np.sqrt(np.maximum(np.diag(self._P)[:NUMBER_STATES], 0.0))

    def prediction_model(self):
        """The model with the current disturbance estimate applied (see ``model_with`` of the
        disturbance model; for :class:`ModelFactors` a new ``quadrotor.model``, factors clipped
        to 0.5..2)."""
        return self.disturbance_model.model_with(self.disturbance)

    # -- filter -----------------------------------------------------------
    def predict(self, u):
        """Propagate ``(z, d)`` and ``P`` through one step of the control ``u (2,)`` that acted."""
        u = _control(u)
        a, phi = self._a, self._phi
        z_next, A, F_d = self.disturbance_model.transition(a[:NUMBER_STATES], u, a[NUMBER_STATES:])
        phi[:NUMBER_STATES, :NUMBER_STATES] = A
        phi[:NUMBER_STATES, NUMBER_STATES:] = F_d
        P = phi @ self._P @ phi.T
        P.flat[:: P.shape[0] + 1] += self._w
        self._P[:] = P
        a[:NUMBER_STATES] = z_next

    def forecast_through(self, controls):
        """State ``(6,)`` reached from the estimate through an iterable of ``(2,)`` controls (e.g. the queue
        of commands sent and not yet acted), ``d`` held, ``P`` unchanged; no checks."""
        z, d = self.estimate, self._a[NUMBER_STATES:]
        for u in controls:
            z = self.disturbance_model.step(z, u, d)
        return z

    def update(self, y):
        """Correct ``(z, d)`` and ``P`` with a measurement ``y (6,)`` of the state (NaN: missing)."""
        y = _measurement(y)
        seen = ~np.isnan(y)
        if seen.all():
            S = slice(None, NUMBER_STATES)
            k = NUMBER_STATES
        else:
            S = np.flatnonzero(seen)
            k = S.size
            if k == 0:
                self.nis = math.nan
                return
        nu = y[S] - self._a[S]
        HP, X = self._solve(S, nu)
        self.nis = float(nu @ X[:, -1])
        if self._push_var is not None and self.nis > self._threshold[k]:
            self.pushes += 1
            self._inflate_pushed()
            HP, X = self._solve(S, nu)
        K = X[:, :-1].T
        self._a += K @ nu
        P = self._P
        P -= K @ HP
        P += P.T
        P *= 0.5
        self.gain = K
        if self._any_exact:
            self._snap_exact(y, seen)

    def _solve(self, S, nu):
        """``H P (k, q)`` and ``Sig^-1 [H P, nu] (k, q + 1)`` for the measured components ``S``."""
        HP = self._P[S]
        k, q = HP.shape
        rhs = np.empty((k, q + 1))
        rhs[:, :q] = HP
        rhs[:, q] = nu
        Sig = HP[:, S]  # a copy: S is a slice of rows and then of columns, or an index array
        if isinstance(S, slice):
            Sig = Sig.copy()
        Sig.flat[:: k + 1] += self._r[S]
        return HP, _solve_spd(Sig, rhs)

    def _inflate_pushed(self):
        """A jump of ``vx, vy, omega``: forget their correlations, widen their variances."""
        J, P = self._pushed, self._P
        var = P[J, J] + self._push_var
        P[J, :] = 0.0
        P[:, J] = 0.0
        P[J, J] = var

    def _snap_exact(self, y, seen):
        """Components measured exactly equal the measurement, with no variance left."""
        hard = self._exact & seen
        if hard.any():
            self._a[:NUMBER_STATES][hard] = y[hard]
            self._P[:NUMBER_STATES][hard] = 0.0
            self._P[:, :NUMBER_STATES][:, hard] = 0.0


def _control(u):
    """``u`` as a finite ``(2,)`` float array; ``ValueError`` naming ``u`` otherwise (cheaper than ``as_array``)."""
    try:
        u = np.asarray(u, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"u must be {NUMBER_CONTROLS} numbers, got {u!r}") from None
    if u.shape != (NUMBER_CONTROLS,):
        raise ValueError(f"u must have shape ({NUMBER_CONTROLS},), got {u.shape}")
    u1, u2 = u.tolist()
    if not (math.isfinite(u1) and math.isfinite(u2)):
        raise ValueError(f"u contains NaN or inf: {u}")
    return u


def _measurement(y):
    """``y`` as a ``(6,)`` float array (NaN allowed, inf not); ``ValueError`` naming ``y`` otherwise."""
    try:
        y = np.asarray(y, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"y must be an array of {NUMBER_STATES} numbers (NaN: missing), got {y!r}") from None
    if y.shape != (NUMBER_STATES,):
        raise ValueError(f"y must have shape ({NUMBER_STATES},), got {y.shape}")
    if np.isinf(y).any():
        raise ValueError(f"y contains inf (use NaN for a missing component): {y}")
    return y


# ---------------------------------------------------------------------------
# closing the loop
# ---------------------------------------------------------------------------
class ObservedController:
    """``controller(y, i) -> u`` that estimates the state from measurements (built by :func:`observed`).

    Call ``i`` (consecutive, from any start): predict the filter with the control
    that acted over step ``i - 1``, update it with ``y (6,)`` (NaN: missing), predict
    forward through the ``delay_steps`` controls already sent for steps ``i .. i +
    delay_steps - 1``, and return ``controller(z_pred, i + delay_steps)``, the control
    that acts at step ``i + delay_steps``.  Until the first returned control arrives
    the plant gets ``u_hover``.

    Attributes
    ----------
    kalman_filter : the :class:`ExtendedKalmanFilter` (``.filter``);  controller;  delay_steps : int;
    acting : (2,) the control that acts at step ``i`` of the last call (feed it to the plant);
    estimates : (6, calls) the filtered ``z_hat`` of every call;
    estimate_std : (6, calls) its ``state_std``;  disturbances : (p, calls) ``d_hat``;
    predictions : (6, calls) the state handed to ``controller`` (of step ``i + delay_steps``);
    applied : (2, calls) the control that acted at each call's step.
    """

    def __init__(self, controller, kalman_filter, delay_steps, u_hover):
        self.controller, self.filter, self.delay_steps = controller, kalman_filter, delay_steps
        self._u_hover = u_hover
        self._clear()

    def reset(self, z0=None):
        """Reset the filter (to ``z0 (6,)``, None: diffuse), the queue of sent controls and the records."""
        self.filter.reset(z0)
        self._clear()

    def _clear(self):
        self._queue = deque(self._u_hover.copy() for _ in range(self.delay_steps))
        self._next = None
        self.acting = None
        self._augmented, self._variances, self._predictions, self._applied = [], [], [], []

    def __call__(self, y, i):
        """Estimate from the measurement ``y (6,)`` of step ``i`` and return the control ``(2,)`` for step
        ``i + delay_steps``."""
        f = self.filter
        if self._next is None:
            self._next = i
        elif i != self._next:
            raise ValueError(f"i must be the next step {self._next} (calls are consecutive), got {i!r}")
        else:
            f.predict(self.acting)
        f.update(y)
        queue = self._queue
        z_pred = f.forecast_through(queue)
        u = np.array(self.controller(z_pred, i + self.delay_steps), dtype=float)
        if u.shape != (NUMBER_CONTROLS,) or not np.isfinite(u).all():
            raise ValueError(f"controller returned {u!r} at step {i + self.delay_steps}, expected 2 finite numbers")
        queue.append(u)
        self.acting = queue.popleft()
        self._next = i + 1
        self._augmented.append(f._a.copy())
        self._variances.append(f._P.diagonal()[:NUMBER_STATES].copy())
        self._predictions.append(z_pred)
        self._applied.append(self.acting)
        return u

    @staticmethod
    def _columns(records, rows):
        return np.array(records).reshape(len(records), rows).T

    @property
    def estimates(self):
        """Filtered estimates ``(6, calls)``."""
        return self._columns(self._augmented, self.filter._a.size)[:NUMBER_STATES]

    @property
    def estimate_std(self):
        """Their std ``(6, calls)``."""
        return np.sqrt(np.maximum(self._columns(self._variances, NUMBER_STATES), 0.0))

    @property
    def disturbances(self):
        """Disturbance estimates ``(p, calls)``."""
        return self._columns(self._augmented, self.filter._a.size)[NUMBER_STATES:]

    @property
    def predictions(self):
        """States handed to the controller ``(6, calls)`` (estimates of step ``i + delay_steps``)."""
        return self._columns(self._predictions, NUMBER_STATES)

    @property
    def applied(self):
        """Controls that acted at each call's step ``(2, calls)``."""
        return self._columns(self._applied, NUMBER_CONTROLS)


def observed(controller, kalman_filter, delay_steps=0, u_hover=None):
    """Close a feedback law ``controller(z, i) -> u`` over a filter: ``controller(y, i) -> u`` on measurements.

    Parameters
    ----------
    controller : callable ``controller(z (6,), i) -> u (2,)``
        Any state feedback (``result.policy``, ``lqr.hover_controller(...)``, an MPC);
        it is called with the estimate of the state at step ``i + delay_steps``.
    kalman_filter : ExtendedKalmanFilter
        Its current estimate is the prior of the first call (its ``reset`` state).
    delay_steps : int >= 0
        Steps between a call and the step its control acts at (crazyflie_nmpc's
        actuation-delay compensation).
    u_hover : None or (2,)
        Control the plant gets before the first returned control arrives
        (default ``filter.model.u_hover``; not needed without a delay).

    Returns
    -------
    ObservedController
        Call it as ``u = wrapped(y, i)`` once per step; ``wrapped.acting`` is the
        control that acts at step ``i`` (``u`` itself when ``delay_steps`` is 0).

    Raises
    ------
    ValueError
        A bad argument (named), e.g. ``delay_steps`` not an int >= 0.
    """
    if not callable(controller):
        raise TypeError("controller must be callable as controller(z, i)")
    if not isinstance(kalman_filter, ExtendedKalmanFilter):
        raise TypeError(f"kalman_filter must be an ExtendedKalmanFilter, got {type(kalman_filter).__name__}")
    delay_steps = as_count(delay_steps, "delay_steps", 0)
    if u_hover is None and delay_steps:
        if kalman_filter.model.u_hover is None:
            raise ValueError("u_hover must be given for a delay with a model that declares no u_hover")
        u_hover = kalman_filter.model.u_hover
    if u_hover is not None:
        u_hover = as_array(u_hover, "u_hover", (NUMBER_CONTROLS,))
    return ObservedController(controller, kalman_filter, delay_steps, u_hover)
