"""Whole-file writes: a reader (or a crash) sees the old file or the new one, never half of one."""
from __future__ import annotations

import pathlib


def write_text_atomic(path, text: str) -> pathlib.Path:
    """Write `text` beside `path` as `<name>.tmp`, then rename it over `path` (atomic on one filesystem)."""
    path = pathlib.Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)
    return path
