"""`wristctl demo`: what `make demo` runs; shows the system working end to end on the embedded default."""

from __future__ import annotations

import argparse
from pathlib import Path

from config import load_config
from kinematics import load_model
from kinematics.workspace import plot_workspace


def run_demo(args: argparse.Namespace) -> int:
    out = Path(args.out)
    wrist = load_config().wrist
    models = [load_model(wrist, "inconstant"), load_model(wrist, "constant")]
    for q in ((2.0, 0.0), (2.0, 2.0)):
        pose = models[0].forward(q)
        back = models[0].inverse(pose.direction)
        print(f"q = {q} mm -> theta {pose.theta * 57.29577951308232:.2f} deg, p = "
              f"({pose.position[0]:.3f}, {pose.position[1]:.3f}, {pose.position[2]:.3f}) mm "
              f"-> IK q = ({back.q[0]:.6f}, {back.q[1]:.6f}) mm")
    path = plot_workspace(models, out / "workspace.png")
    print(f"wrote {path}")
    return 0
