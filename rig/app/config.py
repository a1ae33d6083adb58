"""``configs/bench.toml``: the bus, the plant to start in-process, the campaign.

Checked completely before anything is sent: unknown keys, wrong types and values outside
their limits are errors that name the key (``ramprig_configs.tomlconfig`` does the walking).
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.util
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import ramprig_configs
from ident import Settings
from ramprig_configs.canbus import resolved
from ramprig_configs.device import DriveConfig, feedback_read
from ramprig_configs.tomlconfig import ConfigError, bounded, from_table, read_toml

DEFAULT_CONFIG = ramprig_configs.path(ramprig_configs.BENCH_TOML)
DEFAULT_RAMP_TIME_S = 0.35
MAX_RAMP_TIME_S = 60.0
LOG_SUFFIXES = (".blf", ".asc", ".log", ".mf4", ".trc")
"""python-can writers chosen by suffix (``can.Logger``); .mf4 needs asammdf installed. Not
.csv: ``rig identify`` reads .csv files as records (t, u, y)."""


@dataclass(frozen=True)
class BusConfig:
    """python-can arguments; unset ones come from python-can's config files and CAN_*."""

    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = bounded(None, min=10_000, max=8_000_000)
    options: dict[str, Any] = field(default_factory=dict)
    """Backend options passed to ``can.Bus`` as they are (e.g. ``receive_own_messages``)."""

    def bus_kwargs(self) -> dict[str, Any]:
        kwargs = dict(self.options)
        for key in ("interface", "channel", "bitrate"):
            value = getattr(self, key)
            if value is not None:
                kwargs[key] = value
        return kwargs


@dataclass(frozen=True)
class PlantRef:
    path: str = "plant/flying_saw.toml"
    """Plant TOML, relative to the bench config's folder; started in-process on a virtual bus."""


@dataclass(frozen=True)
class CampaignConfig:
    line_speeds_m_min: tuple[float, ...] = (6.0, 15.0, 30.0, 60.0, 90.0)
    ramp_time_s: float | Literal["auto"] | None = bounded(None, min=0.0, max=MAX_RAMP_TIME_S)
    """Ramp time of every run (default 0.35 s, the paper's); or ``acceleration_m_s2``; or
    ``"auto"``: the default ramp, lengthened while the drive saturates (``auto_ramp``)."""
    acceleration_m_s2: float | None = bounded(None, min=1e-3, max=1e3, min_exclusive=True)
    hold_before_s: float = bounded(0.5, min=0.05, max=60.0)
    """Hold at zero before the ramp: the offsets are measured here."""
    min_record_s: float = bounded(1.0, min=0.1, max=600.0)
    """Shortest record after the ramp before the settling check may end the hold."""
    max_record_s: float = bounded(60.0, min=1.0, max=3600.0)
    """Longest record; a run that has not settled by then fails with the reason."""
    settle_check_s: float = bounded(0.25, min=0.005, max=60.0)
    """How often the truncation condition is checked while holding."""
    deceleration_m_s2: float = bounded(2.0, min=0.01, max=1e3)
    """Ramp down after the hold, and the safe ramp-down of an aborted run."""
    clock: Literal["lockstep", "realtime", "free"] = "lockstep"
    """lockstep: one drive cycle per SYNC; realtime: the same on the wall clock; free: a
    drive on its own period, its feedback recorded by bus timestamps."""
    cycle_s: float = bounded(0.005, min=1e-3, max=0.1)
    watchdog_cycles: int = bounded(20, min=1, max=10000)
    """Cycles without valid feedback before the run is aborted."""
    kernel_sync: bool = True
    """Realtime on SocketCAN: SYNC from the kernel's cyclic sender (the broadcast manager),
    so its period on the wire does not depend on Python's scheduling; false: from the loop."""
    realtime_priority: int = bounded(10, min=0, max=99)
    """Realtime: the loop's thread runs SCHED_FIFO at this priority where the OS allows it
    (root or CAP_SYS_NICE; result.json says what it got); 0: the default scheduler."""
    feedback_timeout_s: float = bounded(0.05, min=1e-3, max=10.0)
    """Lockstep: how long to wait for one cycle's feedback before counting it lost."""
    boot_timeout_s: float = bounded(5.0, min=0.1, max=600.0)
    """How long to wait for the drive's operational heartbeat."""
    max_setpoint_m_s: float = bounded(1.6, min=0.001, max=3.2)
    max_slope_m_s2: float = bounded(20.0, min=0.001, max=1e4)
    node_id: int = bounded(1, min=1, max=127)
    reset_drive: bool = True
    """CANopen NMT reset node before each run: every run starts from the drive's power-on
    state (and the simulated drive from run k's seed), on any bus."""
    frames_suffix: str = ".blf"
    ident: Settings = field(default_factory=Settings)
    """How each run is identified (``[campaign.ident]``): ``ident.Settings``, whose defaults
    are the only ones."""
    design_wn_rad_s: float = bounded(12.55, min=1e-3, max=1e5)
    """The flying saw's design pair (paper eq. 41): T_eq_design = 2 zeta / wn."""
    design_zeta: float = bounded(0.70, min=1e-3, max=10.0)
    feedback_delay_s: float | None = bounded(None, min=0.0, max=1.0)
    """The velocity feedback's own transport delay (tacho filter, ADC sampling), from its
    datasheet: the measured lag T_eq holds it, the carriage's position does not, so the
    trigger advance leaves it out. On the virtual bus the simulated sensor's by default;
    elsewhere 0 unless given (the advance then includes it)."""
    rest_band_m_s: float = bounded(0.005, min=1e-4, max=0.5)
    """After the ramp-down the drive is disabled only once its measured speed has stayed
    inside this band for ``rest_hold_s``."""
    rest_hold_s: float = bounded(0.25, min=0.0, max=10.0)
    """Long enough that a drive passing through zero on its way back (an undershoot, a
    stick-slip phase) is not taken for one at rest."""
    rest_timeout_s: float = bounded(5.0, min=0.1, max=600.0)
    """A drive not at rest this long after the ramp-down is disabled; the run is aborted."""
    response_timeout_s: float = bounded(0.5, min=0.05, max=30.0)
    """From the first set-point beyond twice the rest band: a drive whose measured speed has
    not left the band by then is stopped (no pressure, or a dead velocity feedback, which
    would otherwise ramp it blind to the end of the travel budget); and once stopping, a
    speed that runs flat as long is disabled at once (a valve stuck open, a frozen feedback,
    which the rest timeout would hold enabled). Some four times T_eq: a drive much slower
    than the flying saw needs more."""
    overspeed_ratio: float = bounded(2.0, min=0.0, max=100.0)
    """A drive measured faster than this many times its set-point (and twice the rest band),
    three samples in a row, is ramped down: a velocity drive's static gain is about 1, so
    its scaling is wrong or it runs away. 0 switches the check off (a plant whose static
    gain is not a velocity drive's, such as the paper's Table 2 systems)."""
    underspeed_ratio: float = bounded(2.0, min=0.0, max=100.0)
    """A drive whose measured speed, once it has answered its command, stays below its
    set-point over this (and twice the rest band) without rising by the band for
    ``response_timeout_s`` (longer for a drive slow on the way up) is ramped down, its rest
    unconfirmed: its feedback froze, and the carriage would run on unseen to the end of the
    travel budget, or it stalls (no flow). 0 switches the check off (a plant whose static
    gain is not a velocity drive's)."""
    travel_m: float | None = bounded(None, min=0.01, max=1e4)
    """Travel ahead of the carriage at each run's start; or ``stroke_m`` and
    ``start_position_m``; on the virtual bus the simulated drive's own by default."""
    stroke_m: float | None = bounded(None, min=0.01, max=1e4)
    start_position_m: float | None = bounded(None, min=-5e3, max=5e3)
    """From mid-stroke, negative towards the rear end stop."""
    travel_margin_m: float = bounded(0.2, min=0.0, max=100.0)
    """Kept clear of the end stop: the budget is the travel less this."""
    auto_ramp: bool = False
    """When a run saturates the drive (a rate or stroke limit acts during the ramp or the
    settling), run it again with a ramp ``auto_ramp_factor`` times longer, until the
    response stays linear or ``auto_ramp_tries`` runs were made (``ramp_time_s = "auto"``
    is the same)."""
    auto_ramp_factor: float = bounded(1.6, min=1.05, max=10.0)
    auto_ramp_tries: int = bounded(4, min=1, max=20)
    report: bool = True
    """Write report.html and the schedule's plot into campaign.rrd (matplotlib, about half
    a short campaign's time); off for unattended re-identification where seconds count
    (``rig report <folder>`` makes it later)."""
    listen_s: float = bounded(0.2, min=0.0, max=10.0)
    """Before the first command: listen this long and refuse to start if another master
    (SYNC, NMT or this node's commands) is on the bus."""

    def __post_init__(self) -> None:
        if not self.line_speeds_m_min:
            raise ConfigError("campaign.line_speeds_m_min: give at least one line speed")
        for i, v in enumerate(self.line_speeds_m_min):
            if not 0 < v <= 600:
                raise ConfigError(
                    f"campaign.line_speeds_m_min[{i}]: {v} is outside 0 < v <= 600 m/min "
                    "(runs go forward from the start position)"
                )
        if self.ramp_time_s is not None and self.acceleration_m_s2 is not None:
            raise ConfigError("campaign: give one of ramp_time_s and acceleration_m_s2, not both")
        if self.ramp_time_s == "auto":
            object.__setattr__(self, "ramp_time_s", None)
            object.__setattr__(self, "auto_ramp", True)
        if self.ramp_time_s is None and self.acceleration_m_s2 is None:
            object.__setattr__(self, "ramp_time_s", DEFAULT_RAMP_TIME_S)
        if self.frames_suffix not in LOG_SUFFIXES:
            raise ConfigError(
                f"campaign.frames_suffix: {self.frames_suffix!r} is not one of "
                + ", ".join(LOG_SUFFIXES)
            )
        if self.frames_suffix == ".mf4" and importlib.util.find_spec("asammdf") is None:
            raise ConfigError(
                'campaign.frames_suffix = ".mf4" needs asammdf (python-can writes MF4 with '
                "it): pip install 'ramprig[mf4]'"
            )
        if self.min_record_s > self.max_record_s:
            raise ConfigError("campaign.min_record_s: larger than max_record_s")
        if (self.stroke_m is None) != (self.start_position_m is None):
            raise ConfigError("campaign: give stroke_m and start_position_m together")
        if self.travel_m is not None and self.stroke_m is not None:
            raise ConfigError("campaign: give travel_m or stroke_m, not both")
        stroke, start = self.stroke_m, self.start_position_m
        if stroke is not None and start is not None and not abs(start) < stroke / 2:
            raise ConfigError(
                f"campaign.start_position_m: {start} is outside the stroke "
                f"(+-{stroke / 2:g} m from mid-stroke)"
            )

    @property
    def travel_behind_m(self) -> float | None:
        """Travel behind the carriage at each run's start, to the rear end stop, if the
        config says (``stroke_m`` and ``start_position_m``)."""
        if self.stroke_m is not None and self.start_position_m is not None:
            return self.stroke_m / 2 + self.start_position_m
        return None

    @property
    def travel_ahead_m(self) -> float | None:
        """Travel ahead of the carriage at each run's start, if the config says."""
        if self.travel_m is not None:
            return self.travel_m
        if self.stroke_m is not None and self.start_position_m is not None:
            return self.stroke_m / 2 - self.start_position_m
        return None

    @property
    def design_t_eq_s(self) -> float:
        return 2 * self.design_zeta / self.design_wn_rad_s

    def ramp_time_for(self, setpoint_m_s: float) -> float:
        if isinstance(self.ramp_time_s, float | int):
            return float(self.ramp_time_s)
        assert self.acceleration_m_s2 is not None
        return abs(setpoint_m_s) / self.acceleration_m_s2


@dataclass(frozen=True)
class HistoryConfig:
    """``[history]``: where finished campaigns are appended, and what counts as drift."""

    enabled: bool = True
    url: str | None = None
    """SQLAlchemy URL (``postgresql://user@host/db`` for a plant's server) or a SQLite file;
    default ``<out>/history.sqlite`` beside the campaign folders."""
    tolerance_mm: float = bounded(0.5, min=0.0, max=1000.0)
    """A change smaller than this cut-length error is no drift, however certain."""
    cut_after_sync_s: float = bounded(0.9, min=0.0, max=600.0)
    """How long the carriage runs synchronised before the saw cuts: the gain's share of
    the cut-length error grows with it (``rig.app.drift``)."""
    connect_timeout_s: float = bounded(5.0, min=0.1, max=120.0)
    """How long a server that is down may hold the end of a campaign."""


@dataclass(frozen=True)
class BenchConfig:
    bus: BusConfig = field(default_factory=lambda: BusConfig(interface="virtual"))
    plant: PlantRef = field(default_factory=PlantRef)
    campaign: CampaignConfig = field(default_factory=CampaignConfig)
    drive: DriveConfig = field(default_factory=DriveConfig)
    """The protocol the drive speaks: ramprig's DBC, or CANopen with an EDS and a mapping."""
    history: HistoryConfig = field(default_factory=HistoryConfig)
    source: Path = DEFAULT_CONFIG
    """The file it came from: plant paths are relative to its folder."""

    def __post_init__(self) -> None:
        deadline_ms, least_ms = self.drive.command_deadline_ms, self.command_gap_ms
        if self.drive.protocol == "canopen" and 0 < deadline_ms < least_ms:
            raise ConfigError(
                f"drive.command_deadline_ms: {deadline_ms} ms is shorter than the rig may go "
                f"between two commands of a run that goes well ({least_ms:g} ms: three cycles"
                + (", or a cycle and campaign.feedback_timeout_s" if self._waits else "")
                + "): the drive would stop it"
            )

    @property
    def _waits(self) -> bool:
        """Lockstep with a drive on the bus: each cycle waits for its answer."""
        return self.campaign.clock == "lockstep" and self.bus.interface != "virtual"

    @property
    def command_gap_ms(self) -> float:
        """The longest the rig goes between two commands while all is well."""
        cycle_ms = 1e3 * self.campaign.cycle_s
        wait_ms = 1e3 * self.campaign.feedback_timeout_s + cycle_ms if self._waits else 0.0
        return max(3 * cycle_ms, wait_ms)

    @property
    def feedback_read(self) -> str:
        """How this bench's records read the feedback (``SAMPLING_WORDS``'s key)."""
        return feedback_read(self.drive.sampling, self.campaign.clock == "free")

    @property
    def plant_path(self) -> Path:
        path = Path(self.plant.path)
        return path if path.is_absolute() else self.source.parent / path

    @functools.cached_property
    def embedded(self) -> bool:
        """A virtual bus, however chosen (flag, config, CAN_INTERFACE, python-can's config
        file): python-can's is in-process only, so the plant runs in here. Decided once a
        config (python-can reads its config files to say), so a campaign is one or the
        other throughout."""
        return resolved(self.bus.bus_kwargs()).get("interface") == "virtual"


def load_bench(path: str | Path | None = None) -> BenchConfig:
    source = Path(path) if path is not None else DEFAULT_CONFIG
    table = read_toml(source)
    if "source" in table:
        raise ConfigError(f"{source}: source: unknown key")
    try:
        cfg = from_table(BenchConfig, table, f"{source}:")
    except ConfigError as exc:
        text = str(exc)
        raise ConfigError(text if text.startswith(str(source)) else f"{source}: {text}") from None
    return dataclasses.replace(cfg, source=source)


def table_from_json(table: Any) -> Any:
    """A config table read back from JSON: the nulls of unset keys dropped, so it passes
    the same checks as the TOML it came from."""
    if isinstance(table, dict):
        return {k: table_from_json(v) for k, v in table.items() if v is not None}
    return table


def recorded_drive(table: Any) -> Any:
    """A ``[drive]`` table a run or a campaign recorded, read back: one from before
    ``feedback_sampled`` was recorded by the rule of the time, after the cycle (a resume
    or a re-identification keeps it)."""
    table = table_from_json(table)
    if isinstance(table, dict):
        table.setdefault("feedback_sampled", "after_cycle")
    return table


def drive_table(bench: BenchConfig) -> dict[str, Any]:
    """``[drive]`` with its EDS or DBC as an absolute path, so a resume or a re-identification
    from anywhere finds the same file."""
    table = dataclasses.asdict(bench.drive)
    table["feedback_sampled"] = bench.drive.sampling  # as the run read it, whatever the default
    for key in ("eds", "dbc"):
        given = getattr(bench.drive, key)
        if given is not None:
            file = Path(given)
            table[key] = str(file if file.is_absolute() else (bench.source.parent / file).resolve())
    return table


def check_bus(bus: BusConfig) -> BusConfig:
    """A bus changed by command-line flags, checked as the config's would be; the error
    names the flag."""
    if bus.bitrate is not None:
        lo, hi = 10_000, 8_000_000
        if not lo <= bus.bitrate <= hi:
            raise ConfigError(f"--bitrate {bus.bitrate}: outside {lo}..{hi} bit/s")
    return bus


def check_node_id(node_id: int) -> int:
    if not 1 <= node_id <= 127:
        raise ConfigError(f"--node-id {node_id}: a CANopen node id is 1..127")
    return node_id
