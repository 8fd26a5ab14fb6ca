"""`wristctl kin ...`: the kinematic models from the command line (fk, ik, compare, fit, workspace)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import numpy as np

from wristctl.config import load_config
from wristctl.kinematics.coefficients import BendingCoefficients
from wristctl.kinematics.errors import KinematicsError
from wristctl.kinematics.model import MODELS, Pose, load_model
from wristctl.kinematics.workspace import GRID_DL, GRID_RATIOS, paper_grid, plot_workspace

#: The paper's eq. (9) and (10): the fits of row psi = 0, highest power first.
PAPER_EQ9_V = (0.006209, 0.02245, 0.002291)
PAPER_EQ10_K = (0.3887, -3.1641, 9.73, -14.54, 12.41)


def add_parser(sub: Any) -> None:
    """Register `kin` and its subcommands on an argparse subparsers object."""
    kin = sub.add_parser("kin", help="kinematic models: fk, ik, compare, fit, workspace")
    kin.add_argument("--config", metavar="DIR", help="configuration directory (default: the embedded one)")
    ks = kin.add_subparsers(dest="kin_command", required=True)

    fk = ks.add_parser("fk", help="forward kinematics of motor displacements DL1 DL2 (mm)")
    fk.add_argument("dl1", type=float)
    fk.add_argument("dl2", type=float)
    fk.add_argument("--model", choices=MODELS + ("twin",), default="inconstant")
    fk.add_argument("--json", action="store_true", help="print one JSON object")
    fk.set_defaults(func=cmd_fk)

    ik = ks.add_parser("ik", help="inverse kinematics of a tip direction THETA_DEG PHI_DEG")
    ik.add_argument("theta_deg", type=float)
    ik.add_argument("phi_deg", type=float)
    ik.add_argument("--model", choices=MODELS, default="inconstant")
    ik.add_argument("--json", action="store_true", help="print one JSON object")
    ik.set_defaults(func=cmd_ik)

    cmp_ = ks.add_parser("compare", help="both models over the paper's 18 grid points")
    cmp_.add_argument("--json", action="store_true")
    cmp_.add_argument("--reference", choices=("twin",), help="compare both models against the Cosserat twin")
    cmp_.add_argument("--grid", type=int, default=25, help="points per axis of the dense grid (with --reference)")
    cmp_.add_argument("--plot", metavar="FILE.png", help="error over the workspace (with --reference)")
    cmp_.set_defaults(func=cmd_compare)

    fit = ks.add_parser("fit", help="the least-squares row fits of Tables I and II")
    fit.add_argument("--json", action="store_true")
    fit.set_defaults(func=cmd_fit)

    idf = ks.add_parser("identify", help="fit the v and k tables from the twin's or measured tip poses")
    idf.add_argument("--from", dest="source", default="twin", metavar="twin|FILE.csv",
                     help="the twin, or a CSV with dl1, dl2, theta_deg, x, y, z (a tracker's)")
    idf.add_argument("--rows", type=int, default=3, help="directions psi in [0, 45] deg (the paper: 3)")
    idf.add_argument("--columns", type=int, default=6, help="displacements dl_c in [0.5, 3] mm (the paper: 6)")
    idf.add_argument("--out", default="coefficients-identified.toml", help="coefficient file to write")
    idf.set_defaults(func=cmd_identify)

    ws = ks.add_parser("workspace", help="theta_max(phi) of both models, and a plot")
    ws.add_argument("--plot", metavar="FILE.png", help="write a picture of the workspace")
    ws.set_defaults(func=cmd_workspace)


def run(args: argparse.Namespace) -> int:
    try:
        return args.func(args)
    except KinematicsError as e:
        print(f"wristctl kin: {e}", file=sys.stderr)
        return 2


def _models(args: argparse.Namespace, names: tuple[str, ...]) -> list:
    wrist = load_config(args.config).wrist
    out = []
    for n in names:
        if n == "twin":
            from wristctl.kinematics.twin import Twin

            out.append(Twin(wrist))
        else:
            out.append(load_model(wrist, n))
    return out


def pose_json(q: np.ndarray, pose: Pose) -> dict[str, Any]:
    """The JSON form of a pose, as `wristctl kin fk --json` prints it."""
    return {
        "q": [float(x) for x in q],
        "theta_deg": math.degrees(pose.theta),
        "phi_deg": math.degrees(pose.phi),
        "position_mm": pose.position.tolist(),
        "rotation": pose.rotation.tolist(),
    }


def cmd_fk(args: argparse.Namespace) -> int:
    (model,) = _models(args, (args.model,))
    q = np.array([args.dl1, args.dl2])
    pose = model.forward(q)
    if args.json:
        print(json.dumps(pose_json(q, pose)))
    else:
        x, y, z = pose.position
        print(f"model {model.name}: q = ({q[0]:.4f}, {q[1]:.4f}) mm")
        print(f"  theta = {math.degrees(pose.theta):.4f} deg, phi = {math.degrees(pose.phi):.4f} deg")
        print(f"  position = ({x:.4f}, {y:.4f}, {z:.4f}) mm")
    return 0


def cmd_ik(args: argparse.Namespace) -> int:
    (model,) = _models(args, (args.model,))
    res = model.inverse_angles(math.radians(args.theta_deg), math.radians(args.phi_deg))
    if args.json:
        print(json.dumps({"q": res.q.tolist(), "saturated": res.saturated, "residual": res.residual}))
    else:
        print(f"model {model.name}: q = ({res.q[0]:.6f}, {res.q[1]:.6f}) mm, residual {res.residual:.2e} rad")
        if res.saturated:
            print(
                f"  saturated: theta {args.theta_deg:.3f} deg is beyond reach along phi = {args.phi_deg:.3f} deg; "
                f"solved for the boundary theta_max = {math.degrees(res.theta_goal):.3f} deg"
            )
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    if args.reference == "twin":
        return cmd_compare_twin(args)
    inc, cc = _models(args, ("inconstant", "constant"))
    Q = paper_grid()
    a, b = inc.forward_many(Q), cc.forward_many(Q)
    rows = []
    for i, q in enumerate(Q):
        rows.append({
            "q": q.tolist(),
            "psi_deg": math.degrees(math.atan2(q[1], q[0])),
            "theta_inconstant_deg": math.degrees(a.theta[i]),
            "theta_constant_deg": math.degrees(b.theta[i]),
            "p_inconstant_mm": a.position[i].tolist(),
            "p_constant_mm": b.position[i].tolist(),
            "distance_mm": float(np.linalg.norm(a.position[i] - b.position[i])),
        })
    if args.json:
        print(json.dumps(rows))
        return 0
    print("Inconstant- vs constant-curvature model over the paper's grid (h = %.3g mm)" % inc.config.geometry.h)
    print(f"{'psi':>5} {'dl1':>5} {'dl2':>6} | {'theta_ic':>8} {'theta_cc':>8} | "
          f"{'p inconstant (mm)':>26} | {'p constant (mm)':>26} | {'dist':>6}")
    for r in rows:
        pi_, pc = r["p_inconstant_mm"], r["p_constant_mm"]
        print(f"{r['psi_deg']:5.1f} {r['q'][0]:5.2f} {r['q'][1]:6.3f} | {r['theta_inconstant_deg']:8.3f} "
              f"{r['theta_constant_deg']:8.3f} | {pi_[0]:8.3f} {pi_[1]:8.3f} {pi_[2]:8.3f} | "
              f"{pc[0]:8.3f} {pc[1]:8.3f} {pc[2]:8.3f} | {r['distance_mm']:6.3f}")
    print("theta in deg; dist = |p_inconstant - p_constant| in mm")
    return 0


def cmd_compare_twin(args: argparse.Namespace) -> int:
    from wristctl.kinematics.comparison import compare_with_twin, plot_errors

    inc, cc, twin = _models(args, ("inconstant", "constant", "twin"))
    result = compare_with_twin([inc, cc], twin, grid=args.grid)
    if args.json:
        print(json.dumps({k: v for k, v in result.items() if k != "dense"}))
    else:
        l0 = inc.config.geometry.l0
        print("Tip position error against the Cosserat twin (the form of the paper's Table III), mm and % of l0")
        print(f"{'dl2/dl1':>10} | " + " | ".join(f"{d:>17.1f}" for d in GRID_DL))
        for j, ratio in enumerate(("0", "1/sqrt(3)", "1")):
            row = result["table"][j * len(GRID_DL):(j + 1) * len(GRID_DL)]
            print(f"{ratio:>10} | " + " | ".join(f"{r['inconstant_mm']:.3f}/{r['constant_mm']:.3f} mm" for r in row))
            print(f"{'':>10} | " + " | ".join(f"{100 * r['inconstant_mm'] / l0:5.1f}%/{100 * r['constant_mm'] / l0:5.1f}%   " for r in row))
        for name in ("inconstant", "constant"):
            s = result["summary"][name]
            print(f"{name:>10} over a {args.grid}x{args.grid} grid of the joint square: max {s['max_mm']:.3f} mm, "
                  f"RMS {s['rms_mm']:.3f} mm; bending angle max {s['theta_max_deg']:.2f} deg")
    if args.plot:
        print(f"wrote {plot_errors(result, args.plot)}")
    return 0


def cmd_identify(args: argparse.Namespace) -> int:
    import dataclasses

    from wristctl.kinematics.identification import grid, identify, model_errors, samples_from_csv, samples_from_twin, write_coefficients
    from wristctl.kinematics.twin import Twin

    wrist = load_config(args.config).wrist
    rows, cols = grid(args.rows, args.columns, float(min(wrist.limits.dl_max)))
    if args.source == "twin":
        samples = samples_from_twin(Twin(wrist), rows, cols)
        what = "the Cosserat twin"
    else:
        samples = samples_from_csv(args.source)
        what = args.source
    tables = identify(samples, wrist, rows, cols)
    path = write_coefficients(tables, args.out, f"v and k identified from {what} by wristctl kin identify "
                                                f"({args.rows} x {args.columns} grid)")
    paper = load_model(wrist, "inconstant")
    refit = load_model(dataclasses.replace(wrist, coefficients=tables), "inconstant")
    e0, e1 = model_errors(paper, samples), model_errors(refit, samples)
    print(f"identified v and k on a {args.rows} x {args.columns} grid from {what}; wrote {path}")
    print(f"  point wrist.toml at it with: coefficients_file = \"{path}\" (in place of [coefficients])")
    print(f"  inconstant model with the paper's tables: max {e0['max_mm']:.3f} mm, RMS {e0['rms_mm']:.3f} mm")
    print(f"  inconstant model with the identified tables: max {e1['max_mm']:.3f} mm, RMS {e1['rms_mm']:.3f} mm")
    print("  v (rad/mm^2) by row:")
    for p, row in zip(tables.psi, tables.v):
        print(f"    psi {math.degrees(p):5.1f} deg: " + " ".join(f"{x:.4f}" for x in row))
    print("  k (sqrt(mm)) by row:")
    for p, row in zip(tables.psi, tables.k):
        print(f"    psi {math.degrees(p):5.1f} deg: " + " ".join(f"{x:.3f}" for x in row))
    return 0


def row_fits(args: argparse.Namespace) -> dict[str, Any]:
    tables = load_config(args.config).wrist.coefficients
    coeffs = BendingCoefficients.from_tables(tables)
    out: dict[str, Any] = {"rows": []}
    for j, psi in enumerate(tables.psi):
        dl = np.asarray(tables.dl_c)
        out["rows"].append({
            "psi_deg": math.degrees(psi),
            "v": coeffs.v.rows[j].tolist(),
            "k": coeffs.k.rows[j].tolist(),
            "v_rms_residual": float(np.sqrt(np.mean((coeffs.v.row(j, dl) - np.asarray(tables.v[j])) ** 2))),
            "k_rms_residual": float(np.sqrt(np.mean((coeffs.k.row(j, dl) - np.asarray(tables.k[j])) ** 2))),
        })
    out["paper_eq9_v"] = list(PAPER_EQ9_V)
    out["paper_eq10_k"] = list(PAPER_EQ10_K)
    return out


def cmd_fit(args: argparse.Namespace) -> int:
    fits = row_fits(args)
    if args.json:
        print(json.dumps(fits))
        return 0
    print("Least-squares row fits in dl_c (mm), highest power first")
    for r in fits["rows"]:
        print(f"psi = {r['psi_deg']:4.1f} deg")
        print("  v = " + "  ".join(f"{c:+.5g}" for c in r["v"]) + f"   (rms residual {r['v_rms_residual']:.2e} rad/mm^2)")
        print("  k = " + "  ".join(f"{c:+.5g}" for c in r["k"]) + f"   (rms residual {r['k_rms_residual']:.2e})")
    print("paper eq. (9):  v = " + "  ".join(f"{c:+.5g}" for c in fits["paper_eq9_v"]))
    print("paper eq. (10): k = " + "  ".join(f"{c:+.5g}" for c in fits["paper_eq10_k"]))
    return 0


def cmd_workspace(args: argparse.Namespace) -> int:
    models = _models(args, ("inconstant", "constant"))
    print(f"{'phi (deg)':>9} | " + " | ".join(f"theta_max {m.name} (deg)" for m in models))
    for phi_deg in range(0, 91, 15):
        vals = [math.degrees(float(m.theta_max(math.radians(phi_deg)))) for m in models]
        print(f"{phi_deg:9d} | " + " | ".join(f"{v:26.3f}" for v in vals))
    if args.plot:
        print(f"wrote {plot_workspace(models, args.plot)}")
    return 0


__all__ = ["GRID_DL", "GRID_RATIOS", "add_parser", "pose_json", "row_fits", "run"]
