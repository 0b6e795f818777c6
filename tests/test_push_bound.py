"""The bound of benchmarks/robustness.py on what any controller can do after the last push.

Oracles: the course's push schedule rebuilt from numpy's generator (the k-th
``uniform(-1, 1, 3)`` draw of ``default_rng(seed)`` follows step 100 k), and
pushes whose verdict is not close: none at all, and 5 m/s sideways (CasADi +
IPOPT: the smallest final check error reachable within 0..10 N is 16 times
its tolerance).
"""
import numpy as np
import pytest

import ilqr
import quadrotor
import study


@pytest.fixture(scope="module")
def robustness(benchmark_script):
    return benchmark_script("robustness")


@pytest.fixture(scope="module")
def final_check():
    return study.task_checks(ilqr.flip_cost())[-1]


def test_pushes_are_the_course_schedule(robustness, final_check):
    start = robustness.last_push_step(final_check)
    assert start == 901
    drawn = robustness.pushes([3, 7], start, 1000, quadrotor.model(mass=0.66))
    for seed in (3, 7):
        rng = np.random.default_rng(seed)
        expected = [rng.uniform(-1.0, 1.0, 3) for _ in range(10)][-1]
        np.testing.assert_allclose(drawn[seed][1::2], expected, atol=1e-12)
        np.testing.assert_allclose(drawn[seed][0::2], 0.0, atol=1e-12)


@pytest.mark.parametrize("push, expected", [((0.0, 0.0, 0.0), True), ((5.0, 0.0, 0.0), False)])
def test_correctable_decides_pushes_physics_settles(robustness, final_check, push, expected):
    z = final_check.target.copy()
    z[1::2] += push
    feasible, reason = robustness.correctable(ilqr.flip_cost(), final_check, z, 901, ilqr.QUADROTOR)
    assert feasible is expected
    assert reason.startswith("converged: a flight that meets the check") if expected else reason.startswith("infeasible")


def test_push_bound_counts_the_uncorrectable_seeds(robustness, final_check):
    # seeds 2 and 5 at t = 9 s: (0.39, -0.79, -0.79) can be corrected, (0.79, 0.74, -0.96) cannot
    # (CasADi + IPOPT: the smallest achievable check error is 2.5 times the tolerance)
    out = robustness.push_bound(ilqr.flip_cost(), final_check, [2, 5], ilqr.QUADROTOR, heights=(0.0,))
    assert out["heights_m"]["0"] == {"correctable_rate": 0.5, "uncorrectable_seeds": [5]}
    assert out["bound"] == 0.5 and out["best_height_m"] == 0.0 and out["push_after_step"] == 900
    scaled = out["ipopt_worst_scaled_error"]
    assert scaled is None or scaled[5] > 1.0  # CasADi is optional
