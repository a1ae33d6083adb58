"""How much faster than real time the simulated drive runs, and why its step is fine enough.

Setup: the default drive (configs/plant/flying_saw.toml, every effect on) at a 5 ms CAN
cycle, integrated by Heun's method on substeps of ``integration.step_s`` (2.5 ms: 2 per
cycle). A 10 s run that stays inside the stroke: ramp to +1 m/s over 0.35 s, hold 1.65 s,
ramp to -1 m/s over 0.7 s, hold, ramp back to rest. Timed, in one run:

- physics alone: ``plant.advance`` per cycle plus ``plant.measure`` (what the node calls);
- the node in lockstep, sans-IO: decode the command and the SYNC, run the cycle, encode the
  feedback frame with its E2E CRC (no bus);

Convergence: the same run, noise off, at steps 5, 2.5, 1.25 and 0.625 ms; the largest change
of the velocity from halving the step, relative to the peak setpoint (target < 0.1%).
Run: ``.venv/bin/python bench/plant_speed.py`` (``--baseline COMMIT`` also runs it on that
commit's code and prints both).
"""

from __future__ import annotations

# isort: off
import ramprig_configs  # noqa: F401  (before numpy: one BLAS thread, as the rig runs)

# isort: on
import argparse
import builtins
import dataclasses
import itertools
import statistics
import time
from pathlib import Path

import baseline
import numpy as np

from plant_sim import Plant, load_config
from plant_sim.config import Integration, Node, Sensor
from plant_sim.node import DriveNode
from plant_sim.protocol import Codec

TOML = Path(__file__).resolve().parent.parent / "configs" / "plant" / "flying_saw.toml"
CYCLE_S = 0.005
DURATION_S = 10.0
RAMP_TIME_S = 0.35
SETPOINT_M_S = 1.0


def setpoints() -> np.ndarray:
    t = np.arange(0.0, DURATION_S, CYCLE_S)
    up, down, back = 0.2, 2.2, 4.2
    shape = (
        np.clip((t - up) / RAMP_TIME_S, 0.0, 1.0)
        - 2 * np.clip((t - down) / (2 * RAMP_TIME_S), 0.0, 1.0)
        + np.clip((t - back) / RAMP_TIME_S, 0.0, 1.0)
    )
    return SETPOINT_M_S * shape


def physics_seconds(plant: Plant, u: np.ndarray) -> float:
    plant.reset()
    start = time.perf_counter()
    for x in u:
        plant.advance(x, x, CYCLE_S)
        plant.measure()
    return time.perf_counter() - start


def node_seconds(u: np.ndarray) -> float:
    cfg = dataclasses.replace(load_config(TOML), node=Node(boot_time_s=0.0))
    node = DriveNode(Plant.from_config(cfg))
    rig = Codec()
    sync = rig.encode("sync", {})
    node.start()
    node.on_frame(rig.encode("command", {"Enable": 0, "VelocitySetpoint": 0.0, "Cycle": 0}), 0)
    commands = [
        rig.encode("command", {"Enable": 1, "VelocitySetpoint": round(x, 4), "Cycle": k % 65536})
        for k, x in enumerate(u)
    ]
    start = time.perf_counter()
    for cmd in commands:
        node.on_frame(cmd, 0.0)
        for frame in node.on_frame(sync, 0.0):
            rig.decode(frame)
    return time.perf_counter() - start


def converged(u: np.ndarray) -> list[tuple[float, float]]:
    base = load_config(TOML)
    runs = {}
    for step in (5e-3, 2.5e-3, 1.25e-3, 6.25e-4):
        cfg = dataclasses.replace(base, sensor=Sensor(), integration=Integration(step_s=step))
        plant = Plant.from_config(cfg)
        t = np.arange(u.size) * CYCLE_S
        runs[step] = plant.simulate(t, u, hold="zero")
    steps = sorted(runs, reverse=True)
    return [
        (fine, float(np.max(np.abs(runs[coarse] - runs[fine]))) / SETPOINT_M_S)
        for coarse, fine in itertools.pairwise(steps)
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="timed runs (default 5)")
    baseline.add_options(parser)
    args = parser.parse_args()
    print = (lambda *a, **k: None) if args.json else builtins.print
    u = setpoints()
    plant = Plant.from_toml(TOML)
    step_ms = plant.config.integration.step_s * 1e3
    print(
        f"default drive, {CYCLE_S * 1e3:g} ms cycle, Heun substeps of {step_ms:g} ms "
        f"({round(CYCLE_S / plant.config.integration.step_s)} per cycle), {DURATION_S:g} s "
        f"run, ramps of {SETPOINT_M_S} m/s in {RAMP_TIME_S} s; median of {args.repeat}"
    )
    rows = [
        ("physics (advance + measure)", [physics_seconds(plant, u) for _ in range(args.repeat)]),
        ("node, lockstep, sans-IO", [node_seconds(u) for _ in range(args.repeat)]),
    ]
    print(baseline.pace_line())
    print(f"{'what':<30}{'ms per cycle':>14}{'x real time':>14}")
    figures = []
    for name, times in rows:
        wall = statistics.median(times)
        print(f"{name:<30}{wall / u.size * 1e3:>14.4f}{DURATION_S / wall:>14.0f}")
        figures.append(baseline.Figure(name, DURATION_S / wall, "x real time", True))
    print("target: physics at least 500x real time")
    print("convergence (noise off): halving the step changes the velocity by")
    for fine, change in converged(u):
        print(
            f"  {2 * fine * 1e3:g} -> {fine * 1e3:g} ms: {100 * change:.4f}% of the peak setpoint"
        )
    print("target: < 0.1% at the default step")
    baseline.report(args, figures, ["--repeat", str(args.repeat)])


if __name__ == "__main__":
    main()
