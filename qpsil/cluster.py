"""Flights as independent tasks on Dask distributed.

:class:`Cluster` is a Dask client: ``"local"`` starts a ``LocalCluster`` of
worker processes on this machine (one thread each: a worker keeps one
JSBSim model per thread), sized to its cores unless ``workers`` says;
``"tcp://HOST:PORT"`` joins a running ``dask scheduler`` and its ``dask
worker`` processes (docs/scale.md). :meth:`Cluster.map` is an ordered map
(scipy's ``differential_evolution(workers=...)`` takes it as it is): items
go out in chunks, and the results come back in item order whatever worker
flew what when, so a campaign gives the same numbers on one worker or
fifty.

A worker that dies takes its running chunks with it; the scheduler hands
them to another worker (or, past its ``allowed-failures``, fails them with
``KilledWorker`` and this client submits them again). A chunk that runs
longer than ``timeout_s`` on one worker (a stopped or wedged process) is
started again on another and the first copy to finish wins: every flight
is a function of its item alone, so both copies give the same result.
:attr:`Cluster.retried` counts the items that were run more than once, by
either route (the scheduler's own count of worker losses per task,
``TaskState.suspicious``, read before the futures are released).

Progress: ``progress(done, total)`` after each chunk.

Dask's housekeeping is set for CPU-bound tasks of a fraction of a second
(:data:`QUIET_CONFIG`): its statistical profiler samples every worker's
stack every 10 ms, its event loops tick every 20 ms and its system monitor
reads psutil every 0.5 s. Measured here, an idle scheduler with two
workers and their nannies cost 2.1 CPU seconds per 20 s (10.6 % of a core)
with dask's defaults and 0.27 s with these settings; on a 2-core machine
that CPU is taken from the flights. A LocalCluster is started with them;
the workers of a running scheduler get the profiler stopped and the
ticks slowed by a worker plugin (``QuietWorker``, for every client of that
scheduler), and docs/scale.md
gives the environment that sets all of it for ``dask worker``.
"""

from __future__ import annotations

import itertools
import math
import os
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

from kernel.errors import ConfigError

from .errors import AppError

ProgressFn = Callable[[int, int], None]


#: Dask settings for flights (module doc); ``DASK_...`` environment names in docs/scale.md.
QUIET_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.admin.system-monitor.gil.enabled": False,
    "distributed.worker.memory.monitor-interval": "1s",
}


def quiet_environ() -> dict[str, str]:
    """:data:`QUIET_CONFIG` as the ``DASK_*`` environment a ``dask scheduler``
    or ``dask worker`` process reads at start (dask's names: upper case,
    ``__`` between levels, ``_`` for ``-``)."""
    return {"DASK_" + k.upper().replace(".", "__").replace("-", "_"): str(v) for k, v in QUIET_CONFIG.items()}


def _quiet_worker_plugin() -> Any:
    from distributed import WorkerPlugin

    class QuietWorker(WorkerPlugin):
        """On a worker started with dask's defaults: the profiler stopped,
        the tick and the system monitor slowed (module doc)."""

        name = "qpsil-quiet-worker"

        def setup(self, worker: Any) -> None:
            pcs = worker.periodic_callbacks
            for key in ("profile", "profile-cycle"):
                if key in pcs:
                    pcs[key].stop()
            for key, ms in (("tick", 1000.0), ("monitor", 2000.0)):
                if key in pcs:
                    pcs[key].callback_time = ms

    return QuietWorker()


class ClusterError(AppError):
    """The cluster could not be reached, or a task failed on every try."""


@dataclass(frozen=True)
class ClusterSpec:
    """Where flights run (validated once): ``address`` "local" or
    "tcp://HOST:PORT"; ``workers`` the LocalCluster's worker processes
    (default: the machine's cores) or, for a running scheduler, how many
    workers to wait for (default: those already there, at least one);
    ``timeout_s`` a chunk's longest run on one worker before it is started
    elsewhere; ``retries`` how often a chunk whose workers died is
    submitted again."""

    address: str = "local"
    workers: int | None = None
    timeout_s: float = 300.0
    retries: int = 3
    connect_timeout_s: float = 30.0

    def __post_init__(self) -> None:
        a = self.address
        if a != "local" and not (a.startswith("tcp://") and ":" in a[6:] and a.rsplit(":", 1)[1].isdigit()):
            raise ConfigError(f"--cluster {a!r}: expected 'local' or tcp://HOST:PORT (a dask scheduler)")
        w = self.workers
        if w is not None and (isinstance(w, bool) or not isinstance(w, int) or not 1 <= w <= 4096):
            raise ConfigError(f"--workers must be an integer 1..4096, got {w!r}")
        for name in ("timeout_s", "connect_timeout_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"cluster {name} must be a positive number of seconds, got {v!r}")
        if isinstance(self.retries, bool) or not isinstance(self.retries, int) or not 0 <= self.retries <= 100:
            raise ConfigError(f"cluster retries must be an integer 0..100, got {self.retries!r}")

    @property
    def local(self) -> bool:
        return self.address == "local"


def _run_chunk(fn: Callable[[Any], Any], items: Sequence[Any]) -> list[Any]:
    """A task: ``fn`` over one chunk of items, in order."""
    return [fn(x) for x in items]


def _suspicious(dask_scheduler: Any, keys: Sequence[str]) -> dict[str, int]:
    """On the scheduler: how often each task was on a worker that died."""
    out = {}
    for k in keys:
        ts = dask_scheduler.tasks.get(k)
        if ts is not None and ts.suspicious:
            out[k] = int(ts.suspicious)
    return out


class Cluster:
    """A Dask client on a local or remote cluster (a context manager); see the module doc."""

    def __init__(self, spec: ClusterSpec = ClusterSpec()) -> None:
        self.spec = spec
        self.client: Any = None
        self._local: Any = None
        self.retried = 0  # items run more than once (all maps so far)
        self.timeouts = 0  # chunks started again after timeout_s
        self._seq = 0

    # -- lifetime --------------------------------------------------------------------
    def __enter__(self) -> "Cluster":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:  # pragma: no cover - a dependency of the project
            raise ClusterError(f"Dask distributed is not installed ({exc}): pip install distributed") from None
        import dask

        spec = self.spec
        if spec.local:
            n = spec.workers or os.cpu_count() or 1
            # Flights are CPU-bound Python: one process per worker, one thread each; the
            # nannies hand the quiet settings to the worker processes they spawn.
            with dask.config.set(QUIET_CONFIG):
                self._local = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                           dashboard_address=":0", scheduler_port=0, host="127.0.0.1",
                                           silence_logs=40)
                self.client = Client(self._local)
        else:
            try:
                self.client = Client(spec.address, timeout=spec.connect_timeout_s)
            except (OSError, TimeoutError) as exc:
                raise ClusterError(f"--cluster {spec.address}: no dask scheduler answered within "
                                   f"{spec.connect_timeout_s:g} s ({exc})") from None
            want = spec.workers or 1
            try:
                self.client.wait_for_workers(want, timeout=spec.connect_timeout_s)
            except (OSError, TimeoutError):
                have = self.n_workers
                self.close()
                raise ClusterError(f"--cluster {spec.address}: {have} worker(s) joined within "
                                   f"{spec.connect_timeout_s:g} s, {want} wanted (start them with "
                                   f"'dask worker {spec.address} --nthreads 1')") from None
            # also on workers that join later
            self.client.register_plugin(_quiet_worker_plugin())

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None
        if self._local is not None:
            self._local.close()
            self._local = None

    @property
    def n_workers(self) -> int:
        """Workers (threads) the scheduler has now."""
        if self.client is None:
            return 0
        info = self.client.scheduler_info()
        return sum(int(w.get("nthreads", 1)) for w in info.get("workers", {}).values())

    def describe(self) -> str:
        kind = "LocalCluster" if self.spec.local else f"scheduler {self.spec.address}"
        return f"{kind}, {self.n_workers} worker thread(s)"

    # -- mapping ---------------------------------------------------------------------
    def chunk_sizes(self, n_items: int) -> list[int]:
        """Items per task, in order: at most 8 (a task's overhead is a few ms
        against a flight's 0.1-0.3 s), and shrinking toward the end (guided
        self-scheduling: each task a quarter of what is left per worker), so
        the last tasks are short and no worker waits long for another's
        last chunk (with equal chunks of 8, 66 flights on 2 workers left one
        worker idle for up to a chunk: ~10 % of the round)."""
        workers = max(1, self.n_workers)
        sizes, left = [], n_items
        while left > 0:
            size = max(1, min(8, math.ceil(left / (4 * workers))))
            sizes.append(size)
            left -= size
        return sizes

    def __call__(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> list[Any]:
        """``map(fn, items)``: scipy's ``workers`` protocol."""
        return self.map(fn, items)

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any], *, progress: ProgressFn | None = None,
            chunk: int | None = None) -> list[Any]:
        """``[fn(x) for x in items]`` on the cluster, in item order (see the module doc).
        ``fn`` and the items must pickle (a module-level function; data)."""
        from distributed import wait
        from distributed.client import FutureCancelledError
        from distributed.scheduler import KilledWorker

        if self.client is None:
            raise ClusterError("the cluster is not started")
        items = list(items)
        if not items:
            return []
        sizes = [chunk] * math.ceil(len(items) / chunk) if chunk else self.chunk_sizes(len(items))
        starts = [0, *itertools.accumulate(sizes)][:-1]
        chunks = [items[a:a + n] for a, n in zip(starts, sizes)]
        self._seq += 1
        tag = f"qpsil-{os.getpid()}-{id(self):x}-{self._seq}"
        client = self.client
        results: list[list[Any] | None] = [None] * len(chunks)
        attempts = [0] * len(chunks)
        key_chunk: dict[str, int] = {}
        all_keys: list[str] = []
        rerun: set[int] = set()
        done_items = 0

        def submit(i: int, avoid: Sequence[str] = ()) -> Any:
            attempts[i] += 1
            key = f"{tag}-{i}-{attempts[i]}"
            key_chunk[key] = i
            all_keys.append(key)
            kw: dict[str, Any] = {}
            others = [w for w in client.scheduler_info().get("workers", {}) if w not in avoid] if avoid else []
            if others:
                kw = {"workers": others, "allow_other_workers": True}
            return client.submit(_run_chunk, fn, chunks[i], key=key, pure=False, **kw)

        futures = [submit(i) for i in range(len(chunks))]
        live = set(futures)

        def again(i: int, avoid: Sequence[str] = ()) -> None:
            fut = submit(i, avoid)
            futures.append(fut)
            live.add(fut)

        seen_on: dict[str, tuple[str, float]] = {}  # key -> (worker, since)
        next_check = time.monotonic() + 1.0
        alone_since: float | None = None  # when the last worker left
        try:
            while live and any(r is None for r in results):
                try:
                    done, _ = wait(list(live), timeout=1.0, return_when="FIRST_COMPLETED")
                except TimeoutError:
                    done = set()
                for fut in done:
                    live.discard(fut)
                    i = key_chunk[fut.key]
                    if results[i] is not None:
                        continue  # the other copy finished first
                    try:
                        results[i] = fut.result()
                    except FutureCancelledError:
                        continue
                    except Exception as exc:  # a worker lost too often (KilledWorker), or the task raised
                        if isinstance(exc, KilledWorker) and attempts[i] <= self.spec.retries:
                            rerun.add(i)
                            again(i)
                            continue
                        raise ClusterError(f"flights {starts[i]}..{starts[i] + len(chunks[i]) - 1} failed: "
                                           f"{type(exc).__name__}: {exc}") from None
                    done_items += len(chunks[i])
                    if progress is not None:
                        progress(done_items, len(items))
                now = time.monotonic()
                if now >= next_check:
                    next_check = now + 1.0
                    self._check_timeouts(seen_on, key_chunk, results, rerun, now, again)
                    if self.n_workers:
                        alone_since = None
                    elif alone_since is None:
                        alone_since = now
                    elif now - alone_since > self.spec.connect_timeout_s:
                        raise ClusterError(f"no worker left on {self.describe()} for "
                                           f"{self.spec.connect_timeout_s:g} s with {len(live)} task(s) to go")
            if any(r is None for r in results):
                raise ClusterError("the cluster lost flights it never ran (every copy cancelled)")
            lost = client.run_on_scheduler(_suspicious, keys=all_keys)
        finally:
            client.cancel(futures)  # release everything of this map on the cluster
        rerun |= {key_chunk[k] for k in lost}
        self.retried += sum(len(chunks[i]) for i in rerun)
        return [r for chunk_results in results for r in chunk_results]  # type: ignore[union-attr]

    def _check_timeouts(self, seen_on: dict[str, tuple[str, float]], key_chunk: dict[str, int],
                        results: list[Any], rerun: set[int], now: float,
                        again: Callable[..., None]) -> None:
        """Start again, elsewhere, every chunk running longer than timeout_s on one worker."""
        processing = self.client.processing()
        running = {}
        for worker, keys in processing.items():
            for k in keys:
                running[str(k)] = worker
        for k, worker in running.items():
            if k not in key_chunk:
                continue
            was = seen_on.get(k)
            if was is None or was[0] != worker:
                seen_on[k] = (worker, now)
                continue
            i = key_chunk[k]
            if results[i] is None and now - was[1] > self.spec.timeout_s and i not in rerun:
                rerun.add(i)
                self.timeouts += 1
                again(i, avoid=[worker])


def parse_workers(text: str | None) -> int | None:
    """``--workers``: an integer >= 1, or None."""
    if text is None:
        return None
    try:
        return int(text)
    except ValueError:
        raise ConfigError(f"--workers must be an integer, got {text!r}") from None


__all__ = ["QUIET_CONFIG", "quiet_environ", "Cluster", "ClusterSpec", "ClusterError", "parse_workers"]
