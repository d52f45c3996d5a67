"""``qpsil sysid LOG.mcap... -o MODEL``: identify attitude models from session logs.

Reads the sweeps (training) and doublets (validation) of every log, fits
per mode and axis the RBF-NNARX model, the joint roll+pitch model, the
unified model across modes and the ARX baseline (:mod:`qpsil.sysid_report`),
and prints a table like the paper's Table 4 for every mode and axis: R2 and
RMSE (rad) one step ahead, in closed-loop simulation through the
autopilot's PID with the gains that flew, and in open-loop free run where
the mode's attitude dynamics are stable on their own (fixed wing; "n/a:
integrating" elsewhere), the persistence predictor's R2 beside them, the
training time and the prediction time per step, with the paper's figures
beside ours. Then the model the tuner should use for each mode and axis
(written into the model file), and every warning (a validation R2 below
0.9). Writes the model file and, with ``--figures DIR``, PNGs like the
paper's Figs. 14-16.

With ``--validate-on LOG`` every model is also scored on the tests of a
flight that was not used to fit it (:mod:`qpsil.heldout`), and that table
is printed (and written to ``--report``) first.

Exit status 0; 1 with ``--strict`` when there are warnings (a validation R2
below ``--warn-r2``); 2 with one line
for bad input (a log that cannot be read, a mode or axis missing, a test
too short, NaN samples, an input with no excitation).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Sequence

from ._text import consoles
from .verbosity import add_arguments as add_verbosity


def _split(values: Sequence[str] | None) -> tuple[str, ...] | None:
    if not values:
        return None
    out: list[str] = []
    for v in values:
        out += [x.strip().lower() for x in v.split(",") if x.strip()]
    return tuple(out)


def register(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="+", type=Path, metavar="LOG.mcap", help="session logs (qpsil run)")
    p.add_argument("-o", "--out", type=Path, required=True, metavar="MODEL", help="model file to write (JSON)")
    p.add_argument("--mode", action="append", metavar="quad|transition|fw",
                   help="flight mode to identify (repeatable or comma-separated; default: every mode "
                        "with a sweep and a doublet)")
    p.add_argument("--axis", action="append", metavar="roll|pitch",
                   help="axis to identify (repeatable or comma-separated; default: both)")
    p.add_argument("--neurons", type=int, default=5, metavar="N", help="Gaussian neurons (default 5, Table 3)")
    p.add_argument("--ny", type=int, metavar="N",
                   help="past outputs in the regressor (default: chosen among 2-3 by the training "
                        "closed-loop error; the joint model uses 2)")
    p.add_argument("--nu", type=int, metavar="N",
                   help="past inputs in the regressor (default: chosen among 1-2 likewise; joint 1)")
    p.add_argument("--seed", type=int, default=0, metavar="N",
                   help="training seed (k-means, sample order; default 0): same seed, same model")
    p.add_argument("--range", action="append", default=[], metavar="MODE:AXIS:T0:T1[:ROLE]", dest="ranges",
                   help="also use this stretch of the logs (simulation time, s) as training data, or as "
                        "validation data with ROLE validation (repeatable)")
    p.add_argument("--validate-on", type=Path, action="append", default=[], metavar="LOG.mcap",
                   dest="validate_on",
                   help="also score every model on the tests of this log, a flight not used to fit them "
                        "(another seed); its table comes first (repeatable)")
    p.add_argument("--prefilter", type=float, default=None, metavar="RAD_S",
                   help="high-pass corner of the training-data prefilter, rad/s (default 0.5; 0 = off)")
    p.add_argument("--figures", type=Path, metavar="DIR", help="write measured-against-predicted PNGs here")
    p.add_argument("--report", type=Path, metavar="MD", help="also write the table and notes as Markdown")
    p.add_argument("--no-joint", action="store_true", help="skip the joint roll+pitch models")
    p.add_argument("--no-unified", action="store_true", help="skip the unified (all-mode) models")
    p.add_argument("--warn-r2", type=float, default=0.9, metavar="R2",
                   help="warn of any validation R2 below this (default 0.9)")
    p.add_argument("--strict", action="store_true", help="exit 1 if there is any warning")
    add_verbosity(p, verbose="every fit as a line, also when stderr is not a terminal")


def options_from(args: argparse.Namespace) -> Any:
    """SysidOptions from the command line (SysidError, one line, if invalid)."""
    from qpsil.sysid_report import SysidOptions
    from sysid.prefilter import DEFAULT_HIGHPASS_RAD_S

    return SysidOptions(modes=_split(args.mode), axes=_split(args.axis), n_hidden=args.neurons,
                        ny=args.ny, nu=args.nu, seed=args.seed, joint=not args.no_joint,
                        unified=not args.no_unified, warn_r2=args.warn_r2,
                        prefilter_rad_s=DEFAULT_HIGHPASS_RAD_S if args.prefilter is None else args.prefilter)


def _table(report: Any) -> Any:
    from rich.table import Table

    from qpsil.sysid_report import TABLE_COLUMNS
    from qpsil.sysid_tables import table_rows

    t = Table(title="System identification on the validation doublets (paper: Table 4, one step ahead)",
              title_justify="left", show_lines=False, header_style="bold")
    short = {"one-step R2": "1-step R2", "one-step RMSE": "1-step RMSE", "closed-loop R2": "closed R2",
             "closed-loop RMSE": "closed RMSE", "free-run R2": "free-run R2", "free-run RMSE": "free RMSE",
             "persistence R2": "persist. R2", "predict/step": "predict", "paper RMSE": "paper RMSE",
             "paper time": "paper time"}
    for c in TABLE_COLUMNS:
        t.add_column(short.get(c, c), justify="left" if c in ("mode", "axis", "model") else "right",
                     no_wrap=c != "free-run R2")
    last_mode = None
    for r in table_rows(report):
        if r["mode"] and last_mode is not None:
            t.add_section()
        last_mode = r["mode"] or last_mode
        t.add_row(*(r[c] for c in TABLE_COLUMNS))
    return t


def _heldout_table(held: Any) -> Any:
    from rich.table import Table

    from qpsil.heldout import COLUMNS, table_rows

    logs = ", ".join(held.logs)
    t = Table(title=f"On a held-out flight ({logs}): not used to fit any model", title_justify="left",
              header_style="bold")
    for c in COLUMNS:
        t.add_column(c, justify="left" if c in ("mode", "axis", "model") else "right")
    last = None
    for r in table_rows(held):
        if r["mode"] and last is not None:
            t.add_section()
        last = r["mode"] or last
        t.add_row(*(r[c] for c in COLUMNS))
    return t


def run(args: argparse.Namespace) -> int:
    from rich.markup import escape

    from qpsil import sysid_report as sr
    from qpsil import sysid_tables as st
    from sysid.dataset import TimeRange

    console, err = consoles()
    options = options_from(args)
    ranges = [TimeRange.parse(r) for r in args.ranges]

    def progress(label: str, done: int, total: int) -> None:
        if args.verbose:
            print(f"  fitting {min(done + 1, total)}/{total}: {label}", file=sys.stderr, flush=True)
        elif not args.quiet and sys.stderr.isatty():
            end = "\n" if done == total else "\r"
            print(f"\rfitting {done + 1 if done < total else total}/{total}: {label:<28}", end=end,
                  file=sys.stderr, flush=True)

    # No extra meta without ranges: the same logs and options then give the
    # model file qpsil autotune's sysid stage writes, byte for byte.
    meta = {"ranges": [str(r) for r in ranges]} if ranges else None
    from kernel.files import out_dir, out_file

    out_file(args.out, what="-o")  # before any fitting: a bad place is a one-line error
    if args.figures is not None:
        out_dir(args.figures, what="--figures")
    report, path, figures = sr.run(args.logs, args.out, options, ranges=ranges, figures=args.figures,
                                   progress=progress, meta=meta)

    held = None
    if args.validate_on:
        from qpsil import heldout
        from qpsil.datasets import load_dataset

        held = heldout.score({m.key: m.model for m in report.models}, report.tune_models(),
                             load_dataset(args.validate_on, pre_s=heldout.PRE_S))
        console.print(_heldout_table(held))
    console.print(_table(report))
    console.print("[dim]R2 and RMSE (rad) on the validation doublets. closed: the recorded setpoint and "
                  "injected signal through the autopilot's PID with the gains that flew, around the model. "
                  f"free-run: the recorded input alone ({sr.INTEGRATING} where the attitude integrates the "
                  "command). persist.: y(t) = y(t-1). train: wall time of one fit (with the lag selection "
                  "in selection); predict: one regression vector per call. * = the model the tuner uses.[/]")
    info = st.informational_free_runs(report)
    if info:
        console.print("[dim]free-run R2 where it does not apply, for information: "
                      + escape("; ".join(info)) + "[/]")
    console.print("[bold]tuner models[/] (model file meta.tune_models):")
    for r in report.recommendations:
        console.print(f"  {r.mode}/{r.axis}: [bold]{escape(r.key)}[/]: {escape(r.reason)}")
    for n in (*report.notes, *report.dataset.skipped):
        console.print(f"[dim]note: {escape(n)}[/]")
    for w in report.warnings:
        err.print(f"[yellow]warning:[/] {escape(w)}")
    console.print(f"model file: {escape(str(path))} ({len(report.stored_keys)} models; logs "
                  + escape(", ".join(f"{k} {v[:12]}" for k, v in report.dataset.logs.items())) + ")")
    for f in figures:
        console.print(f"figure: {escape(str(f))}")
    if args.report is not None:
        text = st.markdown(report)
        if held is not None:
            from qpsil import heldout

            text = ("## On a held-out flight\n\n" + heldout.markdown(held) + "\n## On the training flight's "
                    "doublets\n\n" + text)
        try:
            args.report.write_text(text, encoding="utf-8")
        except OSError as exc:
            from sysid.errors import SysidError

            raise SysidError(f"{args.report}: cannot write the report: {exc.strerror or exc}") from None
        console.print(f"report: {escape(str(args.report))}")
    return 1 if args.strict and report.warnings else 0
