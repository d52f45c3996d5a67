"""Validation on the firmware: ``qpsil validate GAINS --autopilot ardupilot
--profile ardupilot``.

The same proof as :mod:`qpsil.validation`, flown by ArduPlane SITL
(:mod:`sil.ardupilot.session`) instead of qpsil's autopilot:

1. **Plan.** The quad roll and pitch steps of the gains file (ArduPilot's
   steps are flown in hover), in the scenario :func:`qpsil.validation.
   validation_scenario` writes: take off, hover, a 0.2 rad step on each axis
   after :data:`qpsil.validation.SETTLE_S` of steady hover.
2. **Fly.** Two sessions: *stock* (ArduPilot's gains as the shipped
   parameter file leaves them: nothing pushed) and *tuned* (the gains
   pushed over MAVLink through :func:`qpsil.push.push_gains` with the
   ArduPilot profile, all or nothing, verified, before the flight). Both
   fly with input shaping off (``Q_A_RATE_FF_ENAB 0``: AC_AttitudeControl
   then puts the stick's attitude straight into its target instead of
   shaping it through ``Q_A_INPUT_TC``), so each step is a step. A step is
   the roll or pitch stick held at the demand in QSTABILIZE
   (:class:`sil.ardupilot.plane.Sticks`: 0.2 rad is 191 us of roll stick).
3. **Extract.** From each MCAP log: the tests the session recorded in its
   metadata (``ardupilot_tests``: onset as ArduPilot's RC_CHANNELS showed
   the stick, the demand as flown) and ArduPilot's ATTITUDE at 100 Hz
   over the horizon, in reference coordinates (the level demand before
   the step is 0). The parameters the flight flew (read from the vehicle
   after the push) must equal what was pushed. Each step's ``gains`` are
   qpsil's PID equivalent to the rate loop that flew
   (:meth:`tuner.profiles.CascadeProfile.equivalent`), ``damp`` folded
   into ``kd``.
4. **Compare.** The same metrics (:func:`tuner.stepmetrics.step_metrics`:
   overshoot, rise, peak, 2 % settling, steady error) and improvements as
   the SIL validation; no model prediction (the identified model is of
   qpsil's own loop).
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from types import MappingProxyType
from typing import Any, Callable, Mapping

import numpy as np

from kernel import gainsfile
from kernel.files import write_text_atomic
from tuner.profiles import ARDUPILOT
from tuner.stepmetrics import step_metrics

from .comparison import (
    COMPARED,
    AxisValidation,
    FlightInfo,
    FlownStep,
    ValidationError,
    ValidationResult,
    improvement,
    verdict,
)
from .paramclient import ParamClient
from .push import push_gains
from .validation import Plan, ValidationOptions, flown, select_steps, validation_scenario

STOCK = "stock"
#: Both flights: input shaping off (the stick's attitude goes straight into the target).
SHAPING_OFF: Mapping[str, float] = MappingProxyType({"Q_A_RATE_FF_ENAB": 0.0})
NO_PREDICTION = "no model prediction: the identified model is of qpsil's autopilot, not ArduPilot's loops"


def plan(tuned: gainsfile.GainsFile, options: ValidationOptions) -> Plan:
    """The quad roll/pitch steps to fly on ArduPilot (nothing is flown)."""
    modes = options.modes or ("quad",)
    if tuple(modes) != ("quad",):
        raise ValidationError("with --autopilot ardupilot the steps are flown in hover (QSTABILIZE): "
                              "validate --modes quad")
    steps = select_steps(tuned, ("quad",), options.axes)
    entries = tuned.by_key()
    used = {k: entries[k] for k in steps}
    horizon = options.horizon_s
    if horizon is None:
        v = tuned.provenance.get("step_duration_s")
        horizon = float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and 0.1 <= v <= 60 else 3.0
    tuned_push = gainsfile.GainsFile(None, tuple(used.values()), MappingProxyType(dict(tuned.params)),
                                     MappingProxyType({}))
    baseline_push = gainsfile.GainsFile(None, (), MappingProxyType({}), MappingProxyType({}))
    text = validation_scenario(steps, amplitude=options.amplitude, horizon_s=horizon, settle_s=options.settle_s,
                               seed=options.seed)
    return Plan(steps, MappingProxyType(used), MappingProxyType({}), STOCK, tuned_push, baseline_push, text,
                float(horizon), float(options.amplitude))


def push_hook(gains: gainsfile.GainsFile, pushed: dict[str, float], clamp: bool = False,
              notes: list[str] | None = None) -> Callable[[Mapping[str, str]], None]:
    """A session hook pushing ``gains`` to ArduPilot's second MAVLink port with
    the ArduPilot profile (the one route, :func:`qpsil.push.push_gains`)."""

    def hook(ports: Mapping[str, str]) -> None:
        if not gains.gains and not gains.params:
            return
        with ParamClient.connect(to=ports["gcs"]) as client:
            result = push_gains(client, gains, ARDUPILOT, clamp=clamp,
                                on_conversion=lambda c: notes.extend(c.notes) if notes is not None else None)
        if not result.ok:
            raise ValidationError(f"pushing the gains to ArduPilot failed: {result.message}")
        pushed.update({c.name: float(c.final if c.final is not None else c.requested) for c in result.changes})

    return hook


def fly(plan_: Plan, out_dir: Path, options: ValidationOptions, *, ardupilot_bin: Path | None = None,
        clamp: bool = False, status: Callable[[str, Mapping[str, Any]], None] | None = None,
        event: Callable[[str, float, str], None] | None = None) -> tuple[FlightInfo, FlightInfo]:
    """Fly the stock and the tuned session on ArduPilot SITL; their info."""
    from sil.ardupilot.session import ArduPilotSession
    from sil.scenario import parse_scenario
    from sil.supervisor import SessionConfig, run_cancellable

    out_dir = Path(out_dir)
    scenario = parse_scenario(plan_.scenario_text, str(out_dir / "validate.toml"))
    flights = (("baseline", plan_.baseline_push), ("tuned", plan_.tuned_push))
    pushed: dict[str, dict[str, float]] = {name: {} for name, _ in flights}
    sessions = []
    for name, gains in flights:
        cfg = SessionConfig(scenario=scenario, out_dir=out_dir / name, seed=options.seed, gcs_targets=(),
                            live=False, autopilot="ardupilot", ardupilot_bin=ardupilot_bin,
                            extra_params=dict(SHAPING_OFF))
        kw: dict[str, Any] = {"before_release": push_hook(gains, pushed[name], clamp)}
        if status is not None:
            kw["status"] = (lambda s, name=name: status(name, s))
        if event is not None:
            kw["event"] = (lambda t, text, name=name: event(name, t, text))
        sessions.append((name, ArduPilotSession(cfg, **kw)))

    async def flights() -> list[Any]:
        if options.parallel:
            return list(await asyncio.gather(*(s.run() for _, s in sessions)))
        return [await s.run() for _, s in sessions]

    out_dir.mkdir(parents=True, exist_ok=True)
    _write(out_dir / "validate.toml", plan_.scenario_text)
    try:
        results = run_cancellable(flights)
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


def steps_from_log(path: Path, horizon_s: float = 3.0, *, tail: float = 0.2) -> tuple[list[FlownStep], dict]:
    """The step tests of an ArduPilot session log, and the parameters it flew."""
    from sil.log.reader import LogReader

    reader = LogReader(path)
    meta = reader.metadata().get("session", {})
    try:
        tests = json.loads(meta.get("ardupilot_tests", "[]"))
        params = {k: float(v) for k, v in json.loads(meta.get("params", "{}")).items()}
    except (ValueError, TypeError, AttributeError):
        raise ValidationError(f"{path}: unreadable ardupilot_tests or params in the session metadata") from None
    if meta.get("autopilot") != "ardupilot":
        raise ValidationError(f"{path}: not an ArduPilot session (no autopilot = ardupilot in its metadata)")
    t, roll, pitch = [], [], []
    for rec in reader.messages("mavlink/ATTITUDE"):
        d = rec.data
        if d.get("_sysid") == 1 and d.get("_compid") == 1:
            t.append(d["time_boot_ms"] / 1000.0)
            roll.append(d["roll"])
            pitch.append(d["pitch"])
    ta, att = np.asarray(t), {"roll": np.asarray(roll), "pitch": np.asarray(pitch)}
    out = []
    for i, test in enumerate(tests):
        onset = test.get("t_onset")
        if onset is None:
            continue
        axis = test["axis"]
        k = int(np.searchsorted(ta, onset))
        end = int(np.searchsorted(ta, onset + horizon_s, side="right"))
        if end - k < 3:
            continue
        tt = ta[k:end] - onset
        y = att[axis][k:end]
        amplitude = float(test["amplitude_rad"])
        m = step_metrics(tt, y, amplitude, tail=tail).as_dict()
        try:
            gains, _ = ARDUPILOT.equivalent(("quad", axis), params)
        except KeyError as exc:
            raise ValidationError(f"{path}: the session metadata lacks {exc} (its flown parameters)") from None
        complete = float(test.get("t_end", onset)) - onset >= horizon_s - 0.02
        out.append(FlownStep("quad", axis, i, float(onset), amplitude, 0.0, float(y[0]), tt, y,
                             np.full_like(tt, amplitude), np.zeros_like(tt), gains, MappingProxyType(m), complete))
    return out, params


def compare(plan_: Plan, baseline: tuple[list[FlownStep], dict], tuned: tuple[list[FlownStep], dict],
            flights: tuple[FlightInfo, FlightInfo], gains_path: Path | None = None) -> ValidationResult:
    """Pair the flown steps per planned axis; check the tuned flight flew what was pushed."""
    for (steps, params), info in zip((baseline, tuned), flights):
        for name, value in info.pushed.items():
            have = params.get(name)
            if have is None or abs(float(np.float32(have)) - float(np.float32(value))) > 1e-6 * max(1.0, abs(value)):
                raise ValidationError(f"the {info.name} flight flew {name} = {have}, not the {value:g} pushed")

    def pick(steps: list[FlownStep], axis: str, flight: str) -> FlownStep:
        for s in steps:
            if s.axis == axis:
                return s
        raise ValidationError(f"the {flight} flight has no quad/{axis} step in its log "
                              f"(found: {', '.join(s.label for s in steps) or 'none'})")

    results = []
    for mode, axis in plan_.steps:
        b, t = pick(baseline[0], axis, "stock"), pick(tuned[0], axis, "tuned")
        imp = {m: improvement(b.metrics[m], t.metrics[m]) for m in COMPARED if m != "steady_state_error"}
        imp["steady_state_error"] = improvement(abs(b.metrics["steady_state_error"]),
                                                abs(t.metrics["steady_state_error"]))
        ver = {m: verdict(b.metrics[m], t.metrics[m], m) for m in COMPARED}
        results.append(AxisValidation(mode, axis, b, t, MappingProxyType(imp), MappingProxyType(ver), None, None,
                                      NO_PREDICTION))
    return ValidationResult(gains_path, STOCK, plan_.amplitude, plan_.horizon_s, tuple(results), tuple(flights), None)


def validate(gains: Path | gainsfile.GainsFile, out_dir: Path, options: ValidationOptions = ValidationOptions(), *,
             ardupilot_bin: Path | None = None, clamp: bool = False,
             status: Callable[[str, Mapping[str, Any]], None] | None = None,
             event: Callable[[str, float, str], None] | None = None, reanalyse: bool = False) -> ValidationResult:
    """Plan, fly both ArduPilot sessions (or, with ``reanalyse``, read the
    ones in ``out_dir``), extract and compare; writes ``validation.json``."""
    from sil.ardupilot.sitl import find_binary

    tuned = gains if isinstance(gains, gainsfile.GainsFile) else gainsfile.load(gains)
    plan_ = plan(tuned, options)
    if reanalyse:
        b_info, t_info = flown(plan_, out_dir)
    else:
        ARDUPILOT.check(plan_.tuned_push.gains)  # refusals before anything starts
        find_binary(ardupilot_bin)
        b_info, t_info = fly(plan_, out_dir, options, ardupilot_bin=ardupilot_bin, clamp=clamp, status=status,
                             event=event)
    result = compare(plan_, steps_from_log(b_info.log, plan_.horizon_s), steps_from_log(t_info.log, plan_.horizon_s),
                     (b_info, t_info), tuned.path)
    _write(Path(out_dir) / "validation.json", json.dumps(result.to_json(), indent=1, allow_nan=False) + "\n")
    return result


def _write(path: Path, text: str) -> None:
    try:
        write_text_atomic(path, text)
    except OSError as exc:
        raise ValidationError(f"{path}: cannot write: {exc.strerror or exc}") from None


__all__ = ["plan", "fly", "steps_from_log", "compare", "validate", "STOCK", "SHAPING_OFF"]
