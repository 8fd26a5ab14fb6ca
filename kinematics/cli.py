"""`wristctl kin ...`: the kinematic models from the command line (fk, ik, compare, fit, identify, plan, workspace)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import TYPE_CHECKING, Any

import numpy as np

from wristctl.config import load_config
from wristctl.kinematics.coefficients import BendingCoefficients
from wristctl.kinematics.errors import KinematicsError
from wristctl.kinematics.model import WristModel
from wristctl.kinematics.pose import Pose
from wristctl.kinematics.registry import load_model, model_names
from wristctl.kinematics.workspace import GRID_DL, GRID_RATIOS, paper_grid, plot_workspace

if TYPE_CHECKING:
    from wristctl.kinematics.twin import Twin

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
    fk.add_argument("--model", choices=model_names() + ("twin",), default="inconstant")
    fk.add_argument("--json", action="store_true", help="print one JSON object")
    fk.set_defaults(func=cmd_fk)

    ik = ks.add_parser("ik", help="inverse kinematics of a tip direction THETA_DEG PHI_DEG")
    ik.add_argument("theta_deg", type=float)
    ik.add_argument("phi_deg", type=float)
    ik.add_argument("--model", choices=model_names(), default="inconstant")
    ik.add_argument("--json", action="store_true", help="print one JSON object")
    ik.set_defaults(func=cmd_ik)

    cmp_ = ks.add_parser("compare", help="both models over the paper's 18 grid points, or every model against the twin")
    cmp_.add_argument("--json", action="store_true")
    cmp_.add_argument(
        "--reference",
        choices=("twin",),
        help="compare the constant, inconstant, identified and fitted models against the Cosserat twin",
    )
    cmp_.add_argument(
        "--identify-grid",
        default="7x6",
        metavar="ROWSxCOLUMNS",
        help="the identified model: v and k identified from the twin on this grid (with --reference)",
    )
    cmp_.add_argument("--fitted", metavar="FILE.json", help="the fitted model's coefficients (default: wrist.toml's)")
    cmp_.add_argument("--grid", type=int, default=25, help="points per axis of the dense grid (with --reference)")
    cmp_.add_argument("--plot", metavar="FILE.png", help="error over the workspace (with --reference)")
    cmp_.set_defaults(func=cmd_compare)

    fit = ks.add_parser("fit", help="the least-squares row fits of Tables I and II")
    fit.add_argument("--json", action="store_true")
    fit.set_defaults(func=cmd_fit)

    idf = ks.add_parser(
        "identify", help="fit the v and k tables (or the fitted model) from the twin's or measured tip poses"
    )
    idf.add_argument(
        "--model",
        choices=("inconstant", "fitted"),
        default="inconstant",
        help="inconstant: v and k tables; fitted: the series over the whole square",
    )
    idf.add_argument(
        "--from",
        dest="source",
        default="twin",
        metavar="twin|FILE.csv",
        help="the twin, or a CSV with dl1, dl2, theta_deg, x, y, z (and, for fitted, phi_deg) (a tracker's)",
    )
    idf.add_argument("--rows", type=int, default=3, help="inconstant: directions psi in [0, 45] deg (the paper: 3)")
    idf.add_argument(
        "--columns", type=int, default=6, help="inconstant: displacements dl_c in [0.5, 3] mm (the paper: 6)"
    )
    idf.add_argument("--nodes", type=int, default=20, help="fitted, from the twin: n x n Chebyshev nodes (default 20)")
    idf.add_argument(
        "--degree",
        type=int,
        help="fitted: Chebyshev degree in each of dl1, dl2 (default: 12 from the twin, chosen by cross-validation from a CSV)",
    )
    idf.add_argument(
        "--noise-mm",
        type=float,
        default=0.0,
        help="fitted, from the twin: simulated tracker noise on each coordinate (mm)",
    )
    idf.add_argument(
        "--noise-deg",
        type=float,
        default=0.0,
        help="fitted, from the twin: simulated tracker noise on the direction (deg)",
    )
    idf.add_argument("--seed", type=int, default=0, help="seed of the simulated noise")
    idf.add_argument(
        "--check-grid", type=int, default=49, help="fitted: the error against the twin on an N x N grid (0: skip)"
    )
    idf.add_argument("--out", help="file to write (default coefficients-identified.toml, or fitted-identified.json)")
    idf.set_defaults(func=cmd_identify)

    plan = ks.add_parser("plan", help="the motor positions at which to measure the tip for `identify --model fitted`")
    plan.add_argument(
        "--nodes", type=int, default=16, help="n x n Chebyshev nodes of the joint square (default 16: 256 samples)"
    )
    plan.add_argument(
        "--out", default="plan.csv", help="CSV with dl1, dl2 (mm), in an order that moves little between samples"
    )
    plan.set_defaults(func=cmd_plan)

    ws = ks.add_parser("workspace", help="theta_max(phi) of both models, and a plot")
    ws.add_argument("--plot", metavar="FILE.png", help="write a picture of the workspace")
    ws.set_defaults(func=cmd_workspace)


def run(args: argparse.Namespace) -> int:
    try:
        rc: int = args.func(args)
        return rc
    except KinematicsError as e:
        print(f"wristctl kin: {e}", file=sys.stderr)
        return 2


def _models(args: argparse.Namespace, names: tuple[str, ...]) -> list[WristModel | Twin]:
    wrist = load_config(args.config).wrist
    out: list[WristModel | Twin] = []
    for n in names:
        if n == "twin":
            from wristctl.kinematics.twin import Twin

            out.append(Twin(wrist))
        else:
            out.append(load_model(wrist, n))
    return out


def _wrist_models(args: argparse.Namespace, names: tuple[str, ...]) -> list[WristModel]:
    """The named kinematic models, none of them the twin (the commands that need a WristModel's methods)."""
    wrist = load_config(args.config).wrist
    return [load_model(wrist, n) for n in names]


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
    (model,) = _wrist_models(args, (args.model,))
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
    inc, cc = _wrist_models(args, ("inconstant", "constant"))
    Q = paper_grid()
    a, b = inc.forward_many(Q), cc.forward_many(Q)
    rows = []
    for i, q in enumerate(Q):
        rows.append(
            {
                "q": q.tolist(),
                "psi_deg": math.degrees(math.atan2(q[1], q[0])),
                "theta_inconstant_deg": math.degrees(a.theta[i]),
                "theta_constant_deg": math.degrees(b.theta[i]),
                "p_inconstant_mm": a.position[i].tolist(),
                "p_constant_mm": b.position[i].tolist(),
                "distance_mm": float(np.linalg.norm(a.position[i] - b.position[i])),
            }
        )
    if args.json:
        print(json.dumps(rows))
        return 0
    print(f"Inconstant- vs constant-curvature model over the paper's grid (h = {inc.config.geometry.h:.3g} mm)")
    print(
        f"{'psi':>5} {'dl1':>5} {'dl2':>6} | {'theta_ic':>8} {'theta_cc':>8} | "
        f"{'p inconstant (mm)':>26} | {'p constant (mm)':>26} | {'dist':>6}"
    )
    for r in rows:
        pi_, pc = r["p_inconstant_mm"], r["p_constant_mm"]
        print(
            f"{r['psi_deg']:5.1f} {r['q'][0]:5.2f} {r['q'][1]:6.3f} | {r['theta_inconstant_deg']:8.3f} "
            f"{r['theta_constant_deg']:8.3f} | {pi_[0]:8.3f} {pi_[1]:8.3f} {pi_[2]:8.3f} | "
            f"{pc[0]:8.3f} {pc[1]:8.3f} {pc[2]:8.3f} | {r['distance_mm']:6.3f}"
        )
    print("theta in deg; dist = |p_inconstant - p_constant| in mm")
    return 0


def cmd_compare_twin(args: argparse.Namespace) -> int:
    import dataclasses
    from pathlib import Path

    from wristctl.kinematics.comparison import compare_with_twin, plot_errors
    from wristctl.kinematics.identification import grid, identify, samples_from_twin
    from wristctl.kinematics.twin import Twin

    wrist = load_config(args.config).wrist
    if args.fitted:
        wrist = dataclasses.replace(wrist, fitted_coefficients=Path(args.fitted).resolve())
    twin = Twin(wrist)
    try:
        n_rows, n_cols = (int(x) for x in args.identify_grid.lower().split("x"))
    except ValueError:
        raise KinematicsError(f"--identify-grid must be ROWSxCOLUMNS, e.g. 7x6, got {args.identify_grid!r}") from None
    rows, cols = grid(n_rows, n_cols, float(min(wrist.limits.dl_max)))
    tables = identify(samples_from_twin(twin, rows, cols), wrist, rows, cols)
    labels = ["constant", "inconstant", "identified", "fitted"]
    models = [
        load_model(wrist, "constant"),
        load_model(wrist, "inconstant"),
        load_model(dataclasses.replace(wrist, coefficients=tables), "inconstant"),
        load_model(wrist, "fitted"),
    ]
    result = compare_with_twin(models, twin, grid=args.grid, labels=labels)
    result["identified_from"] = f"the twin on {n_rows} x {n_cols} (psi, dl_c)"
    if args.json:
        print(json.dumps({k: v for k, v in result.items() if k != "dense"}))
    else:
        l0 = wrist.geometry.l0
        print("Tip position error against the Cosserat twin, in the form of the paper's Table III (mm, and % of l0)")
        print(
            f"identified: the inconstant model with v and k identified from the twin on {n_rows} x {n_cols}; "
            "fitted: " + str(wrist.fitted_coefficients or "the shipped coefficients")
        )
        print(f"{'model':>10} {'dl2/dl1':>10} | " + " | ".join(f"{d:>14.1f}" for d in GRID_DL))
        for name in labels:
            for j, ratio in enumerate(("0", "1/sqrt(3)", "1")):
                row = result["table"][j * len(GRID_DL) : (j + 1) * len(GRID_DL)]
                print(
                    f"{name if j == 0 else '':>10} {ratio:>10} | "
                    + " | ".join(f"{r[name + '_mm']:.4f} ({100 * r[name + '_mm'] / l0:4.1f}%)" for r in row)
                )
        print(f"\nOver a {args.grid} x {args.grid} grid of the joint square:")
        print(f"{'model':>10} | {'max (mm)':>9} | {'RMS (mm)':>9} | {'theta max (deg)':>15} | {'theta RMS (deg)':>15}")
        for name in labels:
            s = result["summary"][name]
            print(
                f"{name:>10} | {s['max_mm']:9.4f} | {s['rms_mm']:9.4f} | {s['theta_max_deg']:15.3f} | {s['theta_rms_deg']:15.3f}"
            )
    if args.plot:
        print(f"wrote {plot_errors(result, args.plot)}")
    return 0


def cmd_identify(args: argparse.Namespace) -> int:
    if args.model == "fitted":
        return cmd_identify_fitted(args)
    import dataclasses

    from wristctl.kinematics.identification import (
        grid,
        identify,
        model_errors,
        samples_from_csv,
        samples_from_twin,
        write_coefficients,
    )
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
    path = write_coefficients(
        tables,
        args.out or "coefficients-identified.toml",
        f"v and k identified from {what} by wristctl kin identify ({args.rows} x {args.columns} grid)",
    )
    paper = load_model(wrist, "inconstant")
    refit = load_model(dataclasses.replace(wrist, coefficients=tables), "inconstant")
    e0, e1 = model_errors(paper, samples), model_errors(refit, samples)
    print(f"identified v and k on a {args.rows} x {args.columns} grid from {what}; wrote {path}")
    print(f'  point wrist.toml at it with: coefficients_file = "{path}" (in place of [coefficients])')
    print(f"  inconstant model with the paper's tables: max {e0['max_mm']:.3f} mm, RMS {e0['rms_mm']:.3f} mm")
    print(f"  inconstant model with the identified tables: max {e1['max_mm']:.3f} mm, RMS {e1['rms_mm']:.3f} mm")
    print("  v (rad/mm^2) by row:")
    for p, row in zip(tables.psi, tables.v):
        print(f"    psi {math.degrees(p):5.1f} deg: " + " ".join(f"{x:.4f}" for x in row))
    print("  k (sqrt(mm)) by row:")
    for p, row in zip(tables.psi, tables.k):
        print(f"    psi {math.degrees(p):5.1f} deg: " + " ".join(f"{x:.3f}" for x in row))
    return 0


def cmd_identify_fitted(args: argparse.Namespace) -> int:
    import dataclasses
    from pathlib import Path

    from wristctl.kinematics.fitted import (
        FittedModel,
        errors_against,
        fit,
        grid_points,
        samples_from_csv,
        samples_from_twin,
        shares_points,
        twin_on_grid,
    )
    from wristctl.kinematics.twin import Twin

    wrist = load_config(args.config).wrist
    twin = None
    if args.source == "twin":
        twin = Twin(wrist)
        samples = samples_from_twin(twin, args.nodes, args.noise_mm, args.noise_deg, args.seed)
        degree = (
            args.degree if args.degree is not None else (12 if args.noise_mm == 0 and args.noise_deg == 0 else None)
        )
    else:
        samples = samples_from_csv(args.source)
        degree = args.degree
    coeffs = fit(samples, wrist, degree)
    path = coeffs.write(args.out or "fitted-identified.json")
    i = coeffs.info
    print(f"fitted model from {samples.source} ({len(samples)} samples); wrote {path}")
    print(f'  point wrist.toml at it with: fitted_coefficients_file = "{path}"')
    print(f"  degree {i['bending_degree']} (bending) and {i['position_degree']} (position) in each of dl1, dl2")
    print(
        f"  at the samples: position max {i['fit_position_max_mm']:.4f} mm, RMS {i['fit_position_rms_mm']:.4f} mm; "
        f"direction max {i['fit_direction_max_deg']:.4f} deg, RMS {i['fit_direction_rms_deg']:.4f} deg"
    )
    if args.check_grid:
        if twin is None:
            twin = Twin(wrist)
        Q = grid_points(args.check_grid, float(wrist.limits.dl_max[0]))
        model = FittedModel(dataclasses.replace(wrist, fitted_coefficients=Path(path).resolve()), coeffs, fast=False)
        e = errors_against(model, Q, *twin_on_grid(twin, Q))
        print(
            f"  against the twin on a {args.check_grid} x {args.check_grid} grid ({shares_points(Q, samples.q)} points shared with the fit): "
            f"position max {e['max_mm']:.4f} mm, RMS {e['rms_mm']:.4f} mm; bending angle max {e['theta_max_deg']:.4f} deg, "
            f"RMS {e['theta_rms_deg']:.4f} deg"
        )
    return 0


def cmd_plan(args: argparse.Namespace) -> int:
    import csv

    from wristctl.kinematics.fitted import chebyshev_nodes, serpentine

    wrist = load_config(args.config).wrist
    L = float(wrist.limits.dl_max[0])
    Q = serpentine(chebyshev_nodes(args.nodes, L), chebyshev_nodes(args.nodes, L))
    with open(args.out, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["dl1", "dl2"])
        for q in Q:
            w.writerow([f"{q[0]:.6f}", f"{q[1]:.6f}"])
    print(
        f"wrote {args.out}: {len(Q)} motor positions ({args.nodes} x {args.nodes} Chebyshev nodes of +/-{L} mm); "
        "measure the tip at each (dl1, dl2, theta_deg, phi_deg, x, y, z) and run "
        "`wristctl kin identify --model fitted --from FILE.csv`"
    )
    return 0


def row_fits(args: argparse.Namespace) -> dict[str, Any]:
    tables = load_config(args.config).wrist.coefficients
    coeffs = BendingCoefficients.from_tables(tables)
    out: dict[str, Any] = {"rows": []}
    for j, psi in enumerate(tables.psi):
        dl = np.asarray(tables.dl_c)
        out["rows"].append(
            {
                "psi_deg": math.degrees(psi),
                "v": coeffs.v.rows[j].tolist(),
                "k": coeffs.k.rows[j].tolist(),
                "v_rms_residual": float(np.sqrt(np.mean((coeffs.v.row(j, dl) - np.asarray(tables.v[j])) ** 2))),
                "k_rms_residual": float(np.sqrt(np.mean((coeffs.k.row(j, dl) - np.asarray(tables.k[j])) ** 2))),
            }
        )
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
        print(
            "  v = " + "  ".join(f"{c:+.5g}" for c in r["v"]) + f"   (rms residual {r['v_rms_residual']:.2e} rad/mm^2)"
        )
        print("  k = " + "  ".join(f"{c:+.5g}" for c in r["k"]) + f"   (rms residual {r['k_rms_residual']:.2e})")
    print("paper eq. (9):  v = " + "  ".join(f"{c:+.5g}" for c in fits["paper_eq9_v"]))
    print("paper eq. (10): k = " + "  ".join(f"{c:+.5g}" for c in fits["paper_eq10_k"]))
    return 0


def cmd_workspace(args: argparse.Namespace) -> int:
    models = _wrist_models(args, ("inconstant", "constant"))
    print(f"{'phi (deg)':>9} | " + " | ".join(f"theta_max {m.name} (deg)" for m in models))
    for phi_deg in range(0, 91, 15):
        vals = [math.degrees(float(m.theta_max(math.radians(phi_deg)))) for m in models]
        print(f"{phi_deg:9d} | " + " | ".join(f"{v:26.3f}" for v in vals))
    if args.plot:
        print(f"wrote {plot_workspace(models, args.plot)}")
    return 0


__all__ = ["GRID_DL", "GRID_RATIOS", "add_parser", "pose_json", "row_fits", "run"]
