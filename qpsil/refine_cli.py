"""What ``qpsil tune --refine-in-sil`` and ``qpsil autotune``'s refine stage
print: the refinement flown with a progress display, and the model-only and
refined gains side by side as flown."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ._text import number
from .cmd_montecarlo import cluster_spec


def refine_table(refinement: Any) -> Any:
    """Model-only and refined gains side by side, as flown (rich Table)."""
    from rich.table import Table

    s = refinement.settings
    t = Table(title=f"refined in the SIL: nominal + {s.variations} smooth-air variation(s) per candidate, "
                    f"{s.population} x ({s.generations} + 1) candidates", title_justify="left")
    for col in ("mode/axis", "model kp/ki/kd", "refined kp/ki/kd", "flown cost", "overshoot % (nominal)",
                "rise s (nominal)", "peak s (nominal)"):
        t.add_column(col, justify="left" if col == "mode/axis" else "right")

    def pid(g: Any) -> str:
        return f"{g.kp:.3f}/{g.ki:.3f}/{g.kd:.3f}"

    for a in refinement.axes:
        m, r = a.model_flights[0], a.refined_flights[0]

        def pair(k: str, spec: str) -> str:
            return f"{number(m.metrics.get(k), spec)} -> {number(r.metrics.get(k), spec)}"

        t.add_row(a.label, pid(a.model), pid(a.refined),
                  f"{a.cost(a.model_flights):.3f} -> {a.cost(a.refined_flights):.3f}",
                  pair("overshoot_pct", ".1f"), pair("rise_time", ".3f"), pair("peak_time", ".3f"))
    return t


def run_refinement(gains_path: Path, args: argparse.Namespace, err: Any, *, modes: Any = None,
                   axes: Any = None) -> Any:
    """``--refine-in-sil`` of ``qpsil tune``: refine ``gains_path``'s gains,
    write ``GAINS.refined.toml`` and ``GAINS.refine.json`` beside it."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from kernel import gainsfile

    from .cluster import Cluster
    from .refine import RefineSettings, refine

    settings = RefineSettings(population=args.refine_population, generations=args.refine_generations,
                              variations=args.refine_variations, seed=args.seed,
                              sensors=args.refine_sensors)
    gains = gainsfile.load(gains_path)
    stem = gains_path.name.removesuffix(".toml")
    with Cluster(cluster_spec(args)) as cluster:
        err.print(f"refining in the SIL on {cluster.describe()}", style="dim")
        prog = Progress(TextColumn("  refine {task.description:<16}"), BarColumn(), MofNCompleteColumn(),
                        TextColumn("best {task.fields[best]}"), TimeElapsedColumn(), console=err,
                        disable=args.quiet or args.verbose or not err.is_terminal)
        tasks: dict[str, int] = {}

        def progress(label: str, gen: int, gens: int, best: float) -> None:
            if label not in tasks:
                tasks[label] = prog.add_task(label, total=gens + 1, best="-")
            prog.update(tasks[label], completed=gen + 1 if best == best else 0,
                        best="-" if best != best else f"{best:.4g}")
            if args.verbose and best == best:
                err.print(f"  refine {label}: generation {gen}/{gens}, best flown cost {best:.4g}", highlight=False)

        with prog:
            result = refine(gains, cluster, settings, modes=modes, axes=axes, progress=progress)
    out_gains = gains_path.with_name(stem + ".refined.toml")
    out_json = gains_path.with_name(stem + ".refine.json")
    result.write(out_gains, out_json, gains_path.name)
    return result, out_gains, out_json
