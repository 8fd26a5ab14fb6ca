"""The wrist's kinematic model as one CasADi graph: forward kinematics, Jacobian and inverse kinematics.

`WristModel` takes a planar `Profile` (inconstant or constant curvature) and builds, once,
the full spatial model around it: the chosen wire and psi from q, the disk rotation
R = Rz(Phi) Ry(theta) Rz(-Phi), the tool point, the Jacobian by automatic differentiation,
and the inverse kinematics (the bending law theta(dl_c; psi) = theta_desired solved for
dl_c). Every function exists twice: on CasADi's virtual machine (the plain path; IK by a
CasADi Newton rootfinder) and compiled to native code (the fast path; IK by a clamped Newton
iteration unrolled into the graph). Both give the same numbers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from wristctl.config import WristConfig
from wristctl.kinematics import native
from wristctl.kinematics.coefficients import BendingCoefficients
from wristctl.kinematics.errors import KinematicsError
from wristctl.kinematics.pose import Pose, PoseArrays, direction_to_angles
from wristctl.kinematics.profiles import PROFILES, Profile

SX = ca.SX
MX = ca.MX

#: Newton steps of the unrolled IK iteration (from the constant-curvature guess it converges
#: to machine precision in four to five steps over the workspace).
IK_NEWTON_STEPS = 8
#: Points per call of the compiled bulk functions.
CHUNK = 4096
_LIMIT_TOL = 1e-9
_HALF_PI = math.pi / 2.0
#: Common-subexpression elimination: the graph repeats cos(4 psi), sin(phi) and the like.
_CSE = {"cse": True}


@dataclass(frozen=True)
class IKResult:
    """Solution of the inverse kinematics.

    Attributes
    ----------
    q : ndarray, shape (2,)
        Motor displacements (dl1, dl2) in mm, within the joint limits.
    saturated : bool
        The desired direction was beyond reach; q is at the workspace boundary along the same phi.
    residual : float
        theta(q) - theta_goal (rad), where theta_goal is the desired theta, or the boundary
        when saturated.
    theta_goal : float
        The bending angle actually solved for (rad).
    """

    q: np.ndarray
    saturated: bool
    residual: float
    theta_goal: float


@dataclass(frozen=True)
class IKArrays:
    """Solutions for N directions: q (N, 2) mm, saturated (N,) bool, residual (N,) rad, theta_goal (N,) rad."""

    q: np.ndarray
    saturated: np.ndarray
    residual: np.ndarray
    theta_goal: np.ndarray


class WristModel:
    """A kinematic model of the wrist (see the module docstring); build with `load_model`.

    Parameters
    ----------
    wrist : WristConfig
        Geometry, joint limits and coefficient tables.
    profile : Profile
        The planar model.
    fast : bool
        Use the compiled native functions (falls back to the plain path if no C compiler works).
    """

    def __init__(self, wrist: WristConfig, profile: Profile, fast: bool = True) -> None:
        self.name = profile.name
        self.config = wrist
        self.profile = profile
        self.dl_max = np.array(wrist.limits.dl_max, dtype=float)
        self._build(wrist, profile)
        self._compile(fast)

    def _compile(self, fast: bool) -> None:
        """The fast path: compile the graph's functions to native code (a subclass's graph too)."""
        self._native = None
        if fast:
            fns = [
                self.fk_function,
                self.jacobian_function,
                self.ik_function,
                self.fk_function.map(CHUNK),
                self.ik_function.map(CHUNK),
            ]
            compiled = native.compile_functions(fns, f"wristctl_{self.name}")
            if compiled is not None:
                self._native = compiled
                self._fk_native = compiled["fk"]
                self._jac_native = compiled["jacobian"]
                self._ik_native = compiled["ik"]
                self._fk_chunk = compiled[fns[3].name()]
                self._ik_chunk = compiled[fns[4].name()]

    @property
    def fast(self) -> bool:
        """True when the compiled fast path is in use."""
        return self._native is not None

    # ---------------------------------------------------------------- graph
    def _build(self, wrist: WristConfig, profile: Profile) -> None:
        h = wrist.geometry.h
        q = SX.sym("q", 2)
        d = ca.fmax(ca.fabs(q[0]), ca.fabs(q[1]))
        psi = ca.atan2(ca.fmin(ca.fabs(q[0]), ca.fabs(q[1])), d)
        phi = ca.atan2(q[1], q[0])
        theta, rho, z, residual = profile.planar(d, psi)
        rot = _rz(phi) @ _ry(theta) @ _rz(-phi)
        centre = ca.vertcat(rho * ca.cos(phi), rho * ca.sin(phi), z)
        tool = centre + h * rot[:, 2]
        out = ca.vertcat(tool, ca.reshape(rot, 9, 1), theta, phi)
        self.fk_function = ca.Function("fk", [q], [out], ["q"], ["pose"], _CSE)
        self.jacobian_function = ca.Function(
            "jacobian", [q], [ca.jacobian(ca.vertcat(tool, rot[:, 2]), q)], ["q"], ["J"], _CSE
        )
        self.residual_function = ca.Function("fk_residual", [q], [residual])

        # Inverse kinematics: the direction fixes phi and psi; the bending law gives dl_c.
        th_d, ph_d = SX.sym("theta"), SX.sym("phi")
        phm = ph_d - ca.floor(ph_d / _HALF_PI) * _HALF_PI
        psi_d = ca.fmin(phm, _HALF_PI - phm)
        cu, su = ca.cos(ph_d), ca.sin(ph_d)
        inf_norm = ca.fmax(ca.fabs(cu), ca.fabs(su))
        u1, u2 = cu / inf_norm, su / inf_norm  # q = dl_c * (u1, u2): the chosen wire has |u| = 1
        lim1, lim2 = float(self.dl_max[0]), float(self.dl_max[1])
        d_max = ca.fmin(lim1 / ca.fmax(ca.fabs(u1), 1e-300), lim2 / ca.fmax(ca.fabs(u2), 1e-300))
        theta_max = profile.theta(d_max, psi_d)
        goal = ca.fmin(th_d, theta_max)
        guess = ca.fmin(ca.fmax(goal * wrist.geometry.r * ca.cos(psi_d), 0.0), d_max)
        dd, pp = SX.sym("d"), SX.sym("psi")
        dg = ca.Function("dg", [dd, pp], [ca.jacobian(profile.theta(dd, pp), dd)])
        d_k = guess
        for _ in range(IK_NEWTON_STEPS):
            step = (profile.theta(d_k, psi_d) - goal) / dg(d_k, psi_d)
            d_k = ca.fmin(ca.fmax(d_k - step, 0.0), d_max)
        saturated = th_d > theta_max
        res = profile.theta(d_k, psi_d) - goal
        self.ik_function = ca.Function(
            "ik",
            [th_d, ph_d],
            [ca.vertcat(d_k * u1, d_k * u2, saturated, res, goal)],
            ["theta", "phi"],
            ["solution"],
            _CSE,
        )
        self.theta_max_function = ca.Function("theta_max", [ph_d], [theta_max])

        # Plain path: the same bending law through CasADi's Newton rootfinder.
        setup = ca.Function("ik_setup", [th_d, ph_d], [psi_d, goal, guess, u1, u2, saturated, d_max])
        dr, prm = SX.sym("d"), SX.sym("p", 2)
        law = ca.Function("law", [dr, prm], [profile.theta(dr, prm[0]) - prm[1]])
        solver = ca.rootfinder("bending_law", "newton", law, {"abstol": 1e-14, "max_iter": 50, "error_on_fail": False})
        mth, mph = MX.sym("theta"), MX.sym("phi")
        m_psi, m_goal, m_guess, m_u1, m_u2, m_sat, m_dmax = setup(mth, mph)
        m_d = ca.fmin(ca.fmax(solver(m_guess, ca.vertcat(m_psi, m_goal)), 0.0), m_dmax)
        m_res = law(m_d, ca.vertcat(m_psi, m_goal))
        self.ik_plain_function = ca.Function(
            "ik_plain",
            [mth, mph],
            [ca.vertcat(m_d * m_u1, m_d * m_u2, m_sat, m_res, m_goal)],
        )

    # --------------------------------------------------------- validation
    def check_q(self, q: Sequence[float] | np.ndarray) -> np.ndarray:
        """q as a float array of shape (2,); KinematicsError if non-finite, misshapen or beyond the limits."""
        try:
            a = np.asarray(q, dtype=float)
        except (TypeError, ValueError):
            raise KinematicsError(f"q must be 2 numbers (mm), got {q!r}") from None
        if a.shape != (2,):
            raise KinematicsError(f"q must have shape (2,), got shape {a.shape}: {q!r}")
        for i in range(2):
            x = float(a[i])
            if not math.isfinite(x):
                raise KinematicsError(f"q[{i}] = {x!r} is not finite")
            if abs(x) > self.dl_max[i] + _LIMIT_TOL:
                raise KinematicsError(f"q[{i}] = {x!r} mm is outside the joint limit +/-{float(self.dl_max[i])!r} mm")
        return a

    def check_q_many(self, Q: np.ndarray) -> np.ndarray:
        """Q as a C-contiguous float array of shape (N, 2); KinematicsError naming the first bad row."""
        try:
            a = np.ascontiguousarray(Q, dtype=float)
        except (TypeError, ValueError):
            raise KinematicsError("Q must be an (N, 2) array of numbers (mm)") from None
        if a.ndim != 2 or a.shape[1] != 2:
            raise KinematicsError(f"Q must have shape (N, 2), got shape {a.shape}")
        if (np.abs(a) <= self.dl_max + _LIMIT_TOL).all():  # False for NaN too
            return a
        bad = ~np.isfinite(a).all(axis=1) | (np.abs(a) > self.dl_max + _LIMIT_TOL).any(axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            raise KinematicsError(
                f"Q[{i}] = {a[i].tolist()!r} mm is not finite or outside the joint limits "
                f"+/-{self.dl_max.tolist()!r} mm"
            )
        return a

    @staticmethod
    def check_angles(theta: float, phi: float) -> tuple[float, float]:
        try:
            t, p = float(theta), float(phi)
        except (TypeError, ValueError):
            raise KinematicsError(f"theta and phi must be numbers (rad), got {theta!r}, {phi!r}") from None
        if not math.isfinite(t):
            raise KinematicsError(f"theta = {theta!r} is not finite")
        if not math.isfinite(p):
            raise KinematicsError(f"phi = {phi!r} is not finite")
        if not 0.0 <= t <= math.pi:
            raise KinematicsError(f"theta = {theta!r} rad is outside [0, pi]")
        return t, p

    # ---------------------------------------------------------- single calls
    def forward(self, q: Sequence[float] | np.ndarray) -> Pose:
        """Pose of the tool for motor displacements q = (dl1, dl2) in mm."""
        a = self.check_q(q)
        out = self._fk_native(a)[0] if self._native else np.asarray(self.fk_function(a)).ravel()
        return Pose(
            position=out[0:3].copy(),
            rotation=out[3:12].reshape(3, 3, order="F").copy(),
            theta=float(out[12]),
            phi=float(out[13]),
        )

    def jacobian(self, q: Sequence[float] | np.ndarray) -> np.ndarray:
        """d(position, direction)/dq, shape (6, 2): rows 0-2 the tool point (mm/mm), rows 3-5 the unit tip z axis (1/mm)."""
        a = self.check_q(q)
        if self._native:
            return self._jac_native(a)[0].reshape(6, 2, order="F").copy()
        return np.asarray(self.jacobian_function(a))

    def inverse(self, direction: Sequence[float] | np.ndarray) -> IKResult:
        """Motor displacements that point the tip along `direction` (a 3-vector, any positive norm)."""
        theta, phi = direction_to_angles(direction)
        return self._inverse(theta, phi)

    def inverse_angles(self, theta: float, phi: float) -> IKResult:
        """Motor displacements for bending angle theta in [0, pi] and direction phi (rad)."""
        return self._inverse(*self.check_angles(theta, phi))

    def _inverse(self, theta: float, phi: float) -> IKResult:
        if self._native:
            return _ik_result(self._ik_native(theta, phi)[0])
        return _ik_result(np.asarray(self.ik_plain_function(theta, phi)).ravel())

    def inverse_plain(self, theta: float, phi: float) -> IKResult:
        """The inverse kinematics through CasADi's rootfinder (the reference for the fast path)."""
        t, p = self.check_angles(theta, phi)
        return _ik_result(np.asarray(self.ik_plain_function(t, p)).ravel())

    def theta_max(self, phi: float | np.ndarray) -> float | np.ndarray:
        """Largest reachable bending angle (rad) in direction phi (rad), within the joint limits."""
        p = np.asarray(phi, dtype=float)
        out = np.asarray(self.theta_max_function(p.reshape(1, -1))).reshape(p.shape)
        return float(out) if out.ndim == 0 else out

    # ------------------------------------------------------------- bulk
    def forward_many(self, Q: np.ndarray) -> PoseArrays:
        """Poses of N configurations Q, shape (N, 2) mm."""
        a = self.check_q_many(Q)
        out = self._bulk(a, 14, self._fk_chunk if self._native else None, self.fk_function)
        return PoseArrays(  # views into one fresh array
            position=out[:, 0:3],
            rotation=out[:, 3:12].reshape(-1, 3, 3).transpose(0, 2, 1),
            theta=out[:, 12],
            phi=out[:, 13],
        )

    def inverse_many(self, D: np.ndarray) -> IKArrays:
        """Inverse kinematics of N directions D, shape (N, 3) (rows need not be unit)."""
        try:
            d = np.asarray(D, dtype=float)
        except (TypeError, ValueError):
            raise KinematicsError("D must be an (N, 3) array of numbers") from None
        if d.ndim != 2 or d.shape[1] != 3:
            raise KinematicsError(f"D must have shape (N, 3), got shape {d.shape}")
        rxy = np.hypot(d[:, 0], d[:, 1])
        bad = ~np.isfinite(d).all(axis=1) | ((rxy == 0) & (d[:, 2] == 0))
        if bad.any():
            i = int(np.argmax(bad))
            raise KinematicsError(f"D[{i}] = {d[i].tolist()!r} is not a finite non-zero direction")
        return self.inverse_many_angles(np.arctan2(rxy, d[:, 2]), np.arctan2(d[:, 1], d[:, 0]))

    def inverse_many_angles(self, theta: np.ndarray, phi: np.ndarray) -> IKArrays:
        """Inverse kinematics of N (theta, phi) pairs (rad), each of shape (N,)."""
        t = np.asarray(theta, dtype=float).ravel()
        p = np.asarray(phi, dtype=float).ravel()
        if t.shape != p.shape:
            raise KinematicsError(f"theta and phi must have the same length, got {t.shape} and {p.shape}")
        bad = ~(np.isfinite(t) & np.isfinite(p) & (t >= 0) & (t <= math.pi))
        if bad.any():
            i = int(np.argmax(bad))
            raise KinematicsError(
                f"theta[{i}] = {float(t[i])!r}, phi[{i}] = {float(p[i])!r}: theta must be finite in [0, pi], phi finite"
            )
        tp = np.ascontiguousarray(np.stack([t, p], axis=1))
        out = self._bulk(tp, 5, self._ik_chunk if self._native else None, self.ik_plain_function, split=True)
        return IKArrays(q=out[:, 0:2], saturated=out[:, 2] > 0.5, residual=out[:, 3], theta_goal=out[:, 4])

    def _bulk(
        self, a: np.ndarray, n_out: int, chunk_fn: native.NativeFunction | None, plain: ca.Function, split: bool = False
    ) -> np.ndarray:
        n = a.shape[0]
        if chunk_fn is None:
            f = plain.map(n) if n else None
            if f is None:
                return np.zeros((0, n_out))
            args = [a[:, 0].reshape(1, -1), a[:, 1].reshape(1, -1)] if split else [a.T]
            return np.asarray(f(*args)).T.copy()
        out = np.empty((n, n_out))
        full = n - n % CHUNK
        if split:  # two scalar inputs: each chunk needs its own contiguous rows
            cols = [np.ascontiguousarray(a[:, 0]), np.ascontiguousarray(a[:, 1])]
        for s in range(0, full, CHUNK):
            if split:
                chunk_fn.call_into([cols[0][s : s + CHUNK], cols[1][s : s + CHUNK]], [out[s : s + CHUNK]])
            else:
                chunk_fn.call_into([a[s : s + CHUNK]], [out[s : s + CHUNK]])
        if full < n:
            rest = n - full
            if split:
                res = chunk_fn(np.pad(cols[0][full:], (0, CHUNK - rest)), np.pad(cols[1][full:], (0, CHUNK - rest)))
            else:
                res = chunk_fn(np.pad(a[full:], ((0, CHUNK - rest), (0, 0))).ravel())
            out[full:] = res[0].reshape(CHUNK, n_out)[:rest]
        return out


def _ik_result(out: np.ndarray) -> IKResult:
    """An IKResult from the IK functions' output (dl1, dl2, saturated, residual, theta_goal)."""
    return IKResult(q=out[0:2].copy(), saturated=bool(out[2]), residual=float(out[3]), theta_goal=float(out[4]))


def _rz(a: SX) -> SX:
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


def _ry(a: SX) -> SX:
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))


def inconstant_model(wrist: WristConfig, fast: bool = True) -> WristModel:
    """The paper's inconstant-curvature model of `wrist`, its bending law from `wrist.coefficients`."""
    coefficients = BendingCoefficients.from_tables(wrist.coefficients)
    return WristModel(wrist, PROFILES["inconstant"](wrist.geometry, coefficients), fast=fast)


def constant_model(wrist: WristConfig, fast: bool = True) -> WristModel:
    """The constant-curvature baseline of `wrist`."""
    return WristModel(wrist, PROFILES["constant"](wrist.geometry), fast=fast)
