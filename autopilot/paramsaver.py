"""Saving the autopilot's parameters off the control loop.

A PARAM_SET is applied at once (the store changes, the next control step
flies it) but its save is a file write, an fsync and a directory fsync:
milliseconds each, on a busy disk tens. Done in the control loop for every
write, a burst of writes stalled control for seconds. :class:`ParamSaver`
does the saving in one writer thread instead:

* :meth:`ParamSaver.request` only marks the store dirty (no I/O, no wait);
* the writer saves the *latest* values, at most once per ``interval_s``,
  so a burst of writes costs a few saves, not one per write;
* each save is atomic and durable as before (:func:`kernel.files.write_text_atomic`
  with ``durable=True``: tmp file, fsync, rename, directory fsync): a kill
  at any moment leaves the old file or the new one;
* a change is on disk within ``interval_s`` plus one save's time after it
  was accepted (:data:`DURABLE_WITHIN_S` with the defaults on a healthy
  disk); :meth:`ParamSaver.close` (the process's exit, SIGTERM included)
  writes what is still pending;
* a failed save keeps the values in memory, sets the store's
  ``save_error`` (the parameter service reports it as an ERROR STATUSTEXT
  with the next write) and is retried with the next request.

At start, :func:`kernel.files.remove_stale_temps` removes the temporary files
that writers killed mid-save left beside the parameter file.
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

from kernel.errors import ParamError
from kernel.files import remove_stale_temps

from .params import ParamStore

INTERVAL_S = 0.25
DURABLE_WITHIN_S = 1.0  # INTERVAL_S plus a generous save time: the figure the docs state


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


@dataclass
class SaverStats:
    requests: int = 0
    saves: int = 0
    failures: int = 0
    worst_save_ms: float = 0.0
    stale_temps_removed: int = 0

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


class ParamSaver:
    """The writer thread of one :class:`ParamStore` with a path (see the
    module doc). Use as a context manager, or :meth:`start` / :meth:`close`."""

    def __init__(self, store: ParamStore, *, interval_s: float = INTERVAL_S,
                 warn: Callable[[str], None] = _stderr) -> None:
        if store.path is None:
            raise ParamError("a parameter saver needs a store with a path")
        self.store = store
        self.path: Path = store.path
        self.interval_s = float(interval_s)
        self.warn = warn
        self.stats = SaverStats()
        self._cond = threading.Condition()
        self._dirty = False
        self._busy = False
        self._closing = False
        self._last_save = -1e9
        self._thread: threading.Thread | None = None
        removed = remove_stale_temps(self.path)
        self.stats.stale_temps_removed = len(removed)
        for p in removed:
            warn(f"removed {p.name}, left by a parameter writer that was killed mid-save")

    # -- the control loop's side -------------------------------------------------
    def request(self) -> None:
        """The store changed: save it soon (returns at once)."""
        with self._cond:
            self.stats.requests += 1
            self._dirty = True
            self._cond.notify()

    @property
    def pending(self) -> bool:
        """A change not yet on disk."""
        return self._dirty or self._busy

    def flush(self, timeout: float = 10.0) -> bool:
        """Wait until every requested change is saved (or failed); False on timeout."""
        deadline = time.monotonic() + timeout
        with self._cond:
            if self._thread is None:
                return not self._dirty
            self._last_save = -1e9  # no batching wait for a flush
            self._cond.notify()
            while self._dirty or self._busy:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True

    # -- lifetime ---------------------------------------------------------------
    def start(self) -> "ParamSaver":
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="param-saver", daemon=True)
            self._thread.start()
        return self

    def close(self, timeout: float = 10.0) -> None:
        """Save what is pending, then stop the thread."""
        if self._thread is None:
            if self._dirty:
                self._save()
            return
        self.flush(timeout)
        with self._cond:
            self._closing = True
            self._cond.notify()
        self._thread.join(timeout)
        self._thread = None

    def __enter__(self) -> "ParamSaver":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the writer thread ----------------------------------------------------------
    def _run(self) -> None:
        cond = self._cond
        while True:
            with cond:
                while not self._dirty and not self._closing:
                    cond.wait()
                if not self._dirty:  # closing, nothing pending
                    return
                # batch: at most one save per interval
                wait = self._last_save + self.interval_s - time.monotonic()
                if wait > 0 and not self._closing:
                    cond.wait(wait)
                    continue
                self._dirty = False
                self._busy = True
            try:
                self._save()
            finally:
                with cond:
                    self._busy = False
                    self._last_save = time.monotonic()
                    cond.notify_all()

    def _save(self) -> None:
        self._dirty = False
        t = time.perf_counter()
        try:
            self.store.save()
        except ParamError as exc:
            self.stats.failures += 1
            self.store.save_error = str(exc)
            self.warn(f"warning: {exc} (values kept in memory only; retried with the next change)")
            return
        finally:
            ms = (time.perf_counter() - t) * 1e3
            if ms > self.stats.worst_save_ms:
                self.stats.worst_save_ms = ms
        self.stats.saves += 1
        self.store.save_error = None


__all__ = ["INTERVAL_S", "DURABLE_WITHIN_S", "SaverStats", "ParamSaver"]
