"""The constant-curvature baseline against its closed form (MODEL.md)."""

from __future__ import annotations

import math

import numpy as np


def test_constant_curvature_closed_form(constant):
    r, l0 = 1.5, 10.0
    for q in np.random.default_rng(9).uniform(-3, 3, (500, 2)):
        pose = constant.forward(q)
        theta = math.hypot(q[0], q[1]) / r
        phi = math.atan2(q[1], q[0])
        p = (l0 / theta) * np.array(
            [(1 - math.cos(theta)) * math.cos(phi), (1 - math.cos(theta)) * math.sin(phi), math.sin(theta)]
        )
        assert abs(pose.theta - theta) < 1e-13
        np.testing.assert_allclose(pose.position, p, atol=1e-12)
        res = constant.inverse(pose.direction)
        np.testing.assert_allclose(res.q, [r * theta * math.cos(phi), r * theta * math.sin(phi)], atol=1e-12)


def test_constant_curvature_small_angles_are_exact(constant):
    for d in (0.0, 1e-12, 1e-8, 1e-5, 1.4e-4, 1.6e-4):
        pose = constant.forward([d, 0.0])
        theta = d / 1.5
        expected_x = 10.0 * (theta / 2 - theta**3 / 24)
        assert abs(pose.position[0] - expected_x) < 1e-15
        assert abs(pose.position[2] - 10.0 * (1 - theta**2 / 6)) < 1e-14


def test_theta_max_of_constant_model_is_the_square(constant):
    for phi in np.linspace(0, 2 * math.pi, 25):
        expected = 3.0 / (1.5 * max(abs(math.cos(phi)), abs(math.sin(phi))))
        assert abs(float(constant.theta_max(phi)) - expected) < 1e-12
