"""SIGINT, SIGTERM and SIGHUP: a request to stop, never an exception in the middle of a run.

Python's default turns Ctrl-C into a ``KeyboardInterrupt`` raised wherever the interpreter
happens to be, and SIGTERM / SIGHUP kill the process outright: either can leave a drive
enabled at speed. ``installed()`` replaces all three handlers. Outside a ``guarded()`` block
(start-up, argument parsing) a signal raises ``Interrupted``, which the CLI turns into one
line and exit code 128 + N. Inside one (a campaign with a drive on the bus) it only records
the request: the run loop sees ``requested()``, brings the drive to rest, writes its files,
and the campaign stops before the next run. Further signals while stopping change nothing,
nor do they once a guarded block has ended on a request: the CLI is then saying how the
campaign stopped, and a signal raised there cut its summary short with a traceback.

Where library code swallows the ``Interrupted`` of a start-up signal (a C extension that
imports a module from its own init clears it, and the module is left half made), the
request stands: the first guarded block raises it before it opens a bus or a folder, and an
error the half-made module leads to before then is reported as that stop
(``unheeded_at_start``), not as an internal error.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from types import FrameType
from typing import Any

HANDLED = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Interrupted(KeyboardInterrupt):
    """A stop signal outside a guarded block; ``signum`` gives the exit code 128 + N. A
    ``KeyboardInterrupt``, so code that stops cleanly on Ctrl-C stops cleanly on SIGTERM."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"stopped by {signal.Signals(signum).name}")
        self.signum = signum


class _State:
    signum: int | None = None
    guarded = 0
    installed = 0
    acted = False
    """A guarded block ended with a request: the stop was carried out."""


_state = _State()


def _handler(signum: int, frame: FrameType | None) -> None:
    if _state.signum is None:
        _state.signum = signum
    if not _state.guarded and not _state.acted and not _in_finalizer(frame):
        raise Interrupted(signum)


def _in_finalizer(frame: FrameType | None) -> bool:
    """Whether the signal came while a ``__del__`` ran (a bus closed by the collector, at
    any moment): an exception there stops nothing, Python only prints it as "Exception
    ignored" with its traceback, on the CLI's stderr. The request is kept
    (``requested()``) and the next signal, or the caller, acts on it."""
    while frame is not None:
        if frame.f_code.co_name == "__del__":
            return True
        frame = frame.f_back
    return False


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def installed() -> Iterator[None]:
    """Take over the stop signals for the block (the CLI's whole run), then put back what
    was there: outside ``guarded()`` blocks a signal raises ``Interrupted``."""
    previous = {sig: signal.signal(sig, _handler) for sig in HANDLED} if _main_thread() else {}
    _state.signum, _state.acted = None, False
    _state.installed += 1
    unraisable = sys.unraisablehook
    sys.unraisablehook = _quiet_if_interrupted(unraisable)
    try:
        yield
    finally:
        _state.installed -= 1
        sys.unraisablehook = unraisable
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _quiet_if_interrupted(
    hook: Callable[[Any], object],
) -> Callable[[Any], object]:
    """Python's hook for an exception it cannot raise (in a weakref callback, such as the
    import system's module-lock clean-up, at any moment of start-up; in the collector),
    silent for ``Interrupted``: Python would print it with its traceback and carry on, and
    the request it carries is kept (``requested()``) for the campaign to act on. Any other
    goes on to the hook that was there."""

    def quiet(unraisable: Any) -> None:
        if not isinstance(unraisable.exc_value, Interrupted):
            hook(unraisable)

    return quiet


def requested() -> int | None:
    """The first stop signal received since ``installed()`` (under the CLI), else inside
    the outermost ``guarded()`` block; or None."""
    return _state.signum


def unheeded_at_start() -> int | None:
    """Under the CLI, a stop signal that came outside any guarded block and was not acted
    on: its ``Interrupted`` was swallowed, so nothing has run on the bus since, and what
    goes wrong from there (a module its import left half made) is the stop's doing."""
    if _state.installed and _state.signum is not None and not _state.acted:
        return _state.signum
    return None


def name(signum: int) -> str:
    return signal.Signals(signum).name


def exit_code(signum: int) -> int:
    return 128 + signum


@contextlib.contextmanager
def guarded() -> Iterator[None]:
    """Signals only request a stop in here; the caller polls ``requested()``.

    Installs the handlers for the block (and puts back what was there), so a campaign run
    from Python, without the CLI, is as safe as one run from the shell.
    """
    outermost = _state.guarded == 0
    previous = {}
    if outermost:
        # Under the CLI a signal stays requested once received. One that arrived during
        # start-up inside library code that swallowed its ``Interrupted`` (a C extension
        # importing a module from its own init can; the module is then left half made)
        # stops the CLI here, before the block opens a bus or a campaign folder.
        unheeded = unheeded_at_start()
        if unheeded is not None:
            raise Interrupted(unheeded)
        if not _state.installed:
            _state.signum = None
        if _main_thread():
            previous = {sig: signal.signal(sig, _handler) for sig in HANDLED}
    _state.guarded += 1
    try:
        yield
    finally:
        _state.guarded -= 1
        if outermost and _state.installed and _state.signum is not None:
            _state.acted = True
        for sig, handler in previous.items():
            signal.signal(sig, handler)
