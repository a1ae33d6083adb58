"""``rig campaign [CONFIG]`` and ``rig run [CONFIG] --line-speed V``: ramp runs over CAN.

Exit codes: 0 every run ok, 1 a run failed or was aborted (or the campaign could not go
on), 2 bad input (nothing sent), 3 every run ok but the drive has drifted from its baseline
(the history's verdict), 128 + N after stop signal N, once the drive is at rest.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from rig.errors import EXIT_DRIFT, EXIT_OK, EXIT_RUN_FAILED, RigError
from rig.io import signals

if TYPE_CHECKING:
    from rig.app.campaign import CampaignResult
    from rig.app.config import BenchConfig


def _line_speed(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0 < value <= 600:
        raise argparse.ArgumentTypeError(
            f"{text} m/min: a line speed is > 0 and <= 600 (runs go forward)"
        )
    return value


def _out_folder(text: str) -> Path:
    if not text.strip():
        raise argparse.ArgumentTypeError("empty: give the folder for the campaigns")
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: exists and is not a folder")
    return path


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "config", nargs="?", type=Path, help="bench config TOML (default: configs/bench.toml)"
    )
    p.add_argument("--config", dest="config_option", type=Path, metavar="CONFIG",
                   help="the same, spelt as rig identify and rig history take it")  # fmt: skip
    p.add_argument("--out", type=_out_folder, default=Path("logs"),
                   help="output folder (default logs/)")  # fmt: skip
    p.add_argument("--plant", type=Path, help="plant TOML instead of the config's [plant]")
    p.add_argument("--name", help="campaign folder name (default: the start time)")
    p.add_argument("--spawn", action="store_true", help="stream to a live Rerun viewer")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--history", metavar="URL",
                   help="history database over the config's [history] url (default "
                   "<out>/history.sqlite)")  # fmt: skip
    p.add_argument("--no-history", action="store_true", help="do not append to the history")
    p.add_argument("--acknowledge", action="store_true",
                   help="the cause of the rig's own halt of the last campaign on this drive "
                   "(its rest not confirmed, a drive that never came up, another master, a "
                   "full disk) is cleared: without it, a campaign after one, new or resumed, "
                   "is refused")  # fmt: skip
    p.add_argument("--plan", action="store_true",
                   help="print what each run will command and the travel it takes, checked "
                   "as the campaign checks it, and send nothing")  # fmt: skip
    p.add_argument(
        "--auto-ramp",
        action="store_true",
        help="run a speed that saturates the drive again with longer ramps until it stays "
        "linear (the config's auto_ramp)",
    )
    bus = p.add_argument_group(
        "bus (over the config's [bus]; what neither gives: python-can's CAN_INTERFACE, "
        "CAN_CHANNEL, CAN_BITRATE and config files)"
    )
    bus.add_argument("-i", "--interface", help="python-can interface, e.g. socketcan, virtual")
    bus.add_argument("-c", "--channel", help="channel, e.g. vcan0 or can0")
    bus.add_argument("-b", "--bitrate", type=int, help="bit rate in bit/s")
    bus.add_argument("--node-id", type=int, help="the drive's node id (over [campaign] node_id)")


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "campaign",
        help="ramp runs at each line speed, identified, logged and shown in Rerun",
        description=(
            "Run the config's line speeds one by one: ramp, hold until settled, ramp down; "
            "identify each run; write <out>/<campaign>/ with the frames, records, results, "
            "summary.json/csv and campaign.rrd."
        ),
    )
    _common(p)
    p.add_argument(
        "--resume",
        type=Path,
        metavar="FOLDER",
        help="continue a killed or stopped campaign from its first unfinished run (one a "
        "signal stopped is made again)",
    )
    p.add_argument(
        "--line-speeds",
        type=_line_speed,
        nargs="+",
        metavar="V",
        help="line speeds in m/min instead of the config's",
    )
    p.set_defaults(func=run_campaign_command)

    r = sub.add_parser(
        "run",
        help="one ramp run at one line speed",
        description="One ramp run at --line-speed, stored and identified like a campaign's.",
    )
    _common(r)
    r.add_argument("--line-speed", type=_line_speed, required=True, metavar="V", help="m/min")
    r.set_defaults(func=run_single_command)


def _bench(args: argparse.Namespace) -> BenchConfig:
    from rig.app.config import PlantRef, check_bus, check_node_id, load_bench

    bench = load_bench(args.config)
    given = {k: getattr(args, k) for k in ("interface", "channel", "bitrate")}
    if any(v is not None for v in given.values()):
        bus = dataclasses.replace(bench.bus, **{k: v for k, v in given.items() if v is not None})
        bench = dataclasses.replace(bench, bus=check_bus(bus))
    if args.node_id is not None:
        campaign = dataclasses.replace(bench.campaign, node_id=check_node_id(args.node_id))
        bench = dataclasses.replace(bench, campaign=campaign)
    if args.plant is not None:
        bench = dataclasses.replace(bench, plant=PlantRef(path=str(args.plant.resolve())))
    if args.auto_ramp:
        bench = dataclasses.replace(
            bench, campaign=dataclasses.replace(bench.campaign, auto_ramp=True)
        )
    if args.no_history:
        bench = dataclasses.replace(
            bench, history=dataclasses.replace(bench.history, enabled=False)
        )
    return bench


def _one_config(args: argparse.Namespace) -> None:
    """The config given first or as --config (rig identify and rig history take only the
    option), into ``args.config``; given both ways, which one is meant is not guessed."""
    option = args.__dict__.pop("config_option", None)
    if option is not None and args.config is not None and option != args.config:
        raise RigError(f"two configs given, {args.config} and --config {option}: give one")
    args.config = args.config if option is None else option


def run_campaign_command(args: argparse.Namespace) -> int:
    from rig.app.campaign import resume_campaign
    from rig.app.resume import load_snapshot

    _one_config(args)
    if args.resume is not None:
        given = [
            o
            for o, v in (
                ("CONFIG", args.config),
                ("--plant", args.plant),
                ("--line-speeds", args.line_speeds),
                ("--name", args.name),
                ("--auto-ramp", args.auto_ramp),
                ("--interface", args.interface),
                ("--channel", args.channel),
                ("--bitrate", args.bitrate),
                ("--node-id", args.node_id),
                ("--no-history", args.no_history),
                ("--plan", args.plan),
            )
            if v
        ]
        if given:
            raise RigError(f"--resume continues the campaign as it was: drop {', '.join(given)}")
        result = resume_campaign(
            args.resume,
            progress=None if args.quiet else sys.stderr,
            spawn=args.spawn,
            history_url=args.history,
            acknowledged=args.acknowledge,
        )
        return _report(result, load_snapshot(args.resume))
    speeds = tuple(args.line_speeds) if args.line_speeds else None
    return _execute(args, speeds)


def run_single_command(args: argparse.Namespace) -> int:
    _one_config(args)
    return _execute(args, (args.line_speed,))


def _execute(args: argparse.Namespace, speeds: tuple[float, ...] | None) -> int:
    from rig.app.campaign import run_campaign

    bench = _bench(args)
    if speeds is not None:
        campaign = dataclasses.replace(bench.campaign, line_speeds_m_min=speeds)
        bench = dataclasses.replace(bench, campaign=campaign)
    if args.plan:
        return _plan(bench)
    result = run_campaign(
        bench,
        args.out,
        name=args.name,
        progress=None if args.quiet else sys.stderr,
        spawn=args.spawn,
        history_url=args.history,
        acknowledged=args.acknowledge,
    )
    return _report(result, bench)


def _plan(bench: BenchConfig) -> int:
    from rig.app.console import show
    from rig.app.plan import make_plan, plan_view

    bus = ", ".join(f"{k} {v}" for k, v in bench.bus.bus_kwargs().items())
    drive = f"the simulated drive {bench.plant_path.name}" if bench.embedded else "the drive"
    where = f"{drive} (node {bench.campaign.node_id}) on {bus or 'the configured bus'}"
    show(sys.stdout, plan_view(make_plan(bench), where))
    from rig.app.embedded import halt_mark  # the real drive's, never the simulated one's

    mark = halt_mark(bench)
    halt = mark.read() if mark is not None else None
    if halt is not None:
        print(f"note: the rig halted the last campaign on this drive ({halt.folder}): "
              f"{halt.reason}; the campaign runs only with --acknowledge")  # fmt: skip
    return EXIT_OK


def _report(result: CampaignResult, bench: BenchConfig) -> int:
    from rig.app.compensation import compensation_view
    from rig.app.console import show
    from rig.app.report import summary_view

    parts = [summary_view(result.rows, bench.campaign.design_t_eq_s)]
    if result.compensation is not None and result.rows:
        parts += ["", compensation_view(result.compensation)]
    show(sys.stdout, *parts, f"campaign folder: {result.folder}")
    drifted = _history(result)
    for problem in result.problems:
        print(f"error: {problem}", file=sys.stderr)
    if result.stopped_by is not None:
        print(f"error: {_stopped(result, result.stopped_by)}", file=sys.stderr)
        return signals.exit_code(result.stopped_by)
    if result.halted is not None:
        left = len(bench.campaign.line_speeds_m_min) - len(result.runs)
        then = ""
        if left > 0:
            then = (f"; once the cause is cleared, rig campaign --resume {result.folder} "
                    f"--acknowledge runs the {left} line speed(s) left")  # fmt: skip
        elif result.halt_marked:
            then = (
                "; once the cause is cleared, the next campaign on this drive runs with "
                "--acknowledge"
            )
        print(f"error: the campaign stopped{_after(result)}: {result.halted}{then}",
              file=sys.stderr)  # fmt: skip
        return EXIT_RUN_FAILED
    if not result.all_ok:
        return EXIT_RUN_FAILED
    return EXIT_DRIFT if drifted else EXIT_OK


def _stopped(result: CampaignResult, signum: int) -> str:
    """What a stop signal stopped: a run (its drive brought to rest), or the campaign
    between runs or before its first, when nothing was moving."""
    name = signals.name(signum)
    if result.runs and result.runs[-1].stopped_by is not None:
        return f"stopped by {name}; the drive was brought to rest first"
    if not result.runs:
        return f"stopped by {name} before the first run; nothing was commanded"
    return (f"stopped by {name} after the {result.runs[-1].line_speed_m_min:g} m/min run; "
            "no further run was started")  # fmt: skip


def _after(result: CampaignResult) -> str:
    """Which run the halt came after, and that run's own cause where the halt is only its
    consequence (an underspeed, then a rest the feedback could not confirm)."""
    if not result.runs or result.halted is None:
        return ""
    run = result.runs[-1]
    label = run.outcome.reason.split(":", 1)[0].strip()
    cause = "" if run.outcome.status == "ok" or result.halted.startswith(label) else label
    return f" after the {run.line_speed_m_min:g} m/min run" + (f" ({cause})" if cause else "")


def _history(result: CampaignResult) -> bool:
    """Say what became of the history entry and show the drift; True on a drift alarm."""
    from rig.app.console import show

    note = result.history
    if note is None:
        return False
    if not note.stored:
        print(f"warning: {note.message}", file=sys.stderr)
        return False
    print(note.message)
    if note.drift is None:
        from rig.app.history import uncompared

        print(f"history: {uncompared(note.baseline, 'this campaign')}")
        return False
    from rig.app.history_view import drift_view

    assert note.baseline is not None and note.campaign is not None
    show(sys.stdout, drift_view(note.drift, note.baseline, note.campaign))
    return note.drift.alarm
