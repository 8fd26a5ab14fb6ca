"""Every twin solve is bounded in evaluations (and, on request, in time), whatever the input."""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest

from wristctl.kinematics.twin import Twin, TwinParameters, TwinSolveError

CORNERS = [(a, b) for a in (-3.0, 0.0, 3.0) for b in (-3.0, 0.0, 3.0)]


@pytest.fixture(scope="module")
def twin(cfg):
    return Twin(cfg.wrist)


def test_jumps_between_corners_converge_within_the_bound(twin):
    worst = 0
    for a, b in itertools.product(CORNERS, CORNERS):
        twin.forget()
        twin.solve(a)
        s = twin.solve(b)  # warm, from the last solution, or from the straight pose
        assert s.residual < 1e-10
        worst = max(worst, s.evaluations)
    # measured: 88 at most; the bound (1000) is an order of magnitude above what converges
    assert worst <= twin.params.max_evals // 5


def test_continuation_from_the_last_solution_finds_the_same_equilibrium(twin):
    rng = np.random.default_rng(3)
    for _ in range(12):
        q0 = rng.uniform(-3, 3, 2)
        q1 = np.clip(q0 + rng.uniform(-1.5, 1.5, 2), -3, 3)
        twin.forget()
        twin.solve(q0)
        along = twin.solve(q1)
        twin.forget()
        cold = twin.solve(q1)
        assert np.abs(along.x - cold.x).max() < 1e-8
        np.testing.assert_allclose(along.pose.position, cold.pose.position, atol=1e-9)


def test_a_spent_evaluation_budget_fails_and_says_so(cfg):
    t = Twin(cfg.wrist, TwinParameters(max_evals=6))
    with pytest.raises(TwinSolveError) as e:
        t.solve([3.0, -3.0])
    assert "gave up" in str(e.value) and "6 evaluations" in str(e.value)
    assert np.isfinite(e.value.residual) and e.value.residual > 1e-10
    # a failed solve leaves no warm start behind: the next one with room to spare converges
    assert t._last is None
    assert Twin(cfg.wrist).solve([3.0, -3.0]).residual < 1e-10


def test_a_time_budget_bounds_a_cold_solve(twin):
    twin.forget()
    t0 = time.perf_counter()
    with pytest.raises(TwinSolveError) as e:
        twin.solve([2.0, 1.0], time_budget_s=0.002)
    elapsed = time.perf_counter() - t0
    assert "gave up" in str(e.value) and "0.002 s" in str(e.value)
    assert elapsed < 0.5  # one evaluation past the deadline at most (a loaded machine may stretch it)


def test_without_a_time_budget_results_do_not_depend_on_time(twin):
    assert twin.params.time_budget_s is None
    twin.forget()
    s = twin.solve([-3.0, 3.0])
    assert s.residual < 1e-10 and 0 < s.evaluations <= twin.params.max_evals
