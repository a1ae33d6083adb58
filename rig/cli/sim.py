"""``rig sim``: the simulated drive on a CAN bus, the same as ``python -m plant_sim``.

With ``rig.app.embedded`` the only part of ``rig`` that imports ``plant_sim``: this is its
command line under rig's name (light to import; the drive loads when it runs)."""

from __future__ import annotations

import argparse

from plant_sim import cli as drive_cli


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sim",
        help="run the simulated drive on a CAN bus until Ctrl-C",
        description=(
            "The simulated drive (plant_sim) on any python-can bus, until Ctrl-C or "
            "--duration: ramprig's DBC, or a CANopen device from an EDS; the same command "
            "as python -m plant_sim."
        ),
    )
    drive_cli.add_arguments(p)
    p.set_defaults(func=drive_cli.run)
