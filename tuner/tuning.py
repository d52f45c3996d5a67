"""Tuning orchestration: from a model file to tuned gains with provenance.

``qpsil tune`` and ``qpsil autotune`` call :func:`tune_file`. For every
flight mode and axis to tune it

1. picks the model to tune on (:func:`select_models`): the model the file
   marks for the tuner if it marks one, else the per-mode model of that
   mode (RBF before ARX, single-axis before joint), else the unified model
   at the mode's operating airspeed;
2. closes the autopilot's own PID around it (:func:`build_loop`), with the
   autopilot's output limits, integrator limit and derivative cut-off, and
   the axis not tuned (in a joint roll+pitch model) held by fixed gains;
3. corrects the model by the held steps flown for it, if any
   (:mod:`tuner.stepfit`: effectiveness, delay and flight-path load), and
   finds the box DE searches (:mod:`tuner.bounds`: from the plant's margins
   by default, or the paper's);
4. runs differential evolution on the default step cost (Tables 5-6);
5. evaluates the comparison designs on the SAME model and cost: the paper's
   manual gains (Table 7), the autopilot's current defaults,
   Ziegler-Nichols from the model's ultimate gain, the PX4-style ARX pole
   placement (on the file's ARX model of that mode and axis, else on the
   tuning model linearised at trim), and DE;
6. keeps the model's predicted step response, metrics and margins of each,
   and says which tuned gain sits on a bound and why.

The tuned gains are rounded to float32 (the autopilot stores REAL32
parameters, so the number in the file is the number that flies) and scored
again as rounded. :meth:`TuningResult.gains_toml` writes them with their
provenance (model file hash, cost, DE settings, seed, qpsil version, damper
and airspeed per entry); there is no timestamp in it, so the same model and
seed give a byte-identical gains file.

Operating points. A unified model takes airspeed as an input; it is held at
:data:`OPERATING_AIRSPEED` of the mode (hover ~0, the transition test point
the step scenarios hold, the autopilot's cruise airspeed ``F_ASPD``) unless
the model entry's ``training`` records ``airspeed_mps``. The damper the
plant was identified with (``*_DAMP``) comes from the entry's ``training``
``damp`` if recorded, else the autopilot's default for that mode and axis
(the value the identification flights fly unless told otherwise); the
source is recorded in the provenance.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from kernel.gains import Gains
from kernel.testpoints import TRANSITION_HOLD_MPS
from sysid import modelfile
from tuner import baselines
from tuner.closedloop import (
    CMD_SUFFIX,
    ClosedLoop,
    PidOptions,
    exogenous_names,
    loop_names,
)

from .bounds import SOURCES as BOUND_SOURCES
from .bounds import Bounds, given_bounds, on_bounds, plant_bounds
from .cost import CostWeights, Robustness, StepObjective, StepTest
from .de import DESettings
from .de import tune as de_tune
from .errors import TunerError
from .margins import LoopMargins, MarginSpec
from .results import (  # noqa: F401  (re-exported: the tuner's results live there)
    AIRSPEED_MODES,
    REPORT_METRICS,
    AxisTuning,
    MethodResult,
    Prediction,
    TuningResult,
    calibration_from,
    calibration_json,
    predict,
    qpsil_version,
    write_atomic,
)
from .stepfit import Calibration, HeldStep, calibrate, calibrated

TUNE_MODES = ("quad", "transition", "fw")
TUNE_AXES = ("roll", "pitch")
METHODS = ("manual", "current", "ziegler-nichols", "arx", "de")
PREFER = ("auto", "per-mode", "unified")
HOLD = ("manual", "current")
#: Airspeed (m/s) a unified model is held at when tuning each mode: hover;
#: the held-transition test point of the step scenarios (step-roll,
#: step-pitch hold 11 m/s); the autopilot's cruise airspeed F_ASPD.
OPERATING_AIRSPEED: Mapping[str, float] = MappingProxyType({"quad": 0.0, "transition": TRANSITION_HOLD_MPS,
                                                            "fw": 18.0})
#: Key in a model file's ``meta`` where ``qpsil sysid`` may name, per
#: ``MODE/AXIS`` to tune, the model key the tuner should use.
MARKER_KEY = "tune_models"

#: progress(label, generation, generations, best_cost) -> stop?
Progress = Callable[[str, int, int, float], "bool | None"]


def autopilot_pid_options() -> PidOptions:
    """The attitude PIDs' settings as the autopilot flies them (autopilot.attitude)."""
    from autopilot.attitude import D_CUTOFF_HZ, I_LIMIT, OUT_LIMIT

    return PidOptions(out_min=-OUT_LIMIT, out_max=OUT_LIMIT, i_max=I_LIMIT, d_cutoff_hz=D_CUTOFF_HZ)


def current_gains(mode: str, axis: str) -> tuple[Gains, float]:
    """The autopilot's default (kp, ki, kd) and damper for ``mode``/``axis``."""
    from autopilot.config import DEFAULT_ATTITUDE
    from kernel.telemetry import Axis, regime_from_name

    kp, ki, kd, damp = DEFAULT_ATTITUDE[regime_from_name(mode)][Axis[axis.upper()]]
    return Gains(kp, ki, kd), float(damp)


def float32_gains(g: Gains) -> Gains:
    """``g`` rounded to float32, written as the shortest decimal that rounds
    back to the same float32 (what the autopilot stores and flies)."""
    return Gains(*(float(str(np.float32(v))) for v in (g.kp, g.ki, g.kd)))


# -- options -------------------------------------------------------------------------


@dataclass(frozen=True)
class TuneOptions:
    """Everything a tuning run depends on besides the model (validated once).

    ``de``: DE settings (Tables 5-6 by default, seed included); ``weights``
    and ``test``: the cost and the step it scores (0.2 rad, 3 s);
    ``robustness``: the plants and the load the step is also flown with
    (:class:`tuner.cost.Robustness`; ``tuner.cost.NOMINAL`` = the model
    alone); ``pid``:
    the PID's limits (the autopilot's); ``airspeed``: operating airspeed per
    mode for unified models, m/s; ``hold``: gains of the axis not tuned in a
    joint model ("manual" = Table 7, "current" = autopilot defaults);
    ``prefer``: which model when a mode has both a per-mode and a unified
    one ("auto" = the file's marker, else per-mode); ``zn_kp_max``: largest
    kp of the Ziegler-Nichols sweep (the autopilot's parameter range);
    ``compare``: the comparison methods to evaluate besides DE;
    ``margin``: the margins every design must keep (the cost's constraint
    and the plant's bounds; None: no constraint); ``bounds``: "plant" (the
    largest gains that keep ``margin``, :mod:`tuner.bounds`) or "paper"
    (``de``'s bounds); ``given_bounds``: gains whose bound in ``de`` was
    given explicitly and is kept with "plant" bounds too.
    """

    de: DESettings = DESettings()
    weights: CostWeights = CostWeights()
    test: StepTest = StepTest()
    robustness: Robustness = Robustness()
    pid: PidOptions = field(default_factory=autopilot_pid_options)
    airspeed: Mapping[str, float] = field(default_factory=dict)
    hold: str = "manual"
    prefer: str = "auto"
    zn_kp_max: float = 10.0
    compare: tuple[str, ...] = ("manual", "current", "ziegler-nichols", "arx")
    divergence_bound: float = 3.0
    margin: MarginSpec | None = MarginSpec()
    bounds: str = "plant"
    given_bounds: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for name, cls in (("de", DESettings), ("weights", CostWeights), ("test", StepTest),
                          ("robustness", Robustness), ("pid", PidOptions)):
            if not isinstance(getattr(self, name), cls):
                raise TunerError(f"TuneOptions.{name} must be a {cls.__name__}, got {type(getattr(self, name)).__name__}")
        air = {}
        for mode, v in dict(self.airspeed).items():
            if mode not in TUNE_MODES:
                raise TunerError(f"operating airspeed given for unknown mode {mode!r} (modes: {', '.join(TUNE_MODES)})")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise TunerError(f"operating airspeed of {mode} must be a finite number >= 0 m/s, got {v!r}")
            air[mode] = float(v)
        object.__setattr__(self, "airspeed", MappingProxyType(air))
        if self.hold not in HOLD:
            raise TunerError(f"hold must be one of {', '.join(HOLD)}, got {self.hold!r}")
        if self.margin is not None and not isinstance(self.margin, MarginSpec):
            raise TunerError(f"TuneOptions.margin must be a MarginSpec or None, got {type(self.margin).__name__}")
        if self.bounds not in BOUND_SOURCES:
            raise TunerError(f"bounds must be one of {', '.join(BOUND_SOURCES)}, got {self.bounds!r}")
        if self.bounds == "plant" and self.margin is None:
            raise TunerError("bounds from the plant need margins to keep (give a margin, or --bounds paper)")
        bad = [g for g in self.given_bounds if g not in ("kp", "ki", "kd")]
        if bad:
            raise TunerError(f"given_bounds names {bad[0]!r}: choose from kp, ki, kd")
        object.__setattr__(self, "given_bounds", tuple(self.given_bounds))
        if self.prefer not in PREFER:
            raise TunerError(f"prefer must be one of {', '.join(PREFER)}, got {self.prefer!r}")
        z = self.zn_kp_max
        if isinstance(z, bool) or not isinstance(z, (int, float)) or not math.isfinite(z) or z <= 0:
            raise TunerError(f"zn_kp_max must be a finite number > 0, got {z!r}")
        compare = tuple(self.compare)
        bad = [m for m in compare if m not in METHODS or m == "de"]
        if bad:
            raise TunerError(f"unknown comparison method {bad[0]!r} (choose from "
                             f"{', '.join(m for m in METHODS if m != 'de')})")
        object.__setattr__(self, "compare", tuple(m for m in METHODS if m in compare))

    def hold_gains(self, mode: str, axis: str) -> Gains:
        """Fixed gains of ``axis`` while the other axis of a joint model is tuned."""
        if self.hold == "manual" and axis in baselines.PAPER_MANUAL:
            return baselines.PAPER_MANUAL[axis]
        return current_gains(mode, axis)[0]


# -- which model ---------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ModelChoice:
    """The model one mode/axis is tuned on, and the ARX model for the ARX design.

    ``scope`` is "per-mode" or "unified"; ``reason`` says why this one.
    """

    mode: str
    axis: str
    key: str
    kind: str
    scope: str
    reason: str
    entry: modelfile.ModelEntry
    arx_key: str | None = None
    arx_entry: modelfile.ModelEntry | None = None

    @property
    def label(self) -> str:
        return f"{self.mode}/{self.axis}"

    @property
    def model(self) -> Any:
        return self.entry.model


def _key_mode(key: str) -> str:
    return key.split("/", 1)[0]


def _kind(entry: modelfile.ModelEntry) -> str:
    return "arx" if type(entry.model).__name__ == "ArxModel" else "rbf"


def _rank(key: str, entry: modelfile.ModelEntry) -> tuple[int, int, str]:
    """RBF before ARX, single-axis before joint, then by key (deterministic)."""
    return (0 if _kind(entry) == "rbf" else 1, len(entry.model.output_names), key)


def _candidates(mf: modelfile.ModelFile, scope_mode: str, axis: str, kind: str | None = None) -> list[str]:
    keys = [k for k in mf.keys() if _key_mode(k) == scope_mode and axis in loop_names(mf[k].model)
            and (kind is None or _kind(mf[k]) == kind)]
    return sorted(keys, key=lambda k: _rank(k, mf[k]))


def coverage(mf: modelfile.ModelFile) -> dict[str, tuple[str, ...]]:
    """Mode -> axes (roll, pitch) the file can tune, per-mode or through a unified model."""
    out: dict[str, tuple[str, ...]] = {}
    for mode in TUNE_MODES:
        axes = tuple(a for a in TUNE_AXES if _candidates(mf, mode, a) or _candidates(mf, "unified", a))
        if axes:
            out[mode] = axes
    return out


def select_models(mf: modelfile.ModelFile, *, modes: Sequence[str] | None = None,
                  axes: Sequence[str] | None = None, prefer: str = "auto") -> list[ModelChoice]:
    """The model each requested mode/axis is tuned on (see the module doc).

    ``modes``/``axes`` default to every mode/axis the file covers: the modes
    with per-mode models, and all three if it holds a unified model.
    TunerError (one line, naming the file and what it has) when a requested
    mode or axis has no model.
    """
    if prefer not in PREFER:
        raise TunerError(f"prefer must be one of {', '.join(PREFER)}, got {prefer!r}")
    have = ", ".join(mf.keys())
    cov = coverage(mf)
    for name, values, allowed in (("mode", modes, TUNE_MODES), ("axis", axes, TUNE_AXES)):
        for v in values or ():
            if v not in allowed:
                raise TunerError(f"cannot tune {name} {v!r}: choose from {', '.join(allowed)}")
    if modes is None:
        per_mode = [m for m in TUNE_MODES if any(_candidates(mf, m, a) for a in TUNE_AXES)]
        has_unified = any(_candidates(mf, "unified", a) for a in TUNE_AXES)
        modes = list(TUNE_MODES) if has_unified else per_mode
    if not modes:
        raise TunerError(f"{mf.path}: no roll or pitch attitude model to tune on (models: {have})")
    marker = mf.meta.get(MARKER_KEY) if isinstance(mf.meta.get(MARKER_KEY), Mapping) else {}
    out: list[ModelChoice] = []
    for mode in modes:
        mode_axes = list(axes) if axes is not None else list(cov.get(mode, ()))
        if not mode_axes:
            raise TunerError(f"{mf.path}: no model covers {mode} (models: {have})")
        for axis in mode_axes:
            out.append(_choose(mf, mode, axis, prefer, marker, have))
    return out


def _choose(mf: modelfile.ModelFile, mode: str, axis: str, prefer: str, marker: Mapping[str, Any],
            have: str) -> ModelChoice:
    label = f"{mode}/{axis}"
    per_mode = _candidates(mf, mode, axis)
    unified = _candidates(mf, "unified", axis)
    marked = marker.get(label)
    if prefer == "auto" and isinstance(marked, str):
        if marked not in mf.entries or axis not in loop_names(mf[marked].model):
            raise TunerError(f"{mf.path}: meta.{MARKER_KEY} names {marked!r} for {label}, "
                             f"which is not a model of that axis in the file (models: {have})")
        key, reason = marked, f"marked for the tuner in the model file (meta.{MARKER_KEY})"
    else:
        order = (unified + per_mode) if prefer == "unified" else (per_mode + unified)
        if prefer == "per-mode":
            order = per_mode
        if not order:
            want = {"per-mode": f"a {mode}/... model", "unified": "a unified model"}.get(prefer, "a model")
            raise TunerError(f"{mf.path}: no model for {label} ({want} with {axis} and {axis}{CMD_SUFFIX}; "
                             f"models: {have})")
        key = order[0]
        scope_text = "per-mode" if _key_mode(key) == mode else "unified"
        if prefer == "auto":
            reason = (f"{scope_text} model (no tuner marker in the file; per-mode models are preferred "
                      f"where present)")
        else:
            reason = f"{scope_text} model (--prefer {prefer})"
    entry = mf[key]
    scope = "unified" if _key_mode(key) == "unified" else "per-mode"
    arx_key = key if _kind(entry) == "arx" else None
    if arx_key is None:
        same = _candidates(mf, _key_mode(key), axis, "arx")
        other = _candidates(mf, mode if scope == "unified" else "unified", axis, "arx")
        arx_key = (same + other)[0] if same + other else None
    return ModelChoice(mode, axis, key, _kind(entry), scope, reason, entry,
                       arx_key, mf[arx_key] if arx_key else None)


# -- the surrogate ------------------------------------------------------------------


def _training_value(entry: modelfile.ModelEntry | None, name: str, mode: str, axis: str) -> float | None:
    """A number the model's training recorded: ``name`` as a number, or by axis / MODE/AXIS / mode."""
    if entry is None:
        return None
    v = entry.training.get(name)
    if isinstance(v, Mapping):
        for k in (axis, f"{mode}/{axis}", mode):
            if k in v:
                v = v[k]
                break
        else:
            return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return None
    return float(v)


def operating_airspeed(choice: ModelChoice, options: TuneOptions) -> float:
    """Airspeed of the mode's tuning point, m/s: ``options.airspeed`` if
    given for the mode, else the model's training record (``airspeed_mps``:
    a number for a per-mode model, by mode for a unified one), else
    :data:`OPERATING_AIRSPEED`."""
    if choice.mode in options.airspeed:
        return float(options.airspeed[choice.mode])
    v = _training_value(choice.entry, "airspeed_mps", choice.mode, choice.axis)
    if v is not None and (choice.scope == "per-mode" or isinstance(choice.entry.training.get("airspeed_mps"), Mapping)):
        return round(v, 2)  # a mean over the identification flight: cm/s is plenty
    return float(OPERATING_AIRSPEED[choice.mode])


def trim_command(entry: modelfile.ModelEntry | None, mode: str, axis: str) -> float:
    """The trim command (normalised) of ``axis`` in ``mode`` in the model's
    training record (``training.trim``: per segment, ``<axis>_cmd``; a
    unified model's segments filtered by mode), 0 if not recorded.

    The model works in deviation from trim, so the autopilot's output clip
    (-1..1 absolute) sits at -1 - trim .. 1 - trim in the model's units.
    """
    trims = entry.training.get("trim") if entry is not None else None
    if not isinstance(trims, Mapping):
        return 0.0
    vals = [t.get(f"{axis}{CMD_SUFFIX}") for label, t in trims.items()
            if isinstance(t, Mapping) and str(label).split(" ", 1)[0] == mode]
    vals = [float(v) for v in vals if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)]
    return float(np.mean(vals)) if vals else 0.0


def plant_damper(choice: ModelChoice) -> tuple[float, str]:
    """The rate damper the model was identified with, and where the number came from."""
    v = _training_value(choice.entry, "damp", choice.mode, choice.axis)
    if v is not None:
        return float(str(np.float32(v))), "model file"  # logged as float32: 0.100000001 is the 0.1 that flew
    return current_gains(choice.mode, choice.axis)[1], "autopilot default"


def build_loop(model: Any, mode: str, axis: str, options: TuneOptions, *, airspeed: float,
               hold: Mapping[str, Gains] | None = None, trim_cmd: float = 0.0) -> ClosedLoop:
    """The autopilot's PID closed around ``model`` for ``axis`` in ``mode``.

    Other loops of the model fly ``hold`` gains (default: ``options.hold``);
    a model input named ``airspeed`` is held at ``airspeed`` m/s. Any other
    input without a PID is refused with its name. ``trim_cmd``: the tuned
    axis's trim command, which shifts the PID's output limits into the
    model's deviation coordinates (one PID object serves every loop, so a
    held loop shares the tuned axis's shift).
    """
    loops = loop_names(model)
    if axis not in loops:
        raise TunerError(f"the model has no {axis} loop ({axis} from {axis}{CMD_SUFFIX}); its loops: {loops}")
    held = {n: (hold or {}).get(n) or options.hold_gains(mode, n) for n in loops if n != axis}
    exo = exogenous_names(model)
    unknown = [n for n in exo if n != "airspeed"]
    if unknown:
        raise TunerError(f"the model has inputs {unknown} that the tuner cannot hold (only airspeed is "
                         f"a known scheduling input)")
    sched = {"airspeed": float(airspeed)} if exo else {}
    return ClosedLoop(model, tuned=axis, hold=held, scheduling=sched, pid=options.pid.shifted(trim_cmd),
                      divergence_bound=options.divergence_bound)


# -- tuning --------------------------------------------------------------------------


def parameter_ranges(mode: str, axis: str) -> dict[str, tuple[float, float]]:
    """The autopilot's documented range of each gain of ``mode``/``axis``
    (``Q_RLL_P`` 0..10, ...): what a push would accept."""
    from autopilot.config import PARAMS
    from kernel.params import param_name

    spec = {p.name: p for p in PARAMS}
    out = {}
    for g in ("kp", "ki", "kd"):
        p = spec[param_name(mode, axis, g)]
        out[g] = (float(p.min), float(p.max))
    return out


def search_bounds(loop: ClosedLoop, options: TuneOptions, mode: str, axis: str) -> Bounds:
    """The box DE searches on ``loop`` (:mod:`tuner.bounds`), within the
    autopilot's parameter ranges."""
    given = {"kp": options.de.kp_bounds, "ki": options.de.ki_bounds, "kd": options.de.kd_bounds}
    if options.bounds == "paper":
        return given_bounds([given["kp"], given["ki"], given["kd"]])
    assert options.margin is not None
    margins = LoopMargins(loop, options.robustness.plants())
    return plant_bounds(margins, options.margin, {g: given[g] for g in options.given_bounds},
                        limits=parameter_ranges(mode, axis))


def tune_axis(choice: ModelChoice, options: TuneOptions = TuneOptions(), *,
              progress: Progress | None = None, held: Sequence[HeldStep] = ()) -> AxisTuning:
    """DE and the comparison designs for one mode/axis (see the module doc);
    ``held``: held steps flown for this mode/axis, to correct the model by."""
    mode, axis = choice.mode, choice.axis
    airspeed = operating_airspeed(choice, options)
    trim = trim_command(choice.entry, mode, axis)
    raw = build_loop(choice.model, mode, axis, options, airspeed=airspeed, trim_cmd=trim)
    cal = calibrate(raw, held) if held else Calibration()
    loop = calibrated(raw, cal)
    dropped = ()
    try:
        bounds = search_bounds(loop, options, mode, axis)
    except TunerError as exc:
        if cal.is_identity:
            raise TunerError(f"{choice.label}: {exc}") from None
        # A held step in gusts can fit the air, not the plant: a load no
        # stabilising design survives. The model as identified decides then.
        dropped = (f"the held-step correction ({cal}) leaves no P or PD design with {options.margin}: "
                   "not used (a fit of the gusts more likely than of the plant); tuned on the model as identified",)
        cal, loop = Calibration(), raw
        try:
            bounds = search_bounds(loop, options, mode, axis)
        except TunerError as again:
            raise TunerError(f"{choice.label}: {again}") from None
    settings = replace(options.de, kp_bounds=bounds.kp, ki_bounds=bounds.ki, kd_bounds=bounds.kd)
    objective = StepObjective(loop, options.test, options.weights, options.robustness, options.margin)

    def score(method: str, gains: Gains | None, note: str) -> MethodResult:
        if gains is None:
            return MethodResult(method, None, note)
        return MethodResult(method, gains, note,
                            predict(loop, gains, options.test, options.weights, options.robustness, options.margin))

    results: list[MethodResult] = []
    for method in options.compare:
        if method == "manual":
            if axis in baselines.PAPER_MANUAL:
                b = baselines.manual(axis)
                results.append(score("manual", b.gains, b.note))
            else:
                results.append(MethodResult("manual", None, f"the paper has no manual gains for {axis}"))
        elif method == "current":
            results.append(score("current", current_gains(mode, axis)[0],
                                 f"autopilot default {mode} {axis} gains"))
        elif method == "ziegler-nichols":
            b = baselines.ziegler_nichols(loop, kp_max=options.zn_kp_max)
            results.append(score("ziegler-nichols", b.gains, b.note))
        elif method == "arx":
            results.append(_arx(choice, loop, options, airspeed, score, bounds))

    label = choice.label
    de_progress = None
    if progress is not None:
        def de_progress(gen: int, gens: int, best: float, _gains: np.ndarray) -> bool | None:
            return progress(label, gen, gens, best)
    start = [m.gains.as_array() for m in results if m.gains is not None]
    de = de_tune(objective, settings, progress=de_progress, start=np.array(start) if start else None)
    tuned = float32_gains(de.gains)
    results.append(score("de", tuned, f"differential evolution ({settings.strategy}, "
                                      f"{settings.population} x {settings.generations}, seed {settings.seed})"
                                      + ("; stopped early" if de.stopped_early else "")))
    damp, damp_source = plant_damper(choice)
    ev = objective.evaluate(tuned)
    notes = dropped + on_bounds(tuned, bounds, ev.margins, options.margin)
    return AxisTuning(mode, axis, choice.key, choice.kind, choice.scope, choice.reason, choice.arx_key,
                      float(choice.model.dt), damp, damp_source, airspeed, trim,
                      MappingProxyType(dict(loop.hold)), tuple(results), de, cal, bounds, notes)


def _arx(choice: ModelChoice, loop: ClosedLoop, options: TuneOptions, airspeed: float,
         score: Callable[[str, Gains | None, str], MethodResult], box: Bounds) -> MethodResult:
    design = baselines.ArxDesign(bounds=box.as_tuple())
    if choice.arx_entry is not None:
        arx_loop = build_loop(choice.arx_entry.model, choice.mode, choice.axis, options, airspeed=airspeed,
                              trim_cmd=trim_command(choice.arx_entry, choice.mode, choice.axis))
        where = f"on the ARX model {choice.arx_key}"
    else:
        arx_loop = loop
        where = f"on the {choice.kind} model {choice.key} linearised at trim (no ARX model of {choice.label} in the file)"
    b = baselines.arx_design(arx_loop, design)
    return score("arx", b.gains, f"{b.note}; {where}")


def tune_choices(choices: Sequence[ModelChoice], model_path: Path, model_sha256: str,
                 options: TuneOptions = TuneOptions(), *, progress: Progress | None = None,
                 held: Mapping[str, Sequence[HeldStep]] | None = None) -> TuningResult:
    """Tune every chosen mode/axis (in the given order); ``held``: held
    steps by ``MODE/AXIS`` to correct each model by (:mod:`tuner.stepfit`)."""
    if not choices:
        raise TunerError("nothing to tune: no mode/axis selected")
    held = held or {}
    axes = tuple(tune_axis(c, options, progress=progress, held=held.get(c.label, ())) for c in choices)
    return TuningResult(Path(model_path), model_sha256, options, axes, qpsil_version())


def load_model_file(path: str | os.PathLike[str]) -> tuple[modelfile.ModelFile, str]:
    """The model file and the SHA-256 of its bytes (ModelFileError, one line, if unusable)."""
    mf = modelfile.load(path)
    return mf, modelfile.sha256_file(path)


def tune_file(path: str | os.PathLike[str], *, modes: Sequence[str] | None = None,
              axes: Sequence[str] | None = None, options: TuneOptions = TuneOptions(),
              progress: Progress | None = None, held: Mapping[str, Sequence[HeldStep]] | None = None
              ) -> TuningResult:
    """Load a model file and tune every requested mode/axis on it.

    ``modes``/``axes`` default to what the file covers (:func:`select_models`).
    The same file and options (seed included) give the same result and the
    same gains file, byte for byte.
    """
    mf, digest = load_model_file(path)
    choices = select_models(mf, modes=modes, axes=axes, prefer=options.prefer)
    return tune_choices(choices, Path(path), digest, options, progress=progress, held=held)
