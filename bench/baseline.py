"""New against old in one run: ``--baseline COMMIT`` for the speed benches.

The commit is checked out into a worktree (``/tmp/ramprig-baseline/<sha>``) with a venv of its
own, made once and kept for the next run; this same bench script then runs there with
``--json`` (the baseline's code, the bench's own measuring), right after the new figures, on
the same machine and load. The two columns come out side by side with the ratio, and
which way is better.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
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


def add_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--baseline", metavar="COMMIT",
                        help="also run this bench on COMMIT's code and print both")  # fmt: skip
    parser.add_argument("--json", action="store_true", help="print the figures as JSON only")


def report(args: argparse.Namespace, figures: list[Figure], argv: list[str]) -> None:
    """Print the figures (``--json``: as JSON), and beside them the baseline's."""
    if args.json:
        print(json.dumps([asdict(f) for f in figures]))
        return
    if args.baseline is None:
        return
    sha, base = figures_at(args.baseline, argv)
    by_name = {f.name: f for f in base}
    print(
        f"\nagainst the baseline {args.baseline} ({sha[:10]}), measured right after, same machine:"
    )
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
    script = Path(sys.argv[0]).resolve()
    done = subprocess.run([str(python), str(script), *argv, "--json"], cwd=tree,
                          capture_output=True, text=True)  # fmt: skip
    if done.returncode != 0:
        raise SystemExit(f"the baseline run failed:\n{done.stderr[-3000:]}")
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith("[")]
    return sha, [Figure(**f) for f in json.loads(lines[-1])]


def _git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], check=True, capture_output=True,
                          text=True).stdout  # fmt: skip
