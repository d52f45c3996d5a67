"""Flown steps and what they say: the step tests of a validation's logs
(:func:`extract_steps`), their comparison per mode/axis (:func:`compare`),
and the model's predictions for the same gains (:class:`Predictor`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np

from autopilot.attitude import OUT_LIMIT
from kernel import gainsfile
from kernel.errors import QpsilError
from kernel.gains import Gains
from tuner.cost import NOMINAL, CostWeights, StepTest
from tuner.errors import TunerError
from tuner.stepfit import HeldStep, calibrated
from tuner.stepmetrics import step_metrics

from .errors import AppError

if TYPE_CHECKING:
    from .validation import Plan, ValidationOptions

#: The paper's headline improvements of DE over manual tuning (roll and pitch).
PAPER_IMPROVEMENT_PCT: Mapping[str, float] = MappingProxyType(
    {"overshoot_pct": 58.5, "rise_time": 74.0, "peak_time": 65.0})
#: The metrics compared and judged (the paper's three first), lower is
#: better for each (steady error by magnitude).
COMPARED = ("overshoot_pct", "rise_time", "peak_time", "settling_time", "steady_state_error")
PAPER_METRICS = ("overshoot_pct", "rise_time", "peak_time")
#: Differences below these are no difference ("equal"): a hundredth of a
#: percentage point of overshoot is noise; times to one control period; the
#: steady error to 0.1 % of a 0.2 rad step.
RESOLUTION: Mapping[str, float] = MappingProxyType(
    {"overshoot_pct": 0.01, "rise_time": 0.01, "peak_time": 0.01, "settling_time": 0.01,
     "steady_state_error": 2e-4})
#: What the paper's and qpsil's comparisons are not, in one line (the report and the table print it).
PAPER_NOTE = ("the paper's figures are X-Plane flights of its own quadplane, against its own manual gains, on "
              "X-Plane's control inputs; qpsil's are JSBSim flights of the bundled quadplane against the same "
              "Table 7 numbers on qpsil's normalised commands: a different plant, unit and baseline, so the "
              "percentages compare in kind, not in value")


class ValidationError(AppError):
    """Validation could not be done (bad input, a failed flight, unusable logs)."""


@dataclass(frozen=True, eq=False)
class FlownStep:
    """One step test as flown (see the module doc for the coordinates).

    ``t`` s from the onset; ``y`` rad (angle - reference); ``setpoint`` rad
    (relative to the reference); ``u`` the plant command (normalised);
    ``t_onset`` simulation time of the onset, s; ``gains`` as flown (the
    damper included); ``metrics`` over the horizon; ``complete`` False if the test
    ended before the horizon (the metrics then cover what there is);
    ``trim_cmd`` the plant command just before the step (the trim the
    PID's integrator held), normalised; ``repeats`` how many flown steps
    this one is the mean of (:mod:`qpsil.ensemble`).
    """

    mode: str
    axis: str
    test_id: int
    t_onset: float
    amplitude: float
    reference: float
    initial_error: float
    t: np.ndarray
    y: np.ndarray
    setpoint: np.ndarray
    u: np.ndarray
    gains: Gains
    metrics: Mapping[str, float]
    complete: bool
    trim_cmd: float = 0.0
    repeats: int = 1

    @property
    def label(self) -> str:
        return f"{self.mode}/{self.axis}"


def extract_steps(t: np.ndarray, ctrl: np.ndarray, *, horizon_s: float = 3.0,
                  tail: float = StepTest().tail) -> list[FlownStep]:
    """Every setpoint step test in ``LogReader.ctrl()`` records, in log order."""
    from kernel.telemetry import REGIME_NAMES, Axis, Injection, Regime, Signal, ctrl_index
    from sysid.segments import flight_tests

    def col(name: str) -> np.ndarray:
        return ctrl[:, ctrl_index(name)]

    out: list[FlownStep] = []
    value, regime = col("test_value"), col("regime")
    for ft in flight_tests(t, ctrl):
        if ft.signal != Signal.STEP or ft.injection != Injection.SETPOINT or ft.axis not in (Axis.ROLL, Axis.PITCH):
            continue
        a = int(np.searchsorted(t, ft.start_s))
        b = int(np.searchsorted(t, ft.end_s, side="right"))
        on = np.flatnonzero(value[a:b] != 0.0)
        if on.size == 0:
            continue
        k = a + int(on[0])
        n_want = int(round(horizon_s / np.median(np.diff(t[a:b])))) if b - a > 2 else 0
        end = min(b, k + n_want)
        if end - k < 3:
            continue
        axis = Axis(ft.axis).name.lower()
        mode = REGIME_NAMES[Regime(int(regime[k]))]
        angle, sp = col(axis)[k:end], col(f"{axis}_sp")
        reference = float(sp[k - 1]) if k > 0 else float(sp[k] - value[k])
        amplitude = float(value[k])
        y = angle - reference
        u = col(f"{axis}_cmd")[k:end]
        tt = t[k:end] - t[k]
        m = judged(step_metrics(tt, y, amplitude, u=u, saturated=np.abs(u) >= OUT_LIMIT - 1e-9, tail=tail).as_dict())
        gains = Gains(*(float(col(f"{axis}_{g}")[k]) for g in ("kp", "ki", "kd", "damp")))
        trim = float(col(f"{axis}_cmd")[k - 1]) if k > 0 else 0.0
        out.append(FlownStep(mode, axis, ft.test_id, float(t[k]), amplitude, reference, float(y[0]), tt,
                             y, sp[k:end] - reference, u, gains,
                             MappingProxyType(m), end - k >= n_want, trim))
    return out


def judged(metrics: Mapping[str, float]) -> dict[str, float]:
    """Step metrics as a comparison judges them: a response that never
    reaches 90 % of the step has no peak to speak of (its highest sample
    wanders with the sag or creep), so its peak time is "never" too."""
    m = dict(metrics)
    if math.isinf(m.get("rise_time", 0.0)):
        m["peak_time"] = math.inf
    return m


def steps_from_log(path: Path, horizon_s: float = 3.0) -> list[FlownStep]:
    """:func:`extract_steps` on an MCAP session log (LogError, one line, if unreadable)."""
    from sil.log.reader import LogReader

    t, data = LogReader(path).ctrl()
    return extract_steps(t, data, horizon_s=horizon_s)


#: How much of a held step the tuner's correction fits (:mod:`tuner.stepfit`), s.
HELD_STEP_S = 5.0


def held_steps(paths: Sequence[Path], horizon_s: float = HELD_STEP_S) -> dict[str, list[HeldStep]]:
    """The setpoint steps of session logs as the tuner's held steps, by
    ``MODE/AXIS`` (every step held at least half the horizon)."""
    out: dict[str, list[HeldStep]] = {}
    for path in paths:
        for s in steps_from_log(Path(path), horizon_s):
            if s.t[-1] < 0.5 * horizon_s:
                continue
            out.setdefault(s.label, []).append(
                HeldStep(s.t, s.y, s.setpoint, s.gains.pid(), label=f"{s.label} step at {s.t_onset:.1f} s"))
    return out


# -- comparison ------------------------------------------------------------------------


def improvement(baseline: float, tuned: float) -> float | None:
    """``100 (baseline - tuned) / baseline`` %, or None where it is not a
    number: a zero baseline (0 -> 0 is no improvement to average, 0 -> x no
    percentage) or a never-reached value on either side (the verdict still
    judges those: never -> 0.4 s is better)."""
    if not (math.isfinite(baseline) and math.isfinite(tuned)):
        return None
    if baseline == 0.0:
        return None
    return 100.0 * (baseline - tuned) / abs(baseline)


def verdict(baseline: float, tuned: float, metric: str) -> str:
    """"better", "equal" or "worse" for the tuned value: lower is better
    (steady error by magnitude), "never" (inf) is worse than any time, and
    differences under :data:`RESOLUTION` are equal."""
    if metric == "steady_state_error":
        baseline, tuned = abs(baseline), abs(tuned)
    if math.isinf(tuned) and math.isinf(baseline):
        return "equal"
    if math.isinf(tuned) or math.isinf(baseline):
        return "better" if math.isinf(baseline) else "worse"
    if abs(tuned - baseline) < RESOLUTION.get(metric, 0.0):
        return "equal"
    return "better" if tuned < baseline else "worse"


def at_best(value: float, metric: str) -> bool:
    """The value cannot be beaten: no overshoot, no steady error (to :data:`RESOLUTION`)."""
    if metric == "overshoot_pct":
        return value < RESOLUTION[metric]
    if metric == "steady_state_error":
        return abs(value) < RESOLUTION[metric]
    return False


@dataclass(frozen=True, eq=False)
class Predicted:
    """The model's predicted response for one flight's gains."""

    t: np.ndarray
    y: np.ndarray
    metrics: Mapping[str, float]
    rms_error: float  # against the flown response over the horizon, rad
    #: signal -> fraction of the predicted step outside the range the model
    #: was identified in (tuner.results.Prediction.outside)
    outside: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    #: the model's identified range of the loop's command (deviation from trim), if recorded
    cmd_range: tuple[float, float] | None = None
    u: np.ndarray | None = None  # the predicted command (deviation from trim), normalised


@dataclass(frozen=True, eq=False)
class AxisValidation:
    """One mode/axis: both flights, the improvement and the model's predictions."""

    mode: str
    axis: str
    baseline: FlownStep
    tuned: FlownStep
    improvement_pct: Mapping[str, float | None]
    verdicts: Mapping[str, str]
    predicted_baseline: Predicted | None
    predicted_tuned: Predicted | None
    prediction_note: str

    @property
    def label(self) -> str:
        return f"{self.mode}/{self.axis}"

    @property
    def beats_baseline(self) -> bool:
        """Tuned better on every metric shown (:data:`COMPARED`); equal only
        counts where both are at the best there is (no overshoot, no steady error)."""
        return all(self.verdicts[m] == "better"
                   or (self.verdicts[m] == "equal" and at_best(self.tuned.metrics[m], m)) for m in COMPARED)

    @property
    def losses(self) -> tuple[str, ...]:
        """The metrics where the tuned gains do not beat the baseline."""
        return tuple(m for m in COMPARED if not (self.verdicts[m] == "better" or (
            self.verdicts[m] == "equal" and at_best(self.tuned.metrics[m], m))))

    def prediction_error(self, metric: str) -> float | None:
        """Predicted minus flown for the tuned gains (same unit as the metric)."""
        if self.predicted_tuned is None:
            return None
        p, f = self.predicted_tuned.metrics[metric], self.tuned.metrics[metric]
        return float(p - f) if math.isfinite(p) and math.isfinite(f) else None

    def _check(self) -> dict[str, Any]:
        from .predictioncheck import check

        return check(self)

    def to_json(self) -> dict[str, Any]:
        def step(s: FlownStep) -> dict[str, Any]:
            return {"test_id": s.test_id, "t_onset_s": s.t_onset, "amplitude_rad": s.amplitude, "trim_cmd": s.trim_cmd,
                    "reference_rad": s.reference, "initial_error_rad": s.initial_error, "complete": s.complete,
                    "repeats": s.repeats,
                    "gains": {"kp": s.gains.kp, "ki": s.gains.ki, "kd": s.gains.kd}, "damp": s.gains.damp,
                    "metrics": {k: _num(s.metrics[k]) for k in COMPARED + ("itae", "effort", "saturation_time")},
                    "unstable": bool(s.metrics["unstable"])}

        def pred(p: Predicted | None) -> dict[str, Any] | None:
            return None if p is None else {"metrics": {k: _num(p.metrics[k]) for k in COMPARED},
                                           "rms_error_rad": _num(p.rms_error)}

        return {"mode": self.mode, "axis": self.axis, "baseline": step(self.baseline), "tuned": step(self.tuned),
                "improvement_pct": {k: _num(v) for k, v in self.improvement_pct.items()},
                "verdicts": dict(self.verdicts), "beats_baseline": self.beats_baseline, "losses": list(self.losses),
                "predicted_baseline": pred(self.predicted_baseline), "predicted_tuned": pred(self.predicted_tuned),
                "prediction_error": {k: _num(self.prediction_error(k)) for k in COMPARED},
                "prediction_check": {k: v.to_json() for k, v in self._check().items()},
                "prediction_note": self.prediction_note}


def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else float(x)


@dataclass(frozen=True)
class FlightInfo:
    """One SIL session of a validation."""

    name: str
    out_dir: Path
    log: Path
    ok: bool
    reason: str
    sim_time_s: float
    wall_time_s: float
    pushed: Mapping[str, float]


@dataclass(frozen=True, eq=False)
class ValidationResult:
    """Everything a validation found (frozen; JSON for the report)."""

    gains_path: Path | None
    baseline_name: str
    amplitude: float
    horizon_s: float
    axes: tuple[AxisValidation, ...]
    flights: tuple[FlightInfo, ...]
    model_path: Path | None
    methods: tuple[Any, ...] = ()  # qpsil.methodflights.MethodFlight: the other methods flown

    def axis(self, mode: str, axis: str) -> AxisValidation:
        for a in self.axes:
            if (a.mode, a.axis) == (mode, axis):
                return a
        raise ValidationError(f"no validation of {mode}/{axis}")

    def mean_improvement(self, metric: str) -> float | None:
        """Mean improvement over the validated mode/axes where it is a number
        (0 -> 0 and never left out: :meth:`improvement_count` says how many)."""
        vals = [a.improvement_pct[metric] for a in self.axes if a.improvement_pct[metric] is not None]
        return float(np.mean(vals)) if vals else None

    def improvement_count(self, metric: str) -> int:
        """How many mode/axes the mean improvement of ``metric`` covers."""
        return sum(1 for a in self.axes if a.improvement_pct[metric] is not None)

    @property
    def beats_baseline(self) -> bool:
        return all(a.beats_baseline for a in self.axes)

    def to_json(self) -> dict[str, Any]:
        return {
            "format": "qpsil-validation", "version": 1,
            "gains": None if self.gains_path is None else str(self.gains_path),
            "baseline": self.baseline_name, "amplitude_rad": self.amplitude, "horizon_s": self.horizon_s,
            "model": None if self.model_path is None else str(self.model_path),
            "results": [a.to_json() for a in self.axes],
            "mean_improvement_pct": {m: _num(self.mean_improvement(m)) for m in COMPARED},
            "mean_improvement_count": {m: self.improvement_count(m) for m in COMPARED},
            "paper_note": PAPER_NOTE,
            "paper_improvement_pct": dict(PAPER_IMPROVEMENT_PCT),
            "beats_baseline": self.beats_baseline,
            "methods": [m.to_json() for m in self.methods],
            "flights": [{"name": f.name, "dir": str(f.out_dir), "log": str(f.log), "ok": f.ok, "reason": f.reason,
                         "sim_time_s": f.sim_time_s, "wall_time_s": f.wall_time_s, "pushed": dict(f.pushed)}
                        for f in self.flights],
        }


def compare(plan_: Plan, baseline_steps: Sequence[FlownStep], tuned_steps: Sequence[FlownStep], *,
            predictor: "Predictor | None" = None, flights: Sequence[FlightInfo] = (),
            gains_path: Path | None = None, no_prediction: str = "no model to predict with") -> ValidationResult:
    """Pair the flown steps of both flights per planned mode/axis and compare them.

    Checks that each planned step was flown in both logs and with the gains
    pushed (ValidationError naming the step otherwise).
    """
    def pick(steps: Sequence[FlownStep], mode: str, axis: str, flight: str) -> FlownStep:
        for s in steps:
            if (s.mode, s.axis) == (mode, axis):
                return s
        have = ", ".join(s.label for s in steps) or "none"
        raise ValidationError(f"the {flight} flight has no {mode}/{axis} step in its log (steps found: {have})")

    results = []
    for mode, axis in plan_.steps:
        b = pick(baseline_steps, mode, axis, "baseline")
        t = pick(tuned_steps, mode, axis, "tuned")
        _check_flown(t, plan_.tuned[(mode, axis)].gains, "tuned")
        _check_flown(b, plan_.baseline[(mode, axis)], "baseline")
        imp = {m: improvement(b.metrics[m], t.metrics[m]) for m in COMPARED if m != "steady_state_error"}
        imp["steady_state_error"] = improvement(abs(b.metrics["steady_state_error"]),
                                                abs(t.metrics["steady_state_error"]))
        ver = {m: verdict(b.metrics[m], t.metrics[m], m) for m in COMPARED}
        pb = pt = None
        note = no_prediction
        if predictor is not None:
            pb, pt, note = predictor.pair(b, t, plan_)
        results.append(AxisValidation(mode, axis, b, t, MappingProxyType(imp), MappingProxyType(ver), pb, pt, note))
    return ValidationResult(gains_path, plan_.baseline_name, plan_.amplitude, plan_.horizon_s, tuple(results),
                            tuple(flights), predictor.model_path if predictor else None)


def _check_flown(step: FlownStep, expected: Gains, flight: str) -> None:
    flown = (step.gains.kp, step.gains.ki, step.gains.kd)
    want = (expected.kp, expected.ki, expected.kd)
    if any(abs(float(np.float32(a)) - float(np.float32(b))) > 1e-6 * max(1.0, abs(b)) for a, b in zip(flown, want)):
        raise ValidationError(f"the {flight} flight's {step.label} step flew kp/ki/kd "
                              f"{'/'.join(f'{v:g}' for v in flown)}, not the {'/'.join(f'{v:g}' for v in want)} "
                              f"it was given")


# -- predictions ---------------------------------------------------------------------


class Predictor:
    """The model's predicted steps for flown gains (the surrogate DE tuned on)."""

    def __init__(self, model_path: Path, tuned: gainsfile.GainsFile) -> None:
        from tuner import tuning

        self.model_path = Path(model_path)
        self.file, digest = tuning.load_model_file(model_path)
        prov = tuned.provenance
        want = prov.get("model_sha256")
        if isinstance(want, str) and want != digest:
            raise ValidationError(f"{model_path}: this is not the model the gains were tuned on "
                                  f"(sha256 {digest[:12]}..., the gains file says {want[:12]}...)")
        hold = prov.get("hold") if prov.get("hold") in tuning.HOLD else "manual"
        self.options = tuning.TuneOptions(hold=hold, compare=())
        tail = prov.get("step_tail")
        self.tail = float(tail) if isinstance(tail, (int, float)) and not isinstance(tail, bool) \
            and 0 < tail <= 1 else StepTest().tail
        self.tuned = tuned
        self._tuning = tuning

    def _choice(self, mode: str, axis: str) -> Any:
        t = self._tuning
        recorded = self.tuned.provenance.get(f"{mode}_{axis}_model")
        if isinstance(recorded, str) and recorded.split(" ")[0] in self.file.entries:
            key = recorded.split(" ")[0]
            meta = {t.MARKER_KEY: {f"{mode}/{axis}": key}}
            mf = type(self.file)(self.file.path, self.file.entries, meta)
            return t.select_models(mf, modes=[mode], axes=[axis])[0]
        return t.select_models(self.file, modes=[mode], axes=[axis])[0]

    def predict(self, step: FlownStep, hold: Mapping[str, Gains], airspeed: float | None) -> Predicted:
        t = self._tuning
        choice = self._choice(step.mode, step.axis)
        speed = airspeed if airspeed is not None else t.operating_airspeed(choice, self.options)
        loop = t.build_loop(choice.model, step.mode, step.axis, self.options, airspeed=speed, hold=hold,
                            trim_cmd=step.trim_cmd)
        loop = calibrated(loop, t.calibration_from(self.tuned.provenance, step.mode, step.axis))
        test = StepTest(amplitude=step.amplitude, duration=float(step.t[-1] + (step.t[1] - step.t[0])),
                        tail=self.tail)
        p = t.predict(loop, step.gains, test, CostWeights(), NOMINAL)
        n = min(len(p.y), len(step.y))
        rms = float(np.sqrt(np.mean((p.y[:n] - step.y[:n]) ** 2)))
        rng = (getattr(choice.model, "ranges", None) or {}).get(step.axis + "_cmd")
        return Predicted(p.t, p.y, MappingProxyType(judged(p.metrics)), rms, p.outside,
                         (float(rng[0]), float(rng[1])) if rng is not None else None, p.u)

    def pair(self, baseline: FlownStep, tuned: FlownStep, plan_: Plan
             ) -> tuple[Predicted | None, Predicted | None, str]:
        """Predictions for both flights' gains (the other axis held at that flight's gains)."""
        other = {"roll": "pitch", "pitch": "roll"}[tuned.axis]
        mode = tuned.mode
        entry = plan_.tuned[(mode, tuned.axis)]
        airspeed = entry.airspeed_mps
        try:
            hb = {other: plan_.baseline[(mode, other)]} if (mode, other) in plan_.baseline else {}
            tg = plan_.tuned.get((mode, other))
            ht = {other: tg.gains.pid()} if tg is not None else {}
            pb = self.predict(baseline, hb, airspeed)
            pt = self.predict(tuned, ht, airspeed)
        except TunerError as exc:
            return None, None, f"no prediction: {exc}"
        return pb, pt, f"model {self._choice(mode, tuned.axis).key} of {self.model_path.name}"


def load_predictor(tuned: gainsfile.GainsFile, options: ValidationOptions) -> tuple[Predictor | None, str]:
    """The predictor for ``tuned``, or None and why. A model file given
    explicitly must load and match the gains' hash (else the error is
    raised); one found through the provenance is skipped with a note."""

    if not options.predict:
        return None, "predictions not asked for"
    model, note = find_model(tuned, options.model)
    if model is None:
        return None, note
    try:
        return Predictor(model, tuned), ""
    except QpsilError as exc:
        if options.model is not None:
            raise
        return None, f"no prediction: {exc}"


def find_model(tuned: gainsfile.GainsFile, explicit: Path | None) -> tuple[Path | None, str]:
    """The model file for predictions, and a note: ``explicit``, else the
    provenance's ``model_path`` (relative to the gains file), else its
    ``model_file`` beside the gains file or in the working directory."""
    if explicit is not None:
        return Path(explicit), ""
    prov = tuned.provenance
    name = prov.get("model_file")
    here = tuned.path.parent if tuned.path else Path.cwd()
    candidates = []
    if isinstance(prov.get("model_path"), str) and prov["model_path"]:
        candidates.append(here / prov["model_path"])
    if isinstance(name, str) and name:
        candidates += [here / name, Path.cwd() / name]
    if not candidates:
        return None, "the gains file names no model file (give --model to compare with predictions)"
    for candidate in candidates:
        if candidate.is_file():
            return candidate, ""
    return None, f"model file {name} not found where the gains file says, beside it, or here (give --model)"


