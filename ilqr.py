"""Iterative LQR (iLQR) and its relatives for the planar quadrotor, or any discrete model.

Problem (``N`` steps, ``n`` states, ``m`` controls)::

    minimize_u  J = sum_{n<N} (z_n - zref_n)'Q_n (z_n - zref_n) + (u_n - uref_n)'R_n (u_n - uref_n)
                    + (z_N - zref_N)'Q_N (z_N - zref_N)                       (no factor 1/2)
    subject to  z_{n+1} = F(z_n, u_n),   z_0 given,   optionally u_min <= u_n <= u_max.

Algorithm (Tassa, Erez & Todorov 2012), one iteration:

1. linearize ``F`` along the current trajectory (``A_n, B_n``) and take the
   gradient ``q, r`` and Hessian ``2Q, 2R`` of the cost;
2. one Riccati backward pass, :func:`lqr.finite_horizon_lqr`, with ``mu I``
   added to ``Quu`` (a failed Cholesky raises ``mu`` and repeats the pass);
   it returns ``du_n = K_n dz_n + k_n`` and the expected reduction
   ``-(alpha d1 + alpha^2 d2)``;
3. line search on the true nonlinear rollout with feedback,
   ``u_n = u_n + alpha k_n + K_n (z_new_n - z_n)``, ``alpha = 1, 1/2, ...``
   while ``alpha >= 0.01``; a step is accepted when the actual reduction is at
   least ``1e-4`` times the expected one.  Success lowers ``mu``, failure (or
   a rollout that overflows) raises it.

Stopping rules (``result.reason`` says which):

* ``"cost change below tolerance"``: an accepted step lowered J by less than
  ``tolerance * J`` (converged);
* ``"expected reduction below tolerance"``: the model predicts less than
  ``tolerance * J`` (the gradient vanishes; converged);
* ``"regularization above 1e10"``: no descent step could be found;
* ``"maximum iterations reached"``.

The Hessian of the dynamics is dropped (Gauss-Newton), as in the course: it
keeps ``Quu`` positive definite far from the optimum, but it leaves a slow,
linear tail (174 iterations on the flip from the hover guess).

Two methods, one problem (``method``):

* ``method="ilqr"``: the algorithm above, the course's, from the rollout of
  ``u_init``; control bounds (``u_min``, ``u_max``) as in control-limited DDP
  (Tassa, Mansard & Todorov 2014: a box QP for ``k_n`` per backward step, the
  rows of ``K_n`` of clamped controls zeroed, a clamping forward pass); no
  state bounds.
* ``method="sqp"``: multiple shooting (:mod:`sqp`): states and controls are
  all unknowns, started from states interpolated through the cost's waypoints
  (:func:`state_guess`), the dynamics equality constraints whose gaps close
  as it goes, the exact Hessian of the Lagrangian, bounds on controls and
  states by a primal-dual interior point; each iteration is one banded
  Cholesky factorization over the whole horizon (:mod:`kkt`), vectorized,
  instead of a per-step Python loop, and bounds only add its diagonal.
* ``method="auto"`` (default): ``"sqp"`` when the model provides the batch step
  and second derivatives, else ``"ilqr"``.

Why this default: on this problem the exact Hessian pays off together with
multiple shooting from a guess through the waypoints (14 iterations on the
flip where the course's iLQR needs 174), a Riccati pass written as a Python
loop costs ~10 ms at N = 1000, more than a whole banded Newton step, and the
interior point handles state bounds (the ground), which a Riccati pass cannot.
Both methods share the cost, its derivatives, the model, the result and the
gains: ``z`` is the rollout of ``u`` and ``K, k`` come from one Riccati pass of
:func:`lqr.finite_horizon_lqr` around it, so ``policy`` behaves the same.

Receding-horizon control (:mod:`mpc`: ``ilqr.mpc_controller``) and the
robustness study (:mod:`study`: ``ilqr.robustness_study``, ``ilqr.task_checks``)
live in their own modules; their names are re-exported here.

Sign convention: ``u = u_n + K_n (z - z_n)`` around the solution (``policy``).
"""
from __future__ import annotations

import time

import numpy as np

import quadrotor
from ocp import (QUADROTOR, ILQRResult, IterationRecord, Model, QuadraticApproximation, QuadraticCost,  # noqa: F401
                 _ACCEPT, _ALPHAS, _forward, _open_loop, _Problem, _Regularization, box, cost_gradient,
                 hover_guess, linear_model, plot_history, state_guess)
from sqp import interior_point
from tasks import SPEC_PATH, cost_from_spec, flip_cost, load_spec, vertical_pose_cost  # noqa: F401

# Receding-horizon control and the robustness study import this module (they call
# solve), so their names are re-exported lazily, on first access.
_LAZY = {"mpc": ("mpc_controller", "MPCController", "shift_controls", "_closed_loop_guess", "replanning_controller",
                 "reference_plan"),
         "study": ("robustness_study", "RobustnessResult", "SuccessCheck", "task_checks", "policy_factory")}


def __getattr__(name):
    import importlib

    for module, names in _LAZY.items():
        if name in names:
            return getattr(importlib.import_module(module), name)
    raise AttributeError(f"module 'ilqr' has no attribute {name!r}")


def solve(z0, u_init, cost, model=QUADROTOR, max_iterations=500, tolerance=1e-10, verbose=False,
          u_min=None, u_max=None, method="auto", z_init=None, z_min=None, z_max=None):
    """Minimize ``cost`` over the controls (see the module docstring).

    Parameters
    ----------
    z0 : (n,) initial state.
    u_init : (m, N) initial guess of the controls (e.g. :func:`hover_guess`).
    cost : QuadraticCost
    model : Model, default the quadrotor's Euler step and its exact derivatives.
    max_iterations : int, iterations (backward passes or Newton steps) at most.
    tolerance : float, relative cost change (and expected reduction) to stop at.
    verbose : bool, print one table row per iteration.
    u_min, u_max : None, scalar, (m,) or (m, N): control bounds at steps 0..N-1.
    z_min, z_max : None, scalar, (n,) or (n, N+1): state bounds, enforced at steps 1..N
        (``z0`` is given and must lie within them).  ``-inf``/``inf`` mean unbounded; the
        ground is ``z_min = [-inf, -inf, 0, -inf, -inf, -inf]``.
    method : ``"ilqr"`` (the course's algorithm; control bounds by control-limited DDP, no
        state bounds), ``"sqp"`` (multiple shooting, Newton's method with a filter line search,
        bounds by a primal-dual interior point, one banded KKT solve per step: :mod:`sqp`) or
        ``"auto"`` (default: ``"sqp"`` when the model provides ``step_batch`` and
        ``second_order``, else ``"ilqr"``).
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
        ``method``; bounds of the wrong shape, NaN, ``u_min >= u_max`` or ``z_min >= z_max``
        anywhere, ``z0`` outside the state bounds, state bounds with ``method="ilqr"``.
    """
    if not isinstance(cost, QuadraticCost):
        raise ValueError(f"cost must be a QuadraticCost, got {type(cost).__name__}")
    n, m = cost.n, cost.m
    z0 = quadrotor.as_array(z0, "z0", (n,))
    U = quadrotor.as_array(u_init, "u_init", (m, None)).T.copy()
    N = U.shape[0]
    if N < 1:
        raise ValueError("u_init must have at least one step")
    cost.expanded(N)
    max_iterations = quadrotor.as_count(max_iterations, "max_iterations", 0)
    if not (np.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance must be a positive number, got {tolerance}")
    lo, hi = box(u_min, u_max, m, N)
    z_lo, z_hi = box(z_min, z_max, n, N + 1, ("z_min", "z_max"))
    if z_lo is not None and not np.all((z_lo[0] <= z0) & (z0 <= z_hi[0])):
        raise ValueError(f"z0 = {z0} lies outside the state bounds z_min = {z_lo[0]}, z_max = {z_hi[0]}")
    sqp_ready = model.step_batch is not None and model.second_order is not None
    if method not in ("auto", "ilqr", "sqp"):
        raise ValueError(f"method must be 'auto', 'ilqr' or 'sqp', got {method!r}")
    if method == "sqp" and not sqp_ready:
        raise ValueError("method 'sqp' needs a model with step_batch and second_order")
    if method == "auto":
        method = "sqp" if sqp_ready else "ilqr"
    if method == "ilqr" and z_lo is not None:
        raise ValueError("state bounds (z_min, z_max) need method 'sqp' (or 'auto' with a model that has "
                         "step_batch and second_order)")
    started = time.perf_counter()
    problem = _Problem(z0, cost, N, model, lo, hi, tolerance, verbose, z_lo, z_hi)
    barrier = None
    if method == "sqp":
        Z = state_guess(cost, z0, N, model=model).T if z_init is None else quadrotor.as_array(z_init, "z_init", (n, N + 1)).T
        out = interior_point(problem, Z, U, max_iterations)
        if not out.converged and z_lo is not None and out.iterations < max_iterations:
            out = _restart(problem, cost, U, out, max_iterations)
        costs, history, iteration, converged, reason = out.costs, out.history, out.iterations, out.converged, out.reason
        Z, U = _open_loop(model.step, z0, out.U)
        if Z is None:
            raise ValueError("the rollout of the solution overflows")
        if lo is not None or z_lo is not None:
            barrier = (out.sigma_z, out.sigma_u, out.grad_z, out.grad_u)
        sol = None
    else:
        if lo is not None:
            U = np.clip(U, lo, hi)
        Z, U, costs, history, iteration, converged, reason, sol = _ilqr(problem, U, max_iterations)
    J = problem.total(Z, U)
    elapsed = time.perf_counter() - started
    if verbose:
        print(f"stopped after {iteration} iterations ({elapsed:.3f} s): {reason}; J = {J:.6f}")

    def gains():
        found = sol if sol is not None else problem.backward(Z, U, _Regularization(), barrier)
        if found is None:
            return np.zeros((N, m, n)), np.zeros((N, m))
        return found.K, found.k

    return ILQRResult(Z.T.copy(), U.T.copy(), gains, J, costs, iteration, converged, reason,
                      lo, hi, elapsed, history, method)


def _restart(problem, cost, U, failed, max_iterations):
    """The interior point once more, after a failed first attempt with state bounds: from the
    solution with the control bounds alone (itself from ``U`` and the state guess), which the
    interior point's bound push lifts inside the state bounds.  The attempts share the
    iteration budget; the history and the reason keep both.

    Measured: the flip stretched to N = 8000 with 0..10 N and the ground jams at the ground
    from the state guess (steps of 1e-4, "infeasible" after 19 iterations); restarted, it
    converges to IPOPT's J (91 + 37 iterations).
    """
    p = problem
    bounded_controls = _Problem(p.z0, cost, p.N, p.model, p.lo, p.hi, p.tolerance, p.verbose)
    p.row(f"restart: {failed.reason}; from the solution with the control bounds alone")
    used = failed.iterations
    first = interior_point(bounded_controls, state_guess(cost, p.z0, p.N, model=p.model).T, U,
                           max_iterations - used, offset=used)
    used += first.iterations
    Z, _ = _open_loop(p.model.step, p.z0, first.U)
    if Z is None:
        return failed
    last = interior_point(p, Z, first.U, max_iterations - used, offset=used)
    history = failed.history + first.history + last.history
    if last.reason == failed.reason:
        reason = f"{last.reason} (also after a restart from the control-bounded solution)"
    else:
        reason = f"{last.reason} (restarted from the control-bounded solution after: {failed.reason})"
    return last._replace(costs=failed.costs + first.costs + last.costs, history=history,
                         iterations=used + last.iterations, reason=reason)


def _ilqr(problem, U, max_iterations):
    """iLQR iterations from the rollout of ``U``: returns the trajectory, the history and why it stopped."""
    step, lo, hi = problem.model.step, problem.lo, problem.hi
    Z, U = _open_loop(step, problem.z0, U)
    if Z is None:
        raise ValueError("the rollout of u_init overflows: give a better initial guess")
    J = problem.total(Z, U)
    if not np.isfinite(J):
        raise ValueError("the cost of the rollout of u_init is not finite: give a better initial guess")
    costs, history = [J], []
    reg = _Regularization()
    reason, converged = "maximum iterations reached", False
    problem.row(f"{'iter':>4} {'cost':>14} {'actual':>11} {'expected':>11} {'alpha':>8} {'reg':>8}")
    problem.row(f"{0:>4} {J:14.6f}")
    sol, at_current = None, False
    iteration = 0
    while iteration < max_iterations:
        iteration += 1
        sol = problem.backward(Z, U, reg)
        at_current = True
        if sol is None:
            reason = "regularization above 1e10"
            break
        d1, d2 = sol.expected
        if problem.small(-(d1 + d2), J) and reg.mu == 0.0:
            reason, converged = "expected reduction below tolerance", True
            problem.row(f"{iteration:>4} {J:14.6f} {'-':>11} {-(d1 + d2):11.3e} {'-':>8} {reg.mu:8.1e}")
            break
        accepted = False
        for alpha in _ALPHAS:
            Zn, Un = _forward(step, problem.z0, Z, U, sol.K, sol.k, alpha, lo, hi)
            if Zn is None:
                continue
            Jn = problem.total(Zn, Un)
            expected = -(alpha * d1 + alpha**2 * d2)
            actual = J - Jn
            if actual > 0 and actual >= _ACCEPT * expected:
                accepted = True
                break
        if not accepted:
            history.append(IterationRecord(iteration, J, 0.0, -(d1 + d2), 0.0, reg.mu))
            problem.row(f"{iteration:>4} {J:14.6f} {'rejected':>11} {-(d1 + d2):11.3e} {'-':>8} {reg.mu:8.1e}")
            if not reg.increase():
                reason = "regularization above 1e10"
                break
            continue
        Z, U, J = Zn, Un, Jn
        at_current = False
        costs.append(J)
        history.append(IterationRecord(iteration, J, actual, expected, alpha, reg.mu))
        problem.row(f"{iteration:>4} {J:14.6f} {actual:11.3e} {expected:11.3e} {alpha:8.4f} {reg.mu:8.1e}")
        reg.decrease()
        if problem.small(actual, J):
            reason, converged = "cost change below tolerance", True
            break
    return Z, U, costs, history, iteration, converged, reason, (sol if at_current else None)

