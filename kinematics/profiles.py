"""The two kinematic models in the bending plane, as CasADi expressions.

A profile maps the chosen wire's displacement dl_c (mm) and the direction psi (rad, the
angle between the bending direction and the chosen wire, in [0, pi/4]) to the bending
angle theta (rad) and the distal-disk centre (rho, z) in the bending plane (mm). The
shared model graph in `kinematics.model` turns a profile into full poses, Jacobians and
inverse kinematics. Symbols follow MODEL.md.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca

from wristctl.config import Geometry
from wristctl.kinematics.coefficients import BendingCoefficients

SX = ca.SX

#: Newton steps for the midpoint arc-length equation. From z = (l0 - dl_c)/2 the iteration is
#: monotone (L is convex and L(z) >= z); over the tabulated range of c it reaches 2e-10 mm
#: after three steps and 2e-15 mm after four (the tests check 1e-12 mm everywhere).
MIDPOINT_NEWTON_STEPS = 4

_SMALL = 1e-4


@dataclass(frozen=True)
class Profile:
    """A model in the bending plane.

    Attributes
    ----------
    name : str
        Model name ("inconstant" or "constant").
    theta : casadi.Function
        (dl_c, psi) -> theta, bending angle (rad); strictly increasing in dl_c.
    planar : casadi.Function
        (dl_c, psi) -> (theta, rho, z, residual): disk centre in the bending plane (mm) and
        the residual of any internal equation solved on the way (mm; 0 where there is none).
    """

    name: str
    theta: ca.Function
    planar: ca.Function


def _asinh_over_x(u: SX) -> SX:
    """asinh(u)/u, exact at u = 0 and accurate for small u (no 0/0 in either branch)."""
    safe = ca.if_else(ca.fabs(u) < _SMALL, 1.0, u)
    u2 = u * u
    return ca.if_else(ca.fabs(u) < _SMALL, 1.0 - u2 / 6.0 + 3.0 * u2 * u2 / 40.0, ca.asinh(safe) / safe)


def parabola_arc_length(z: SX, c: SX) -> SX:
    """Arc length of rho = c z^2 from 0 to z (MODEL.md step 5); tends to z as c -> 0."""
    u = 2.0 * c * z
    return 0.5 * z * (ca.sqrt(1.0 + u * u) + _asinh_over_x(u))


def _hermite(t: SX, f0: SX | float, m0: SX | float, f1: SX | float, m1: SX | float, width: float) -> SX:
    """Cubic Hermite on [0, width] with values f0, f1 and slopes m0, m1 at the ends; t in [0, 1]."""
    t2, t3 = t * t, t * t * t
    return (
        (2 * t3 - 3 * t2 + 1) * f0 + (t3 - 2 * t2 + t) * width * m0 + (-2 * t3 + 3 * t2) * f1 + (t3 - t2) * width * m1
    )


def disk_centre_function(geometry: Geometry) -> ca.Function:
    """(theta, c, dl_c, psi) -> (rho, z, residual): the disk centre in the bending plane for a bending
    angle theta and parabola coefficient c = 1/k^2 (MODEL.md steps 5-7); shared by the model and by
    the identification of v and k from measured poses."""
    l0, r = geometry.l0, geometry.r
    theta, c, d, psi = SX.sym("theta"), SX.sym("c"), SX.sym("dl_c"), SX.sym("psi")
    # Midpoint: arc length of the first half equals half the free length (MODEL.md step 5).
    half = (l0 - d) / 2.0
    z_m = half
    for _ in range(MIDPOINT_NEWTON_STEPS):
        u = 2.0 * c * z_m
        z_m = z_m - (parabola_arc_length(z_m, c) - half) / ca.sqrt(1.0 + u * u)
    residual = parabola_arc_length(z_m, c) - half
    rho_m = c * z_m**2

    # The wire's distal end mirrors its base about the normal line through M (step 6).
    s, co = ca.sin(theta / 2.0), ca.cos(theta / 2.0)
    proj = rho_m * s + z_m * co
    rho_e, z_e = 2.0 * proj * s, 2.0 * proj * co
    # Disk centre p = b_c + E - R b_c (step 7); in the bending plane b_c reduces to r cos psi.
    a = r * ca.cos(psi)
    rho = rho_e + a * (1.0 - ca.cos(theta))
    z = z_e + a * ca.sin(theta)
    return ca.Function("disk_centre", [theta, c, d, psi], [rho, z, residual])


def inconstant_profile(geometry: Geometry, coefficients: BendingCoefficients) -> Profile:
    """The paper's inconstant-curvature model (MODEL.md steps 3-7 and the blend below 0.5 mm).

    On [blend_below, dl_max] theta = v (l0 - dl_c)^2 / 4 and c = 1 / k^2 come from the row
    fits interpolated across psi. On [0, blend_below] both are cubic Hermite blends that
    start at zero (a straight wrist) with the constant-curvature slope dtheta/ddl_c =
    1 / (r cos psi), and the parabola coefficient c with the slope that keeps the wire's
    tangent at its midpoint equal to theta / 2 (c = theta / (2 (l0 - dl_c)) to first order),
    and meet the fits with matching value and slope: theta is C1 and, as the tests check,
    strictly increasing.
    """
    l0, r = geometry.l0, geometry.r
    d0 = coefficients.blend_below
    v, k = coefficients.v, coefficients.k
    dv, dk = v.derivative(), k.derivative()
    d = SX.sym("dl_c")
    psi = SX.sym("psi")

    def fitted(x: SX) -> tuple[SX, SX, SX, SX]:
        vx, kx = v(x, psi, ca.cos), k(x, psi, ca.cos)
        dvx, dkx = dv(x, psi, ca.cos), dk(x, psi, ca.cos)
        theta = vx * (l0 - x) ** 2 / 4.0
        dtheta = dvx * (l0 - x) ** 2 / 4.0 - vx * (l0 - x) / 2.0
        c = 1.0 / kx**2
        dc = -2.0 * dkx / kx**3
        return theta, dtheta, c, dc

    theta_fit, _, c_fit, _ = fitted(d)
    theta_0, dtheta_0, c_0, dc_0 = fitted(SX(d0))
    slope_cc = 1.0 / (r * ca.cos(psi))
    t = d / d0
    theta_blend = _hermite(t, 0.0, slope_cc, theta_0, dtheta_0, d0)
    c_blend = _hermite(t, 0.0, slope_cc / (2.0 * l0), c_0, dc_0, d0)
    theta = ca.if_else(d < d0, theta_blend, theta_fit)
    c = ca.if_else(d < d0, c_blend, c_fit)

    rho, z, residual = disk_centre_function(geometry)(theta, c, d, psi)
    return Profile(
        name="inconstant",
        theta=ca.Function("theta", [d, psi], [theta]),
        planar=ca.Function("planar", [d, psi], [theta, rho, z, residual]),
    )


def constant_profile(geometry: Geometry) -> Profile:
    """The constant-curvature baseline: theta = |q| / r, the backbone an arc of length l0."""
    l0, r = geometry.l0, geometry.r
    d = SX.sym("dl_c")
    psi = SX.sym("psi")
    theta = d / (r * ca.cos(psi))
    small = ca.fabs(theta) < _SMALL
    safe = ca.if_else(small, 1.0, theta)
    th2 = theta * theta
    sinc = ca.if_else(small, 1.0 - th2 / 6.0 + th2 * th2 / 120.0, ca.sin(safe) / safe)
    # (1 - cos theta) / theta written as 2 sin^2(theta/2) / theta: no cancellation at small theta
    cosc = ca.if_else(small, theta / 2.0 - theta * th2 / 24.0, 2.0 * ca.sin(safe / 2.0) ** 2 / safe)
    return Profile(
        name="constant",
        theta=ca.Function("theta", [d, psi], [theta]),
        planar=ca.Function("planar", [d, psi], [theta, l0 * cosc, l0 * sinc, SX(0.0)]),
    )


PROFILES: dict[str, Callable[..., Profile]] = {
    "inconstant": inconstant_profile,
    "constant": constant_profile,
}
