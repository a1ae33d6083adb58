"""The drift alarm on the simulated drive: how often it cries wolf, how soon it sees a wolf.

Setup: configs/bench.toml's default drive on the virtual bus, 5 ms lockstep, line speeds
15, 30 and 60 m/min (the linear ones: a rate-limited run is never compared), tolerance
0.5 mm, the saw cutting 0.9 s after its ramp (``[history]``'s defaults). Every campaign runs
through ``rig.app.campaign.run_campaign`` and its history entry (one SQLite file, written by
``--jobs`` processes at once), and its verdict is the one the end of a campaign prints.

- **False alarms**: a baseline campaign (seed 1, oil at 40 C), then ``--campaigns`` (200)
  campaigns of the same drive, each with its own seed and the oil temperature drawn within
  +-``--band-k`` of 40 C (the tank's thermostat band). The rate is the share of campaigns
  with an alarm (goal <= 1 %).
- **Detection**: two slow faults, in steps of one campaign each: the effective bulk modulus
  falling (air entrained in the oil: x``--air-step`` (0.8) per campaign, to 0.17 GPa after
  8; below about 0.1 GPa the simulated drive no longer comes to rest and the rig's safety
  aborts the run) and the guides' friction
  growing (viscous, Coulomb and static: +``--friction-step`` per campaign). A noise-free
  series of the same steps gives the true cut-length error; the change passes the tolerance
  at the first step whose true error exceeds it. Each fault runs ``--series`` times with
  other seeds; a series is detected in time when its first alarm comes at that step or the
  next (goal: every series), and an alarm before it, on a change still inside the
  tolerance, is counted too.

The oil temperature matters on its own: the bleed across the ports goes with 1/viscosity
(3 %/K), so 1 K moves T_eq by about 3 ms, 3 mm at 60 m/min; a real change the alarm should,
and does, report (try ``--band-k 1``). Run: ``.venv/bin/python bench/drift.py`` (about 10
minutes on 2 cores; ``--campaigns 20 --series 1`` for a look).
"""

from __future__ import annotations

# isort: off
import ramprig_configs  # noqa: F401  (before numpy: one BLAS thread, as the rig runs)

# isort: on
import argparse
import dataclasses
import multiprocessing
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ramprig_configs.device import DriveConfig
from rig.app.campaign import run_campaign
from rig.app.config import BenchConfig, PlantRef, load_bench

SPEEDS = (15.0, 30.0, 60.0)
DEFAULT = Path(__file__).resolve().parent.parent / "configs" / "plant" / "flying_saw.toml"


@dataclass(frozen=True)
class Spec:
    drive: str
    name: str
    seed: int = 1
    temperature_c: float = 40.0
    bulk_factor: float = 1.0
    friction_factor: float = 1.0
    noise: bool = True


@dataclass(frozen=True)
class Verdict:
    spec: Spec
    alarm: bool
    worst_mm: float | None
    """The largest |cut-length error| against the baseline over the line speeds."""
    problem: str = ""


def plant_text(spec: Spec) -> str:
    text = DEFAULT.read_text()
    changes = {
        "seed = 1": f"seed = {spec.seed}",
        "temperature_c = 40.0": f"temperature_c = {spec.temperature_c!r}",
        "bulk_modulus_pa = 1.0e9": f"bulk_modulus_pa = {1.0e9 * spec.bulk_factor!r}",
        "viscous_n_s_m = 600.0": f"viscous_n_s_m = {600.0 * spec.friction_factor!r}",
        "coulomb_n = 150.0": f"coulomb_n = {150.0 * spec.friction_factor!r}",
        "static_n = 250.0": f"static_n = {250.0 * spec.friction_factor!r}",
    }
    if not spec.noise:
        changes |= {"noise_v = 0.002": "noise_v = 0.0", "ripple_v_per_m_s = 0.005":
                    "ripple_v_per_m_s = 0.0"}  # fmt: skip
    for old, new in changes.items():
        if old not in text:
            raise SystemExit(f"{DEFAULT}: no line {old!r} to change; update bench/drift.py")
        text = text.replace(old, new, 1)
    return text


def bench_for(spec: Spec, work: Path) -> BenchConfig:
    base = load_bench()
    plant = work / "plants" / f"{spec.name}.toml"
    plant.parent.mkdir(parents=True, exist_ok=True)
    plant.write_text(plant_text(spec))
    campaign = dataclasses.replace(base.campaign, line_speeds_m_min=SPEEDS, report=False,
                                   listen_s=0.0)  # fmt: skip
    bus = dataclasses.replace(base.bus, channel=f"drift-{spec.name}")
    return dataclasses.replace(base, bus=bus, plant=PlantRef(str(plant)), campaign=campaign,
                               drive=DriveConfig(name=spec.drive))  # fmt: skip


def run(spec: Spec, work: Path) -> Verdict:
    result = run_campaign(bench_for(spec, work), work / "campaigns", name=spec.name,
                          progress=None)  # fmt: skip
    note = result.history
    if not result.all_ok or note is None or not note.stored:
        why = result.halted or (note.message if note else "no history entry")
        return Verdict(spec, False, None, f"campaign not usable: {why}")
    if note.drift is None:
        return Verdict(spec, False, None)
    worst = note.drift.worst
    return Verdict(spec, note.drift.alarm, abs(worst.cut_error_mm) if worst else None)


def run_all(specs: list[Spec], work: Path, jobs: int) -> list[Verdict]:
    if jobs <= 1:
        return [run(s, work) for s in specs]
    spawn = multiprocessing.get_context("spawn")  # Rerun's SDK must not be forked
    with ProcessPoolExecutor(max_workers=jobs, mp_context=spawn) as pool:
        return list(pool.map(run, specs, [work] * len(specs)))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--campaigns", type=int, default=200)
    parser.add_argument("--band-k", type=float, default=0.1, help="oil temperature +- K")
    parser.add_argument("--series", type=int, default=3, help="noisy series per fault")
    parser.add_argument("--steps", type=int, default=8, help="campaigns per series")
    parser.add_argument("--air-step", type=float, default=0.8,
                        help="bulk modulus factor per campaign")  # fmt: skip
    parser.add_argument("--friction-step", type=float, default=0.03,
                        help="friction growth per campaign")  # fmt: skip
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    rng = np.random.default_rng(2026)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        faults = {
            "air": lambda k: {"bulk_factor": args.air_step**k},
            "friction": lambda k: {"friction_factor": 1.0 + args.friction_step * k},
        }
        # The baselines first, one by one: each drive's first campaign is its baseline.
        baselines = [Spec("unchanged", "unchanged-base")]
        for fault in faults:
            baselines.append(Spec(f"{fault}-truth", f"{fault}-truth-0", noise=False))
            baselines += [Spec(f"{fault}-{r}", f"{fault}-{r}-0", seed=100 * r + 1)
                          for r in range(args.series)]  # fmt: skip
        for b in baselines:
            verdict = run(b, work)
            if verdict.problem:
                print(f"baseline {b.name}: {verdict.problem}", file=sys.stderr)
                return 1
        temps = 40.0 + rng.uniform(-args.band_k, args.band_k, args.campaigns)
        unchanged = [Spec("unchanged", f"unchanged-{i}", seed=i + 2, temperature_c=float(t))
                     for i, t in enumerate(temps)]  # fmt: skip
        steps = []
        for fault, change in faults.items():
            for k in range(1, args.steps + 1):
                steps.append(Spec(f"{fault}-truth", f"{fault}-truth-{k}", noise=False,
                                  **change(k)))  # fmt: skip
                steps += [Spec(f"{fault}-{r}", f"{fault}-{r}-{k}", seed=100 * r + 1 + k,
                               **change(k)) for r in range(args.series)]  # fmt: skip
        verdicts = run_all(unchanged + steps, work, args.jobs)
    elapsed = time.perf_counter() - start
    by_name = {v.spec.name: v for v in verdicts}
    problems = [v for v in verdicts if v.problem]
    false_alarms = [v for v in verdicts[: len(unchanged)] if v.alarm]
    n = len(unchanged)
    print(f"setup: default drive, virtual bus, lockstep 5 ms, line speeds "
          f"{', '.join(f'{v:g}' for v in SPEEDS)} m/min, tolerance 0.5 mm, cut 0.9 s after the "
          f"ramp; {len(verdicts) + len(baselines)} campaigns in {elapsed:.0f} s "
          f"({args.jobs} processes, one SQLite history)")  # fmt: skip
    worst = max((v.worst_mm or 0.0 for v in verdicts[:n]), default=0.0)
    print(f"false alarms: {len(false_alarms)} of {n} unchanged campaigns "
          f"({100 * len(false_alarms) / n:.1f} %, goal <= 1 %); oil {40 - args.band_k:g}-"
          f"{40 + args.band_k:g} C; largest |cut error| {worst:.2f} mm")  # fmt: skip
    ok = len(false_alarms) <= 0.01 * n and not problems
    for fault in faults:
        truth = [by_name[f"{fault}-truth-{k}"].worst_mm or 0.0 for k in range(1, args.steps + 1)]
        passing = next((k for k, e in enumerate(truth, start=1) if e > 0.5), None)
        passes = f"; passes 0.5 mm at campaign {passing}" if passing else "; never passes"
        print(f"\n{fault}: true |cut error| by campaign: "
              + ", ".join(f"{e:.2f}" for e in truth) + " mm" + passes)  # fmt: skip
        in_time = 0
        for r in range(args.series):
            alarms = [by_name[f"{fault}-{r}-{k}"].alarm for k in range(1, args.steps + 1)]
            first = next((k for k, a in enumerate(alarms, start=1) if a), None)
            early = first is not None and passing is not None and first < passing
            timely = passing is not None and first is not None and first <= passing + 1
            in_time += timely
            print(f"  series {r}: first alarm at campaign {first or '-'}"
                  + (" (early: the change was still inside the tolerance)" if early else "")
                  + ("" if timely or passing is None else "  NOT IN TIME"))  # fmt: skip
        if passing is not None:
            print(f"  detected within two campaigns of passing: {in_time} of {args.series}")
            ok &= in_time == args.series
    for v in problems:
        print(f"problem: {v.spec.name}: {v.problem}", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
