"""The fault matrix as a report: every fault, how it was detected, where the drive ended,
frames kept / logged / received, the run's status, and whether all the rig promises held.

Setup: configs/bench.toml's default drive on the virtual bus, one 30 m/min run per fault,
the plant simulator's seeded fault injection (or a failing bus, simulation, settling check
or frame log, or a second master), watchdog 20 cycles, rest band 5 mm/s held 50 cycles;
then the rig as a user runs it, in subprocesses: SIGTERM and SIGHUP mid-ramp, a second rig
on the campaign folder, a disk that fills up at four sizes, a resume that finds a damaged
run, refusals before any frame, SIGKILL and --resume. Exits 1 if any row does not hold. The
same rows run as tests/test_faults.py.
Run: ``.venv/bin/python bench/faults.py``.
"""

from __future__ import annotations

# isort: off
import ramprig_configs  # noqa: F401  (before numpy: one BLAS thread, as the rig runs)

# isort: on
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from faultmatrix import format_rows, run_matrix, run_process_rows


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        rows = run_matrix(Path(tmp))
        rows += run_process_rows(Path(tmp) / "process")
        elapsed = time.perf_counter() - start
    print(__doc__.split("\n\n")[1].replace("\n", " "))
    print()
    print(format_rows(rows))
    failed = [r for r in rows if not r.held]
    print(f"\n{len(rows) - len(failed)} of {len(rows)} rows hold ({elapsed:.1f} s)")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
