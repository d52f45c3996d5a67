"""The batch SIL: short test flights in one process, no sockets, no processes.

A :class:`TestFlight` is a trimmed start in one mode (a hover, a held
transition, a cruise), a short steady hold, then a step or a doublet on one
axis, recorded for a few seconds: a 4-6 s flight. :class:`BatchSIL` flies it
with the same physics and the same controller code as a three-process
lockstep session, stepped directly: per control step it runs what the flight
process runs (:func:`sil.flight.step_messages`, then
:func:`sil.flight.applied_controls` on the reply and
:meth:`sil.fdm.FlightModel.run` of the same physics substeps) and what the
autopilot process runs (:func:`autopilot.step.control_step`: the estimator on the
step's ``HIL_SENSOR``, the control law, the mission) on the state
as the autopilot decodes it. Every message passes through its codec's
payload (:meth:`sil.wire.codec.FrameCodec.through`), so the float32 and
integer rounding is the wire's; the gains arrive as a push writes them
(qpsil's profile, float32 parameter values) and the flight is the
scenario's mission (:meth:`TestFlight.scenario_text`, the same text a
``qpsil run`` session flies), run by the autopilot's mission runner in
simulated time. tests/qpsil/test_batchsil.py flies one step both ways and
compares the records.

A held transition starts from a hover trim 30 m up and flies the
transition to its hold (the model trims hover and cruise only): about 5 s
more than the others.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np

from autopilot.config import PARAMS, CheckedParamStore
from autopilot.control import Autopilot
from autopilot.mission import Item, MissionRunner
from autopilot.step import control_step
from kernel import gainsfile
from kernel.dialect import mavlink
from kernel.gains import Gains
from kernel.params import float32, param_name
from kernel.state import InitialCondition, Wind
from kernel.telemetry import CTRL_FIELDS
from kernel.testpoints import FORWARD_TEST_HEIGHT_M, TRANSITION_HOLD_MPS
from sil.errors import PhysicsDiverged
from sil.flight import applied_controls, sensor_model, step_messages
from sil.flightconfig import FlightConfig
from sil.mission import scenario_items
from sil.scenario import parse_scenario, toml_step
from sil.wire.codec import FrameCodec
from sil.wire.messages import HIL_ACTUATORS, HIL_SENSOR, HIL_STATE, ActuatorCommand, SensorSample, StateSample
from sysid.signals import DEFAULT_DELAY_S

from .comparison import FlownStep, extract_steps
from .errors import AppError
from .variations import Variation, nominal

MODES = ("quad", "transition", "fw")
AXES = ("roll", "pitch", "yaw")
SIGNALS = ("step", "doublet")
#: The autopilot's cruise airspeed (F_ASPD), m/s.
CRUISE_MPS = 18.0
HOVER_HEIGHT_M = 10.0
_MISSION_ITEM = FrameCodec(mavlink.MAVLink_mission_item_int_message)
_N_CTRL = len(CTRL_FIELDS)


class BatchError(AppError):
    """A test flight cannot be flown as asked (one line: what and why)."""


#: s recorded after a step's onset: the tuner's step window
#: (``tuner.cost.StepTest().duration``, a test holds them equal), so the flown
#: cost of refinement and Monte Carlo scores the sag and the settling DE scored
HORIZON_S = 4.0


@dataclass(frozen=True)
class TestFlight:
    """One short test flight (validated once).

    ``mode`` quad (hover ``height_m``, default 10 m), transition (held at
    ``airspeed_mps``, default 11 m/s, 30 m up) or fw (cruise at
    ``airspeed_mps``, default F_ASPD 18 m/s, 30 m up); ``axis`` roll,
    pitch or yaw; ``signal`` step or doublet of ``amplitude`` rad on the
    attitude setpoint; ``settle_s`` of steady flight before the test (whose
    own 1 s quiet lead-in follows); ``horizon_s`` recorded after the onset.
    """

    __test__ = False  # not a pytest class, despite the name

    mode: str
    axis: str
    signal: str = "step"
    amplitude: float = 0.2
    horizon_s: float = HORIZON_S
    settle_s: float = 1.0
    airspeed_mps: float | None = None
    height_m: float | None = None

    def __post_init__(self) -> None:
        for name, allowed in (("mode", MODES), ("axis", AXES), ("signal", SIGNALS)):
            if getattr(self, name) not in allowed:
                raise BatchError(f"test flight {name} {getattr(self, name)!r} is not one of {', '.join(allowed)}")
        checks = (("amplitude", -0.6, 0.6), ("horizon_s", 0.5, 30.0), ("settle_s", 0.0, 60.0))
        for name, lo, hi in checks:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and lo <= v <= hi):
                raise BatchError(f"test flight {name} must be a number in {lo:g}..{hi:g}, got {v!r}")
        if self.amplitude == 0.0:
            raise BatchError("test flight amplitude must be non-zero (rad)")
        if self.airspeed_mps is not None and self.mode == "quad":
            raise BatchError("a quad test flight hovers: it takes no airspeed")
        if self.airspeed_mps is not None and not 5.0 <= self.airspeed_mps <= 40.0:
            raise BatchError(f"test flight airspeed {self.airspeed_mps!r} m/s is outside 5..40")
        if self.height_m is not None and not 2.0 <= self.height_m <= 500.0:
            raise BatchError(f"test flight height {self.height_m!r} m is outside 2..500")

    @property
    def label(self) -> str:
        return f"{self.mode}/{self.axis}"

    @property
    def height(self) -> float:
        if self.height_m is not None:
            return float(self.height_m)
        return HOVER_HEIGHT_M if self.mode == "quad" else FORWARD_TEST_HEIGHT_M

    @property
    def airspeed(self) -> float:
        """The hold (transition) or cruise (fw) airspeed, m/s; 0 in hover."""
        if self.mode == "quad":
            return 0.0
        if self.airspeed_mps is not None:
            return float(self.airspeed_mps)
        return TRANSITION_HOLD_MPS if self.mode == "transition" else CRUISE_MPS

    @property
    def initial(self) -> InitialCondition:
        if self.mode == "fw":
            return InitialCondition("cruise", height_m=self.height, airspeed_mps=self.airspeed)
        return InitialCondition("hover", height_m=self.height)

    @property
    def window_s(self) -> int:
        """The test item's duration: the lead-in, the horizon and one second more (whole s)."""
        return int(math.ceil(DEFAULT_DELAY_S + self.horizon_s + 1.0))

    def scenario_text(self, seed: int = 0, wind: Wind | None = None) -> str:
        """The flight as a scenario (TOML): what a ``qpsil run`` session flies
        (in ``wind``, if given: the batch SIL takes the wind from its variation)."""
        ic = self.initial
        head = ["[scenario]", f'name = "batch-{self.mode}-{self.axis}"',
                f'description = "qpsil batch SIL: {self.amplitude:g} rad {self.axis} {self.signal} in {self.mode}"',
                f"seed = {int(seed)}", "", "[initial]", f'kind = "{ic.kind}"', f"height_m = {ic.height_m!r}"]
        if ic.kind == "cruise":
            head.append(f"airspeed_mps = {ic.airspeed_mps!r}")
        if wind is not None and wind != Wind():
            head += ["", "[wind]", f"north_mps = {wind.north_mps!r}", f"east_mps = {wind.east_mps!r}",
                     f"down_mps = {wind.down_mps!r}", f'turbulence = "{wind.turbulence}"']
        body = toml_step("arm")
        if self.mode == "transition":
            body += toml_step("transition", hold_airspeed_mps=self.airspeed)
        if self.mode == "quad":
            body += toml_step("hover", duration_s=float(self.settle_s))
        elif self.mode == "fw" and abs(self.airspeed - CRUISE_MPS) > 1e-9:
            body += toml_step("cruise", duration_s=float(self.settle_s), airspeed_mps=self.airspeed)
        else:
            body += toml_step("cruise", duration_s=float(self.settle_s))
        body += toml_step("test", axis=self.axis, signal=self.signal, injection="setpoint",
                          amplitude=float(self.amplitude), duration_s=float(self.window_s))
        return "\n".join(head) + "\n\n" + body

    def to_json(self) -> dict[str, Any]:
        return {"mode": self.mode, "axis": self.axis, "signal": self.signal, "amplitude": self.amplitude,
                "horizon_s": self.horizon_s, "settle_s": self.settle_s, "airspeed_mps": self.airspeed,
                "height_m": self.height}


@dataclass(frozen=True, eq=False)
class FlightRecord:
    """What one test flight recorded: ``t`` (N,) s and the autopilot's
    ``ctrl`` records (N, len(CTRL_FIELDS)) as the log holds them (float32),
    one per control step; ``ok`` False with ``reason`` if the flight ended
    before its horizon (the mission stopped, the physics diverged);
    ``wall_s`` the time it took, ``cpu_s`` the CPU time of this process."""

    flight: TestFlight
    variation: Variation
    t: np.ndarray
    ctrl: np.ndarray
    ok: bool
    reason: str
    wall_s: float
    events: tuple[str, ...] = ()
    cpu_s: float = 0.0

    @property
    def sim_s(self) -> float:
        return float(self.t[-1] + (self.t[1] - self.t[0])) if len(self.t) > 1 else 0.0

    def step(self, truth: bool = False) -> FlownStep | None:
        """The step test as :func:`qpsil.comparison.extract_steps` reads it
        from a session log (None for a doublet, or if no step was flown):
        the attitude the autopilot flew on (its estimate), or with ``truth``
        the airframe's true attitude (the log's ``roll_true``, ...)."""
        if self.flight.signal != "step" or len(self.t) < 3:
            return None
        ctrl = self.ctrl
        if truth:
            ctrl = ctrl.copy()
            for name in ("roll", "pitch", "yaw", "p", "q", "r"):
                ctrl[:, CTRL_FIELDS.index(name)] = self.ctrl[:, CTRL_FIELDS.index(f"{name}_true")]
        steps = extract_steps(self.t, ctrl, horizon_s=self.flight.horizon_s)
        return steps[0] if steps else None


def gains_file(gains: Mapping[tuple[str, str], Gains] | gainsfile.GainsFile) -> gainsfile.GainsFile:
    """A gains file as a validation pushes it (``{(mode, axis): Gains}`` or
    a file): each entry's rate damper also in ``[params]`` (the plant the
    gains were tuned on), then the file's own ``[params]``."""
    if isinstance(gains, gainsfile.GainsFile):
        entries, params = gains.gains, dict(gains.params)
    else:
        entries, params = tuple(gainsfile.GainsEntry(m, a, g) for (m, a), g in gains.items()), {}
    dampers = {param_name(e.mode, e.axis, "damp"): float(e.gains.damp) for e in entries if e.gains.damp is not None}
    return gainsfile.GainsFile(None, tuple(entries), MappingProxyType({**dampers, **params}), MappingProxyType({}))


def push_values(gains: gainsfile.GainsFile | Mapping[tuple[str, str], Gains] | None) -> dict[str, float]:
    """The parameter values a push of ``gains`` (as :func:`gains_file`
    makes it) writes to qpsil's autopilot (:func:`qpsil.push.gain_values`,
    qpsil's profile), as PARAM_SET carries them (float32)."""
    from tuner.profiles import QPSIL

    from .push import gain_values

    if gains is None:
        return {}
    return {name: float32(v) for name, v in gain_values(gains_file(gains), QPSIL, {}).values.items()}


def _wire_items(flight: TestFlight, seed: int) -> list[Item]:
    """The flight's mission items as the autopilot stores them after an upload."""
    scenario = parse_scenario(flight.scenario_text(seed), f"<batch {flight.label}>")
    out = []
    for seq, item in enumerate(scenario_items(scenario)):
        msg = item.to_mavlink(seq)
        out.append(Item.from_message(_MISSION_ITEM.through(*(getattr(msg, n) for n in msg.fieldnames))))
    return out


class BatchSIL:
    """One JSBSim quadplane and, per flight, a fresh autopilot: flies
    :class:`TestFlight` s one after another (see the module doc). Reuses
    the model between flights (its trims are cached per airframe)."""

    def __init__(self, *, physics_rate_hz: float = 400.0, control_rate_hz: float = 100.0,
                 aircraft_dir: Path | None = None) -> None:
        from sil.fdm import FlightModel

        self.physics_rate_hz = float(physics_rate_hz)
        self.control_rate_hz = float(control_rate_hz)
        self.model = FlightModel(aircraft_dir, physics_rate_hz=self.physics_rate_hz)
        self._state = FrameCodec(HIL_STATE)
        self._sensor = FrameCodec(HIL_SENSOR)
        self._reply = FrameCodec(HIL_ACTUATORS)

    def fly(self, flight: TestFlight, gains: gainsfile.GainsFile | Mapping[tuple[str, str], Gains] | None = None,
            variation: Variation | None = None, *, params: Mapping[str, float] | None = None,
            max_s: float = 90.0) -> FlightRecord:
        """Fly ``flight`` with ``gains`` pushed (and ``params``) in ``variation``'s
        world (default: nominal); at most ``max_s`` simulated seconds."""
        t0, c0 = time.perf_counter(), time.process_time()
        var = variation if variation is not None else nominal()
        model = self.model
        cfg = FlightConfig(physics_rate_hz=self.physics_rate_hz, control_rate_hz=self.control_rate_hz,
                           ic=flight.initial, wind=var.wind, seed=var.seed)
        # the flight process at start-up: the model trimmed at the initial condition, the trim held
        model.set_properties(var.properties(model.defined_value))
        model.reset(cfg.ic, cfg.wind, seed=cfg.seed)
        sensors = sensor_model(var.sensors(), cfg.seed, cfg.control_period_s)
        held = tuple(float(u) for u in model.trim_controls)
        model.set_controls(held)
        # the autopilot process: defaults, then what was pushed before the release
        store = CheckedParamStore(PARAMS)
        dt = cfg.control_period_s
        ap = Autopilot(store.config(), dt)
        # as a session: with the ideal sensors the autopilot flies the truth (AHRS_SRC 0)
        values = {**({"AHRS_SRC": 0.0} if sensors.ideal else {}), **push_values(gains),
                  **{k: float32(v) for k, v in (params or {}).items()}}
        for name, value in values.items():
            store.set(name, value)
        if values:
            ap.set_config(store.config())
        runner = MissionRunner(ap)
        items = _wire_items(flight, var.seed)
        runner.replace(items)
        runner.start(0.0, float(len(items) - 1))

        n_max = int(round(max_s * self.control_rate_hz))
        n_horizon = int(round(flight.horizon_s * self.control_rate_hz))
        t = np.zeros(n_max)
        ctrl = np.zeros((n_max, _N_CTRL), dtype=np.float32)
        through_state, through_sensor, through_reply = self._state.through, self._sensor.through, self._reply.through
        test = ap.test
        onset = -1
        ok, reason = False, f"no step within {max_s:g} s"
        events: list[str] = []
        substeps = cfg.substeps
        k = 0
        try:
            while k < n_max:
                t_us = cfg.time_usec(k)
                s = model.state()
                sensor_args, state_args = step_messages(s, sensors, t_us)
                state = StateSample.decode(through_state(*state_args))
                try:
                    sample: SensorSample | None = SensorSample.decode(through_sensor(*sensor_args))
                except (ValueError, OverflowError):  # as the process: a reading it cannot decode is none
                    sample = None
                reply = control_step(ap, runner, state, sample)
                t[k] = t_us * 1e-6
                ctrl[k] = ap.ctrl[:_N_CTRL]
                if ap.modes.events:
                    events += [text for _, text in ap.modes.events]
                    ap.modes.events.clear()
                runner.outbox.clear()
                if onset < 0 and test.active and test.value != 0.0:
                    onset = k
                k += 1
                if onset >= 0 and k >= onset + n_horizon + 1:
                    ok, reason = True, ""
                    break
                if not runner.running and onset < 0:
                    reason = f"mission stopped before the test: {events[-1] if events else 'no reason given'}"
                    break
                held, u = applied_controls(ActuatorCommand.decode(through_reply(*reply)), held)
                model.set_controls(u)
                model.run(substeps)
        except PhysicsDiverged as exc:
            reason = f"physics diverged: {exc}"
        except ValueError as exc:  # a state that cannot be sent
            reason = f"physics diverged: {exc}"
        if onset >= 0 and not ok and not reason.startswith("physics"):
            ok = True  # the step was flown; the record may end short of the horizon
        return FlightRecord(flight, var, t[:k].copy(), ctrl[:k].astype(np.float64), ok, reason,
                            time.perf_counter() - t0, tuple(events), time.process_time() - c0)


_LOCAL = threading.local()


def shared(physics_rate_hz: float = 400.0, control_rate_hz: float = 100.0) -> BatchSIL:
    """This thread's :class:`BatchSIL` for these rates (a JSBSim instance
    is neither cheap to load nor safe to share between threads; a worker
    keeps one per thread across its flights)."""
    key = (float(physics_rate_hz), float(control_rate_hz))
    cache = getattr(_LOCAL, "sims", None)
    if cache is None:
        cache = _LOCAL.sims = {}
    sim = cache.get(key)
    if sim is None:
        sim = cache[key] = BatchSIL(physics_rate_hz=physics_rate_hz, control_rate_hz=control_rate_hz)
    return sim


@dataclass(frozen=True, eq=False)
class Outcome:
    """A flight boiled down to what a campaign keeps (small enough to ship
    between processes): the step's metrics and its cost (the tuner's cost,
    :func:`tuner.cost.step_cost`, of the flown metrics; a failed flight costs
    what a diverged candidate does), its true response over the horizon
    (``y`` rad from the reference, float32, at the control rate from the onset),
    the variation, ``ok``/``reason``, simulated, wall and CPU seconds."""

    label: str
    variation: Variation
    ok: bool
    reason: str
    cost: float
    metrics: Mapping[str, float] = field(default_factory=dict)
    y: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.float32))
    sim_s: float = 0.0
    wall_s: float = 0.0
    cpu_s: float = 0.0


def flown_cost(step: FlownStep | None, horizon_s: float) -> float:
    """The tuner's cost of a flown step (the weights DE scores the model
    with); a missing step costs the most a diverged candidate can."""
    from autopilot.attitude import OUT_LIMIT
    from tuner.cost import CostWeights, StepTest, cost_cap, step_cost
    from tuner.stepmetrics import step_metrics

    if step is None:
        return 3.0 * cost_cap(CostWeights(), horizon_s)
    m = step_metrics(step.t, step.y, step.amplitude, u=step.u, saturated=np.abs(step.u) >= OUT_LIMIT - 1e-9,
                     tail=StepTest().tail)
    return float(step_cost(m))


def outcome(rec: FlightRecord) -> Outcome:
    """The :class:`Outcome` of a flight record: the metrics of the
    airframe's true attitude (what the aircraft did, whatever its sensors
    made the estimate say)."""
    step = rec.step(truth=True) if rec.ok else None
    label = rec.flight.label
    why = rec.reason
    if step is not None and not step.complete:  # the test ended early (aborted past SID_ABORT_ANG, ...)
        ended = [e for e in rec.events if e.startswith(f"test {step.test_id} end")]
        why, step = (ended[0] if ended else "the test ended before the horizon"), None
    cost = flown_cost(step, rec.flight.horizon_s)
    if step is None:
        why = why or ("a doublet has no step metrics" if rec.flight.signal != "step" else "no step flown")
        return Outcome(label, rec.variation, False, why, cost, sim_s=rec.sim_s, wall_s=rec.wall_s, cpu_s=rec.cpu_s)
    m = {k: float(v) for k, v in step.metrics.items()}
    return Outcome(label, rec.variation, True, "", cost, MappingProxyType(m), step.y.astype(np.float32),
                   rec.sim_s, rec.wall_s, rec.cpu_s)


__all__ = ["BatchSIL", "TestFlight", "gains_file", "FlightRecord", "Outcome", "outcome", "flown_cost", "push_values", "shared", "BatchError"]
