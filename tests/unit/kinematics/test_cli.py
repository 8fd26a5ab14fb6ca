"""`wristctl kin ...` from the command line: the JSON forms, the tables and the pictures."""

from __future__ import annotations

import json

import pytest

from wristctl.controller.cli import main


def _run(capsys, *argv: str) -> str:
    assert main(list(argv)) == 0
    return capsys.readouterr().out


def test_fk_and_ik_json(capsys):
    fk = json.loads(_run(capsys, "kin", "fk", "2", "0", "--json"))
    assert set(fk) == {"q", "theta_deg", "phi_deg", "position_mm", "rotation"}
    assert fk["theta_deg"] == pytest.approx(66.04, abs=0.005)
    ik = json.loads(_run(capsys, "kin", "ik", str(fk["theta_deg"]), "0", "--json"))
    assert set(ik) == {"q", "saturated", "residual"}
    assert ik["q"] == pytest.approx([2.0, 0.0], abs=1e-9) and not ik["saturated"]
    sat = json.loads(_run(capsys, "kin", "ik", "150", "30", "--json"))
    assert sat["saturated"] and max(abs(x) for x in sat["q"]) == pytest.approx(3.0)
    cc = json.loads(_run(capsys, "kin", "fk", "2", "0", "--model", "constant", "--json"))
    assert cc["theta_deg"] == pytest.approx(76.39, abs=0.01)


def test_bad_input_exits_with_a_message(capsys):
    assert main(["kin", "fk", "4", "0"]) == 2
    assert "q[0] = 4.0 mm is outside the joint limit +/-3.0 mm" in capsys.readouterr().err


def test_compare_fit_and_workspace(capsys, tmp_path):
    rows = json.loads(_run(capsys, "kin", "compare", "--json"))
    assert len(rows) == 18 and all(r["distance_mm"] >= 0 for r in rows)
    fits = json.loads(_run(capsys, "kin", "fit", "--json"))
    assert len(fits["rows"]) == 3 and len(fits["rows"][0]["v"]) == 3 and len(fits["rows"][0]["k"]) == 5
    out = _run(capsys, "kin", "workspace", "--plot", str(tmp_path / "ws.png"))
    assert (tmp_path / "ws.png").stat().st_size > 10_000 and "theta_max" in out


def test_twin_from_the_command_line(capsys, tmp_path):
    fk = json.loads(_run(capsys, "kin", "fk", "2", "0", "--model", "twin", "--json"))
    assert abs(fk["theta_deg"] - 66.1) < 1.5
    cmp_ = json.loads(
        _run(
            capsys,
            "kin",
            "compare",
            "--reference",
            "twin",
            "--grid",
            "5",
            "--json",
            "--plot",
            str(tmp_path / "err.png"),
        ).splitlines()[0]
    )
    assert len(cmp_["table"]) == 18
    assert cmp_["summary"]["inconstant"]["rms_mm"] < cmp_["summary"]["constant"]["rms_mm"]
    assert (tmp_path / "err.png").exists()
    out = _run(capsys, "kin", "identify", "--rows", "3", "--columns", "5", "--out", str(tmp_path / "c.toml"))
    assert (tmp_path / "c.toml").exists() and "identified tables" in out
