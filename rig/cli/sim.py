"""``rig sim``: the simulated drive on a CAN bus, the same as ``python -m plant_sim``."""

from __future__ import annotations

import argparse

from plant_sim import cli as plant_cli


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sim",
        help="run the simulated drive on a CAN bus until Ctrl-C",
        description=plant_cli.__doc__.splitlines()[0] if plant_cli.__doc__ else None,
    )
    plant_cli.add_arguments(p)
    p.set_defaults(func=plant_cli.run)
