"""``rig report <campaign folder>``: make the campaign's report.html again from its files."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report",
        help="make a campaign's report.html again from its folder",
        description=(
            "Read a campaign folder (its snapshot, each finished run's frames re-identified, "
            "as --resume does) and write report.html in it: one self-contained page with the "
            "schedule, the compensation, one plot per run, the warnings and the drive's history "
            "up to this campaign."
        ),
    )
    p.add_argument("folder", type=Path, help="campaign folder")
    p.add_argument("--history", metavar="URL",
                   help="the history the campaign was stored in, if not its config's or the "
                        "default (history.sqlite beside the campaign folder)")  # fmt: skip
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rig.app.htmlreport import load_view, write_report

    path = write_report(load_view(args.folder, args.history))
    print(path)
    return 0
