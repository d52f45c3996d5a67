"""``qpsil validate GAINS.toml [--against manual|current|OTHER.toml]``: prove
tuned gains in flight.

Flies the paper's 0.2 rad roll and pitch steps in the SIL (JSBSim,
lockstep) in every mode the gains file holds, once with the baseline gains
and once with the tuned gains, each pushed to its autopilot over MAVLink
before the simulation is released (see :mod:`qpsil.validation`). Prints,
per mode, axis and metric, the baseline and tuned values, the improvement
in percent beside the paper's (58.5 % overshoot, 74.0 % rise time, 65.0 %
peak time), and the model's prediction for the tuned gains with its error
against the flight. Writes ``DIR/validation.json``, the figures
``DIR/step-roll.png`` and ``DIR/step-pitch.png`` (the paper's Figs. 17-18)
and both sessions (``DIR/baseline``, ``DIR/tuned``: MCAP logs, process logs).

Exit status: 0 flown and compared (whatever the comparison shows, unless
``--strict``); 1 with ``--strict`` when the tuned gains do not beat the
baseline on overshoot, rise and peak time everywhere; 2 bad input (one
line, nothing flown) or a failed flight.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from ._text import consoles, number, split_list
from .verbosity import Lines
from .verbosity import add_arguments as add_verbosity

UNITS = {"overshoot_pct": ("overshoot", "%", ".2f"), "rise_time": ("rise time", "s", ".3f"),
         "peak_time": ("peak time", "s", ".3f"), "settling_time": ("settling time", "s", ".3f"),
         "steady_state_error": ("steady-state error", "rad", ".4f")}


def register(p: argparse.ArgumentParser) -> None:
    p.add_argument("gains", type=Path, metavar="GAINS.toml", help="tuned gains (qpsil tune writes them)")
    p.add_argument("--against", default="manual", metavar="manual|current|OTHER.toml",
                   help="baseline: the paper's manual gains (default), the autopilot's current defaults, "
                        "or another gains file")
    p.add_argument("--out", type=Path, metavar="DIR", help="output folder (default logs/validate-<time>)")
    p.add_argument("--modes", action="append", metavar="MODES",
                   help="modes to fly, comma-separated (default: every mode in the gains file)")
    p.add_argument("--axes", action="append", metavar="AXES",
                   help="axes to fly, comma-separated roll,pitch (default: those in the gains file)")
    p.add_argument("--model", type=Path, metavar="MODEL",
                   help="model file for the predictions (default: the one the provenance names, "
                        "found beside the gains file)")
    p.add_argument("--no-predict", action="store_true", help="compare flights only, no model predictions")
    p.add_argument("--methods", metavar="LIST", default="",
                   help="fly the other methods' designs too, comma-separated: ziegler-nichols,arx,current "
                        "(their gains from --designs)")
    p.add_argument("--designs", type=Path, metavar="TUNE.json",
                   help="the tuning comparison with the methods' gains (default: GAINS.tune.json or tune.json "
                        "beside the gains file)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="session seed (default 0)")
    p.add_argument("--sensors", choices=("typical", "ideal"), default="typical",
                   help="a small autopilot's sensors with the estimator (default) or the truth")
    p.add_argument("--turbulence", choices=("none", "light", "moderate", "severe"), default="none",
                   help="MIL-F-8785C turbulence the steps are flown in (default none: calm air)")
    p.add_argument("--repeats", type=int, metavar="N",
                   help="fly each step N times and judge their mean (default: 1 in calm air, 3 in turbulence)")
    p.add_argument("--amplitude", type=float, default=0.2, metavar="RAD", help="step size (default 0.2 rad)")
    p.add_argument("--horizon", type=float, metavar="S",
                   help="metrics window after each step (default: the tuning step's duration, 3 s)")
    p.add_argument("--reanalyse", action="store_true",
                   help="fly nothing: analyse again the sessions an earlier validation left in --out DIR")
    p.add_argument("--sequential", action="store_true", help="fly the two sessions one after the other")
    p.add_argument("--strict", action="store_true",
                   help="exit 1 unless the tuned gains beat the baseline on overshoot, rise and peak time "
                        "in every mode and axis")
    p.add_argument("--autopilot", choices=("qpsil", "ardupilot"), default="qpsil",
                   help="who flies the steps: qpsil's autopilot (default) or ArduPlane SITL (stock gains against "
                        "the pushed ones, quad roll and pitch steps in QSTABILIZE; docs/ardupilot.md)")
    p.add_argument("--profile", choices=("qpsil", "ardupilot"), default=None,
                   help="how the gains are pushed (default: the autopilot's own: qpsil, or ardupilot)")
    p.add_argument("--ardupilot-bin", type=Path, metavar="PATH",
                   help="the arduplane SITL binary (default: $QPSIL_ARDUPILOT)")
    p.add_argument("--clamp", action="store_true",
                   help="with --autopilot ardupilot: clamp converted values to their documented ranges (and say "
                        "so) instead of refusing")
    p.add_argument("--signing-key", type=Path, metavar="FILE",
                   help="MAVLink 2 signing key for the sessions' ground links (docs/security.md)")
    add_verbosity(p, verbose="each flown step as a line, also when stderr is not a terminal")


def _fmt(x: float | None, fmt: str) -> str:
    return number(x, fmt, none="n/a")


def _time(x: float) -> str:
    return number(x, ".2f", none="never") + ("" if x is None or x == float("inf") else " s")


def _value(x: float | None, fmt: str) -> str:
    """A metric's value: a number, or "never" (a time not reached within the window)."""
    return number(x, fmt, none="never") if x is not None else "n/a"


def results_table(result: Any) -> Any:
    """mode, axis, metric, baseline, tuned, improvement, paper, predicted, prediction error."""
    from rich.table import Table

    from qpsil.comparison import PAPER_IMPROVEMENT_PCT

    where = "on ArduPilot SITL" if result.baseline_name == "stock" else "in the SIL"
    table = Table(title=f"{result.amplitude:g} rad steps {where}: {result.baseline_name} vs tuned",
                  title_justify="left")
    for col in ("mode", "axis", "metric", result.baseline_name, "tuned", "improvement", "paper",
                "predicted", "prediction error"):
        table.add_column(col, justify="left" if col in ("mode", "axis", "metric") else "right")
    for i, a in enumerate(result.axes):
        for j, metric in enumerate(UNITS):
            name, unit, fmt = UNITS[metric]
            b, t = a.baseline.metrics[metric], a.tuned.metrics[metric]
            imp = a.improvement_pct[metric]
            paper = PAPER_IMPROVEMENT_PCT.get(metric)
            pred = None if a.predicted_tuned is None else a.predicted_tuned.metrics[metric]
            err = a.prediction_error(metric)
            colour = {"better": "green", "worse": "red"}.get(a.verdicts[metric], "")
            imp_text = _fmt(imp, "+.1f") + (" %" if imp is not None else "")
            if colour and metric in UNITS:
                imp_text = f"[{colour}]{imp_text}[/{colour}]"
            if imp is None:
                imp_text = {"better": "[green]better[/green]", "worse": "[red]worse[/red]"}.get(
                    a.verdicts[metric], "equal")
            table.add_row(a.mode if j == 0 else "", a.axis if j == 0 else "", f"{name} ({unit})",
                          _value(b, fmt), _value(t, fmt), imp_text, "" if paper is None else f"{paper:.1f} %",
                          _value(pred, fmt), "" if pred is None else _fmt(err, "+" + fmt),
                          end_section=j == len(UNITS) - 1)
    return table


def summary_lines(result: Any) -> list[str]:
    from qpsil.comparison import COMPARED, PAPER_IMPROVEMENT_PCT, PAPER_NOTE

    n = len(result.axes)
    parts = []
    for m in COMPARED:
        v = result.mean_improvement(m)
        paper = PAPER_IMPROVEMENT_PCT.get(m)
        parts.append(f"{UNITS[m][0]} {_fmt(v, '+.1f')} % over {result.improvement_count(m)} of {n}"
                     + (f" (paper {paper:.1f} %)" if paper is not None else ""))
    lines = ["mean improvement (0 -> 0 and never left out): " + ", ".join(parts), f"(the paper's figures are not the same experiment: {PAPER_NOTE})"]
    wins = [a.label for a in result.axes if a.beats_baseline]
    lines.append(f"tuned beats {result.baseline_name} on every metric shown in {len(wins)} of {n}"
                 + (" (not: " + "; ".join(f"{a.label} {', '.join(UNITS[m][0] for m in a.losses)}"
                                          for a in result.axes if not a.beats_baseline) + ")"
                    if len(wins) < n else ""))
    for mf in getattr(result, "methods", ()):
        cells = []
        for label, st in mf.steps.items():
            if st is None:
                cells.append(f"{label} -")
            else:
                m = st.metrics
                cells.append(f"{label} {_value(m['overshoot_pct'], '.1f')} % / {_time(m['rise_time'])} / "
                             f"{_time(m['settling_time'])}")
        lines.append(f"{mf.method} flown (overshoot / rise / settling): " + "; ".join(cells))
    for a in result.axes:
        if a.predicted_tuned is not None:
            lines.append(f"  {a.label}: model vs flight (tuned) RMS {a.predicted_tuned.rms_error:.4f} rad, "
                         f"({result.baseline_name}) RMS {a.predicted_baseline.rms_error:.4f} rad")
        else:
            lines.append(f"  {a.label}: {a.prediction_note}")
    return lines


def run(args: argparse.Namespace) -> int:
    from rich.markup import escape
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from kernel import gainsfile
    from qpsil.validation import ValidationOptions, figures, validate

    out, err = consoles()
    options = ValidationOptions(modes=split_list(args.modes) or None, axes=split_list(args.axes) or None,
                                against=args.against, amplitude=args.amplitude, horizon_s=args.horizon,
                                seed=args.seed, parallel=not args.sequential, model=args.model,
                                predict=not args.no_predict, signing_key=args.signing_key, sensors=args.sensors,
                                methods=tuple(split_list(args.methods)), designs=args.designs,
                                turbulence=args.turbulence, repeats=args.repeats)
    tuned = gainsfile.load(args.gains)
    profile = args.profile or args.autopilot
    if profile != args.autopilot:
        from qpsil.comparison import ValidationError

        raise ValidationError(f"--profile {profile} with --autopilot {args.autopilot}: the gains are pushed to "
                              "the autopilot that flies them (give the same for both)")
    if args.reanalyse and args.out is None:
        from qpsil.comparison import ValidationError

        raise ValidationError("--reanalyse needs --out DIR (the folder of an earlier validation)")
    folder = args.out or Path("logs") / f"validate-{args.gains.stem}-{time.strftime('%Y%m%d-%H%M%S')}"

    if args.autopilot == "ardupilot":
        from qpsil import apvalidation

        planned = apvalidation.plan(tuned, options)
    else:
        from qpsil.validation import plan as make_plan

        planned = make_plan(tuned, options)  # every input checked before anything flies
    from kernel.files import out_dir

    out_dir(folder, what="--out", create=False)  # and the place it goes (made by the flights)
    err.print(f"validating {escape(str(args.gains))}: {', '.join(f'{m}/{a}' for m, a in planned.steps)} "
              f"against {escape(planned.baseline_name)} -> {escape(str(folder))}")
    progress = Progress(TextColumn("{task.description:<9}"), BarColumn(), MofNCompleteColumn(),
                        TextColumn("t = {task.fields[t]:>6.1f} s  {task.fields[step]}"), TimeElapsedColumn(),
                        console=err, disable=args.quiet or args.verbose)
    tasks = {name: progress.add_task(name, total=None, t=0.0, step="starting")
             for name in ("baseline", "tuned", *options.methods)}
    lines = Lines(args.verbose, every_s=10.0)

    def status(name: str, s: Any) -> None:
        lines(name, f"{s['label']} (step {s['step']}/{s['steps']}, t = {s['sim_time']:.1f} s)")
        progress.update(tasks[name], total=s["steps"], completed=max(0, s["step"] - 1), t=s["sim_time"],
                        step=s["label"])

    with progress:
        if args.autopilot == "ardupilot":
            result = apvalidation.validate(tuned, folder, options, ardupilot_bin=args.ardupilot_bin, clamp=args.clamp,
                                           status=status, reanalyse=args.reanalyse)
        else:
            result = validate(tuned, folder, options, status=status, reanalyse=args.reanalyse)
        for name in tasks:
            progress.update(tasks[name], completed=progress.tasks[tasks[name]].total or 0, step="done")
    out.print(results_table(result))
    for line in summary_lines(result):
        out.print(escape(line))
    for path in figures(result, folder):
        out.print(f"figure: {escape(str(path))}")
    out.print(f"summary: {escape(str(folder / 'validation.json'))}")
    for f in result.flights:
        out.print(f"{f.name} flight: {escape(str(f.log))} ({f.sim_time_s:.1f} s simulated in {f.wall_time_s:.1f} s)",
                  style="dim")
    if args.strict and not result.beats_baseline:
        return 1
    return 0
