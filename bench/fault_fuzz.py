"""Random combinations of faults, each run checked as the fault matrix checks a run.

The fault matrix (``bench/faults.py``) runs every fault the simulated drive offers, one at a
time, and checks each against what the rig must then do. A real drive fails in more than
one way at once: a frozen feedback on a bus that drops frames, an E-stop on a drive that
runs at the wrong scale. This bench draws 1 to 3 faults at a time (seeded), a line speed
(6, 30 or 96 m/min) and a protocol (ramprig's DBC or CANopen), runs them as a fault-matrix
row (``tests/faultmatrix.py``: the rig's run on the virtual bus, a tap decoding every frame
from the DBC or the EDS), and holds each run to what must be true whatever the faults:

- the simulated drive at rest and disabled at the end, with its own clock run on 2 s;
- the last command on the bus Enable low at set-point 0;
- the frame log whole: every frame logged reads back;
- the carriage short of both end stops (the drive's stroke: 4.7 m ahead, 0.3 m behind);
- no exception out of the run.

How each run ended (ok, failed, aborted) is tallied, not judged: with several faults more
than one outcome is right. Pairs the bus cannot show (``BLIND``) are not drawn. Exits 1 if
any run breaks a rule.
Run: ``.venv/bin/python bench/fault_fuzz.py`` (``--runs N``, default 100; ``--seed S``).
"""

from __future__ import annotations

# isort: off
import ramprig_configs  # noqa: F401  (before numpy: one BLAS thread, as the rig runs)

# isort: on
import argparse
import collections
import random
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from faultmatrix import DEFAULT_PLANT, FaultCase, run_case

from plant_sim import load_config
from ramprig_configs.canbus import quiet_library_logs

LINE_SPEEDS_M_MIN = (6.0, 30.0, 96.0)
RULES = ("drive ", "last command on the bus", "frames logged", "the carriage went")
"""The fault-matrix checks that hold whatever the faults (their texts begin so)."""

Draw = Callable[[random.Random], dict[str, Any]]
FAULTS: dict[str, Draw] = {
    "drop": lambda r: {"drop_probability": r.choice((0.01, 0.05, 0.2))},
    "delay": lambda r: {"delay_s": 0.01, "delay_probability": 0.1},
    "duplicate": lambda r: {"duplicate_probability": 0.1},
    "corrupt": lambda r: {"corrupt_crc_probability": 0.05},
    "stale": lambda r: {"stale_counter_probability": 0.05},
    "silent": lambda r: {"stop_after_s": r.uniform(0.3, 3.0)},
    "reboot": lambda r: {"reboot_at_s": r.uniform(0.3, 3.0)},
    "emergency": lambda r: {"emergency_at_s": r.uniform(0.3, 3.0)},
    "creep": lambda r: {"creep_m_s": r.choice((-0.05, -0.01, 0.01, 0.05))},
    "limit": lambda r: {"setpoint_limit_m_s": r.choice((0.2, 0.4))},
    "gain": lambda r: {"setpoint_gain": r.choice((0.0, 0.5, 2.5, 3.0))},
    "reversed command": lambda r: {"reversed_command": True},
    "reversed feedback": lambda r: {"reversed_feedback": True},
    "enable lost": lambda r: {"enable_lost_at_s": r.uniform(0.3, 3.0)},
    "dead feedback": lambda r: {"dead_feedback": True},
    "frozen feedback": lambda r: {"frozen_feedback_at_s": r.uniform(0.3, 3.0)},
    "foreign": lambda r: {"foreign_frames_per_cycle": 3},
}


BLIND = {"reversed command"}, {"reversed feedback", "dead feedback", "frozen feedback"}
"""Pairs no rig can see from the bus: a valve reversed under a feedback that is reversed too
(a drive whose own direction parameter flips both), dead, or frozen before the first
motion. Every frame then says the carriage goes the commanded way, or not at all, while
it runs back to its end stop (303 mm of the 300 behind it at 96 m/min); only the bench's
overtravel switches in the drive's enable chain stop it (README, "When things go wrong").
Not drawn."""


def draw(rng: random.Random, index: int) -> FaultCase:
    while True:
        names = rng.sample(sorted(FAULTS), rng.choice((1, 2, 3)))
        if not all(side & set(names) for side in BLIND):
            break
    faults: dict[str, Any] = {}
    for name in names:
        faults |= FAULTS[name](rng)
    speed = rng.choice(LINE_SPEEDS_M_MIN)
    protocol = rng.choice(("dbc", "canopen"))
    plant = load_config(DEFAULT_PLANT)
    return FaultCase(
        f"{index:3d} {protocol:7s} {speed:4g} m/min: {', '.join(names)}",
        faults,
        status="any",
        campaign={"line_speeds_m_min": (speed,)},
        protocol=protocol,
        max_travel_m=plant.travel_ahead_m,  # the end stops, not the budgets short of them
        max_backward_m=plant.travel_behind_m,
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=100, help="runs (default 100)")
    parser.add_argument("--seed", type=int, default=1, help="the draw's seed (default 1)")
    args = parser.parse_args()
    quiet_library_logs()  # the canopen package's SDO timeouts: the run says what came of them
    rng = random.Random(args.seed)
    tally: collections.Counter[str] = collections.Counter()
    broken: list[str] = []
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for index in range(args.runs):
            case = draw(rng, index)
            try:
                row = run_case(case, Path(tmp) / str(index), channel=f"fuzz_{index}")
            except Exception as exc:  # a rule too: nothing may escape a run
                broken.append(f"{case.name}: raised {type(exc).__name__}: {exc}")
                continue
            tally[row.status] += 1
            why = [w for w in row.why if w.startswith(RULES)]
            if why:
                broken.append(f"{case.name} ({case.faults}): {row.status}: {'; '.join(why)}")
    elapsed = time.perf_counter() - start
    print(__doc__.split("\n\n")[1].replace("\n", " "))
    print()
    print(f"{args.runs} runs (seed {args.seed}) in {elapsed:.0f} s: "
          + ", ".join(f"{n} {status}" for status, n in sorted(tally.items())))  # fmt: skip
    for line in broken:
        print(f"BROKEN {line}")
    print(f"{args.runs - len(broken)} of {args.runs} runs keep every rule")
    return 1 if broken else 0


if __name__ == "__main__":
    sys.exit(main())
