"""The bound of benchmarks/robustness.py on what any controller can do after the last push.

Oracles: the course's push schedule rebuilt from numpy's generator (the k-th
``uniform(-1, 1, 3)`` draw of ``default_rng(seed)`` follows step 100 k), and
pushes whose verdict is not close: none at all, and 5 m/s sideways (CasADi +
IPOPT: the smallest final check error reachable within 0..10 N is 16 times
its tolerance).
"""
import json

import numpy as np
import pytest

import ilqr
import quadrotor
from planar_quadrotor import study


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


def test_ipopt_confirms_the_uncorrectable_seed(robustness, final_check):
    pytest.importorskip("casadi")  # a benchmark dependency (benchmarks/requirements.txt): absent in CI
    out = robustness.push_bound(ilqr.flip_cost(), final_check, [2, 5], ilqr.QUADROTOR, heights=(0.0,))
    assert out["ipopt_worst_scaled_error"][5] > 1.0  # IPOPT cannot meet the check either


def test_merge_joins_parts_in_row_order_and_refuses_mismatches(robustness, tmp_path):
    base = {"commit": "abc", "seeds": [0, 99], "measurement_std": [0.1] * 6, "delay_steps": 1, "limits_N": [0, 10],
            "floor_m": -0.05, "date": "2026-01-01 00:00:00", "process_pool": None,
            "oracle": {"failed": 0, "unreachable": 0, "per_seed": {}},
            "row_order": ["real-time MPC", "real-time MPC, heavier plant", "real-time MPC, 2025 robot"]}
    a = dict(base, controllers={"real-time MPC, 2025 robot": {"n": 2}, "real-time MPC": {"n": 0}},
             push_bound={"model": 0.92}, oracle={"failed": 8, "unreachable": 6, "per_seed": {}})
    b = dict(base, date="2026-01-01 01:00:00", controllers={"real-time MPC, heavier plant": {"n": 1}},
             push_bound={"heavier plant": 0.85})
    paths = []
    for name, part in (("a", a), ("b", b)):
        paths.append(tmp_path / f"{name}.json")
        paths[-1].write_text(json.dumps(part))
    report = robustness.merge(paths)
    assert list(report["controllers"]) == ["real-time MPC", "real-time MPC, heavier plant", "real-time MPC, 2025 robot"]
    assert report["push_bound"] == {"model": 0.92, "heavier plant": 0.85}
    assert report["oracle"]["failed"] == 8 and report["date"] == "2026-01-01 01:00:00"
    paths[1].write_text(json.dumps(dict(b, commit="def")))
    assert robustness.merge(paths)["commit"] == "abc, def"
    # a merged report is a part again: its parts are kept, the newest row order rules
    merged = tmp_path / "merged.json"
    merged.write_text(json.dumps(robustness.merge(paths)))
    c = dict(base, date="2026-01-02 00:00:00", commit="ghi", controllers={"real-time MPC, 2024 robot": {"n": 3}},
             row_order=base["row_order"][:2] + ["real-time MPC, 2024 robot", "real-time MPC, 2025 robot"])
    (tmp_path / "c.json").write_text(json.dumps(c))
    again = robustness.merge([merged, tmp_path / "c.json"])
    assert list(again["controllers"]) == c["row_order"]
    assert [p["commit"] for p in again["parts"]] == ["abc", "def", "ghi"]
    paths[1].write_text(json.dumps(dict(b, seeds=[0, 9])))
    with pytest.raises(SystemExit, match="seeds"):
        robustness.merge(paths)
    paths[1].write_text(json.dumps(dict(b, controllers={"real-time MPC": {}})))
    with pytest.raises(SystemExit, match="two parts"):
        robustness.merge(paths)


@pytest.mark.parametrize("argv", [["--seeds", "0"], ["--first-seed", "-1"], ["--at", "1000"], ["--at", "-1"]])
def test_the_replan_benchmark_refuses_bad_arguments(benchmark_script, argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        benchmark_script("replan_reference").main(argv)
    assert exit_info.value.code == 2
    assert "--seeds >= 1, --first-seed >= 0 and 0 <= --at < 1000" in capsys.readouterr().err
