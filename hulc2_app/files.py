"""What says a file changed, for views and caches that re-read a file only when it did."""

from __future__ import annotations

from pathlib import Path


def file_key(path: str | Path) -> tuple:
    """(size, modification time in ns), or () when the file is not there (or cannot be read): equal keys, same
    file content as far as any writer that goes through the file system is concerned."""
    try:
        stat = Path(path).stat()
    except OSError:
        return ()
    return stat.st_size, stat.st_mtime_ns
