"""Realtime campaigns with CPU-bound processes beside the rig: do they all finish, and how
well does the cycle keep its period?

Setup: configs/bench.toml's default drive on the virtual bus (the drive in the rig's
process), clock = "realtime", 5 ms cycle, watchdog 20 cycles, line speeds 30 and 90 m/min;
N campaigns (default 5) with K busy-looping processes (default 2, on this 2-core machine:
every core taken). Side by side in one run: the settling check on its worker thread (the
rig's realtime setting) and, as the baseline, the same check inline in the cycle loop (what
the first version did). Printed per variant: campaigns whose runs all ended ok, the
cycle-period deviation p50 / p99 / max over all cycles, late and lost feedback. Beside them
the host's floor: after each campaign, as many periods of a bare loop that does nothing but
wait for its next 5 ms tick, as the rig's loop waits (1 ms sleeps) and on the same
scheduling (``rig.io.sched``), beside the same hogs. This shared host's own stalls (another
tenant's, the hypervisor's) reach it as they reach the rig: on a slow hour the bare loop's
p99 was 0.06 to 3 ms minutes apart.
Run: ``.venv/bin/python bench/realtime_load.py [--campaigns N] [--hogs K]``.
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
from pathlib import Path
from unittest import mock

import numpy as np

import rig.app.run
from rig.app.campaign import run_campaign
from rig.app.config import BusConfig, load_bench
from rig.io.sched import realtime_scheduling
from rig.io.settle import InlineCheck

SPEEDS_M_MIN = (30.0, 90.0)


def _hog(stop: multiprocessing.synchronize.Event) -> None:  # type: ignore[name-defined]
    x = 0
    while not stop.is_set():
        for _ in range(100_000):
            x += 1


def _bare_loop(periods: int, cycle_s: float, priority: int) -> np.ndarray:
    """The deviations from ``cycle_s`` of ``periods`` periods of a loop that only waits."""
    got = np.empty(periods)
    with realtime_scheduling(priority):
        start = last = time.monotonic()
        for k in range(periods):
            due = start + (k + 1) * cycle_s
            while (remaining := due - time.monotonic()) > 0:
                time.sleep(min(remaining, 0.001))
            now = time.monotonic()
            got[k] = now - last
            last = now
    return np.abs(got - cycle_s)


def _figures(deviations: list[np.ndarray]) -> dict[str, float]:
    dev = np.concatenate(deviations) if deviations else np.zeros(1)
    return {
        "p50": float(np.percentile(dev, 50)),
        "p99": float(np.percentile(dev, 99)),
        "max": float(np.max(dev)),
    }


def _campaigns(n: int, out: Path, inline: bool, floor: list[np.ndarray]) -> dict[str, object]:
    """``n`` campaigns, each followed by its bare loop (into ``floor``)."""
    base = load_bench()
    ok = 0
    deviations: list[np.ndarray] = []
    late = lost = 0
    statuses: list[str] = []
    patch = mock.patch.object(rig.app.run, "ThreadedCheck", InlineCheck) if inline else None
    for k in range(n):
        bench = dataclasses.replace(
            base,
            bus=BusConfig(interface="virtual", channel=f"rt_load_{inline}_{k}"),
            campaign=dataclasses.replace(
                base.campaign, clock="realtime", line_speeds_m_min=SPEEDS_M_MIN
            ),
        )
        if patch is not None:
            patch.start()
        try:
            result = run_campaign(bench, out, progress=None)
        finally:
            if patch is not None:
                patch.stop()
        statuses.append(",".join(r.outcome.status for r in result.runs))
        ok += result.all_ok
        for run in result.runs:
            deviations.append(np.abs(np.asarray(run.periods_s) - base.campaign.cycle_s))
            late += run.counters.get("late", 0)
            lost += run.counters.get("lost", 0)
        periods = sum(len(run.periods_s) for run in result.runs)
        floor.append(_bare_loop(periods, base.campaign.cycle_s, base.campaign.realtime_priority))
    return {
        "ok": ok,
        **_figures(deviations),
        "late": late,
        "lost": lost,
        "statuses": statuses,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--campaigns", type=int, default=5)
    parser.add_argument("--hogs", type=int, default=2)
    args = parser.parse_args(argv)
    stop = multiprocessing.Event()
    hogs = [multiprocessing.Process(target=_hog, args=(stop,)) for _ in range(args.hogs)]
    for h in hogs:
        h.start()
    results = {}
    floor: list[np.ndarray] = []
    start = time.perf_counter()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for label, inline in (("worker thread", False), ("inline (baseline)", True)):
                results[label] = _campaigns(args.campaigns, Path(tmp), inline, floor)
    finally:
        stop.set()
        for h in hogs:
            h.join()
    print(__doc__.split("\n\n")[1].replace("\n", " "))
    print(f"\n{args.campaigns} campaigns x {len(SPEEDS_M_MIN)} runs, {args.hogs} CPU hogs, "
          f"{time.perf_counter() - start:.0f} s\n")  # fmt: skip
    print(f"{'settling check':<20}{'all ok':>8}{'p50 ms':>9}{'p99 ms':>9}{'max ms':>9}"
          f"{'late':>7}{'lost':>7}  statuses")  # fmt: skip
    for label, r in results.items():
        print(
            f"{label:<20}{r['ok']:>5}/{args.campaigns:<2}{1e3 * r['p50']:>9.3f}"
            f"{1e3 * r['p99']:>9.3f}{1e3 * r['max']:>9.2f}{r['late']:>7}{r['lost']:>7}  "
            + " | ".join(r["statuses"])
        )
    bare = _figures(floor)
    print(f"{'bare loop (host)':<20}{'':>8}{1e3 * bare['p50']:>9.3f}{1e3 * bare['p99']:>9.3f}"
          f"{1e3 * bare['max']:>9.2f}  as many periods, only waiting: the host's own")  # fmt: skip
    return 0 if results["worker thread"]["ok"] == args.campaigns else 1


if __name__ == "__main__":
    sys.exit(main())
