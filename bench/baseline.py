"""New against old in one run: ``--baseline COMMIT`` for the speed benches.

The commit is checked out into a worktree (``/tmp/ramprig-baseline/<sha>``) with a venv of its
own, made once and kept for the next run; this same bench script then runs there with
``--json`` (the baseline's code, the bench's own measuring), right after the new figures, on
the same machine and load. The two columns come out side by side with the ratio, and
which way is better.

``--rounds N`` interleaves: after this run, the baseline and this checkout (again with
``--json``, in a process of its own) take turns, N runs each, and each column is the
median over its runs. This shared host slows down and speeds up for a minute at a time
(the same code measured 20x and 29x minutes apart); one run each, back to back, can put
new and old in different phases and the ratio says more about the host than the code.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BASELINES = Path("/tmp/ramprig-baseline")


@dataclass(frozen=True)
class Figure:
    name: str
    value: float
    unit: str
    higher_is_better: bool


def host_pace_ns(steps: int = 1_000_000, repeat: int = 5) -> float:
    """ns a step of a plain Python loop (``s += i``), the best of ``repeat``: this host's
    own pace, printed beside the figures. The same code measured 2.4x slower on one day's
    host than on another's; a figure is read against the pace it was measured at."""
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        s = 0
        for i in range(steps):
            s += i
        best = min(best, time.perf_counter() - start)
    return best / steps * 1e9


def pace_line() -> str:
    return f"host pace: {host_pace_ns():.0f} ns a step of a plain Python loop (s += i)"


def add_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--baseline", metavar="COMMIT",
                        help="also run this bench on COMMIT's code and print both")  # fmt: skip
    parser.add_argument("--json", action="store_true", help="print the figures as JSON only")
    parser.add_argument("--rounds", type=int, default=1, metavar="N",
                        help="with --baseline: N runs each, taking turns; medians")  # fmt: skip


def report(args: argparse.Namespace, figures: list[Figure], argv: list[str]) -> None:
    """Print the figures (``--json``: as JSON), and beside them the baseline's."""
    if args.json:
        print(json.dumps([asdict(f) for f in figures]))
        return
    if args.baseline is None:
        return
    rounds = max(args.rounds, 1)
    sha, base = figures_at(args.baseline, argv)
    news, bases = [figures], [base]
    for turn in range(1, rounds):
        print(f"== round {turn + 1} of {rounds}", file=sys.stderr)
        news.append(_figures(Path(sys.executable), ROOT, argv))
        bases.append(figures_at(args.baseline, argv)[1])
    figures, base = _medians(news), _medians(bases)
    by_name = {f.name: f for f in base}
    when = "measured right after" if rounds == 1 else f"medians of {rounds} runs each, in turns"
    print(f"\nagainst the baseline {args.baseline} ({sha[:10]}), {when}, same machine:")
    width = max(len(f.name) for f in figures)
    print(f"{'figure':<{width}}  {'new':>10}  {'baseline':>10}  {'new/base':>9}  unit")
    for f in figures:
        old = by_name.get(f.name)
        if old is None:
            print(f"{f.name:<{width}}  {f.value:>10.4g}  {'-':>10}  {'-':>9}  {f.unit}")
            continue
        ratio = f.value / old.value if old.value else float("nan")
        better = (ratio > 1) == f.higher_is_better if ratio != 1 else None
        mark = {True: "better", False: "worse", None: "same"}[better]
        print(f"{f.name:<{width}}  {f.value:>10.4g}  {old.value:>10.4g}  {ratio:>8.2f}x  "
              f"{f.unit} ({mark})")  # fmt: skip


def figures_at(commit: str, argv: list[str]) -> tuple[str, list[Figure]]:
    sha = _git("rev-parse", "--verify", f"{commit}^{{commit}}").strip()
    tree = BASELINES / sha[:12]
    python = tree / ".venv" / "bin" / "python"
    if not python.exists():
        print(f"== making the baseline {commit} ({sha[:10]}) in {tree} (once)", file=sys.stderr)
        if not (tree / "pyproject.toml").exists():
            BASELINES.mkdir(parents=True, exist_ok=True)
            _git("worktree", "add", "--detach", "--force", str(tree), sha)
        subprocess.run([sys.executable, "-m", "venv", str(tree / ".venv")], check=True)
        pip = subprocess.run([str(python), "-m", "pip", "install", "-q", "-e", str(tree)],
                             capture_output=True, text=True)  # fmt: skip
        if pip.returncode != 0:
            raise SystemExit(f"installing the baseline failed:\n{pip.stderr[-3000:]}")
    return sha, _figures(python, tree, argv)


def _figures(python: Path, tree: Path, argv: list[str]) -> list[Figure]:
    """This bench script's figures with ``tree``'s code, in a process of its own."""
    script = Path(sys.argv[0]).resolve()
    done = subprocess.run([str(python), str(script), *argv, "--json"], cwd=tree,
                          capture_output=True, text=True)  # fmt: skip
    if done.returncode != 0:
        raise SystemExit(f"the run in {tree} failed:\n{done.stderr[-3000:]}")
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith("[")]
    return [Figure(**f) for f in json.loads(lines[-1])]


def _medians(runs: list[list[Figure]]) -> list[Figure]:
    """Each figure's median over the runs (a figure some run lacks: over those that have it)."""
    values: dict[str, list[float]] = {}
    for figures in runs:
        for f in figures:
            values.setdefault(f.name, []).append(f.value)
    return [dataclasses.replace(f, value=statistics.median(values[f.name])) for f in runs[0]]


def _git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], check=True, capture_output=True,
                          text=True).stdout  # fmt: skip
