"""``qpsil tune MODEL -o GAINS.toml``: DE-tune attitude PID gains on an identified model.

For each mode/axis the model file covers (or those asked for with
``--mode``/``--axis``): differential evolution as the paper's Tables 5-6
(every setting can be overridden), with a progress bar per run; then a
comparison on the same model and cost of the paper's manual gains (Table
7), the autopilot's current defaults, Ziegler-Nichols from the model's
ultimate gain, the PX4-style ARX design and DE, with the model's predicted
overshoot, rise and settling time, steady error, margins and the cost term
that decides; which tuned gain sits on a bound and why. ``--steps LOG``
corrects each model by the held steps a flight log holds
(:mod:`tuner.stepfit`; ``qpsil autotune`` flies one per mode and axis).
The box DE searches comes from the plant's margins (``--bounds plant``,
default) or is the paper's (``--bounds paper``). Writes the gains file (with its
provenance), a JSON of the whole comparison (``--json``, default
``GAINS.tune.json`` beside it) and, with ``--plots DIR``, the convergence
history and the predicted steps as PNG.

Exit status 0, or 2 with one line for bad input (model file, bounds,
settings, a mode or axis the model does not cover).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from ._text import consoles, number, split_list
from .verbosity import add_arguments as add_verbosity


def _bounds(text: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        return float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LOW,HIGH (two numbers), got {text!r}") from None


def _airspeed(text: str) -> tuple[str, float]:
    mode, sep, value = text.partition("=")
    try:
        if not sep:
            raise ValueError
        return mode.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected MODE=M/S (e.g. fw=20), got {text!r}") from None


def register(p: argparse.ArgumentParser) -> None:
    p.add_argument("model", type=Path, metavar="MODEL", help="model file written by qpsil sysid")
    p.add_argument("-o", "--out", type=Path, required=True, metavar="GAINS.toml", help="gains file to write")
    p.add_argument("--axis", action="append", metavar="roll|pitch",
                   help="axis to tune (repeatable or comma-separated; default: every axis the model covers)")
    p.add_argument("--mode", action="append", metavar="quad|transition|fw",
                   help="flight mode to tune (repeatable or comma-separated; default: every mode covered)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="DE seed (default 0): same seed, same gains")
    de = p.add_argument_group("differential evolution (defaults: the paper's Tables 5-6)")
    de.add_argument("--population", "--popsize", type=int, metavar="N", help="individuals (default 20)")
    de.add_argument("--generations", type=int, metavar="N", help="generations after the first (default 50)")
    de.add_argument("--mutation", type=float, metavar="F", help="scale factor F (default 0.9)")
    de.add_argument("--recombination", type=float, metavar="CR", help="crossover probability (default 0.95)")
    de.add_argument("--strategy", metavar="NAME", help="scipy strategy (default rand1bin)")
    de.add_argument("--init", metavar="latinhypercube|uniform", help="initial population (default latinhypercube)")
    de.add_argument("--bounds", choices=("plant", "paper"), default="plant",
                    help="the box DE searches: the largest gains that keep the margins (plant, default) or the "
                         "paper's Table 6 (kp 0..5, ki and kd 0..1)")
    for g, default in (("kp", "0,5"), ("ki", "0,1"), ("kd", "0,1")):
        de.add_argument(f"--{g}-bounds", type=_bounds, metavar="LOW,HIGH",
                        help=f"{g} bounds (with --bounds paper default {default}; given, also kept with plant bounds)")
    de.add_argument("--margin", type=_bounds, metavar="GM_DB,PM_DEG",
                    help="margins every design keeps on the model, the set stable (default 6,45)")
    de.add_argument("--no-margin", action="store_true", help="no margin constraint (needs --bounds paper)")
    p.add_argument("--steps", type=Path, action="append", default=[], metavar="LOG.mcap",
                   help="correct each model by the held setpoint steps of this flight log (repeatable)")
    p.add_argument("--prefer", choices=("auto", "per-mode", "unified"), default="auto",
                   help="per-mode or unified model where the file has both (default: the file's marker, "
                        "else per-mode)")
    p.add_argument("--hold", choices=("manual", "current"), default="manual",
                   help="gains of the other axis of a joint roll+pitch model (default manual, Table 7)")
    p.add_argument("--airspeed", type=_airspeed, action="append", default=[], metavar="MODE=M/S",
                   help="operating airspeed of a mode for a unified model (defaults quad=0, "
                        "transition=11, fw=18)")
    p.add_argument("--compare", metavar="LIST", default="manual,current,ziegler-nichols,arx",
                   help="comparison methods besides DE (default manual,current,ziegler-nichols,arx; "
                        "'none' for DE only)")
    rb = p.add_argument_group("robustness of the cost (tuner/cost.py; defaults: +-20 % effectiveness, "
                              "+1 control period, a load of 0.1/rad of step over 0.5 s each way)")
    rb.add_argument("--nominal", action="store_true", help="score the identified model alone (no plant set, no load)")
    rb.add_argument("--robust-gain", type=float, metavar="X", help="effectiveness uncertainty x(1 +- X)")
    rb.add_argument("--robust-delay", type=int, metavar="N", help="extra control periods of delay on the fast corner")
    rb.add_argument("--robust-load", type=float, metavar="L", help="load disturbance, command per rad of step (0 = none)")
    p.add_argument("--plots", type=Path, metavar="DIR", help="write convergence and predicted-step PNGs here")
    p.add_argument("--json", type=Path, metavar="PATH",
                   help="comparison as JSON (default: GAINS.tune.json beside the gains file)")
    add_verbosity(p, verbose="DE progress as lines (every 10 generations), also when stderr is not a terminal")


def options_from(args: argparse.Namespace) -> Any:
    """TuneOptions from the command line (TunerError, one line, if invalid)."""
    from tuner.de import DESettings
    from tuner.margins import MarginSpec
    from tuner.tuning import TuneOptions

    de_kw: dict[str, Any] = {"seed": args.seed}
    for name in ("population", "generations", "mutation", "recombination", "strategy", "init"):
        if getattr(args, name) is not None:
            de_kw[name] = getattr(args, name)
    given = []
    for g in ("kp", "ki", "kd"):
        b = getattr(args, f"{g}_bounds")
        if b is not None:
            de_kw[f"{g}_bounds"] = b
            given.append(g)
    margin = None if args.no_margin else (MarginSpec(*args.margin) if args.margin else MarginSpec())
    compare = () if args.compare.strip() == "none" else split_list(args.compare)
    from tuner.cost import NOMINAL, Robustness

    if args.nominal:
        robustness = NOMINAL
    else:
        rb_kw = {k: v for k, v in (("gain", args.robust_gain), ("delay", args.robust_delay),
                                   ("load", args.robust_load)) if v is not None}
        robustness = Robustness(**rb_kw)
    return TuneOptions(de=DESettings(**de_kw), hold=args.hold, prefer=args.prefer,
                       airspeed=dict(args.airspeed), compare=compare, robustness=robustness,
                       margin=margin, bounds=args.bounds, given_bounds=tuple(given))


TERM_LABEL = {"overshoot": "overshoot", "rise_time": "rise", "settling_time": "settling",
              "steady_state_error": "steady error", "peak_time": "peak", "itae": "ITAE", "effort": "effort",
              "variation": "command variation", "saturation": "saturation"}


def cost_breakdown(p: Any) -> str:
    """``cost 0.82 = settling 0.35 (42 %) + rise 0.17 (21 %) + ...`` of a prediction."""
    total = sum(p.terms.values())
    if not total > 0:
        return f"cost {p.cost:.4g}"
    parts = [f"{TERM_LABEL.get(k, k)} {v:.3g} ({100 * v / total:.0f} %)"
             for k, v in sorted(p.terms.items(), key=lambda kv: -kv[1]) if v >= 0.005 * total]
    extra = "" if abs(p.cost - total) < 1e-9 * max(1.0, total) else \
        f"; ranked {p.cost:.4g} (margins short or unstable)"
    return f"cost {total:.4g} = " + " + ".join(parts) + extra


def comparison_table(a: Any, amplitude: float = 0.2) -> Any:
    """The methods of one mode/axis on its model (rich Table); ``amplitude``
    the step the predictions fly, rad."""
    from rich.markup import escape
    from rich.table import Table

    table = Table(title=f"{a.label}: {a.model_key} ({a.model_kind}, {a.model_scope}), "
                        f"damp {a.damp:g}" + (f", {a.airspeed_mps:g} m/s" if a.mode != "quad" else "")
                        + (f", trim command {a.trim_cmd:+.3f}" if abs(a.trim_cmd) >= 5e-4 else ""),
                  title_justify="left")
    for col in ("method", "kp", "ki", "kd", "cost", "decides", "overshoot %", "rise s", "settling s",
                "steady err %", "GM dB", "PM deg"):
        table.add_column(col, justify="left" if col in ("method", "decides") else "right")
    notes = [f"model: {a.calibration}"]
    if a.bounds is not None:
        notes.append(f"bounds: {a.bounds}")
    for m in a.methods:
        g = m.gains
        if g is None:
            table.add_row(m.method, *["-"] * 11, style="dim")
            notes.append(f"{m.method}: {m.note}")
            continue
        p = m.prediction
        flag = ""
        if p is not None and (p.metrics["diverged"] or p.metrics["unstable"]):
            flag = "!"
            notes.append(f"{m.method}: {'diverges' if p.metrics['diverged'] else 'unstable'} "
                         f"on the model (cost ranked below every stable candidate)")
        elif p is not None and p.shortfall > 0:
            flag = "*"
            notes.append(f"{m.method}: falls short of the margins (ranked below every design that keeps them)")
        sse = m.metric("steady_state_error")
        mg = p.margins if p is not None else {}
        table.add_row(m.method + flag, f"{g.kp:.4g}", f"{g.ki:.4g}", f"{g.kd:.4g}", number(m.cost, ".4g"),
                      TERM_LABEL.get(p.decides, p.decides) if p is not None else "-",
                      number(m.metric("overshoot_pct"), ".2f"), number(m.metric("rise_time"), ".3f", none="never"),
                      number(m.metric("settling_time"), ".3f", none="never"), number(100 * sse / abs(amplitude), "+.2f"),
                      number(mg.get("gain_db"), ".1f", none="inf"), number(mg.get("phase_deg"), ".0f"),
                      style="bold" if m.method == "de" else None)
        if m.method in ("ziegler-nichols", "arx"):
            notes.append(f"{m.method}: {m.note}")
        if m.method == "de" and p is not None:
            notes.append(f"de: {cost_breakdown(p)}")
            if p.outside:
                notes.append("de: the predicted step leaves the identified range of " + ", ".join(
                    f"{k} ({100 * v:.0f} % of samples)" for k, v in p.outside.items())
                    + ": the model extrapolates there")
    notes += [f"de: {n}" for n in a.bound_notes]
    table.caption = escape("\n".join(notes))
    table.caption_justify = "left"
    return table


def default_json_path(gains_path: Path) -> Path:
    name = gains_path.name
    stem = name[:-5] if name.endswith(".toml") else name
    return gains_path.with_name(stem + ".tune.json")


def write_plots(result: Any, folder: Path) -> list[Path]:
    """Convergence of every run and the predicted steps of each mode/axis."""
    from tuner import plots

    out = [plots.convergence(result.axes, folder / "de-convergence.png")]
    for a in result.axes:
        out.append(plots.predicted_steps(a, folder / f"predicted-{a.mode}-{a.axis}.png",
                                         result.options.test.amplitude))
    return out


def run(args: argparse.Namespace) -> int:
    from rich.markup import escape
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from tuner import tuning
    from tuner.errors import TunerError

    out, err = consoles()
    options = options_from(args)
    mf, digest = tuning.load_model_file(args.model)
    choices = tuning.select_models(mf, modes=split_list(args.mode) or None,
                                   axes=split_list(args.axis) or None, prefer=options.prefer)
    if not args.out.parent.exists():
        raise TunerError(f"{args.out}: the folder {args.out.parent} does not exist")
    from kernel.files import out_dir, out_file

    out_file(args.out, what="-o")  # before any tuning: a bad place is a one-line error
    if args.json:
        out_file(args.json, what="--json")
    if args.plots:
        out_dir(args.plots, what="--plots")
    held = {}
    if args.steps:
        from .comparison import held_steps

        held = held_steps(args.steps)
        err.print(f"held steps from {', '.join(escape(str(p)) for p in args.steps)}: "
                  + (", ".join(f"{k} ({len(v)})" for k, v in held.items()) or "none"), style="dim")
    err.print(f"tuning {len(choices)} mode/axis on {escape(str(args.model))} "
              f"(DE {options.de.strategy}, {options.de.population} x {options.de.generations}, seed {options.de.seed})")
    for c in choices:
        err.print(f"  {c.label}: {escape(c.key)} ({c.kind}); {escape(c.reason)}", style="dim")

    progress = Progress(TextColumn("{task.description:<16}"), BarColumn(), MofNCompleteColumn(),
                        TextColumn("best {task.fields[best]}"), TimeElapsedColumn(),
                        console=err, disable=args.quiet or args.verbose)
    tasks = {c.label: progress.add_task(c.label, total=options.de.generations + 1, best="-")
             for c in choices}

    def on_generation(label: str, gen: int, gens: int, best: float) -> None:
        progress.update(tasks[label], completed=gen + 1, best=f"{best:.4g}")
        if args.verbose and (gen % 10 == 0 or gen == gens):
            err.print(f"  {label}: generation {gen}/{gens}, best cost {best:.4g}", highlight=False)

    with progress:
        result = tuning.tune_choices(choices, args.model, digest, options, progress=on_generation, held=held)

    for a in result.axes:
        out.print(comparison_table(a, result.options.test.amplitude))
    result.write_gains(args.out)
    json_path = args.json or default_json_path(args.out)
    tuning.write_atomic(json_path, json.dumps(result.to_json(), indent=1, allow_nan=False) + "\n")
    if args.plots:
        for path in write_plots(result, args.plots):
            err.print(f"figure: {escape(str(path))}", style="dim")
    out.print(f"gains: {escape(str(args.out))} ({len(result.axes)} entries); comparison: {escape(str(json_path))}")
    for a in result.axes:
        g = a.tuned.gains
        out.print(f"  {a.label:<16} kp {g.kp:.4g}  ki {g.ki:.4g}  kd {g.kd:.4g}  cost {a.tuned.cost:.4g}")
    return 0
