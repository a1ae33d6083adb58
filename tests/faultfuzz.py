"""Random combinations of the simulated drive's faults, each run as a fault-matrix row.

``bench/fault_fuzz.py`` prints a long draw; ``tests/test_faults.py`` runs a short one. The
rules are the fault matrix's checks that hold whatever the faults (``RULES``); how a run
ended is tallied, not judged, since with several faults more than one outcome is right.
"""

from __future__ import annotations

import collections
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from faultmatrix import DEFAULT_PLANT, FaultCase, run_case

from plant_sim import load_config

LINE_SPEEDS_M_MIN = (6.0, 30.0, 96.0)
RULES = ("drive ", "last command on the bus", "frames logged", "the carriage went")
"""The fault-matrix checks that hold whatever the faults (their texts begin so)."""
NEVER_COMMANDED = "last command on the bus None"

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
    "pump lost": lambda r: {"pump_lost_at_s": r.uniform(0.3, 3.0)},
    "foreign": lambda r: {"foreign_frames_per_cycle": 3},
}


BLIND = {"reversed command"}, {"reversed feedback", "dead feedback", "frozen feedback"}
"""Pairs no rig can see from the bus: a valve reversed under a feedback that is reversed too
(a drive whose own direction parameter flips both), dead, or frozen before the first
motion. Every frame then says the carriage goes the commanded way, or not at all, while
it runs back to its end stop (303 mm of the 300 behind it at 96 m/min); only the bench's
overtravel switches in the drive's enable chain stop it (README, "When things go wrong").
Not drawn."""


AROUND: dict[str, Callable[[random.Random], dict[str, Any]]] = {
    "bus send fails": lambda r: {"send_fails_after": r.randint(50, 1200), "disabled_last": False},
    "bus-off and back": lambda r: {"recv_fails": range(k := r.randint(50, 1200), k + 3)},
    "disk full": lambda r: {"log_fails_after": r.randint(50, 2000)},
    "simulation raises": lambda r: {"inject": "simulation raises"},
    "settling check raises": lambda r: {"inject": "settling check raises"},
    "second master": lambda r: {"inject": "second master"},
}
"""Failures around the rig (the fault matrix's): at most one a run, beside the drive's. A
refused send leaves no last command to see: the drive's own timeout stops it."""


def draw(rng: random.Random, index: int, clock: str = "lockstep") -> FaultCase:
    """1 to 3 faults: the drive's, and at most one around the rig; the run on ``clock``
    (the same draw on either)."""
    outside = rng.choice(sorted(AROUND)) if rng.random() < 1 / 3 else None
    count = rng.choice((1, 2, 3)) - (outside is not None)
    while True:
        names = rng.sample(sorted(FAULTS), count)
        if not all(side & set(names) for side in BLIND):
            break
    faults: dict[str, Any] = {}
    for name in names:
        faults |= FAULTS[name](rng)
    around = {} if outside is None else AROUND[outside](rng)
    names += [] if outside is None else [outside]
    speed = rng.choice(LINE_SPEEDS_M_MIN)
    protocol = rng.choice(("dbc", "canopen"))
    plant = load_config(DEFAULT_PLANT)
    return FaultCase(
        f"{index:3d} {protocol:7s} {speed:4g} m/min: {', '.join(names)}",
        faults,
        status="any",
        campaign={"line_speeds_m_min": (speed,), "clock": clock},
        protocol=protocol,
        max_travel_m=plant.travel_ahead_m,  # the end stops, not the budgets short of them
        max_backward_m=plant.travel_behind_m,
        **around,
    )


@dataclass
class Fuzz:
    tally: collections.Counter[str] = field(default_factory=collections.Counter)
    """Runs by how they ended."""
    broken: list[str] = field(default_factory=list)
    """A line for each run that broke a rule."""


def fuzz(out: Path, runs: int, seed: int, clock: str = "lockstep") -> Fuzz:
    """``runs`` draws from ``seed``, each run on ``clock``: "lockstep", or "realtime", where
    the settling checks run on their worker thread beside the loop and every run takes its
    seconds of wall time."""
    rng = random.Random(seed)
    result = Fuzz()
    for index in range(runs):
        case = draw(rng, index, clock)
        try:
            row = run_case(case, out / str(index), channel=f"fuzz_{clock}_{seed}_{index}")
        except Exception as exc:  # a rule too: nothing may escape a run
            result.broken.append(f"{case.name}: raised {type(exc).__name__}: {exc}")
            continue
        result.tally[row.status] += 1
        # "None": no command ever reached the bus (the run could not start), so none was
        # left standing either.
        why = [w for w in row.why if w.startswith(RULES) and not w.startswith(NEVER_COMMANDED)]
        if why:
            result.broken.append(f"{case.name} ({case.faults}): {row.status}: {'; '.join(why)}")
    return result
