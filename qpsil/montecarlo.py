"""Monte Carlo robustness of a gain set: every mode/axis's step flown in the
batch SIL over a campaign of drawn variations.

A campaign (:class:`CampaignSpec`) flies, for each mode/axis of a gains
file, the nominal step and ``runs`` steps in the worlds
:func:`qpsil.variations.draw` makes of ``(seed, flight index)`` (flight i
is the same world in every mode/axis), on a :class:`qpsil.cluster.Cluster`.
:func:`run_campaign` returns per mode/axis the distributions of overshoot,
rise, settling time and steady-state error, the envelope of the responses,
the worst flight (by the tuner's cost of its flown metrics) named with its
variation, and a pass/fail against :class:`PassLimits`. Results depend on
the gains, the spec and nothing else: the same seed gives the same numbers
on one worker or many (the run's timing and retries are kept apart, in
``run``).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from kernel import gainsfile
from kernel.errors import ConfigError
from kernel.files import write_text_atomic

from ._text import number
from .batchsil import HORIZON_S, MODES, Outcome, TestFlight, outcome, push_values, shared
from .cluster import Cluster
from .variations import SENSOR_SETS, Variation, VariationLimits, draw, nominal

#: The metrics a campaign reports, with their units.
METRICS = {"overshoot_pct": "%", "rise_time": "s", "settling_time": "s", "steady_state_error": "rad"}
_LIMIT_KEYS = {"overshoot": "overshoot_pct", "rise": "rise_time", "settling": "settling_time",
               "sse": "steady_state_error", "pass-rate": "pass_rate"}
QUANTILES = (0.0, 0.05, 0.5, 0.95, 1.0)
#: The axes a campaign flies steps on (the validation's: qpsil.comparison reads roll and pitch steps).
STEP_AXES = ("roll", "pitch")


@dataclass(frozen=True)
class PassLimits:
    """What a flight must meet to pass: overshoot at most ``overshoot_pct``
    %, 10-90 % rise within ``rise_time`` s, 2 % settling within
    ``settling_time`` s (inf: not checked), ``|steady_state_error|`` at most
    that (rad); a mode/axis passes when at least ``pass_rate`` of its varied
    flights and its nominal flight pass."""

    overshoot_pct: float = 30.0
    rise_time: float = 1.0
    settling_time: float = math.inf
    steady_state_error: float = 0.03
    pass_rate: float = 0.95

    def __post_init__(self) -> None:
        for name in ("overshoot_pct", "rise_time", "settling_time", "steady_state_error"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v) or v <= 0:
                raise ConfigError(f"--limit {name}: must be a number > 0, got {v!r}")
            object.__setattr__(self, name, float(v))
        if not (isinstance(self.pass_rate, (int, float)) and 0.0 < self.pass_rate <= 1.0):
            raise ConfigError(f"--limit pass-rate: must be in (0, 1], got {self.pass_rate!r}")

    @classmethod
    def parse(cls, text: str | Sequence[str] | None) -> "PassLimits":
        """``overshoot=20,rise=0.8,settling=2.5,sse=0.02,pass-rate=0.9`` (any subset)."""
        kw: dict[str, float] = {}
        parts = [text] if isinstance(text, str) else list(text or ())
        for item in (p.strip() for chunk in parts for p in chunk.split(",")):
            if not item:
                continue
            key, sep, value = item.partition("=")
            name = _LIMIT_KEYS.get(key.strip())
            if not sep or name is None:
                raise ConfigError(f"--limit {item!r}: expected NAME=VALUE with NAME one of "
                                  f"{', '.join(_LIMIT_KEYS)}")
            try:
                kw[name] = float(value)
            except ValueError:
                raise ConfigError(f"--limit {item!r}: {value!r} is not a number") from None
        return cls(**kw)

    def failures(self, o: Outcome) -> list[str]:
        """Why one flight fails (empty: it passes)."""
        if not o.ok:
            return [o.reason or "not flown"]
        m = o.metrics
        out = []
        if m["overshoot_pct"] > self.overshoot_pct:
            out.append(f"overshoot {m['overshoot_pct']:.1f} % > {self.overshoot_pct:g}")
        if m["rise_time"] > self.rise_time:
            out.append(f"rise {number(m['rise_time'], '.2f', inf='never')} s > {self.rise_time:g}"
                       if math.isfinite(m["rise_time"]) else "never reached 90 %")
        if m["settling_time"] > self.settling_time:
            out.append(f"settling {m['settling_time']:.2f} s > {self.settling_time:g}"
                       if math.isfinite(m["settling_time"]) else "never settled within 2 %")
        if abs(m["steady_state_error"]) > self.steady_state_error:
            out.append(f"steady error {abs(m['steady_state_error']):.3f} rad > {self.steady_state_error:g}")
        return out

    def margin(self, o: Outcome) -> float:
        """How close a flight comes to the limits: the largest of each
        metric over its limit (1 = on a limit, above 1 fails; inf for a
        flight that did not fly its step or never reached 90 % or the band)."""
        if not o.ok:
            return math.inf
        m = o.metrics
        r = [m["overshoot_pct"] / self.overshoot_pct, m["rise_time"] / self.rise_time,
             abs(m["steady_state_error"]) / self.steady_state_error]
        if math.isfinite(self.settling_time):
            r.append(m["settling_time"] / self.settling_time)
        return max(r)

    def to_json(self) -> dict[str, Any]:
        return {k: (None if math.isinf(v) else v) for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class CampaignSpec:
    """What a campaign flies (validated once): ``runs`` varied flights per
    mode/axis drawn from ``seed`` within ``variations``; the step's
    ``amplitude`` (rad), ``horizon_s`` and ``settle_s``; the mode/axes
    (default: every roll and pitch entry of the gains file); ``sensors``
    the nominal flight's (a session's ``typical`` set by default, or
    ``ideal``; the varied flights draw theirs within ``variations``)."""

    runs: int = 100
    seed: int = 0
    variations: VariationLimits = field(default_factory=VariationLimits)
    amplitude: float = 0.2
    horizon_s: float = HORIZON_S
    settle_s: float = 1.0
    modes: tuple[str, ...] | None = None
    axes: tuple[str, ...] | None = None
    sensors: str = "typical"

    def __post_init__(self) -> None:
        if self.sensors not in SENSOR_SETS:
            raise ConfigError(f"--sensors must be one of {', '.join(SENSOR_SETS)}, got {self.sensors!r}")
        if isinstance(self.runs, bool) or not isinstance(self.runs, int) or not 1 <= self.runs <= 1_000_000:
            raise ConfigError(f"--runs must be an integer 1..1000000, got {self.runs!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"--seed must be an integer >= 0, got {self.seed!r}")
        for name, allowed in (("modes", MODES), ("axes", STEP_AXES)):
            v = getattr(self, name)
            if v is not None:
                bad = [x for x in v if x not in allowed]
                if bad or not v:
                    raise ConfigError(f"--{name}: {bad[0] if bad else 'nothing'!r} is not one of "
                                      f"{', '.join(allowed)}")
        TestFlight("quad", "roll", amplitude=self.amplitude, horizon_s=self.horizon_s, settle_s=self.settle_s)

    def flights(self, gains: gainsfile.GainsFile) -> list[TestFlight]:
        """One test flight per selected mode/axis of ``gains`` (MODES order)."""
        have = gains.by_key()
        where = gains.path or "gains"
        picked = []
        for mode in MODES:
            for axis in STEP_AXES:
                if (mode, axis) not in have:
                    continue
                if (self.modes and mode not in self.modes) or (self.axes and axis not in self.axes):
                    continue
                e = have[(mode, axis)]
                picked.append(TestFlight(mode, axis, amplitude=self.amplitude, horizon_s=self.horizon_s,
                                         settle_s=self.settle_s,
                                         airspeed_mps=e.airspeed_mps if mode != "quad" else None))
        if not picked:
            raise ConfigError(f"{where}: no gains for {', '.join(self.modes or MODES)} / "
                              f"{', '.join(self.axes or STEP_AXES)} (the file has "
                              f"{', '.join(g.label for g in gains.gains) or 'none'})")
        return picked

    def to_json(self) -> dict[str, Any]:
        return {"runs": self.runs, "seed": self.seed, "variations": self.variations.to_json(),
                "amplitude": self.amplitude, "horizon_s": self.horizon_s, "settle_s": self.settle_s,
                "modes": list(self.modes) if self.modes else None, "axes": list(self.axes) if self.axes else None,
                "sensors": self.sensors}


@dataclass(frozen=True)
class FlightTask:
    """One flight of a campaign, all a worker needs: the flight, the
    parameter values pushed (float32), the world."""

    flight: TestFlight
    params: Mapping[str, float]
    variation: Variation


def fly_task(task: FlightTask) -> Outcome:
    """Fly one campaign flight on this worker's batch SIL (a Dask task)."""
    rec = shared().fly(task.flight, variation=task.variation, params=task.params)
    return outcome(rec)


def tasks(spec: CampaignSpec, gains: gainsfile.GainsFile) -> list[FlightTask]:
    """Every flight of the campaign, in result order: per mode/axis the
    nominal flight, then flights 0..runs-1."""
    values = push_values(gains)
    worlds = [nominal(spec.seed, spec.sensors)] + [draw(spec.seed, i, spec.variations) for i in range(spec.runs)]
    return [FlightTask(f, values, v) for f in spec.flights(gains) for v in worlds]


# -- results ------------------------------------------------------------------------------


def distribution(values: np.ndarray) -> dict[str, Any]:
    """Quantiles (p0, p5, p50, p95, p100: empirical, a sample of the
    values, inf where that many flights never reached it) of all the
    values, the mean of the finite ones, and how many were never reached."""
    v = np.asarray(values, dtype=float)
    finite = v[np.isfinite(v)]
    q = {f"p{round(100 * p)}": float(np.quantile(v, p, method="inverted_cdf")) for p in QUANTILES} if v.size else {}
    return {"mean": float(finite.mean()) if finite.size else None, **q, "never": int(v.size - finite.size)}


@dataclass(frozen=True, eq=False)
class AxisResult:
    """One mode/axis of a campaign: the nominal flight and the varied ones (in index order)."""

    mode: str
    axis: str
    nominal: Outcome
    flights: tuple[Outcome, ...]
    limits: PassLimits

    @property
    def label(self) -> str:
        return f"{self.mode}/{self.axis}"

    def values(self, metric: str) -> np.ndarray:
        """The metric over the varied flights that flew (inf where never reached)."""
        return np.array([o.metrics[metric] for o in self.flights if o.ok], dtype=float)

    @property
    def failed(self) -> list[tuple[Outcome, list[str]]]:
        return [(o, why) for o in self.flights if (why := self.limits.failures(o))]

    @property
    def pass_rate(self) -> float:
        return 1.0 - len(self.failed) / len(self.flights)

    @property
    def passed(self) -> bool:
        return not self.limits.failures(self.nominal) and self.pass_rate >= self.limits.pass_rate - 1e-12

    @property
    def worst(self) -> Outcome:
        """The varied flight nearest to or furthest past the limits
        (:meth:`PassLimits.margin`; first of equals)."""
        return max(self.flights, key=self.limits.margin)

    @property
    def oscillating(self) -> int:
        """Varied flights whose response still oscillated at the end of the
        horizon (the tuner's 'unstable' test: in turbulence, mostly gusts)."""
        return sum(1 for o in self.flights if o.ok and o.metrics.get("unstable"))

    def envelope(self) -> dict[str, list[float]]:
        """Quantiles of the responses over the horizon (rad), the nominal, t (s)."""
        ys = [o.y for o in self.flights if o.ok and len(o.y)]
        n = min((len(y) for y in ys), default=0)
        out: dict[str, list[float]] = {"t": [round(k * 0.01, 6) for k in range(n)]}
        if n:
            a = np.stack([np.asarray(y[:n], dtype=float) for y in ys])
            for p in QUANTILES:
                out[f"p{round(100 * p)}"] = np.quantile(a, p, axis=0).round(6).tolist()
        nom = self.nominal.y
        out["nominal"] = np.asarray(nom[:n] if n else nom, dtype=float).round(6).tolist()
        return out

    def to_json(self) -> dict[str, Any]:
        w = self.worst

        def flight(o: Outcome) -> dict[str, Any]:
            return {"index": o.variation.index, "seed": o.variation.seed, "ok": o.ok, "reason": o.reason,
                    "cost": round(o.cost, 9),
                    "metrics": {k: _num(o.metrics.get(k)) for k in METRICS} if o.ok else None}

        return {"mode": self.mode, "axis": self.axis, "passed": self.passed, "pass_rate": self.pass_rate,
                "nominal": flight(self.nominal),
                "stats": {k: {n: _num(x) if n != "never" else x for n, x in distribution(self.values(k)).items()}
                          for k in METRICS},
                "worst": {**flight(w), "margin": _num(self.limits.margin(w)), "variation": w.variation.to_json(),
                          "describe": w.variation.describe(), "failures": self.limits.failures(w)},
                "oscillating": self.oscillating,
                "failed": len(self.failed),
                "failures": [{"index": o.variation.index, "why": why} for o, why in self.failed[:20]],
                "envelope": self.envelope(),
                "flights": [flight(o) for o in self.flights]}


def _num(x: Any) -> float | None:
    if x is None:
        return None
    x = float(x)
    return round(x, 9) if math.isfinite(x) else None


@dataclass(frozen=True, eq=False)
class CampaignResult:
    """A whole campaign: ``axes`` (MODES order), the gains flown, the run (timing, workers, retries)."""

    spec: CampaignSpec
    limits: PassLimits
    gains: Mapping[str, float]
    axes: tuple[AxisResult, ...]
    run: Mapping[str, Any]

    @property
    def passed(self) -> bool:
        return all(a.passed for a in self.axes)

    @property
    def n_flights(self) -> int:
        return sum(1 + len(a.flights) for a in self.axes)

    def results_json(self) -> dict[str, Any]:
        """Everything that depends on the gains and the spec only (the numbers)."""
        return {"spec": self.spec.to_json(), "limits": self.limits.to_json(), "gains": dict(self.gains),
                "passed": self.passed, "axes": [a.to_json() for a in self.axes]}

    def to_json(self) -> dict[str, Any]:
        return {"format": "qpsil-montecarlo", "version": 1, **self.results_json(), "run": dict(self.run)}

    def write(self, path: Path) -> None:
        write_text_atomic(Path(path), json.dumps(self.to_json(), indent=1, allow_nan=False) + "\n")


def run_campaign(gains: gainsfile.GainsFile, spec: CampaignSpec, cluster: Cluster, *,
                 limits: PassLimits = PassLimits(),
                 progress: Callable[[int, int], None] | None = None) -> CampaignResult:
    """Fly the campaign on ``cluster`` (see the module doc)."""
    work = tasks(spec, gains)
    retried0, timeouts0 = cluster.retried, cluster.timeouts
    t0 = time.perf_counter()
    outs = cluster.map(fly_task, work, progress=progress)
    wall = time.perf_counter() - t0
    per = spec.runs + 1
    axes = []
    for i, f in enumerate(spec.flights(gains)):
        chunk = outs[i * per:(i + 1) * per]
        axes.append(AxisResult(f.mode, f.axis, chunk[0], tuple(chunk[1:]), limits))
    sim = sum(o.sim_s for o in outs)
    run = {"flights": len(outs), "wall_s": round(wall, 3), "sim_s": round(sim, 3),
           "flights_per_s": round(len(outs) / wall, 3) if wall > 0 else None,
           "flight_wall_s": round(sum(o.wall_s for o in outs), 3), "flight_cpu_s": round(sum(o.cpu_s for o in outs), 3),
           "workers": cluster.n_workers, "cluster": cluster.describe(),
           "retried": cluster.retried - retried0, "timeouts": cluster.timeouts - timeouts0}
    return CampaignResult(spec, limits, push_values(gains), tuple(axes), run)


def with_runs(spec: CampaignSpec, runs: int) -> CampaignSpec:
    return replace(spec, runs=runs)


__all__ = ["CampaignSpec", "CampaignResult", "AxisResult", "PassLimits", "FlightTask", "fly_task", "tasks",
           "run_campaign", "METRICS"]
