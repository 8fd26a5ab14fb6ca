"""Identification of the v and k tables from the twin (or a tracker's CSV) and the coefficient file."""

from __future__ import annotations

import csv
import dataclasses
import math

import numpy as np
import pytest

from tests.conftest import copy_config
from wristctl.config import load_config
from wristctl.kinematics import load_model
from wristctl.kinematics.comparison import compare_with_twin
from wristctl.kinematics.identification import (
    grid,
    identify,
    model_errors,
    samples_from_csv,
    samples_from_twin,
    write_coefficients,
)
from wristctl.kinematics.twin import Twin


@pytest.fixture(scope="module")
def twin(cfg):
    return Twin(cfg.wrist)


def test_twin_reproduces_table_i_on_its_tabulated_rows(cfg, twin):
    rows, cols = grid(3, 6)
    rows = np.array(cfg.wrist.coefficients.psi)
    t = identify(samples_from_twin(twin, rows, cols), cfg.wrist, rows, cols)
    for j in (0, 2):  # psi = 0 and 45 degrees
        np.testing.assert_allclose(t.v[j], cfg.wrist.coefficients.v[j], rtol=0.03)


def test_refitted_tables_reduce_the_model_error_against_the_twin(cfg, twin):
    rows, cols = grid(5, 6)
    samples = samples_from_twin(twin, rows, cols)
    tables = identify(samples, cfg.wrist, rows, cols)
    paper = load_model(cfg.wrist, "inconstant", fast=False)
    refit = load_model(dataclasses.replace(cfg.wrist, coefficients=tables), "inconstant", fast=False)
    e0, e1 = model_errors(paper, samples), model_errors(refit, samples)
    assert e1["rms_mm"] < 0.8 * e0["rms_mm"] and e1["max_mm"] < e0["max_mm"]
    # and over the whole workspace, not only at the samples
    d0 = compare_with_twin([paper], twin, grid=9)["summary"]["inconstant"]
    d1 = compare_with_twin([refit], twin, grid=9)["summary"]["inconstant"]
    assert d1["rms_mm"] < d0["rms_mm"]


def test_identify_from_a_tracker_csv_and_point_the_config_at_the_file(cfg, twin, tmp_path):
    rows, cols = grid(3, 5)
    samples = samples_from_twin(twin, rows, cols)
    with open(tmp_path / "tracker.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["dl1", "dl2", "theta_deg", "x", "y", "z"])
        for s in samples:
            w.writerow([s["dl1"], s["dl2"], math.degrees(s["theta"]), s["x"], s["y"], s["z"]])
    a = identify(samples, cfg.wrist, rows, cols)
    b = identify(samples_from_csv(tmp_path / "tracker.csv"), cfg.wrist, rows, cols)
    np.testing.assert_allclose(b.v, a.v, rtol=1e-9)
    copy_config(tmp_path)
    write_coefficients(a, tmp_path / "identified.toml", "test")
    text = (tmp_path / "wrist.toml").read_text()
    head, rest = text.split("[coefficients]", 1)
    (tmp_path / "wrist.toml").write_text('coefficients_file = "identified.toml"\n' + head)
    loaded = load_config(tmp_path).wrist.coefficients
    np.testing.assert_allclose(loaded.v, a.v, rtol=1e-5)
    assert len(loaded.psi) == 3 and len(loaded.dl_c) == 5
    with open(tmp_path / "bad.csv", "w") as f:
        f.write("dl1,dl2\n1,2\n")
    from wristctl.kinematics import KinematicsError

    with pytest.raises(KinematicsError, match="needs columns"):
        samples_from_csv(tmp_path / "bad.csv")
