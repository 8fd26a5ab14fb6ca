"""The digital twin (Cosserat rods) against known mechanics and against the paper's finite-element results."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wristctl.kinematics.twin import Twin, TwinParameters, TwinSolveError


@pytest.fixture(scope="module")
def twin(cfg):
    return Twin(cfg.wrist)


def _base(n, m):
    return np.concatenate([np.zeros(3), np.eye(3).ravel(order="F"), n, m])


def test_cantilever_under_a_pure_tip_moment_is_a_circular_arc(twin):
    L, M = 10.0, 1.5  # N mm
    tip = np.asarray(twin.rod_function(_base(np.zeros(3), np.array([0.0, M, 0.0])), L)).ravel()
    rho = twin.EI / M
    ang = L / rho
    # RK4 with the default 12 steps: 3.5e-7 mm from the exact arc over 10 mm
    np.testing.assert_allclose(tip[0:3], [rho * (1 - math.cos(ang)), 0.0, rho * math.sin(ang)], atol=1e-6)
    R = tip[3:12].reshape(3, 3, order="F")
    Ry = np.array([[math.cos(ang), 0, math.sin(ang)], [0, 1, 0], [-math.sin(ang), 0, math.cos(ang)]])
    np.testing.assert_allclose(R, Ry, atol=1e-6)


def test_cantilever_under_a_small_tip_force_matches_euler_bernoulli(twin):
    L, F = 10.0, 1e-4  # N
    n = np.array([F, 0.0, 0.0])

    def tip_moment(my: float) -> float:
        return float(np.asarray(twin.rod_function(_base(n, np.array([0.0, my, 0.0])), L)).ravel()[16])

    # shoot on the base moment until the free tip carries no moment
    my = F * L
    for _ in range(5):
        e = 1e-9
        my -= tip_moment(my) / ((tip_moment(my + e) - tip_moment(my - e)) / (2 * e))
    tip = np.asarray(twin.rod_function(_base(n, np.array([0.0, my, 0.0])), L)).ravel()
    expected = F * L**3 / (3 * twin.EI)
    assert tip[0] == pytest.approx(expected, rel=2e-3)


def test_straight_at_zero(twin):
    s = twin.solve([0.0, 0.0], x0=twin.straight())
    assert s.residual == 0.0 and s.pose.theta == 0.0
    np.testing.assert_allclose(s.pose.position, [0, 0, 10.0], atol=1e-12)


@pytest.mark.parametrize("dl1, paper_deg", [(1.0, 36.9), (2.0, 66.1), (3.0, 88.4)])
def test_bending_angle_matches_table_i_of_the_paper(twin, dl1, paper_deg):
    s = twin.solve([dl1, 0.0])
    assert abs(math.degrees(s.pose.theta) - paper_deg) <= 1.5
    assert abs(s.pose.phi) < 1e-9


def test_four_wire_symmetry(twin):
    rz90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    mirror = np.diag([1.0, -1.0, 1.0])
    for q in ([1.7, 0.6], [-2.2, 1.1]):
        p = twin.solve(q).pose
        r = twin.solve([-q[1], q[0]]).pose
        np.testing.assert_allclose(r.position, rz90 @ p.position, atol=1e-8)
        m = twin.solve([q[0], -q[1]]).pose
        np.testing.assert_allclose(m.position, mirror @ p.position, atol=1e-8)


def test_continuation_converges_over_the_whole_square(cfg):
    t = Twin(cfg.wrist)
    for a in np.linspace(-3, 3, 7):
        for b in np.linspace(-3, 3, 7):
            t._last = None  # cold
            s = t.solve([a, b])
            assert s.residual < 1e-10
            assert 0.0 <= s.pose.theta < math.radians(100)


def test_warm_start_follows_small_steps(twin):
    twin.solve([1.0, 0.5])
    s = twin.solve([1.01, 0.51])
    # a step this small is followed by chord steps: the Jacobian is evaluated once at most
    assert s.residual < 1e-10 and s.evaluations <= 8 and s.jacobians <= 1


def test_a_path_is_followed_from_the_secant_prediction_with_fewer_evaluations_and_the_same_solutions(cfg, monkeypatch):
    """Along a path that turns (circles of 30 um radius in q around a point, 5 um apart: a tremor as the
    feedback samples it), each solve starts from the last solution moved along the secants of the last
    three; the solutions are those of the plain warm start, with fewer evaluations and no more Jacobians."""
    predicted, plain = Twin(cfg.wrist), Twin(cfg.wrist)
    monkeypatch.setattr(plain, "_predict", lambda q, w, last: None)
    a = np.linspace(0.0, 4 * math.pi, 150)
    path = np.stack([1.0 + 0.03 * np.cos(a), 0.5 + 0.03 * np.sin(a)], axis=1)
    counts = {"predicted": [0, 0], "plain": [0, 0]}
    for q in path:
        s, p = predicted.solve(q), plain.solve(q)
        assert s.residual < 1e-10 and p.residual < 1e-10
        np.testing.assert_allclose(s.x, p.x, atol=1e-8)
        counts["predicted"][0] += s.evaluations
        counts["predicted"][1] += s.jacobians
        counts["plain"][0] += p.evaluations
        counts["plain"][1] += p.jacobians
    print(counts)
    assert counts["predicted"][0] < 0.9 * counts["plain"][0]
    assert counts["predicted"][1] <= counts["plain"][1]
    # a change of load is another path: no prediction across it, and the solve is still right
    loaded = predicted.solve(path[-1] + 0.005, wext=np.array([0.0, 0.0, -0.05, 0.0, 0.0, 0.0]))
    cold = Twin(cfg.wrist).solve(path[-1] + 0.005, wext=np.array([0.0, 0.0, -0.05, 0.0, 0.0, 0.0]))
    assert loaded.residual < 1e-10
    np.testing.assert_allclose(loaded.x, cold.x, atol=1e-8)


def test_external_load_and_failure_is_reported_with_its_residual(cfg):
    t = Twin(cfg.wrist)
    free = t.solve([1.0, 0.0]).pose
    loaded = t.solve([1.0, 0.0], wext=np.array([0.0, 0.0, -0.05, 0.0, 0.0, 0.0])).pose  # 50 mN down on the tool
    assert loaded.position[2] < free.position[2]
    t2 = Twin(cfg.wrist, TwinParameters(max_iter=1, continuation=1))
    with pytest.raises(TwinSolveError) as e:
        t2.solve([3.0, 3.0])
    assert e.value.residual > 1e-10 and "residual" in str(e.value)


def test_the_same_q_again_is_the_same_solution_without_evaluations(twin):
    twin.forget()
    first = twin.solve([0.8, -1.2])
    again = twin.solve([0.8, -1.2])
    assert first.evaluations > 0 and again.evaluations == 0 and again.jacobians == 0
    np.testing.assert_array_equal(again.x, first.x)
    np.testing.assert_array_equal(again.pose.rotation, first.pose.rotation)
    # another load at the same q is another equilibrium: solved, not repeated
    loaded = twin.solve([0.8, -1.2], wext=np.array([0.0, 0.0, -0.05, 0.0, 0.0, 0.0]))
    assert loaded.evaluations > 0 and np.abs(loaded.pose.position - first.pose.position).max() > 1e-6
    # after forget() nothing is repeated: a cold solve finds the same equilibrium
    twin.forget()
    cold = twin.solve([0.8, -1.2])
    assert cold.evaluations > 0
    np.testing.assert_allclose(cold.x, first.x, atol=1e-8)
