"""Whole-file writes: a reader (or a crash) sees the old file or the new one, never half of one; and the
repository-relative paths that recorded outputs name."""
from __future__ import annotations

import pathlib


def write_text_atomic(path, text: str) -> pathlib.Path:
    """Write `text` beside `path` as `<name>.tmp`, then rename it over `path` (atomic on one filesystem)."""
    path = pathlib.Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)
    return path


REPO_ROOT = pathlib.Path(__file__).resolve().parent.parent


def repo_relative(path) -> str:
    """`path` relative to the repository root where it lies under it (so the commands and files a
    committed output records are machine-independent), else absolute."""
    p = pathlib.Path(path).resolve()
    return str(p.relative_to(REPO_ROOT)) if p.is_relative_to(REPO_ROOT) else str(p)
