"""``qpsil autotune``'s stages in the batch SIL, on Dask:

* **refine** (after tune): the model-only gains (``gains.toml``) refined by
  DE scored in batch-SIL flights (:mod:`qpsil.refine`) ->
  ``refined.toml``, ``refine.json``;
* **montecarlo** (after validate): both gain sets flown over the same
  campaign of drawn variations (:mod:`qpsil.montecarlo`) ->
  ``montecarlo/model-only.json``, ``montecarlo/refined.json`` and a figure
  per mode/axis with both (``figures/montecarlo/``).

One cluster (``--cluster``, ``--workers``) serves both stages and is
closed when the run ends (:func:`close`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .autotune import Autotune

#: Code the stages run (a change of any re-runs them).
MODULES = ("autotune_scale.py", "batchsil.py", "variations.py", "cluster.py", "refine.py", "montecarlo.py",
           "montecarlo_plots.py")


def cluster(job: "Autotune") -> Any:
    """The run's cluster, started on first use."""
    from .cluster import Cluster, ClusterSpec

    c = getattr(job, "_cluster", None)
    if c is None:
        c = Cluster(ClusterSpec(address=job.opts.cluster, workers=job.opts.workers))
        c.start()
        job._cluster = c  # type: ignore[attr-defined]
    return c


def close(job: "Autotune") -> None:
    c = getattr(job, "_cluster", None)
    if c is not None:
        c.close()
        job._cluster = None  # type: ignore[attr-defined]


def refined_path(job: "Autotune") -> Path:
    return job.out / "refined.toml"


def montecarlo_dir(job: "Autotune") -> Path:
    return job.out / "montecarlo"


def refine_settings(job: "Autotune") -> Any:
    """A lighter search than ``qpsil tune --refine-in-sil``'s default (6 x
    (2 + 1) candidates, nominal + 1 variation each): the default run stays
    within its time budget (docs/scale.md gives both costs)."""
    from .refine import RefineSettings

    return RefineSettings(population=6, generations=2, variations=1, seed=job.opts.seed, sensors=job.opts.sensors)


def refine_stage(job: "Autotune") -> tuple[str, dict[str, Any]]:
    from kernel import gainsfile

    from .refine import refine

    o = job.opts
    gains = gainsfile.load(job.gains)

    def progress(label: str, gen: int, gens: int, best: float) -> None:
        n = len(o.modes) * len(o.axes)
        done = [a for a in ("quad", "transition", "fw") if a in o.modes].index(label.split("/")[0]) * len(o.axes) \
            + o.axes.index(label.split("/")[1]) + gen / max(gens, 1)
        job._p("refine", done, n, f"{label} generation {gen}/{gens}" + (f", flown cost {best:.3f}" if best == best else ""))

    if not o.refine:
        refined_path(job).unlink(missing_ok=True)
        (job.out / "refine.json").unlink(missing_ok=True)
        return "off (--no-refine)", {}
    result = refine(gains, cluster(job), refine_settings(job), modes=o.modes, axes=o.axes, progress=progress)
    result.write(refined_path(job), job.out / "refine.json", job.gains.name)
    better = sum(1 for a in result.axes if a.cost(a.refined_flights) < a.cost(a.model_flights) - 1e-12)
    parts = ", ".join(f"{a.label} {a.cost(a.model_flights):.2f}->{a.cost(a.refined_flights):.2f}" for a in result.axes)
    r = result.run
    return (f"flown cost model->refined: {parts}; {better}/{len(result.axes)} improved; {r['flights']} flights "
            f"on {r['workers']} worker(s), {r['retried']} retried", {"flights": r["flights"], "retried": r["retried"]})


def montecarlo_stage(job: "Autotune") -> tuple[str, dict[str, Any]]:
    from kernel import gainsfile

    from . import montecarlo as mc
    from .montecarlo_plots import figures

    o = job.opts
    folder = montecarlo_dir(job)
    folder.mkdir(parents=True, exist_ok=True)
    sets = {"model-only": job.gains}
    if o.refine and refined_path(job).exists():
        sets["refined"] = refined_path(job)
    for stale in folder.glob("*.json"):
        if stale.stem not in sets:
            stale.unlink()
    if o.montecarlo_runs == 0:
        for f in folder.glob("*.json"):
            f.unlink()
        return "off (--montecarlo-runs 0)", {}
    spec = mc.CampaignSpec(runs=o.montecarlo_runs, seed=o.seed, modes=o.modes, axes=o.axes, sensors=o.sensors)
    c = cluster(job)
    data: dict[str, Any] = {}
    summary = []
    total = sum(len(spec.flights(gainsfile.load(p))) * (spec.runs + 1) for p in sets.values())
    done0 = 0
    for name, path in sets.items():
        def progress(done: int, n: int, base: int = done0) -> None:
            job._p("montecarlo", base + done, total, f"{name}: {base + done}/{total} flights")

        result = mc.run_campaign(gainsfile.load(path), spec, c, progress=progress)
        done0 += result.n_flights
        result.write(folder / f"{name}.json")
        data[name] = result.to_json()
        r = result.run
        summary.append(f"{name} {sum(a.passed for a in result.axes)}/{len(result.axes)} pass "
                       f"({r['flights']} flights, {r['wall_s']:.0f} s, {r['retried']} retried)")
    figures(data, job.out / "figures" / "montecarlo")
    return "; ".join(summary), {}


def stages(job: "Autotune", common: dict[str, Any], code: Any) -> dict[str, Any]:
    """The two stages (name -> Stage), for :meth:`Autotune.stages`."""
    from .pipeline import Stage

    o = job.opts
    refine_inputs = {**common, "modes": o.modes, "axes": o.axes, "seed": o.seed, "refine": o.refine,
                     "settings": refine_settings(job).to_json(), "code": code("autotune.py", *MODULES)}
    mc_inputs = {**common, "modes": o.modes, "axes": o.axes, "seed": o.seed, "runs": o.montecarlo_runs,
                 "refine": o.refine, "code": code("autotune.py", *MODULES)}
    return {
        "refine": Stage("refine", lambda: (refine_inputs, [job.gains]), lambda: refine_stage(job),
                        lambda: [refined_path(job), job.out / "refine.json"] if o.refine else []),
        "montecarlo": Stage("montecarlo",
                            lambda: (mc_inputs, [job.gains] + ([refined_path(job)] if o.refine else [])),
                            lambda: montecarlo_stage(job),
                            lambda: [montecarlo_dir(job) / "model-only.json"] if o.montecarlo_runs else []),
    }


def report_files(job: "Autotune") -> list[Path]:
    """What the report reads of these stages (for its fingerprint)."""
    files = [job.out / "refine.json", *(montecarlo_dir(job) / f"{n}.json" for n in ("model-only", "refined"))]
    return [f for f in files if f.exists()]


def load_results(out: Path) -> dict[str, Any]:
    """The montecarlo stage's campaigns and the refine stage's record, for the report."""
    def read(p: Path) -> Any:
        try:
            return json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            return None

    mc = {name: d for name in ("model-only", "refined") if (d := read(out / "montecarlo" / f"{name}.json"))}
    return {"montecarlo": mc, "refine": read(out / "refine.json")}


__all__ = ["stages", "close", "refine_stage", "montecarlo_stage", "load_results"]
