"""Facts about a file on disk: what says it changed (views and caches re-read a file only when it did), and
whether a path is a symlink loop (which `exists()` reports like a missing file)."""

from __future__ import annotations

import errno
import os
from pathlib import Path


def file_key(path: str | Path) -> tuple:
    """(size, modification time in ns), or () when the file is not there (or cannot be read): equal keys, same
    file content as far as any writer that goes through the file system is concerned."""
    try:
        stat = Path(path).stat()
    except OSError:
        return ()
    return stat.st_size, stat.st_mtime_ns


def symlink_loop(path: str | Path) -> bool:
    """Whether following the path's links never ends (ELOOP): a message should say so, not "file not found"."""
    try:
        os.stat(path)
    except OSError as exc:
        return exc.errno == errno.ELOOP
    except ValueError:  # a NUL in the name
        return False
    return False
