"""Receding-horizon (MPC) control of the planar quadrotor, inside its limits and in real time.

Two controllers ``controller(z, i) -> u`` for :func:`quadrotor.simulate`:

* :func:`mpc_controller` (the default): **real-time iteration** (Diehl, Bock &
  Schloeder 2005) on a fixed window of ``H`` steps.  Each call shifts the
  previous window solution by the elapsed steps, puts the measured state in
  front and takes a few (default 3) Newton steps of the window problem

      minimize   sum_{n=i}^{i+H-1} l_n(z_n, u_n) + V_{i+H}(z_{i+H})
                 - mu sum log(u - u_min) - mu sum log(u_max - u)        (hard thrust limits)
                 + w sum B(z - z_min) + w sum B(z_max - z)               (soft state bounds)
      subject to z_{n+1} = F(z_n, u_n + d),   z_i measured,

  where ``l_n`` is the task's running cost, ``V`` the offline plan's cost-to-go
  (one Riccati pass; the task's own terminal cost once the window reaches N),
  ``B`` the relaxed log barrier (finite everywhere, so a bound crossed by a push
  never makes the problem infeasible), ``F`` the model with the plant's mass
  and inertia as estimated in flight (recursive least squares on the measured
  accelerations) and ``d`` the remaining control error (offset-free MPC).
  The step is one banded solve of the
  Gauss-Newton KKT system (:mod:`kkt`), shortened only by the fraction-to-
  boundary rule, so every call costs about the same.  The offline part,
  :func:`reference_plan`, solves the task with the bounds as hard constraints
  (:func:`ilqr.solve`, keeping a reserve of thrust) and then the same barrier
  problem over the whole horizon.
* :func:`replanning_controller`: the previous controller, re-planning by iLQR
  every few steps (not real-time: a re-plan costs tens of milliseconds).

Sign convention of the fallback law: ``u = u_n + K_n (z - z_n)`` around the reference.
"""
from __future__ import annotations

import time
from typing import NamedTuple, Optional

import numpy as np

import kkt
import lqr
import quadrotor
from ilqr import solve
from ocp import QUADROTOR, QuadraticCost, _forward, _open_loop, box, hover_guess
from sqp import _largest_step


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

    Built by :func:`replanning_controller` (see there for the parameters).  State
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
                             "follows one run forward in time; call reset() or build a new one")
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


def replanning_controller(cost, horizon=None, replan_every=1, max_iterations=1, u_init=None, first_iterations=500,
                          **solve_options):
    """The re-planning iLQR controller ``controller(z, i)`` (the previous MPC of this project, for comparison).

    Not real-time: a re-plan costs tens of milliseconds (up to ~60 ms on the
    flip), which ``replan_every > 1`` only spreads on average; see
    :func:`mpc_controller` for the real-time controller.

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
            raise ValueError(f"{key} is not a solve option of the controller (it sets it)")
    if u_init is not None:
        u_init = quadrotor.as_array(u_init, "u_init", (cost.m, None))
    box(solve_options.get("u_min"), solve_options.get("u_max"), cost.m, 1)  # fail early
    return MPCController(cost, horizon, replan_every, max_iterations, u_init, first_iterations, solve_options)



# ---------------------------------------------------------------------------
# real-time iteration (the default controller)
# ---------------------------------------------------------------------------
class Reference(NamedTuple):
    """The offline plan a real-time controller tracks (time-major, indexed like the cost).

    ``z (N+1, n)``, ``u (N, m)``: the solution of the fixed-barrier problem
    (below), strictly inside the control bounds;  ``P (N+1, n, n)``, ``p (N+1, n)``:
    its cost-to-go ``V_n(z) ~ V_n + p_n'(z - z_n) + 1/2 (z - z_n)'P_n (z - z_n)``
    (one Riccati pass with the barrier's curvature);  ``K (N, m, n)``: the
    gains of that pass (the fallback policy);  ``plan``: the hard-constrained
    :func:`ilqr.solve` result it started from;  ``seconds``: the offline time.
    """

    z: np.ndarray
    u: np.ndarray
    P: np.ndarray
    p: np.ndarray
    K: np.ndarray
    plan: object
    seconds: float


class _Barrier(NamedTuple):
    """The constraints of the real-time problem.

    Controls: hard, ``lo < u < hi``, the log barrier ``-mu log(u - lo) - mu log(hi - u)``
    and the fraction-to-boundary rule keep every iterate strictly inside.
    States: soft, ``z_lo <= z <= z_hi`` at steps 1..N through the relaxed log barrier
    ``weight * B(s)`` of the slack ``s`` (``B = -log s`` for ``s >= delta``, its
    quadratic continuation below: finite everywhere, so a state pushed across a
    bound is pulled back, never makes the problem infeasible).
    """

    lo: Optional[np.ndarray]  # (N, m) or None
    hi: Optional[np.ndarray]
    z_lo: Optional[np.ndarray]  # (N+1, n) or None
    z_hi: Optional[np.ndarray]
    mu: float
    weight: float
    delta: float

    def inside(self, U, start=0):
        """The controls ``U (L, m)`` of steps ``start..`` moved strictly inside their bounds (by
        0.05 N or 1 % of the range, whichever is less), where a barrier is finite."""
        if self.lo is None:
            return U
        lo, hi = self.lo[start:start + len(U)], self.hi[start:start + len(U)]
        margin = np.minimum(0.05, 0.01 * (hi - lo))
        return np.clip(U, lo + margin, hi - margin)

    def terms(self, start, U, Zs):
        """Gradients and curvatures (the Hessians are diagonal) of the barriers at the controls
        ``U (L, m)`` of steps ``start..start+L-1`` and the states ``Zs (L, n)`` of steps
        ``start+1..start+L``: ``(g_u, h_u, g_z, h_z)``, None where there are no bounds."""
        L = U.shape[0]
        g_u = h_u = g_z = h_z = None
        if self.lo is not None:
            s_l, s_u = U - self.lo[start:start + L], self.hi[start:start + L] - U
            g_u = self.mu * (1.0 / s_u - 1.0 / s_l)
            h_u = self.mu * (1.0 / s_l**2 + 1.0 / s_u**2)
        if self.z_lo is not None:
            g_z, h_z = np.zeros(Zs.shape), np.zeros(Zs.shape)
            for bound, sign in ((self.z_lo[start + 1:start + 1 + L], 1.0), (self.z_hi[start + 1:start + 1 + L], -1.0)):
                finite = np.isfinite(bound)
                if finite.any():
                    d1, d2 = _relaxed_log(np.where(finite, sign * (Zs - bound), 1.0), self.delta)
                    g_z += np.where(finite, self.weight * sign * d1, 0.0)
                    h_z += np.where(finite, self.weight * d2, 0.0)
        return g_u, h_u, g_z, h_z


def _relaxed_log(s, delta):
    """First and second derivative of the relaxed barrier ``B(s)`` (elementwise)."""
    inside = s >= delta
    safe = np.where(inside, s, delta)
    d1 = np.where(inside, -1.0 / safe, (s - 2 * delta) / delta**2)
    d2 = np.where(inside, 1.0 / safe**2, 1.0 / delta**2)
    return d1, d2


class _Newton:
    """One Gauss-Newton step of the fixed-barrier problem on the window of steps ``[start, start + L)``.

    Unknowns: the controls and the states after the first (multiple shooting, the
    measured state fixed); running cost from the task, the terminal term at the
    window's end the task's own (at ``N``) or the reference's cost-to-go.  The
    step is one banded KKT solve (:class:`kkt.RiccatiKKT`) of the Gauss-Newton
    Hessian (positive definite: no regularization loop, a fixed cost per call)
    plus the barriers' diagonal; it is taken in full, shortened only by the
    fraction-to-boundary rule for the controls.
    """

    def __init__(self, cost, model, constraints, lengths=()):
        self.zr, self.Q, self.ur, self.R = cost.expanded(cost.horizon_length)
        self.model, self.c = model, constraints
        self.n, self.m = cost.n, cost.m
        self.N = cost.horizon_length
        # the banded systems of every window length, built before the first call (offline)
        self._systems = {L: kkt.RiccatiKKT(L, self.n, self.m) for L in lengths}

    def step(self, start, Z, U, terminal, offset=None, model=None):
        """Step from the window iterate ``Z (L+1, n)`` (``Z[0]`` measured), ``U (L, m)``; returns the new pair.

        ``terminal = (H (n, n), z_t (n,), g_t (n,))``: the end term's Hessian and
        its gradient ``g_t + H (z - z_t)``;  ``offset (m,)``: the controller's
        estimate of the plant's control error, the model is run at ``u + offset``;
        ``model``: the model to predict with (default the one given at construction).
        """
        n, m, c = self.n, self.m, self.c
        model = self.model if model is None else model
        L = U.shape[0]
        stop = start + L
        system = self._systems.get(L)
        if system is None:
            system = self._systems[L] = kkt.RiccatiKKT(L, n, m)
        V = U if offset is None else U + offset  # what the plant makes of the commanded controls
        A, B = model.linearize(Z[:-1].T, V.T)
        jac = np.concatenate([A, B], axis=2)
        defects = model.step_batch(Z[:-1].T, V.T).T - Z[1:]
        Q, R = self.Q[start:stop], self.R[start:stop]
        H_t, z_t, g_t = terminal
        hess = np.zeros((L + 1, n + m, n + m))
        hess[:L, :n, :n] = 2 * Q
        hess[:L, n:, n:] = 2 * R
        hess[L, :n, :n] = H_t
        grad_z = np.empty((L + 1, n))
        grad_z[:L] = 2 * np.einsum("nij,nj->ni", Q, Z[:-1] - self.zr[start:stop])
        grad_z[L] = g_t + H_t @ (Z[-1] - z_t)
        grad = system.stack(grad_z, 2 * np.einsum("nij,nj->ni", R, U - self.ur[start:stop]))
        diag = np.zeros(system.size)
        G = grad.reshape(-1)  # views in the stage layout [z_0, u_0, z_1, ...]
        stride = n + m
        g_u, h_u, g_z, h_z = c.terms(start, U, Z[1:])
        if g_u is not None:
            for j in range(m):
                G[n + j::stride] += g_u[:, j]
                diag[n + j::stride] += h_u[:, j]
        if g_z is not None:
            if stop < self.N:  # the cost-to-go that ends the window already holds the bound at its end
                g_z[-1], h_z[-1] = 0.0, 0.0
            for j in range(n):
                G[stride + j::stride] += g_z[:, j]
                diag[stride + j::stride] += h_z[:, j]
        system.set_problem(hess, jac, diag)
        system.factorize(0.0)
        dx, _ = system.step(grad, defects)
        dZ, dU = system.split(dx)
        alpha = 1.0
        if c.lo is not None:  # fraction to the boundary: the controls stay strictly inside their bounds
            alpha = min(_largest_step(U - c.lo[start:stop], dU, 0.995), _largest_step(c.hi[start:stop] - U, -dU, 0.995))
        return Z + alpha * dZ, U + alpha * dU

    def task_terminal(self):
        """The window end term at ``N``: the task's own terminal cost, ``(2 Q_N, z_ref_N, 0)``."""
        return 2 * self.Q[self.N], self.zr[self.N], np.zeros(self.n)


def reference_plan(cost, z0=None, model=QUADROTOR, u_min=None, u_max=None, z_min=None, z_max=None,
                   barrier=1e-2, soft_weight=0.3, relaxation=0.01, polish=40, reserve=0.3):
    """The offline part of :func:`mpc_controller`: the plan, and the cost-to-go the windows end with.

    1. ``ilqr.solve`` with the bounds as hard constraints, from the hover guess;
    2. the fixed-barrier problem the controller solves on line (the controls'
       log barrier of weight ``barrier``, the states' relaxed barrier of weight
       ``soft_weight`` and relaxation ``relaxation``), from that plan moved
       inside its control bounds, by up to ``polish`` full-horizon Newton steps
       of the same kind the controller takes;
    3. one Riccati pass around it with the barriers' curvature: ``P, p, K``.

    ``reserve`` (0..1): the share of the thrust range between the reference
    control (hover) and each limit that the plan leaves unused, for the pushes
    (the controller itself may use the whole range); ``polish``: at most this
    many Newton steps in 2.

    Returns a :class:`Reference`; it pickles, so one plan can serve many
    controllers (``functools.partial(mpc_controller, cost, reference=ref)``).
    """
    started = time.perf_counter()
    N, n, m = cost.horizon_length, cost.n, cost.m
    z0 = np.zeros(n) if z0 is None else quadrotor.as_array(z0, "z0", (n,))
    constraints = _constraints(cost, u_min, u_max, z_min, z_max, barrier, soft_weight, relaxation)
    if constraints.lo is not None:
        # the plan keeps `reserve` of the thrust range on either side of the reference control
        # (hover) for the pushes; the controller itself may use the whole range
        u_ref = cost.expanded(N)[2]
        lo = np.where(np.isfinite(constraints.lo), constraints.lo + reserve * np.maximum(u_ref - constraints.lo, 0), -np.inf)
        hi = np.where(np.isfinite(constraints.hi), constraints.hi - reserve * np.maximum(constraints.hi - u_ref, 0), np.inf)
        constraints = constraints._replace(lo=lo, hi=hi)
    plan = solve(z0, hover_guess(N, model if hasattr(model, "u_hover") else None), cost, model=model,
                 u_min=None if constraints.lo is None else constraints.lo.T,
                 u_max=None if constraints.hi is None else constraints.hi.T, z_min=z_min, z_max=z_max)
    Z, U = plan.z.T.copy(), constraints.inside(plan.u.T)
    newton = _Newton(cost, model, constraints)
    zr, Q = newton.zr, newton.Q
    terminal = newton.task_terminal()
    for _ in range(quadrotor.as_count(polish, "polish", 0)):
        Zn, Un = newton.step(0, Z, U, terminal)
        change = np.abs(Un - U).max()
        Z, U = Zn, Un
        if change < 1e-9 * max(1.0, np.abs(U).max()):
            break
    # the cost-to-go of the barrier problem around the (rolled-out) reference
    Z, _ = _open_loop(model.step, z0, U)
    if Z is None:
        raise ValueError("the reference plan's rollout overflows")
    A, B = model.linearize(Z[:-1].T, U.T)
    Qh = 2 * Q.copy()
    Rh = 2 * newton.R.copy()
    q = 2 * np.einsum("nij,nj->ni", Q, Z - zr)
    r = 2 * np.einsum("nij,nj->ni", newton.R, U - newton.ur)
    g_u, h_u, g_z, h_z = constraints.terms(0, U, Z[1:])
    if g_u is not None:
        r += g_u
        Rh[:, np.arange(m), np.arange(m)] += h_u
    if g_z is not None:
        q[1:] += g_z
        Qh[1:, np.arange(n), np.arange(n)] += h_z
    sol = lqr.finite_horizon_lqr(A, B, Qh, Rh, q=q, r=r, check=False)
    return Reference(Z, U, sol.P, sol.p, sol.K, plan, time.perf_counter() - started)


def _constraints(cost, u_min, u_max, z_min, z_max, barrier, soft_weight, relaxation):
    N, n, m = cost.horizon_length, cost.n, cost.m
    lo, hi = box(u_min, u_max, m, N)
    z_lo, z_hi = box(z_min, z_max, n, N + 1, ("z_min", "z_max"))
    if z_lo is not None:
        z_lo, z_hi = z_lo.copy(), z_hi.copy()
        z_lo[0], z_hi[0] = -np.inf, np.inf  # the measured state is given
    return _Barrier(lo, hi, z_lo, z_hi, quadrotor.as_positive(barrier, "barrier"),
                    quadrotor.as_positive(soft_weight, "soft_weight"), quadrotor.as_positive(relaxation, "relaxation"))


class _MassAndInertia:
    """Recursive least squares of the plant's ``1 / mass`` and ``1 / inertia`` from its measured
    accelerations, for a :class:`quadrotor.QuadrotorModel` (arm, gravity and time step known).

    One Euler step gives ``(dvx, dvy + g dt) / dt = (u1 + u2) (-sin theta, cos theta) / mass``
    and ``domega / dt = r (u1 - u2) / inertia``: two scalar regressions, each a pair of
    sums with forgetting factor ``forgetting`` per step (memory about 1 / (1 - forgetting)
    steps).  Each starts from the controller's model with the weight of ``prior`` steps of
    hover-sized excitation and never drops below that weight (held at the current
    estimate), so a stretch without excitation (``u1 = u2`` for the inertia) keeps the
    estimate instead of letting it wander.  Estimates stay within a factor 2 of the model.
    ``model``: the controller's model with the current estimates.
    """

    def __init__(self, model, forgetting=0.99, prior=10.0):
        self.base, self.forgetting = model, forgetting
        # excitation of one hover step: thrust m g (translation), 1 N of differential thrust (rotation)
        self.floor = prior * np.array([(model.mass * model.gravity) ** 2, model.length ** 2])
        self.s_aa = self.floor.copy()
        self.s_ab = self.floor / np.array([model.mass, model.inertia])
        self.model = model

    def update(self, z_prev, u, z):
        """Add the step ``z_prev --u--> z`` (measured) and refresh :attr:`model`."""
        base = self.base
        dt, thrust, theta = base.dt, u[0] + u[1], z_prev[4]
        a_lin = thrust * np.array([-np.sin(theta), np.cos(theta)])
        b_lin = np.array([z[1] - z_prev[1], z[3] - z_prev[3] + base.gravity * dt]) / dt
        a_rot, b_rot = base.length * (u[0] - u[1]), (z[5] - z_prev[5]) / dt
        estimate = self.s_ab / self.s_aa
        self.s_aa = self.forgetting * self.s_aa + np.array([a_lin @ a_lin, a_rot * a_rot])
        self.s_ab = self.forgetting * self.s_ab + np.array([a_lin @ b_lin, a_rot * b_rot])
        short = self.s_aa < self.floor  # too little excitation in memory: hold the estimate
        self.s_ab[short] += (self.floor[short] - self.s_aa[short]) * estimate[short]
        self.s_aa[short] = self.floor[short]
        nominal = np.array([1.0 / base.mass, 1.0 / base.inertia])
        inverse = np.clip(self.s_ab / self.s_aa, 0.5 * nominal, 2.0 * nominal)
        self.model = quadrotor.model(1.0 / inverse[0], 1.0 / inverse[1], base.length, base.gravity, dt)


class RealTimeController:
    """Real-time iteration MPC ``controller(z, i) -> u`` (built by :func:`mpc_controller`).

    Every call does a fixed amount of work: shift the previous window solution
    by the elapsed steps (the new tail from the reference), put the measured
    state in front, take ``iterations`` Newton steps of the window problem,
    return its first control.  No call solves to convergence, none waits for
    a line search or a regularization loop, so every call costs about the same.

    ``call_times``: seconds of every call;  ``reference``: the offline
    :class:`Reference`;  ``offset``: the control-error estimate (N per rotor);
    ``prediction_model``: the model the windows predict with (with the estimated
    mass and inertia if ``adapt``);  ``reset()`` forgets the window and the
    estimates (to start another run).
    """

    def __init__(self, cost, model, constraints, reference, horizon, iterations, estimator=0.5, push_threshold=0.1,
                 adapt=True):
        self.cost, self.model, self.constraints = cost, model, constraints
        self.reference, self.horizon, self.iterations = reference, horizon, iterations
        self.estimator, self.push_threshold = estimator, push_threshold
        self.adapt = adapt and isinstance(model, quadrotor.QuadrotorModel)
        N = cost.horizon_length
        self._newton = _Newton(cost, model, constraints, range(1, min(horizon, N) + 1))
        self.reset()

    def reset(self):
        """Forget the window solution, the model estimates and the timings."""
        self._start, self._Z, self._U = None, None, None
        self._last = None  # (i, z, u) of the last call
        self.offset = np.zeros(self.cost.m)
        self.parameters = _MassAndInertia(self.model) if self.adapt else None
        self.call_times = []

    @property
    def prediction_model(self):
        """The model the windows predict with: the controller's, with the estimated mass and
        inertia if it adapts (``mass``, ``inertia`` attributes)."""
        return self.model if self.parameters is None else self.parameters.model

    def _estimate(self, z, i):
        """Learn the plant from the one-step prediction error of the last call.

        A plant heavier than the model (or with more inertia) turns a commanded
        thrust into less acceleration than predicted.  With ``adapt`` the mass
        and inertia are estimated (:class:`_MassAndInertia`: the structure of
        that error, a gain on the thrusts); what remains, ``e = z - F(z_prev,
        u_prev + offset)`` with the estimated model, is mapped to the controls
        by the least-squares inverse of ``B = dF/du`` and ``offset`` moves by
        ``estimator`` times that (offset-free MPC); the windows then predict
        with the estimated model at ``u + offset``.  Errors above
        ``push_threshold`` in any component are pushes, not model error, and
        are left out of both.
        """
        last, self._last = self._last, None
        if last is None or last[0] != i - 1:
            return
        z_prev, u_prev = last[1], last[2]
        model = self.prediction_model
        error = z - model.step(z_prev, u_prev + self.offset)
        if np.abs(error).max() > self.push_threshold:
            return
        if self.parameters is not None:
            self.parameters.update(z_prev, u_prev, z)
            model = self.parameters.model
            error = z - model.step(z_prev, u_prev + self.offset)
        if self.estimator:
            _, B = model.linearize(z_prev[:, None], (u_prev + self.offset)[:, None])
            self.offset += self.estimator * np.linalg.lstsq(B[0], error, rcond=None)[0]

    def _terminal(self, stop):
        if stop == self.cost.horizon_length:
            return self._newton.task_terminal()
        ref = self.reference
        return ref.P[stop], ref.z[stop], ref.p[stop]

    def __call__(self, z, i):
        started = time.perf_counter()
        N = self.cost.horizon_length
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 0 <= i < N:
            raise ValueError(f"i must be an integer step index in 0..{N - 1}, got {i!r}")
        i = int(i)
        z = quadrotor.as_array(z, "z", (self.cost.n,))
        self._estimate(z, i)
        stop = min(i + self.horizon, N)
        ref = self.reference
        if self._start is None or not self._start <= i < self._start + self._U.shape[0]:
            Z, U = ref.z[i:stop + 1].copy(), ref.u[i:stop].copy()  # (re)start from the reference
        else:
            k = i - self._start  # shift by the elapsed steps; the tail comes from the reference
            old_stop = self._start + self._U.shape[0]
            Z = np.concatenate([self._Z[k:], ref.z[old_stop + 1:stop + 1]])
            U = np.concatenate([self._U[k:], ref.u[old_stop:stop]])  # the reference is inside the bounds
        Z[0] = z
        terminal = self._terminal(stop)
        try:
            with np.errstate(all="raise"):
                for _ in range(self.iterations):
                    Z, U = self._newton.step(i, Z, U, terminal, self.offset, self.prediction_model)
            ok = np.isfinite(U).all() and np.isfinite(Z).all()
        except (np.linalg.LinAlgError, FloatingPointError, ValueError):
            ok = False
        if ok:
            self._start, self._Z, self._U = i, Z, U
            u = U[0].copy()
            self._last = (i, z, u)
        else:  # never crash in flight: fall back on the reference's feedback law and restart
            u = self.constraints.inside((ref.u[i] + ref.K[i] @ (z - ref.z[i]))[None], i)[0]
            self._start = None
        self.call_times.append(time.perf_counter() - started)
        return u


def mpc_controller(cost, horizon=None, u_min=None, u_max=None, z_min=None, z_max=None, model=QUADROTOR, z0=None,
                   iterations=3, barrier=1e-2, soft_weight=0.3, relaxation=0.01, reference=None, estimator=0.5,
                   adapt=True, **replanning):
    """A fresh real-time MPC controller ``controller(z, i)`` for :func:`quadrotor.simulate` (the default).

    Real-time iteration (Diehl, Bock & Schloeder 2005) on a fixed window of
    ``horizon`` steps (default 100, 1 s): each call shifts the previous window
    solution, puts the measured state in front and takes ``iterations``
    (default 3) Newton steps of the window problem (:class:`_Newton`: multiple shooting, Gauss-Newton Hessian,
    one banded solve), then applies the first control.  The window ends with
    the offline plan's cost-to-go, so a short window still knows where the
    task goes; near the end it shrinks to the task's own terminal cost.

    Constraints: ``u_min``/``u_max`` are hard (every returned control lies
    strictly inside), ``z_min``/``z_max`` soft inside the controller (the
    relaxed barrier of :class:`_Barrier`), so a push that makes a bound
    unavoidable never makes the problem infeasible: the controller pulls the
    robot back as hard as its thrust allows.  Both are scalars, per-component
    or per-step arrays as in :func:`ilqr.solve`.

    The offline part (:func:`reference_plan`, a few tenths of a second) runs
    when the controller is made, unless a ``reference`` is given.

    Parameters
    ----------
    cost : QuadraticCost with a horizon (the task).
    horizon : None or int >= 1, steps per window (None: 100, 1 s at the course's time step).
    u_min, u_max, z_min, z_max : bounds (see above).
    model : the controller's model (``quadrotor.model(...)``); the plant may differ.
    z0 : (n,), the state the offline plan starts from (default the origin).
    iterations : int >= 1, Newton steps per call.  On the flip with the limits and the
        ground (40 seeds) 3 steps on a 100-step window land 80 % of the runs, one step on
        50 steps 68 %, at about 2.4 ms against 0.7 ms of CPU per call (p50).
    barrier, soft_weight, relaxation : the barriers' weights and the soft bounds'
        relaxation (see :class:`_Barrier`).  The state barrier ``-w log(y)`` rewards
        height at every step, so a heavy one keeps the flip high until late and lands
        it hard: on the flip with the limits and the ground (100 seeds) ``soft_weight``
        1 lands 84 % on the model and 68 % on the heavier plant, 0.3 (default) 85 % and
        71 %, 0.01 lets pushes press the robot 15 cm into the ground.
    reference : a :class:`Reference` from :func:`reference_plan` for the same
        cost, model and constraints (then no offline work here).
    estimator : number in [0, 1], the gain of the control-error (offset) estimate per step
        (0: none).
    adapt : bool, estimate the plant's mass and inertia in flight and predict with them
        (:class:`_MassAndInertia`; for a ``quadrotor.model``, ignored for other models).
        On the flip with the limits and the ground, flown on a plant 10 % heavier with
        20 % more inertia (100 seeds), it lifts the success from 58 % to 68 % at
        ``soft_weight`` 1 (the controller given that plant as its model: 73 %), to 71 %
        at the default 0.3 (76 %).
    **replanning : ``replan_every``, ``max_iterations``, ``u_init``,
        ``first_iterations`` or solve options: with any of them the previous,
        re-planning iLQR controller is built instead (:func:`replanning_controller`,
        not real-time), as earlier versions of this function did.

    Returns
    -------
    RealTimeController (or MPCController for the re-planning scheme).

    Raises
    ------
    ValueError
        Bad ``cost``, ``horizon``, ``iterations``, bounds, weights or ``reference``
        (named); when called, ``i`` outside ``0..N-1``.
    """
    if replanning:
        return replanning_controller(cost, horizon=horizon, u_min=u_min, u_max=u_max, model=model, **replanning)
    if not isinstance(cost, QuadraticCost) or cost.horizon_length is None:
        raise ValueError("cost must be a QuadraticCost with a horizon (time-varying arguments)")
    horizon = 100 if horizon is None else quadrotor.as_count(horizon, "horizon", 1)
    iterations = quadrotor.as_count(iterations, "iterations", 1)
    constraints = _constraints(cost, u_min, u_max, z_min, z_max, barrier, soft_weight, relaxation)
    if reference is None:
        reference = reference_plan(cost, z0, model, u_min, u_max, z_min, z_max, barrier, soft_weight, relaxation)
    elif not isinstance(reference, Reference) or reference.u.shape != (cost.horizon_length, cost.m):
        raise ValueError("reference must be a Reference from mpc.reference_plan for this cost")
    estimator = quadrotor.as_positive(estimator, "estimator", allow_zero=True)
    if estimator > 1:
        raise ValueError(f"estimator must be a number in [0, 1], got {estimator!r}")
    return RealTimeController(cost, model, constraints, reference, horizon, iterations, estimator, adapt=bool(adapt))
