"""The SIL flight process: the JSBSim quadplane behind a MAVLink/UDP server.

Run as ``python -m sil.flight`` (see ``--help``). It steps a
:class:`sil.fdm.FlightModel` at the physics rate and talks to one autopilot
at the control rate over the SIL link (CONTRACTS.md, "SIL link"):

* every control period it sends ONE datagram ``[HIL_SENSOR,
  HIL_STATE_QUATERNION]`` stamped with the simulation time ``time_usec``
  (step k at ``round(k * 1e6 / control_rate)``; t = 0 at the initial
  condition), see :mod:`sil.wire.messages` and :mod:`sil.sensors`;
* it applies ``controls[0:8]`` of the ``HIL_ACTUATOR_CONTROLS`` it gets back
  (channel map of :mod:`kernel.channels`). A channel that is NaN, infinite or
  out of range keeps its last good value and is counted per channel and per
  kind. A reply without ``MAV_MODE_FLAG_SAFETY_ARMED`` turns the lift
  motors and the pusher off (surfaces still follow), as PX4's simulators do.
  Until the first reply the model's trim controls are held.

With ``--backend ardupilot-json`` the process serves ArduPilot SITL's JSON
physics interface instead (:mod:`sil.ardupilot.backend`, UDP 9002 by
default). The autopilot is ``--autopilot``, or else the first sender of a HEARTBEAT
that is not a ground station. Replies from any other address are dropped
and counted (``foreign``).

Clocks
------
Lockstep (default): the physics advances one control period only when the
``HIL_ACTUATOR_CONTROLS`` echoing the last state's ``time_usec`` has
arrived. The state is resent (the identical datagram) after every
``--resend`` s of silence; after ``--timeout`` s without the reply the run
ends with :class:`~sil.errors.LinkTimeout` (exit 3). Deterministic: the
sequence of states depends only on the configuration, the seed and the
autopilot's replies, never on timing.

Real time (``--realtime``): control step k starts at wall time
``t0 + k * period / speed``; the physics advances with the latest good
actuator values whatever has arrived. Reply counters, per state sent:

* ``accepted``: the reply echoed the state sent at the start of the current
  period and arrived before the next state was due (on time);
* ``missing``: the period ended without its reply (the held values flew the
  next period); counted when the next state is sent;
* ``late``: a reply for an earlier state than the latest one, arriving after
  its period ended (so already counted missing). It is still applied if it
  is newer than the values held, being the freshest the autopilot has said;
* ``overruns``: periods the flight itself started more than one period
  behind schedule (the machine cannot keep up with ``--speed``); after
  ``_SLIP_PERIODS`` periods behind, the schedule is re-anchored to now and
  ``clock_slips`` counted, instead of sprinting to catch up.

In both clocks: ``duplicate`` = a second reply to the state already
answered, ``stale`` = a reply to an older state than that, ``unexpected`` =
a reply to a state never sent (from the future).

Pause
-----
``--paused`` holds before t = 0 until a ``COMMAND_LONG``
``MAV_CMD_DO_PAUSE_CONTINUE`` with ``param1 = 1`` arrives (``param1 = 0``
pauses again, at the next step boundary); each is answered with
``COMMAND_ACK`` to its sender. With ``--control ADDR`` (the supervisor
passes its own) only that address and the autopilot may pause or continue:
the same command from anywhere else is dropped unanswered and counted
(``commands_foreign``). While paused the lockstep timeout does not run.
Other commands get ``MAV_RESULT_UNSUPPORTED``; ``PING`` requests are
answered. A ``HEARTBEAT`` (component 25) goes to the autopilot and to
command senders once per wall-clock second while the flight waits or is
paused (and in real time); a lockstep run sends it to the autopilot alone,
once per simulated second, before that second's state, so it is part of
the deterministic log. A pause that arrives in the datagram of a reply
holds before the next step: that is how the autopilot ends a lockstep
session at a simulated instant (``python -m autopilot --end-after-mission``).

Exit codes
----------
0 the ``--duration`` was flown or SIGTERM/SIGINT/stop() ended the run;
1 a link or model error; 2 a bad command line or an initial condition that
cannot be trimmed; 3 lockstep timeout;
4 the physics diverged (:class:`~sil.errors.PhysicsDiverged`, the message
names the simulation time and the state). Every exit (but 2) prints a
summary on stderr and writes ``--stats`` (JSON: counters, ``exit_reason``).
"""

from __future__ import annotations

import math
import signal
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol, Sequence

from kernel import channels
from kernel.dialect import Message, mavlink
from kernel.errors import ConfigError, QpsilError
from kernel.files import write_json_atomic
from kernel.state import InitialCondition, VehicleState, Wind
from sil.errors import ModelError, PhysicsDiverged
from sil.wire.errors import LinkError, LinkTimeout
from sil.wire.ids import FLIGHT_COMPONENT, VEHICLE_SYSTEM
from sil.wire.link import Address, Link, format_endpoint, resolve
from sil.wire.messages import (
    HIL_ACTUATORS,
    HIL_SENSOR,
    HIL_STATE,
    ActuatorCommand,
    ChannelFault,
    state_fields,
)

from .airframe import Airframe
from .flightconfig import EXIT_USAGE, FlightConfig, parse_args
from .seeds import rng_for
from .sensors import SENSOR_SPECS, SensorModel

EXIT_OK, EXIT_ERROR, EXIT_TIMEOUT, EXIT_DIVERGED = 0, 1, 3, 4


_HEARTBEAT_PERIOD_S = 1.0
_POLL_MAX_S = 0.05  # longest blocking wait, so stop() and heartbeats are timely
_SLIP_PERIODS = 50
_MAX_GCS = 4
# Decoded on the SIL link; the autopilot's per-step telemetry (which its tap
# copies to the logger) is skipped undecoded.
_ACCEPT_IDS = (mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS, mavlink.MAVLINK_MSG_ID_HEARTBEAT,
               mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_PING)


class Model(Protocol):
    """What the flight needs of :class:`sil.fdm.FlightModel`."""

    trim_controls: tuple[float, ...]
    time_s: float

    def reset(self, ic: InitialCondition, wind: Wind = ..., seed: int = 0) -> None: ...
    def set_controls(self, u: Sequence[float]) -> None: ...
    def run(self, n_steps: int) -> None: ...
    def state(self) -> VehicleState: ...


def _per_channel() -> list[int]:
    return [0] * channels.N_CHANNELS


@dataclass
class FlightCounters:
    """Everything the flight counts; see the module docstring for meanings."""

    steps: int = 0
    physics_steps: int = 0
    physics_wall_s: float = 0.0
    states_sent: int = 0
    accepted: int = 0
    late: int = 0
    missing: int = 0
    duplicate: int = 0
    stale: int = 0
    unexpected: int = 0
    foreign: int = 0
    disarmed: int = 0
    resends: int = 0
    overruns: int = 0
    clock_slips: int = 0
    controls_nan: list[int] = field(default_factory=_per_channel)
    controls_inf: list[int] = field(default_factory=_per_channel)
    controls_out_of_range: list[int] = field(default_factory=_per_channel)
    commands_accepted: int = 0
    commands_unsupported: int = 0
    commands_denied: int = 0
    commands_not_for_us: int = 0
    commands_foreign: int = 0
    pings_answered: int = 0
    heartbeats_received: int = 0


_THRUST = (*channels.MOTORS, channels.PUSHER)


def _disarmed(u: tuple[float, ...]) -> tuple[float, ...]:
    """``u`` with the lift motors and the pusher off; the surfaces follow."""
    out = list(u)
    for ch in _THRUST:
        out[ch] = 0.0
    return tuple(out)


class _Stopped(Exception):
    """Internal: stop() was called (or a signal arrived)."""


# -- the server ----------------------------------------------------------------


class FlightServer:
    """The flight process's logic: one FlightModel, one Link, one autopilot.

    Construct, then :meth:`run` (blocking; returns the exit code); another
    thread or a signal handler may call :meth:`stop`. :meth:`stats` and
    :meth:`summary` report what happened; :meth:`close` frees the socket.
    ``model`` replaces the bundled JSBSim quadplane (any object with the
    FlightModel API).
    """

    def __init__(self, config: FlightConfig, model: Model | None = None) -> None:
        self.config = config
        if model is None:
            from .fdm import FlightModel  # the JSBSim import is the slow part

            airframe = Airframe.draw(rng_for(config.seed, "airframe")) if config.airframe == "varied" else None
            model = FlightModel(config.aircraft_dir, physics_rate_hz=config.physics_rate_hz, airframe=airframe)
        self.model = model
        try:
            model.reset(config.ic, config.wind, seed=config.seed)
        except ConfigError as exc:  # e.g. a cruise below the stall speed: no trim
            raise ConfigError(f"--ic {config.ic.to_arg()}: {exc}") from None
        spec = SENSOR_SPECS[config.sensors]()
        self.sensors = SensorModel(spec, None if spec.is_ideal else rng_for(config.seed, "sensors"),
                                   dt=config.control_period_s)
        self.link = Link("sil", config.bind, system_id=VEHICLE_SYSTEM, component_id=FLIGHT_COMPONENT,
                         accept_ids=_ACCEPT_IDS)
        self.link.fast_decode(HIL_ACTUATORS)
        self.address: Address = self.link.address
        # Replies are matched by source address, which arrives numeric.
        self.peer: Address | None = None
        self.control: Address | None = None  # who may pause and continue (None: anyone)
        try:
            if config.autopilot is not None:
                self.peer = resolve(config.autopilot, what="--autopilot")
            if config.control is not None:
                self.control = resolve(config.control, what="--control")
        except LinkError as exc:
            self.link.close()
            raise ConfigError(str(exc)) from None
        self.gcs: list[Address] = []  # command senders, who also get our HEARTBEAT
        self.counters = FlightCounters()
        self.paused = config.paused
        self.step = 0
        self.exit_code: int | None = None
        self.exit_reason = "not started"
        self.error: str = ""
        self._stop_reason: str | None = None
        self._held: tuple[float, ...] = tuple(float(u) for u in model.trim_controls)
        model.set_controls(self._held)
        self._armed = True
        self._sent_usec = -1  # time_usec of the latest state sent
        self._applied_usec = -1  # time_usec of the reply whose values are held
        self._datagram = b""
        self._last_state: VehicleState | None = None
        self._next_heartbeat = 0.0
        self._steps_per_s = max(1, round(config.control_rate_hz))
        self._wall_start = 0.0
        self._wall_first_state = 0.0
        self._wall_end = 0.0

    # -- control -------------------------------------------------------------
    def stop(self, reason: str = "stopped") -> None:
        """End :meth:`run` at the next step boundary (thread- and signal-safe)."""
        if self._stop_reason is None:
            self._stop_reason = reason

    def run(self) -> int:
        """Fly until the duration, stop(), a timeout or a divergence; the exit code."""
        cfg = self.config
        self._wall_start = time.monotonic()
        try:
            self._wait_until_ready()
            if cfg.lockstep:
                self._run_lockstep()
            else:
                self._run_realtime()
            self.record_exit(EXIT_OK, "duration reached")
        except _Stopped:
            self.record_exit(EXIT_OK, self._stop_reason or "stopped")
        except LinkTimeout as exc:
            self.record_exit(EXIT_TIMEOUT, "lockstep timeout", str(exc))
        except PhysicsDiverged as exc:
            self.record_exit(EXIT_DIVERGED, "physics diverged", str(exc))
        except (LinkError, ModelError) as exc:
            self.record_exit(EXIT_ERROR, type(exc).__name__, str(exc))
        return self.exit_code  # type: ignore[return-value]

    def record_exit(self, code: int, reason: str, error: str = "") -> None:
        """Set the exit code, reason and error line (run() does; main() on a crash)."""
        self.exit_code, self.exit_reason, self.error = code, reason, error
        self._wall_end = time.monotonic()

    def close(self) -> None:
        self.link.close()

    def __enter__(self) -> "FlightServer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def sim_time_s(self) -> float:
        return self.config.time_usec(self.step) * 1e-6

    # -- the two clocks ------------------------------------------------------
    def _run_lockstep(self) -> None:
        end_step = self._end_step()
        while True:
            self._send_state()
            if self.step >= end_step:
                return
            self._await_reply()
            if self.paused:
                self._hold_paused()
            self._advance()

    def _run_realtime(self) -> None:
        cfg = self.config
        end_step = self._end_step()
        c = self.counters
        period = cfg.control_period_s / cfg.speed  # wall s per control step
        t0, k0 = time.monotonic(), self.step
        while True:
            if self._sent_usec > self._applied_usec:
                c.missing += 1  # the period of the previous state ended unanswered
            self._send_state()
            if self.step >= end_step:
                return
            deadline = t0 + (self.step + 1 - k0) * period
            while True:
                if self._stop_reason is not None:
                    raise _Stopped
                now = time.monotonic()
                if now >= self._next_heartbeat:
                    self._heartbeat(now)
                if now >= deadline:
                    break
                self._poll(min(deadline - now, _POLL_MAX_S))
            if self.paused:
                self._hold_paused()
                t0, k0 = time.monotonic(), self.step + 1
            self._advance()
            behind = time.monotonic() - (t0 + (self.step - k0) * period)
            if behind > period:
                c.overruns += 1
                if behind > _SLIP_PERIODS * period:
                    c.clock_slips += 1
                    t0, k0 = time.monotonic(), self.step

    def _advance(self) -> None:
        """One control period of physics with the controls now applied."""
        c = self.counters
        n_sub = self.config.substeps
        t = time.perf_counter()
        try:
            self.model.run(n_sub)
        except PhysicsDiverged as exc:
            raise PhysicsDiverged(
                f"physics diverged between t = {self.sim_time_s:.3f} s and "
                f"{self.config.time_usec(self.step + 1) * 1e-6:.3f} s (step {self.step}): {exc}; "
                f"last good state: {describe_state(self._last_state)}; "
                f"controls {tuple(round(u, 3) for u in self._held)}") from None
        finally:
            c.physics_wall_s += time.perf_counter() - t
        c.physics_steps += n_sub
        self.step += 1
        c.steps += 1

    def _end_step(self) -> float:
        d = self.config.duration_s
        return math.inf if d is None else round(d * self.config.control_rate_hz)

    # -- waiting -------------------------------------------------------------
    def _wait_until_ready(self) -> None:
        """Service the link until the autopilot is known and we are not paused."""
        told = set()
        while self.peer is None or self.paused:
            if self._stop_reason is not None:
                raise _Stopped
            what = "paused" if self.paused else "peer"
            if what not in told:
                told.add(what)
                print(f"flight: {'paused until MAV_CMD_DO_PAUSE_CONTINUE' if self.paused else 'waiting for an autopilot HEARTBEAT'}"
                      f" on {format_endpoint(self.address)}", file=sys.stderr, flush=True)
            self._idle_poll()

    def _hold_paused(self) -> None:
        while self.paused:
            if self._stop_reason is not None:
                raise _Stopped
            self._idle_poll()

    def _idle_poll(self) -> None:
        now = time.monotonic()
        if now >= self._next_heartbeat:
            self._heartbeat(now)
        self._poll(min(_POLL_MAX_S, max(0.0, self._next_heartbeat - now)))

    def _await_reply(self) -> None:
        """Lockstep: return once the reply to the latest state is applied."""
        cfg = self.config
        c = self.counters
        start = time.monotonic()
        resend_at = start + cfg.resend_s
        poll = self._poll
        while self._applied_usec != self._sent_usec:
            if self._stop_reason is not None:
                raise _Stopped
            now = time.monotonic()
            if self.paused:  # the wait only counts while running
                start, resend_at = now, now + cfg.resend_s
            elif now - start >= cfg.timeout_s:
                raise LinkTimeout(self._timeout_message(now - start))
            elif now >= resend_at:
                self.link.send_raw(self._datagram, self.peer, msgs=2)
                c.resends += 1
                resend_at = now + cfg.resend_s
            if self.paused and now >= self._next_heartbeat:  # running: on simulated time (_send_state)
                self._heartbeat(now)
            poll(min(resend_at - now, start + cfg.timeout_s - now, _POLL_MAX_S)
                 if not self.paused else _POLL_MAX_S)

    def _timeout_message(self, waited: float) -> str:
        t = self._sent_usec
        return (f"lockstep timeout: no HIL_ACTUATOR_CONTROLS for time_usec {t} "
                f"(t = {t * 1e-6:.3f} s, step {self.step}) from the autopilot at "
                f"{format_endpoint(self.peer) if self.peer else '?'} within {waited:.1f} s "
                f"(--timeout {self.config.timeout_s:g} s, {self.counters.resends} resends so far)")

    # -- sending -------------------------------------------------------------
    def _send_state(self) -> None:
        """Send the state of the current step as one datagram."""
        t_us = self.config.time_usec(self.step)
        s = self.model.state()
        link = self.link
        try:
            data = (link.pack_fields(HIL_SENSOR, *self.sensors.fields(s, t_us))
                    + link.pack_fields(HIL_STATE, *state_fields(s, t_us)))
        except ValueError as exc:  # a NaN or infinite truth state cannot be sent
            raise PhysicsDiverged(
                f"physics diverged at t = {t_us * 1e-6:.3f} s (step {self.step}): {exc}; "
                f"state: {describe_state(s)}") from None
        self._last_state = s
        self._datagram = data
        self._sent_usec = t_us
        if self.config.lockstep and self.step % self._steps_per_s == 0:
            # Lockstep: the heartbeat on simulated time, to the autopilot only,
            # so the log holds the same ones in every run of a seed (waiting
            # or paused, the wall-clock one of _idle_poll goes to everyone).
            link.send(self._heartbeat_msg(), to=self.peer)
        link.send_raw(data, self.peer, msgs=2)
        if not self.counters.states_sent:
            self._wall_first_state = time.monotonic()
        self.counters.states_sent += 1

    def _heartbeat_msg(self) -> Message:
        status = mavlink.MAV_STATE_STANDBY if self.paused or self.peer is None else mavlink.MAV_STATE_ACTIVE
        return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID,
                                                 0, 0, status, 3)

    def _heartbeat(self, now: float) -> None:
        self._next_heartbeat = now + _HEARTBEAT_PERIOD_S
        # Lockstep: the autopilot gets its heartbeat on simulated time only
        # (_send_state), none while the clock stands, so waits leave no trace in the log.
        peer = [self.peer] if self.peer and not self.config.lockstep else []
        targets = peer + [a for a in self.gcs if a != self.peer]
        if targets:
            self.link.send(self._heartbeat_msg(), to=targets)

    # -- receiving -----------------------------------------------------------
    def _poll(self, timeout: float) -> None:
        for msg, addr in self.link.recv_from(timeout if timeout > 0 else 0.0):
            self.dispatch(msg, addr)

    def dispatch(self, msg: Message, addr: Address) -> None:
        """Handle one received message from ``addr``."""
        mid = msg._header.msgId
        if mid == mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
            self._on_actuators(msg, addr)
        elif mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            self._on_heartbeat(msg, addr)
        elif mid == mavlink.MAVLINK_MSG_ID_COMMAND_LONG:
            self._on_command(msg, addr)
        elif mid == mavlink.MAVLINK_MSG_ID_PING:
            self._on_ping(msg, addr)

    def _on_actuators(self, msg: Message, addr: Address) -> None:
        c = self.counters
        if addr != self.peer:
            c.foreign += 1
            return
        t = msg.time_usec
        if t == self._sent_usec:
            if t == self._applied_usec:
                c.duplicate += 1
                return
            c.accepted += 1
        elif t > self._sent_usec:
            c.unexpected += 1
            return
        elif t == self._applied_usec:
            c.duplicate += 1
            return
        elif t < self._applied_usec:
            c.stale += 1
            return
        else:  # an earlier, unanswered state: only possible in real time
            c.late += 1
        self._apply(ActuatorCommand.decode(msg))

    def _apply(self, cmd: ActuatorCommand) -> None:
        c = self.counters
        if not cmd.valid:
            for ch, fault in enumerate(cmd.faults):
                if fault is ChannelFault.NAN:
                    c.controls_nan[ch] += 1
                elif fault is ChannelFault.INF:
                    c.controls_inf[ch] += 1
                elif fault is ChannelFault.RANGE:
                    c.controls_out_of_range[ch] += 1
        u = cmd.merged(self._held)
        self._held = u
        self._applied_usec = cmd.time_usec
        self._armed = cmd.armed
        if not cmd.armed:
            c.disarmed += 1
            u = _disarmed(u)
        self.model.set_controls(u)

    def _on_heartbeat(self, msg: Message, addr: Address) -> None:
        self.counters.heartbeats_received += 1
        if self.peer is None and msg.type != mavlink.MAV_TYPE_GCS:
            self.peer = addr
            print(f"flight: autopilot is {format_endpoint(addr)} (system {msg.get_srcSystem()}, "
                  f"component {msg.get_srcComponent()})", file=sys.stderr, flush=True)
            self._heartbeat(time.monotonic())

    def _may_pause(self, addr: Address) -> bool:
        """Pause and continue come from the autopilot (it releases the flight at
        mission start and ends a lockstep session) or from ``--control``; before
        either is known, from anyone (nothing flies yet)."""
        if self.peer is None and self.control is None:
            return True
        return addr == self.peer or addr == self.control

    def _on_command(self, msg: Message, addr: Address) -> None:
        c = self.counters
        if msg.target_system not in (0, VEHICLE_SYSTEM) or msg.target_component not in (0, FLIGHT_COMPONENT):
            c.commands_not_for_us += 1
            return
        if msg.command == mavlink.MAV_CMD_DO_PAUSE_CONTINUE and not self._may_pause(addr):
            c.commands_foreign += 1  # only the autopilot (or --control) holds and releases the simulation
            return
        if addr != self.peer and addr not in self.gcs and len(self.gcs) < _MAX_GCS:
            self.gcs.append(addr)
        if msg.command == mavlink.MAV_CMD_DO_PAUSE_CONTINUE:
            if msg.param1 == 1.0:
                self.paused, result = False, mavlink.MAV_RESULT_ACCEPTED
            elif msg.param1 == 0.0:
                self.paused, result = True, mavlink.MAV_RESULT_ACCEPTED
            else:
                result = mavlink.MAV_RESULT_DENIED
        else:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        if result == mavlink.MAV_RESULT_ACCEPTED:
            c.commands_accepted += 1
        elif result == mavlink.MAV_RESULT_DENIED:
            c.commands_denied += 1
        else:
            c.commands_unsupported += 1
        self.link.send(mavlink.MAVLink_command_ack_message(
            msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()), to=addr)

    def _on_ping(self, msg: Message, addr: Address) -> None:
        if msg.target_system == 0 and msg.target_component == 0:  # a request, not a reply
            self.link.send(mavlink.MAVLink_ping_message(
                msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()), to=addr)
            self.counters.pings_answered += 1

    # -- reporting -----------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        """JSON-ready counters (the ``--stats`` file)."""
        c = self.counters
        end = self._wall_end or time.monotonic()
        wall = end - self._wall_start if self._wall_start else 0.0
        run_wall = end - self._wall_first_state if self._wall_first_state else 0.0
        return {
            "process": "flight",
            "exit_reason": self.exit_reason,
            "exit_code": self.exit_code,
            "error": self.error,
            "clock": "lockstep" if self.config.lockstep else "realtime",
            "speed": None if self.config.lockstep else self.config.speed,
            "steps": c.steps,
            "sim_time_s": self.sim_time_s,
            "wall_time_s": wall,
            "run_wall_s": run_wall,  # from the t = 0 state to the end (no discovery or pre-start pause)
            "control_rate_hz": self.config.control_rate_hz,
            "physics_rate_hz": self.config.physics_rate_hz,
            "physics_steps_per_s": c.physics_steps / c.physics_wall_s if c.physics_wall_s else None,
            "autopilot": format_endpoint(self.peer) if self.peer else None,
            "armed": self._armed,  # per the last reply applied
            "paused": self.paused,
            "bind": format_endpoint(self.address),
            "sensors": self.config.sensors,
            "airframe": getattr(getattr(self.model, "airframe", None), "to_dict", dict)(),
            "counters": asdict(c),
            "link": self.link.stats.as_dict(),
        }

    def summary(self) -> str:
        """A few lines for stderr at exit."""
        s = self.stats()
        c = self.counters
        ls = self.link.stats
        run = s["run_wall_s"]
        rate = f" ({s['sim_time_s'] / run:.1f}x real time, {c.steps / run:.0f} steps/s)" if run else ""
        lines = [
            f"flight: {s['clock']}, {c.steps} steps, {s['sim_time_s']:.3f} s simulated in "
            f"{run:.2f} s{rate}, {s['wall_time_s']:.2f} s in all; exit {self.exit_code}: "
            f"{self.exit_reason}",
            f"flight: replies {c.accepted} on time, {c.late} late, {c.missing} missing, "
            f"{c.duplicate} duplicate, {c.stale} stale, {c.unexpected} unexpected, "
            f"{c.foreign} foreign; {c.resends} resends; {c.disarmed} disarmed",
            f"flight: bad controls held (per channel 0..7): nan {c.controls_nan}, "
            f"inf {c.controls_inf}, out of range {c.controls_out_of_range}",
            f"flight: link rx {ls.rx_msgs} msgs / {ls.rx_datagrams} datagrams, {ls.rx_bad} malformed, "
            f"{ls.rx_unknown} unknown ids, {ls.rx_filtered} skipped; tx {ls.tx_datagrams} datagrams, "
            f"{ls.tx_errors} errors" + (f"; last error: {ls.last_error}" if ls.last_error else ""),
        ]
        if s["physics_steps_per_s"]:
            lines.append(f"flight: physics {c.physics_steps} steps at "
                         f"{s['physics_steps_per_s']:.0f} steps/s inside the loop")
        return "\n".join(lines)

    def write_stats(self, path: Path) -> None:
        """Write :meth:`stats` as JSON atomically (tmp + rename)."""
        write_json_atomic(path, self.stats())


def describe_state(s: VehicleState | None) -> str:
    """A one-line summary of a truth state for error messages."""
    if s is None:
        return "unknown"
    return (f"height {s.alt_agl_m:.2f} m, NED ({s.north_m:.1f}, {s.east_m:.1f}, {s.down_m:.1f}) m, "
            f"roll {s.roll:.3f} pitch {s.pitch:.3f} yaw {s.yaw:.3f} rad, "
            f"p {s.p:.3f} q {s.q:.3f} r {s.r:.3f} rad/s, airspeed {s.airspeed_mps:.2f} m/s")


# -- the process ---------------------------------------------------------------


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sil.flight``: parse, build, fly, report; the exit code."""
    try:
        cfg = parse_args(sys.argv[1:] if argv is None else argv)
    except ConfigError as exc:
        print(f"flight: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if cfg.backend == "ardupilot-json":
        from sil.ardupilot.backend import main as json_backend

        return json_backend(cfg)
    # Signals are ours from here on, so a SIGTERM while the model loads (a
    # cruise trim takes a moment) still ends with stats written.
    server: FlightServer | None = None
    pending: list[str] = []

    def on_signal(num: int, frame: object) -> None:
        reason = f"signal {signal.Signals(num).name}"
        if server is not None:
            server.stop(reason)
        else:
            pending.append(reason)

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        try:
            server = FlightServer(cfg)
        except (QpsilError, OSError) as exc:
            code = EXIT_USAGE if isinstance(exc, ConfigError) else EXIT_ERROR
            print(f"flight: error: {exc}", file=sys.stderr)
            if cfg.stats_path is not None:
                write_json_atomic(cfg.stats_path, {"process": "flight", "exit_reason": "start-up failed",
                                                   "exit_code": code, "error": str(exc), "steps": 0})
            return code
        with server:
            if pending:
                server.stop(pending[0])
            if cfg.port_file is not None:
                write_json_atomic(cfg.port_file, {"sil": format_endpoint(server.address)})
            try:
                code = server.run()
            finally:
                if server.exit_code is None:  # an unexpected exception is on its way
                    server.record_exit(EXIT_ERROR, "crashed")
                if cfg.stats_path is not None:
                    server.write_stats(cfg.stats_path)
            if server.error:
                print(f"flight: error: {server.error}", file=sys.stderr)
            print(server.summary(), file=sys.stderr, flush=True)
        return code
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


if __name__ == "__main__":
    sys.exit(main())
