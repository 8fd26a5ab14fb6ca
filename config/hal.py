"""Configuration of the motor backend (``hal.toml``): which backend, the simulated drive's parameters,
and the CANopen CiA 402 drives' (``[canopen]``)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from wristctl.config.errors import ConfigError
from wristctl.config.reader import Section, read_toml


@dataclass(frozen=True)
class SimDriveConfig:
    """Parameters of the simulated lead-screw drive (one set for both axes).

    Attributes
    ----------
    pitch : float
        Lead-screw pitch (mm per revolution).
    encoder_counts : int
        Encoder counts per motor revolution; positions are quantised to pitch / encoder_counts.
    servo_bandwidth_hz : float
        Closed-loop bandwidth of the position servo (Hz).
    max_velocity, max_acceleration : float
        Saturation of the motor (mm/s, mm/s^2).
    backlash : float
        Dead band between motor and wire (mm).
    limit_switch_margin, hard_stop_margin : float
        Limit switches and hard stops beyond the software limit (mm); the stop is beyond the switch.
    following_error, following_error_time_s : float
        A following error above the threshold (mm) for longer than the time (s) is a fault.
    watchdog_timeout_s : float
        Enabled with no write for longer than this: the drive holds and faults.
    homing_speed : float
        Search speed of the homing motion (mm/s).
    substep_s : float
        Internal integration step (s).
    initial_position : tuple of 2 float
        Screw positions at power-on relative to the home flags (mm).
    seed : int
        Seed of injected encoder noise.
    """

    pitch: float
    encoder_counts: int
    servo_bandwidth_hz: float
    max_velocity: float
    max_acceleration: float
    backlash: float
    limit_switch_margin: float
    hard_stop_margin: float
    following_error: float
    following_error_time_s: float
    watchdog_timeout_s: float
    homing_speed: float
    substep_s: float
    initial_position: tuple[float, float]
    seed: int


#: [canopen.emulation]: each variant's choices (docs/canopen.md, "The emulator's variants")
RPDO_DEADLINES = ("operational", "enabled")
EMCY_CLEARS = ("cause", "reset")
HOMING_ATTAINED = ("cleared", "kept")
HEARTBEAT_CONSUMERS = ("syncs", "time")
#: a bus log's format is its file's suffix, one of python-can's loggers (.log is candump's)
LOG_SUFFIXES = (".asc", ".blf", ".log", ".csv", ".trc")


@dataclass(frozen=True)
class DriveVariant:
    """How one emulated drive reads CiA 301 / CiA 402 where real drives differ (``[canopen.emulation]``).

    Attributes
    ----------
    rpdo_deadline : str
        ``operational``: the RPDO event timer (0x1400:05) is watched in NMT operational, from the first
        RPDO after the start (CiA 301); ``enabled``: only in operation enabled.
    emcy_clear : str
        ``cause``: EMCY 0x0000 when the cause clears; ``reset``: at the fault reset that clears it.
    interpolation_index : int or None
        None: 0x60C2:02 takes any index; an integer: fixed at it (a write of another is refused).
    homing_attained : str
        ``cleared``: statusword bit 12 cleared at a homing's start; ``kept``: the previous homing's kept
        until the new one moves.
    quick_stop_option : int or None
        0x605A at power-on (0..8); None: the EDS default.
    heartbeat_consumer : str
        ``syncs``: the consumer of the master's heartbeat (0x1016) counts the time in SYNC periods, as the
        emulator's clock does; ``time``: in real time, as a drive's firmware counts its ms.
    nmt_start_syncs : int
        SYNC periods the drive takes to become NMT operational after an NMT start, its heartbeats saying
        pre-operational meanwhile (CiA 301 bounds no such time); 0: at once.
    """

    rpdo_deadline: str = "operational"
    emcy_clear: str = "cause"
    interpolation_index: int | None = None
    homing_attained: str = "cleared"
    quick_stop_option: int | None = None
    heartbeat_consumer: str = "syncs"
    nmt_start_syncs: int = 0


@dataclass(frozen=True)
class DriveProfile:
    """A drive family's known values (``config/drive-NAME.toml``, picked by ``[canopen] profile = "NAME"``).

    Attributes
    ----------
    key : str
        NAME, as hal.toml gives it. name : str, the family's name.
    source : Path
        The profile's file.
    vendor_id : int or None
        0x1018:01 of the family's drives (`wristctl canopen` compares each drive's).
    product_code : int or None
        0x1018:02 of the profiled model (another model of the family is a note, not a failure).
    eds : Path or None
        The family's EDS shipped beside the profile (``eds = "FILE"``, from the profile's folder): hal.toml's
        [canopen] eds when it names none.
    interpolation_index : int or None
        The 0x60C2:02 the family takes (cycle_period_s must be a whole number of its unit).
    homing_methods : tuple of int, or None
        The 0x6098 methods the family offers (homing_method must be one), where known.
    notes : tuple of str
        What to set on the drive, said by `wristctl canopen`.
    """

    key: str
    name: str
    source: Path
    vendor_id: int | None = None
    product_code: int | None = None
    eds: Path | None = None
    interpolation_index: int | None = None
    homing_methods: tuple[int, ...] | None = None
    notes: tuple[str, ...] = ()


def load_profile(key: str, directory: Path, where: str) -> DriveProfile:
    """``drive-KEY.toml`` of the configuration directory, else of the embedded one."""
    names = [directory / f"drive-{key}.toml", Path(__file__).parent / f"drive-{key}.toml"]
    path = next((p for p in names if p.is_file()), None)
    if path is None or not key.replace("-", "").isalnum():
        shipped = sorted(p.stem.removeprefix("drive-") for p in Path(__file__).parent.glob("drive-*.toml"))
        raise ConfigError(
            f"{where}: no drive profile {key!r} (no {names[0].name} here or shipped); shipped: {', '.join(shipped)}"
        )
    s = read_toml(path)
    ids = s.raw("homing_methods") if s.has("homing_methods") else None
    if ids is not None and not (
        isinstance(ids, list) and all(isinstance(m, int) and not isinstance(m, bool) and -128 <= m <= 127 for m in ids)
    ):
        raise ConfigError(f"{s.where('homing_methods')}: must be a list of CiA 402 homing methods, got {ids!r}")
    eds = path.parent / s.string("eds") if s.has("eds") else None
    if eds is not None and not eds.is_file():
        raise ConfigError(f"{s.where('eds')}: {str(eds)!r} is not a file")
    profile = DriveProfile(
        key=key,
        name=s.string("name"),
        source=path,
        vendor_id=s.integer("vendor_id", minimum=0, maximum=2**32 - 1) if s.has("vendor_id") else None,
        product_code=s.integer("product_code", minimum=0, maximum=2**32 - 1) if s.has("product_code") else None,
        eds=eds,
        interpolation_index=s.integer("interpolation_index", minimum=-6, maximum=0)
        if s.has("interpolation_index")
        else None,
        homing_methods=tuple(ids) if ids is not None else None,
        notes=tuple(s.strings("notes")) if s.has("notes") else (),
    )
    s.finish()
    return profile


@dataclass(frozen=True)
class CanOpenConfig:
    """The CANopen bus and its two CiA 402 drives (``[canopen]``; hal.canopen, README "A real drive").

    Attributes
    ----------
    interface, channel : str
        python-can interface (socketcan, pcan, kvaser, virtual, ...) and channel (``can0``; for
        ``virtual``, the in-process bus name).
    bitrate : int
        Bit rate (bit/s); socketcan takes it from ``ip link`` instead.
    node_ids : tuple of 2 int
        Node id of the drive of axis 1 and of axis 2.
    eds : tuple of 2 Path
        EDS or DCF file of each drive (relative paths from the configuration directory); optional with a
        profile that ships its family's EDS (then that one for both).
    encoder_counts, gear_ratio, pitch : float
        Counts per motor revolution, motor revolutions per screw revolution, mm per screw
        revolution: counts per mm = encoder_counts * gear_ratio / pitch.
    cycle_period_s : float
        The SYNC period: the controller's loop period (written to 0x1006 and 0x60C2).
    homing_method : int
        CiA 402 homing method (0x6098); the emulator knows 21 (home switch) and 37 (here).
    homing_speed, homing_latch_speed, homing_acceleration : float
        Search for the switch, search for zero (mm/s), acceleration (mm/s^2) (0x6099, 0x609A).
    following_error, following_error_time_s : float
        The drive's following-error window (mm, 0x6065) and time (s, 0x6066).
    heartbeat_period_s, heartbeat_timeout_s : float
        Each drive's heartbeat producer time (0x1017), and how long without one is a fault here.
    stale_syncs : int
        That many SYNCs in a row without a TPDO from a drive is a communication fault.
    rpdo_timeout_s : float
        The drive's watchdog: no RPDO for this long is its fault (0x1400:05); on a drive whose RPDOs have
        no event timer, no heartbeat of the master's for this long (its consumer heartbeat 0x1016).
    master_node_id : int
        The node id of wristctl's own heartbeat (0x700 + it), produced for drives that watch it instead of
        an RPDO deadline (optional, default 127; not one of node_ids).
    enable_timeout_s : float
        Longest the CiA 402 state machine may take to reach operation enabled.
    sdo_timeout_s : float
        Answer time of each SDO at configuration (outside the loop).
    bus_options : dict
        Further keyword arguments of python-can's bus (optional table ``[canopen.bus_options]``):
        ``port`` of ``udp_multicast``, ``fd`` of ``pcan``, ...; python-can validates them.
    emulation : tuple of 2 DriveVariant
        How each emulated drive reads the standards (optional table ``[canopen.emulation]``; only
        hal.canopen.emulator uses it).
    profile : DriveProfile or None
        The drive family's profile (optional ``profile = "NAME"``: ``config/drive-NAME.toml``).
    bus_log : Path or None
        Record every frame of the backend's bus there with python-can's logger (optional; the suffix
        chooses: .asc, .blf, .log candump, .csv; relative paths from the current directory).
    """

    interface: str
    channel: str
    bitrate: int
    node_ids: tuple[int, int]
    eds: tuple[Path, Path]
    encoder_counts: float
    gear_ratio: float
    pitch: float
    cycle_period_s: float
    homing_method: int
    homing_speed: float
    homing_latch_speed: float
    homing_acceleration: float
    following_error: float
    following_error_time_s: float
    heartbeat_period_s: float
    heartbeat_timeout_s: float
    stale_syncs: int
    rpdo_timeout_s: float
    enable_timeout_s: float
    sdo_timeout_s: float
    master_node_id: int = 127
    bus_options: dict[str, Any] = field(default_factory=dict)
    emulation: tuple[DriveVariant, DriveVariant] = (DriveVariant(), DriveVariant())
    bus_log: Path | None = None
    profile: DriveProfile | None = None

    @property
    def counts_per_mm(self) -> float:
        return self.encoder_counts * self.gear_ratio / self.pitch


@dataclass(frozen=True)
class HalConfig:
    """Which backend to build, and its own configuration table (parsed by the backend's class)."""

    backend: str
    sim: SimDriveConfig
    tables: dict[str, Any]
    canopen: CanOpenConfig | None = None


#: Bounds of the values a safety depends on (docs/configuration.md gives the reason of each).
#: A following error beyond this (mm) is a fault: at least 0.01 mm (80 counts of an 8192-count/mm encoder,
#: clear of quantisation and noise), at most 1 mm (a third of the +/-3 mm joint range; a stalled axis
#: further behind than that is no longer following).
FOLLOWING_ERROR_MM = (0.01, 1.0)
#: ... for longer than this (s): at least a 1 kHz loop period, at most 1 s.
FOLLOWING_ERROR_TIME_S = (0.001, 1.0)
#: A drive's watchdog, a lost heartbeat, stale SYNCs (s): at least 1 ms (the loop's period), at most 1 s
#: (as the controller's command_timeout_s: no peer is taken for alive longer than that).
LOST_PEER_S = (0.001, 1.0)
#: Limit switches and hard stops beyond the joint limit (mm): at least 0.01 mm, at most 1 mm (a third of
#: the joint range: a switch further out never trips before the wires are overstretched).
STOP_MARGIN_MM = (0.01, 1.0)
#: SYNCs in a row without a TPDO before a communication fault (also at most LOST_PEER_S[1] of them).
STALE_SYNCS_MAX = 10000
#: Homing search speed (mm/s): at least 0.01 mm/s (the 6 mm stroke in 10 minutes), at most 50 mm/s.
HOMING_SPEED_MM_S = (0.01, 50.0)


def with_canopen(hal: HalConfig, command: str, **changes: Any) -> HalConfig:
    """`hal` with the given [canopen] keys replaced (those given as None kept): a command line's options
    over hal.toml. ConfigError naming `command` when hal.toml has no [canopen] table."""
    if hal.canopen is None:
        raise ConfigError(f"hal.toml: {command} needs a [canopen] table (docs/canopen.md); nothing was done")
    given = {k: v for k, v in changes.items() if v is not None}
    return replace(hal, canopen=replace(hal.canopen, **given)) if given else hal


def parse_sim(s: Section) -> SimDriveConfig:
    cfg = SimDriveConfig(
        pitch=s.number("pitch", minimum=1e-3, maximum=100.0),
        encoder_counts=s.integer("encoder_counts", minimum=1, maximum=2**31),
        servo_bandwidth_hz=s.number("servo_bandwidth_hz", positive=True),
        max_velocity=s.number("max_velocity", positive=True, maximum=1e3),  # as controller.toml [motion]
        max_acceleration=s.number("max_acceleration", positive=True, maximum=1e6),
        backlash=s.number("backlash", nonnegative=True, maximum=1.0),
        limit_switch_margin=s.number("limit_switch_margin", minimum=STOP_MARGIN_MM[0], maximum=STOP_MARGIN_MM[1]),
        hard_stop_margin=s.number("hard_stop_margin", minimum=STOP_MARGIN_MM[0], maximum=STOP_MARGIN_MM[1]),
        following_error=s.number("following_error", minimum=FOLLOWING_ERROR_MM[0], maximum=FOLLOWING_ERROR_MM[1]),
        following_error_time_s=s.number(
            "following_error_time_s", minimum=FOLLOWING_ERROR_TIME_S[0], maximum=FOLLOWING_ERROR_TIME_S[1]
        ),
        watchdog_timeout_s=s.number("watchdog_timeout_s", minimum=LOST_PEER_S[0], maximum=LOST_PEER_S[1]),
        homing_speed=s.number("homing_speed", minimum=HOMING_SPEED_MM_S[0], maximum=HOMING_SPEED_MM_S[1]),
        substep_s=s.number("substep_s", minimum=1e-5, maximum=0.01),  # at most 100 sub-steps a millisecond
        initial_position=s.numbers("initial_position", 2, minimum=-10.0, maximum=10.0),  # type: ignore[arg-type]
        seed=s.integer("seed", minimum=0, maximum=2**63 - 1),
    )
    if not 2 * math.pi * cfg.servo_bandwidth_hz * cfg.substep_s <= 0.5:
        raise ConfigError(
            f"{s.where('servo_bandwidth_hz')}: {cfg.servo_bandwidth_hz!r} Hz is too fast for substep_s "
            f"{cfg.substep_s!r} s (2 pi f substep_s must be at most 0.5, or the integration is unstable)"
        )
    if not cfg.hard_stop_margin > cfg.limit_switch_margin:
        raise ConfigError(
            f"{s.where('hard_stop_margin')}: {cfg.hard_stop_margin!r} mm must exceed limit_switch_margin "
            f"{cfg.limit_switch_margin!r} mm (the switch trips before the stop)"
        )
    if cfg.homing_speed > cfg.max_velocity:
        raise ConfigError(
            f"{s.where('homing_speed')}: {cfg.homing_speed!r} mm/s exceeds the drive's max_velocity "
            f"{cfg.max_velocity!r} mm/s"
        )
    s.finish()
    return cfg


def check_sim(sim: SimDriveConfig, source: str = "--set") -> None:
    """Check a simulated drive's settings made in code (the overrides of a run or a sweep) as hal.toml's
    ``[sim]`` is checked; ConfigError naming `source`, the key and the value."""
    data = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(sim).items()}
    parse_sim(Section(data, source, "hal.sim"))


def check_profile(cfg: CanOpenConfig, s: Section) -> None:
    """hal.toml's [canopen] against its drive profile: the homing method, the period's 0x60C2 unit."""
    p = cfg.profile
    if p is None:
        return
    if p.homing_methods is not None and cfg.homing_method not in p.homing_methods:
        raise ConfigError(
            f"{s.where('homing_method')}: {cfg.homing_method} is not a homing method of {p.name} "
            f"({p.source.name}: {', '.join(map(str, p.homing_methods))})"
        )
    if p.interpolation_index is not None:
        units = cfg.cycle_period_s / 10.0**p.interpolation_index
        if abs(units - round(units)) > 1e-6 or not 1 <= round(units) <= 255:
            raise ConfigError(
                f"{s.where('cycle_period_s')}: {cfg.cycle_period_s!r} s is not a whole number of 1..255 units of "
                f"10^{p.interpolation_index} s, the only interpolation period unit (0x60C2:02) of {p.name} "
                f"({p.source.name}); controller.toml's rate_hz gives the period"
            )


def parse_emulation(s: Section) -> tuple[DriveVariant, DriveVariant]:
    """``[canopen.emulation]``: each key one value for both emulated drives, or [axis 1, axis 2]."""

    def per_node(key: str, check: Any) -> tuple[Any, Any]:
        if not s.has(key):
            default = getattr(DriveVariant(), key)
            return default, default
        value = s.raw(key)
        values = value if isinstance(value, list) else [value, value]
        if len(values) != 2:
            raise ConfigError(f"{s.where(key)}: one value, or one per axis (2), got {value!r}")
        return check(s.where(key), values[0]), check(s.where(key), values[1])

    def choice(choices: tuple[str, ...]) -> Any:
        def check(where: str, v: Any) -> str:
            if v not in choices:
                raise ConfigError(f"{where}: {v!r} is not one of {', '.join(choices)}")
            return str(v)

        return check

    def integer(lo: int, hi: int, none: str) -> Any:
        def check(where: str, v: Any) -> int | None:
            if v == none:
                return None
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ConfigError(f"{where}: {v!r} must be {none!r} or an integer in {lo}..{hi}")
            return v

        return check

    columns = {
        "rpdo_deadline": per_node("rpdo_deadline", choice(RPDO_DEADLINES)),
        "emcy_clear": per_node("emcy_clear", choice(EMCY_CLEARS)),
        "interpolation_index": per_node("interpolation_index", integer(-6, 0, "any")),
        "homing_attained": per_node("homing_attained", choice(HOMING_ATTAINED)),
        "quick_stop_option": per_node("quick_stop_option", integer(0, 8, "eds")),
        "heartbeat_consumer": per_node("heartbeat_consumer", choice(HEARTBEAT_CONSUMERS)),
        "nmt_start_syncs": per_node("nmt_start_syncs", lambda w, v: integer(0, 1000, "at-once")(w, v) or 0),
    }
    s.finish()
    return (
        DriveVariant(**{k: v[0] for k, v in columns.items()}),
        DriveVariant(**{k: v[1] for k, v in columns.items()}),
    )


def parse_canopen(s: Section, directory: Path) -> CanOpenConfig:
    ids = s.raw("node_ids")
    if (
        not isinstance(ids, list)
        or len(ids) != 2
        or not all(isinstance(i, int) and not isinstance(i, bool) and 1 <= i <= 127 for i in ids)
        or ids[0] == ids[1]
    ):
        raise ConfigError(f"{s.where('node_ids')}: must be two different node ids in 1..127, got {ids!r}")
    profile = load_profile(s.string("profile"), directory, s.where("profile")) if s.has("profile") else None
    if s.has("eds") or profile is None or profile.eds is None:
        eds = s.strings("eds")
        if len(eds) != 2:
            raise ConfigError(f"{s.where('eds')}: must name one EDS/DCF file per axis (2), got {eds!r}")
        files = tuple(p if p.is_absolute() else directory / p for p in map(Path, eds))
    else:  # the profile's own EDS, for both axes
        files = (profile.eds, profile.eds)
    for k, f in enumerate(files):
        if not f.is_file():
            raise ConfigError(f"{s.where('eds')}[{k}]: {str(f)!r} is not a file")
    cfg = CanOpenConfig(
        interface=s.string("interface"),
        channel=s.string("channel"),
        bitrate=s.integer("bitrate", minimum=10_000, maximum=1_000_000),
        node_ids=(ids[0], ids[1]),
        eds=(files[0], files[1]),
        encoder_counts=s.number("encoder_counts", minimum=1.0, maximum=2.0**31),
        gear_ratio=s.number("gear_ratio", minimum=1e-3, maximum=1e4),
        pitch=s.number("pitch", minimum=1e-3, maximum=100.0),
        # the SYNC period is the loop's: 10 kHz to 10 Hz
        cycle_period_s=s.number("cycle_period_s", minimum=1e-4, maximum=0.1),
        homing_method=s.integer("homing_method", minimum=-128, maximum=127),
        homing_speed=s.number("homing_speed", minimum=HOMING_SPEED_MM_S[0], maximum=HOMING_SPEED_MM_S[1]),
        homing_latch_speed=s.number("homing_latch_speed", minimum=HOMING_SPEED_MM_S[0], maximum=HOMING_SPEED_MM_S[1]),
        homing_acceleration=s.number("homing_acceleration", minimum=1.0, maximum=1e6),
        following_error=s.number("following_error", minimum=FOLLOWING_ERROR_MM[0], maximum=FOLLOWING_ERROR_MM[1]),
        following_error_time_s=s.number(
            "following_error_time_s", minimum=FOLLOWING_ERROR_TIME_S[0], maximum=FOLLOWING_ERROR_TIME_S[1]
        ),
        heartbeat_period_s=s.number("heartbeat_period_s", minimum=LOST_PEER_S[0], maximum=LOST_PEER_S[1]),
        heartbeat_timeout_s=s.number("heartbeat_timeout_s", minimum=LOST_PEER_S[0], maximum=LOST_PEER_S[1]),
        stale_syncs=s.integer("stale_syncs", minimum=2, maximum=STALE_SYNCS_MAX),
        rpdo_timeout_s=s.number("rpdo_timeout_s", minimum=LOST_PEER_S[0], maximum=LOST_PEER_S[1]),
        enable_timeout_s=s.number("enable_timeout_s", minimum=0.01, maximum=10.0),
        sdo_timeout_s=s.number("sdo_timeout_s", minimum=0.001, maximum=10.0),
        master_node_id=s.integer("master_node_id", minimum=1, maximum=127) if s.has("master_node_id") else 127,
        bus_options=s.raw_table("bus_options") if s.has("bus_options") else {},
        emulation=parse_emulation(s.section("emulation")) if s.has("emulation") else (DriveVariant(), DriveVariant()),
        bus_log=Path(s.string("bus_log")) if s.has("bus_log") else None,
        profile=profile,
    )
    check_profile(cfg, s)
    if cfg.master_node_id in cfg.node_ids:
        raise ConfigError(
            f"{s.where('master_node_id')}: {cfg.master_node_id} is a drive's node id (node_ids = {list(cfg.node_ids)}): "
            "the master's heartbeat needs an id of its own"
        )
    if cfg.bus_log is not None and cfg.bus_log.suffix.lower() not in LOG_SUFFIXES:
        raise ConfigError(
            f"{s.where('bus_log')}: {str(cfg.bus_log)!r}: the suffix chooses the format, "
            f"{cfg.bus_log.suffix or 'none'!r} is not one of {', '.join(LOG_SUFFIXES)} (.log is candump's)"
        )
    if not cfg.heartbeat_timeout_s > cfg.heartbeat_period_s:
        raise ConfigError(
            f"{s.where('heartbeat_timeout_s')}: {cfg.heartbeat_timeout_s!r} s must exceed "
            f"heartbeat_period_s {cfg.heartbeat_period_s!r} s"
        )
    if cfg.stale_syncs * cfg.cycle_period_s > LOST_PEER_S[1]:
        raise ConfigError(
            f"{s.where('stale_syncs')}: {cfg.stale_syncs!r} SYNCs of cycle_period_s {cfg.cycle_period_s!r} s are "
            f"{cfg.stale_syncs * cfg.cycle_period_s:g} s, above the maximum {LOST_PEER_S[1]!r} s of a drive's silence"
        )
    if cfg.homing_latch_speed > cfg.homing_speed:
        raise ConfigError(
            f"{s.where('homing_latch_speed')}: {cfg.homing_latch_speed!r} mm/s exceeds homing_speed "
            f"{cfg.homing_speed!r} mm/s (the latch is the slow search)"
        )
    s.finish()
    return cfg


def parse_mechanics(s: Section) -> tuple[float, float]:
    """``[mechanics]``: the lead screws' dead band to compensate (mm) and the slew across it (mm/s)."""
    width = s.number("backlash", minimum=0.0, maximum=0.5)  # a dead band of 0.5 mm is a sixth of the joint range
    # at most 100 mm/s: 0.1 mm a 1 kHz tick, never a step the drive could not follow
    slew = s.number("backlash_slew", minimum=0.1, maximum=100.0)
    s.finish()
    if width > 0 and width / slew > 0.05:
        raise ConfigError(f"{s.where('backlash_slew')}: {slew!r} mm/s takes over 50 ms across {width!r} mm")
    return width, slew


#: The largest tip load the twin plant takes (hal.toml ``[plant] tip_load``): its force (N) and its moment
#: (N mm). The twin was solved at the straight pose and three corners of the +/-3 mm square under forces of
#: 0.01-2 N along x and -z and moments of 1-20 N mm about x, y and z, and converged in every case within a
#: few ms; the bounds keep a configured load within half of what was tried. The twin's wires do not buckle:
#: a real pushed wire may give way before these loads (docs/configuration.md).
TIP_FORCE_MAX_N = 1.0
TIP_MOMENT_MAX_NMM = 10.0


@dataclass(frozen=True)
class PlantSettings:
    """How the twin plant differs from every model, on purpose, and its tracker (hal.toml ``[plant]``).

    Attributes
    ----------
    wire_offset : tuple of 2 float
        A wire pair's pretension or slack (mm), added to where its drive has moved it.
    wire_gain : tuple of 2 float
        A wire pair's effective stroke per mm of its drive (its compliance under load).
    tracker_rate_hz, tracker_latency_s : float
        The simulated tip tracker's sample rate and latency (an electromagnetic tracker's: 40 Hz, 10 ms).
    tip_load : tuple of 6 float
        A load on the tip that the controller does not see, as tissue would press (fx, fy, fz in N; mx,
        my, mz in N mm; the base frame): the twin, and so the tracker, is solved under it.
    """

    wire_offset: tuple[float, float] = (0.0, 0.0)
    wire_gain: tuple[float, float] = (1.0, 1.0)
    tracker_rate_hz: float = 40.0
    tracker_latency_s: float = 0.010
    tip_load: tuple[float, float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def wires(self, q: tuple[float, float]) -> tuple[float, float]:
        """Where the wires really are (mm) when the drives have moved them to q."""
        return (
            self.wire_gain[0] * q[0] + self.wire_offset[0],
            self.wire_gain[1] * q[1] + self.wire_offset[1],
        )


def parse_plant(s: Section) -> PlantSettings:
    """``[plant]``: the twin plant's wires, its tip load (optional) and its simulated tracker, checked."""
    out = PlantSettings(
        # mm of pretension or slack: a sixth of the range
        wire_offset=tuple(s.numbers("wire_offset", 2, minimum=-0.5, maximum=0.5)),  # type: ignore[arg-type]
        # a wire pair's stroke per mm of its drive
        wire_gain=tuple(s.numbers("wire_gain", 2, minimum=0.5, maximum=2.0)),  # type: ignore[arg-type]
        tracker_rate_hz=s.number("tracker_rate_hz", minimum=1.0, maximum=1000.0),  # at most the loop's rate
        tracker_latency_s=s.number("tracker_latency_s", minimum=0.0, maximum=0.2),
        tip_load=tuple(s.numbers("tip_load", 6)) if s.has("tip_load") else (0.0,) * 6,  # type: ignore[arg-type]
    )
    s.finish()
    force, moment = math.hypot(*out.tip_load[:3]), math.hypot(*out.tip_load[3:])
    if force > TIP_FORCE_MAX_N or moment > TIP_MOMENT_MAX_NMM:
        raise ConfigError(
            f"{s.where('tip_load')}: {list(out.tip_load)!r}: a force of {force:.3g} N and a moment of "
            f"{moment:.3g} N mm; at most {TIP_FORCE_MAX_N:g} N and {TIP_MOMENT_MAX_NMM:g} N mm (the loads the twin "
            "was sized for)"
        )
    return out


#: hal.toml's tables that are checked here (the backends' own are their classes' to check).
_CHECKED = ("backend", "sim", "canopen", "mechanics", "plant")


def load_hal(path: Path) -> HalConfig:
    """Load and validate ``hal.toml`` (``[mechanics]`` and ``[plant]`` too: a file that loads is a file that runs)."""
    top = read_toml(path)
    backend = top.string("backend")
    sim = parse_sim(top.section("sim"))
    canopen = parse_canopen(top.section("canopen"), path.parent) if top.has("canopen") else None
    checked: dict[str, Any] = {}
    if top.has("mechanics"):
        checked["mechanics"] = top.raw_table("mechanics")
        parse_mechanics(Section(checked["mechanics"], path.name, "mechanics"))
    if top.has("plant"):
        checked["plant"] = top.raw_table("plant")
        parse_plant(Section(checked["plant"], path.name, "plant"))
    # Tables of other backends are kept raw for their own classes to validate.
    others = checked | {k: top.raw_table(k) for k in top.keys() if k not in _CHECKED}  # noqa: SIM118 (a Section, not a dict)
    top.finish()
    return HalConfig(backend=backend, sim=sim, tables=others, canopen=canopen)
