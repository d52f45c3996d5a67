"""SIL validation of tuned gains: fly the paper's 0.2 rad steps with the
baseline and with the tuned gains, and compare.

What a validation does (``qpsil validate``, and ``qpsil autotune``'s
validation stage through :func:`validate`):

1. **Plan.** One scenario (:func:`validation_scenario`) flies a 0.2 rad
   attitude step on every validated axis in every validated mode: take off,
   hover (quad steps), climb to 30 m, a transition held at the tuned
   transition airspeed (transition steps), a full transition and cruise
   (fixed-wing steps), each step after :data:`SETTLE_S` of steady flight. The
   same scenario, seed and lockstep clock fly both sessions, so they differ
   only in the gains.
2. **Fly.** Two SIL sessions (:mod:`sil.supervisor`, JSBSim in lockstep), by
   default side by side: *baseline* (``against``: "manual" = the paper's
   Table 7 gains, "current" = the autopilot's defaults, or another gains
   file) and *tuned*. Each session's gains are pushed to its paused
   autopilot over MAVLink (:func:`tuner.push.push`, every value verified
   by its PARAM_VALUE echo) before the simulation is released, as a user's
   ``qpsil push`` would. Both sessions also get the tuned file's rate
   dampers (``damp``), the plant the gains were tuned on; "current" pushes
   nothing else.
3. **Extract.** From each session's MCAP log, the ``ctrl`` records of each
   step test (:func:`extract_steps`): the step onset (first sample whose
   injected value is non-zero), the step size as flown, the setpoint just
   before it (the reference level), and the attitude from the onset for the
   metrics horizon (the surrogate's step duration, 3 s). The response is
   measured in reference coordinates, ``y = angle - setpoint before the
   step``, as the surrogate's is from trim; any attitude offset at the
   onset is kept in ``initial_error``. The gains that flew (in the
   records) are checked against those pushed.
4. **Compare.** :func:`tuner.stepmetrics.step_metrics` on the flown steps
   (the definitions DE was scored with); the improvement per metric,
   ``100 (baseline - tuned) / baseline`` (lower is better for overshoot,
   rise and peak time); and, from the model file the gains were tuned on
   (found by the provenance's hash), the model's predicted response for the
   same gains, flown setpoint and held axis, with its error against the
   flight.

The paper's headline improvements (58.5 % overshoot, 74.0 % rise time,
65.0 % peak time, over roll and pitch) are reported beside ours; nothing
here adjusts them.
"""

from __future__ import annotations

import asyncio
import json
import math
import signal
import threading
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from autopilot.attitude import OUT_LIMIT
from sil.files import write_text_atomic
from sil.scenario import FORWARD_TEST_HEIGHT_M, FW_SETTLE_S, TRANSITION_HOLD_MPS, toml_step
from sysid.signals import DEFAULT_DELAY_S

from . import baselines, gainsfile, profiles
from .closedloop import Gains
from .cost import CostWeights, StepTest
from .errors import TunerError
from .stepmetrics import step_metrics
from .tuning import OPERATING_AIRSPEED

#: The autopilot's cruise airspeed (F_ASPD), m/s: a fixed-wing step at
#: another tuned airspeed sets it in the scenario.
CRUISE_MPS = OPERATING_AIRSPEED["fw"]

VALIDATE_AXES = ("roll", "pitch")
MODE_ORDER = ("quad", "transition", "fw")
#: The paper's headline improvements of DE over manual tuning (roll and pitch).
PAPER_IMPROVEMENT_PCT: Mapping[str, float] = MappingProxyType(
    {"overshoot_pct": 58.5, "rise_time": 74.0, "peak_time": 65.0})
#: The metrics compared (the paper's three first), lower is better for each.
COMPARED = ("overshoot_pct", "rise_time", "peak_time", "settling_time", "steady_state_error")
PAPER_METRICS = ("overshoot_pct", "rise_time", "peak_time")
#: Steady hover or cruise before each step, s. After a 0.2 rad step the
#: outer loops take 6-8 s to bring the vehicle back to steady flight (a quad
#: slides sideways and the position hold brings it back; in cruise the
#: heading hold turns back through about -0.35 rad of bank, and the
#: phugoid at 18 m/s has a period of about 8 s): with 4 s, the next step
#: started from that transient (measured in the SIL: |roll| 0.03-0.06 rad
#: and the airspeed still moving), differently in each flight.
SETTLE_S = 10.0


class ValidationError(TunerError):
    """Validation could not be done (bad input, a failed flight, unusable logs)."""


# -- options -------------------------------------------------------------------------


@dataclass(frozen=True)
class ValidationOptions:
    """How to validate (validated once).

    ``modes``/``axes``: what to fly (default: everything the tuned file
    holds, roll and pitch); ``against``: "manual", "current" or a gains
    file path; ``amplitude``: step size, rad; ``horizon_s``: metrics window
    after the step, s (default: the provenance's step duration, else 3 s);
    ``settle_s``: steady hover/cruise before each test, s (:data:`SETTLE_S`); ``seed``: the sessions'
    seed; ``parallel``: fly both sessions at once; ``model``: the model
    file for predictions (default: the provenance's, beside the gains file
    or in the working directory, checked by hash); ``predict``: False skips
    predictions.
    """

    modes: tuple[str, ...] | None = None
    axes: tuple[str, ...] | None = None
    against: str = "manual"
    amplitude: float = 0.2
    horizon_s: float | None = None
    settle_s: float = SETTLE_S
    seed: int = 0
    parallel: bool = True
    model: Path | None = None
    predict: bool = True
    physics_rate_hz: float = 400.0
    control_rate_hz: float = 100.0

    def __post_init__(self) -> None:
        for name, one, allowed in (("modes", "mode", MODE_ORDER), ("axes", "axis", VALIDATE_AXES)):
            v = getattr(self, name)
            if v is None:
                continue
            v = tuple(v)
            bad = [x for x in v if x not in allowed]
            if bad or not v:
                raise ValidationError(f"cannot validate {one} {bad[0] if bad else 'none'!r}: "
                                      f"choose from {', '.join(allowed)}")
            object.__setattr__(self, name, tuple(x for x in allowed if x in v))
        for name in ("amplitude", "settle_s", "physics_rate_hz", "control_rate_hz"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v == 0:
                raise ValidationError(f"{name} must be a finite non-zero number, got {v!r}")
        if self.settle_s < 0 or self.physics_rate_hz < 0 or self.control_rate_hz < 0:
            raise ValidationError("settle_s and the rates must be positive")
        if not 0.0 < abs(self.amplitude) <= 0.6:
            raise ValidationError(f"step amplitude must be within 0..0.6 rad, got {self.amplitude!r}")
        if self.horizon_s is not None and not (isinstance(self.horizon_s, (int, float))
                                               and math.isfinite(self.horizon_s) and 0.1 <= self.horizon_s <= 60):
            raise ValidationError(f"horizon_s must be 0.1..60 s, got {self.horizon_s!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValidationError(f"seed must be an integer >= 0, got {self.seed!r}")
        if not isinstance(self.against, str) or not self.against:
            raise ValidationError("against must be 'manual', 'current' or a gains file path")


# -- the plan ------------------------------------------------------------------------


@dataclass(frozen=True)
class Plan:
    """What both flights fly: (mode, axis) steps, gains per flight, the scenario."""

    steps: tuple[tuple[str, str], ...]
    tuned: Mapping[tuple[str, str], gainsfile.Gains]
    baseline: Mapping[tuple[str, str], Gains]
    baseline_name: str
    tuned_params: Mapping[str, float]
    baseline_params: Mapping[str, float]
    scenario_text: str
    horizon_s: float
    amplitude: float


def _entry_index(gf: gainsfile.GainsFile) -> dict[tuple[str, str], gainsfile.Gains]:
    return {g.key: g for g in gf.gains}


def select_steps(tuned: gainsfile.GainsFile, modes: Sequence[str] | None,
                 axes: Sequence[str] | None) -> tuple[tuple[str, str], ...]:
    """The (mode, axis) steps to fly: the tuned file's roll/pitch entries,
    restricted to ``modes``/``axes``. One-line error for a file of another
    axis set or a requested mode/axis it lacks."""
    where = tuned.path or "gains"
    have = _entry_index(tuned)
    other = sorted({a for _, a in have} - set(VALIDATE_AXES))
    if other and axes is None:
        raise ValidationError(f"{where}: validation flies roll and pitch steps; the file has "
                              f"{', '.join(other)} gains (give the axes to validate, e.g. --axes roll,pitch)")
    want_modes = list(modes) if modes is not None else [m for m in MODE_ORDER if any(k[0] == m for k in have)]
    want_axes = list(axes) if axes is not None else [a for a in VALIDATE_AXES if any(k[1] == a for k in have)]
    if not want_axes:
        raise ValidationError(f"{where}: no roll or pitch gains to validate")
    files = ", ".join(g.label for g in tuned.gains)
    steps: list[tuple[str, str]] = []
    for mode in want_modes:
        if modes is not None and axes is not None:  # both named: every pair is asked for
            missing = [f"{mode}/{a}" for a in want_axes if (mode, a) not in have]
            if missing:
                raise ValidationError(f"{where}: no {', '.join(missing)} gains to validate (the file has {files})")
        mode_steps = [(mode, a) for a in want_axes if (mode, a) in have]
        if not mode_steps and modes is not None:
            raise ValidationError(f"{where}: no {mode} gains to validate (the file has {files})")
        steps += mode_steps
    for axis in axes or ():
        if not any(a == axis for _, a in steps):
            raise ValidationError(f"{where}: no {axis} gains to validate in {', '.join(want_modes)} "
                                  f"(the file has {files})")
    if not steps:
        raise ValidationError(f"{where}: nothing to validate for modes {want_modes} and axes {want_axes}")
    return tuple(steps)


def baseline_gains(against: str, steps: Sequence[tuple[str, str]], *, relative_to: Path | None = None
                   ) -> tuple[str, dict[tuple[str, str], Gains], gainsfile.GainsFile | None]:
    """The baseline's name and gains per step ("manual", "current" or a gains file)."""
    from .tuning import current_gains

    if against == "manual":
        return "manual", {k: baselines.PAPER_MANUAL[k[1]] for k in steps}, None
    if against == "current":
        return "current", {k: current_gains(*k)[0] for k in steps}, None
    path = Path(against)
    if not path.exists() and relative_to is not None and (relative_to / path).exists():
        path = relative_to / path
    other = gainsfile.load(path)
    have = _entry_index(other)
    missing = [f"{m}/{a}" for m, a in steps if (m, a) not in have]
    if missing:
        raise ValidationError(f"{path}: the baseline gains file has no {', '.join(missing)} gains "
                              f"(it has {', '.join(g.label for g in other.gains)})")
    return path.name, {k: have[k].pid for k in steps}, other


def gain_params(gains: Mapping[tuple[str, str], Gains]) -> dict[str, float]:
    """qpsil autopilot parameters for (mode, axis) -> gains."""
    out: dict[str, float] = {}
    for (mode, axis), g in gains.items():
        for term in ("kp", "ki", "kd"):
            out[profiles.qpsil_name(mode, axis, term)] = float(getattr(g, term))
    return out


def damper_params(entries: Mapping[tuple[str, str], gainsfile.Gains]) -> dict[str, float]:
    """The rate dampers the tuned gains were tuned with (entries that record one)."""
    return {profiles.qpsil_damp_name(m, a): float(g.damp) for (m, a), g in entries.items() if g.damp is not None}


def validation_scenario(steps: Sequence[tuple[str, str]], *, amplitude: float = 0.2, horizon_s: float = 3.0,
                        settle_s: float = SETTLE_S, transition_mps: float = TRANSITION_HOLD_MPS,
                        cruise_mps: float = CRUISE_MPS, seed: int = 0) -> str:
    """Scenario TOML flying a step on each (mode, axis) of ``steps`` (see the module doc).

    The test window is the step test's quiet lead-in
    (:data:`sysid.signals.DEFAULT_DELAY_S`), the step held for the horizon,
    and one second more (whole seconds: the mission item carries them so).
    """
    modes = [m for m in MODE_ORDER if any(s[0] == m for s in steps)]
    window = int(math.ceil(DEFAULT_DELAY_S + horizon_s + 1.0))
    head = ["[scenario]", 'name = "validate"',
            f'description = "qpsil validate: {amplitude:g} rad steps on '
            f'{", ".join(f"{m}/{a}" for m, a in steps)}"', f"seed = {int(seed)}"]
    parts: list[str] = []

    def step(action: str, **kw: Any) -> None:
        parts.append(toml_step(action, **kw))

    def tests(mode: str, hold: str) -> None:
        # Every step starts after settle_s of steady hover or cruise: the one
        # before it (or the transition) leaves the vehicle moving (a quad
        # sliding sideways, an aircraft turning back to its heading), and a
        # step flown from a transient is neither the tuned plant nor the
        # same start in both flights.
        for m, axis in steps:
            if m == mode:
                step("test", axis=axis, signal="step", injection="setpoint", amplitude=float(amplitude),
                     duration_s=float(window))
                step(hold, duration_s=float(settle_s))

    settle = float(settle_s)
    step("arm")
    step("takeoff", height_m=10.0)
    step("hover", duration_s=settle)
    tests("quad", "hover")
    if "transition" in modes or "fw" in modes:
        # as the collect flight: forward-flight tests 30 m up (margin for a
        # stall or a gust in a pitch test)
        step("climb", height_m=FORWARD_TEST_HEIGHT_M)
        if "transition" in modes:
            step("transition", hold_airspeed_mps=float(transition_mps))
            step("cruise", duration_s=settle)
            tests("transition", "cruise")
        if "fw" in modes:
            step("transition")
            # the transition ends at T_ASPD with the pusher at T_THR: airspeed and
            # trim still creep for ~20 s (measured: 18.5 -> 18.1 m/s in the 4 s
            # before a step flown 10 s after it)
            hold = max(settle, FW_SETTLE_S)
            if abs(cruise_mps - CRUISE_MPS) > 1e-6:
                step("cruise", duration_s=hold, airspeed_mps=float(cruise_mps))
            else:
                step("cruise", duration_s=hold)
            tests("fw", "cruise")
    return "\n".join(head) + "\n\n" + "".join(parts).rstrip("\n") + "\n"


def plan(tuned: gainsfile.GainsFile, options: ValidationOptions = ValidationOptions()) -> Plan:
    """Check the inputs and decide what both flights fly (nothing is flown)."""
    steps = select_steps(tuned, options.modes, options.axes)
    entries = _entry_index(tuned)
    rel = tuned.path.parent if tuned.path else None
    name, base, _ = baseline_gains(options.against, steps, relative_to=rel)
    horizon = options.horizon_s
    if horizon is None:
        v = tuned.provenance.get("step_duration_s")
        horizon = float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and 0.1 <= v <= 60 else 3.0
    used = {k: entries[k] for k in steps}
    dampers = damper_params(used)
    tuned_params = {**dampers, **gain_params({k: g.pid for k, g in used.items()}),
                    **dict(tuned.params)}
    baseline_params = dict(dampers) if name == "current" else {**dampers, **gain_params(base)}

    def airspeed(mode: str, default: float) -> float:
        vals = [g.airspeed_mps for (m, _), g in used.items() if m == mode and g.airspeed_mps]
        return float(vals[0]) if vals else default

    text = validation_scenario(steps, amplitude=options.amplitude, horizon_s=horizon, settle_s=options.settle_s,
                               transition_mps=airspeed("transition", TRANSITION_HOLD_MPS),
                               cruise_mps=airspeed("fw", CRUISE_MPS), seed=options.seed)
    return Plan(steps, MappingProxyType(used), MappingProxyType(base), name,
                MappingProxyType(tuned_params), MappingProxyType(baseline_params), text, float(horizon),
                float(options.amplitude))


# -- step extraction -----------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class FlownStep:
    """One step test as flown (see the module doc for the coordinates).

    ``t`` s from the onset; ``y`` rad (angle - reference); ``setpoint`` rad
    (relative to the reference); ``u`` the plant command (normalised);
    ``t_onset`` simulation time of the onset, s; ``gains``/``damp`` as
    flown; ``metrics`` over the horizon; ``complete`` False if the test
    ended before the horizon (the metrics then cover what there is);
    ``trim_cmd`` the plant command just before the step (the trim the
    PID's integrator held), normalised.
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
    damp: float
    metrics: Mapping[str, float]
    complete: bool
    trim_cmd: float = 0.0

    @property
    def label(self) -> str:
        return f"{self.mode}/{self.axis}"


def extract_steps(t: np.ndarray, ctrl: np.ndarray, *, horizon_s: float = 3.0,
                  tail: float = StepTest().tail) -> list[FlownStep]:
    """Every setpoint step test in ``LogReader.ctrl()`` records, in log order."""
    from sil.logfile import flight_tests
    from sil.telemetry import REGIME_NAMES, Axis, Injection, Regime, Signal, ctrl_index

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
        m = step_metrics(tt, y, amplitude, u=u, saturated=np.abs(u) >= OUT_LIMIT - 1e-9, tail=tail).as_dict()
        gains = Gains(*(float(col(f"{axis}_{g}")[k]) for g in ("kp", "ki", "kd")))
        trim = float(col(f"{axis}_cmd")[k - 1]) if k > 0 else 0.0
        out.append(FlownStep(mode, axis, ft.test_id, float(t[k]), amplitude, reference, float(y[0]), tt,
                             y, sp[k:end] - reference, u, gains, float(col(f"{axis}_damp")[k]),
                             MappingProxyType(m), end - k >= n_want, trim))
    return out


def steps_from_log(path: Path, horizon_s: float = 3.0) -> list[FlownStep]:
    """:func:`extract_steps` on an MCAP session log (LogError, one line, if unreadable)."""
    from sil.logfile import LogReader

    t, data = LogReader(path).ctrl()
    return extract_steps(t, data, horizon_s=horizon_s)


# -- comparison ------------------------------------------------------------------------


def improvement(baseline: float, tuned: float) -> float | None:
    """``100 (baseline - tuned) / baseline`` %, or None where it is not a number
    (a zero or never-reached baseline, or a never-reached tuned value)."""
    if not (math.isfinite(baseline) and math.isfinite(tuned)):
        return None
    if baseline == 0.0:
        return 0.0 if tuned == 0.0 else None
    return 100.0 * (baseline - tuned) / abs(baseline)


def verdict(baseline: float, tuned: float, metric: str) -> str:
    """"better", "equal" or "worse" for the tuned value (lower is better;
    steady-state error by magnitude)."""
    if metric == "steady_state_error":
        baseline, tuned = abs(baseline), abs(tuned)
    if tuned == baseline or (math.isinf(tuned) and math.isinf(baseline)):
        return "equal"
    return "better" if tuned < baseline else "worse"


@dataclass(frozen=True, eq=False)
class Predicted:
    """The model's predicted response for one flight's gains."""

    t: np.ndarray
    y: np.ndarray
    metrics: Mapping[str, float]
    rms_error: float  # against the flown response over the horizon, rad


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
        """Tuned better on the paper's three metrics (overshoot equal at zero counts)."""
        return all(self.verdicts[m] == "better" or (self.verdicts[m] == "equal" and m == "overshoot_pct")
                   for m in PAPER_METRICS)

    def prediction_error(self, metric: str) -> float | None:
        """Predicted minus flown for the tuned gains (same unit as the metric)."""
        if self.predicted_tuned is None:
            return None
        p, f = self.predicted_tuned.metrics[metric], self.tuned.metrics[metric]
        return float(p - f) if math.isfinite(p) and math.isfinite(f) else None

    def to_json(self) -> dict[str, Any]:
        def step(s: FlownStep) -> dict[str, Any]:
            return {"test_id": s.test_id, "t_onset_s": s.t_onset, "amplitude_rad": s.amplitude, "trim_cmd": s.trim_cmd,
                    "reference_rad": s.reference, "initial_error_rad": s.initial_error, "complete": s.complete,
                    "gains": {"kp": s.gains.kp, "ki": s.gains.ki, "kd": s.gains.kd}, "damp": s.damp,
                    "metrics": {k: _num(s.metrics[k]) for k in COMPARED + ("itae", "effort", "saturation_time")},
                    "unstable": bool(s.metrics["unstable"])}

        def pred(p: Predicted | None) -> dict[str, Any] | None:
            return None if p is None else {"metrics": {k: _num(p.metrics[k]) for k in COMPARED},
                                           "rms_error_rad": _num(p.rms_error)}

        return {"mode": self.mode, "axis": self.axis, "baseline": step(self.baseline), "tuned": step(self.tuned),
                "improvement_pct": {k: _num(v) for k, v in self.improvement_pct.items()},
                "verdicts": dict(self.verdicts), "beats_baseline": self.beats_baseline,
                "predicted_baseline": pred(self.predicted_baseline), "predicted_tuned": pred(self.predicted_tuned),
                "prediction_error": {k: _num(self.prediction_error(k)) for k in COMPARED},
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

    def axis(self, mode: str, axis: str) -> AxisValidation:
        for a in self.axes:
            if (a.mode, a.axis) == (mode, axis):
                return a
        raise ValidationError(f"no validation of {mode}/{axis}")

    def mean_improvement(self, metric: str) -> float | None:
        """Mean improvement over the validated mode/axes where it is a number."""
        vals = [a.improvement_pct[metric] for a in self.axes if a.improvement_pct[metric] is not None]
        return float(np.mean(vals)) if vals else None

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
            "paper_improvement_pct": dict(PAPER_IMPROVEMENT_PCT),
            "beats_baseline": self.beats_baseline,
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
        _check_flown(t, plan_.tuned[(mode, axis)].pid, "tuned")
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
        from . import tuning

        self.model_path = Path(model_path)
        self.file, digest = tuning.load_model_file(model_path)
        prov = tuned.provenance
        want = prov.get("model_sha256")
        if isinstance(want, str) and want != digest:
            raise ValidationError(f"{model_path}: this is not the model the gains were tuned on "
                                  f"(sha256 {digest[:12]}..., the gains file says {want[:12]}...)")
        hold = prov.get("hold") if prov.get("hold") in tuning.HOLD else "manual"
        self.options = tuning.TuneOptions(hold=hold, compare=())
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
        test = StepTest(amplitude=step.amplitude, duration=float(step.t[-1] + (step.t[1] - step.t[0])))
        p = t.predict(loop, step.gains, test, CostWeights())
        n = min(len(p.y), len(step.y))
        rms = float(np.sqrt(np.mean((p.y[:n] - step.y[:n]) ** 2)))
        return Predicted(p.t, p.y, p.metrics, rms)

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
            ht = {other: tg.pid} if tg is not None else {}
            pb = self.predict(baseline, hb, airspeed)
            pt = self.predict(tuned, ht, airspeed)
        except TunerError as exc:
            return None, None, f"no prediction: {exc}"
        return pb, pt, f"model {self._choice(mode, tuned.axis).key} of {self.model_path.name}"


def load_predictor(tuned: gainsfile.GainsFile, options: ValidationOptions) -> tuple[Predictor | None, str]:
    """The predictor for ``tuned``, or None and why. A model file given
    explicitly must load and match the gains' hash (else the error is
    raised); one found through the provenance is skipped with a note."""
    from sil.errors import QpsilError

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


# -- flying --------------------------------------------------------------------------

StatusFn = Callable[[str, Mapping[str, Any]], None]


def push_hook(values: Mapping[str, float], pushed: dict[str, float],
              on_event: Callable[[str], None] | None = None) -> Callable[[Mapping[str, str]], None]:
    """A supervisor ``before_release`` hook that pushes ``values`` to the
    paused autopilot's GCS port over MAVLink, all or nothing, verified."""
    from .push import ParamClient, push

    def hook(ports: Mapping[str, str]) -> None:
        if not values:
            return
        gcs = ports.get("gcs")
        if not gcs:
            raise ValidationError(f"the autopilot reported no gcs port ({dict(ports)})")
        with ParamClient.connect(to=gcs, on_event=on_event) as client:
            result = push(client, dict(values))
        if not result.ok:
            raise ValidationError(f"pushing the gains failed: {result.message}")
        pushed.update({c.name: float(c.final if c.final is not None else c.requested) for c in result.changes})

    return hook


def fly(plan_: Plan, out_dir: Path, options: ValidationOptions = ValidationOptions(), *,
        status: StatusFn | None = None, event: Callable[[str, float, str], None] | None = None
        ) -> tuple[FlightInfo, FlightInfo]:
    """Fly the baseline and the tuned session (see the module doc); returns their info.

    Raises ValidationError naming the flight if a session fails (its
    directory keeps the logs).
    """
    from sil.scenario import parse_scenario
    from sil.supervisor import Session, SessionConfig

    out_dir = Path(out_dir)
    scenario = parse_scenario(plan_.scenario_text, str(out_dir / "validate.toml"))
    flights = (("baseline", plan_.baseline_params), ("tuned", plan_.tuned_params))
    pushed: dict[str, dict[str, float]] = {name: {} for name, _ in flights}
    sessions = []
    for name, values in flights:
        cfg = SessionConfig(scenario=scenario, out_dir=out_dir / name, lockstep=True, seed=options.seed,
                            physics_rate_hz=options.physics_rate_hz, control_rate_hz=options.control_rate_hz,
                            gcs_targets=(), live=False)
        kw: dict[str, Any] = {"before_release": push_hook(values, pushed[name])}
        if status is not None:
            kw["status"] = (lambda s, name=name: status(name, s))
        if event is not None:
            kw["event"] = (lambda t, text, name=name: event(name, t, text))
        sessions.append((name, Session(cfg, **kw)))

    async def main() -> list[Any]:
        task = asyncio.current_task()
        loop = asyncio.get_running_loop()
        handlers = threading.current_thread() is threading.main_thread()
        if handlers:
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.add_signal_handler(sig, task.cancel)  # type: ignore[union-attr]
        try:
            if options.parallel:
                return list(await asyncio.gather(*(s.run() for _, s in sessions)))
            return [await s.run() for _, s in sessions]
        finally:
            if handlers:
                for sig in (signal.SIGINT, signal.SIGTERM):
                    loop.remove_signal_handler(sig)

    out_dir.mkdir(parents=True, exist_ok=True)
    _write(out_dir / "validate.toml", plan_.scenario_text)
    try:
        results = asyncio.run(main())
    except asyncio.CancelledError:
        raise ValidationError(f"interrupted; the sessions' logs are in {out_dir}") from None
    infos = []
    for (name, _), res in zip(sessions, results):
        infos.append(FlightInfo(name, res.out_dir, res.log_path, res.ok, res.reason, res.sim_time_s,
                                res.wall_time_s, MappingProxyType(pushed[name])))
        _write(Path(res.out_dir) / "pushed.json", json.dumps(pushed[name], indent=1, sort_keys=True) + "\n")
        if not res.ok:
            raise ValidationError(f"the {name} flight failed: {res.reason} (logs in {res.out_dir})")
    return infos[0], infos[1]


def validate(gains: Path | gainsfile.GainsFile, out_dir: Path, options: ValidationOptions = ValidationOptions(),
             *, status: StatusFn | None = None, event: Callable[[str, float, str], None] | None = None,
             reanalyse: bool = False) -> ValidationResult:
    """Plan, fly both sessions, extract the steps and compare (the whole validation).

    Every input is checked before anything flies: a bad gains file, a
    missing mode/axis, a baseline file without the steps, or the wrong model
    file is a one-line ValidationError/GainsFileError and nothing runs.
    With ``reanalyse``, nothing flies: the sessions already in ``out_dir``
    (from an earlier validation with the same plan) are analysed again, so
    every number of a report can be regenerated from its logs.
    Writes ``out_dir/validation.json``.
    """
    tuned = gains if isinstance(gains, gainsfile.GainsFile) else gainsfile.load(gains)
    plan_ = plan(tuned, options)
    predictor, note = load_predictor(tuned, options)
    if reanalyse:
        baseline, tuned_flight = flown(plan_, out_dir)
    else:
        baseline, tuned_flight = fly(plan_, out_dir, options, status=status, event=event)
    b_steps = steps_from_log(baseline.log, plan_.horizon_s)
    t_steps = steps_from_log(tuned_flight.log, plan_.horizon_s)
    result = compare(plan_, b_steps, t_steps, predictor=predictor, flights=(baseline, tuned_flight),
                     gains_path=tuned.path, no_prediction=note)
    _write(Path(out_dir) / "validation.json", json.dumps(result.to_json(), indent=1, allow_nan=False) + "\n")
    return result


def _write(path: Path, text: str) -> None:
    """Replace ``path`` atomically (:func:`sil.files.write_text_atomic`); an
    OSError is a one-line ValidationError."""
    try:
        write_text_atomic(path, text)
    except OSError as exc:
        raise ValidationError(f"{path}: cannot write: {exc.strerror or exc}") from None


def flown(plan_: Plan, out_dir: Path) -> tuple[FlightInfo, FlightInfo]:
    """The two sessions an earlier :func:`fly` left in ``out_dir`` (ValidationError
    if they are missing, failed, or flew another plan)."""
    out_dir = Path(out_dir)
    try:
        text = (out_dir / "validate.toml").read_text()
    except OSError:
        raise ValidationError(f"{out_dir}: no earlier validation here (no validate.toml)") from None
    if text != plan_.scenario_text:
        raise ValidationError(f"{out_dir}: the sessions here flew another plan (modes, axes, amplitude or "
                              f"airspeeds differ from these options)")
    infos = []
    for name in ("baseline", "tuned"):
        folder = out_dir / name
        try:
            summary = json.loads((folder / "summary.json").read_text())
            pushed = json.loads((folder / "pushed.json").read_text())
        except (OSError, json.JSONDecodeError):
            raise ValidationError(f"{folder}: no complete {name} session (summary.json, pushed.json)") from None
        if not summary.get("ok"):
            raise ValidationError(f"{folder}: the {name} session failed: {summary.get('reason')}")
        infos.append(FlightInfo(name, folder, folder / "session.mcap", True, str(summary.get("reason", "")),
                                float(summary.get("sim_time_s", 0.0)), float(summary.get("wall_time_s", 0.0)),
                                MappingProxyType({str(k): float(v) for k, v in pushed.items()})))
    return infos[0], infos[1]


# -- figures -------------------------------------------------------------------------


def figures(result: ValidationResult, out_dir: Path) -> list[Path]:
    """Step responses like the paper's Figs. 17-18: one PNG per axis, a panel per mode."""
    from . import plots

    paths = []
    for axis in VALIDATE_AXES:
        panels = []
        for a in result.axes:
            if a.axis != axis:
                continue
            curves = [plots.Curve("setpoint", a.tuned.t, a.tuned.setpoint, "setpoint"),
                      plots.Curve(f"{result.baseline_name} (flown)", a.baseline.t, a.baseline.y, "baseline"),
                      plots.Curve("tuned (flown)", a.tuned.t, a.tuned.y, "tuned")]
            if a.predicted_baseline is not None:
                curves.append(plots.Curve(f"{result.baseline_name} (model)", a.predicted_baseline.t,
                                          a.predicted_baseline.y, "baseline", dashed=True))
            if a.predicted_tuned is not None:
                curves.append(plots.Curve("tuned (model)", a.predicted_tuned.t, a.predicted_tuned.y, "tuned",
                                          dashed=True))
            imp = a.improvement_pct
            title = (f"{a.mode}: overshoot {_pct(imp['overshoot_pct'])}, rise {_pct(imp['rise_time'])}, "
                     f"peak {_pct(imp['peak_time'])}")
            panels.append(plots.Panel(title, tuple(curves)))
        if panels:
            paths.append(plots.step_figure(panels, Path(out_dir) / f"step-{axis}.png",
                                           f"{result.amplitude:g} rad {axis} step: {result.baseline_name} vs tuned "
                                           f"gains in the SIL (dashed: model prediction)", f"{axis} (rad)",
                                           amplitude=result.amplitude))
    return paths


def _pct(v: float | None) -> str:
    return "n/a" if v is None else f"{v:+.1f} %"
