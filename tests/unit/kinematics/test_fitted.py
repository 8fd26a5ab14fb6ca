"""The fitted model: accuracy against the twin (noise-free and from a simulated tracker), the coefficient
file, the tracker's CSV and the command line. The model's common properties are in test_models_common.py."""

from __future__ import annotations

import csv
import dataclasses
import json
import math

import numpy as np
import pytest

from tests.conftest import copy_config
from wristctl.config import load_config
from wristctl.controller.cli import main
from wristctl.kinematics import KinematicsError, load_model
from wristctl.kinematics.fitted import (
    SHIPPED,
    FittedCoefficients,
    chebyshev_nodes,
    coefficient_errors,
    errors_against,
    fit,
    grid_points,
    load_fitted,
    samples_from_csv,
    samples_from_twin,
    serpentine,
    shares_points,
    twin_on_grid,
)
from wristctl.kinematics.twin import Twin


@pytest.fixture(scope="module")
def twin(cfg):
    return Twin(cfg.wrist)


@pytest.fixture(scope="module")
def check_grid(twin):
    """The 49 x 49 grid of the square and the twin on it (solved once per symmetric class, cached)."""
    Q = grid_points(49, 3.0)
    return (Q, *twin_on_grid(twin, Q))


def test_shipped_model_against_the_twin_on_a_grid_disjoint_from_the_fit(fitted, check_grid):
    Q, P, D = check_grid
    info = fitted.coefficients.info
    fit_nodes = serpentine(chebyshev_nodes(20, 3.0), chebyshev_nodes(20, 3.0))
    assert info["samples"] == 400 and "20 x 20 Chebyshev" in info["source"]
    assert shares_points(Q, fit_nodes) == 0
    e = errors_against(fitted, Q, P, D)
    assert e["max_mm"] <= 0.05 and e["theta_max_deg"] <= 0.3
    assert e["max_mm"] <= 0.005 and e["theta_max_deg"] <= 0.03  # what it reaches: 0.001 mm, 0.009 deg


def test_the_shipped_file_is_the_twins_fit(cfg, twin, fitted):
    refit = fit(samples_from_twin(twin, 20), cfg.wrist, degree=12)
    Q = np.random.default_rng(0).uniform(-3, 3, (500, 2))
    b0, p0 = fitted.coefficients.evaluate(Q)
    b1, p1 = refit.evaluate(Q)
    np.testing.assert_allclose(p1, p0, atol=1e-6)
    np.testing.assert_allclose(b1, b0, atol=1e-7)


def test_straight_at_zero_and_symmetric_on_the_diagonal(fitted):
    p = fitted.forward([0.0, 0.0])
    assert p.theta < 1e-12
    np.testing.assert_allclose(p.rotation, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(p.position, [0.0, 0.0, 10.0], atol=2e-3)
    d = fitted.forward([2.0, 2.0])
    assert d.phi == pytest.approx(math.pi / 4, abs=1e-15) and d.position[0] == d.position[1]


@pytest.mark.parametrize("seed", [1, 2])
def test_fitted_from_a_noisy_tracker_is_within_a_tenth_of_a_millimetre(cfg, twin, check_grid, seed):
    Q, P, D = check_grid
    samples = samples_from_twin(twin, 16, noise_mm=0.05, noise_deg=0.2, seed=seed)  # 256 samples
    assert len(samples) == 256 and shares_points(Q, samples.q) == 0
    coeffs = fit(samples, cfg.wrist)  # degree chosen by cross-validation
    e = coefficient_errors(coeffs, cfg.wrist.geometry.h, Q, P, D)
    assert e["max_mm"] <= 0.1, e
    assert e["theta_max_deg"] <= 0.5, e


def test_csv_from_a_tracker_with_and_without_phi(cfg, twin, tmp_path):
    s = samples_from_twin(twin, 6)
    theta = np.degrees(np.arctan2(np.hypot(s.direction[:, 0], s.direction[:, 1]), s.direction[:, 2]))
    phi = np.degrees(np.arctan2(s.direction[:, 1], s.direction[:, 0]))
    for name, with_phi in (("a.csv", True), ("b.csv", False)):
        with open(tmp_path / name, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["dl1", "dl2", "theta_deg", "x", "y", "z"] + (["phi_deg"] if with_phi else []))
            for k in range(len(s)):
                w.writerow([*s.q[k], theta[k], *s.position[k]] + ([phi[k]] if with_phi else []))
        back = samples_from_csv(tmp_path / name)
        np.testing.assert_allclose(back.q, s.q, atol=1e-12)
        np.testing.assert_allclose(back.direction, s.direction, atol=1e-12 if with_phi else 1e-4)
    (tmp_path / "bad.csv").write_text("dl1,dl2,theta_deg,x,y,z\n1,2,nan,0,0,10\n")
    with pytest.raises(KinematicsError, match="line 2: non-finite"):
        samples_from_csv(tmp_path / "bad.csv")


def test_coefficient_file_is_validated(cfg, tmp_path):
    data = json.loads(SHIPPED.read_text())
    bad = dict(data, bending_x_rad=data["bending_x_rad"] + [[2, 0, 0.1]])
    (tmp_path / "parity.json").write_text(json.dumps(bad))
    with pytest.raises(KinematicsError, match=r"bending_x_rad\[\d+\]: T_2 T_0 breaks the wrist's symmetry"):
        FittedCoefficients.load(tmp_path / "parity.json")
    asym = dict(data, position_z_mm=data["position_z_mm"] + [[0, 14, 0.1]])
    (tmp_path / "asym.json").write_text(json.dumps(asym))
    with pytest.raises(KinematicsError, match="needs T_14 T_0"):
        FittedCoefficients.load(tmp_path / "asym.json")
    with pytest.raises(KinematicsError, match="cannot read"):
        FittedCoefficients.load(tmp_path / "missing.json")
    other = dataclasses.replace(cfg.wrist, geometry=dataclasses.replace(cfg.wrist.geometry, l0=12.0))
    with pytest.raises(KinematicsError, match="l0 = 10.0 mm, but wrist.toml says 12.0"):
        load_fitted(other)


def test_config_points_at_a_coefficient_file(cfg, twin, tmp_path):
    copy_config(tmp_path)
    coeffs = fit(samples_from_twin(twin, 8), cfg.wrist, degree=6)
    coeffs.write(tmp_path / "mine.json")
    text = (tmp_path / "wrist.toml").read_text().replace('"fitted-twin.json"', '"mine.json"')
    (tmp_path / "wrist.toml").write_text(text)
    wrist = load_config(tmp_path).wrist
    assert wrist.fitted_coefficients == (tmp_path / "mine.json").resolve()
    model = load_model(wrist, "fitted", fast=False)
    assert model.coefficients.info["samples"] == 64 and model.coefficients.position_xy.degree == 6


def _run(capsys, *argv: str) -> str:
    assert main(list(argv)) == 0
    return capsys.readouterr().out


def test_command_line(capsys, tmp_path, twin):
    fk = json.loads(_run(capsys, "kin", "fk", "2", "0", "--model", "fitted", "--json"))
    assert fk["theta_deg"] == pytest.approx(math.degrees(twin.solve([2.0, 0.0]).pose.theta), abs=0.01)
    ik = json.loads(_run(capsys, "kin", "ik", str(fk["theta_deg"]), "0", "--model", "fitted", "--json"))
    assert ik["q"] == pytest.approx([2.0, 0.0], abs=1e-9) and not ik["saturated"]
    sat = json.loads(_run(capsys, "kin", "ik", "150", "30", "--model", "fitted", "--json"))
    assert sat["saturated"] and max(abs(x) for x in sat["q"]) == pytest.approx(3.0)
    out = _run(
        capsys,
        "kin",
        "identify",
        "--model",
        "fitted",
        "--from",
        "twin",
        "--nodes",
        "8",
        "--degree",
        "6",
        "--check-grid",
        "9",
        "--out",
        str(tmp_path / "f.json"),
    )
    assert "against the twin on a 9 x 9 grid (0 points shared" in out and FittedCoefficients.load(tmp_path / "f.json")
    out = _run(capsys, "kin", "plan", "--nodes", "4", "--out", str(tmp_path / "plan.csv"))
    assert len((tmp_path / "plan.csv").read_text().splitlines()) == 17
