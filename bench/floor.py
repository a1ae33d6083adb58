"""What a lockstep run costs at the least, on python-can and CPython: the floor under 100x.

At 100x real time the default run (600 cycles of 5 ms) has 30 ms of wall time, logging and
identification included. This bench times what any rig that logs its frames through
python-can and simulates this drive must do, with everything else left out: no driver
state machine and no checks, no recorder, no settling checks, no CANopen, no Rerun, no
report. Each piece is the cheapest form of it the project knows of, so the sum is a floor,
not an estimate:

- frames: a cycle's three frames (SYNC, command, feedback) as ``can.Message``, through the
  project's virtual bus (python-can's, without its deep copy) from one handle to the other;
  the two 8-byte payloads packed and unpacked with one precompiled ``struct`` each and
  their E2E CRC by table; the three written to python-can's ``BLFWriter``;
- physics: the default drive's ``advance`` over the cycle and its tacho's ``measure``;
- the run's ends: the identification of the run's own record (``ident.identify``, the
  default method and settings) and the files a run must leave to be read again (its BLF
  log closed, its ``result.json`` written and fsynced).

The record identified is the physics' own response to the default 30 m/min ramp, so the
identification works on what a real run gives it. Beside the floor, in the same run, the
rig's own default run (``bench/hil_loop.py``'s, DBC) and its split.

Measured at 19f74a8 (2 shared cores):

| what | ms a run | us a cycle |
|---|---|---|
| frames | 9.7 | 16.2 |
| physics | 4.1 | 6.8 |
| ends | 6.3 | 10.5 |
| floor | 20.1 (149x real time) | 33.5 |
| the rig's run | 85.3 (35x) | 142 |
| its cycle loop | 59.2 | 98.7 |
| its conclusion | 7.7 | 12.8 |
| the campaign around | 18.8 | 31.3 |

So python-can and CPython leave room for 100x; the rest of the rig's run is its own work
(the driver's phases and checks, the recorder and the settling checks, the simulated
drive's protocol, faults and status, the Rerun recording and the campaign's files), spread
over some twenty modules, none above a tenth of the run.

Run: ``.venv/bin/python bench/floor.py`` (``--repeat N``, median of N; default 7).
"""

from __future__ import annotations

# isort: off
import ramprig_configs  # noqa: F401  (before numpy: one BLAS thread, as the rig runs)

# isort: on
import argparse
import json
import os
import statistics
import struct
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import can
import hil_loop
import numpy as np

from ident import Record, identify
from plant_sim import Plant
from ramprig_configs.e2e import crc8_autosar
from ramprig_configs.virtualbus import VirtualBus
from rig.app.config import load_bench

TOML = Path(__file__).resolve().parent.parent / "configs" / "plant" / "flying_saw.toml"
CYCLE_S = 0.005
CYCLES = 600
SETPOINT_M_S = 0.5
RAMP_S = 0.35
HOLD_START_S = 0.2
BUDGET_S = CYCLES * CYCLE_S / 100.0
COMMAND = struct.Struct("<BBhH2x")
FEEDBACK = struct.Struct("<BBHbhB")


def setpoints() -> list[float]:
    t = np.arange(CYCLES) * CYCLE_S
    return list(SETPOINT_M_S * np.clip((t - HOLD_START_S) / RAMP_S, 0.0, 1.0))


def frames_s(u: list[float], log_dir: Path) -> float:
    """Three frames a cycle through the bus, packed, checked and logged: no physics."""
    channel = f"floor-{os.getpid()}-{time.monotonic_ns()}"
    rig, drive = VirtualBus(channel), VirtualBus(channel)
    writer = can.BLFWriter(str(log_dir / "frames.blf"), max_container_size=2048,
                           compression_level=1)  # fmt: skip
    start = time.perf_counter()
    for k, x in enumerate(u):
        sync = can.Message(arbitration_id=0x80, data=b"", is_extended_id=False)
        body = COMMAND.pack(0, k & 0xF | 0x10, round(x * 1e4), k & 0xFFFF)
        command = can.Message(arbitration_id=0x201, is_extended_id=False,
                              data=bytes((crc8_autosar(body[1:]),)) + body[1:])  # fmt: skip
        for frame in (command, sync):
            rig.send(frame)
            writer(frame)
        for _ in range(2):
            got = drive.recv(0.0)
            if got is not None and got.arbitration_id == 0x201:
                data = got.data
                if crc8_autosar(bytes(data[1:])) != data[0]:
                    raise AssertionError("command CRC")
                COMMAND.unpack(data)
        body = FEEDBACK.pack(0, k & 0xF | 0x90, 0, 0, round(x * 1e4), k & 0xFF)
        feedback = can.Message(arbitration_id=0x181, is_extended_id=False,
                               data=bytes((crc8_autosar(body[1:]),)) + body[1:])  # fmt: skip
        drive.send(feedback)
        got = rig.recv(0.0)
        got.channel = None  # as the frame log does: BLF keeps channel numbers only
        writer(got)
        if crc8_autosar(bytes(got.data[1:])) != got.data[0]:
            raise AssertionError("feedback CRC")
        FEEDBACK.unpack(got.data)
    writer.stop()
    elapsed = time.perf_counter() - start
    rig.shutdown()
    drive.shutdown()
    return elapsed


def physics_s(plant: Plant, u: list[float]) -> tuple[float, np.ndarray]:
    plant.reset()
    measured = np.empty(len(u))
    start = time.perf_counter()
    for k, x in enumerate(u):
        plant.advance(x, x, CYCLE_S)
        measured[k] = plant.measure()
    return time.perf_counter() - start, measured


def ends_s(u: list[float], measured: np.ndarray, log_dir: Path) -> float:
    """The identification of the record, and the files a run must leave behind."""
    t = np.arange(CYCLES) * CYCLE_S
    settings = load_bench().campaign.ident
    start = time.perf_counter()
    result = identify(Record(t, np.asarray(u), measured, intersample="zoh"), settings)
    path = log_dir / "result.json"
    with open(path, "w") as file:
        json.dump({"a": list(result.model.a), "method": result.method}, file)
        file.flush()
        os.fsync(file.fileno())
    return time.perf_counter() - start


def median_ms(fn: Callable[[], float], repeat: int) -> float:
    return 1e3 * statistics.median(fn() for _ in range(repeat))


def rig_run_ms(out: Path, repeat: int) -> dict[str, float]:
    """The rig's own default run (``bench/hil_loop.py``'s lockstep, DBC): the median wall
    time of ``repeat`` runs, and one more split into its cycle loop, its conclusion and the
    campaign around them."""
    wall = statistics.median(hil_loop.one_run("lockstep", out, "dbc")[0] for _ in range(repeat))
    spent: dict[str, float] = {}
    with hil_loop.timed_phases(spent):
        one = hil_loop.one_run("lockstep", out, "dbc")[0]
    return {
        "run": 1e3 * wall,
        "cycle loop": 1e3 * spent["drive"],
        "conclusion": 1e3 * spent["_conclude"],
        "campaign around": 1e3 * (one - spent["drive"] - spent["_conclude"]),
    }


def row(name: str, ms: float) -> str:
    return f"{name:<40}{ms:>10.1f}{ms / CYCLES * 1e3:>12.1f}{ms / (BUDGET_S * 1e3):>14.0%}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7, help="timed runs (default 7)")
    args = parser.parse_args()
    u = setpoints()
    plant = Plant.from_toml(TOML)
    _, measured = physics_s(plant, u)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        pieces = {
            "frames: 3 a cycle, packed, bus, BLF": lambda: frames_s(u, out),
            "physics: advance + measure": lambda: physics_s(plant, u)[0],
            "ends: identify + result.json": lambda: ends_s(u, measured, out),
        }
        floor = {name: median_ms(fn, args.repeat) for name, fn in pieces.items()}
        rig = rig_run_ms(out, args.repeat)
    print(
        f"the default run: {CYCLES} cycles of {CYCLE_S * 1e3:g} ms, {SETPOINT_M_S} m/s in "
        f"{RAMP_S} s; median of {args.repeat}; 100x real time leaves {BUDGET_S * 1e3:.0f} ms"
    )
    print(f"{'what':<40}{'ms a run':>10}{'us a cycle':>12}{'share of 100x':>15}")
    for name, ms in floor.items():
        print(row(name, ms))
    total = sum(floor.values())
    print(row("floor", total))
    print(row("the rig's run (hil_loop.py, DBC)", rig["run"]))
    for name in ("cycle loop", "conclusion", "campaign around"):
        print(row(f"  {name}", rig[name]))
    print(
        f"real time: {CYCLES * CYCLE_S / (total * 1e-3):.0f}x at the floor, "
        f"{CYCLES * CYCLE_S / (rig['run'] * 1e-3):.0f}x the rig"
    )


if __name__ == "__main__":
    main()
