"""``rig view <campaign folder>``: open a saved campaign recording in the Rerun viewer."""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

from rig.app.viz import RRD_FILE, VizError, viewer_executable


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "view",
        help="open a campaign's recording in the Rerun viewer",
        description=(
            f"Open <campaign folder>/{RRD_FILE} (or an .rrd file) in the Rerun viewer, bound "
            "to 127.0.0.1."
        ),
    )
    p.add_argument("path", type=Path, help="campaign folder or .rrd file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    path = args.path / RRD_FILE if args.path.is_dir() else args.path
    if not path.is_file():
        raise VizError(f"{path}: no recording here (a campaign folder holds {RRD_FILE})")
    return subprocess.call([viewer_executable(), "--bind", "127.0.0.1", str(path)])
