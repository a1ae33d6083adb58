"""``rig sim``: the simulated drive on a CAN bus, the same as ``python -m plant_sim``."""

from __future__ import annotations

import argparse

from plant_sim import cli as drive_cli


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sim",
        help="run the simulated drive on a CAN bus until Ctrl-C",
        description=drive_cli.__doc__.splitlines()[0] if drive_cli.__doc__ else None,
    )
    drive_cli.add_arguments(p)
    p.set_defaults(func=drive_cli.run)
