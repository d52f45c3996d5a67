"""What a tuning run found: each design's predicted step on the model, each
mode/axis's outcome, and the whole run with its provenance (the gains
file's ``[provenance]`` and ``tune.json``)."""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

from kernel import gainsfile
from kernel.files import write_text_atomic
from kernel.gains import Gains
from sysid.narx import layout_of, outside_ranges

from .bounds import Bounds
from .closedloop import CMD_SUFFIX, ClosedLoop, FlightLoad, PlantSet
from .cost import CostWeights, Robustness, StepObjective, StepTest
from .de import DEResult
from .errors import TunerError
from .margins import MarginSpec
from .stepfit import Calibration

if TYPE_CHECKING:
    from .tuning import TuneOptions

#: Modes whose gains file entries carry ``airspeed_mps`` (profiles that scale
#: gains with airspeed need it).
AIRSPEED_MODES = ("transition", "fw")
#: Metrics shown in tables and written to JSON, in this order.
REPORT_METRICS = ("overshoot_pct", "rise_time", "peak_time", "settling_time", "steady_state_error",
                  "itae", "effort", "saturation_time")


def _finite_or_none(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass(frozen=True, eq=False)
class Prediction:
    """A candidate's step on the model: cost, metrics (floats; ``inf`` =
    never reached), and the trajectory ``t`` s, ``y`` rad, ``u`` normalised.

    ``outside``: signal -> fraction of the step's samples outside the range
    the model was identified in (only the signals that leave it; empty if
    the model records no ranges). There the model extrapolates, and its
    prediction deserves less trust. ``scored``: the metrics the cost priced
    (the worst plant of the set for overshoot, settling and steady error);
    ``terms``: each weighted term of the cost; ``margins``: gain margin dB,
    phase margin deg and delay margin s on the worst plant of the set
    (empty without the margin constraint); ``shortfall`` how far short of
    the margins (0: kept, 1 or more: not stable).
    """

    gains: Gains
    cost: float
    metrics: Mapping[str, float]
    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    outside: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    scored: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    terms: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    margins: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    shortfall: float = 0.0

    @property
    def decides(self) -> str:
        """The cost term with the largest share."""
        return max(self.terms, key=lambda k: self.terms[k]) if self.terms else ""


def predict(loop: ClosedLoop, gains: Gains, test: StepTest = StepTest(),
            weights: CostWeights = CostWeights(), robustness: Robustness = Robustness(),
            margin: MarginSpec | None = None) -> Prediction:
    """The model's predicted step response of ``gains`` (metrics and
    trajectory on the model itself; the cost is the one DE minimised)."""
    ev = StepObjective(loop, test, weights, robustness, margin).evaluate(gains)
    m = ev.metrics.lane(0).as_dict()
    tr = ev.trajectory
    margins = {} if ev.margins is None else {
        "gain_db": float(ev.margins.gain_db[0]), "phase_deg": float(ev.margins.phase_deg[0]),
        "delay_s": float(ev.margins.delay_s[0]), "stable": float(ev.margins.stable[0])}
    return Prediction(gains, float(ev.costs[0]), MappingProxyType(m), tr.t.copy(),
                      tr.output(loop.tuned)[0].copy(), tr.command(loop.tuned)[0].copy(),
                      MappingProxyType(_outside(loop, tr)), MappingProxyType(ev.scored.lane(0).as_dict()),
                      MappingProxyType({k: float(v[0]) for k, v in ev.terms.items()}),
                      MappingProxyType(margins), float(ev.shortfall[0]))


def _outside(loop: ClosedLoop, tr: Any) -> dict[str, float]:
    """Fractions of the step outside the model's identified ranges (sysid.narx.outside_ranges)."""
    model = loop.model.model if isinstance(loop.model, PlantSet) else loop.model
    ranges = getattr(model, "ranges", None)
    if not ranges:
        return {}
    n = len(tr.t)
    u = np.empty((n, len(loop.input_names)))
    for i, name in enumerate(loop.input_names):
        if name in loop.exogenous_names:
            u[:, i] = loop.scheduling[name]
        else:
            u[:, i] = tr.command(name[:-len(CMD_SUFFIX)])[0]
    return outside_ranges(ranges, layout_of(model), tr.y[0], u)


# -- results -------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class MethodResult:
    """One tuning method on one mode/axis: its gains (None if the method
    does not apply, ``note`` says why) and their predicted step."""

    method: str
    gains: Gains | None
    note: str
    prediction: Prediction | None = None

    @property
    def cost(self) -> float:
        return self.prediction.cost if self.prediction else math.nan

    def metric(self, name: str) -> float:
        return float(self.prediction.metrics[name]) if self.prediction else math.nan

    def to_json(self) -> dict[str, Any]:
        p = self.prediction
        return {
            "method": self.method,
            "gains": None if self.gains is None else {"kp": self.gains.kp, "ki": self.gains.ki, "kd": self.gains.kd},
            "note": self.note,
            "cost": None if p is None else _finite_or_none(p.cost),
            "metrics": None if p is None else {k: _finite_or_none(p.metrics[k]) for k in REPORT_METRICS},
            "unstable": None if p is None else bool(p.metrics["unstable"]),
            "outside_identified_range": None if p is None else dict(p.outside),
            "scored": None if p is None else {k: _finite_or_none(p.scored[k]) for k in REPORT_METRICS
                                              if k in p.scored},
            "terms": None if p is None else {k: _finite_or_none(v) for k, v in p.terms.items()},
            "decides": None if p is None else p.decides,
            "margins": None if p is None or not p.margins else {
                k: (bool(v) if k == "stable" else _finite_or_none(v)) for k, v in p.margins.items()},
            "margin_shortfall": None if p is None else _finite_or_none(p.shortfall),
            "diverged": None if p is None else bool(p.metrics["diverged"]),
        }


@dataclass(frozen=True, eq=False)
class AxisTuning:
    """The frozen outcome for one mode/axis: the model used, every method
    on it, the DE run (its convergence history) and the tuned gains."""

    mode: str
    axis: str
    model_key: str
    model_kind: str
    model_scope: str
    model_reason: str
    arx_key: str | None
    dt: float
    damp: float
    damp_source: str
    airspeed_mps: float
    trim_cmd: float
    hold: Mapping[str, Gains]
    methods: tuple[MethodResult, ...]
    de: DEResult
    calibration: Calibration = Calibration()
    bounds: Bounds | None = None
    bound_notes: tuple[str, ...] = ()

    @property
    def label(self) -> str:
        return f"{self.mode}/{self.axis}"

    def method(self, name: str) -> MethodResult:
        for m in self.methods:
            if m.method == name:
                return m
        raise TunerError(f"{self.label}: no {name!r} result (have {', '.join(m.method for m in self.methods)})")

    @property
    def tuned(self) -> MethodResult:
        return self.method("de")

    def gains_entry(self) -> gainsfile.GainsEntry:
        g = self.tuned.gains
        assert g is not None
        return gainsfile.GainsEntry(self.mode, self.axis, g.with_damp(self.damp),
                                    self.airspeed_mps if self.mode in AIRSPEED_MODES else None)

    def to_json(self) -> dict[str, Any]:
        h = self.de.history
        return {
            "mode": self.mode, "axis": self.axis,
            "model": {"key": self.model_key, "kind": self.model_kind, "scope": self.model_scope,
                      "reason": self.model_reason, "arx_key": self.arx_key, "dt": self.dt},
            "damp": self.damp, "damp_source": self.damp_source, "airspeed_mps": self.airspeed_mps,
            "trim_cmd": self.trim_cmd,
            "calibration": calibration_json(self.calibration),
            "bounds": None if self.bounds is None else {
                "source": self.bounds.source, "kp": list(self.bounds.kp), "ki": list(self.bounds.ki),
                "kd": list(self.bounds.kd), "margin": None if self.bounds.spec is None else str(self.bounds.spec),
                "search_edge": list(self.bounds.search_edge), "text": str(self.bounds)},
            "on_bounds": list(self.bound_notes),
            "hold": {k: {"kp": g.kp, "ki": g.ki, "kd": g.kd} for k, g in self.hold.items()},
            "methods": [m.to_json() for m in self.methods],
            "de": {"evaluations": self.de.evaluations, "generations": self.de.generations,
                   "stopped_early": self.de.stopped_early, "message": self.de.message,
                   "best_cost": [float(x) for x in h.best_cost],
                   "median_cost": [float(x) for x in h.median_cost],
                   "best_gains": [[float(v) for v in row] for row in h.best_gains]},
        }


def calibration_json(cal: Calibration) -> dict[str, Any]:
    """A calibration as JSON (and the gains file's provenance reads it back
    with :func:`calibration_from`)."""
    return {"gain": cal.gain, "delay": cal.delay, "load_gain": cal.load.gain, "load_tau_s": cal.load.tau,
            "steps": cal.steps, "rms_before_rad": _finite_or_none(cal.rms_before),
            "rms_after_rad": _finite_or_none(cal.rms_after), "edges": list(cal.edges), "text": str(cal)}


def calibration_from(prov: Mapping[str, Any], mode: str, axis: str) -> Calibration:
    """The calibration a gains file's provenance records for ``mode``/``axis``
    (the identity if it records none)."""
    p = f"{mode}_{axis}_cal_"
    try:
        gain, delay = float(prov.get(p + "gain", 1.0)), int(prov.get(p + "delay", 0))
        load = FlightLoad(float(prov.get(p + "load_gain", 0.0)), float(prov.get(p + "load_tau_s", 1.0)))
        return Calibration(gain, delay, load, steps=int(prov.get(p + "steps", 0)))
    except (TypeError, ValueError, TunerError):
        raise TunerError(f"the gains file's provenance has an unreadable calibration for {mode}/{axis}") from None


def qpsil_version() -> str:
    try:
        return importlib_metadata.version("qpsil")
    except importlib_metadata.PackageNotFoundError:  # pragma: no cover - source tree without install
        from kernel import __version__

        return __version__


@dataclass(frozen=True, eq=False)
class TuningResult:
    """Every mode/axis tuned from one model file, and how."""

    model_path: Path
    model_sha256: str
    options: TuneOptions
    axes: tuple[AxisTuning, ...]
    version: str

    def axis(self, mode: str, axis: str) -> AxisTuning:
        for a in self.axes:
            if (a.mode, a.axis) == (mode, axis):
                return a
        raise TunerError(f"no tuning result for {mode}/{axis} (have {', '.join(a.label for a in self.axes)})")

    def gains_entries(self) -> tuple[gainsfile.GainsEntry, ...]:
        return tuple(a.gains_entry() for a in self.axes)

    def provenance(self, gains_dir: Path | None = None) -> dict[str, Any]:
        """Flat scalars for the gains file's [provenance] (deterministic: no clock).

        With ``gains_dir`` (the folder the gains file goes to), ``model_path``
        records where the model file is relative to it, so validation finds
        it; the hash says whether it is still the same model.
        """
        o = self.options
        de = o.de
        w = str(o.weights)
        prov: dict[str, Any] = {
            "tool": "qpsil tune",
            "qpsil_version": self.version,
            "model_file": self.model_path.name,
            "model_sha256": self.model_sha256,
            "seed": de.seed,
            "de_strategy": de.strategy,
            "de_population": de.population,
            "de_generations": de.generations,
            "de_mutation": de.mutation,
            "de_recombination": de.recombination,
            "de_init": de.init,
            "de_kp_bounds": [float(b) for b in de.kp_bounds],
            "de_ki_bounds": [float(b) for b in de.ki_bounds],
            "de_kd_bounds": [float(b) for b in de.kd_bounds],
            "bounds": o.bounds,
            "cost": "tuner.cost robust step cost",
            "cost_weights": w,
            "cost_robustness": str(o.robustness),
            "cost_margin": "none" if o.margin is None else str(o.margin),
            "step_amplitude_rad": o.test.amplitude,
            "step_duration_s": o.test.duration,
            "step_tail": o.test.tail,
            "hold": o.hold,
        }
        if gains_dir is not None:
            prov["model_path"] = Path(os.path.relpath(self.model_path.resolve(), Path(gains_dir).resolve())).as_posix()
        for a in self.axes:
            p = f"{a.mode}_{a.axis}"
            t = a.tuned
            prov[f"{p}_model"] = f"{a.model_key} ({a.model_kind}, {a.model_scope})"
            prov[f"{p}_cost"] = t.cost
            for name, short in (("overshoot_pct", "overshoot_pct"), ("rise_time", "rise_s"),
                                ("peak_time", "peak_s"), ("settling_time", "settling_s")):
                v = t.metric(name)
                prov[f"{p}_pred_{short}"] = v  # inf: never reached (TOML has inf)
            prov[f"{p}_damp_source"] = a.damp_source
            prov[f"{p}_trim_cmd"] = a.trim_cmd
            if a.bounds is not None:
                for g in ("kp", "ki", "kd"):
                    prov[f"{p}_{g}_bounds"] = [float(b) for b in a.bounds.of(g)]
            c = a.calibration
            if c.steps:
                prov.update({f"{p}_cal_gain": c.gain, f"{p}_cal_delay": c.delay, f"{p}_cal_load_gain": c.load.gain,
                             f"{p}_cal_load_tau_s": c.load.tau, f"{p}_cal_steps": c.steps})
        return prov

    def gains_toml(self, gains_dir: Path | None = None) -> str:
        """The gains file text (checked by parsing it back); ``gains_dir`` as for :meth:`provenance`."""
        text = gainsfile.dumps(self.gains_entries(), self.provenance(gains_dir))
        gainsfile.parse(tomllib.loads(text))
        return text

    def write_gains(self, path: str | os.PathLike[str]) -> Path:
        """Write the gains file atomically (:func:`write_atomic`)."""
        return write_atomic(Path(path), self.gains_toml(Path(path).parent))

    def to_json(self) -> dict[str, Any]:
        return {"format": "qpsil-tune", "version": 1, "model_file": str(self.model_path),
                "model_sha256": self.model_sha256, "qpsil_version": self.version,
                "provenance": {k: None if isinstance(v, float) and not math.isfinite(v) else v
                               for k, v in self.provenance().items()},  # JSON has no inf: null is "never"
                "results": [a.to_json() for a in self.axes]}


def write_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """:func:`kernel.files.write_text_atomic`, an OSError as a one-line TunerError."""
    try:
        return write_text_atomic(path, text)
    except OSError as exc:
        raise TunerError(f"{path}: cannot write: {exc.strerror or exc}") from None
