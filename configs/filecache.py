"""A file parsed once while it is unchanged: the DBC and the EDS both.

Each campaign (and each run, for an EDS) loads the drive's files again, and their parsers take
milliseconds a file. The parse is cached under the file's path, modification time and size,
so an edited file is read afresh; what a caller may change must be copied out of the cache.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")


def while_unchanged(parse: Callable[..., T]) -> Callable[..., T]:
    """``parse(path, *args)`` cached while the file at ``path`` is unchanged; a file that
    cannot be looked at raises ``OSError`` (the caller words it)."""

    @functools.lru_cache(maxsize=16)
    def cached(path: str, mtime_ns: int, size: int, *args: Any) -> T:
        return parse(path, *args)

    @functools.wraps(parse)
    def wrapper(path: str, *args: Any) -> T:
        stat = os.stat(path)
        return cached(path, stat.st_mtime_ns, stat.st_size, *args)

    return wrapper
