"""Atomic file writes: a reader (or a crash) sees the old file or the new
one, never half of one. Write a temporary file beside the target (named
with the writer's pid, so two writers never share it), then ``os.replace``
it over (atomic on POSIX).

``durable=True`` also fsyncs the file and its directory, so the new file
survives a power loss, not only a killed process (the autopilot's
parameter file); the cost is a few milliseconds per write.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from pathlib import Path
from typing import Any

from .errors import ConfigError


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes, *, durable: bool = False) -> Path:
    """Replace ``path`` with ``data`` atomically; returns the path.

    On failure (OSError) the old file is left as it was and no temporary
    file is left behind.
    """
    p = Path(path)
    tmp = p.with_name(f"{p.name}.tmp{os.getpid()}")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            if durable:
                os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, p)
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise
    if durable:
        _fsync_dir(p.parent)
    return p


def write_text_atomic(path: str | os.PathLike[str], text: str, *, durable: bool = False) -> Path:
    """Replace ``path`` with ``text`` (UTF-8) atomically; returns the path."""
    return write_bytes_atomic(path, text.encode("utf-8"), durable=durable)


def write_json_atomic(path: str | os.PathLike[str], obj: Any, *, indent: int | None = 1) -> Path:
    """Replace ``path`` with ``obj`` as JSON atomically; returns the path."""
    return write_text_atomic(path, json.dumps(obj, indent=indent) + "\n")


def out_dir(path: str | os.PathLike[str], *, what: str = "--out", create: bool = True) -> Path:
    """Make sure ``path`` is a directory we can write in (created with its
    parents if missing) before any work is done; ConfigError naming the
    option and the path otherwise (a file, a read-only place, no space).
    ``create=False`` leaves a missing folder missing and checks that its
    nearest existing parent is a folder we can write in."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{what} {p}: is a file, not a directory")
    if not create and not p.exists():
        up = p.parent
        while not up.exists() and up != up.parent:
            up = up.parent
        if not up.is_dir():
            raise ConfigError(f"{what} {p}: cannot create the directory: {up} is a file (Not a directory)")
        _probe(up, what, p)
        return p
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{what} {p}: cannot create the directory: {exc.strerror or exc}") from None
    _probe(p, what, p)
    return p


def out_file(path: str | os.PathLike[str], *, what: str = "--out") -> Path:
    """Make sure a file can be written at ``path`` (its folder is created if
    missing) before any work is done; ConfigError naming the option and the
    path otherwise (a directory there, a read-only folder, a file where the
    folder should be)."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{what} {p}: is a directory, not a file")
    parent = p.parent
    if parent.exists() and not parent.is_dir():
        raise ConfigError(f"{what} {p}: {parent} is a file, not a directory")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{what} {p}: cannot create the folder {parent}: {exc.strerror or exc}") from None
    if p.exists() and not os.access(p, os.W_OK):
        raise ConfigError(f"{what} {p}: the file is not writable")
    _probe(parent, what, p)
    return p


def _probe(directory: Path, what: str, shown: Path) -> None:
    """Create and remove a file in ``directory`` (the only sure test of
    writability: permissions, read-only mounts, root's exemptions)."""
    try:
        fd, name = tempfile.mkstemp(prefix=".qpsil-probe-", dir=directory)
    except OSError as exc:
        raise ConfigError(f"{what} {shown}: cannot write in {directory}: {exc.strerror or exc}") from None
    os.close(fd)
    try:
        os.unlink(name)
    except OSError:
        pass


def remove_stale_temps(path: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporary files that killed writers of ``path`` left
    (``<name>.tmp<pid>`` whose pid is not a running process, or is ours:
    a previous process of this pid is gone). Returns what was removed;
    files it cannot remove are left, silently (the next writer uses its
    own name)."""
    p = Path(path)
    pattern = re.compile(re.escape(p.name) + r"\.tmp(\d+)")
    removed: list[Path] = []
    try:
        entries = list(p.parent.iterdir())
    except OSError:
        return removed
    for entry in entries:
        m = pattern.fullmatch(entry.name)
        if m is None:
            continue
        pid = int(m.group(1))
        if pid != os.getpid() and _alive(pid):
            continue  # a live writer's, mid-save
        try:
            entry.unlink()
        except OSError:
            continue
        removed.append(entry)
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, OverflowError):  # no such process, or a pid no OS gives
        return False
    except PermissionError:  # another user's process
        return True
    return True


def _fsync_dir(directory: Path) -> None:
    """Make the rename itself durable (POSIX); harmless where unsupported."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
