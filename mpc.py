"""Receding-horizon (MPC) control of the planar quadrotor."""
from __future__ import annotations

import time

import numpy as np

import quadrotor
from ilqr import solve
from ocp import QUADROTOR, QuadraticCost, _forward, _open_loop, box, hover_guess


def shift_controls(u, steps, length, fill=None):
    """Warm start of a re-plan: the controls ``u (m, L)`` advanced by ``steps``, as ``(m, length)``.

    Returns ``u[:, steps:steps + length]``, padded at the tail with ``fill``
    (default ``quadrotor.U_HOVER``) where the old plan runs out.  Hover is the
    neutral guess: the robot's own equilibrium thrust, the same guess the
    offline solve starts from, and no random values enter the loop.
    """
    u = quadrotor.as_array(u, "u", (None, None))
    steps = quadrotor.as_count(steps, "steps", 0)
    length = quadrotor.as_count(length, "length", 1)
    fill = quadrotor.U_HOVER if fill is None else fill
    fill = quadrotor.as_array(fill, "fill", (u.shape[0],))
    out = np.empty((u.shape[0], length))
    kept = u[:, steps:steps + length]
    out[:, :kept.shape[1]] = kept
    out[:, kept.shape[1]:] = fill[:, None]
    return out


def _closed_loop_guess(step, z, plan, steps, length, lo, hi):
    """Controls ``(m, length)`` and states ``(n, length+1)`` of the previous plan's feedback law
    run from the measured state ``z``.

    ``u_n = u_{steps+n} + K_{steps+n} (z_n - z_{steps+n})`` along the model,
    past the end of the plan hover thrust without feedback (the controls of
    :func:`shift_controls`, gains padded with zeros), clamped to ``lo, hi``.
    Replaying the shifted controls open loop from a pushed state drifts away
    within a second or two (Part 4 of the notebook: hundreds of metres over
    10 s), a start iLQR cannot repair in one or two iterations; the feedback
    rollout is the trajectory the fixed-gain policy would fly from here, so
    the re-plan starts from the fixed-gain behaviour and can only improve on
    it (iLQR accepts descent steps only).  Falls back to the open-loop shift
    if the rollout overflows.
    """
    U = shift_controls(plan.u, steps, length).T
    kept = max(0, min(length, plan.u.shape[1] - steps))
    n, m = np.size(z), U.shape[1]
    Zp = np.zeros((length + 1, n))
    Kp = np.zeros((length, m, n))
    Zp[:kept], Kp[:kept] = plan.z[:, steps:steps + kept].T, plan.K[steps:steps + kept]
    if lo is not None:
        lo, hi = np.broadcast_to(lo[0], (length, m)), np.broadcast_to(hi[0], (length, m))
    Z, U = _forward(step, np.array(z, dtype=float), Zp, U, Kp, np.zeros((length, m)), 0.0, lo, hi)
    if Z is None:
        return shift_controls(plan.u, steps, length), None
    return U.T.copy(), Z.T.copy()


class MPCController:
    """Receding-horizon iLQR controller ``controller(z, i) -> u`` for :func:`quadrotor.simulate`.

    Built by :func:`mpc_controller` (see there for the parameters).  State
    kept per instance, nothing shared between instances:

    * ``plan``: the last :class:`ILQRResult` (indices relative to ``plan_start``);
    * ``plan_start``: the step of the cost at which it was solved;
    * ``solve_times``: seconds spent in every call (re-plan or not), in call order;
    * ``replan_steps``: the steps at which a solve ran; ``iterations``: its backward passes.

    ``reset()`` forgets the plan and the timings (to start another run).
    """

    def __init__(self, cost, horizon, replan_every, max_iterations, u_init, first_iterations, solve_options):
        self.cost = cost
        self.horizon = horizon
        self.replan_every = replan_every
        self.max_iterations = max_iterations
        self.first_iterations = first_iterations
        self.u_init = None if u_init is None else u_init.copy()
        self.solve_options = dict(solve_options)
        # A given plan is refined by iLQR from its own rollout; without one the default
        # solve (an unbounded warm start first, with bounds) builds the first plan.
        self.first_method = self.solve_options.pop("method", "ilqr" if u_init is not None else None)
        self.replan_method = "ilqr" if self.first_method is None else self.first_method
        self._model = self.solve_options.get("model", QUADROTOR)
        self._lo, self._hi = box(self.solve_options.get("u_min"), self.solve_options.get("u_max"), cost.m, 1)
        self.reset()

    def reset(self):
        """Forget the plan and the statistics."""
        self.plan = None
        self.plan_start = None
        self.solve_times = []
        self.replan_steps = []
        self.iterations = []

    def _stop(self, i):
        N = self.cost.horizon_length
        if self.horizon is None:
            return N
        return i + self.horizon if N is None else min(i + self.horizon, N)

    def __call__(self, z, i):
        started = time.perf_counter()
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
            raise ValueError(f"i must be an integer step index, got {i!r}")
        i = int(i)
        N = self.cost.horizon_length
        if i < 0 or (N is not None and i >= N):
            raise ValueError(f"i = {i} is outside the cost's horizon 0..{'inf' if N is None else N - 1}")
        z = quadrotor.as_array(z, "z", (self.cost.n,))
        if self.plan is not None and i < self.plan_start:
            raise ValueError(f"i = {i} is before the current plan's start {self.plan_start}: a controller "
                             "follows one run forward in time; call reset() or build a new one with mpc_controller")
        if self.plan is None:
            stop = self._stop(i)
            if self.u_init is None:
                guess, states = hover_guess(stop - i), None
            else:
                guess = shift_controls(self.u_init, i, stop - i)
                states = _rollout(self._model.step, z, guess)
            self._solve(z, i, stop, guess, states, self.first_iterations, self.first_method)
        elif i - self.plan_start >= self.replan_every:
            stop = self._stop(i)
            guess, states = _closed_loop_guess(self._model.step, z, self.plan, i - self.plan_start, stop - i,
                                               self._lo, self._hi)
            self._solve(z, i, stop, guess, states, self.max_iterations, self.replan_method)
        u = self.plan.policy(z, i - self.plan_start)
        self.solve_times.append(time.perf_counter() - started)
        return u

    def _solve(self, z, i, stop, guess, states, iterations, method):
        options = dict(self.solve_options, max_iterations=iterations, z_init=states)
        if method is not None:
            options["method"] = method
        self.plan = solve(z, guess, self.cost.window(i, stop), **options)
        self.plan_start = i
        self.replan_steps.append(i)
        self.iterations.append(self.plan.iterations)


def _rollout(step, z0, u):
    """States ``(n, L+1)`` of the controls ``u (m, L)`` from ``z0``; None if they overflow."""
    Z, _ = _open_loop(step, np.array(z0, dtype=float), u.T.copy())
    return None if Z is None else Z.T.copy()


def mpc_controller(cost, horizon=None, replan_every=1, max_iterations=1, u_init=None, first_iterations=500,
                   **solve_options):
    """A fresh receding-horizon (MPC) iLQR controller ``controller(z, i)`` for :func:`quadrotor.simulate`.

    ``i`` indexes the cost's (time-varying) reference.  The controller

    1. on its first call, at step ``i``, solves the window ``[i, stop)`` of
       ``cost`` (:meth:`QuadraticCost.window`) from the measured ``z``,
       starting from ``u_init`` (advanced to step ``i``, padded with hover)
       or, without it, from the hover guess, with up to ``first_iterations``
       iterations (default: to convergence);
    2. every ``replan_every`` steps re-solves the window ``[i, stop)`` from
       the measured state with at most ``max_iterations`` iLQR iterations,
       warm-started by the previous plan shifted by the elapsed steps (run
       with its feedback gains from the measured state, the tail padded with
       hover thrust: :func:`shift_controls`, :func:`_closed_loop_guess`);
    3. at every step applies the current plan's feedback law
       ``u_n + K_n (z - z_n)`` (clamped to ``u_min``/``u_max`` if given).

    ``stop = min(i + horizon, N)``; ``horizon=None`` means to the end of the
    cost (shrinking horizon).  The flip needs the latter, or a horizon that
    reaches the waypoint and the final state: a window's terminal weight is
    the cost's running weight at ``stop``, which for the flip does not look
    at the position at all, so a short window cannot see where to go.

    Why few iterations per re-plan: the previous plan is already optimal
    except for what the pushes changed since, so one Gauss-Newton step from
    the shifted plan recovers most of the improvement (a re-plan is then the
    feedback rollout of the warm start, the solver's own rollout of it, two
    backward passes -- the step, and the gains around the new plan -- and a
    line search: ~50 us per step of the window in Python), while
    ``replan_every > 1`` spreads that cost over several control steps, during
    which the plan's own gains correct the error.

    Solver: re-plans use ``method="ilqr"`` (its rollout is the feedback warm
    start, and each accepted step lowers the cost, so a capped re-plan is
    never worse than flying the old gains); the first solve uses
    :func:`solve`'s default method, from the rollout of ``u_init`` if given.
    A ``method`` in ``solve_options`` applies to every solve.

    Parameters
    ----------
    cost : QuadraticCost.  With only constant arguments (no horizon) ``horizon`` is required.
    horizon : None or int >= 1, steps per window.
    replan_every : int >= 1, control steps between re-plans (at most ``horizon``).
    max_iterations : int >= 0, iLQR iterations per re-plan (0: re-linearize only,
        i.e. new gains around the feedback rollout of the old plan).
    u_init : None or (m, L), controls indexed like the cost (e.g. an offline
        solution), the first warm start; missing steps are hover.
    first_iterations : int >= 0, iterations of the first solve.
    **solve_options : passed to :func:`solve` (``model``, ``tolerance``, ``u_min``, ``u_max``, ...).

    Returns
    -------
    MPCController, with ``solve_times``, ``replan_steps``, ``iterations``, ``plan``.

    Raises
    ------
    ValueError
        Bad ``cost``, ``horizon``, ``replan_every``, ``max_iterations``,
        ``first_iterations``, ``u_init`` or bounds, or ``z0``/``z_init`` among
        the solve options; when called, ``i`` outside ``0..N-1`` (or before
        the current plan).
    """
    if not isinstance(cost, QuadraticCost):
        raise ValueError(f"cost must be a QuadraticCost, got {type(cost).__name__}")
    if horizon is None:
        if cost.horizon_length is None:
            raise ValueError("horizon must be given for a cost without a horizon (all arguments constant)")
    else:
        horizon = quadrotor.as_count(horizon, "horizon", 1)
    replan_every = quadrotor.as_count(replan_every, "replan_every", 1)
    if horizon is not None and replan_every > horizon:
        raise ValueError(f"replan_every ({replan_every}) must not exceed horizon ({horizon}): "
                         "the plan would run out between re-plans")
    max_iterations = quadrotor.as_count(max_iterations, "max_iterations", 0)
    first_iterations = quadrotor.as_count(first_iterations, "first_iterations", 0)
    for key in ("z0", "z_init"):
        if key in solve_options:
            raise ValueError(f"{key} is not a solve option of mpc_controller (the controller sets it)")
    if u_init is not None:
        u_init = quadrotor.as_array(u_init, "u_init", (cost.m, None))
    box(solve_options.get("u_min"), solve_options.get("u_max"), cost.m, 1)  # fail early
    return MPCController(cost, horizon, replan_every, max_iterations, u_init, first_iterations, solve_options)

