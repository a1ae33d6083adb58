"""Where text for a person goes: rich on a terminal, plain text everywhere else.

Colour only on a terminal and never with ``NO_COLOR`` (rich reads it); piped or written to
a file, the same tables come out as aligned plain text with no escape codes and no box
characters, wide enough not to wrap. ``to_text`` renders for tests and files.
"""

from __future__ import annotations

import io
from typing import Any, TextIO

from rich.console import Console
from rich.table import Table

PLAIN_WIDTH = 160
"""Columns for text that is not a terminal: tables never wrap there."""


def console_for(stream: TextIO, width: int | None = None) -> Console:
    terminal = _isatty(stream)
    return Console(
        file=stream,
        width=width if width is not None else (None if terminal else PLAIN_WIDTH),
        force_terminal=terminal,
        color_system="auto" if terminal else None,
        highlight=False,
        emoji=False,
        soft_wrap=not terminal,
    )


def show(stream: TextIO, *renderables: Any) -> None:
    """Print for a person. On a terminal narrower than a table the table keeps its width
    (the terminal wraps the line) rather than cutting numbers short."""
    if _isatty(stream):
        console = console_for(stream)
        wide = Console(width=PLAIN_WIDTH)
        needed = max((wide.measure(r).maximum for r in renderables), default=0)
        if needed > console.width:
            console = console_for(stream, width=needed)
        console.print(*renderables)
    else:
        stream.write(to_text(*renderables))
        stream.flush()


def to_text(*renderables: Any, width: int = PLAIN_WIDTH) -> str:
    buf = io.StringIO()
    Console(file=buf, width=width, color_system=None, force_terminal=False, highlight=False,
            emoji=False, soft_wrap=True).print(*renderables)  # fmt: skip
    return "\n".join(line.rstrip() for line in buf.getvalue().splitlines()) + "\n"


def table(*columns: str | tuple[str, str], title: str | None = None) -> Table:
    """A table of the rig's: headers with their units, numbers right-aligned (a column
    given as (header, "left") is left-aligned), no box lines, two spaces between columns."""
    t = Table(box=None, title=title, title_justify="left", title_style="bold",
              header_style="bold", pad_edge=False, padding=(0, 1), show_edge=False)  # fmt: skip
    for col in columns:
        name, justify = (col, "right") if isinstance(col, str) else col
        t.add_column(name, justify=justify, no_wrap=True)  # type: ignore[arg-type]
    return t


def _isatty(stream: TextIO) -> bool:
    try:
        return stream.isatty()
    except (OSError, ValueError, AttributeError):
        return False


__all__ = ["console_for", "show", "table", "to_text"]
