"""The re-planning iLQR controller: the previous MPC of this project, kept for comparison.

:func:`replanning_controller` builds ``controller(z, i) -> u`` for
:func:`quadrotor.simulate` that re-solves the task from the measured state
every few steps by iLQR (``ilqr.solve``), warm-started by the previous plan,
and flies the plan's feedback law in between.  It is **not real-time**: a
re-plan is a solve, whose cost ``replan_every > 1`` only spreads on average, and
it knows no state bounds.  The real-time controller is
``mpc.mpc_controller``.

Sign convention of the plan's law: ``u = u_n + K_n (z - z_n)``.
"""
from __future__ import annotations

import time

import numpy as np

from . import quadrotor
from .checks import as_array, as_count
from .ilqr import solve
from .ocp import QuadraticCost, box, hover_guess, model_for, model_rollout

__all__ = ["SOLVE_OPTIONS", "closed_loop_guess", "replanning_controller", "ReplanningController", "shift_controls"]

#: The options a re-plan passes on to ``ilqr.solve``.
SOLVE_OPTIONS = ("model", "tolerance", "verbose", "u_min", "u_max", "method")


def shift_controls(u, steps, length, fill=None):
    """Warm start of a re-plan: the controls ``u (m, L)`` advanced by ``steps``, as ``(m, length)``.

    Returns ``u[:, steps:steps + length]``, padded at the tail with ``fill``
    (default ``quadrotor.U_HOVER``) where the old plan runs out.  Hover is the
    neutral guess: the robot's own equilibrium thrust, the same guess the
    offline solve starts from, and no random values enter the loop.
    """
    u = as_array(u, "u", ("m", "N"))
    steps = as_count(steps, "steps", 0)
    length = as_count(length, "length", 1)
    fill = quadrotor.U_HOVER if fill is None else fill
    fill = as_array(fill, "fill", (u.shape[0],))
    out = np.empty((u.shape[0], length))
    kept = u[:, steps:steps + length]
    out[:, :kept.shape[1]] = kept
    out[:, kept.shape[1]:] = fill[:, None]
    return out


def closed_loop_guess(model, z, plan, steps, length, u_min=None, u_max=None):
    """Controls ``(m, length)`` and states ``(n, length+1)`` of the previous plan's feedback law
    run from the measured state ``z``.

    ``u_n = u_{steps+n} + K_{steps+n} (z_n - z_{steps+n})`` along the model,
    past the end of the plan hover thrust without feedback (the controls of
    :func:`shift_controls`, gains padded with zeros), clamped to ``u_min, u_max``
    (``(m,)``, constant) if given.  Replaying the shifted controls open loop
    from a pushed state drifts away within a second or two (Part 4 of the
    notebook), a start iLQR cannot repair in one or two iterations; the
    feedback rollout is the trajectory the fixed-gain policy would fly from
    here, so the re-plan starts from the fixed-gain behaviour and can only
    improve on it (iLQR accepts descent steps only).  Falls back to the
    open-loop shift (and no states) if the rollout overflows.
    """
    u = shift_controls(plan.u, steps, length)
    kept = max(0, min(length, plan.u.shape[1] - steps))
    n, m = np.size(z), u.shape[0]
    z_plan = np.zeros((n, length + 1))
    K = np.zeros((length, m, n))
    z_plan[:, :kept], K[:kept] = plan.z[:, steps:steps + kept], plan.K[steps:steps + kept]
    lo = hi = None
    if u_min is not None:
        lo, hi = np.repeat(u_min[:, None], length, axis=1), np.repeat(u_max[:, None], length, axis=1)
    z_new, u_new = model_rollout(model, np.array(z, dtype=float), u, K, None, 0.0, z_plan, lo, hi)
    if z_new is None:
        return shift_controls(plan.u, steps, length), None
    return u_new, z_new


class ReplanningController:
    """Receding-horizon iLQR controller ``controller(z, i) -> u`` for :func:`quadrotor.simulate`.

    Built by :func:`replanning_controller` (see there for the parameters).  State
    kept per instance, nothing shared between instances:

    * ``plan``: the last ``ILQRResult`` (indices relative to ``plan_start``);
    * ``plan_start``: the step of the cost at which it was solved;
    * ``solve_times``: seconds spent in every call (re-plan or not), in call order;
    * ``replan_steps``: the steps at which a solve ran; ``iterations``: its backward passes.

    ``reset()`` forgets the plan and the timings (to start another run).
    """

    def __init__(self, cost, horizon_length, replan_every, max_iterations, u_init, first_iterations, solve_options):
        self.cost = cost
        self.horizon_length = horizon_length
        self.replan_every = replan_every
        self.max_iterations = max_iterations
        self.first_iterations = first_iterations
        self.u_init = None if u_init is None else u_init.copy()
        self.solve_options = dict(solve_options)
        # A given plan is refined by iLQR from its own rollout; without one the default
        # solve (an unbounded warm start first, with bounds) builds the first plan.
        self.first_method = self.solve_options.pop("method", "ilqr" if u_init is not None else None)
        self.replan_method = "ilqr" if self.first_method is None else self.first_method
        self._model = self.solve_options["model"]
        lo, hi = box(self.solve_options.get("u_min"), self.solve_options.get("u_max"), cost.m, 1)
        self._lo, self._hi = (None, None) if lo is None else (lo[:, 0], hi[:, 0])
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
        if self.horizon_length is None:
            return N
        return i + self.horizon_length if N is None else min(i + self.horizon_length, N)

    def __call__(self, z, i):
        started = time.perf_counter()
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
            raise ValueError(f"i must be an integer step index, got {i!r}")
        i = int(i)
        N = self.cost.horizon_length
        if i < 0 or (N is not None and i >= N):
            raise ValueError(f"i = {i} is outside the cost's horizon 0..{'inf' if N is None else N - 1}")
        z = as_array(z, "z", (self.cost.n,))
        if self.plan is not None and i < self.plan_start:
            raise ValueError(f"i = {i} is before the current plan's start {self.plan_start}: a controller "
                             "follows one run forward in time; call reset() or build a new one")
        if self.plan is None:
            stop = self._stop(i)
            if self.u_init is None:
                guess, states = hover_guess(stop - i), None
            else:
                guess = shift_controls(self.u_init, i, stop - i)
                states, _ = model_rollout(self._model, z, guess)
            self._solve(z, i, stop, guess, states, self.first_iterations, self.first_method)
        elif i - self.plan_start >= self.replan_every:
            stop = self._stop(i)
            guess, states = closed_loop_guess(self._model, z, self.plan, i - self.plan_start, stop - i,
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


def replanning_controller(cost, horizon_length=None, replan_every=1, max_iterations=1, u_init=None, first_iterations=500,
                          **solve_options):
    """The re-planning iLQR controller ``controller(z, i)`` (not real-time; see the module docstring).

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
       hover thrust: :func:`shift_controls`, :func:`closed_loop_guess`);
    3. at every step applies the current plan's feedback law
       ``u_n + K_n (z - z_n)`` (clamped to ``u_min``/``u_max`` if given).

    ``stop = min(i + horizon_length, N)``; ``horizon_length=None`` means to the end of the
    cost (a shrinking horizon).  The flip needs the latter, or a horizon that
    reaches the waypoint and the final state: a window's terminal weight is
    the cost's running weight at ``stop``, which for the flip does not look
    at the position at all, so a short window cannot see where to go.

    Why few iterations per re-plan: the previous plan is already optimal
    except for what the pushes changed since, so one Gauss-Newton step from
    the shifted plan recovers most of the improvement, while ``replan_every > 1``
    spreads that cost over several control steps, during which the plan's own
    gains correct the error.  Re-plans use ``method="ilqr"`` (its rollout is the
    feedback warm start, and each accepted step lowers the cost, so a capped
    re-plan is never worse than flying the old gains); the first solve uses
    ``ilqr.solve``'s default method, from the rollout of ``u_init`` if given.
    A ``method`` among the options applies to every solve.

    Parameters
    ----------
    cost : QuadraticCost.  With only constant arguments (no horizon) ``horizon_length`` is required.
    horizon_length : None or int >= 1, steps per window (None: to the end of the cost).
    replan_every : int >= 1, control steps between re-plans (at most ``horizon_length``).
    max_iterations : int >= 0, iLQR iterations per re-plan (0: re-linearize only,
        i.e. new gains around the feedback rollout of the old plan).
    u_init : None or (m, L), controls indexed like the cost (e.g. an offline
        solution), the first warm start; missing steps are hover.
    first_iterations : int >= 0, iterations of the first solve.
    **solve_options : passed to ``ilqr.solve``: ``model``, ``tolerance``, ``verbose``,
        ``u_min``, ``u_max``, ``method`` (no state bounds: the re-plans are iLQR's).

    Returns
    -------
    ReplanningController, with ``solve_times``, ``replan_steps``, ``iterations``, ``plan``.

    Raises
    ------
    TypeError
        An option this builder does not take (named).
    ValueError
        Bad ``cost``, ``horizon_length``, ``replan_every``, ``max_iterations``,
        ``first_iterations``, ``u_init``, ``model`` or bounds; when called, ``i`` outside
        ``0..N-1`` (or before the current plan).
    """
    unknown = sorted(set(solve_options) - set(SOLVE_OPTIONS))
    if unknown:
        raise TypeError(f"replanning_controller() got unexpected argument(s) {', '.join(unknown)} "
                        f"(it passes on only {', '.join(SOLVE_OPTIONS)}; z0 and z_init it sets itself)")
    if not isinstance(cost, QuadraticCost):
        raise ValueError(f"cost must be a QuadraticCost, got {type(cost).__name__}")
    if horizon_length is None:
        if cost.horizon_length is None:
            raise ValueError("horizon_length must be given for a cost without a horizon (all arguments constant)")
    else:
        horizon_length = as_count(horizon_length, "horizon_length", 1)
    replan_every = as_count(replan_every, "replan_every", 1)
    if horizon_length is not None and replan_every > horizon_length:
        raise ValueError(f"replan_every ({replan_every}) must not exceed horizon_length ({horizon_length}): "
                         "the plan would run out between re-plans")
    max_iterations = as_count(max_iterations, "max_iterations", 0)
    first_iterations = as_count(first_iterations, "first_iterations", 0)
    if u_init is not None:
        u_init = as_array(u_init, "u_init", (cost.m, "N"))
    solve_options["model"] = model_for(cost, solve_options.get("model"))
    box(solve_options.get("u_min"), solve_options.get("u_max"), cost.m, 1)  # fail early
    return ReplanningController(cost, horizon_length, replan_every, max_iterations, u_init, first_iterations,
                                solve_options)
