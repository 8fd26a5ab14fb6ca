"""`wristctl canopen` (controller.commission) against the emulated CiA 402 drives: every line of its report.

The emulated drives are on python-can's virtual bus in this process, in lockstep (as `--emulate-drives`
puts them). A mismatch between the drives and hal.toml is made in the drives (a heartbeat that never
comes, a 0x60C2 index fixed at -3 with a 0.5 ms cycle) or in what they hold before set-up (--read-only).
"""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys
from pathlib import Path

import pytest

from wristctl.config import load_config
from wristctl.controller.commission import Commissioning, Report

from .test_canopen import with_emulation

HEARTBEAT = r"heartbeat heard, \d+ in \d\.\d\d s \(0x1017 = 20 ms\), NMT state PRE-OPERATIONAL"


def commission(hal=None, read_only=False, jog=False, before=None) -> Report:
    cfg = load_config()
    c = Commissioning(hal or cfg.hal, cfg.wrist.limits, emulate=True)
    try:
        if before is not None:
            before(c)
        return c.run(read_only=read_only, jog=jog)
    finally:
        c.close()


def node_lines(nid: int, axis: int) -> list[tuple[str, str]]:
    """The lines of one healthy emulated node, after set-up (level, regex of the text)."""
    who = re.escape(f"node {nid} (axis {axis}): ")
    objects = [
        r"interpolation period 0x60C2 = 1 x 10\^-3 s \(cycle_period_s = 0.001\)",
        r"0x6060 modes of operation: cyclic synchronous position = 8",
        r"0x607D:01 software position limit min \(counts; -3 mm, wrist.toml\) = -24576",
        r"0x607D:02 software position limit max \(counts; 3 mm, wrist.toml\) = 24576",
        r"0x6065 following error window \(counts; following_error = 0.3 mm\) = 2458",
        r"0x6066 following error time out \(ms; following_error_time_s = 0.05\) = 50",
        r"0x6098 homing method \(homing_method = 21\) = 21",
        r"0x6099:01 homing speed, switch \(counts/s; homing_speed = 2 mm/s\) = 16384",
        r"0x6099:02 homing speed, zero \(counts/s; homing_latch_speed = 0.2 mm/s\) = 1638",
        r"0x609A homing acceleration \(counts/s\^2; homing_acceleration = 10000 mm/s\^2\) = 81920000",
        r"0x1017 producer heartbeat time \(ms; heartbeat_period_s = 0.02\) = 20",
        rf"RPDO1 COB-ID 0x{0x200 + nid:03X}, synchronous, maps 0x6040, 0x607A, 0x6060, event timer 100 ms",
        rf"RPDO2 COB-ID 0x{0x300 + nid:03X}, synchronous, maps 0x60B1",
        rf"TPDO1 COB-ID 0x{0x180 + nid:03X}, synchronous, maps 0x6041, 0x6064, 0x6061",
        rf"TPDO2 COB-ID 0x{0x280 + nid:03X}, synchronous, maps 0x606C, 0x603F",
        HEARTBEAT,
    ]
    return [("ok", who + o) for o in objects]


def scan_lines(nid: int, axis: int) -> list[tuple[str, str]]:
    who = re.escape(f"node {nid} (axis {axis}): ")
    return [
        ("ok", who + r"device type 0x00020192: CiA 402 drive"),
        (
            "ok",
            who + r"identity 0x1018: vendor 0x00000000, product 0x00000402, revision 0x00010000, serial 0x00000000",
        ),
        ("ok", who + r"supported modes 0x6502 = 0x000000A0 \(CSP, homing\)"),
        ("note", who + r"heartbeat off \(0x1017 = 0\): set-up turns it on"),
    ]


BUS = ("ok", r"bus virtual 'wristctl' at 1000000 bit/s; nodes 1 \(axis 1\) and 2 \(axis 2\); SYNC every 1 ms")


def check(report: Report, expected: list[tuple[str, str] | tuple[str, str, str]]) -> None:
    got = report.lines
    assert len(got) == len(expected), "\n" + report.render()
    for line, want in zip(got, expected, strict=True):
        assert line.level == want[0] and re.fullmatch(want[1], line.text), (line, want)
        if len(want) == 3:
            assert line.fix is not None and re.search(want[2], line.fix), (line, want)
        else:
            assert line.fix is None, line


def test_the_report_of_two_healthy_drives_line_by_line():
    report = commission()
    check(
        report,
        [BUS, *scan_lines(1, 1), *scan_lines(2, 2), *node_lines(1, 1), *node_lines(2, 2)]
        + [("ok", "commissioning passed")],
    )
    assert not report.failed


def test_jog_moves_each_axis_there_and_back_and_says_how_far():
    report = commission(jog=True)
    jogs = [line for line in report.lines if line.text.startswith("jog")]
    assert [(j.level, j.text) for j in jogs] == [
        ("ok", "jog axis 1 +0.100 mm: measured +0.1000 mm"),
        ("ok", "jog axis 1 -0.100 mm: measured -0.1000 mm"),
        ("ok", "jog axis 2 +0.100 mm: measured +0.1000 mm"),
        ("ok", "jog axis 2 -0.100 mm: measured -0.1000 mm"),
    ], report.render()
    assert report.lines[-1].text == "commissioning passed"


def test_nothing_moves_without_jog():
    moved = []

    def watch(c):
        moved.append([d.axis.x for d in c.emulator.drives])

    cfg = load_config()
    c = Commissioning(cfg.hal, cfg.wrist.limits, emulate=True)
    try:
        watch(c)
        c.run()
        watch(c)
        assert all(d.state.value == "switch on disabled" for d in c.emulator.drives)
    finally:
        c.close()
    assert moved[0] == moved[1]


def test_a_drive_whose_heartbeat_never_comes_is_a_failure_with_its_fix():
    report = commission(before=lambda c: c.emulator.inject_heartbeat_loss(1))
    expected = [BUS, *scan_lines(1, 1), *scan_lines(2, 2), *node_lines(1, 1), *node_lines(2, 2)[:-1]]
    expected += [
        (
            "FAIL",
            re.escape("node 2 (axis 2): no heartbeat heard within 1 s of 0x1017 = 20 ms"),
            r"heartbeat producer does not run.*heartbeat_timeout_s = 0.06 s",
        ),
        ("FAIL", "commissioning found problems \\(above\\)"),
    ]
    check(report, expected)


def test_a_cycle_period_the_drive_s_fixed_0x60c2_index_cannot_express_fails_naming_the_fix():
    cfg = load_config()
    hal = dataclasses.replace(cfg.hal, canopen=dataclasses.replace(cfg.hal.canopen, cycle_period_s=0.0005))
    report = commission(hal=with_emulation(hal, {"interpolation_index": -3}))
    fails = [line for line in report.lines if line.level == "FAIL"]
    assert [f.text for f in fails][:2] == [
        "node 1 (axis 1): 0x60C2:02 is fixed at -3 (units of 10^-3 s; -4 refused: Code 0x06090030, Value range of "
        "parameter exceeded), which cannot express cycle_period_s = 0.0005 s: choose a whole number of those units",
        "node 1 (axis 1): interpolation period 0x60C2 = 5 x 10^-3 s, not cycle_period_s = 0.0005 s",
    ], report.render()
    assert "whole number of the drive's 0x60C2 units" in fails[0].fix
    assert report.failed and report.lines[-1].text == "commissioning found problems (above)"


def test_read_only_compares_what_the_drives_hold_with_hal_toml_and_writes_nothing():
    report = commission(read_only=True)
    notes = {line.text for line in report.lines if line.level == "note"}
    assert (
        "node 1 (axis 1): 0x607D:02 software position limit max (counts; 3 mm, wrist.toml): the drive holds "
        "2147483647, set-up writes 24576" in notes
    ), report.render()
    assert (
        "node 2 (axis 2): 0x1017 producer heartbeat time (ms; heartbeat_period_s = 0.02): the drive holds 0, "
        "set-up writes 20" in notes
    )
    assert "node 2 (axis 2): TPDO1: the drive maps nothing; set-up maps it (hal.cia402)" in notes
    assert ("ok", "node 1 (axis 1): 0x6098 homing method (homing_method = 21) = 21") in [
        (line.level, line.text) for line in report.lines
    ]
    assert not report.failed and report.lines[-1].text == "commissioning passed"


def test_the_command_line_prints_the_report_and_records_the_bus(tmp_path):
    log = tmp_path / "bus.asc"
    exe = str(Path(sys.executable).with_name("wristctl"))
    out = subprocess.run(
        [exe, "canopen", "--emulate-drives", "--read-only", "--bus-log", str(log)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0].startswith("ok    bus virtual 'wristctl'") and lines[-1] == "ok    commissioning passed"
    text = log.read_text()
    assert re.search(r"\b601\s+Rx\s+d 8 40 00 10 00", text), text[:2000]  # the SDO read of 0x1000, node 1
    bad = subprocess.run([exe, "canopen", "--jog-mm", "5"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--jog-mm 5.0: must be in (0, 0.5] mm; nothing was done" in bad.stderr


@pytest.mark.parametrize(
    "wanted, moved, level, words",
    [
        (0.1, 0.1004, "ok", None),
        (0.1, 0.0, "FAIL", "did not move"),
        (0.1, -0.1, "FAIL", "moved the other way"),
        (0.1, 0.2, "FAIL", "2.000 times what was asked"),
    ],
)
def test_a_jog_is_judged_by_direction_and_distance(wanted, moved, level, words):
    cfg = load_config()
    c = Commissioning.__new__(Commissioning)
    c.cfg = cfg.hal.canopen
    r = Report()
    c._judge(r, 0, wanted, moved)
    assert r.lines[0].level == level and (words is None or words in r.lines[0].text)


def test_a_drive_profile_is_checked_against_each_drive_s_identity(tmp_path):
    """hal.toml says the drives are Nanotec's; the emulated ones say vendor 0: a mismatch, named with its fix."""
    cfg_dir = Path(load_config.__code__.co_filename).parent
    text = (cfg_dir / "hal.toml").read_text()
    for f in cfg_dir.glob("*.eds"):
        (tmp_path / f.name).write_text(f.read_text())
    for f in ("wrist.toml", "controller.toml"):
        (tmp_path / f).write_text((cfg_dir / f).read_text())
    marker = 'interface = "virtual"'
    assert marker in text
    (tmp_path / "hal.toml").write_text(text.replace(marker, 'profile = "nanotec"\n' + marker, 1))
    cfg = load_config(tmp_path)
    profile = cfg.hal.canopen.profile
    assert profile.name == "Nanotec" and profile.vendor_id == 0x26C and profile.interpolation_index == -3
    c = Commissioning(cfg.hal, cfg.wrist.limits, emulate=True)
    try:
        report = c.run()
    finally:
        c.close()
    lines = [(line.level, line.text) for line in report.lines]
    assert lines[1] == ("ok", "drive profile 'nanotec': Nanotec (drive-nanotec.toml)")
    assert lines[2][0] == "note" and lines[2][1].startswith("Nanotec: RPDO communication parameters without")
    fails = [line for line in report.lines if line.level == "FAIL"]
    assert [f.text for f in fails[:2]] == [
        "node 1 (axis 1): vendor 0x00000000 is not Nanotec's 0x0000026C (hal.toml profile = 'nanotec')",
        "node 2 (axis 2): vendor 0x00000000 is not Nanotec's 0x0000026C (hal.toml profile = 'nanotec')",
    ], report.render()
    assert "set profile in hal.toml to this drive's family" in fails[0].fix
    assert report.failed


@pytest.mark.parametrize(
    "lines, match",
    [
        (
            ('profile = "nanotec"', "cycle_period_s = 0.001", "cycle_period_s = 0.0005"),
            "not a whole number of 1..255 units of 10\\^-3 s",
        ),
        (('profile = "festo"',), "no drive profile 'festo' .*shipped: maxon-epos4, nanotec"),
    ],
)
def test_a_profile_is_checked_when_hal_toml_loads(tmp_path, lines, match):
    from wristctl.config import ConfigError
    from wristctl.config.hal import load_hal

    cfg_dir = Path(load_config.__code__.co_filename).parent
    text = (cfg_dir / "hal.toml").read_text()
    for f in cfg_dir.glob("*.eds"):
        (tmp_path / f.name).write_text(f.read_text())
    text = text.replace('interface = "virtual"', lines[0] + '\ninterface = "virtual"', 1)
    if len(lines) == 3:
        assert lines[1] in text
        text = text.replace(lines[1], lines[2], 1)
    (tmp_path / "hal.toml").write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_hal(tmp_path / "hal.toml")


# ------------------------------------------------------------------ the drive profiles' families, emulated
EDS_LINE = 'eds = ["cia402-emulator.eds", "cia402-emulator.eds"]  # EDS/DCF per drive (paths from this folder)'
EPOS4_HOMING = "-4, -3, -2, -1, 1, 2, 7, 11, 17, 18, 23, 27, 33, 34, 37"
NO_WATCHDOG = (
    "RPDO1 has no event timer (0x1400:05) and the drive consumes no heartbeat (0x1016:01), in its EDS: it cannot "
    "watch the setpoint stream, and wristctl drives a drive only with a watchdog (rpdo_timeout_s)"
)


def config_dir(tmp_path: Path, *replacements: tuple[str, str]) -> Path:
    """A copy of the shipped configuration folder with hal.toml's lines replaced."""
    from wristctl.config import DEFAULT_DIR

    for f in DEFAULT_DIR.iterdir():
        if f.is_file():
            (tmp_path / f.name).write_bytes(f.read_bytes())
    text = (tmp_path / "hal.toml").read_text()
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new, 1)
    (tmp_path / "hal.toml").write_text(text)
    return tmp_path


def commission_of(directory: Path) -> Report:
    cfg = load_config(directory)
    c = Commissioning(cfg.hal, cfg.wrist.limits, emulate=True)
    try:
        return c.run()
    finally:
        c.close()


def test_the_report_of_emulated_epos4_drives_line_by_line(tmp_path):
    """profile = "maxon-epos4" and its EDS: the identity and homing methods match, 0x6066 is not written (fixed
    at 0), and RPDO1 without an event timer is watched through the master's heartbeat (0x1016:01, 0x6007)."""
    report = commission_of(
        config_dir(tmp_path, (EDS_LINE, 'profile = "maxon-epos4"'), ("homing_method = 21 ", "homing_method = 37 "))
    )
    notes = [("note", re.escape(f"maxon EPOS4: {n}")) for n in load_config(tmp_path).hal.canopen.profile.notes]
    assert len(notes) == 5
    expected = [BUS, ("ok", re.escape("drive profile 'maxon-epos4': maxon EPOS4 (drive-maxon-epos4.toml)")), *notes]
    for nid in (1, 2):
        who = re.escape(f"node {nid} (axis {nid}): ")
        expected += [
            ("ok", who + r"device type 0x00020192: CiA 402 drive"),
            (
                "ok",
                who + r"identity 0x1018: vendor 0x000000FB, product 0x60500000, revision 0x01700000, serial 0x00000000",
            ),
            ("ok", who + re.escape("product 0x60500000 is the profiled model's (drive-maxon-epos4.toml)")),
            ("ok", who + re.escape("vendor 0x000000FB is maxon EPOS4's (profile 'maxon-epos4')")),
            ("ok", who + re.escape("supported modes 0x6502 = 0x000003A5 (CSP, homing, CSV, CST, PP)")),
            ("ok", who + re.escape(f"supported homing methods 0x60E3: {EPOS4_HOMING}; homing_method = 37 among them")),
            ("note", who + r"heartbeat off \(0x1017 = 0\): set-up turns it on"),
        ]
    for nid in (1, 2):
        who = re.escape(f"node {nid} (axis {nid}): ")
        lines = node_lines(nid, nid)
        fixed = "0x6066 following error time out is fixed at 0 on this drive: it faults as soon as the following error"
        lines.insert(
            1, ("note", who + re.escape(f"{fixed} exceeds the window (following_error_time_s = 0.05 not written)"))
        )
        lines = [line for line in lines if r"0x6066 following error time out \(ms" not in line[1]]
        lines = [(lvl, text.replace(r"= 21\) = 21", r"= 37\) = 37")) for lvl, text in lines]
        at = next(k for k, line in enumerate(lines) if "RPDO1 COB-ID" in line[1])
        lines[at] = (
            "ok",
            who
            + re.escape(
                f"RPDO1 COB-ID 0x{0x200 + nid:03X}, synchronous, maps 0x6040, 0x607A, 0x6060, no event timer "
                "(0x1400:05): the drive watches the master's heartbeat (0x1016:01)"
            ),
        )
        consumer = (127 << 16) | 100
        lines[at:at] = [
            (
                "ok",
                who
                + re.escape(
                    "0x1016:01 consumer heartbeat time: node 127's within 100 ms, the drive's watchdog "
                    f"(master_node_id, rpdo_timeout_s = 0.1) = {consumer}"
                ),
            ),
            ("ok", who + re.escape("0x6007 abort connection option code: fault = 1")),
        ]
        expected += lines
    check(report, [*expected, ("ok", "commissioning passed")])


def test_a_wrong_profile_fails_each_drive_s_identity_naming_the_fix(tmp_path):
    """EPOS4 drives, hal.toml saying they are Nanotec's: each vendor is a failure; hal.toml's homing method 21,
    which the drives do not offer, another (a mismatch between the drive and hal.toml)."""
    report = commission_of(
        config_dir(
            tmp_path, (EDS_LINE, 'profile = "nanotec"\neds = ["drive-maxon-epos4.eds", "drive-maxon-epos4.eds"]')
        )
    )
    fails = [(line.text, line.fix) for line in report.lines if line.level == "FAIL"]
    vendor = "vendor 0x000000FB is not Nanotec's 0x0000026C (hal.toml profile = 'nanotec')"
    homing = f"supported homing methods 0x60E3: {EPOS4_HOMING}; not homing_method = 21 (hal.toml)"
    assert [text for text, _ in fails] == [
        f"node 1 (axis 1): {vendor}",
        f"node 1 (axis 1): {homing}",
        f"node 2 (axis 2): {vendor}",
        f"node 2 (axis 2): {homing}",
        "commissioning found problems (above)",
    ], report.render()
    assert "set profile in hal.toml to this drive's family" in fails[0][1] and "drive-nanotec.toml" in fails[0][1]
    assert fails[1][1] == "set homing_method in hal.toml to one the drive offers, for the switches the axes have"
    assert not any("product" in line.text for line in report.lines if line.level != "ok")  # (another vendor's)


def test_a_profile_s_homing_list_the_drive_contradicts_is_a_note_naming_the_profile(tmp_path):
    drive = tmp_path / "drive-lab.toml"
    (tmp_path / "x").mkdir()
    directory = config_dir(
        tmp_path / "x",
        (EDS_LINE, 'profile = "lab"\neds = ["drive-maxon-epos4.eds", "drive-maxon-epos4.eds"]'),
        ("homing_method = 21 ", "homing_method = 37 "),
    )
    drive.write_text('name = "Lab drive"\nhoming_methods = [35, 37]\n')
    (directory / "drive-lab.toml").write_text(drive.read_text())
    report = commission_of(directory)
    notes = [line.text for line in report.lines if line.level == "note" and "lists homing methods" in line.text]
    assert notes == [
        f"node {n} (axis {n}): drive-lab.toml lists homing methods 35, 37, the drive offers others: correct "
        "homing_methods in drive-lab.toml (its firmware's)"
        for n in (1, 2)
    ], report.render()


def test_a_drive_without_0x60e3_says_its_homing_method_is_unchecked_when_a_profile_is_set(tmp_path):
    report = commission_of(
        config_dir(tmp_path, (EDS_LINE, 'profile = "nanotec"\neds = ["drive-nanotec.eds", "drive-nanotec.eds"]'))
    )
    said = [line for line in report.lines if "does not list its homing methods" in line.text]
    assert [(line.level, line.text) for line in said] == [
        (
            "note",
            f"node {n} (axis {n}): the drive does not list its homing methods (no 0x60E3 in its EDS): homing_method = "
            "21 checked against nothing; its manual's 0x6098 table says",
        )
        for n in (1, 2)
    ], report.render()
    ok = {(line.level, line.text) for line in report.lines}
    for n in (1, 2):
        assert ("ok", f"node {n} (axis {n}): vendor 0x0000026C is Nanotec's (profile 'nanotec')") in ok
        assert ("ok", f"node {n} (axis {n}): product 0x00000011 is the profiled model's (drive-nanotec.toml)") in ok
        assert ("ok", f"node {n} (axis {n}): device type 0x00060192: CiA 402 drive") in ok


def test_a_profile_s_own_eds_is_used_when_hal_toml_names_none(tmp_path):
    cfg = load_config(config_dir(tmp_path, (EDS_LINE, 'profile = "nanotec"')))
    assert cfg.hal.canopen.eds == (cfg.hal.canopen.profile.eds,) * 2
    assert cfg.hal.canopen.eds[0].name == "drive-nanotec.eds"


def test_a_bus_log_whose_suffix_no_logger_writes_is_refused_when_hal_toml_loads(tmp_path):
    from wristctl.config import ConfigError

    directory = config_dir(tmp_path, ('# bus_log = "canopen-bus.asc"', 'bus_log = "canopen-bus.txt"'))
    with pytest.raises(
        ConfigError, match=r"bus_log: 'canopen-bus.txt': the suffix chooses the format, '.txt' is not one of"
    ):
        load_config(directory)


def test_a_drive_with_no_watchdog_at_all_fails_naming_the_fix(tmp_path):
    """An EDS whose RPDOs have no event timer and which consumes no heartbeat: RPDO1's line says so."""
    directory = config_dir(tmp_path, (EDS_LINE, 'eds = ["unwatched.eds", "unwatched.eds"]'))
    text = (directory / "drive-nanotec.eds").read_text()
    start, end = text.index("[1016]"), text.index("[1017]")
    (directory / "unwatched.eds").write_text(text[:start] + text[end:])
    report = commission_of(directory)
    fails = [line for line in report.lines if line.level == "FAIL"]
    assert [f.text for f in fails] == [
        "node 1 (axis 1): " + NO_WATCHDOG,
        "node 2 (axis 2): " + NO_WATCHDOG,
        "commissioning found problems (above)",
    ], report.render()
    assert "`wristctl run` refuses this one" in fails[0].fix and "0x1016" in fails[0].fix


# ------------------------------------------------------------------ the rest of the report's lines, each made to happen
def edited_eds(directory: Path, name: str, section: str, **values: str) -> Path:
    """A copy of the emulator's EDS with keys of one object set (a drive that differs from the shipped one)."""
    text = (directory / "cia402-emulator.eds").read_text()
    start = text.index(f"[{section}]\n")
    end = text.find("\n\n", start)
    end = len(text.rstrip("\n")) if end < 0 else end  # (the file's last object)
    lines = text[start:end].split("\n")
    for key, value in values.items():
        lines = [line for line in lines if not line.startswith(key + "=")] + [f"{key}={value}"]
    (directory / name).write_text(text[:start] + "\n".join(lines) + text[end:])
    return directory / name


@pytest.mark.parametrize(
    "section, values, fails",
    [
        (
            "1000",
            {"DefaultValue": "0x00020191"},
            [
                (
                    "node 1 (axis 1): device type 0x00020191 is not a CiA 402 drive (profile 401)",
                    "node_ids in hal.toml: is node 1 the drive of axis 1?",
                )
            ],
        ),
        (
            "6502",
            {"DefaultValue": "0x00000025"},
            [
                (
                    "node 1 (axis 1): supported modes 0x6502 = 0x00000025 lack cyclic synchronous position (bit 7) or "
                    "homing (bit 5)",
                    "wristctl drives CSP (mode 8) and homes in mode 6: use a drive (or firmware) that has both",
                )
            ],
        ),
        (
            "6065",
            {"HighLimit": "1000", "DefaultValue": "1000"},
            [
                (
                    "node 1 (axis 1): cannot write 0x6065 = 2458: Code 0x06090031, Value of parameter written too high",
                    "the drive clamps the window: set following_error to a value within its range",
                ),
                (
                    "node 1 (axis 1): 0x6065 following error window (counts; following_error = 0.3 mm): the drive "
                    "holds 1000 after set-up wrote 2458",
                    "the drive clamps the window: set following_error to a value within its range",
                ),
            ],
        ),
    ],
)
def test_a_drive_that_differs_from_hal_toml_fails_on_the_line_of_the_object_with_its_fix(
    tmp_path, section, values, fails
):
    directory = config_dir(tmp_path, (EDS_LINE, 'eds = ["odd.eds", "cia402-emulator.eds"]'))
    edited_eds(directory, "odd.eds", section, **values)
    report = commission_of(directory)
    got = [(line.text, line.fix) for line in report.lines if line.level == "FAIL"]
    assert got == [*fails, ("commissioning found problems (above)", None)], report.render()


def test_a_drive_that_does_not_answer_fails_its_scan_and_nothing_is_jogged():
    cfg = load_config()
    hal = dataclasses.replace(cfg.hal, canopen=dataclasses.replace(cfg.hal.canopen, sdo_timeout_s=0.2))
    c = Commissioning(hal, cfg.wrist.limits, emulate=True)
    try:
        c.emulator.inject_bus_silence(1)
        report = c.run(jog=True)
    finally:
        c.close()
    fails = [(line.text, line.fix) for line in report.lines if line.level == "FAIL"]
    assert fails == [
        (
            "node 2 (axis 2): no answer to an SDO read of the device type 0x1000 (No SDO response received)",
            "check the drive is powered and on the bus, its node id is 2 (node_ids in hal.toml) and its bit rate "
            "1000000, and the bus is terminated (120 ohm at both ends)",
        ),
        ("jog not done: a check above failed", "mend the failures above, then run --jog again"),
        ("commissioning found problems (above)", None),
    ], report.render()
    assert not any(line.text.startswith("node 2 (axis 2): 0x") for line in report.lines)  # no set-up of node 2
    assert not any(line.text.startswith("jog axis") for line in report.lines)


def test_a_drive_whose_heartbeat_already_runs_says_its_period_and_state_and_one_that_stopped_fails():
    cfg = load_config()
    c = Commissioning(cfg.hal, cfg.wrist.limits, emulate=True)
    try:
        assert not c.run().failed  # set-up turns the heartbeats on (0x1017 = 20 ms)
        again = c.run(read_only=True)
        c.emulator.inject_heartbeat_loss(0)
        stopped = c.run(read_only=True)
    finally:
        c.close()
    for n in (1, 2):
        assert ("ok", f"node {n} (axis {n}): heartbeat every 20 ms (0x1017), NMT state PRE-OPERATIONAL") in [
            (line.level, line.text) for line in again.lines
        ], again.render()
    fails = [(line.text, line.fix) for line in stopped.lines if line.level == "FAIL"]
    assert fails == [
        ("node 1 (axis 1): 0x1017 = 20 ms but no heartbeat heard", "check the drive's heartbeat producer"),
        ("commissioning found problems (above)", None),
    ], stopped.render()


def test_another_model_of_the_profiled_family_is_a_note(tmp_path):
    directory = config_dir(
        tmp_path,
        (EDS_LINE, 'profile = "lab"\neds = ["drive-maxon-epos4.eds", "drive-maxon-epos4.eds"]'),
        ("homing_method = 21 ", "homing_method = 37 "),
    )
    (directory / "drive-lab.toml").write_text('name = "Lab EPOS4"\nvendor_id = 0xFB\nproduct_code = 0x12345678\n')
    report = commission_of(directory)
    lines = [(line.level, line.text) for line in report.lines]
    for n in (1, 2):
        assert (
            "note",
            f"node {n} (axis {n}): product 0x60500000 is not the profiled model's 0x12345678 (drive-lab.toml): "
            "another Lab EPOS4 model; its EDS may differ from the profile's",
        ) in lines, report.render()
        assert ("ok", f"node {n} (axis {n}): vendor 0x000000FB is Lab EPOS4's (profile 'lab')") in lines
    assert not report.failed


def test_jog_moves_emulated_epos4_drives_that_watch_the_master_s_heartbeat(tmp_path):
    """--jog drives them through the backend itself: their watchdog is the master's heartbeat, which the jog
    produces while it moves them and turns off after (0x1016:01 = 0)."""
    directory = config_dir(
        tmp_path, (EDS_LINE, 'profile = "maxon-epos4"'), ("homing_method = 21 ", "homing_method = 37 ")
    )
    cfg = load_config(directory)
    c = Commissioning(cfg.hal, cfg.wrist.limits, emulate=True, bus_log=tmp_path / "jog.log")
    try:
        report = c.run(jog=True)
        consumers = [d._value(0x1016, 1) for d in c.emulator.drives]
    finally:
        c.close()
    import can

    beats = [m for m in can.LogReader(str(tmp_path / "jog.log")) if m.arbitration_id == 0x700 + 127]
    assert len(beats) >= 10 and all(bytes(m.data) == b"\x05" for m in beats)  # the master's, every 20 ms
    jogs = [(line.level, line.text) for line in report.lines if line.text.startswith("jog")]
    assert jogs == [("ok", f"jog axis {a} {d}0.100 mm: measured {d}0.1000 mm") for a in (1, 2) for d in "+-"], (
        report.render()
    )
    assert report.lines[-1].text == "commissioning passed" and consumers == [0, 0]
