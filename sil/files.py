"""Atomic file writes: a reader (or a crash) sees the old file or the new
one, never half of one. Write a temporary file beside the target, then
``os.replace`` it over (atomic on POSIX)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Replace ``path`` with ``text`` atomically; returns the path."""
    p = Path(path)
    tmp = p.with_name(f"{p.name}.tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, p)
    return p


def write_json_atomic(path: str | os.PathLike[str], obj: Any, *, indent: int | None = 1) -> Path:
    """Replace ``path`` with ``obj`` as JSON atomically; returns the path."""
    return write_text_atomic(path, json.dumps(obj, indent=indent) + "\n")
