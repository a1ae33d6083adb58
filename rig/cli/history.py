"""rig history: the campaigns of each drive, their trend, the drift from the baseline.

    rig history                         the drives (and the campaigns, if there is one drive)
    rig history --drive ID              that drive's campaigns (ID: its id, or a unique part
                                        of its id or name)
    rig history --drive ID --trend      each figure per line speed against time; writes
                                        <out>/trend-<drive>.html and .rrd
    rig history --baseline CAMPAIGN     mark a campaign (its id's first digits, or its folder)
                                        as its drive's baseline
    rig history --drift                 the latest campaign of each drive against its baseline;
                                        exit 3 while a drift alarm stands
    rig history sync [FOLDER ...]       store campaign folders (default: all under --out)

The database: --history URL, else the config's [history] url, else <out>/history.sqlite.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from rig.errors import EXIT_DRIFT, EXIT_OK, EXIT_RUN_FAILED, RigError

if TYPE_CHECKING:
    from rig.app.config import HistoryConfig
    from rig.io.history_db import HistoryDB, StoredCampaign


def _where(p: argparse.ArgumentParser, default: object = None) -> None:
    out = default if default is not None else Path("logs")
    p.add_argument("--history", metavar="URL", default=default,
                   help="a SQLAlchemy URL (postgresql://...) or a SQLite file")  # fmt: skip
    p.add_argument("--out", type=Path, default=out,
                   help="the campaigns' folder (default logs/; its history.sqlite)")  # fmt: skip
    p.add_argument("--config", type=Path, default=default,
                   help="bench config whose [history] to use (default: the bundled)")  # fmt: skip


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "history",
        help="campaigns per drive, their trend and the drift from the baseline",
        description=__doc__.split("\n\n", 1)[0],
        epilog="\n\n".join(__doc__.split("\n\n")[1:]),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _where(p)
    p.add_argument("--drive", metavar="ID", help="one drive: its id or a unique part of it")
    p.add_argument("--trend", action="store_true", help="each figure against time per speed")
    p.add_argument("--drift", action="store_true",
                   help="latest campaign against the baseline; exit 3 on an alarm")  # fmt: skip
    p.add_argument("--baseline", metavar="CAMPAIGN",
                   help="mark this campaign (id prefix or folder) as the baseline")  # fmt: skip
    p.set_defaults(func=run, action=None)
    actions = p.add_subparsers(dest="action", metavar="sync", help="store campaign folders")
    s = actions.add_parser(
        "sync",
        help="store campaign folders in the history (those a database that was down missed)",
        description="Store each campaign folder (or every campaign folder under a folder) "
        "in the history; a campaign already stored is not stored twice.",
    )
    s.add_argument("paths", nargs="*", type=Path, metavar="FOLDER",
                   help="campaign folders, or folders of them (default: --out)")  # fmt: skip
    _where(s, argparse.SUPPRESS)
    s.set_defaults(func=run_sync)


def _url(args: argparse.Namespace) -> str:
    from rig.app.config import load_bench
    from rig.app.history import history_url

    return history_url(load_bench(args.config).history, args.out, args.history)


def _open(args: argparse.Namespace, *, create: bool) -> HistoryDB:
    from rig.app.history import open_history

    url = _url(args)
    if not create and url.startswith("sqlite:///"):
        file = Path(url[len("sqlite:///") :])
        if not file.exists():
            raise RigError(
                f"no history at {file} (every campaign writes one beside its folder; "
                "--history names another, rig history sync fills one from campaign folders)"
            )
    return open_history(url)


def run(args: argparse.Namespace) -> int:
    from rig.app.console import show

    with _open(args, create=False) as db:
        if args.baseline is not None:
            _mark(db, args)
            if not (args.drift or args.trend):
                return EXIT_OK
        drives = db.drives()
        if not drives:
            raise RigError(f"the history {db.shown} holds no campaign yet")
        chosen = _drive(args.drive, drives) if args.drive else None
        if args.trend:
            return _trend(db, args, chosen or _only(drives, "--trend"))
        if args.drift:
            return _drift(db, [chosen] if chosen else [d[0] for d in drives])
        if chosen is None and len(drives) > 1:
            from rig.app.history_view import drives_view

            show(sys.stdout, drives_view(drives, db.shown))
            return EXIT_OK
        from rig.app.history import baseline_of
        from rig.app.history_view import campaigns_view

        drive_id = chosen or drives[0][0]
        campaigns = db.campaigns(drive_id)
        base = baseline_of(campaigns)
        show(sys.stdout, campaigns_view(campaigns, base.uid if base else None))
        return EXIT_OK


def _drive(given: str, drives: list[tuple[str, str, int, str]]) -> str:
    exact = [d[0] for d in drives if d[0] == given]
    if exact:
        return exact[0]
    part = given.casefold()
    found = [d[0] for d in drives if part in d[0].casefold() or part in d[1].casefold()]
    if len(found) == 1:
        return found[0]
    known = "; ".join(d[0] for d in drives)
    what = "matches several drives" if found else "is no drive of the history"
    raise RigError(f"--drive {given!r} {what} (drives: {known})")


def _only(drives: list[tuple[str, str, int, str]], option: str) -> str:
    if len(drives) == 1:
        return drives[0][0]
    raise RigError(f"{option}: the history holds {len(drives)} drives; name one with --drive")


def _find_campaign(db: HistoryDB, given: str) -> StoredCampaign:
    from rig.app.history import entry

    path = Path(given)
    uid = entry(path)[0]["uid"] if path.is_dir() else None
    found = [c for c in db.campaigns() if (c.uid == uid if uid else c.uid.startswith(given))]
    if len(found) != 1:
        what = "matches several campaigns" if found else "is no campaign of the history"
        raise RigError(f"--baseline {given!r} {what} (rig history --drive ID lists them)")
    return found[0]


def _mark(db: HistoryDB, args: argparse.Namespace) -> None:
    from rig.app.history import comparable, now_utc
    from rig.app.history_view import when

    campaign = _find_campaign(db, args.baseline)
    if not comparable(campaign):
        raise RigError(
            f"the campaign of {when(campaign.started_utc)} UTC ({campaign.uid[:12]}) has no "
            "identified line speed to compare later campaigns with (every run halted, failed "
            "or rate-limited): it cannot be the baseline; mark one whose runs were identified"
        )
    db.mark_baseline(campaign.drive_id, campaign.uid, now_utc())
    print(f"baseline of {campaign.drive_id}: the campaign of {when(campaign.started_utc)} UTC "
          f"({campaign.uid[:12]}, {campaign.folder})")  # fmt: skip


def _drift(db: HistoryDB, drive_ids: list[str]) -> int:
    from rig.app.console import show
    from rig.app.history import against_baseline, baseline_of, uncompared
    from rig.app.history_view import drift_view

    alarm = False
    parts: list[object] = []
    for drive_id in drive_ids:
        campaigns = db.campaigns(drive_id)
        latest = campaigns[-1]
        base = baseline_of(campaigns)
        report = against_baseline(latest, base, _cfg_for(latest))
        if report is None:
            parts.append(f"{drive_id}: {uncompared(base, 'its latest campaign')}")
            continue
        alarm |= report.alarm
        parts += [drift_view(report, base, latest), ""]
    show(sys.stdout, *parts)
    return EXIT_DRIFT if alarm else EXIT_OK


def _cfg_for(campaign: StoredCampaign) -> HistoryConfig:
    """The tolerance the campaign's own bench asked for (its snapshot), else the default."""
    from rig.app.config import HistoryConfig
    from rig.app.resume import load_snapshot

    try:
        return load_snapshot(Path(campaign.folder)).history
    except RigError:  # its folder is elsewhere (another bench's): the defaults
        return HistoryConfig()


def _trend(db: HistoryDB, args: argparse.Namespace, drive_id: str) -> int:
    from rig.app.console import show
    from rig.app.history import baseline_of
    from rig.app.history_view import trend_view
    from rig.app.trend import drifts_against, write_trend

    campaigns = db.campaigns(drive_id)
    base = baseline_of(campaigns)
    drifts = drifts_against(campaigns, base, _cfg_for)
    show(sys.stdout, trend_view(campaigns))
    args.out.mkdir(parents=True, exist_ok=True)
    html, rrd = write_trend(args.out, campaigns, base, drifts)
    print(f"trend: {html}\nrecording: {rrd} (rig view {rrd})")
    return EXIT_OK


def run_sync(args: argparse.Namespace) -> int:
    from rig.app.history import campaign_folders, store_folder
    from rig.errors import one_line
    from rig.io.history_db import HistoryError

    folders = campaign_folders(args.paths or [args.out])
    if not folders:
        raise RigError(f"no campaign folder in {', '.join(map(str, args.paths or [args.out]))}")
    failed = 0
    with _open(args, create=True) as db:
        for folder in folders:
            try:
                what, row = store_folder(db, folder)
            except HistoryError:
                raise
            except RigError as exc:
                print(f"warning: skipped {folder}: {one_line(exc)}", file=sys.stderr)
                failed += 1
                continue
            print(f"{what:9} {folder} ({row['drive_id']})")
        print(f"history: {db.shown}")
    return EXIT_RUN_FAILED if failed else EXIT_OK
