"""The paper's inconstant-curvature model against MODEL.md: reference values, straightness, blend, fits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wristctl.kinematics.cli import PAPER_EQ9_V, PAPER_EQ10_K
from wristctl.kinematics.coefficients import BendingCoefficients


@pytest.mark.parametrize(
    "q, theta_deg, p",
    [((2.0, 0.0), 66.04, (5.071, 0.000, 7.803)), ((2.0, 2.0), 78.52, (3.972, 3.972, 6.872))],
)
def test_reference_values_of_model_md(inconstant, q, theta_deg, p):
    pose = inconstant.forward(q)
    assert math.degrees(pose.theta) == pytest.approx(theta_deg, abs=0.005)
    np.testing.assert_allclose(pose.position, p, atol=0.0005)


def test_straight_at_zero(inconstant):
    pose = inconstant.forward([0.0, 0.0])
    assert pose.theta == 0.0
    np.testing.assert_array_equal(pose.position, [0.0, 0.0, 10.0])
    np.testing.assert_array_equal(pose.rotation, np.eye(3))


def test_rotation_is_rz_ry_rz(inconstant):
    q = np.array([1.2, -0.4])
    pose = inconstant.forward(q)
    phi, th = pose.phi, pose.theta
    assert phi == pytest.approx(math.atan2(q[1], q[0]), abs=1e-15)

    def rz(a):
        return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])

    ry = np.array([[math.cos(th), 0, math.sin(th)], [0, 1, 0], [-math.sin(th), 0, math.cos(th)]])
    np.testing.assert_allclose(pose.rotation, rz(phi) @ ry @ rz(-phi), atol=1e-14)
    w, x, y, z = pose.quaternion
    assert w * w + x * x + y * y + z * z == pytest.approx(1.0)
    # The quaternion turns e_z into the tip direction.
    v = np.array([0.0, 0.0, 1.0])
    u = np.array([x, y, z])
    turned = v + 2 * w * np.cross(u, v) + 2 * np.cross(u, np.cross(u, v))
    np.testing.assert_allclose(turned, pose.direction, atol=1e-14)


def test_midpoint_arc_length_solved_to_1e_12(inconstant):
    rng = np.random.default_rng(7)
    for q in rng.uniform(-3, 3, (2000, 2)):
        assert abs(float(inconstant.residual_function(q))) < 1e-12


def test_theta_strictly_increasing_in_dl_c(inconstant):
    d = np.linspace(0.0, 3.0, 3001)
    for psi in np.linspace(0.0, math.pi / 4, 46):
        theta = np.asarray(inconstant.profile.theta(d.reshape(1, -1), psi)).ravel()
        assert theta[0] == 0.0
        assert np.all(np.diff(theta) > 0), f"theta not increasing at psi = {math.degrees(psi):.1f} deg"


def test_blend_is_c1_at_first_tabulated_displacement(inconstant):
    d0, eps = 0.5, 1e-7
    for psi in np.linspace(0.0, math.pi / 4, 10):
        f = lambda d: float(inconstant.profile.theta(d, psi))  # noqa: E731
        assert f(d0 - 1e-12) == pytest.approx(f(d0 + 1e-12), abs=1e-10)
        left = (f(d0) - f(d0 - eps)) / eps
        right = (f(d0 + eps) - f(d0)) / eps
        assert left == pytest.approx(right, rel=1e-5)
        # and it starts with the constant-curvature slope 1 / (r cos psi)
        assert f(1e-7) / 1e-7 == pytest.approx(1.0 / (1.5 * math.cos(psi)), rel=1e-5)


def test_blend_position_is_continuous(inconstant):
    for phi in np.linspace(0, 2 * math.pi, 13):
        u = np.array([math.cos(phi), math.sin(phi)]) / max(abs(math.cos(phi)), abs(math.sin(phi)))
        a = inconstant.forward(u * (0.5 - 1e-10)).position
        b = inconstant.forward(u * (0.5 + 1e-10)).position
        np.testing.assert_allclose(a, b, atol=1e-8)


def test_coefficients_equal_row_fits_at_tabulated_directions(cfg):
    coeffs = BendingCoefficients.from_tables(cfg.wrist.coefficients)
    d = np.linspace(0.5, 3.0, 11)
    for j, psi in enumerate(cfg.wrist.coefficients.psi):
        np.testing.assert_allclose(coeffs.v(d, psi), coeffs.v.row(j, d), rtol=1e-12)
        np.testing.assert_allclose(coeffs.k(d, psi), coeffs.k.row(j, d), rtol=1e-12)
    # mirror symmetry about psi = 0 and psi = 45 degrees
    for psi in (0.1, 0.3, 0.5):
        assert coeffs.v(1.7, psi) == pytest.approx(coeffs.v(1.7, -psi), rel=1e-14)
        assert coeffs.k(1.7, math.pi / 4 + psi) == pytest.approx(coeffs.k(1.7, math.pi / 4 - psi), rel=1e-12)


def test_row_fits_reproduce_paper_eq_9_and_10(cfg):
    coeffs = BendingCoefficients.from_tables(cfg.wrist.coefficients)
    # eq. (10): every coefficient to three significant figures
    for mine, paper in zip(coeffs.k.rows[0], PAPER_EQ10_K):
        assert float(f"{mine:.3g}") == pytest.approx(float(f"{paper:.3g}"), rel=1e-9)
    # eq. (9): the polynomial agrees to three significant figures over the tabulated range
    d = np.linspace(0.5, 3.0, 26)
    np.testing.assert_allclose(coeffs.v.row(0, d), np.polyval(PAPER_EQ9_V, d), rtol=1e-3)
    np.testing.assert_allclose(coeffs.v.rows[0], PAPER_EQ9_V, rtol=1e-2)


def test_fits_follow_the_tables(cfg):
    t = cfg.wrist.coefficients
    coeffs = BendingCoefficients.from_tables(t)
    for j in range(3):
        np.testing.assert_allclose(coeffs.v.row(j, np.array(t.dl_c)), t.v[j], atol=1.5e-3)
        np.testing.assert_allclose(coeffs.k.row(j, np.array(t.dl_c)), t.k[j], atol=0.06)
