"""``qpsil autotune --autopilot ardupilot``: ArduPilot's own loops tuned on the
firmware (:mod:`qpsil.apautotune`), the options it adds to ``qpsil autotune``."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from .verbosity import Lines


def register(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("with --autopilot ardupilot")
    g.add_argument("--ardupilot-bin", type=Path, metavar="PATH",
                   help="the ArduPlane SITL binary (default: $QPSIL_ARDUPILOT)")
    g.add_argument("--compare", default="qautotune,quiktune", metavar="LIST",
                   help="ArduPilot's own tuners to fly beside qpsil's: qautotune,quiktune (default) or none")
    g.add_argument("--qautotune-aggr", type=float, default=None, metavar="X",
                   help="Q_AUTOTUNE_AGGR for QAUTOTUNE (default 0.1: with ArduPilot's 0.075 it fails on this "
                        "airframe, docs/ardupilot.md)")
    g.add_argument("--population", type=int, default=None, metavar="N", help="DE population (default 30)")
    g.add_argument("--generations", type=int, default=None, metavar="N", help="DE generations (default 60)")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from ._text import split_list
    from .apautotune import QAUTOTUNE_AGGR, ApAutotune, ApAutotuneOptions
    from .pipeline import StageRecord

    force: bool | tuple[str, ...] = False
    if args.force == "all":
        force = True
    elif args.force:
        force = split_list(args.force)
    compare = () if args.compare.strip().lower() in ("none", "") else split_list(args.compare)
    kw = {}
    if args.sweep_s is not None:
        kw["sweep_s"] = args.sweep_s
    for name in ("population", "generations"):
        if getattr(args, name) is not None:
            kw[name] = getattr(args, name)
    opts = ApAutotuneOptions(out_dir=args.out, modes=split_list(args.modes), axes=split_list(args.axes),
                             seed=args.seed, compare=compare, ardupilot_bin=args.ardupilot_bin,
                             qautotune_aggr=args.qautotune_aggr if args.qautotune_aggr is not None else QAUTOTUNE_AGGR,
                             force=force, refine=not args.no_refine, **kw)
    from sil.ardupilot.sitl import find_binary

    find_binary(opts.ardupilot_bin)  # one line saying how to get one, before anything flies
    console = Console(stderr=True, soft_wrap=True)
    if not args.quiet:
        console.print(f"qpsil autotune --autopilot ardupilot: modes {','.join(opts.modes)}, axes "
                      f"{','.join(opts.axes)}, seed {opts.seed}, compare {','.join(opts.compare) or 'none'} "
                      f"-> {opts.out_dir}")
    lines = Lines(args.verbose, every_s=5.0)

    def prog(stage: str, done: float, total: float, label: str) -> None:
        lines(stage, f"{label} ({done:g}/{total:g})")

    def done(rec: StageRecord) -> None:
        if args.quiet:
            return
        mark = "skipped" if rec.skipped else f"{rec.seconds:6.1f} s"
        note = " (inputs unchanged)" if rec.skipped else ""
        console.print(f"  [bold]{rec.name:<9}[/] {mark:>9}  {rec.summary}{note}", highlight=False)

    job = ApAutotune(opts, on_stage_done=done, progress=prog)
    t0 = time.perf_counter()
    job.run()
    console.print(f"done in {time.perf_counter() - t0:.1f} s: {opts.out_dir / 'report.html'}, "
                  f"{opts.out_dir / 'report.md'}")
    return 0
