"""The whole loop's speed: rig driver, CAN frames, drive node and physics, frame log, ident.

Setup: configs/bench.toml (python-can virtual bus, the default flying-saw drive in-process),
one run at 30 m/min (0.5 m/s, 0.35 s ramp, held until settled), 5 ms cycle, the campaign's
files and Rerun recording written but no report.html (``report = false``: its plots are
not the loop) and no 0.2 s listen for another master before the first command
(``listen_s = 0``: wall time, not the loop's); on ramprig's
DBC (the baseline) and as a CANopen device (configs/drive.eds: the canopen package on both
sides, its SDO configuration before the run included), side by side.

- lockstep: cycles per wall second and the real-time factor (target: at least 100x; the
  median of the runs, and the best run, the one the host's other load disturbed least), and
  where one run's wall time goes: the cycle loop (frames, drive, physics, log, the settling
  checks), the run's conclusion (its identification and files), the campaign around them
  (config, bus, recording, summary files);
- realtime: the same run on the wall clock; the deviation of the cycle period from 5 ms,
  p50 and p99 (python threads and the GIL set the floor here: DESIGN.md).

Run: ``.venv/bin/python bench/hil_loop.py`` (``--repeat N`` lockstep runs, median;
``--protocol dbc|canopen`` for one of them; ``--baseline COMMIT`` also runs it on that
commit's code and prints both, ``bench/baseline.py``).
"""

from __future__ import annotations

# isort: off
import ramprig_configs  # noqa: F401  (before numpy: one BLAS thread, as the rig runs)

# isort: on
import argparse
import contextlib
import dataclasses
import functools
import statistics
import tempfile
import time
from pathlib import Path

import baseline
import numpy as np

from ramprig_configs.device import DriveConfig
from rig.app import run as run_module
from rig.app.campaign import run_campaign
from rig.app.config import load_bench

LINE_SPEED_M_MIN = 30.0


def one_run(clock: str, out: Path, protocol: str) -> tuple[float, int, list[float], str]:
    bench = load_bench()
    campaign = dataclasses.replace(
        bench.campaign,
        line_speeds_m_min=(LINE_SPEED_M_MIN,),
        clock=clock,
        report=False,
        listen_s=0.0,
    )
    bench = dataclasses.replace(bench, campaign=campaign, drive=DriveConfig(protocol=protocol))
    if hasattr(bench, "history"):  # the history is the campaign's end, not the loop
        bench = dataclasses.replace(bench, history=dataclasses.replace(bench.history,
                                                                       enabled=False))  # fmt: skip
    start = time.perf_counter()
    result = run_campaign(bench, out, progress=None)
    wall = time.perf_counter() - start
    run = result.runs[0]
    cycles = run.counters["last_feedback_cycle"] + 1  # the driver's cycles, boot included
    return wall, cycles, run.periods_s, run.outcome.status


@contextlib.contextmanager
def timed_calls(spent: dict[str, float], calls: list[tuple[object, str, str]]):
    """Each (owner, attribute, key) of ``calls`` timed: the wall time inside the calls of
    ``owner.attribute`` added to ``spent[key]``, the attribute put back afterwards."""
    originals = [(owner, name, getattr(owner, name)) for owner, name, _ in calls]

    def timer(key: str, fn):
        @functools.wraps(fn)
        def wrapped(*args, **kwargs):
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[key] = spent.get(key, 0.0) + time.perf_counter() - start

        return wrapped

    for (owner, name, fn), (_, _, key) in zip(originals, calls, strict=True):
        setattr(owner, name, timer(key, fn))
    try:
        yield
    finally:
        for owner, name, fn in originals:
            setattr(owner, name, fn)


def timed_phases(spent: dict[str, float]):
    """The wall time inside the run's cycle loop and its conclusion, added to ``spent``."""
    return timed_calls(spent, [(run_module, "drive", "drive"),
                               (run_module, "_conclude", "_conclude")])  # fmt: skip


def split(out: Path, protocol: str, cycle_s: float) -> str:
    """One more lockstep run, its wall time split into the loop, the conclusion, the rest."""
    spent: dict[str, float] = {}
    with timed_phases(spent):
        wall, cycles, _, _ = one_run("lockstep", out, protocol)
    loop, conclude = spent["drive"], spent["_conclude"]
    return (f"{'':<10}split of one run ({wall * 1e3:.0f} ms): cycle loop {loop * 1e3:.0f} ms "
            f"({loop / cycles * 1e6:.0f} us a cycle, {cycles * cycle_s / loop:.0f}x real time "
            f"alone), the run's conclusion {conclude * 1e3:.0f} ms, the campaign around them "
            f"{(wall - loop - conclude) * 1e3:.0f} ms")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="lockstep runs (default 5)")
    parser.add_argument("--protocol", choices=("dbc", "canopen"), help="only this one")
    baseline.add_options(parser)
    args = parser.parse_args()
    protocols = [args.protocol] if args.protocol else ["dbc", "canopen"]
    cycle_s = load_bench().campaign.cycle_s
    say = (lambda *a, **k: None) if args.json else print
    say(
        f"one run at {LINE_SPEED_M_MIN:g} m/min, default drive, virtual bus, "
        f"{cycle_s * 1e3:g} ms cycle; lockstep: median of {args.repeat} (target >= 100x)"
    )
    say(baseline.pace_line())
    say(f"{'protocol':<10}{'clock':<10}{'cycles':>7}{'cycles/s':>10}{'x real time':>13}"
        f"{'status':>8}  realtime period deviation p50 / p99 / max")  # fmt: skip
    figures = []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        for protocol in protocols:
            lock = [one_run("lockstep", out, protocol) for _ in range(args.repeat)]
            wall = statistics.median(w for w, *_ in lock)
            best = min(w for w, *_ in lock)
            cycles = lock[0][1]
            say(f"{protocol:<10}{'lockstep':<10}{cycles:>7}{cycles / wall:>10.0f}"
                f"{cycles * cycle_s / wall:>13.1f}{lock[0][3]:>8}  best of "
                f"{args.repeat}: {cycles * cycle_s / best:.1f}x")  # fmt: skip
            say(split(out, protocol, cycle_s))
            wall_rt, cycles_rt, periods, status = one_run("realtime", out, protocol)
            dev_ms = np.abs(np.asarray(periods) - cycle_s) * 1e3
            p50, p99 = np.percentile(dev_ms, 50), np.percentile(dev_ms, 99)
            say(f"{protocol:<10}{'realtime':<10}{cycles_rt:>7}{cycles_rt / wall_rt:>10.0f}"
                f"{cycles_rt * cycle_s / wall_rt:>13.2f}{status:>8}  "
                f"{p50:.3f} / {p99:.3f} / {np.max(dev_ms):.3f} ms over {dev_ms.size} "
                "periods")  # fmt: skip
            figures += [
                baseline.Figure(
                    f"{protocol} lockstep", cycles * cycle_s / wall, "x real time", True
                ),
                baseline.Figure(
                    f"{protocol} lockstep best", cycles * cycle_s / best, "x real time", True
                ),
                baseline.Figure(f"{protocol} realtime p50", float(p50), "ms deviation", False),
                baseline.Figure(f"{protocol} realtime p99", float(p99), "ms deviation", False),
            ]
    argv = ["--repeat", str(args.repeat)] + (["--protocol", args.protocol] if args.protocol else [])
    baseline.report(args, figures, argv)


if __name__ == "__main__":
    main()
