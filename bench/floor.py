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
  log closed, its ``result.json`` written and fsynced);
- the campaign's record: the run's command, response, model and residual as Rerun columns
  (``send_columns``, no blueprint, no styles) read out of a binary stream, and the
  recording, a ``summary.json`` and a ``summary.csv`` written and fsynced.

The record identified is the physics' own response to the default 30 m/min ramp, so the
identification works on what a real run gives it. Beside the floor, in the same run, the
rig's own default run (``bench/hil_loop.py``'s, DBC) and its split.

What is left of 100x's 30 ms beyond the floor (the slack, a cycle's share of it) is all the
rig's own logic may cost. The rig's cycle loop is split by owner, each timed around its
calls: the driver (its phases and checks, the codec and the recorder: ``Driver.tick``,
``on_frame`` and ``sent``), the simulated drive (``LocalDrive.pump``: its protocol, faults,
status and physics, and its frames onto the bus), the frame log, and the loop itself (the
rig's own sends and receives). The timers cost some 0.3 us a call.

Measured at 541e38f (2 shared cores):

| what | ms a run | us a cycle |
|---|---|---|
| frames | 10.0 | 16.7 |
| physics | 4.1 | 6.9 |
| ends | 6.1 | 10.2 |
| record | 2.8 | 4.6 |
| floor | 23.1 (130x real time) | 38.4 |
| slack at 100x | 6.9 | 11.6 |
| the rig's run | 83.9 (36x) | 140 |
| its cycle loop | 62.1 | 104 |
| of which the driver | 22.4 | 37.4 |
| of which the simulated drive | 24.8 | 41.3 |
| of which the frame log | 7.6 | 12.7 |
| of which the loop's sends and receives | 7.3 | 12.2 |
| its conclusion | 7.3 | 12.2 |
| the campaign around | 18.7 | 31.2 |

So python-can and CPython leave room for 100x, the campaign's record included; but what
100x leaves the rig's own logic, 11.6 us a cycle, is a third of what the driver alone
takes (its phases, five motion checks and the recorder, and an E2E codec the floor's frames
count in part), before the
simulated drive's protocol (its 41 us less the floor's physics and frames) or the settling
checks and the campaign's files. The work is spread over some twenty modules, none above a
tenth of the run. Two ways round it that leave the code as it is were measured on the
same run and do not reach it: CPython 3.13.0 instead of 3.11.7 (33.4x against 34.6x), and
four of the hot modules compiled with mypyc (the layout codec, the E2E CRC, the hydraulic
physics and the tacho: 37.3x, the loop 50 ms against 61; and mypyc's run-time type checks
raised on a NumPy bool the interpreted code takes, a new way for a run to fail).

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

import baseline
import can
import hil_loop
import numpy as np
import rerun as rr

from ident import Record, identify
from plant_sim import Plant
from ramprig_configs.e2e import crc8_autosar
from ramprig_configs.virtualbus import VirtualBus
from rig.app.config import load_bench
from rig.core.driver import Driver
from rig.io.framelog import FrameLog
from rig.io.loop import LocalDrive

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


def record_s(u: list[float], measured: np.ndarray, log_dir: Path) -> float:
    """The campaign's record of the run, at the least: four Rerun columns and three files."""
    t = np.arange(CYCLES) * CYCLE_S
    command, model = np.asarray(u), 0.98 * np.asarray(u)
    start = time.perf_counter()
    rec = rr.RecordingStream("floor", recording_id="floor")
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    stream = rec.binary_stream()
    rec.set_sinks(stream)
    times = rr.TimeColumn("time", duration=t)
    for name, values in (("command", command), ("measured", measured), ("model", model),
                         ("residual", measured - model)):  # fmt: skip
        rec.send_columns(f"runs/floor/{name}", [times], rr.Scalars.columns(scalars=values))
    recording = stream.read(flush=True, flush_timeout_sec=5.0) or b""
    summary = json.dumps({"runs": [{"line_speed_m_min": 30, "a": [1.0, 0.1, 0.006]}]})
    for name, data in (("campaign.rrd", recording), ("summary.json", summary.encode()),
                       ("summary.csv", b"line_speed_m_min,K\n30,0.98\n")):  # fmt: skip
        with open(log_dir / name, "wb") as file:
            file.write(data)
            file.flush()
            os.fsync(file.fileno())
    rec.disconnect()
    return time.perf_counter() - start


def median_ms(fn: Callable[[], float], repeat: int) -> float:
    return 1e3 * statistics.median(fn() for _ in range(repeat))


def rig_run_ms(out: Path, repeat: int) -> dict[str, float]:
    """The rig's own default run (``bench/hil_loop.py``'s lockstep, DBC): the median wall
    time of ``repeat`` runs, and one more split into its cycle loop (and that by owner, the
    timers' own cost in the loop's remainder), its conclusion and the campaign around."""
    wall = statistics.median(hil_loop.one_run("lockstep", out, "dbc")[0] for _ in range(repeat))
    spent: dict[str, float] = {}
    with hil_loop.timed_phases(spent), hil_loop.timed_calls(spent, _TIMED):
        one = hil_loop.one_run("lockstep", out, "dbc")[0]
    loop = spent["drive"]
    owners = {name: 1e3 * spent[key] for name, key in _OWNERS.items()}
    return {
        "run": 1e3 * wall,
        "cycle loop": 1e3 * loop,
        **{f"  {name}": ms for name, ms in owners.items()},
        "  the loop's own sends and receives": 1e3 * loop - sum(owners.values()),
        "conclusion": 1e3 * spent["_conclude"],
        "campaign around": 1e3 * (one - loop - spent["_conclude"]),
    }


_OWNERS = {
    "the driver: phases, checks, codec, recorder": "owner: driver",
    "the simulated drive, its frames sent": "owner: simulated drive",
    "the frame log (BLF)": "owner: frame log",
}
_TIMED = [
    (Driver, "tick", "owner: driver"),
    (Driver, "on_frame", "owner: driver"),
    (Driver, "sent", "owner: driver"),
    (LocalDrive, "pump", "owner: simulated drive"),
    (FrameLog, "__call__", "owner: frame log"),
]


def row(name: str, ms: float) -> str:
    return f"{name:<50}{ms:>10.1f}{ms / CYCLES * 1e3:>12.1f}{ms / (BUDGET_S * 1e3):>14.0%}"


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
            "record: Rerun columns + 3 files": lambda: record_s(u, measured, out),
        }
        floor = {name: median_ms(fn, args.repeat) for name, fn in pieces.items()}
        rig = rig_run_ms(out, args.repeat)
    print(
        f"the default run: {CYCLES} cycles of {CYCLE_S * 1e3:g} ms, {SETPOINT_M_S} m/s in "
        f"{RAMP_S} s; median of {args.repeat}; 100x real time leaves {BUDGET_S * 1e3:.0f} ms"
    )
    print(baseline.pace_line())
    print(f"{'what':<50}{'ms a run':>10}{'us a cycle':>12}{'share of 100x':>15}")
    for name, ms in floor.items():
        print(row(name, ms))
    total = sum(floor.values())
    print(row("floor", total))
    print(row("slack: what 100x leaves the rig's logic", BUDGET_S * 1e3 - total))
    print(row("the rig's run (hil_loop.py, DBC)", rig["run"]))
    for name, ms in rig.items():
        if name != "run":
            print(row(f"  {name}", ms))
    print(
        f"real time: {CYCLES * CYCLE_S / (total * 1e-3):.0f}x at the floor, "
        f"{CYCLES * CYCLE_S / (rig['run'] * 1e-3):.0f}x the rig"
    )


if __name__ == "__main__":
    main()
