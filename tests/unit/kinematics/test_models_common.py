"""Properties both models must have: round trips, Jacobian, continuity, symmetry, saturation, fast = plain."""

from __future__ import annotations

import math

import numpy as np
import pytest

MODELS = ["inconstant", "constant", "fitted"]


@pytest.fixture(params=MODELS)
def model(request):
    return request.getfixturevalue(request.param)


def _random_q(n: int, seed: int) -> np.ndarray:
    """Uniform over the square, plus points on both sides of every 45-degree wire swap."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-3.0, 3.0, (n, 2))
    d = rng.uniform(0.01, 3.0, n // 4)
    eps = rng.choice([-1e-9, -1e-6, 1e-6, 1e-9], n // 4)
    signs = rng.choice([-1.0, 1.0], (n // 4, 2))
    near = np.stack([d, np.clip(d + eps, 0, 3)], axis=1) * signs
    swap = rng.random(n // 4) < 0.5
    near[swap] = near[swap][:, ::-1]
    return np.concatenate([q, near])


def test_round_trip_fk_ik_fk(model):
    Q = _random_q(10_000, seed=1)
    assert {(a > 0, b > 0) for a, b in Q} == {(True, True), (True, False), (False, True), (False, False)}
    P = model.forward_many(Q)
    R = model.inverse_many(P.rotation[:, :, 2])
    assert not R.saturated.any()
    np.testing.assert_allclose(R.q, Q, atol=1e-9)
    P2 = model.forward_many(R.q)
    cosang = np.clip(np.einsum("ij,ij->i", P.rotation[:, :, 2], P2.rotation[:, :, 2]), -1, 1)
    assert (
        np.max(np.arccos(cosang)) < 1e-9
        or np.max(np.linalg.norm(P.rotation[:, :, 2] - P2.rotation[:, :, 2], axis=1)) < 1e-9
    )
    assert np.max(np.abs(P.theta - P2.theta)) < 1e-9


def test_round_trip_single_calls(model):
    for q in _random_q(200, seed=2):
        pose = model.forward(q)
        res = model.inverse(pose.direction)
        assert not res.saturated
        assert abs(res.residual) < 1e-12
        np.testing.assert_allclose(res.q, q, atol=1e-9)


def test_fast_path_equals_plain_path(cfg, model):
    from wristctl.kinematics import load_model

    plain = load_model(cfg.wrist, model.name, fast=False)
    assert model.fast and not plain.fast
    Q = _random_q(2000, seed=3)
    a, b = model.forward_many(Q), plain.forward_many(Q)
    np.testing.assert_allclose(a.position, b.position, atol=1e-13)
    np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-13)
    for q in Q[:50]:
        np.testing.assert_allclose(model.forward(q).position, plain.forward(q).position, atol=1e-13)
        np.testing.assert_allclose(model.jacobian(q), plain.jacobian(q), atol=1e-12)
    rng = np.random.default_rng(4)
    theta, phi = rng.uniform(0, 2.0, 500), rng.uniform(-4, 4, 500)
    fast_ik = model.inverse_many_angles(theta, phi)
    plain_ik = plain.inverse_many_angles(theta, phi)  # CasADi's Newton rootfinder
    np.testing.assert_allclose(fast_ik.q, plain_ik.q, atol=1e-12)
    np.testing.assert_array_equal(fast_ik.saturated, plain_ik.saturated)
    for t, p in zip(theta[:20], phi[:20]):
        np.testing.assert_allclose(model.inverse_angles(t, p).q, model.inverse_plain(t, p).q, atol=1e-12)


def test_jacobian_against_finite_differences(model):
    rng = np.random.default_rng(5)
    h = 1e-6
    for q in rng.uniform(-2.9, 2.9, (300, 2)):
        if abs(abs(q[0]) - abs(q[1])) < 1e-3 or min(abs(q)) < 1e-3:
            continue  # kinks of max(|dl1|, |dl2|): tested for continuity, not differentiated across
        J = model.jacobian(q)
        for j in range(2):
            dq = np.zeros(2)
            dq[j] = h
            a, b = model.forward(q + dq), model.forward(q - dq)
            fd = np.concatenate([a.position - b.position, a.direction - b.direction]) / (2 * h)
            np.testing.assert_allclose(J[:, j], fd, atol=2e-6 * max(1.0, np.abs(fd).max()))


@pytest.mark.parametrize("phi_deg", [0.0, 45.0, 90.0, 135.0, 180.0, -45.0, -90.0])
def test_continuity_across_direction(model, phi_deg):
    for d in (0.3, 0.5, 1.0, 2.0, 2.9):
        poses = []
        for dphi in (-1e-9, 1e-9):
            phi = math.radians(phi_deg) + dphi
            u = np.array([math.cos(phi), math.sin(phi)]) / max(abs(math.cos(phi)), abs(math.sin(phi)))
            poses.append(model.forward(u * d))
        np.testing.assert_allclose(poses[0].position, poses[1].position, atol=1e-7)
        np.testing.assert_allclose(poses[0].rotation, poses[1].rotation, atol=1e-7)


def test_four_wire_symmetry(model):
    rz90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    mirror = np.diag([1.0, -1.0, 1.0])
    for q in np.random.default_rng(6).uniform(-3, 3, (200, 2)):
        p = model.forward(q)
        # the pull of wire i passes to wire i+1: q -> (-dl2, dl1)
        r = model.forward([-q[1], q[0]])
        np.testing.assert_allclose(r.position, rz90 @ p.position, atol=1e-12)
        np.testing.assert_allclose(r.rotation, rz90 @ p.rotation @ rz90.T, atol=1e-12)
        m = model.forward([q[0], -q[1]])
        np.testing.assert_allclose(m.position, mirror @ p.position, atol=1e-12)
        np.testing.assert_allclose(m.rotation, mirror @ p.rotation @ mirror, atol=1e-12)


def test_saturation_along_the_same_phi(model):
    for phi in np.linspace(-math.pi, math.pi, 37):
        tmax = float(model.theta_max(phi))
        inside = model.inverse_angles(0.999 * tmax, phi)
        assert not inside.saturated
        res = model.inverse_angles(min(tmax + 0.2, math.pi), phi)
        assert res.saturated
        assert res.theta_goal == pytest.approx(tmax, abs=1e-12)
        assert np.max(np.abs(res.q) / model.dl_max) == pytest.approx(1.0, abs=1e-12)
        pose = model.forward(res.q)
        assert pose.theta == pytest.approx(tmax, abs=1e-9)
        # the same bending direction
        assert math.cos(pose.phi - phi) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize(
    "q, match",
    [
        ([math.nan, 0.0], r"q\[0\] = nan is not finite"),
        ([0.0, math.inf], r"q\[1\] = inf is not finite"),
        ([3.5, 0.0], r"q\[0\] = 3.5 mm is outside the joint limit \+/-3.0 mm"),
        ([0.0, -3.01], r"q\[1\] = -3.01 mm is outside"),
        ([1.0, 2.0, 3.0], r"shape \(2,\)"),
        ("ab", r"q must be 2 numbers"),
    ],
)
def test_bad_q_raises_naming_the_value(model, q, match):
    from wristctl.kinematics import KinematicsError

    with pytest.raises(KinematicsError, match=match):
        model.forward(q)
    with pytest.raises(KinematicsError):
        model.jacobian(q)


def test_bad_directions_raise(model):
    from wristctl.kinematics import KinematicsError

    with pytest.raises(KinematicsError, match="non-zero"):
        model.inverse([0.0, 0.0, 0.0])
    with pytest.raises(KinematicsError, match="finite"):
        model.inverse([math.nan, 0.0, 1.0])
    with pytest.raises(KinematicsError, match="3 numbers"):
        model.inverse([1.0, 0.0])
    with pytest.raises(KinematicsError, match=r"theta = 4.0 rad is outside"):
        model.inverse_angles(4.0, 0.0)
    with pytest.raises(KinematicsError, match="phi = inf"):
        model.inverse_angles(0.5, math.inf)
    with pytest.raises(KinematicsError, match=r"Q\[1\]"):
        model.forward_many(np.array([[0.0, 0.0], [4.0, 0.0]]))
    with pytest.raises(KinematicsError, match=r"D\[0\]"):
        model.inverse_many(np.array([[0.0, 0.0, 0.0]]))
    with pytest.raises(KinematicsError, match=r"shape \(N, 2\)"):
        model.forward_many(np.zeros((3, 3)))


def test_bulk_equals_single_and_handles_partial_chunks(model):
    Q = _random_q(5000, seed=8)[:4100]  # one full chunk and a partial one
    P = model.forward_many(Q)
    for i in (0, 4095, 4096, 4099):
        np.testing.assert_array_equal(P.position[i], model.forward(Q[i]).position)
    assert model.forward_many(np.zeros((0, 2))).position.shape == (0, 3)
