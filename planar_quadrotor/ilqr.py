"""Iterative LQR (iLQR), the course's algorithm, and ``solve``, the one entry point of the solvers.

Problem (``N`` steps, ``n`` states, ``m`` controls; :mod:`ocp`)::

    minimize_u  J = sum_{n<N} (z_n - zref_n)'Q_n (z_n - zref_n) + (u_n - uref_n)'R_n (u_n - uref_n)
                    + (z_N - zref_N)'Q_N (z_N - zref_N)                       (no factor 1/2)
    subject to  z_{n+1} = F(z_n, u_n),   z_0 given,   optionally u_min <= u_n <= u_max.

The algorithm (Tassa, Erez & Todorov 2012), :func:`iterative_lqr`, one page to
read top to bottom.  From the rollout of the initial guess, each iteration

1. linearizes ``F`` along the current trajectory (``A_n, B_n``) and takes the
   cost's exact quadratic expansion (:meth:`ocp.Problem.stage_qp`: the weights
   ``Q_n, R_n`` and ``q_n = Q_n (z_n - zref_n)``, ``r_n = R_n (u_n - uref_n)``);
2. runs the Riccati backward pass of that LQ problem,
   :func:`lqr.finite_horizon_lqr` (``Q_zz, Q_uu, Q_uz, Q_z, Q_u``, then
   ``K_n = -Q_uu^{-1} Q_uz`` and ``k_n = -Q_uu^{-1} Q_u``), with the damping
   ``mu I`` added to ``Q_uu`` (a failed Cholesky factorization raises ``mu`` and
   repeats the pass); it also predicts the change of J along the step,
   ``alpha d1 + alpha^2 d2``;
3. rolls the **nonlinear** model out with the feedback
   ``u_n + alpha k_n + K_n (z_new_n - z_n)`` for ``alpha = 1, 1/2, ...`` while
   ``alpha >= 0.01`` (the line search), and accepts the first step whose actual
   reduction of J is at least ``1e-4`` times the predicted one.  Success lowers
   ``mu``, failure (or a rollout that overflows) raises it (Tassa's schedule,
   :class:`ocp.Regularization`).

The Hessian of the dynamics is dropped (Gauss-Newton), as in the course: it
keeps ``Q_uu`` positive definite far from the optimum, but it leaves a slow,
linear tail on the flip.  With ``u_min``/``u_max`` the backward pass is
control-limited DDP (Tassa, Mansard & Todorov 2014: a box QP for ``k_n`` per
step, the rows of ``K_n`` of clamped controls zeroed) and the rollout clamps.

Stopping rules of :func:`iterative_lqr` (``result.reason`` says which):

* ``"cost change below tolerance"``: an accepted step lowered J by less than
  ``tolerance * J`` (converged);
* ``"expected reduction below tolerance"``: the model predicts less than
  ``tolerance * J`` (the gradient vanishes; converged);
* ``"regularization above 1e10"``: no descent step could be found;
* ``"maximum iterations reached"``.

:func:`solve` runs it (``method="ilqr"``) or the multiple-shooting interior
point of :mod:`sqp` (``method="sqp"``: states and controls all unknowns,
started from states through the cost's waypoints, the exact Hessian of the
Lagrangian, control and state bounds, each iteration one compiled Riccati
factorization of the KKT system); ``method="auto"`` (default) picks ``"sqp"``
when the model declares its curvature (``second_order``).  Both return the
same result type: ``z`` the rollout of ``u``, and ``K, k`` from one Riccati
pass around it, so ``policy`` behaves the same.

This module also re-exports the names the course's notebooks use from it:
the cost and guesses (:mod:`ocp`), the tasks (:mod:`tasks`), the real-time
controller (:mod:`mpc`) and the robustness study (:mod:`study`).

Sign convention: ``u = u_n + K_n (z - z_n)`` around the solution (``policy``).
"""
from __future__ import annotations

import time

import numpy as np

from . import sqp
from .checks import as_array, as_count
from .ocp import (ACCEPT, ALPHA_MIN, QUADROTOR, STOPPED, Bounds, ILQRResult, IterationRecord, IterationTable, Model,
                  Problem, Progress, QuadraticApproximation, QuadraticCost, Regularization, backward_pass, check_model,
                  cost_gradient, hover_guess, linear_model, model_for, plot_history, state_guess)
from .tasks import SPEC_PATH, cost_from_spec, flip_cost, load_spec, vertical_pose_cost

#: The course's names (``from ilqr import *``); the later ones below resolve on first use.
__all__ = ["ACCEPT", "ALPHA_MIN", "QUADROTOR", "STOPPED", "Bounds", "ILQRResult", "IterationRecord", "IterationTable",
           "Model", "Problem", "Progress", "QuadraticApproximation", "QuadraticCost", "Regularization", "SPEC_PATH",
           "backward_pass", "check_model", "cost_from_spec", "cost_gradient", "flip_cost", "hover_guess",
           "iterative_lqr", "linear_model", "load_spec", "model_for", "plot_history", "solve", "state_guess",
           "vertical_pose_cost"]

#: Names the course's notebooks take from this module that live above the solvers (the real-time
#: controller and the robustness study): imported on first use, so ``import ilqr`` loads no MPC.
LATER = {"mpc_controller": "mpc", "reference_plan": "mpc", "RobustnessResult": "study", "SuccessCheck": "study",
         "policy_factory": "study", "robustness_study": "study", "task_checks": "study"}


def __getattr__(name):
    if name in LATER:
        import importlib

        return getattr(importlib.import_module(f".{LATER[name]}", __package__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def iterative_lqr(problem, u_init, max_iterations=500, tolerance=1e-10, progress=None):
    """The course's iLQR on ``problem`` (an :class:`ocp.Problem`) from the controls ``u_init (m, N)``.

    The module docstring describes each step and the stopping rules.  Control
    bounds of the problem are kept (control-limited DDP); state bounds are not
    (``method="sqp"`` handles them).  ``progress``: an :class:`ocp.Progress` (the callback and
    the printed table of :func:`solve`) called with each iteration's record; when it asks to
    stop, the run ends with ``reason == ocp.STOPPED``.

    Returns
    -------
    ILQRResult
        ``method="ilqr"``; its gains are those of the last backward pass when it was
        taken at the returned trajectory.
    """
    started = time.perf_counter()
    u_min, u_max = problem.bounds.u_min, problem.bounds.u_max
    u = u_init if u_min is None else np.clip(u_init, u_min, u_max)
    z, u = problem.rollout(u)  # the guess, rolled out through the nonlinear model
    if z is None:
        raise ValueError("the rollout of u_init overflows: give a better initial guess")
    J = problem.total(z, u)
    if not np.isfinite(J):
        raise ValueError("the cost of the rollout of u_init is not finite: give a better initial guess")
    costs, history = [J], []
    progress = Progress() if progress is None else progress
    reg = Regularization()  # the damping mu of Q_uu, Tassa's schedule
    reason, converged = "maximum iterations reached", False
    qp = lq = None  # the LQ model at the current trajectory and its backward pass
    iteration = 0
    while iteration < max_iterations:
        iteration += 1
        # 1. the LQ model along (z, u): A_n, B_n, the weights Q_n, R_n and q_n, r_n
        if qp is None:
            qp = problem.stage_qp(z, u)
        # 2. the backward pass: K_n, k_n and the predicted change alpha d1 + alpha^2 d2
        k_lower = None if u_min is None else (u_min - u).T  # the feedforward keeps u inside its bounds
        k_upper = None if u_max is None else (u_max - u).T
        lq = backward_pass(qp, reg, k_lower, k_upper)  # lqr.finite_horizon_lqr, mu raised until Q_uu + mu I > 0
        if lq is None:
            reason = "regularization above 1e10"
            break
        d1, d2 = lq.expected
        if -(d1 + d2) < tolerance * max(J, 1.0) and reg.value == 0.0:
            reason, converged = "expected reduction below tolerance", True
            break
        # 3. the line search on the nonlinear rollout with feedback, alpha = 1, 1/2, ... >= 0.01
        alpha, accepted = 1.0, False
        while alpha >= ALPHA_MIN:
            z_new, u_new = problem.rollout(u, lq.K, lq.k, alpha, z)
            if z_new is not None:
                J_new = problem.total(z_new, u_new)
                expected, actual = -(alpha * d1 + alpha**2 * d2), J - J_new
                if actual > 0 and actual >= ACCEPT * expected:
                    accepted = True
                    break
            alpha /= 2
        if not accepted:  # no step lowers J: damp the step (a shorter, more gradient-like one)
            history.append(IterationRecord(iteration, J, 0.0, -(d1 + d2), 0.0, reg.value))
            if progress(history[-1]):
                reason = STOPPED
                break
            if not reg.increase():
                reason = "regularization above 1e10"
                break
            continue
        # 4. the step is taken; stop when it changed J by less than the tolerance
        z, u, J, qp = z_new, u_new, J_new, None
        costs.append(J)
        history.append(IterationRecord(iteration, J, actual, expected, alpha, reg.value))
        reg.decrease()
        stop = progress(history[-1])  # the callback sees every iteration, the last one too
        if actual < tolerance * max(J, 1.0):
            reason, converged = "cost change below tolerance", True
            break
        if stop:
            reason = STOPPED
            break
    last = lq if qp is not None else None  # the backward pass at the returned trajectory, if taken

    def gains():
        found = last if last is not None else problem.gains(z, u)
        if found is None:
            return np.zeros((problem.N, problem.m, problem.n)), np.zeros((problem.N, problem.m))
        return found.K, found.k

    return ILQRResult(z, u, gains, J, costs, iteration, converged, reason, problem.bounds,
                      time.perf_counter() - started, history, "ilqr", problem.model)


def solve(z0, u_init=None, cost=None, model=None, max_iterations=500, tolerance=1e-10, verbose=False,
          u_min=None, u_max=None, method="auto", z_init=None, z_min=None, z_max=None, callback=None):
    """Minimize ``cost`` over the controls (see the module docstring).

    Call as ``solve(z0, cost=cost)`` (from the hover guess) or ``solve(z0, u_init, cost)``.

    Parameters
    ----------
    z0 : (n,) initial state.
    u_init : (m, N), optional initial guess of the controls; default :func:`hover_guess`
        (the model's ``u_hover`` at every step, over the cost's horizon).
    cost : QuadraticCost (required).
    model : a model (:class:`ocp.DiscreteModel`), default the one the cost was made for
        (``flip_cost(model)``, ``QuadraticCost(..., model=)``), else the quadrotor's Euler step
        and its exact derivatives (``quadrotor.model(...)`` for another robot).
    max_iterations : int, iterations (backward passes or Newton steps) at most.
    tolerance : float > 0.  ``"ilqr"``: the relative cost change (and predicted reduction) to
        stop at; ``"sqp"`` without bounds: the square of the relative cost change of a full
        Newton step to stop at (with bounds the interior point stops on its scaled KKT error,
        ``sqp.TOLERANCE_KKT``).
    verbose : bool, print one table row per iteration (:class:`ocp.IterationTable`, a callback).
    callback : None or ``callback(record)``, called once per iteration that took or rejected a step
        (the records of ``result.history``; an iLQR pass that stops on the expected reduction has
        none) with its :class:`ocp.IterationRecord` (iteration, cost, reductions, step size, damping, violation,
        stationarity, barrier parameter); returning True or raising ``StopIteration`` stops the run
        there (``reason == "stopped by the callback"``, ``converged`` False), like scipy's
        ``minimize(callback=)``.
    u_min, u_max : None, scalar, (m,) or (m, N): control bounds at steps 0..N-1.
    z_min, z_max : None, (n,) or (n, N+1): state bounds, enforced at steps 1..N (a scalar is refused:
        it would bound every state)
        (``z0`` is given and must lie within them).  ``-inf``/``inf`` mean unbounded; the
        ground is ``z_min = [-inf, -inf, 0, -inf, -inf, -inf]``.
    method : ``"ilqr"`` (the course's algorithm, :func:`iterative_lqr`; control bounds by
        control-limited DDP, no state bounds), ``"sqp"`` (multiple shooting, Newton's method
        with a filter line search, bounds by a primal-dual interior point: :mod:`sqp`) or
        ``"auto"`` (default: ``"sqp"`` when the model declares ``second_order``, else ``"ilqr"``).
    z_init : (n, N+1), optional state guess for ``"sqp"``; default :func:`state_guess`
        (through the cost's waypoints).  ``"ilqr"`` always starts from the rollout of ``u_init``.

    Returns
    -------
    ILQRResult
        For both methods ``u`` lies inside its bounds and ``z`` is the rollout of ``u`` from
        ``z0``; ``K, k`` come from one Riccati pass around it (with the interior point's
        bound curvature for ``"sqp"``), so ``policy`` behaves the same.  A problem whose
        bounds cannot be met returns ``converged=False`` with a reason that says so.  With
        state bounds, a failed first attempt is followed by one restart from the solution with
        the control bounds alone; the attempts share ``max_iterations`` and the reason and
        ``history`` show both.

    Raises
    ------
    ValueError
        Bad ``z0``, ``u_init``, ``cost``, ``z_init``, ``max_iterations``, ``tolerance``,
        ``method``; a ``model`` that is not the cost's robot or steps another ``dt`` than the
        cost's grid; bounds of the wrong shape, a scalar state bound, NaN, ``u_min >= u_max`` or
        ``z_min >= z_max`` anywhere, ``z0`` outside the state bounds, state bounds with
        ``method="ilqr"``; no ``u_init`` for a cost without horizon or a model without
        ``u_hover``.
    TypeError
        A ``model`` that is not a model, a ``callback`` that is not callable.
    """
    if cost is None:
        if isinstance(u_init, QuadraticCost):
            raise ValueError("the second argument of solve is u_init: pass the cost by name, solve(z0, cost=cost), "
                             "or give both, solve(z0, u_init, cost)")
        raise ValueError("cost is required: solve(z0, cost=cost) or solve(z0, u_init, cost)")
    if not isinstance(cost, QuadraticCost):
        raise ValueError(f"cost must be a QuadraticCost, got {type(cost).__name__}")
    model = model_for(cost, model)
    n, m = cost.n, cost.m
    z0 = as_array(z0, "z0", (n,))
    if u_init is None:
        if cost.horizon_length is None:
            raise ValueError("u_init (m, N) is needed for a cost without a horizon (all arguments constant)")
        u_init = hover_guess(cost.horizon_length, model)
    u = as_array(u_init, "u_init", (m, "N"))
    N = u.shape[1]
    if N < 1:
        raise ValueError("u_init must have at least one step")
    cost.expanded(N)
    max_iterations = as_count(max_iterations, "max_iterations", 0)
    if not (np.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance must be a positive number, got {tolerance}")
    progress = Progress(callback, verbose)
    bounds = Bounds.of(N, n, m, u_min, u_max, z_min, z_max)
    problem = Problem(model, cost, z0, bounds, horizon_length=N)
    has_curvature = model.second_order is not None
    if method not in ("auto", "ilqr", "sqp"):
        raise ValueError(f"method must be 'auto', 'ilqr' or 'sqp', got {method!r}")
    if method == "sqp" and not has_curvature:
        raise ValueError("method 'sqp' needs a model with second_order (the dynamics' curvature)")
    if method == "auto":
        method = "sqp" if has_curvature else "ilqr"
    if method == "ilqr" and bounds.on_states:
        raise ValueError("state bounds (z_min, z_max) need method 'sqp' (or 'auto' with a model that has "
                         "second_order)")
    if method == "sqp":
        z_init = None if z_init is None else as_array(z_init, "z_init", (n, N + 1))
        result = sqp.solve(problem, u.copy(), z_init, max_iterations, tolerance, progress)
    else:
        result = iterative_lqr(problem, u.copy(), max_iterations, tolerance, progress)
    if verbose:
        print(f"stopped after {result.iterations} iterations ({result.solve_time:.3f} s): {result.reason}; "
              f"J = {result.cost:.6f} (from {result.costs[0]:.6f})")
    return result
