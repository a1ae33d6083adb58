"""``rig view <campaign folder>``: open a saved campaign recording in the Rerun viewer, or
with ``--web`` serve Rerun's web viewer on 127.0.0.1 (a machine without a display)."""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

from rig.app.rrd import RRD_FILE, VIEWER_PORT, WEB_VIEWER_PORT


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"{port}: a TCP port is 1..65535")
    return port


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "view",
        help="open a campaign's recording in the Rerun viewer",
        description=(
            f"Open <campaign folder>/{RRD_FILE} (or an .rrd file) in the Rerun viewer, bound "
            "to 127.0.0.1; with --web serve Rerun's web viewer on 127.0.0.1 and print the "
            "address to open in a browser."
        ),
    )
    p.add_argument("path", type=Path, help="campaign folder or .rrd file")
    p.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1")
    p.add_argument("--port", type=_port, default=WEB_VIEWER_PORT,
                   help=f"web viewer port (default {WEB_VIEWER_PORT})")  # fmt: skip
    p.add_argument("--grpc-port", type=_port, default=VIEWER_PORT,
                   help=f"the viewer's data port (default {VIEWER_PORT})")  # fmt: skip
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rig.app.viz import VizError, require_display, serve_web, viewer_executable

    path = args.path / RRD_FILE if args.path.is_dir() else args.path
    if not path.is_file():
        from rig.app.resume import CAMPAIGN_FILE
        from rig.app.summary import SUMMARY_JSON

        folder = args.path
        if (folder / CAMPAIGN_FILE).is_file() and not (folder / SUMMARY_JSON).is_file():
            raise VizError(
                f"{folder}: the campaign did not finish (stopped or killed), and its recording "
                f"is written at its end: rig campaign --resume {folder} finishes it; rig "
                f"report {folder} shows its runs so far"
            )
        raise VizError(f"{path}: no recording here (a campaign folder holds {RRD_FILE})")
    if args.web:
        if args.port == args.grpc_port:
            raise VizError(f"--port and --grpc-port are both {args.port}: the viewer needs two")
        return serve_web(path, grpc_port=args.grpc_port, web_port=args.port)
    require_display()
    return subprocess.call([viewer_executable(), "--bind", "127.0.0.1", str(path)])
