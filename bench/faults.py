"""The fault matrix as a report: every fault, how it was detected, where the drive ended,
frames kept / logged / received, the run's status, and whether all the rig promises held.

Setup: configs/bench.toml's default drive on the virtual bus, one 30 m/min run per fault,
the plant simulator's seeded fault injection (or a failing bus or frame log), watchdog 20
cycles; last, the rig process killed with SIGKILL mid-campaign and resumed. Exits 1 if any
row does not hold. The same matrix runs as tests/test_faults.py.
Run: ``.venv/bin/python bench/faults.py``.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

from rig.faultmatrix import format_rows, run_matrix, run_sigkill


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        rows = run_matrix(Path(tmp))
        rows.append(run_sigkill(Path(tmp) / "sigkill"))
        elapsed = time.perf_counter() - start
    print(__doc__.split("\n\n")[1].replace("\n", " "))
    print()
    print(format_rows(rows))
    failed = [r for r in rows if not r.held]
    print(f"\n{len(rows) - len(failed)} of {len(rows)} rows hold ({elapsed:.1f} s)")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
