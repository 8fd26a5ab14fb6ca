"""A digital twin of the wrist: static Cosserat (Kirchhoff) rods for the four NiTi wires, joined by the
rigid distal disk, standing in for the paper's finite-element reference. Pure: no zenoh, no hardware.

Each wire i is clamped upright in its base hole b_i and runs, with free length l0 - dl_i, to its hole
in the distal disk, where it is rigidly fixed. Along each rod (arc length s, no distributed load):
p' = R v with v = e3 + S^-1 R^T n, R' = R [u]x with u = K^-1 R^T m, n' = 0, m' = -p' x n,
K = diag(EI, EI, GJ), S = diag(GA, GA, EA).
Unknowns (30): the base force and moment of each wire (scaled by EI / l0^2 and EI / l0) and the
disk pose (centre and rotation vector). Residuals (30): each wire's end meets its disk hole in
position and orientation (24), and the disk is in equilibrium under the wires and an optional
external force and moment on the tool (6). RK4 integrates each rod (one step function applied
N times); Newton's method on the exact CasADi Jacobian, compiled to native code, solves the
system, warm-started from the previous solution moved along the secants of the last three (the
path the wrist is on); farther from it, by continuation along the
segment from the previous solution (the same equilibrium branch), else from the straight pose.
Every solve is bounded, whatever the input: at most `max_evals` evaluations of the equations and,
when one is set, `time_budget_s` of wall time. A failed solve raises `TwinSolveError` with its residual; it is
never returned as a pose. Without external load the shape does not depend on E (the forces scale
with it).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from wristctl.config import WristConfig
from wristctl.kinematics import native
from wristctl.kinematics.errors import KinematicsError
from wristctl.kinematics.pose import Pose, direction_to_angles

SX = ca.SX
MX = ca.MX

#: A warm start is taken from the previous solution only within this distance in q (mm); beyond it,
#: Newton may land on another equilibrium branch, so the solve continues from the straight pose.
WARM_RADIUS = 0.3
#: How many times at least a chord step (the last Jacobian reused) must shrink the residual to be kept.
CHORD_CONTRACTION = 4.0
#: `Twin._predict` estimates dx/dq from two steps in q when the sine of the angle between them is above this.
SECANT_SIN = 0.1


class TwinSolveError(KinematicsError):
    """The twin's equations could not be solved; `residual` is the norm reached."""

    def __init__(self, message: str, residual: float) -> None:
        super().__init__(message)
        self.residual = residual


@dataclass(frozen=True)
class TwinParameters:
    """Material and numerics of the twin: E (N/mm^2, 60 GPa), Poisson's ratio, RK4 steps per rod,
    Newton tolerance on the scaled residual, iterations of one Newton run, continuation steps for a
    cold solve, and the bound of one whole solve: evaluations of the equations (with their Jacobian;
    about 0.2 ms each when compiled), and wall time (None: evaluations only, so that offline results
    do not depend on the machine's load; `solve` may set one per call)."""

    E: float = 60000.0
    poisson: float = 0.3
    steps: int = 12
    tol: float = 1e-10
    max_iter: int = 25
    continuation: int = 12
    max_evals: int = 1000
    time_budget_s: float | None = None


class _OverBudget(Exception):
    pass


class _Budget:
    """What one solve may still spend; `charge` raises `_OverBudget` once it is spent."""

    def __init__(self, evals: int, seconds: float | None) -> None:
        self.max_evals = evals
        self.evals = 0
        self.start = time.perf_counter()
        self.deadline = None if seconds is None else self.start + seconds
        self.residual = math.inf  # the last residual norm reached
        self.jacobians = 0  # how many of the evaluations included the Jacobian

    def charge(self, jacobian: bool = False) -> None:
        if self.evals >= self.max_evals or (self.deadline is not None and time.perf_counter() > self.deadline):
            raise _OverBudget
        self.evals += 1
        self.jacobians += jacobian

    def elapsed_ms(self) -> float:
        return (time.perf_counter() - self.start) * 1e3


@dataclass(frozen=True)
class TwinSolution:
    """A solved configuration: pose of the tool, the 30 unknowns, the residual norm, the iterations
    (Newton and chord steps), the evaluations of the equations the solve spent and how many of them
    included the Jacobian (the costly part)."""

    pose: Pose
    x: np.ndarray
    residual: float
    iterations: int
    evaluations: int = 0
    jacobians: int = 0


def _norm(r: np.ndarray) -> float:
    """The 2-norm of a vector, as np.linalg.norm computes it, without its overhead (a solve takes several)."""
    return math.sqrt(float(r @ r))


def _hat(v: SX) -> SX:
    return ca.vertcat(ca.horzcat(0, -v[2], v[1]), ca.horzcat(v[2], 0, -v[0]), ca.horzcat(-v[1], v[0], 0))


def _rodrigues(w: SX) -> SX:
    """Rotation matrix of rotation vector w (exact at w = 0)."""
    th2 = ca.dot(w, w)
    th = ca.sqrt(th2 + 1e-300)
    small = th2 < 1e-12
    a = ca.if_else(small, 1 - th2 / 6, ca.sin(th) / th)
    b = ca.if_else(small, 0.5 - th2 / 24, (1 - ca.cos(th)) / (th2 + 1e-300))
    W = _hat(w)
    return SX.eye(3) + a * W + b * (W @ W)


class Twin:
    """The four-rod wrist (see the module docstring); `forward(q)` gives the pose of the tool."""

    name = "twin"

    def __init__(self, wrist: WristConfig, params: TwinParameters = TwinParameters(), fast: bool = True) -> None:
        self.config = wrist
        self.params = params
        g = wrist.geometry
        self.l0, self.r, self.h = g.l0, g.r, g.h
        self.dl_max = np.array(wrist.limits.dl_max, dtype=float)
        d = g.wire_diameter
        I = math.pi * d**4 / 64.0  # noqa: E741  (the second moment of area, as in the equations)
        self.EI = params.E * I
        G = params.E / (2 * (1 + params.poisson))
        self.GJ = G * 2 * I
        area = math.pi * d**2 / 4.0
        # extension and shear: stiff, but they make the axial forces determinate (with inextensible
        # rods the straight wrist admits any self-balanced pattern of axial forces)
        self.EA = params.E * area
        self.GA = G * area
        self.n_scale = self.EI / self.l0**2
        self.m_scale = self.EI / self.l0
        self.holes = [np.array([self.r * math.cos(a), self.r * math.sin(a), 0.0]) for a in g.wire_angles]
        self._build()
        self._native = None
        self._native_residual = None
        if fast:
            # the twin's equations take up to 0.2 ms: the lock is released, for the loop beside its tracker thread
            compiled = native.compile_functions(
                [self.newton_function, self.residual_function], "wristctl_twin", hold_lock=False
            )
            if compiled is not None:
                self._native = compiled["twin_newton"]
                self._native_residual = compiled["twin_residual"]
        #: (q, wext, x, solution) of the last solve that converged
        self._last: tuple[np.ndarray, np.ndarray, np.ndarray, TwinSolution] | None = None
        #: (q, x) of the solutions before the last one, at the last one's load (newest last; see `_predict`)
        self._before: list[tuple[np.ndarray, np.ndarray]] = []
        self._chord: np.ndarray | None = None  # the inverse of the last Jacobian evaluated (see `newton`)

    # ------------------------------------------------------------ equations
    def _build(self) -> None:
        N = self.params.steps
        y = SX.sym("y", 18)
        hs = SX.sym("h")
        kinv = ca.diag(ca.vertcat(1 / self.EI, 1 / self.EI, 1 / self.GJ))
        sinv = ca.diag(ca.vertcat(1 / self.GA, 1 / self.GA, 1 / self.EA))

        def f(yy: SX) -> SX:
            R = ca.reshape(yy[3:12], 3, 3)
            n, m = yy[12:15], yy[15:18]
            u = kinv @ (R.T @ m)
            v = ca.vertcat(0, 0, 1) + sinv @ (R.T @ n)
            pdot = R @ v
            Rdot = R @ _hat(u)
            return ca.vertcat(pdot, ca.reshape(Rdot, 9, 1), SX.zeros(3), -ca.cross(pdot, n))

        k1 = f(y)
        k2 = f(y + hs / 2 * k1)
        k3 = f(y + hs / 2 * k2)
        k4 = f(y + hs * k3)
        step = ca.Function("rk4_step", [y, hs], [y + hs / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
        y0, Ls = MX.sym("y0", 18), MX.sym("L")
        yk = y0
        for _ in range(N):
            yk = step(yk, Ls / N)
        #: One rod from its base state (p, R column-major, n, m) over length L (mm): its tip state.
        self.rod_function = ca.Function("rod", [y0, Ls], [yk])

        x = MX.sym("x", 30)
        q = MX.sym("q", 2)
        wext = MX.sym("wext", 6)  # external force (N) and moment (N mm) on the tool, base frame
        P = x[24:27]
        w = x[27:30]
        ws = SX.sym("w", 3)
        rot = ca.Function("rot", [ws], [_rodrigues(ws)])
        Rd = rot(w)
        dl = [q[0], q[1], -q[0], -q[1]]
        res = []
        F_tot = MX.zeros(3)
        M_tot = MX.zeros(3)
        shapes = []
        for i in range(4):
            L = self.l0 - dl[i]
            n0 = x[6 * i : 6 * i + 3] * self.n_scale
            m0 = x[6 * i + 3 : 6 * i + 6] * self.m_scale
            yk = ca.vertcat(MX(self.holes[i]), ca.reshape(MX.eye(3), 9, 1), n0, m0)
            h = L / N
            pts = [yk[0:3]]
            for _ in range(N):
                yk = step(yk, h)
                pts.append(yk[0:3])
            shapes.append(ca.horzcat(*pts))
            pL, RL, nL, mL = yk[0:3], ca.reshape(yk[3:12], 3, 3), yk[12:15], yk[15:18]
            hole = P + Rd @ MX(self.holes[i])
            res.append((pL - hole) / self.l0)
            E = Rd.T @ RL
            res.append(0.5 * ca.vertcat(E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]))
            # the rod pulls on the disk with -n(L) and -m(L) (n, m: what the distal side exerts on the rod)
            F_tot = F_tot - nL
            M_tot = M_tot - mL - ca.cross(pL - P, nL)
        tool = P + Rd[:, 2] * self.h
        F_tot = F_tot + wext[0:3]
        M_tot = M_tot + wext[3:6] + ca.cross(tool - P, wext[0:3])
        res.append(F_tot / self.n_scale)
        res.append(M_tot / self.m_scale)
        r = ca.vertcat(*res)
        J = ca.jacobian(r, x)
        pose = ca.vertcat(tool, ca.reshape(Rd, 9, 1))
        self.newton_function = ca.Function("twin_newton", [x, q, wext], [r, ca.densify(J), pose])
        #: The residual and the pose without the Jacobian (a fifteenth of the cost): the steps that reuse one.
        self.residual_function = ca.Function("twin_residual", [x, q, wext], [r, pose])
        self.shape_function = ca.Function(
            "twin_shape", [x, q], [ca.vertcat(*[ca.reshape(s, 3 * (N + 1), 1) for s in shapes])]
        )

    def _eval(self, x: np.ndarray, q: np.ndarray, wext: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._native is not None:
            r, J, pose = self._native(x, q, wext)
            return r.copy(), J.reshape(30, 30, order="F").copy(), pose.copy()
        r, J, pose = self.newton_function(x, q, wext)
        return np.asarray(r).ravel(), np.asarray(J), np.asarray(pose).ravel()

    def _residual(self, x: np.ndarray, q: np.ndarray, wext: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._native_residual is not None:
            r, pose = self._native_residual(x, q, wext)
            return r.copy(), pose.copy()
        r, pose = self.residual_function(x, q, wext)
        return np.asarray(r).ravel(), np.asarray(pose).ravel()

    @property
    def fast(self) -> bool:
        return self._native is not None

    def straight(self) -> np.ndarray:
        """The unknowns of the straight wrist (q = 0, no load): no forces, disk at height l0."""
        x = np.zeros(30)
        x[26] = self.l0
        return x

    # ---------------------------------------------------------------- solve
    def newton(
        self, q: np.ndarray, x0: np.ndarray, wext: np.ndarray | None = None, budget: _Budget | None = None
    ) -> tuple[np.ndarray, float, int, np.ndarray]:
        """Newton's method with backtracking from x0; returns (x, |r|, iterations, pose at x) (not
        checked; the pose is the tool's position and rotation, column-major, as `residual_function`'s).
        With a `budget`, every evaluation is charged to it (`_OverBudget` once it is spent).

        The Jacobian is evaluated only when it is needed: a step is first tried with the inverse of
        the last one evaluated (a chord step, the residual alone evaluated: a fifteenth of the cost),
        and a step that neither shrinks the residual `CHORD_CONTRACTION` times nor meets the
        tolerance is taken again with the Jacobian at the present point (a Newton step, with
        backtracking). Near a warm start the chord steps converge about as fast as Newton's; far
        from it every step is Newton's. The solution is the same either way: each step is judged by
        the residual itself."""
        w = np.zeros(6) if wext is None else np.asarray(wext, dtype=float)
        charge = budget.charge if budget is not None else (lambda jacobian=False: None)
        tol = self.params.tol
        x = x0.copy()
        charge()
        r, pose = self._residual(x, q, w)
        norm = _norm(r)
        fresh = False  # whether the chord is the inverse Jacobian at x itself
        if budget is not None:
            budget.residual = norm
        for it in range(1, self.params.max_iter + 1):
            if norm < tol:
                return x, norm, it - 1, pose
            if self._chord is not None and not fresh:
                xn = x - self._chord @ r
                charge()
                rn, pn = self._residual(xn, q, w)
                nn = _norm(rn)
                if math.isfinite(nn) and (nn * CHORD_CONTRACTION <= norm or nn < tol):
                    x, r, norm, pose = xn, rn, nn, pn
                    if budget is not None:
                        budget.residual = norm
                    continue
            charge(jacobian=True)
            r, J, pose = self._eval(x, q, w)
            try:
                self._chord = np.linalg.inv(J)
                dx = -(self._chord @ r)
            except np.linalg.LinAlgError:
                self._chord = None
                return x, norm, it, pose
            if not (np.isfinite(dx).all() and np.isfinite(self._chord).all()):
                self._chord = None
                return x, norm, it, pose
            fresh = True
            t = 1.0
            while t > 1e-4:
                xn = x + t * dx
                charge()
                rn, pn = self._residual(xn, q, w)
                nn = _norm(rn)
                if math.isfinite(nn) and nn < norm:
                    break
                t *= 0.5
            else:
                return x, norm, it, pose
            x, r, norm, pose, fresh = xn, rn, nn, pn, False
            if budget is not None:
                budget.residual = norm
        return x, norm, self.params.max_iter, pose

    def forget(self) -> None:
        """Drop the warm start: the next solve starts from the straight pose."""
        self._last = None
        self._before = []
        self._chord = None

    def solve(
        self,
        q: Sequence[float] | np.ndarray,
        wext: Sequence[float] | np.ndarray | None = None,
        x0: np.ndarray | None = None,
        time_budget_s: float | None = None,
    ) -> TwinSolution:
        """Solve at q (mm): warm from x0 (or the last solution nearby), else by continuation from the
        last solution or from the straight pose; bounded by `max_evals` evaluations and by
        `time_budget_s` seconds (this call's, else the parameters'), beyond which it raises
        `TwinSolveError` saying so."""
        qa = np.asarray(q, dtype=float)
        if qa.shape != (2,) or not np.all(np.isfinite(qa)):
            raise KinematicsError(f"q must be 2 finite numbers (mm), got {q!r}")
        for i in range(2):
            if abs(qa[i]) > self.dl_max[i] + 1e-9:
                raise KinematicsError(
                    f"q[{i}] = {float(qa[i])!r} mm is outside the joint limit +/-{float(self.dl_max[i])!r} mm"
                )
        w = np.zeros(6) if wext is None else np.asarray(wext, dtype=float)
        if w.shape != (6,) or not np.all(np.isfinite(w)):
            raise KinematicsError(f"wext must be 6 finite numbers (N, N mm), got {wext!r}")
        seconds = self.params.time_budget_s if time_budget_s is None else time_budget_s
        budget = _Budget(self.params.max_evals, seconds)
        try:
            return self._solve(qa, w, x0, budget)
        except _OverBudget:
            raise TwinSolveError(
                f"twin: gave up at q = {qa.tolist()} after {budget.evals} evaluations in {budget.elapsed_ms():.0f} ms "
                f"(bound: {self.params.max_evals} evaluations, {seconds} s; residual {budget.residual:.2e})",
                budget.residual,
            ) from None

    def _solve(self, qa: np.ndarray, w: np.ndarray, x0: np.ndarray | None, budget: _Budget) -> TwinSolution:
        tol = self.params.tol
        K = self.params.continuation
        total = 0
        last = self._last if x0 is None else None
        if last is not None and np.array_equal(qa, last[0]) and np.array_equal(w, last[1]):
            # the same q and load as the last solve (the wrist at rest, or two trackers in one tick): the
            # same equilibrium, spending nothing
            return replace(last[3], iterations=0, evaluations=0, jacobians=0)
        start = x0
        if last is not None and max(np.abs(qa - last[0]).max(), np.abs(w - last[1]).max()) <= WARM_RADIUS:
            # nearby: the previous equilibrium is on the same branch; Newton starts from it, moved along
            # the path of the last solutions
            predicted = self._predict(qa, w, last)
            if predicted is not None:
                x, norm, it, pose = self.newton(qa, predicted, w, budget)
                total += it
                if norm < tol:
                    return self._done(qa, x, norm, total, w, budget, pose)
            start = last[2]
            last = None
        if start is not None:
            x, norm, it, pose = self.newton(qa, start, w, budget)
            total += it
            if norm < tol:
                return self._done(qa, x, norm, total, w, budget, pose)
        if last is not None:
            # continuation along the segment from the previous solution, in steps a warm start
            # follows, when that takes fewer steps than from the straight pose
            q0, w0, x, _ = last
            n = max(1, math.ceil(max(np.abs(qa - q0).max(), np.abs(w - w0).max()) / WARM_RADIUS))
            if n <= K:
                for k in range(1, n + 1):
                    x, norm, it, pose = self.newton(q0 + (qa - q0) * k / n, x, w0 + (w - w0) * k / n, budget)
                    total += it
                    if norm >= tol:
                        break
                else:
                    return self._done(qa, x, norm, total, w, budget, pose)
        # continuation from the straight pose
        x = self.straight()
        for k in range(1, K + 1):
            x, norm, it, pose = self.newton(qa * k / K, x, w * k / K, budget)
            total += it
            if norm > 1e-6 and k < K:
                raise TwinSolveError(
                    f"twin: continuation stalled at {k}/{K} of q = {qa.tolist()} (residual {norm:.2e})", norm
                )
        if norm >= tol:
            raise TwinSolveError(f"twin: no solution at q = {qa.tolist()} (residual {norm:.2e} >= {tol:.0e})", norm)
        return self._done(qa, x, norm, total, w, budget, pose)

    def _done(
        self,
        q: np.ndarray,
        x: np.ndarray,
        norm: float,
        iterations: int,
        w: np.ndarray,
        budget: _Budget,
        pose: np.ndarray,
    ) -> TwinSolution:
        R = pose[3:12].reshape(3, 3, order="F")
        d = R[:, 2]
        theta, phi = direction_to_angles(d)
        out = TwinSolution(
            Pose(pose[0:3].copy(), R.copy(), theta, phi), x.copy(), norm, iterations, budget.evals, budget.jacobians
        )
        last = self._last
        if last is not None and np.array_equal(w, last[1]):
            self._before = [*self._before[-1:], (last[0], last[2])]
        else:
            self._before = []
        self._last = (q.copy(), w.copy(), x.copy(), out)
        return out

    def _predict(
        self, q: np.ndarray, w: np.ndarray, last: tuple[np.ndarray, np.ndarray, np.ndarray, TwinSolution]
    ) -> np.ndarray | None:
        """A start for Newton at q from the last solutions at the same load (None without one): the last
        solution moved by the secant estimate of dx/dq from the last three solutions when their two steps
        in q span both directions, else along the line through the last two, as far along it as q is."""
        before = self._before
        if not before or not np.array_equal(w, last[1]):
            return None
        q1, x1 = last[0], last[2]
        dq = q - q1
        qb, xb = before[-1]
        d1 = q1 - qb
        h1 = math.hypot(*d1)
        if h1 == 0.0:
            return None
        if len(before) == 2:
            qa, xa = before[0]
            d2 = qb - qa
            det = d1[0] * d2[1] - d1[1] * d2[0]
            if abs(det) > SECANT_SIN * h1 * math.hypot(*d2):
                # dq = a d1 + b d2, and x moves as much along both secants
                a = float((dq[0] * d2[1] - dq[1] * d2[0]) / det)
                b = float((d1[0] * dq[1] - d1[1] * dq[0]) / det)
                return np.asarray(x1 + a * (x1 - xb) + b * (xb - xa), dtype=float)
        return np.asarray(x1 + (float(dq @ d1) / (h1 * h1)) * (x1 - xb), dtype=float)

    def forward(self, q: Sequence[float] | np.ndarray) -> Pose:
        """Pose of the tool at motor displacements q (mm), as the other models give it."""
        return self.solve(q).pose

    def shape(self, q: Sequence[float] | np.ndarray, x: np.ndarray) -> np.ndarray:
        """Points along each wire, shape (4, N + 1, 3) mm, of a solution x at q."""
        out = np.asarray(self.shape_function(x, np.asarray(q, dtype=float))).ravel()
        return out.reshape(4, 3, self.params.steps + 1, order="F").transpose(0, 2, 1)
