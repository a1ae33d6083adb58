"""ramprig's processes keep freed memory: numpy's arrays of a record's size come back from
the heap, not as fresh pages that fault on first touch (what made a refined fit 1.7x
slower)."""

from __future__ import annotations

import os
import subprocess
import sys

PROBE = """
import resource, ramprig_configs, numpy as np
from ramprig_configs.heap import keep_freed_memory
for _ in range(20):
    np.ones(40_000)  # 320 KiB: above glibc's own mmap threshold
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(200):
    np.ones(40_000)
print(keep_freed_memory(), resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def faults(env: dict[str, str]) -> tuple[str, int]:
    done = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                          env=env, check=True, timeout=60)  # fmt: skip
    kept, count = done.stdout.split()
    return kept, int(count)


def test_freed_arrays_come_back_without_page_faults() -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    kept, tuned = faults(env)
    # glibc's own behaviour, asked for by the environment (then ramprig leaves it alone).
    mine, stock = faults(env | {"MALLOC_MMAP_THRESHOLD_": "131072"})
    assert (kept, mine) == ("True", "False")
    assert stock > 200 * 50  # each array a fresh mmap: 79 pages faulted in, every time
    assert tuned < stock / 20
