"""``qpsil autotune``: collect, identify, tune, push, validate, report."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from .verbosity import Lines
from .verbosity import add_arguments as add_verbosity


def register(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=Path("logs/autotune"), metavar="DIR",
                   help="where everything goes (default logs/autotune); a rerun resumes there")
    p.add_argument("--axes", default="roll,pitch", help="comma-separated: roll,pitch (default both)")
    p.add_argument("--modes", default="quad,transition,fw",
                   help="comma-separated: quad,transition,fw (default all three)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="seed of everything random (default 0)")
    p.add_argument("--sweep-s", type=float, default=None, metavar="S",
                   help="sweep record time (default: the autopilot's SID_T_REC, 60 s)")
    p.add_argument("--doublet-s", type=float, default=None, metavar="S",
                   help="doublet window (default: the autopilot's SID_DBL_WIN, 6 s)")
    p.add_argument("--turbulence", choices=("none", "light", "moderate"), default="light",
                   help="MIL-F-8785C turbulence of the collection and validation flights (default light)")
    p.add_argument("--sensors", choices=("typical", "ideal"), default="typical",
                   help="a small autopilot's sensors with the estimator (default) or the truth")
    p.add_argument("--heldout-seed", type=int, default=None, metavar="N",
                   help="seed of the held-out collection (default: --seed + 1)")
    p.add_argument("--no-heldout", action="store_true", help="skip the held-out collection")
    p.add_argument("--force", nargs="?", const="all", default=None, metavar="STAGES",
                   help="redo all stages, or the comma-separated ones "
                        "(collect,sysid,heldout,tune,refine,validate,montecarlo,report; on ArduPilot: "
                        "collect,heldout,sysid,tune,validate,compare,report)")
    p.add_argument("--no-refine", action="store_true",
                   help="skip the refine stage (DE scored by batch-SIL flights; on ArduPilot: backing a loop off "
                        "toward stock in probe flights where the model's set did not fly better)")
    p.add_argument("--montecarlo-runs", type=int, default=10, metavar="N",
                   help="varied flights per mode/axis and gain set in the montecarlo stage (default 10; 0 = off)")
    from .cmd_montecarlo import add_cluster_arguments

    add_cluster_arguments(p)
    p.add_argument("--autopilot", choices=("qpsil", "ardupilot"), default="qpsil",
                   help="whose loops to tune: qpsil's PID autopilot, or ArduPlane SITL's own (real firmware: "
                        "SystemID, physics-side sweeps, its cascade modelled, compared with QAUTOTUNE/QUIKTUNE)")
    from .cmd_apautotune import register as register_ardupilot

    register_ardupilot(p)
    add_verbosity(p, quiet="only the final line and errors",
                  verbose="each stage's progress as lines, also when stderr is not a terminal")
    p.add_argument("--signing-key", type=Path, metavar="FILE",
                   help="MAVLink 2 signing key of the sessions' ground links (docs/security.md)")


def run(args: argparse.Namespace) -> int:
    if args.autopilot == "ardupilot":
        from .cmd_apautotune import run as run_ardupilot

        return run_ardupilot(args)
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from ._text import split_list
    from .autotune import Autotune, AutotuneOptions
    from .pipeline import StageRecord

    force: bool | tuple[str, ...] = False
    if args.force == "all":
        force = True
    elif args.force:
        force = split_list(args.force)
    from kernel.files import out_dir

    out_dir(args.out, what="--out")
    opts = AutotuneOptions(out_dir=args.out, axes=split_list(args.axes), modes=split_list(args.modes),
                           seed=args.seed, sweep_s=args.sweep_s, doublet_s=args.doublet_s, force=force,
                           turbulence=args.turbulence, sensors=args.sensors, heldout=not args.no_heldout,
                           heldout_seed=args.heldout_seed, signing_key=args.signing_key,
                           refine=not args.no_refine, montecarlo_runs=args.montecarlo_runs, cluster=args.cluster,
                           workers=args.workers)
    from ._text import consoles

    console = consoles()[1]  # not a terminal: wide and unwrapped, whatever COLUMNS says
    console.print(f"qpsil autotune: modes {','.join(opts.modes)}, axes {','.join(opts.axes)}, seed {opts.seed}, "
                  f"{opts.turbulence} turbulence, {opts.sensors} sensors -> {opts.out_dir}")
    progress = Progress(TextColumn("  {task.description:<9}"), BarColumn(), TextColumn("{task.fields[label]}"),
                        TimeElapsedColumn(), console=console, transient=True,
                        disable=args.quiet or args.verbose or not console.is_terminal)
    lines = Lines(args.verbose, every_s=5.0)
    tasks: dict[str, int] = {}

    def start(name: str) -> None:
        tasks[name] = progress.add_task(name, total=1.0, label="")

    def prog(stage: str, done: float, total: float, label: str) -> None:
        if stage in tasks:
            progress.update(tasks[stage], completed=done, total=max(total, 1e-9), label=label)
        lines(stage, f"{label} ({done:g}/{total:g})")

    def done(rec: StageRecord) -> None:
        if rec.name in tasks:
            progress.remove_task(tasks.pop(rec.name))
        if args.quiet:
            return
        mark = "skipped" if rec.skipped else f"{rec.seconds:6.1f} s"
        note = " (inputs unchanged)" if rec.skipped else ""
        console.print(f"  [bold]{rec.name:<9}[/] {mark:>9}  {rec.summary}{note}", highlight=False)

    job = Autotune(opts, on_stage_start=start, on_stage_done=done, progress=prog)
    t0 = time.perf_counter()
    with progress:
        job.run()
    console.print(f"done in {time.perf_counter() - t0:.1f} s: {opts.out_dir / 'report.html'}, "
                  f"{opts.out_dir / 'report.md'}")
    return 0
