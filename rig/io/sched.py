"""The realtime loop's scheduling class: SCHED_FIFO while it runs, where the OS allows it.

A process in the default class shares the CPU with whatever else runs: two CPU-bound
neighbours delay a wake-up by whole scheduler slices (milliseconds). A SCHED_FIFO thread
preempts them as soon as its frame or its timer is due. Linux's real-time throttling keeps
a runaway FIFO thread from taking the machine (5 % of each second stays for the rest).
The other thing that stops the loop for periods at a time is Python's garbage collector:
``frozen_heap`` keeps the objects from before the run out of its way.
"""

from __future__ import annotations

import contextlib
import gc
import os
from collections.abc import Iterator


@contextlib.contextmanager
def realtime_scheduling(priority: int) -> Iterator[str]:
    """The calling thread (not the settling check's, started before) at SCHED_FIFO
    ``priority`` until the block ends; yields what it got, in words."""
    if priority <= 0:
        yield "default scheduler (realtime_priority = 0)"
        return
    if not hasattr(os, "sched_setscheduler"):
        yield "default scheduler (this OS has no SCHED_FIFO)"
        return
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        yield (
            f"default scheduler: SCHED_FIFO not permitted ({exc.strerror}; it needs root, "
            "CAP_SYS_NICE or an rtprio limit)"
        )
        return
    try:
        yield f"SCHED_FIFO priority {priority}"
    finally:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, policy, param)


@contextlib.contextmanager
def frozen_heap() -> Iterator[None]:
    """The objects alive before the run out of the collector's way until the block ends.

    A full collection scans every tracked object: after a few runs in one process (a
    campaign's line speeds; a bench's CANopen dictionaries, recordings, records) that is
    some 140,000 and 15-45 ms, taken wherever the allocation count makes it due: in a
    realtime run, a stall of several periods. Collected once before the run (outside its
    timing), then frozen, the run's collections scan only what the run made; unfrozen after
    it, so what the run leaves behind is collected as before."""
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()
