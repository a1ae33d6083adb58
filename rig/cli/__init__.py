"""``rig``: one subcommand per module, each with ``add_subparser``; ``main`` returns the exit code.

Exit codes: 0 success, 1 a run that failed or was aborted (or could not start: another
master on the bus, a campaign folder in use, a full disk), 2 bad input or usage, 3 a drift
alarm (every run ok, the drive no longer its baseline: ``rig.app.drift``), 128 + N after stop
signal N (130 Ctrl-C, 143 SIGTERM, 129 SIGHUP), once the drive is at rest.
Errors print ``error: <one line>``; ``--debug`` shows the traceback instead.

This module imports nothing heavy: the stop signals are taken over first, so a Ctrl-C while
numpy, scipy and Rerun load ends in one line too.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
from collections.abc import Sequence

from rig.errors import EXIT_BAD_INPUT, EXIT_RUN_FAILED, ConfigError, RigError, one_line
from rig.io import signals


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's own usage errors: one line, exit 2
        self.exit(EXIT_BAD_INPUT, f"error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    from rig.cli import campaign, history, identify, report, sim, view

    parser = _Parser(
        prog="rig",
        description="ramprig: ramp tests over CAN that identify electrohydraulic drives",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    campaign.add_subparser(sub)
    history.add_subparser(sub)
    identify.add_subparser(sub)
    report.add_subparser(sub)
    sim.add_subparser(sub)
    view.add_subparser(sub)
    for command in sub.choices.values():  # before or after the subcommand alike
        if not any("--debug" in a.option_strings for a in command._actions):
            command.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                                 help="show tracebacks on errors")  # fmt: skip
    return parser


def _stopped_at_start(signum: int) -> int:
    print(f"error: stopped by {signals.name(signum)}; nothing was running on the bus",
          file=sys.stderr)  # fmt: skip
    return signals.exit_code(signum)


def _command_parser(parser: argparse.ArgumentParser, args: argparse.Namespace) -> _Parser:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices[args.command]
    raise AssertionError("rig's parser has its subcommands")


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("ramprig")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown (not installed)"


def _user_errors() -> tuple[type[Exception], ...]:
    """Errors about inputs (evaluated only when one is raised: ``ident`` imports scipy)."""
    from ident.errors import IdentError

    return (RigError, ConfigError, IdentError)


def _to_devnull() -> None:
    """stdout and stderr to /dev/null: the interpreter flushes them at exit, and into a
    closed pipe that is one more BrokenPipeError, printed as a traceback."""
    with contextlib.suppress(OSError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(OSError, ValueError, AttributeError):
                os.dup2(devnull, stream.fileno())


def main(argv: Sequence[str] | None = None) -> int:
    with signals.installed():
        return _main(argv)


def _main(argv: Sequence[str] | None) -> int:
    debug = "--debug" in (sys.argv[1:] if argv is None else argv)
    try:
        parser = build_parser()
        try:
            args, extras = parser.parse_known_args(argv)
            if extras:  # said by the subcommand's parser: its --help lists what it takes
                _command_parser(parser, args).error(f"unrecognized arguments: {' '.join(extras)}")
        except SystemExit as exc:  # --help, or a usage error already printed as one line
            return int(exc.code or 0)
        if not debug:
            from ramprig_configs.canbus import quiet_library_logs

            quiet_library_logs()
        return int(args.func(args))
    except BrokenPipeError:  # its reader went away (rig history | head): nothing to tell it
        _to_devnull()
        return EXIT_RUN_FAILED
    except KeyboardInterrupt as exc:  # signals.Interrupted, or a Ctrl-C before installed()
        if debug:
            raise
        return _stopped_at_start(getattr(exc, "signum", signal.SIGINT))
    except _user_errors() as exc:  # what the user can change
        if debug:
            raise
        print(f"error: {one_line(exc)}", file=sys.stderr)
        return exc.exit_code if isinstance(exc, RigError) else EXIT_BAD_INPUT
    except Exception as exc:  # a bug: still one line, and what to run to see more
        if debug:
            raise
        unheeded = signals.unheeded_at_start()
        if unheeded is not None:  # a start-up the signal cut short where it was swallowed
            return _stopped_at_start(unheeded)
        print(
            f"error: internal error {type(exc).__name__}: {one_line(exc)} "
            "(run with --debug for the traceback, and please report it)",
            file=sys.stderr,
        )
        return EXIT_RUN_FAILED
