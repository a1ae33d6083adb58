"""Fuzz ``ident.identify``: random records of every shape and scale must end in a model or
in one of ``ident.errors``' types, never in anything else, and never hang.

Setup: records drawn by hypothesis (``tests/strategies.py``: ramps, steps, a ramp already
running at the first sample, random arrays with NaN and inf, constants, reversed or
duplicated times, jitter, spikes, noise; time, input and response each scaled by factors
from 5e-324 to 1e300), default settings of ``identify``, split over the machine's cores.
Printed: records tried, how they ended (models, each typed error), every other exception
with its record's description, and the slowest call.
Run: ``.venv/bin/python bench/fuzz_ident.py [--examples 100000] [--workers 2]``.
"""

from __future__ import annotations

# isort: off
import ramprig_configs  # noqa: F401  (before numpy: one BLAS thread, as the rig runs)

# isort: on
import argparse
import collections
import multiprocessing
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import numpy as np
from hypothesis import HealthCheck, Phase, given, seed, settings
from strategies import records

import ident


def _describe(t: np.ndarray, u: np.ndarray, y: np.ndarray) -> str:
    def span(a: np.ndarray) -> str:
        finite = a[np.isfinite(a)]
        if not finite.size:
            return "no finite values"
        return f"{finite.min():.3g}..{finite.max():.3g}"

    return f"{t.size} samples, t {span(t)}, u {span(u)}, y {span(y)}"


def worker(args: tuple[int, int]) -> dict:
    examples, worker_seed = args
    outcomes: collections.Counter[str] = collections.Counter()
    escaped: list[str] = []
    slowest = (0.0, "")

    @seed(worker_seed)
    @settings(max_examples=examples, deadline=None, database=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))  # fmt: skip
    @given(records())
    def one(rec: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
        nonlocal slowest
        t, u, y = rec
        start = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error")  # a warning that escapes is a failure too
                result = ident.identify(ident.Record(t, u, y))
            ok = all(np.isfinite(result.model.a)) and result.model.is_stable()
            outcomes["model" if ok else "INVALID MODEL"] += 1
            if not ok:
                escaped.append(f"invalid model {result.model.a} from {_describe(t, u, y)}")
        except ident.IdentError as exc:
            outcomes[type(exc).__name__] += 1
        except Exception as exc:
            outcomes["OTHER"] += 1
            if len(escaped) < 20:
                escaped.append(f"{type(exc).__name__}: {exc} ({_describe(t, u, y)})")
        elapsed = time.perf_counter() - start
        if elapsed > slowest[0]:
            slowest = (elapsed, _describe(t, u, y))

    one()
    return {"outcomes": outcomes, "escaped": escaped, "slowest": slowest}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--examples", type=int, default=100_000)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    share = -(-args.examples // args.workers)
    start = time.perf_counter()
    with multiprocessing.Pool(args.workers) as pool:
        parts = pool.map(worker, [(share, 1000 + k) for k in range(args.workers)])
    elapsed = time.perf_counter() - start
    outcomes: collections.Counter[str] = collections.Counter()
    for part in parts:
        outcomes.update(part["outcomes"])
    escaped = [e for part in parts for e in part["escaped"]]
    slow_s, slow_what = max(part["slowest"] for part in parts)
    print(__doc__.split("\n\n")[1].replace("\n", " "))
    total = sum(outcomes.values())
    print(f"\n{total} records in {elapsed:.0f} s ({args.workers} workers)")
    for name, count in outcomes.most_common():
        print(f"  {name:<20}{count:>8}")
    bad = outcomes["OTHER"] + outcomes["INVALID MODEL"]
    print(f"exceptions that are not ident.errors types: {bad}")
    for line in escaped:
        print(f"  {line}")
    print(f"slowest call: {1e3 * slow_s:.1f} ms ({slow_what})")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
