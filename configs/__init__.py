"""The files a bench is set up with, and their readers; installed as ``ramprig_configs``.

``drive.dbc`` is the CAN contract between the rig and the drive, ``bench.toml`` the default
bench, ``plant/*.toml`` the simulated drives. Neutral ground: ``rig`` and ``plant_sim`` both
read these files through this package (``contract`` for the DBC, ``tomlconfig`` for TOML)
and neither imports the other to do so. They are package data, so a plain ``pip install``
or a wheel has them too, and ``rig campaign`` works from any folder.
"""

from __future__ import annotations

import os
from importlib.resources import files
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
"""One BLAS thread unless the environment says otherwise (read when numpy loads, so this
package is imported first: by ``rig``'s command line, by the benches). The rig's matrices are
a few states wide: BLAS threads never pay for themselves there, and beside another busy
process their hand-offs cost milliseconds a call (``bench/ident_speed.py`` on a loaded
2-core machine: refined 62.6 ms with the default threads, 39.8 ms with one; moments 39 ms and
5 ms)."""

from ramprig_configs.heap import keep_freed_memory  # noqa: E402  (after the BLAS threads)

keep_freed_memory()

DRIVE_DBC = "drive.dbc"
BENCH_TOML = "bench.toml"
DEFAULT_PLANT = "plant/flying_saw.toml"


def path(name: str) -> Path:
    """The bundled file ``name`` (e.g. ``"drive.dbc"``, ``"plant/flying_saw.toml"``)."""
    found = Path(str(files(__name__).joinpath(name)))
    if not found.is_file():
        raise FileNotFoundError(f"{found}: not among ramprig's bundled configs")
    return found
