"""``qpsil montecarlo GAINS [--runs N] [--seed S]``: each mode/axis's step
flown in the batch SIL over a campaign of drawn variations (wind and
turbulence, mass and CG, motor and servo constants, sensor noise and delay;
:mod:`qpsil.variations`), on Dask (``--cluster local`` or
``tcp://HOST:PORT``, ``--workers N``).

Prints per mode/axis the distributions of overshoot, rise, settling and
steady-state error, the worst flight with its variation, and the verdict
against ``--limit``; writes ``DIR/montecarlo.json`` and a figure per
mode/axis (``DIR/figures/``). Exit status 0 if every mode/axis passes, 1 if
one fails its limits, 2 with one line for bad input.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

from ._text import consoles, number, split_list
from .verbosity import add_arguments as add_verbosity


def add_cluster_arguments(p: argparse.ArgumentParser) -> None:
    """``--cluster`` and ``--workers`` (montecarlo, tune --refine-in-sil, autotune)."""
    g = p.add_argument_group("where the flights run (Dask distributed; docs/scale.md)")
    g.add_argument("--cluster", default="local", metavar="local|tcp://HOST:PORT",
                   help="a LocalCluster on this machine (default) or a running dask scheduler")
    g.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local: worker processes (default: one per core); a scheduler: wait for N workers")


def cluster_spec(args: argparse.Namespace) -> Any:
    from .cluster import ClusterSpec

    return ClusterSpec(address=args.cluster, workers=args.workers)


def register(p: argparse.ArgumentParser) -> None:
    p.add_argument("gains", type=Path, metavar="GAINS", help="gains file (qpsil tune's)")
    p.add_argument("--runs", type=int, default=100, metavar="N", help="varied flights per mode/axis (default 100)")
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="campaign seed: flight i's world comes from (S, i) alone (default 0)")
    p.add_argument("--modes", metavar="LIST", help="modes to fly (default: every one the file has)")
    p.add_argument("--axes", metavar="LIST", help="axes to fly (default: every roll and pitch entry)")
    p.add_argument("--limit", action="append", metavar="NAME=VALUE",
                   help="pass/fail limits: overshoot (%%, default 30), rise (s, 1), settling (s, none), "
                        "sse (rad, 0.03), pass-rate (0.95); comma-separated or repeated")
    p.add_argument("--vary", action="append", metavar="NAME=VALUE",
                   help="variation limits (qpsil/variations.py): wind_mps (5), turbulence (none+light+moderate), "
                        "mass (0.1), cg_x_m (0.015), cg_y_m (0.005), thrust (0.05), motor_tau (0.25), "
                        "servo_tau (0.25), servo_rate (0.2), sensor_noise (2), sensor_delay_s (0.005)")
    p.add_argument("--amplitude", type=float, default=0.2, metavar="RAD", help="step size (default 0.2 rad)")
    p.add_argument("--sensors", choices=("typical", "ideal"), default="typical",
                   help="the nominal flight's sensors: a small autopilot's with the estimator (default) or the "
                        "truth; the varied flights draw theirs (sensor_noise, sensor_delay_s)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="where montecarlo.json and the figures go (default: beside GAINS, GAINS.montecarlo/)")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    add_cluster_arguments(p)
    add_verbosity(p)


def parse_vary(items: list[str] | None) -> Any:
    from kernel.errors import ConfigError

    from .variations import VariationLimits

    kw: dict[str, Any] = {}
    for item in (x for chunk in items or () for x in chunk.split(",") if x.strip()):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep:
            raise ConfigError(f"--vary {item!r}: expected NAME=VALUE")
        if key == "turbulence":
            kw[key] = tuple(v for v in value.split("+") if v)
            continue
        try:
            kw[key] = float(value)
        except ValueError:
            raise ConfigError(f"--vary {item!r}: {value!r} is not a number") from None
    return VariationLimits.from_json(kw)


def progress_display(err: Any, total: int, *, disable: bool, label: str = "flights") -> Any:
    """A rich progress bar: flights done, flights per second, time left."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(TextColumn(f"  {label}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("{task.fields[rate]} flights/s"), TextColumn("left"), TimeRemainingColumn(),
                    console=err, disable=disable)


class Ticker:
    """Progress callback for :meth:`qpsil.cluster.Cluster.map`: the bar, or
    plain lines with ``--verbose``."""

    def __init__(self, progress: Any, total: int, lines: bool, err: Any) -> None:
        self.progress = progress
        self.task = progress.add_task("flights", total=total, rate="-")
        self.t0 = time.monotonic()
        self.lines = lines
        self.err = err
        self._said = 0.0

    def __call__(self, done: int, total: int) -> None:
        dt = time.monotonic() - self.t0
        rate = done / dt if dt > 0 else 0.0
        self.progress.update(self.task, completed=done, total=total, rate=f"{rate:.1f}")
        if self.lines and (done == total or time.monotonic() - self._said >= 5.0):
            self._said = time.monotonic()
            left = (total - done) / rate if rate > 0 else math.inf
            self.err.print(f"  {done}/{total} flights, {rate:.1f} flights/s, {number(left, '.0f')} s left",
                           highlight=False)


def summary_table(result: Any) -> Any:
    from rich.table import Table

    from .montecarlo import distribution as mc_stats

    t = Table(title=f"Monte Carlo: {result.spec.runs} varied flights per mode/axis (seed {result.spec.seed}) "
                    f"+ nominal", title_justify="left")
    for col in ("mode/axis", "verdict", "pass", "overshoot % p50/p95/max", "rise s p50/p95/max",
                "settling s p50/p95 (never)", "|sse| rad p95", "worst flight"):
        t.add_column(col, justify="left" if col in ("mode/axis", "verdict", "worst flight") else "right")
    import numpy as np

    for a in result.axes:
        stats = {k: mc_stats(a.values(k)) for k in ("overshoot_pct", "rise_time", "settling_time")}

        def q(metric: str, *ps: str) -> str:
            return "/".join(number(stats[metric].get(p), ".2f", inf="never") for p in ps)

        sse = np.abs(a.values("steady_state_error"))
        sse95 = float(np.quantile(sse[np.isfinite(sse)], 0.95)) if np.isfinite(sse).any() else None
        st = stats["settling_time"]
        w = a.worst
        why = result.limits.failures(w)
        t.add_row(a.label, "pass" if a.passed else "FAIL", f"{100 * a.pass_rate:.0f} %",
                  q("overshoot_pct", "p50", "p95", "p100"), q("rise_time", "p50", "p95", "p100"),
                  f"{q('settling_time', 'p50', 'p95')} ({st['never']})", number(sse95, ".3f"),
                  f"#{w.variation.index}: " + ("; ".join(why) if why else "within the limits"),
                  style=None if a.passed else "bold")
    return t


def run(args: argparse.Namespace) -> int:
    from rich.markup import escape

    from kernel import gainsfile

    from . import montecarlo as mc
    from .cluster import Cluster

    out, err = consoles()
    gains = gainsfile.load(args.gains)
    spec = mc.CampaignSpec(runs=args.runs, seed=args.seed, variations=parse_vary(args.vary),
                           amplitude=args.amplitude, modes=split_list(args.modes) or None,
                           axes=split_list(args.axes) or None, sensors=args.sensors)
    limits = mc.PassLimits.parse(args.limit)
    cspec = cluster_spec(args)
    flights = spec.flights(gains)
    folder = args.out or args.gains.with_name(args.gains.name.removesuffix(".toml") + ".montecarlo")
    total = len(flights) * (spec.runs + 1)
    err.print(f"montecarlo: {', '.join(f.label for f in flights)}: {spec.runs} varied flights each + nominal "
              f"= {total} flights (seed {spec.seed})")
    t0 = time.monotonic()
    with Cluster(cspec) as cluster:
        err.print(f"  on {cluster.describe()} (up in {time.monotonic() - t0:.1f} s)", style="dim")
        with progress_display(err, total, disable=args.quiet or args.verbose or not err.is_terminal) as prog:
            tick = Ticker(prog, total, args.verbose, err)
            result = mc.run_campaign(gains, spec, cluster, limits=limits, progress=tick)
    folder.mkdir(parents=True, exist_ok=True)
    result.write(folder / "montecarlo.json")
    out.print(summary_table(result))
    for a in result.axes:
        w = a.worst
        out.print(f"  {a.label} worst: flight #{w.variation.index} (seed {w.variation.seed}): "
                  f"{escape(w.variation.describe())}", highlight=False)
    r = result.run
    out.print(f"{r['flights']} flights ({r['sim_s']:.0f} s simulated) in {r['wall_s']:.1f} s on {r['workers']} "
              f"worker(s): {r['flights_per_s']:.1f} flights/s; {r['retried']} flight(s) retried "
              f"({r['timeouts']} after a timeout)")
    if not args.no_figures:
        from .montecarlo_plots import figures

        for path in figures({"gains": result.to_json()}, folder / "figures"):
            err.print(f"figure: {escape(str(path))}", style="dim")
    out.print(f"results: {escape(str(folder / 'montecarlo.json'))}; "
              f"{'every mode/axis passes' if result.passed else 'FAILS its limits'}")
    return 0 if result.passed else 1

