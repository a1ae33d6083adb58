"""``python -m plant_sim`` (and ``rig sim``): the simulated drive on any python-can bus.

Runs until Ctrl-C (or ``--duration``), with a one-line live status on stderr. Options for
the node and the faults override the plant TOML's ``[node]`` and ``[faults]`` tables.
Exit codes: 0 stopped, 2 bad options or a bus that cannot be opened, 130 Ctrl-C.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from ramprig_configs.canbus import quiet_library_logs
from ramprig_configs.errors import ConfigError, one_line

if TYPE_CHECKING:  # the rest is imported when it runs: --help needs none of it
    import can

    from plant_sim.node import DriveNode
    from ramprig_configs.device import DriveConfig

DEFAULT_PLANT = Path(__file__).resolve().parent.parent / "configs" / "plant" / "flying_saw.toml"
EXIT_OK, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 2, 130

_FAULT_OPTIONS = {
    "drop": "drop_probability",
    "delay": "delay_s",
    "delay_probability": "delay_probability",
    "duplicate": "duplicate_probability",
    "corrupt_crc": "corrupt_crc_probability",
    "stale_counter": "stale_counter_probability",
    "stop_after": "stop_after_s",
    "reboot_at": "reboot_at_s",
    "emergency_at": "emergency_at_s",
    "enable_lost_at": "enable_lost_at_s",
    "emergency_code": "emergency_code",
    "boot_emergency": "boot_emergency_code",
    "foreign": "foreign_frames_per_cycle",
    "creep": "creep_m_s",
    "setpoint_limit": "setpoint_limit_m_s",
    "setpoint_gain": "setpoint_gain",
    "reversed_command": "reversed_command",
    "reversed_feedback": "reversed_feedback",
    "dead_feedback": "dead_feedback",
    "frozen_feedback_at": "frozen_feedback_at_s",
    "pump_lost_at": "pump_lost_at_s",
    "heartbeat_stop_at": "heartbeat_stop_at_s",
    "nmt_stop_at": "nmt_stop_at_s",
    "sdo_abort": "sdo_abort_index",
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--plant", type=Path, default=DEFAULT_PLANT, help="plant TOML (default: the flying saw)"
    )
    bus = p.add_argument_group("bus (python-can; unset ones come from its config and CAN_*)")
    bus.add_argument("-i", "--interface", help="python-can interface, e.g. socketcan, virtual")
    bus.add_argument("-c", "--channel", help="channel, e.g. vcan0 or can0")
    bus.add_argument("-b", "--bitrate", type=int, help="bit rate in bit/s")
    node = p.add_argument_group("node (override [node])")
    node.add_argument("--node-id", type=int, help="CANopen node id 1..127")
    node.add_argument("--mode", choices=("sync", "free"), help="one cycle per SYNC, or free")
    node.add_argument("--cycle", type=float, metavar="S", help="cycle time in s")
    node.add_argument(
        "--feedback-sampled", choices=("at_sync", "after_cycle"),
        help="sync mode: the answer to a SYNC carries the velocity at the SYNC (CiA 301) or "
        "after the cycle (default: [node]'s, else --bench's [drive]'s, else the protocol's: "
        "at_sync for CANopen, after_cycle for the DBC)",
    )  # fmt: skip
    node.add_argument("--seed", type=int, help="seed of noise and faults")
    faults = p.add_argument_group("faults (override [faults])")
    faults.add_argument("--drop", type=float, metavar="P", help="feedback drop probability")
    faults.add_argument("--delay", type=float, metavar="S", help="extra delay of delayed frames")
    faults.add_argument("--delay-probability", type=float, metavar="P",
                        help="probability that a feedback frame is delayed")  # fmt: skip
    faults.add_argument("--duplicate", type=float, metavar="P", help="duplicate probability")
    faults.add_argument("--corrupt-crc", type=float, metavar="P", help="bad-CRC probability")
    faults.add_argument("--stale-counter", type=float, metavar="P", help="repeated counter")
    faults.add_argument("--stop-after", type=float, metavar="S", help="fall silent after S s")
    faults.add_argument("--reboot-at", type=float, metavar="S", help="reboot at S s")
    faults.add_argument("--emergency-at", type=float, metavar="S", help="report a fault at S s")
    faults.add_argument("--enable-lost-at", type=float, metavar="S",
                        help="disable itself at S s, no fault, no EMCY (an E-stop)")  # fmt: skip
    faults.add_argument("--heartbeat-stop-at", type=float, metavar="S",
                        help="heartbeat falls silent at S s, PDOs go on (CANopen)")  # fmt: skip
    faults.add_argument("--nmt-stop-at", type=float, metavar="S",
                        help="enter NMT Stopped by itself at S s (CANopen)")  # fmt: skip
    faults.add_argument("--sdo-abort", type=lambda x: int(x, 0), metavar="INDEX",
                        help="refuse SDO writes to this object, e.g. 0x1017 (CANopen)")  # fmt: skip
    faults.add_argument(
        "--emergency-code", type=lambda x: int(x, 0), metavar="CODE", help="EMCY code (0x5000)"
    )
    faults.add_argument("--boot-emergency", type=lambda x: int(x, 0), metavar="CODE",
                        help="report this EMCY at every boot and keep the error")  # fmt: skip
    faults.add_argument("--foreign", type=int, metavar="N", help="foreign frames per cycle")
    faults.add_argument(
        "--creep", type=float, metavar="V", help="valve null offset in m/s while enabled"
    )
    faults.add_argument("--setpoint-limit", type=float, metavar="V",
                        help="its own speed limit: no set-point beyond V m/s")  # fmt: skip
    faults.add_argument("--setpoint-gain", type=float, metavar="G",
                        help="its axis runs at G times its set-point")  # fmt: skip
    faults.add_argument("--reversed-command", action="store_true", default=None,
                        help="the axis runs the other way to its set-point")  # fmt: skip
    faults.add_argument("--reversed-feedback", action="store_true", default=None,
                        help="the velocity is reported with the wrong sign")  # fmt: skip
    faults.add_argument("--dead-feedback", action="store_true", default=None,
                        help="the velocity reads 0 whatever the axis does")  # fmt: skip
    faults.add_argument("--frozen-feedback-at", type=float, metavar="S",
                        help="the velocity reads from S s on what it read then")  # fmt: skip
    faults.add_argument("--pump-lost-at", type=float, metavar="S",
                        help="no flow reaches the cylinder from S s on")  # fmt: skip
    drive = p.add_argument_group("protocol (default: ramprig's DBC)")
    drive.add_argument(
        "--bench", type=Path, metavar="TOML",
        help="serve the drive this bench config's [drive] describes (protocol, DBC or EDS, "
        "mapping)",
    )  # fmt: skip
    drive.add_argument("--protocol", choices=("dbc", "canopen"), help="dbc or canopen")
    drive.add_argument("--eds", type=Path, help="serve this EDS as a CANopen device")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S s of wall time")
    p.add_argument("--quiet", action="store_true", help="no live status line")


def build_node(args: argparse.Namespace) -> DriveNode:
    """The node the options describe; ``ValueError`` (``ConfigError``) names a bad one."""
    from plant_sim.canopen_node import CanopenDriveNode
    from plant_sim.config import config_from_table, load_config
    from plant_sim.node import DriveNode
    from plant_sim.plant import Plant
    from plant_sim.protocol import Codec
    from ramprig_configs.device import contract_for, device_for

    cfg = load_config(args.plant)
    node_changes = {
        k: v
        for k, v in (
            ("node_id", args.node_id),
            ("mode", args.mode),
            ("cycle_s", args.cycle),
            ("feedback_sampled", args.feedback_sampled),
        )
        if v is not None
    }
    fault_changes = {
        field: getattr(args, opt)
        for opt, field in _FAULT_OPTIONS.items()
        if getattr(args, opt) is not None
    }
    table = _as_table(cfg)
    table["node"].update(node_changes)
    table["faults"].update(fault_changes)
    if args.seed is not None:
        table["seed"] = args.seed
    # Round-trip through the validating loader so option values get the TOML's checks; an
    # error about a value a flag gave names that flag.
    flags = {f"faults.{field}": opt for opt, field in _FAULT_OPTIONS.items()}
    flags |= {"node.node_id": "node_id", "node.mode": "mode", "node.cycle_s": "cycle"}
    try:
        cfg = config_from_table(table, where="options")
    except ConfigError as exc:
        match = re.match(r"options: ([\w.]+): (.*)$", str(exc))
        key = match.group(1) if match else ""
        opt = flags.get(key, "seed" if key == "seed" else None)
        if match is None or opt is None or getattr(args, opt, None) is None:
            raise
        value = getattr(args, opt)
        rest = match.group(2).removeprefix(f"{value} ").removeprefix(f"{float(value)} ")
        rest = rest.removeprefix("is ")
        flag = "--" + opt.replace("_", "-")
        raise ConfigError(f"{flag} {value}: {rest}") from None
    drive, folder = _drive(args)
    if cfg.node.feedback_sampled is None:  # sampled as the rig's [drive] reads it
        node = dataclasses.replace(cfg.node, feedback_sampled=drive.feedback_sampled)
        cfg = dataclasses.replace(cfg, node=node)
    plant = Plant.from_config(cfg)
    if drive.protocol == "canopen":
        return CanopenDriveNode(plant, device_for(drive, folder))
    return DriveNode(plant, Codec(cfg.node.node_id, contract_for(drive, folder)))


def _drive(args: argparse.Namespace) -> tuple[DriveConfig, Path]:
    from ramprig_configs.device import DriveConfig
    from ramprig_configs.tomlconfig import from_table, read_toml

    drive, folder = DriveConfig(), Path.cwd()
    if args.bench is not None:
        table = read_toml(args.bench).get("drive", {})
        drive, folder = from_table(DriveConfig, table, f"{args.bench}: drive"), args.bench.parent
    if args.protocol is not None:
        drive = dataclasses.replace(drive, protocol=args.protocol)
    if args.eds is not None:
        drive = dataclasses.replace(drive, protocol="canopen", eds=str(args.eds.resolve()))
    return drive, folder


def _as_table(cfg: object) -> dict:
    table = dataclasses.asdict(cfg)  # type: ignore[call-overload]
    return {k: _untuple(v) for k, v in table.items() if v is not None}


def _untuple(value: object) -> object:
    if isinstance(value, dict):
        return {k: _untuple(v) for k, v in value.items() if v is not None}
    if isinstance(value, tuple):
        return list(value)
    return value


def open_bus(args: argparse.Namespace) -> can.BusABC:
    from ramprig_configs.canbus import open_bus

    given = (("interface", args.interface), ("channel", args.channel), ("bitrate", args.bitrate))
    return open_bus({k: v for k, v in given if v is not None})


def run(args: argparse.Namespace) -> int:
    from plant_sim.runner import serve, status_line

    node = build_node(args)
    show = not args.quiet and sys.stderr.isatty()

    def on_status(n: DriveNode) -> None:
        if show:
            print("\r" + status_line(n)[:200], end="", file=sys.stderr, flush=True)

    bus = open_bus(args)
    code = EXIT_OK
    try:
        serve(bus, node, duration_s=args.duration, on_status=on_status)
    except KeyboardInterrupt as exc:  # the normal way to stop it: report, then 128 + N
        code = 128 + getattr(exc, "signum", EXIT_INTERRUPTED - 128)
    finally:
        bus.shutdown()
        if show:
            print(file=sys.stderr)
    print(status_line(node), file=sys.stderr)
    return code


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:
        self.exit(EXIT_BAD_INPUT, f"error: {message} (see {self.prog} --help)\n")


def main(argv: Sequence[str] | None = None) -> int:
    parser = _Parser(
        prog="python -m plant_sim",
        description="The simulated drive on any python-can bus, until Ctrl-C or --duration.",
    )
    add_arguments(parser)
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    if not args.debug:
        quiet_library_logs()
    try:
        return run(args)
    except (ValueError, OSError) as exc:
        if args.debug:
            raise
        print(f"error: {one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
