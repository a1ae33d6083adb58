"""Random combinations of faults, each run checked as the fault matrix checks a run.

The fault matrix (``bench/faults.py``) runs every fault the simulated drive offers, one at a
time, and checks each against what the rig must then do. A real drive fails in more than
one way at once: a frozen feedback on a bus that drops frames, an E-stop on a drive that
runs at the wrong scale. This bench draws 1 to 3 faults at a time (seeded): the drive's,
and in a third of the runs one around the rig (a refused send, a bus-off and back, a full
disk, a simulation or a settling check that raises, a second master); a line speed (6, 30
or 96 m/min) and a protocol (ramprig's DBC or CANopen). It runs them as a fault-matrix
row (``tests/faultmatrix.py``: the rig's run on the virtual bus, a tap decoding every frame
from the DBC or the EDS), and holds each run to what must be true whatever the faults:

- the simulated drive at rest and disabled at the end, with its own clock run on 2 s;
- the last command on the bus Enable low at set-point 0 (where one was sent and the bus
  took frames);
- the frame log whole: every frame logged reads back;
- the carriage short of both end stops (the drive's stroke: 4.7 m ahead, 0.3 m behind);
- no exception out of the run.

How each run ended (ok, failed, aborted) is tallied, not judged: with several faults more
than one outcome is right. Pairs the bus cannot show (``BLIND``) are not drawn. Exits 1 if
any run breaks a rule.

The runs are lockstep by default. ``--clock realtime`` runs the same draw on the wall clock,
as a bench runs a real drive: the settling checks then run on their worker thread beside
the cycle loop (a raising one raises there), and each run takes its seconds of wall time
(some 2 s a run, most of them aborted early).
Run: ``.venv/bin/python bench/fault_fuzz.py`` (``--runs N``, default 100; ``--seed S``;
``--clock lockstep|realtime``).
"""

from __future__ import annotations

# isort: off
import ramprig_configs  # noqa: F401  (before numpy: one BLAS thread, as the rig runs)

# isort: on
import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from faultfuzz import fuzz

from ramprig_configs.canbus import quiet_library_logs


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=100, help="runs (default 100)")
    parser.add_argument("--seed", type=int, default=1, help="the draw's seed (default 1)")
    parser.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep",
                        help="the runs' clock (default lockstep)")  # fmt: skip
    args = parser.parse_args()
    quiet_library_logs()  # the canopen package's SDO timeouts: the run says what came of them
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        result = fuzz(Path(tmp), args.runs, args.seed, args.clock)
    elapsed = time.perf_counter() - start
    print(__doc__.split("\n\n")[1].replace("\n", " "))
    print()
    print(f"{args.runs} runs (seed {args.seed}, {args.clock}) in {elapsed:.0f} s: "
          + ", ".join(f"{n} {status}" for status, n in sorted(result.tally.items())))  # fmt: skip
    for line in result.broken:
        print(f"BROKEN {line}")
    print(f"{args.runs - len(result.broken)} of {args.runs} runs keep every rule")
    return 1 if result.broken else 0


if __name__ == "__main__":
    sys.exit(main())
