"""SIL-in-the-loop refinement: differential evolution once more, started
from the model's gains and scored by flights in the batch SIL.

The identified model misses what it never saw (the sag after a hover step,
the surfaces' rate limit on a step's kick, fixed-wing peak times); here the
flown metrics decide. Per mode/axis of a gains file, :func:`refine` runs
``scipy.optimize.differential_evolution`` over (kp, ki, kd) in a box around
the model's result (each gain x(1 +- ``spread``), at least +-``spread`` x
a tenth of its DE bound, within the bounds DE tuned it in: the file's
per-mode/axis record, else the paper's), the model's gains among the
initial population; a candidate's cost is the mean, over the nominal flight
and ``variations`` drawn worlds in smooth air (:data:`SMOOTH`: wind, mass
and CG, actuator constants, no turbulence, whose gusts would swamp the
gains' effect on a single step), of the tuner's cost of the flown step
(:func:`qpsil.batchsil.flown_cost`, the weights DE scores the model with).
The other axes fly the file's gains. DE's ``workers`` is the cluster's map
(one task per candidate), so a generation's candidates fly in parallel;
same seed, same gains, on any number of workers. The model's gains are in
the initial population, so the refined cost is never above theirs.
"""

from __future__ import annotations

import inspect
import json
import math
import time
import zlib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from scipy.optimize import differential_evolution
from scipy.stats import qmc

from kernel import gainsfile
from kernel.errors import ConfigError
from kernel.files import write_text_atomic
from kernel.gains import Gains

from .batchsil import HORIZON_S, Outcome, TestFlight, gains_file, outcome, push_values, shared
from .cluster import Cluster
from .variations import SENSOR_SETS, Variation, VariationLimits, draw, nominal, with_sensors

#: The worlds candidates fly in besides the nominal one: the campaign's
#: limits without turbulence and with at most 3 m/s of wind (the sensors
#: are the refinement's own set, RefineSettings.sensors, in every world).
SMOOTH = replace(VariationLimits(), wind_mps=3.0, turbulence=("none",), sensor_noise=0.0, sensor_delay_s=0.0)
_BOUNDS = ((0.0, 5.0), (0.0, 1.0), (0.0, 1.0))  # kp, ki, kd: the tuner's (paper Table 6)
_RNG = "rng" if "rng" in inspect.signature(differential_evolution).parameters else "seed"
_QMC_RNG = "rng" if "rng" in inspect.signature(qmc.LatinHypercube).parameters else "seed"
_TERMS = ("kp", "ki", "kd")

ProgressFn = Callable[[str, int, int, float], None]  # label, generation, generations, best cost


@dataclass(frozen=True)
class RefineSettings:
    """How a refinement searches (validated once): ``population`` x
    (``generations`` + 1) candidates per mode/axis, each flown nominally and
    in ``variations`` worlds drawn from ``seed`` within ``worlds``;
    ``spread`` the relative half-width of the box around the model's gains;
    DE's ``mutation`` F and ``recombination`` CR; ``sensors`` the set every
    world flies (a session's ``typical`` sensors and the estimator by
    default, or ``ideal``), so the flown cost sees what validation sees."""

    population: int = 6
    generations: int = 3
    variations: int = 2
    spread: float = 0.4
    seed: int = 0
    mutation: float = 0.7
    recombination: float = 0.9
    worlds: VariationLimits = SMOOTH
    horizon_s: float = HORIZON_S
    settle_s: float = 1.0
    sensors: str = "typical"

    def __post_init__(self) -> None:
        if self.sensors not in SENSOR_SETS:
            raise ConfigError(f"refine sensors must be one of {', '.join(SENSOR_SETS)}, got {self.sensors!r}")
        for name, lo, hi in (("population", 5, 200), ("generations", 0, 200), ("variations", 0, 50), ("seed", 0, 2**32)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ConfigError(f"refine {name} must be an integer {lo}..{hi}, got {v!r}")
        for name, lo, hi in (("spread", 0.01, 2.0), ("mutation", 0.01, 2.0), ("recombination", 0.0, 1.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and lo <= v <= hi):
                raise ConfigError(f"refine {name} must be a number in {lo:g}..{hi:g}, got {v!r}")

    @property
    def flights_per_candidate(self) -> int:
        return 1 + self.variations

    def to_json(self) -> dict[str, Any]:
        return {"population": self.population, "generations": self.generations, "variations": self.variations,
                "spread": self.spread, "seed": self.seed, "mutation": self.mutation,
                "recombination": self.recombination, "worlds": self.worlds.to_json(),
                "horizon_s": self.horizon_s, "settle_s": self.settle_s, "sensors": self.sensors}


def tuning_bounds(gains: gainsfile.GainsFile, entry: gainsfile.GainsEntry
                  ) -> tuple[tuple[float, float], ...]:
    """(kp, ki, kd) bounds DE tuned ``entry`` in: the file's per-mode/axis
    record (``MODE_AXIS_TERM_bounds``: the plant's bounds, issue 14), else
    the paper's; never below 0 (the autopilot refuses a negative gain)."""
    prov = gains.provenance or {}
    out = []
    for term, default in zip(_TERMS, _BOUNDS):
        b = prov.get(f"{entry.mode}_{entry.axis}_{term}_bounds")
        try:
            lo, hi = (max(0.0, float(b[0])), float(b[1]))
        except (TypeError, ValueError, IndexError):
            lo, hi = default
        if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
            lo, hi = default
        out.append((lo, hi))
    return tuple(out)


def search_box(g: Gains, spread: float, bounds: Sequence[tuple[float, float]] = _BOUNDS) -> np.ndarray:
    """(3, 2) bounds around the model's gains, within ``bounds`` (see the module doc)."""
    out = []
    for value, (lo, hi) in zip((g.kp, g.ki, g.kd), bounds):
        value = min(max(value, lo), hi)  # a gain outside the bounds: searched from the nearest one
        half = spread * max(abs(value), 0.1 * (hi - lo))
        a, b = max(lo, value - half), min(hi, value + half)
        if b - a < 1e-9:  # a gain at a bound: open the box inwards
            a, b = (lo, min(hi, lo + half)) if value <= lo else (max(lo, hi - half), hi)
        out.append((a, b))
    return np.array(out)


class FlownObjective:
    """One candidate's cost: its mean flown cost over the worlds (picklable: a Dask task ships it)."""

    def __init__(self, flight: TestFlight, entry: gainsfile.GainsEntry, base: Mapping[str, float],
                 worlds: Sequence[Variation]) -> None:
        self.flight = flight
        self.entry = entry
        self.base = dict(base)
        self.worlds = tuple(worlds)

    def values(self, x: Sequence[float]) -> dict[str, float]:
        g = Gains(float(x[0]), float(x[1]), float(x[2]), self.entry.gains.damp)
        return {**self.base, **push_values({(self.entry.mode, self.entry.axis): g})}

    def outcomes(self, x: Sequence[float]) -> list[Outcome]:
        values = self.values(x)
        sim = shared(control_rate_hz=100.0)
        return [outcome(sim.fly(self.flight, variation=w, params=values)) for w in self.worlds]

    def __call__(self, x: np.ndarray) -> float:
        return float(np.mean([o.cost for o in self.outcomes(x)]))


def _outcomes_task(args: tuple[FlownObjective, tuple[float, ...]]) -> list[Outcome]:
    objective, x = args
    return objective.outcomes(x)


@dataclass(frozen=True, eq=False)
class AxisRefinement:
    """One mode/axis: the model's gains and the refined ones, each flown in the same worlds."""

    mode: str
    axis: str
    model: Gains
    refined: Gains
    box: np.ndarray
    model_flights: tuple[Outcome, ...]
    refined_flights: tuple[Outcome, ...]
    history: tuple[float, ...]  # best cost after each generation (0: the initial population)
    evaluations: int
    wall_s: float

    @property
    def label(self) -> str:
        return f"{self.mode}/{self.axis}"

    @staticmethod
    def cost(flights: Sequence[Outcome]) -> float:
        return float(np.mean([o.cost for o in flights]))

    def to_json(self) -> dict[str, Any]:
        def gains(g: Gains) -> dict[str, Any]:
            return {"kp": g.kp, "ki": g.ki, "kd": g.kd, "damp": g.damp}

        def flights(fs: Sequence[Outcome]) -> list[dict[str, Any]]:
            return [{"index": o.variation.index, "ok": o.ok, "reason": o.reason, "cost": round(o.cost, 9),
                     "metrics": {k: (round(v, 9) if math.isfinite(v) else None) for k, v in o.metrics.items()
                                 if k in ("overshoot_pct", "rise_time", "peak_time", "settling_time",
                                          "steady_state_error", "itae")}} for o in fs]

        return {"mode": self.mode, "axis": self.axis, "model": gains(self.model), "refined": gains(self.refined),
                "box": self.box.tolist(), "model_cost": round(self.cost(self.model_flights), 9),
                "refined_cost": round(self.cost(self.refined_flights), 9),
                "model_flights": flights(self.model_flights), "refined_flights": flights(self.refined_flights),
                "history": [round(h, 9) for h in self.history], "evaluations": self.evaluations,
                "wall_s": round(self.wall_s, 3)}


@dataclass(frozen=True, eq=False)
class Refinement:
    settings: RefineSettings
    axes: tuple[AxisRefinement, ...]
    source: gainsfile.GainsFile
    run: Mapping[str, Any]

    def gains_entries(self) -> list[gainsfile.GainsEntry]:
        refined = {(a.mode, a.axis): a.refined for a in self.axes}
        return [gainsfile.GainsEntry(e.mode, e.axis, refined.get(e.key, e.gains), e.airspeed_mps)
                for e in self.source.gains]

    def gains_toml(self, source_name: str) -> str:
        prov = {**{k: v for k, v in self.source.provenance.items()},
                "refined_in_sil": f"from {source_name}: DE in the batch SIL, {self.settings.population} x "
                                  f"({self.settings.generations} + 1) candidates, {self.settings.flights_per_candidate} "
                                  f"flights each, seed {self.settings.seed}"}
        return gainsfile.dumps(self.gains_entries(), prov, dict(self.source.params) or None)

    def to_json(self) -> dict[str, Any]:
        return {"format": "qpsil-refine", "version": 1, "settings": self.settings.to_json(),
                "axes": [a.to_json() for a in self.axes], "run": dict(self.run)}

    def write(self, gains_path: Path, json_path: Path, source_name: str) -> None:
        write_text_atomic(Path(gains_path), self.gains_toml(source_name))
        write_text_atomic(Path(json_path), json.dumps(self.to_json(), indent=1, allow_nan=False) + "\n")


def _flights(gains: gainsfile.GainsFile, settings: RefineSettings, modes: Sequence[str] | None,
             axes: Sequence[str] | None) -> list[tuple[gainsfile.GainsEntry, TestFlight]]:
    out = []
    for e in gains.gains:
        if e.axis not in ("roll", "pitch") or (modes and e.mode not in modes) or (axes and e.axis not in axes):
            continue
        out.append((e, TestFlight(e.mode, e.axis, horizon_s=settings.horizon_s, settle_s=settings.settle_s,
                                  airspeed_mps=e.airspeed_mps if e.mode != "quad" else None)))
    if not out:
        raise ConfigError(f"{gains.path or 'gains'}: no roll or pitch gains to refine"
                          + (f" for {', '.join(modes or ())} {', '.join(axes or ())}" if modes or axes else ""))
    return out


def refine(gains: gainsfile.GainsFile, cluster: Cluster, settings: RefineSettings = RefineSettings(), *,
           modes: Sequence[str] | None = None, axes: Sequence[str] | None = None,
           progress: ProgressFn | None = None) -> Refinement:
    """Refine every selected mode/axis of ``gains`` in the SIL (see the module doc)."""
    t_all = time.perf_counter()
    retried0 = cluster.retried
    base = push_values(gains_file(gains))
    worlds = [nominal(settings.seed, settings.sensors)] + [
        with_sensors(draw(settings.seed, i, settings.worlds), settings.sensors) for i in range(settings.variations)]
    results = []
    for entry, flight in _flights(gains, settings, modes, axes):
        t0 = time.perf_counter()
        objective = FlownObjective(flight, entry, base, worlds)
        box = search_box(entry.gains, settings.spread, tuning_bounds(gains, entry))
        ss = np.random.SeedSequence([settings.seed, zlib.crc32(entry.label.encode())]).spawn(2)
        unit = qmc.LatinHypercube(d=3, **{_QMC_RNG: np.random.default_rng(ss[0])}).random(settings.population)
        init = box[:, 0] + unit * (box[:, 1] - box[:, 0])
        x_model = np.clip([entry.gains.kp, entry.gains.ki, entry.gains.kd], box[:, 0], box[:, 1])
        init[0] = x_model
        history: list[float] = []
        evaluations = [0]

        def workers(func: Callable[[Any], Any], population: Any) -> list[Any]:
            cands = [np.asarray(x, dtype=float) for x in population]
            evaluations[0] += len(cands)
            return cluster.map(func, cands, chunk=1)

        def callback(intermediate_result: Any) -> bool:
            energies = np.asarray(intermediate_result.population_energies)
            if not history:
                history.append(float(np.min(energies)))  # generation 0, as DE scored it
            history.append(float(np.min(energies)))
            if progress is not None:
                progress(entry.label, int(intermediate_result.nit), settings.generations, history[-1])
            return False

        if progress is not None:
            progress(entry.label, 0, settings.generations, math.nan)
        if settings.generations > 0:
            res = differential_evolution(
                objective, box, strategy="rand1bin", maxiter=settings.generations, popsize=settings.population,
                init=init, mutation=settings.mutation, recombination=settings.recombination, tol=0.0, atol=0.0,
                polish=False, updating="deferred", workers=workers, callback=callback,
                **{_RNG: np.random.default_rng(ss[1])})
            x_best = np.asarray(res.x, dtype=float)
        else:
            x_best = x_model
        # both gain sets flown again in the same worlds, for the report (on the cluster)
        model_out, refined_out = cluster.map(_outcomes_task, [(objective, tuple(x_model)), (objective, tuple(x_best))],
                                             chunk=1)
        model_g = entry.gains
        refined_g = Gains(float(x_best[0]), float(x_best[1]), float(x_best[2]), entry.gains.damp)
        if AxisRefinement.cost(refined_out) > AxisRefinement.cost(model_out):  # only if DE's best was the model's
            refined_g, refined_out = model_g, model_out
        results.append(AxisRefinement(entry.mode, entry.axis, model_g, refined_g, box, tuple(model_out),
                                      tuple(refined_out), tuple(history), evaluations[0],
                                      time.perf_counter() - t0))
    wall = time.perf_counter() - t_all
    flights = sum(a.evaluations for a in results) * settings.flights_per_candidate
    run = {"wall_s": round(wall, 3), "flights": flights + 2 * len(results) * settings.flights_per_candidate,
           "workers": cluster.n_workers, "cluster": cluster.describe(), "retried": cluster.retried - retried0}
    return Refinement(settings, tuple(results), gains, run)


__all__ = ["RefineSettings", "Refinement", "AxisRefinement", "refine", "search_box", "tuning_bounds", "SMOOTH",
           "FlownObjective"]
