"""``rig identify FILE``: a CSV record, a run folder or a CAN log of a run, identified."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from ident import Settings
from rig.app.config import LOG_SUFFIXES
from rig.errors import RigError

RECORD_SUFFIXES = (".csv", ".txt")
"""Text records with a header row (what ``rig.io.recordfile`` reads)."""


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "identify",
        help="identify W(s) = 1/(a_n s^n + ... + a_0) from a record, a run folder or a CAN log",
        description=(
            "Identify an all-pole model from a CSV record with a header row (columns in SI "
            "units; separated by commas, semicolons or tabs, the latter two with a decimal "
            "comma or point), from a campaign's run folder, or from any python-can log file "
            f"of a run ({', '.join(LOG_SUFFIXES)}), re-decoded with the DBC."
        ),
    )
    p.add_argument("file", type=Path, help="CSV record, run folder or CAN log file")
    cols = p.add_argument_group("columns")
    cols.add_argument("--time-col", default="t", help="time column in s (default: t)")
    cols.add_argument("--input-col", default="u", help="input column (default: u)")
    cols.add_argument("--output-col", default="y", help="output column (default: y)")
    cols.add_argument(
        "--dt", type=float, metavar="S", help="sample interval in s, when there is no time column"
    )
    ramp = p.add_argument_group("analytic input (when only the response was recorded)")
    ramp.add_argument("--ramp-time", type=float, metavar="S", help="ramp time tau in s (0: step)")
    ramp.add_argument("--input-final", type=float, metavar="X", help="input's final value x(inf)")
    ramp.add_argument(
        "--ramp-start", type=float, default=0.0, metavar="S", help="ramp start in s (default 0)"
    )
    cols.add_argument(
        "--intersample",
        choices=("auto", "foh", "zoh"),
        help="the input between samples: foh linear (a continuous command), zoh held (steps, "
        "staircases); default: the record's sidecar, else read off the input's shape",
    )
    d = Settings()  # the defaults live there, once
    method = p.add_argument_group(
        "method (ident.Settings; for a run folder or log the run's settings, then these)"
    )
    method.add_argument(
        "--method",
        choices=("refined", "moments"),
        help=f"refined: output error from the moment start, with covariance and dead time; "
        f"moments: the paper's method alone (default {d.method})",
    )
    method.add_argument("--order", type=int, help="fix the order instead of the rule choosing")
    method.add_argument(
        "--max-order", type=int, help=f"highest order in the ladder (default {d.max_order})"
    )
    method.add_argument(
        "--order-threshold",
        type=float,
        metavar="F",
        help=(
            "order rule: a higher order is taken while it leaves at most this share of the "
            f"lower order's misfit (default {d.order_threshold})"
        ),
    )
    method.add_argument(
        "--tail-window",
        type=float,
        metavar="S",
        help="tail averaged for y(inf), in s (default: last 10%% after the ramp)",
    )
    method.add_argument(
        "--baseline",
        choices=("auto", "zero", "fit"),
        help=f"the response's offset: zero (at rest at 0), fit (a parameter), auto (fit when "
        f"samples before the ramp pin it; default {d.baseline})",
    )
    method.add_argument(
        "--tail-tolerance",
        type=float,
        metavar="F",
        help=(
            "truncation condition (16): largest relative coefficient change the unrecorded "
            f"tail may cause (default {d.tail_tolerance:g})"
        ),
    )
    frames = p.add_argument_group("CAN logs and run folders")
    frames.add_argument(
        "--config",
        type=Path,
        help="bench config for a bare log's settings (default configs/bench.toml)",
    )
    frames.add_argument("--node-id", type=int, help="the drive's node id (default: the run's)")
    frames.add_argument("--dbc", type=Path, help="the protocol (default configs/drive.dbc)")
    frames.add_argument(
        "--eds",
        type=Path,
        help="a CANopen drive's EDS: read the log as CANopen (mapping from --config's [drive])",
    )
    frames.add_argument(
        "--feedback-sampled",
        choices=("at_sync", "after_cycle"),
        help="when the drive's answer to a SYNC measured the velocity: at the SYNC (CiA 301's "
        "synchronous TPDO) or after the cycle it began (default: the run's, else [drive]'s, "
        "else at_sync for CANopen and after_cycle for a DBC drive)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ident import identify
    from rig.app.console import show
    from rig.app.report import result_view
    from rig.io.recordfile import (
        CsvLayout,
        check_regular_file,
        read_csv_record,
        read_sidecar,
        sidecar_path,
    )
    from rig.io.storage import to_json

    if not args.file.is_dir():
        check_regular_file(args.file)  # a FIFO or /dev/zero would block or never end
    if args.file.is_dir() or args.file.suffix.lower() in LOG_SUFFIXES:
        return _run_frames(args)
    if args.file.suffix.lower() not in RECORD_SUFFIXES:
        raise RigError(
            f"{args.file}: rig identify reads a CSV record (.csv, .txt), a run folder or a CAN "
            f"log ({', '.join(LOG_SUFFIXES)}), not a {args.file.suffix or 'suffix-less'} file"
        )
    frames_only = {"--node-id": args.node_id, "--dbc": args.dbc, "--eds": args.eds,
                   "--feedback-sampled": args.feedback_sampled}  # fmt: skip
    given = [flag for flag, value in frames_only.items() if value is not None]
    if given:
        raise RigError(
            f"{args.file}: {given[0]} reads CAN frames (a log or a run folder); a CSV record "
            "holds its samples already"
        )
    side = read_sidecar(args.file)  # what the run knew, beside a run's record.csv
    layout = CsvLayout(
        time_col=args.time_col,
        input_col=args.input_col,
        output_col=args.output_col,
        dt_s=args.dt,
        ramp_time_s=args.ramp_time,
        input_final=args.input_final,
        ramp_start_s=args.ramp_start,
        intersample=args.intersample or str(side.get("intersample", "auto")),
    )
    read = read_csv_record(args.file, layout)
    record = read.record
    base = Settings()
    if isinstance(side.get("ident"), dict):
        try:
            base = Settings(**side["ident"])
        except (TypeError, ValueError) as exc:
            raise RigError(f"{sidecar_path(args.file)}: its ident settings: {exc}") from None
    result = identify(record, _settings(args, base))
    for warning in read.unit_warnings():
        print(f"warning: {args.file}: {warning}", file=sys.stderr)
    if args.json:
        doc = {"file": str(args.file), "time_unit": read.time_unit, **result.as_dict()}
        sys.stdout.write(to_json(doc) + "\n")
    else:
        source = str(args.file)
        if read.time_unit != "s":
            source += f" (time in {read.time_unit}, read as s)"
        show(sys.stdout, result_view(result, source=source))
    return 0


def _overrides(args: argparse.Namespace) -> dict[str, object]:
    given = {
        "method": args.method,
        "order": args.order,
        "max_order": args.max_order,
        "order_threshold": args.order_threshold,
        "tail_window_s": args.tail_window,
        "tail_tolerance": args.tail_tolerance,
        "baseline": args.baseline,
    }
    return {k: v for k, v in given.items() if v is not None}


def _settings(args: argparse.Namespace, base: Settings) -> Settings:
    try:
        return dataclasses.replace(base, **_overrides(args))
    except (TypeError, ValueError) as exc:
        raise RigError(f"the identification options: {exc}") from None


def _run_frames(args: argparse.Namespace) -> int:
    from ramprig_configs.device import SAMPLING_WORDS
    from rig.app.config import load_bench
    from rig.app.console import show
    from rig.app.offline import identify_path
    from rig.app.report import result_view
    from rig.io.storage import to_json

    bench = load_bench(args.config)
    result, rec, _ = identify_path(
        args.file, bench.campaign, args.node_id, _overrides(args), dbc=args.dbc,
        drive=bench.drive, eds=args.eds, folder=bench.source.parent,
        feedback_sampled=args.feedback_sampled,
    )  # fmt: skip
    source = (
        f"{rec.source} ({rec.commands} commands, {rec.feedback} feedback frames "
        f"{SAMPLING_WORDS[rec.read_as]})"
    )
    if rec.bad_lines:
        print(
            f"warning: {rec.source}: {rec.bad_lines} line(s) that are not CAN frames skipped",
            file=sys.stderr,
        )
    if rec.damaged:
        print(
            f"warning: {rec.source} ends damaged ({rec.damaged}); identified from what came before",
            file=sys.stderr,
        )
    if rec.after:
        print(f"warning: {rec.source}: {rec.after}", file=sys.stderr)
    if args.json:
        doc = {"file": str(rec.source), "feedback_read": rec.read_as, **result.as_dict()}
        sys.stdout.write(to_json(doc) + "\n")
    else:
        show(sys.stdout, result_view(result, source=source))
    return 0
