"""One way to replace a small state file so that a power cut leaves the old or the new one.

Write a sibling temporary file, fsync it, rename it over the target, fsync the directory
(the rename itself is on the card only then). Used for the beacon epoch counter and the
mission progress file.
"""

from __future__ import annotations

import os
from pathlib import Path


def write_atomic(path: str | Path, text: str) -> None:
    """Replace ``path`` with ``text`` atomically and durably; OSError on failure (the old
    file is then untouched; a stale ``.tmp`` sibling may remain and is overwritten next time)."""
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, p)
    dir_fd = os.open(p.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
