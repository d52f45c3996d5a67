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
   autopilot over MAVLink (:func:`qpsil.push.push_gains`, every value verified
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
import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, Callable, Mapping, Sequence

from kernel import gainsfile
from kernel.files import write_text_atomic
from kernel.gains import Gains
from kernel.params import param_name
from kernel.testpoints import FORWARD_TEST_HEIGHT_M, FW_SETTLE_S, TRANSITION_HOLD_MPS
from sil.scenario import toml_step
from sil.wire.signing import load_key
from sysid.signals import DEFAULT_DELAY_S
from tuner import baselines
from tuner.profiles import QPSIL
from tuner.tuning import OPERATING_AIRSPEED

from .comparison import (
    FlightInfo,
    ValidationError,
    ValidationResult,
    compare,
    load_predictor,
    steps_from_log,
)
from .ensemble import averaged, repeats_for
from .paramclient import ClientConfig, ParamClient, PushError
from .push import check_against_autopilot, gain_values, push_gains

#: The autopilot's cruise airspeed (F_ASPD), m/s: a fixed-wing step at
#: another tuned airspeed sets it in the scenario.
CRUISE_MPS = OPERATING_AIRSPEED["fw"]

VALIDATE_AXES = ("roll", "pitch")
MODE_ORDER = ("quad", "transition", "fw")
#: Steady hover or cruise before each step, s. After a 0.2 rad step the
#: outer loops take 6-8 s to bring the vehicle back to steady flight (a quad
#: slides sideways and the position hold brings it back; in cruise the
#: heading hold turns back through about -0.35 rad of bank, and the
#: phugoid at 18 m/s has a period of about 8 s): with 4 s, the next step
#: started from that transient (measured in the SIL: |roll| 0.03-0.06 rad
#: and the airspeed still moving), differently in each flight.
SETTLE_S = 10.0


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
    predictions; ``methods``: other tuning methods to fly too
    (:mod:`qpsil.methodflights`), their gains from ``designs`` (a
    ``tune.json``; default ``tune.json`` or ``GAINS.tune.json`` beside the
    gains file).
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
    signing_key: Path | None = None  # the sessions' ground-link key (supervisor, autopilot, push)
    sensors: str = "typical"  # the flights' sensors: "typical" (the estimator flies) or "ideal" (the truth)
    methods: tuple[str, ...] = ()
    designs: Path | None = None
    turbulence: str = "none"  # MIL-F-8785C level the steps are flown in (kernel.state.TURBULENCE)
    repeats: int | None = None  # flights of each step, judged on their mean (None: qpsil.ensemble.repeats_for)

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
        from .methodflights import FLYABLE

        bad = [m for m in self.methods if m not in FLYABLE]
        if bad:
            raise ValidationError(f"cannot fly method {bad[0]!r}: choose from {', '.join(FLYABLE)}")
        object.__setattr__(self, "methods", tuple(dict.fromkeys(self.methods)))
        from kernel.state import TURBULENCE

        if self.turbulence not in TURBULENCE:
            raise ValidationError(f"turbulence must be one of {', '.join(TURBULENCE)}, got {self.turbulence!r}")
        if self.repeats is not None and (isinstance(self.repeats, bool) or not isinstance(self.repeats, int)
                                         or not 1 <= self.repeats <= 10):
            raise ValidationError(f"repeats must be an integer 1..10, got {self.repeats!r}")


# -- the plan ------------------------------------------------------------------------


@dataclass(frozen=True)
class Plan:
    """What both flights fly: (mode, axis) steps, gains per flight, the scenario.

    ``tuned_push`` and ``baseline_push`` are what each flight's autopilot is
    given, as gains files pushed by :func:`qpsil.push.push_gains`: the
    steps' gains with the tuned file's rate dampers (in ``[params]``, with
    the tuned file's own ``[params]`` for the tuned flight); "current" gives
    the dampers alone.
    """

    steps: tuple[tuple[str, str], ...]
    tuned: Mapping[tuple[str, str], gainsfile.GainsEntry]
    baseline: Mapping[tuple[str, str], Gains]
    baseline_name: str
    tuned_push: gainsfile.GainsFile
    baseline_push: gainsfile.GainsFile
    scenario_text: str
    horizon_s: float
    amplitude: float
    method_pushes: tuple[Any, ...] = ()

    @property
    def tuned_params(self) -> Mapping[str, float]:
        """The parameters the tuned flight's push writes."""
        return gain_values(self.tuned_push, QPSIL, {}).values

    @property
    def baseline_params(self) -> Mapping[str, float]:
        """The parameters the baseline flight's push writes."""
        return gain_values(self.baseline_push, QPSIL, {}).values


def select_steps(tuned: gainsfile.GainsFile, modes: Sequence[str] | None,
                 axes: Sequence[str] | None) -> tuple[tuple[str, str], ...]:
    """The (mode, axis) steps to fly: the tuned file's roll/pitch entries,
    restricted to ``modes``/``axes``. One-line error for a file of another
    axis set or a requested mode/axis it lacks."""
    where = tuned.path or "gains"
    have = tuned.by_key()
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
    from tuner.tuning import current_gains

    if against == "manual":
        return "manual", {k: baselines.PAPER_MANUAL[k[1]] for k in steps}, None
    if against == "current":
        return "current", {k: current_gains(*k)[0] for k in steps}, None
    path = Path(against)
    if not path.exists() and relative_to is not None and (relative_to / path).exists():
        path = relative_to / path
    other = gainsfile.load(path)
    have = other.by_key()
    missing = [f"{m}/{a}" for m, a in steps if (m, a) not in have]
    if missing:
        raise ValidationError(f"{path}: the baseline gains file has no {', '.join(missing)} gains "
                              f"(it has {', '.join(g.label for g in other.gains)})")
    return path.name, {k: have[k].gains.pid() for k in steps}, other


def _dampers(entries: Mapping[tuple[str, str], gainsfile.GainsEntry]) -> dict[str, float]:
    """The rate dampers the tuned gains were tuned with (entries that record one)."""
    return {param_name(m, a, "damp"): float(e.gains.damp) for (m, a), e in entries.items()
            if e.gains.damp is not None}


def validation_scenario(steps: Sequence[tuple[str, str]], *, amplitude: float = 0.2, horizon_s: float = 3.0,
                        settle_s: float = SETTLE_S, transition_mps: float = TRANSITION_HOLD_MPS,
                        cruise_mps: float = CRUISE_MPS, seed: int = 0, turbulence: str = "none",
                        repeats: int = 1) -> str:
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
        for m, axis in [s for s in steps for _ in range(repeats)]:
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
    wind = f'[wind]\nturbulence = "{turbulence}"\n\n' if turbulence != "none" else ""
    return "\n".join(head) + "\n\n" + wind + "".join(parts).rstrip("\n") + "\n"


def plan(tuned: gainsfile.GainsFile, options: ValidationOptions = ValidationOptions()) -> Plan:
    """Check the inputs and decide what both flights fly (nothing is flown)."""
    steps = select_steps(tuned, options.modes, options.axes)
    entries = tuned.by_key()
    rel = tuned.path.parent if tuned.path else None
    name, base, _ = baseline_gains(options.against, steps, relative_to=rel)
    horizon = options.horizon_s
    if horizon is None:
        v = tuned.provenance.get("step_duration_s")
        horizon = float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and 0.1 <= v <= 60 else 3.0
    used = {k: entries[k] for k in steps}
    dampers = _dampers(used)
    tuned_push = gainsfile.GainsFile(None, tuple(used.values()), MappingProxyType({**dampers, **tuned.params}),
                                     MappingProxyType({}))
    base_entries = () if name == "current" else tuple(
        gainsfile.GainsEntry(m, a, base[(m, a)].with_damp(used[(m, a)].gains.damp)) for m, a in steps)
    baseline_push = gainsfile.GainsFile(None, base_entries, MappingProxyType(dict(dampers)), MappingProxyType({}))
    for what, g in (("tuned", tuned_push), (name, baseline_push)):
        try:  # before anything flies: a gain the autopilot would refuse fails here, in one line
            check_against_autopilot(g, QPSIL)
        except PushError as exc:
            raise ValidationError(f"{tuned.path if what == 'tuned' else name} gains: {exc}") from None

    def airspeed(mode: str, default: float) -> float:
        vals = [g.airspeed_mps for (m, _), g in used.items() if m == mode and g.airspeed_mps]
        return float(vals[0]) if vals else default

    text = validation_scenario(steps, amplitude=options.amplitude, horizon_s=horizon, settle_s=options.settle_s,
                               transition_mps=airspeed("transition", TRANSITION_HOLD_MPS),
                               cruise_mps=airspeed("fw", CRUISE_MPS), seed=options.seed,
                               turbulence=options.turbulence,
                               repeats=options.repeats or repeats_for(options.turbulence))
    extra: tuple[Any, ...] = ()
    if options.methods:
        from .methodflights import load_designs, method_pushes

        designs = options.designs or _designs_beside(tuned)
        extra = tuple(method_pushes(load_designs(designs), options.methods, steps, base, dampers,
                                    {k: e.gains.damp for k, e in used.items()}))
    return Plan(steps, MappingProxyType(used), MappingProxyType(base), name, tuned_push, baseline_push, text,
                float(horizon), float(options.amplitude), extra)


def _designs_beside(tuned: gainsfile.GainsFile) -> Path:
    """The tuning comparison beside the gains file: GAINS.tune.json, else tune.json."""
    if tuned.path is None:
        raise ValidationError("flying other methods needs their designs: give the tune.json (--designs)")
    stem = tuned.path.name[:-5] if tuned.path.name.endswith(".toml") else tuned.path.name
    for candidate in (tuned.path.with_name(stem + ".tune.json"), tuned.path.with_name("tune.json")):
        if candidate.is_file():
            return candidate
    raise ValidationError(f"no tuning comparison beside {tuned.path} ({stem}.tune.json or tune.json): give --designs")


# -- flying --------------------------------------------------------------------------

StatusFn = Callable[[str, Mapping[str, Any]], None]


def push_hook(gains: gainsfile.GainsFile, pushed: dict[str, float],
              on_event: Callable[[str], None] | None = None,
              signing_key: bytes | None = None) -> Callable[[Mapping[str, str]], None]:
    """A supervisor ``before_release`` hook that pushes ``gains`` to the
    paused autopilot's GCS port (:func:`qpsil.push.push_gains`, qpsil's
    profile: all or nothing, verified) and records what was written."""

    def hook(ports: Mapping[str, str]) -> None:
        if not gains.gains and not gains.params:
            return
        gcs = ports.get("gcs")
        if not gcs:
            raise ValidationError(f"the autopilot reported no gcs port ({dict(ports)})")
        # no periodic heartbeat: the session's log would hold how long the push took
        with ParamClient.connect(to=gcs, on_event=on_event, signing_key=signing_key,
                                 config=ClientConfig(heartbeat_period_s=None)) as client:
            result = push_gains(client, gains, QPSIL)
        if not result.ok:
            raise ValidationError(f"pushing the gains failed: {result.message}")
        pushed.update({c.name: float(c.final if c.final is not None else c.requested) for c in result.changes})

    return hook


def fly(plan_: Plan, out_dir: Path, options: ValidationOptions = ValidationOptions(), *,
        status: StatusFn | None = None, event: Callable[[str, float, str], None] | None = None,
        extra: Sequence[tuple[str, gainsfile.GainsFile]] = ()) -> tuple[FlightInfo, ...]:
    """Fly the baseline and the tuned session (see the module doc), and a
    session per ``extra`` (name, gains to push: the other methods' gains);
    returns their info in that order. Parallel flights go two at a time
    (the machine's two cores).

    Raises ValidationError naming the flight if a session fails (its
    directory keeps the logs).
    """
    from sil.scenario import parse_scenario
    from sil.supervisor import Session, SessionConfig, run_cancellable

    out_dir = Path(out_dir)
    scenario = parse_scenario(plan_.scenario_text, str(out_dir / "validate.toml"))
    flights = (("baseline", plan_.baseline_push), ("tuned", plan_.tuned_push)) + tuple(extra)
    pushed: dict[str, dict[str, float]] = {name: {} for name, _ in flights}
    sessions = []
    for name, values in flights:
        cfg = SessionConfig(scenario=scenario, out_dir=out_dir / name, lockstep=True, seed=options.seed,
                            physics_rate_hz=options.physics_rate_hz, control_rate_hz=options.control_rate_hz,
                            gcs_targets=(), live=False, signing_key=options.signing_key, sensors=options.sensors)
        key = load_key(options.signing_key) if options.signing_key is not None else None
        kw: dict[str, Any] = {"before_release": push_hook(values, pushed[name], signing_key=key)}
        if status is not None:
            kw["status"] = (lambda s, name=name: status(name, s))
        if event is not None:
            kw["event"] = (lambda t, text, name=name: event(name, t, text))
        sessions.append((name, Session(cfg, **kw)))

    async def flights() -> list[Any]:
        if options.parallel:
            two = asyncio.Semaphore(2)

            async def one(s: Any) -> Any:
                async with two:
                    return await s.run()

            return list(await asyncio.gather(*(one(s) for _, s in sessions)))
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
    return tuple(infos)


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
    extra = [(m, push) for m, push, _ in plan_.method_pushes]
    if reanalyse:
        infos = flown(plan_, out_dir, tuple(m for m, _ in extra))
    else:
        infos = fly(plan_, out_dir, options, status=status, event=event, extra=extra)
    baseline, tuned_flight = infos[0], infos[1]
    b_steps = averaged(steps_from_log(baseline.log, plan_.horizon_s))
    t_steps = averaged(steps_from_log(tuned_flight.log, plan_.horizon_s))
    result = compare(plan_, b_steps, t_steps, predictor=predictor, flights=tuple(infos),
                     gains_path=tuned.path, no_prediction=note)
    if extra:
        from .methodflights import flown_methods

        result = dataclasses.replace(result, methods=flown_methods(infos[2:], plan_.method_pushes, plan_.steps,
                                                                   plan_.horizon_s))
    _write(Path(out_dir) / "validation.json", json.dumps(result.to_json(), indent=1, allow_nan=False) + "\n")
    return result


def _write(path: Path, text: str) -> None:
    """Replace ``path`` atomically (:func:`kernel.files.write_text_atomic`); an
    OSError is a one-line ValidationError."""
    try:
        write_text_atomic(path, text)
    except OSError as exc:
        raise ValidationError(f"{path}: cannot write: {exc.strerror or exc}") from None


def flown(plan_: Plan, out_dir: Path, extra: Sequence[str] = ()) -> tuple[FlightInfo, ...]:
    """The sessions an earlier :func:`fly` left in ``out_dir``, baseline,
    tuned and ``extra`` (ValidationError if they are missing, failed, or
    flew another plan)."""
    out_dir = Path(out_dir)
    try:
        text = (out_dir / "validate.toml").read_text()
    except OSError:
        raise ValidationError(f"{out_dir}: no earlier validation here (no validate.toml)") from None
    if text != plan_.scenario_text:
        raise ValidationError(f"{out_dir}: the sessions here flew another plan (modes, axes, amplitude or "
                              f"airspeeds differ from these options)")
    infos = []
    for name in ("baseline", "tuned", *extra):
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
    return tuple(infos)


# -- figures -------------------------------------------------------------------------


def figures(result: ValidationResult, out_dir: Path) -> list[Path]:
    """Step responses like the paper's Figs. 17-18: one PNG per axis, a panel per mode."""
    from tuner import plots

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
