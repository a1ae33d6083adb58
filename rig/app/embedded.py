"""The bus, and on python-can's ``virtual`` bus the simulated drive in this process.

The only part of ``rig`` that starts ``plant_sim``: a virtual bus is in-process only, so the
drive the config names runs here, on a second handle of the same channel (``LocalDrive``).
On any other bus the rig talks to whatever drive answers.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Iterator

import can

from plant_sim import Plant, load_config
from plant_sim.canopen_node import CanopenDriveNode
from plant_sim.node import DriveNode
from plant_sim.protocol import Codec
from ramprig_configs.canbus import BusOpenError, open_bus, resolved
from rig.app.compensation import DELAY_NOT_GIVEN
from rig.app.config import BenchConfig, ConfigError
from rig.app.drivelink import DriveLink
from rig.errors import RigError
from rig.io.halts import HaltMark
from rig.io.loop import LocalDrive

__all__ = [
    "BusError",
    "feedback_delay",
    "halt_mark",
    "open_buses",
    "rear_budget_m",
    "travel_budget_m",
]


class BusError(RigError):
    """The CAN bus cannot be opened as configured."""


def travel_budget_m(bench: BenchConfig) -> float:
    """The travel a run may use: the config's, else the simulated drive's own stroke ahead
    of its start position; less the end-stop margin. A bench drive without one is refused:
    the rig must know how far the carriage can go."""
    cfg = bench.campaign
    travel = cfg.travel_ahead_m
    if travel is None:
        if not bench.embedded:
            raise ConfigError(
                f"{bench.source}: campaign: give travel_m (or stroke_m and start_position_m): "
                "the travel ahead of the carriage at each run's start, so no run can reach the "
                "end stop"
            )
        travel = load_config(bench.plant_path).travel_ahead_m
    return travel - cfg.travel_margin_m if math.isfinite(travel) else travel


def rear_budget_m(bench: BenchConfig) -> float:
    """How far back from a run's start the carriage may go: the travel behind it, the
    config's or the simulated drive's, less the end-stop margin; unbounded where neither
    says (``travel_m`` alone gives only the travel ahead)."""
    cfg = bench.campaign
    behind, whose = cfg.travel_behind_m, "campaign.start_position_m"
    if behind is None and bench.embedded and cfg.travel_ahead_m is None:
        behind, whose = load_config(bench.plant_path).travel_behind_m, "the simulated drive"
    if behind is None or not math.isfinite(behind):
        return math.inf
    if behind <= cfg.travel_margin_m:
        raise ConfigError(
            f"{whose}: the carriage starts {behind:.3g} m from the rear end stop, inside the "
            f"{cfg.travel_margin_m:g} m kept clear of it (campaign.travel_margin_m): a carriage "
            "that runs back would reach it before the rig could stop it; home it further "
            "forward"
        )
    return behind - cfg.travel_margin_m


def halt_mark(bench: BenchConfig) -> HaltMark | None:
    """The real drive's halt mark (``rig.io.halts``); none for a drive simulated in this
    process, which starts afresh with every campaign."""
    if bench.embedded:
        return None
    kwargs = resolved(bench.bus.bus_kwargs())
    return HaltMark.for_drive(kwargs.get("interface"), kwargs.get("channel"),
                              bench.campaign.node_id)  # fmt: skip


def feedback_delay(bench: BenchConfig) -> tuple[float, str]:
    """The feedback's own delay [s] and where it comes from: the config's, else the
    simulated sensor's, else none given (0)."""
    if bench.campaign.feedback_delay_s is not None:
        return bench.campaign.feedback_delay_s, "campaign.feedback_delay_s"
    if bench.embedded:
        return load_config(bench.plant_path).sensor.delay_s, "the simulated sensor's"
    return 0.0, DELAY_NOT_GIVEN


@contextlib.contextmanager
def open_buses(
    bench: BenchConfig, link: DriveLink | None = None
) -> Iterator[tuple[can.BusABC, LocalDrive | None]]:
    """The rig's bus and, on a virtual bus, the in-process drive on a second handle; the
    drive speaks what the rig does (one loaded contract or device for both sides)."""
    link = link if link is not None else DriveLink.load(bench)
    kwargs = bench.bus.bus_kwargs()
    try:
        bus = open_bus(kwargs, bench.bus.options)
    except BusOpenError as exc:
        raise BusError(str(exc)) from None
    drive_bus = None
    try:
        local = None
        if bench.embedded:
            plant = Plant.from_toml(bench.plant_path)
            # The embedded drive follows the campaign: its node id, its cycle, SYNC-driven
            # unless the campaign is for a free-running drive, and sampled as [drive] says.
            node_cfg = dataclasses.replace(
                plant.config.node,
                node_id=bench.campaign.node_id,
                cycle_s=bench.campaign.cycle_s,
                mode="free" if bench.campaign.clock == "free" else "sync",
                feedback_sampled=bench.drive.sampling,
            )
            plant = Plant.from_config(dataclasses.replace(plant.config, node=node_cfg))
            drive_bus = open_bus(kwargs)
            node: DriveNode = (
                CanopenDriveNode(plant, link.device)
                if link.device is not None
                else DriveNode(plant, Codec(node_id=node_cfg.node_id, contract=link.contract))
            )
            local = LocalDrive(
                drive_bus,
                node,
                reset_by_rig=bench.campaign.reset_drive,
                travel_m=plant.config.travel_ahead_m,
            )
        yield bus, local
    finally:
        bus.shutdown()
        if drive_bus is not None:
            drive_bus.shutdown()
