"""Settling checks for the driver's hold: inline (lockstep) or on a worker thread (realtime).

The check is an identification of the record so far (tens of milliseconds on a loaded
machine). Inline, it holds up one cycle, which in lockstep costs nothing but wall time and
keeps the run deterministic. In realtime a cycle must never wait for it: the worker thread
runs the check while the loop keeps ticking, and the driver reads the verdict a few cycles
later. Python switches threads every ``sys.getswitchinterval()`` seconds (5 ms by default,
a whole cycle); ``worker_switch_interval`` shortens that while a worker exists, so the loop
gets the interpreter back within a fraction of a millisecond.
"""

from __future__ import annotations

import contextlib
import sys
import threading
from collections.abc import Callable, Iterator

from rig.core.recorder import RunRecord

Check = Callable[[RunRecord], bool]
SWITCH_INTERVAL_S = 2e-4


class InlineCheck:
    """Answers at once, in the caller's thread."""

    def __init__(self, check: Check) -> None:
        self._check = check
        self._verdict: bool | None = None

    @property
    def busy(self) -> bool:
        return False

    def submit(self, record: RunRecord) -> None:
        self._verdict = bool(self._check(record))

    def verdict(self) -> bool | None:
        verdict, self._verdict = self._verdict, None
        return verdict

    def close(self) -> None:
        pass


class ThreadedCheck:
    """One check at a time on a daemon thread; ``verdict`` hands each answer over once and
    re-raises in the caller what the check raised."""

    def __init__(self, check: Check) -> None:
        self._check = check
        self._lock = threading.Lock()
        self._job: RunRecord | None = None
        self._result: bool | BaseException | None = None
        self._busy = False
        self._wake = threading.Event()
        self._closed = False
        self._thread = threading.Thread(target=self._work, name="settle-check", daemon=True)
        self._thread.start()

    @property
    def busy(self) -> bool:
        return self._busy

    def submit(self, record: RunRecord) -> None:
        with self._lock:
            if self._busy:
                raise RuntimeError("a settling check is already running")
            self._busy = True
            self._job = record
        self._wake.set()

    def verdict(self) -> bool | None:
        with self._lock:
            result, self._result = self._result, None
        if isinstance(result, BaseException):
            raise result
        return result

    def close(self) -> None:
        self._closed = True
        self._wake.set()
        self._thread.join(timeout=5.0)

    def _work(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()
            if self._closed:
                return
            with self._lock:
                job, self._job = self._job, None
            if job is None:
                continue
            try:
                result: bool | BaseException = bool(self._check(job))
            except Exception as exc:  # handed to the driver, which stops the run
                result = exc
            with self._lock:
                self._result = result
                self._busy = False


@contextlib.contextmanager
def worker_switch_interval(seconds: float = SWITCH_INTERVAL_S) -> Iterator[None]:
    """Let the cycle loop preempt a worker thread within ``seconds``."""
    previous = sys.getswitchinterval()
    sys.setswitchinterval(seconds)
    try:
        yield
    finally:
        sys.setswitchinterval(previous)
