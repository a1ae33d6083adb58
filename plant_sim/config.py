"""The plant's parameters, in the units their names carry, as read from TOML.

``configs/plant/flying_saw.toml`` is the default drive; ``kind = "linear"`` plants give only
``a``. Every nonlinear effect and every noise source has its switch in ``[effects]`` and
``[sensor]``; all randomness comes from ``seed``.
"""

from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from ramprig_configs.device import FeedbackSampling
from ramprig_configs.filecache import while_unchanged
from ramprig_configs.tomlconfig import ConfigError, bounded, from_table, read_toml


@dataclass(frozen=True)
class Valve:
    """Servo valve: 2nd order from the amplifier's command to the spool, spool limit +-1."""

    natural_frequency_hz: float = bounded(50.0, min=1.0, max=1000.0)
    damping: float = bounded(0.7, min=0.05, max=5.0)
    full_scale_setpoint_m_s: float = bounded(1.5625, min=0.01, max=10.0)
    """Setpoint at which the amplifier drives the spool (and the pump) to full stroke."""


@dataclass(frozen=True)
class Pump:
    """Servo pump: swash plate follows the spool with a lag, limited in stroke and slew rate."""

    displacement_m3_rev: float = bounded(100e-6, min=1e-7, max=1e-2)
    speed_rpm: float = bounded(1500.0, min=1.0, max=10000.0)
    swash_time_constant_s: float = bounded(0.010, min=1e-4, max=1.0)
    stroke_limit: float = bounded(1.0, min=0.01, max=1.0)
    """Largest swash-plate angle as a share of full stroke."""
    slew_rate_limit_per_s: float = bounded(2.0, min=0.01, max=1e4)
    """Fastest swash-plate motion, in full strokes per second."""


@dataclass(frozen=True)
class Cylinder:
    """Double-rod cylinder: both chambers with their hose volumes, bleed, relief and make-up."""

    piston_area_m2: float = bounded(1.6e-3, min=1e-6, max=1.0)
    stroke_m: float = bounded(5.0, min=0.01, max=100.0)
    hose_volume_m3: float = bounded(4.12e-3, min=1e-6, max=1.0)
    """Per side: hose, manifold and pump port volume, the part that does not change with stroke."""
    bleed_m3_s_pa: float = bounded(5.75e-11, min=0.0, max=1e-6)
    """Cross-port bleed and internal leakage, at the reference temperature."""
    external_leakage_m3_s_pa: float = bounded(1e-13, min=0.0, max=1e-6)
    """Each chamber to the charge circuit: holds the mean pressure at the preload."""
    preload_pressure_pa: float = bounded(60e5, min=0.0, max=1e8)
    """Both chambers at rest. Small signals swing both about it, so both springs act."""
    makeup_pressure_pa: float = bounded(5e5, min=0.0, max=1e8)
    """Anti-cavitation check valves open below this: large loads leave one chamber here."""
    relief_pressure_pa: float = bounded(250e5, min=1e5, max=1e9)
    valve_conductance_m3_s_pa: float = bounded(1e-9, min=1e-13, max=1e-6)
    """Flow gain of the relief and make-up valves once open."""
    initial_position_m: float = -2.2
    """From mid-stroke; the load mode's frequency depends on it through the chamber volumes."""
    overtravel_switch_m: float | None = bounded(None, min=0.0, max=100.0)
    """Overtravel limit switches this far before each end stop, wired into the drive's
    enable chain: past one, the drive is not enabled (no fault, no EMCY; its status says
    so), whatever it is commanded. None: no switches."""


@dataclass(frozen=True)
class Load:
    """Carriage and saw: mass, viscous and Coulomb/Stribeck friction, end stops."""

    mass_kg: float = bounded(5000.0, min=0.1, max=1e6)
    viscous_n_s_m: float = bounded(600.0, min=0.0, max=1e8)
    coulomb_n: float = bounded(150.0, min=0.0, max=1e7)
    static_n: float = bounded(250.0, min=0.0, max=1e7)
    stribeck_velocity_m_s: float = bounded(0.01, min=1e-6, max=10.0)
    friction_smoothing_m_s: float = bounded(1e-3, min=1e-6, max=1.0)
    """Width of the smoothed sign(v): keeps the friction force continuous for the integrator."""
    end_stop_stiffness_n_m: float = bounded(1e8, min=1.0, max=1e12)
    end_stop_damping_n_s_m: float = bounded(1e6, min=0.0, max=1e10)


@dataclass(frozen=True)
class Oil:
    """Temperature dependence between runs: viscosity scales bleed and viscous friction."""

    bulk_modulus_pa: float = bounded(1.0e9, min=1e7, max=1e11)
    """Effective, with hoses and entrained air, at the reference temperature."""
    reference_c: float = bounded(40.0, min=-40.0, max=150.0)
    temperature_c: float = bounded(40.0, min=-40.0, max=150.0)
    drift_c_per_run: float = bounded(0.0, min=-50.0, max=50.0)
    viscosity_per_k: float = bounded(0.03, min=0.0, max=1.0)
    """mu(T) = mu_ref exp(-k (T - T_ref))."""
    bulk_modulus_per_k: float = bounded(0.004, min=0.0, max=0.05)
    """beta(T) = beta_ref (1 - k (T - T_ref))."""


@dataclass(frozen=True)
class Effects:
    """Switches for every nonlinear effect: all off gives exactly ``Plant.linearize()``."""

    spool_limit: bool = True
    stroke_limit: bool = True
    slew_rate_limit: bool = True
    relief: bool = True
    """Relief and make-up (anti-cavitation) valves."""
    friction: bool = True
    """Coulomb and Stribeck friction; viscous friction is linear and always on."""
    end_stops: bool = True
    volume_variation: bool = True
    """Chamber volumes follow the piston; off freezes them at the initial position."""


@dataclass(frozen=True)
class Sensor:
    """Tacho and ADC: the measured velocity the drive reports."""

    volts_per_m_s: float = bounded(6.0, min=1e-3, max=1e3)
    noise_v: float = bounded(0.0, min=0.0, max=10.0)
    """Standard deviation of white noise on the tacho voltage."""
    ripple_v_per_m_s: float = bounded(0.0, min=0.0, max=10.0)
    """Pump ripple amplitude on the tacho, per m/s of velocity."""
    ripple_hz: float = bounded(225.0, min=0.0, max=1e5)
    adc_range_v: float = bounded(20.0, min=0.1, max=1e3)
    adc_bits: int = bounded(0, min=0, max=32)
    """0: no quantisation."""
    delay_s: float = bounded(0.0, min=0.0, max=1.0)
    """Transport delay; the delayed velocity is linear between integration steps."""


@dataclass(frozen=True)
class Integration:
    step_s: float = bounded(2.5e-3, min=1e-6, max=0.1)
    """Largest integration step; a cycle is split into whole substeps no longer than this."""


@dataclass(frozen=True)
class Node:
    """The drive's CAN node."""

    node_id: int = bounded(1, min=1, max=127)
    mode: Literal["sync", "free"] = "sync"
    """sync: one physics cycle per SYNC, answered by one feedback frame; free: own period."""
    cycle_s: float = bounded(0.005, min=1e-4, max=1.0)
    command_timeout_cycles: int = bounded(20, min=1, max=100000)
    """Cycles without a valid command before the drive goes to its safe state."""
    sync_timeout_s: float = bounded(0.5, min=0.01, max=60.0)
    """sync mode: no SYNC for this long (the rig died) -> safe state, then on to rest."""
    heartbeat_s: float = bounded(0.1, min=0.01, max=60.0)
    boot_time_s: float = bounded(0.2, min=0.0, max=60.0)
    """After a (re)boot the drive ignores commands this long; it needs Enable low, then high."""
    feedback_sampled: FeedbackSampling | None = None
    """sync mode: the velocity its answer to a SYNC carries, sampled at the SYNC (CiA 301) or
    after the cycle the SYNC began (``ramprig_configs.device.FeedbackSampling``); not given:
    the protocol's (CANopen at the SYNC, the DBC after the cycle), or on the rig's virtual bus
    its ``[drive]``'s."""


@dataclass(frozen=True)
class Faults:
    """Seeded fault injection on what the drive sends (``seed`` of the plant, per run)."""

    drop_probability: float = bounded(0.0, min=0.0, max=1.0)
    delay_s: float = bounded(0.0, min=0.0, max=10.0)
    """Extra latency of a delayed feedback frame."""
    delay_probability: float = bounded(0.0, min=0.0, max=1.0)
    duplicate_probability: float = bounded(0.0, min=0.0, max=1.0)
    corrupt_crc_probability: float = bounded(0.0, min=0.0, max=1.0)
    stale_counter_probability: float = bounded(0.0, min=0.0, max=1.0)
    """Feedback sent with the previous alive counter again."""
    stop_after_s: float | None = bounded(None, min=0.0)
    """The drive falls silent (no feedback, no heartbeat) from this time on."""
    reboot_at_s: float | None = bounded(None, min=0.0)
    """The drive's controller restarts: boot-up heartbeat, command ignored, enable reset."""
    emergency_at_s: float | None = bounded(None, min=0.0)
    """The drive reports a fault (EMCY with ``emergency_code``) and goes to its safe state."""
    emergency_code: int = bounded(0x5000, min=1, max=0xFFFF)
    """CANopen error code of the injected emergency (default 0x5000, hardware)."""
    boot_emergency_code: int | None = bounded(None, min=1, max=0xFFFF)
    """At every boot the drive reports this EMCY and keeps the error (a hardware fault that
    Enable low does not clear): it never takes a set-point."""
    foreign_frames_per_cycle: int = bounded(0, min=0, max=100)
    """Another node's traffic on the bus: unknown and extended ids, wrong lengths."""
    heartbeat_stop_at_s: float | None = bounded(None, min=0.0)
    """The drive's heartbeat falls silent from this time on; its PDOs go on (CANopen)."""
    nmt_stop_at_s: float | None = bounded(None, min=0.0)
    """The drive enters NMT Stopped by itself (a local stop): no PDOs, axis to rest."""
    sdo_abort_index: int | None = bounded(None, min=0x1000, max=0xFFFF)
    """SDO writes to this object are refused (abort 0x08000020, data cannot be stored)."""
    creep_m_s: float = bounded(0.0, min=-1.0, max=1.0)
    """An uncompensated valve null offset: while enabled the valve adds this to every
    setpoint, so it creeps at a zero setpoint and only Enable low stops it (the set-point
    echo does not show it)."""
    setpoint_limit_m_s: float | None = bounded(None, min=0.0, max=10.0)
    """The drive's own speed limit (a parameter the line set): it applies, and echoes, no
    set-point beyond it, whatever it is commanded."""
    setpoint_gain: float = bounded(1.0, min=0.0, max=10.0)
    """What the drive makes of a set-point (a velocity scaling parameter wrong, the
    set-point's unit another): it applies, and echoes, the set-point commanded, and its
    axis runs at this many times it."""
    reversed_command: bool = False
    """The axis runs the other way to its set-point (valve wired or parametrised the wrong
    way round); its feedback is true to the motion, so it reads against the command too."""
    reversed_feedback: bool = False
    """The velocity is reported with the wrong sign (tacho or encoder wired the wrong way
    round); the axis itself follows its set-point."""
    enable_lost_at_s: float | None = bounded(None, min=0.0)
    """The drive's enable chain opens (an E-stop, a safety relay) and stays open for the
    run: from this time on it is not enabled, whatever it is commanded, with no fault bit
    and no EMCY; its status says so (Enabled 0)."""
    dead_feedback: bool = False
    """The velocity reads 0 whatever the axis does (a broken tacho wire, an unpowered
    encoder): the frames stay valid, and the axis itself follows its set-point."""
    frozen_feedback_at_s: float | None = bounded(None, min=0.0)
    """From this time on the velocity reads what it read then, whatever the axis does (a
    hung sensor interface that repeats its last value): the frames stay valid, and the axis
    itself follows its set-point."""
    pump_lost_at_s: float | None = bounded(None, min=0.0)
    """From this time on no flow reaches the cylinder (the pump's motor tripped: its
    contactor, its thermal protection), modelled as the valve's input held at 0, so that the
    swash plate (or a linear plant's input) goes to zero stroke on its own dynamics; the
    drive's electronics go on as before: enabled, its set-point echoed, no fault, no EMCY.
    The carriage stops, and stays stopped, whatever it is commanded."""

    @functools.cached_property
    def any(self) -> bool:
        """Any fault configured (asked for every frame the drive sends; fixed once made)."""
        return any(
            (
                self.drop_probability,
                self.delay_probability and self.delay_s,
                self.duplicate_probability,
                self.corrupt_crc_probability,
                self.stale_counter_probability,
                self.stop_after_s is not None,
                self.reboot_at_s is not None,
                self.emergency_at_s is not None,
                self.enable_lost_at_s is not None,
                self.boot_emergency_code is not None,
                self.foreign_frames_per_cycle,
                self.heartbeat_stop_at_s is not None,
                self.nmt_stop_at_s is not None,
            )
        )


@dataclass(frozen=True)
class HydraulicConfig:
    kind: Literal["hydraulic"] = "hydraulic"
    name: str = "hydraulic drive"
    seed: int = bounded(0, min=0)
    valve: Valve = field(default_factory=Valve)
    pump: Pump = field(default_factory=Pump)
    cylinder: Cylinder = field(default_factory=Cylinder)
    load: Load = field(default_factory=Load)
    oil: Oil = field(default_factory=Oil)
    effects: Effects = field(default_factory=Effects)
    sensor: Sensor = field(default_factory=Sensor)
    integration: Integration = field(default_factory=Integration)
    node: Node = field(default_factory=Node)
    faults: Faults = field(default_factory=Faults)

    @property
    def travel_ahead_m(self) -> float:
        """Stroke left in the positive direction from the start position to the end stop."""
        return self.cylinder.stroke_m / 2 - self.cylinder.initial_position_m

    @property
    def travel_behind_m(self) -> float:
        """Stroke behind the start position, to the rear end stop."""
        return self.cylinder.stroke_m / 2 + self.cylinder.initial_position_m


@dataclass(frozen=True)
class LinearConfig:
    """W(s) = 1 / (a_n s^n + ... + a_0) from setpoint in m/s to velocity in m/s."""

    a: tuple[float, ...]
    kind: Literal["linear"] = "linear"
    name: str = "linear plant"
    seed: int = bounded(0, min=0)
    sensor: Sensor = field(default_factory=Sensor)
    node: Node = field(default_factory=Node)
    faults: Faults = field(default_factory=Faults)

    @property
    def travel_ahead_m(self) -> float:
        """A transfer function has no end stops."""
        return math.inf

    @property
    def travel_behind_m(self) -> float:
        return math.inf


PlantConfig = HydraulicConfig | LinearConfig


def load_config(path: str | Path) -> PlantConfig:
    """The plant file's config, parsed once while the file is unchanged (a campaign asks
    for it three times: the travel budget, the feedback delay, the drive itself); a config
    is frozen, so all share one."""
    try:
        return _parsed(os.path.abspath(path), str(path))
    except OSError:  # not there, or not readable: read_toml says which, in a line
        return config_from_table(read_toml(path), where=str(path))


@while_unchanged
def _parsed(path: str, where: str) -> PlantConfig:
    return config_from_table(read_toml(path), where=where)


def config_from_table(table: dict, where: str = "plant") -> PlantConfig:
    kind = table.get("kind", "hydraulic")
    if kind == "hydraulic":
        return from_table(HydraulicConfig, table, where_prefix(where))
    if kind == "linear":
        cfg = from_table(LinearConfig, table, where_prefix(where))
        if len(cfg.a) < 2:
            raise ConfigError(f"{where}: a: give at least [a_0, a_1]")
        if cfg.a[-1] == 0 or cfg.a[0] == 0:
            raise ConfigError(f"{where}: a: a_0 and a_n must be non-zero, got {list(cfg.a)}")
        return cfg
    raise ConfigError(f"{where}: kind: {kind!r} is not one of 'hydraulic', 'linear'")


def where_prefix(where: str) -> str:
    return f"{where}:" if where else ""
