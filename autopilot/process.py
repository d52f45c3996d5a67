"""The autopilot process: ``python -m autopilot``.

Two :class:`sil.wire.link.Link` endpoints around the pure control law
(:class:`autopilot.control.Autopilot`): the SIL link to the flight process
(each state answered with the actuators, lockstep) and the ground link
(telemetry, parameters, commands, missions, under :mod:`autopilot.gcsguard`'s
trust rules). Rates, failsafes, trust and exit codes: docs/autopilot.md,
"The autopilot process". Its command line: :mod:`autopilot.processconfig`.
"""

from __future__ import annotations

import collections
import math
import select
import signal
import sys
import time
from dataclasses import asdict, dataclass
from typing import Any, Sequence

from autopilot.param_service import MAV_TYPE_VTOL_FIXEDROTOR, ParamService
from kernel import __version__ as _version
from kernel.dialect import Message, mavlink
from kernel.errors import ConfigError, QpsilError
from kernel.files import write_json_atomic
from kernel.state import euler_to_quaternion
from kernel.telemetry import CTRL_ARRAY_ID, CTRL_NAME, FlightMode, Regime
from sil.wire.ids import AP_COMPONENT, AP_SYSTEM, FLIGHT_COMPONENT, VEHICLE_SYSTEM
from sil.wire.link import Address, Link, format_endpoint
from sil.wire.messages import (
    HIL_ACTUATORS,
    HIL_SENSOR,
    HIL_STATE,
    SensorSample,
    StateSample,
)
from sil.wire.params import ChunkIds
from sil.wire.signing import Signing, load_key

from . import groundstatus as status
from .battery import Battery, electrical_power
from .config import PARAMS, CheckedParamStore
from .control import Autopilot
from .gcsguard import GroundGuard, refusal
from .mission import MissionRunner, MissionServer, command_name, int_params
from .modes import CRITICAL, INFO, WARNING
from .paramsaver import ParamSaver
from .processconfig import EXIT_USAGE, ProcessConfig, parse_args
from .step import control_step

EXIT_OK, EXIT_ERROR, EXIT_SIL_LOST = 0, 1, 3


_POLL_MAX_S = 0.05
# Ground-link work is done in slices between control steps, so a burst of
# PARAM_SETs (or any flood) never holds a state back by more than a slice.
_GCS_SLICE_S = 0.002
_GCS_BACKLOG = 256  # messages read ahead at most; the socket buffer holds the rest
_M = mavlink
_CAPABILITIES = (_M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | _M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                 | _M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | _M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
_SIL_IDS = (_M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, _M.MAVLINK_MSG_ID_HIL_SENSOR,
            _M.MAVLINK_MSG_ID_HEARTBEAT, _M.MAVLINK_MSG_ID_COMMAND_ACK)
_MISSION_KINDS = frozenset({"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
                            "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_CLEAR_ALL"})
_COMMAND_CACHE_S = 2.0
REFUSAL_REPEAT_S = 30.0
#: The latest simulated time a state may carry: telemetry's time_boot_ms is a
#: uint32 of ms (49.7 days), and a state from further on would make every
#: later state stale.
_MAX_STATE_USEC = 0xFFFFFFFF * 1000
_REQUESTABLE = frozenset({_M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, _M.MAVLINK_MSG_ID_HEARTBEAT,
                          _M.MAVLINK_MSG_ID_SYS_STATUS, _M.MAVLINK_MSG_ID_MISSION_CURRENT,
                          _M.MAVLINK_MSG_ID_HOME_POSITION, _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                          _M.MAVLINK_MSG_ID_GPS_RAW_INT, _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
                          _M.MAVLINK_MSG_ID_BATTERY_STATUS})
_NEEDS_STATE = frozenset({_M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, _M.MAVLINK_MSG_ID_GPS_RAW_INT})


def _version_word() -> int:
    parts = [int(p) if p.isdigit() else 0 for p in (_version.split(".") + ["0", "0", "0"])[:3]]
    return (parts[0] << 24) | (parts[1] << 16) | (parts[2] << 8) | _M.FIRMWARE_VERSION_TYPE_OFFICIAL


# -- the process ------------------------------------------------------------------------


@dataclass
class Counters:
    states: int = 0
    steps: int = 0
    repeated_states: int = 0
    sensors_missing: int = 0
    stale_states: int = 0
    bad_states: int = 0
    foreign_sil: int = 0  # SIL-link messages not from the flight process, dropped
    commands: int = 0
    commands_refused: int = 0
    command_retries: int = 0
    statustexts: int = 0
    gcs_heartbeats: int = 0
    gcs_failsafes: int = 0
    gcs_refused: int = 0  # driving messages from an untrusted sender (by type: stats "guard")
    worst_step_ms: float = 0.0  # wall time of the longest control step (state in, reply and telemetry out)
    worst_gcs_slice_ms: float = 0.0  # the longest ground-link slice: the most a state waited behind it
    worst_gcs_slice_cpu_ms: float = 0.0  # its CPU time: the work itself, without the scheduler's delays


class AutopilotProcess:
    """Links, parameters, control law and mission: one object, one loop."""

    def __init__(self, cfg: ProcessConfig) -> None:
        self.cfg = cfg
        self.counters = Counters()
        self.dt = 1.0 / cfg.control_rate_hz
        key = load_key(cfg.signing_key) if cfg.signing_key is not None else None
        self.store = CheckedParamStore(PARAMS, path=cfg.params_path)
        self.saver: ParamSaver | None = None
        if cfg.params_path is not None:
            self.saver = ParamSaver(self.store)
            self.store.save_hook = self.saver.request
        self.load_report = self.store.load() if cfg.params_path is not None else None
        self._applied_version = self.store.version
        self.ap = Autopilot(self.store.config(), self.dt)
        sil_host = cfg.sim[0]
        sil_bind = ("127.0.0.1", 0) if sil_host.startswith("127.") or sil_host == "localhost" else ("0.0.0.0", 0)
        self.sil = Link("sil", sil_bind, peers=[cfg.sim], system_id=AP_SYSTEM, component_id=AP_COMPONENT,
                        tap=cfg.tap_sil, tap_rx=True, accept_ids=_SIL_IDS)
        self.sil.fast_decode(HIL_STATE, HIL_SENSOR)
        self._flight: Address = self.sil.peers[0]  # resolved: what recvfrom reports
        self._signing = Signing(key) if key is not None else None
        self.gcs_fallback_from: int | None = None  # the port asked for, when it was taken
        try:
            self.gcs = self._gcs_link(cfg.gcs_bind)
        except QpsilError:
            if not (cfg.gcs_bind_fallback and cfg.gcs_bind[1] != 0):
                self.sil.close()
                raise
            try:
                self.gcs = self._gcs_link((cfg.gcs_bind[0], 0))
            except QpsilError:
                self.sil.close()
                raise
            self.gcs_fallback_from = cfg.gcs_bind[1]
            self.log(f"ground link port {cfg.gcs_bind[1]} is taken (another session?): "
                     f"bound {format_endpoint(self.gcs.address)} instead")
        self.guard = GroundGuard(cfg.gcs_allow, signed=key is not None)
        self._gcs_backlog: collections.deque[tuple[Message, Address]] = collections.deque()
        self._next_expiry = 0.0
        self._chunk_ids = ChunkIds()  # the ground link's STATUSTEXT ids, for events and the parameter service
        self.params = ParamService(self.gcs, self.store, chunk_ids=self._chunk_ids)
        self.runner = MissionRunner(self.ap)
        self.missions = MissionServer(self.runner.replace, AP_SYSTEM, AP_COMPONENT)
        self.exit_code: int | None = None
        self.exit_reason = ""
        self._stop: str | None = None
        self._t_start = time.monotonic()
        self._cpu_start = time.process_time()
        # SIL-link state
        self._last_usec = -1
        self._reply = b""
        self._sil_seen = 0.0  # wall time of the last message from the flight (0 = never)
        self._sensor: Message | None = None  # the latest HIL_SENSOR
        self._t_complete: float | None = None  # simulated time the mission completed
        self._ended = False
        self._release_at = 0.0  # wall time the release was (re)sent while states do not flow
        self._states_flowing = False
        # telemetry schedules (simulated time)
        self._next = {"attitude": 0.0, "position": 0.0, "hud": 0.0, "sys": 0.0}
        self.battery = Battery()
        self._home_sent = False
        self._refusals: dict[tuple[int, str], float] = {}  # (command, reason) -> wall time said
        self._hb_sim = -1.0
        self._hb_wall = 0.0
        self._hb_answered: set[Address] = set()  # ground stations answered in lockstep
        self._sil_hb_wall = 0.0
        self._last_mode = (FlightMode.DISARMED, False)
        # ground-link failsafe
        self._gcs_seen = 0.0
        self._gcs_lost = False
        self._cmd_cache: dict[tuple, tuple[float, int]] = {}

    def _gcs_link(self, bind: Address) -> Link:
        cfg = self.cfg
        return Link("gcs", bind, peers=list(cfg.gcs_targets), learn_peers=True, system_id=AP_SYSTEM,
                    component_id=AP_COMPONENT, tap=cfg.tap_gcs, tap_rx=True, signing=self._signing)

    # -- lifetime --------------------------------------------------------------
    @property
    def address(self) -> Address:
        return self.gcs.address

    def stop(self, reason: str) -> None:
        self._stop = reason

    def close(self) -> None:
        if self.saver is not None:
            self.saver.close()  # what is pending reaches the disk before we go
        self.sil.close()
        self.gcs.close()

    def __enter__(self) -> "AutopilotProcess":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def log(self, text: str) -> None:
        print(f"autopilot: {text}", file=sys.stderr, flush=True)

    # -- the loop ----------------------------------------------------------------
    def run(self) -> int:
        self.log(f"SIL link {format_endpoint(self.sil.address)} -> {format_endpoint(self.cfg.sim)}, "
                 f"ground link {format_endpoint(self.gcs.address)} -> "
                 f"{', '.join(format_endpoint(t) for t in self.cfg.gcs_targets)}, "
                 f"{self.cfg.control_rate_hz:g} Hz {'lockstep' if self.cfg.lockstep else 'real time'}, "
                 f"{len(self.store)} parameters")
        if self.saver is not None:
            # The writer thread's Python work (a ms per save) must not keep the
            # GIL from the control loop for the default 5 ms switch interval.
            sys.setswitchinterval(0.0005)
            self.saver.start()
        socks = [self.sil.sock, self.gcs.sock]
        sil_sock = self.sil.sock
        gcs_sock = self.gcs.sock
        backlog = self._gcs_backlog
        while self._stop is None:
            now = time.monotonic()
            self._wall_tasks(now)
            if self._stop is not None:
                break
            ready, _, _ = select.select(socks, [], [], 0.0 if backlog else _POLL_MAX_S)
            if sil_sock in ready:
                self._on_sil(self.sil.recv_from(0.0))
            if gcs_sock in ready and len(backlog) < _GCS_BACKLOG:
                backlog.extend(self.gcs.recv_from(0.0, 16))
            if backlog:
                self._serve_gcs()
        if self.exit_code is None:
            self.exit_code, self.exit_reason = EXIT_OK, self._stop or "stopped"
        self.log(self.summary())
        return self.exit_code

    def _wall_tasks(self, now: float) -> None:
        # Lockstep: one wall-clock heartbeat per link to announce us, then
        # heartbeats on simulated time only (and in answer to a GCS's), so
        # the log of a seed does not depend on how long the waits took.
        once = self.cfg.lockstep
        if now - self._hb_wall >= 1.0 and not (once and self._hb_wall):
            self._send_heartbeat(now)
        if now >= self._next_expiry:
            self._next_expiry = now + 1.0
            self.gcs.expire_peers(now)  # ground stations that went away stop getting telemetry
        if not self._states_flowing and now - self._sil_hb_wall >= 1.0 and not (once and self._sil_hb_wall):
            self._sil_hb_wall = now
            self.sil.send(self._heartbeat_msg())
        if self._release_at and not self._states_flowing and now - self._release_at >= 1.0:
            self._release(now)
        if self.params.streaming:
            self.params.tick(now)
        if self.missions.uploading:
            msgs, addr = self.missions.poll(now)
            if msgs:
                self.gcs.send(*msgs, to=addr)
        fs = self.ap.cfg.failsafe
        # Lockstep: the flight is silent by design until released and once
        # paused at the end; silence counts only while states are due.
        due = not self.cfg.lockstep or (self._states_flowing and not self._ended)
        if due and self._sil_seen and now - self._sil_seen > fs.sil_timeout:
            self._sil_lost(now - self._sil_seen)
            return
        if self._gcs_seen and not self._gcs_lost and now - self._gcs_seen > fs.gcs_timeout:
            self._gcs_lost = True
            self.counters.gcs_failsafes += 1
            action = self.ap.modes.gcs_lost(self.ap.nav)
            self.ap.modes.event(WARNING, f"ground link lost after {now - self._gcs_seen:.1f} s: {action}")
            if action != "continue":
                self.runner.stop(f"ground link lost: {action}", WARNING)
            self._flush_events()

    def _release(self, now: float) -> None:
        """Tell the paused flight to run (again after a wall second without states)."""
        self._release_at = now
        self.sil.send(_M.MAVLink_command_long_message(
            VEHICLE_SYSTEM, FLIGHT_COMPONENT, _M.MAV_CMD_DO_PAUSE_CONTINUE, 0, 1, 0, 0, 0, 0, 0, 0))

    def _sil_lost(self, silent: float) -> None:
        ap = self.ap
        ap.modes.failsafe(ap.nav, f"SIL link lost: no message from the flight for {silent:.1f} s")
        self.runner.stop("SIL link lost", CRITICAL)
        self._flush_events()
        self.exit_code = EXIT_SIL_LOST
        self.exit_reason = f"sil link lost: flight silent for {silent:.1f} s (FS_SIL_TMO {ap.cfg.failsafe.sil_timeout:g} s)"
        self.stop(self.exit_reason)

    # -- SIL link --------------------------------------------------------------
    def _on_sil(self, batch: list[tuple[Message, Address]]) -> None:
        # Only the flight process is a peer here (as the flight takes
        # actuators only from us): anything else on this port is a stranger's.
        flight = self._flight
        seen = False
        for msg, addr in batch:
            if addr != flight:
                self.counters.foreign_sil += 1
                continue
            seen = True
            mid = msg.get_msgId()  # not msg.id: HIL_SENSOR has a field of that name
            if mid == _M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
                self._on_state(msg)
            elif mid == _M.MAVLINK_MSG_ID_HIL_SENSOR:
                self._sensor = msg
        if seen:
            self._sil_seen = time.monotonic()

    def _on_state(self, msg: Message) -> None:
        t0 = time.perf_counter()
        self._step(msg)
        ms = (time.perf_counter() - t0) * 1e3
        if ms > self.counters.worst_step_ms:
            self.counters.worst_step_ms = ms

    def _step(self, msg: Message) -> None:
        c = self.counters
        c.states += 1
        t_us = msg.time_usec
        if t_us > _MAX_STATE_USEC:
            c.bad_states += 1  # would lock out every later state as stale
            return
        if t_us == self._last_usec:
            c.repeated_states += 1
            self.sil.send_raw(self._reply, msgs=1)
            return
        if t_us < self._last_usec:
            c.stale_states += 1
            return
        self._states_flowing = True
        if self.store.version != self._applied_version:
            self._applied_version = self.store.version
            self.ap.set_config(self.store.config())  # the one the accepted write was checked with
        try:
            state = StateSample.decode(msg)
        except (ValueError, OverflowError):
            c.bad_states += 1
            return
        sensor = self._sensor
        if sensor is not None and sensor.time_usec == t_us:
            try:
                sample = SensorSample.decode(sensor)
            except (ValueError, OverflowError):
                sample = None
        else:
            sample = None
        if sample is None:
            c.sensors_missing += 1
        ap = self.ap
        args = control_step(ap, self.runner, state, sample, self.cfg.lockstep)
        if not ap.nav.valid:
            c.bad_states += 1
        c.steps += 1
        sil = self.sil
        reply = sil.pack_fields(HIL_ACTUATORS, *args)
        end = self._end_of_session(ap.nav.t)
        if end:
            reply = end + reply  # the pause first: the flight holds before the next step
        self._reply = reply
        self._last_usec = t_us
        sil.send_raw(reply, msgs=2 if end else 1)
        self._telemetry(t_us)

    def _end_of_session(self, t: float) -> bytes:
        """The pause command that ends a lockstep session, once, when due."""
        after = self.cfg.end_after_mission_s
        if after is None or not self.cfg.lockstep or self._ended:
            return b""
        if self._t_complete is None:
            if self.runner.state == _M.MISSION_STATE_COMPLETE:
                self._t_complete = t
            else:
                return b""
        if t < self._t_complete + after - 1e-9:
            return b""
        self._ended = True
        self.ap.modes.event(INFO, f"end of session: simulation paused at t = {t:.2f} s, "
                                  f"{after:g} s after the mission")
        return self.sil.pack(_M.MAVLink_command_long_message(
            VEHICLE_SYSTEM, FLIGHT_COMPONENT, _M.MAV_CMD_DO_PAUSE_CONTINUE, 0, 0, 0, 0, 0, 0, 0, 0))

    # -- telemetry -------------------------------------------------------------------
    def _pack(self, cls, *args: Any) -> bytes:
        return self.gcs.pack_fields(cls, *args)

    def _telemetry(self, t_us: int) -> None:
        ap = self.ap
        nav = ap.nav
        t = nav.t
        ms = t_us // 1000
        sp = ap.att_sp
        q = euler_to_quaternion(sp[0], sp[1], sp[2])
        parts = [
            # thrust: the lift collective, or the pusher in fixed-wing flight
            self._pack(_M.MAVLink_attitude_target_message, ms, 0b00000111, q, 0.0, 0.0, 0.0,
                       ap.pusher if ap.modes.regime is Regime.FW else ap.thrust),
            self._pack(_M.MAVLink_debug_float_array_message, t_us, CTRL_NAME, CTRL_ARRAY_ID, ap.ctrl),
        ]
        n = 2
        nxt = self._next
        # A non-finite state (the FAILSAFE it caused is on its way) has no
        # attitude or position to report: the estimate messages wait for
        # the next valid state; SYS_STATUS says the sensors are unhealthy.
        valid = nav.valid
        if valid and t >= nxt["attitude"]:
            nxt["attitude"] = t + 0.1
            parts.append(self._pack(_M.MAVLink_attitude_message, ms, nav.roll, nav.pitch, nav.yaw,
                                    nav.p, nav.q, nav.r))
            parts.append(self._pack(_M.MAVLink_local_position_ned_message, ms, nav.north, nav.east,
                                    -nav.alt, nav.vn, nav.ve, -nav.climb))
            parts.append(self._pack(_M.MAVLink_global_position_int_message, ms, *status.global_position(nav)))
            n += 3
        if valid and t >= nxt["hud"]:
            nxt["hud"] = t + 0.2
            heading = int(round(math.degrees(nav.yaw))) % 360
            throttle = int(round(100.0 * (ap.pusher if ap.modes.regime is not Regime.QUAD else ap.thrust)))
            parts.append(self._pack(_M.MAVLink_vfr_hud_message, nav.airspeed, nav.ground_speed, heading,
                                    max(0, min(100, throttle)), nav.alt, nav.climb))
            parts.append(self.gcs.pack(status.gps_raw(nav, t_us)))
            n += 2
        u = ap.controls
        self.battery.update(self.dt, electrical_power(u[0:4], u[4]))
        mode_key = (ap.modes.mode, ap.modes.armed)
        mode_changed = mode_key != self._last_mode
        if t >= nxt["sys"] or mode_changed:
            if t >= nxt["sys"]:
                nxt["sys"] = t + 1.0
                parts.append(self._sys_status())
                parts.append(self.gcs.pack(status.battery_status(self.battery)))
                n += 2
            parts.append(self.gcs.pack(status.extended_sys_state(ap.modes, nav)))
            n += 1
        if not self._home_sent:
            self._home_sent = True
            parts.append(self.gcs.pack(status.home_position(t_us)))
            n += 1
        if t - self._hb_sim >= 1.0 or mode_changed:
            self._hb_sim = t
            self._hb_wall = time.monotonic()  # the wall schedule counts from this one too
            self._last_mode = mode_key
            parts.append(self.gcs.pack(self._heartbeat_msg()))
            n += 1
        if self.runner.outbox:
            for m in self.runner.outbox:
                parts.append(self.gcs.pack(m))
                n += 1
            self.runner.outbox.clear()
        self.gcs.send_raw(b"".join(parts), msgs=n)
        if ap.modes.events:
            self._flush_events()

    def _sys_status(self) -> bytes:
        sensors = (_M.MAV_SYS_STATUS_SENSOR_3D_GYRO | _M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | _M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | _M.MAV_SYS_STATUS_SENSOR_GPS
                   | _M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                   | _M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION)
        healthy = sensors if self.ap.nav.valid else 0
        ls = self.sil.stats
        drop = 0
        voltage, current, remaining = status.battery_fields(self.battery)
        sensors |= _M.MAV_SYS_STATUS_SENSOR_BATTERY
        # No fence is never in breach: the geofence reads healthy though not
        # present, as ArduPilot reports it (MAVProxy says "fence breach" else).
        healthy |= _M.MAV_SYS_STATUS_SENSOR_BATTERY | _M.MAV_SYS_STATUS_GEOFENCE
        return self.gcs.pack(_M.MAVLink_sys_status_message(
            sensors, sensors, healthy, 0, voltage, current, remaining, drop, min(ls.rx_bad, 65535),
            0, 0, 0, 0))

    def _heartbeat_msg(self) -> Message:
        m = self.ap.modes
        base = _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if m.armed:
            base |= _M.MAV_MODE_FLAG_SAFETY_ARMED
        if m.mode == FlightMode.FAILSAFE:
            status = _M.MAV_STATE_CRITICAL
        elif m.armed:
            status = _M.MAV_STATE_ACTIVE
        else:
            status = _M.MAV_STATE_STANDBY
        return _M.MAVLink_heartbeat_message(MAV_TYPE_VTOL_FIXEDROTOR, _M.MAV_AUTOPILOT_GENERIC, base,
                                            int(m.mode), status, 3)

    def _send_heartbeat(self, now: float) -> None:
        self._hb_wall = now
        self.gcs.send(self._heartbeat_msg())

    def _flush_events(self) -> None:
        events = self.ap.modes.events
        if not events:
            return
        t = self.ap.nav.t
        msgs: list[Message] = []
        for severity, text in events:
            self.log(f"[t={t:8.2f}] {text}")
            msgs += self._chunk_ids.messages(severity, text)
        events.clear()
        self.counters.statustexts += len(msgs)
        for m in msgs:
            self.gcs.send(m)

    # -- ground link ----------------------------------------------------------------
    def _serve_gcs(self) -> None:
        """Handle backlogged ground-link messages for one slice of wall time."""
        t0 = time.perf_counter()
        cpu0 = time.thread_time()
        end = t0 + _GCS_SLICE_S
        now = time.monotonic()
        backlog = self._gcs_backlog
        while backlog:
            msg, addr = backlog.popleft()
            self._on_gcs_msg(msg, addr, now)
            if time.perf_counter() >= end:
                break
        self._flush_events()
        c = self.counters
        ms = (time.perf_counter() - t0) * 1e3
        if ms > c.worst_gcs_slice_ms:
            c.worst_gcs_slice_ms = ms
        cpu = (time.thread_time() - cpu0) * 1e3
        if cpu > c.worst_gcs_slice_cpu_ms:
            c.worst_gcs_slice_cpu_ms = cpu

    def _on_gcs(self, batch: list[tuple[Message, Address]]) -> None:
        """Handle a batch of ground-link messages at once (tests, fuzzing)."""
        now = time.monotonic()
        for msg, addr in batch:
            self._on_gcs_msg(msg, addr, now)
        self._flush_events()

    def _on_gcs_msg(self, msg: Message, addr: Address, now: float) -> None:
        if msg.get_srcSystem() == AP_SYSTEM and msg.get_srcComponent() == AP_COMPONENT:
            return  # our own echo
        kind = msg.get_type()
        if not self.guard.may(msg, kind):
            self._refuse(msg, kind, addr)
            return
        if self.params.handle(msg, addr):
            return
        if kind == "HEARTBEAT":
            if msg.type == _M.MAV_TYPE_GCS and self.guard.trusted(msg):
                self.counters.gcs_heartbeats += 1
                if self._states_flowing or not self.cfg.lockstep:
                    # a lockstep session's world stands still until the release: a
                    # ground station that only talked then (a push before the flight)
                    # and left is not a link lost in flight, and its wall-clock
                    # silence must not put an event into the session's log
                    self._gcs_seen = now
                if self.cfg.lockstep and addr not in self._hb_answered:
                    # lockstep announces itself once: a ground station that comes later
                    # (a push before the release) hears us in answer to its first heartbeat
                    self._hb_answered.add(addr)
                    self.gcs.send(self._heartbeat_msg(), to=addr)
                if self._gcs_lost:
                    self._gcs_lost = False
                    self.ap.modes.event(INFO, "ground link regained")
        elif kind == "COMMAND_LONG":
            if self._for_us(msg):
                self._on_command(msg, addr, now, (msg.param1, msg.param2, msg.param3, msg.param4,
                                                  msg.param5, msg.param6, msg.param7))
        elif kind == "COMMAND_INT":
            if self._for_us(msg):
                p5, p6 = int_params(msg.frame, msg.x, msg.y)
                self._on_command(msg, addr, now, (msg.param1, msg.param2, msg.param3, msg.param4,
                                                  p5, p6, msg.z))
        elif kind == "SET_MODE":
            if msg.target_system in (0, AP_SYSTEM):
                out = self.ap.command(_M.MAV_CMD_DO_SET_MODE,
                                      (float(msg.base_mode), float(msg.custom_mode), 0.0, 0.0, 0.0, 0.0, 0.0))
                self._ack(_M.MAVLINK_MSG_ID_SET_MODE, out.result, out.reason, msg, addr)
        elif kind in _MISSION_KINDS:
            if getattr(msg, "target_system", 0) in (0, AP_SYSTEM):
                replies = self.missions.handle(msg, now, addr)
                if replies:
                    self.gcs.send(*replies, to=addr)

    def _refuse(self, msg: Message, kind: str, addr: Address) -> None:
        """Answer an untrusted sender's driving message as its protocol refuses."""
        self.counters.gcs_refused += 1
        warning = self.guard.refuse(msg, kind)
        if warning is not None:
            self.ap.modes.event(WARNING, warning)
        if kind == "PARAM_SET":
            self.params.refuse(msg, addr)
            return
        replies = refusal(msg, kind)
        if replies:
            self.gcs.send(*replies, to=addr)

    @staticmethod
    def _for_us(msg: Message) -> bool:
        return msg.target_system in (0, AP_SYSTEM) and msg.target_component in (0, AP_COMPONENT)

    def _on_command(self, msg: Message, addr: Address, now: float, p: tuple[float, ...]) -> None:
        c = self.counters
        cmd = msg.command
        key = (addr, cmd, p)
        cached = self._cmd_cache.get(key)
        if cached is not None and msg.get_type() == "COMMAND_LONG" and msg.confirmation > 0 \
                and now - cached[0] < _COMMAND_CACHE_S:
            # a retransmission of a command we executed: acknowledge, do not repeat
            c.command_retries += 1
            self._ack(cmd, cached[1], "", msg, addr)
            return
        c.commands += 1
        bad = next((i for i, v in enumerate(p) if math.isinf(v)), None)
        if bad is not None:  # NaN means "unset" in a command; an infinite value means nothing
            self._ack(cmd, _M.MAV_RESULT_DENIED, f"param{bad + 1} is {p[bad]!r}", msg, addr)
            return
        if cmd == _M.MAV_CMD_REQUEST_MESSAGE:
            # the ACK first, then the message (the command protocol's order)
            wanted = int(p[0]) if math.isfinite(p[0]) else -1
            if wanted not in _REQUESTABLE:
                result, why = _M.MAV_RESULT_UNSUPPORTED, f"message {p[0]!r} not available"
            elif wanted in _NEEDS_STATE and not self.ap.nav.valid:
                result, why = _M.MAV_RESULT_TEMPORARILY_REJECTED, "no valid vehicle state yet"
            else:
                result, why = _M.MAV_RESULT_ACCEPTED, ""
            self._ack(cmd, result, why, msg, addr, loud=False)
            if result == _M.MAV_RESULT_ACCEPTED:
                self._request_message(wanted, addr)
            return
        if cmd == _M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(cmd, _M.MAV_RESULT_ACCEPTED, "", msg, addr)
            self.gcs.send(self._autopilot_version(), to=addr)
            return
        if cmd == _M.MAV_CMD_GET_HOME_POSITION:
            self._ack(cmd, _M.MAV_RESULT_ACCEPTED, "", msg, addr)
            self._request_message(_M.MAVLINK_MSG_ID_HOME_POSITION, addr)
            return
        if cmd == _M.MAV_CMD_MISSION_START:
            out = self.runner.start(p[0], p[1])
            if out.ok and self.cfg.release_on_mission and not self._states_flowing:
                self._release(now)
        else:
            out = self.ap.command(cmd, p)
        self._cmd_cache = {k: v for k, v in self._cmd_cache.items() if now - v[0] < _COMMAND_CACHE_S}
        self._cmd_cache[key] = (now, out.result)
        self._ack(cmd, out.result, out.reason, msg, addr)

    def _ack(self, command: int, result: int, reason: str, msg: Message, addr: Address, *,
             loud: bool = True) -> None:
        if result != _M.MAV_RESULT_ACCEPTED:
            self.counters.commands_refused += 1
            if reason:
                self._refused(command, reason, loud and result != _M.MAV_RESULT_UNSUPPORTED)
        ack = _M.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        self.gcs.send(ack, to=addr)

    def _refused(self, command: int, reason: str, loud: bool) -> None:
        """Say why a command was refused, once per command and reason in
        REFUSAL_REPEAT_S: a STATUSTEXT if ``loud``, else in the process log
        only (an unknown command, a message request)."""
        now = time.monotonic()
        key = (command, reason)
        said = self._refusals.get(key)
        if said is not None and now - said < REFUSAL_REPEAT_S:
            return
        if len(self._refusals) > 256:
            self._refusals = {k: v for k, v in self._refusals.items() if now - v < REFUSAL_REPEAT_S}
        self._refusals[key] = now
        text = f"{command_name(command)} refused: {reason}"
        if loud:
            self.ap.modes.event(WARNING, text)
        else:
            self.log(text)

    def _request_message(self, msg_id: int, addr: Address) -> None:
        nav = self.ap.nav
        if msg_id == _M.MAVLINK_MSG_ID_HOME_POSITION:
            self.gcs.send(status.home_position(nav.time_usec), to=addr)
        elif msg_id == _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            self.gcs.send(_M.MAVLink_global_position_int_message(nav.time_usec // 1000,
                                                                 *status.global_position(nav)), to=addr)
        elif msg_id == _M.MAVLINK_MSG_ID_GPS_RAW_INT:
            self.gcs.send(status.gps_raw(nav, nav.time_usec), to=addr)
        elif msg_id == _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            self.gcs.send(status.extended_sys_state(self.ap.modes, nav), to=addr)
        elif msg_id == _M.MAVLINK_MSG_ID_BATTERY_STATUS:
            self.gcs.send(status.battery_status(self.battery), to=addr)
        elif msg_id == _M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self.gcs.send(self._autopilot_version(), to=addr)
        elif msg_id == _M.MAVLINK_MSG_ID_HEARTBEAT:
            self.gcs.send(self._heartbeat_msg(), to=addr)
        elif msg_id == _M.MAVLINK_MSG_ID_SYS_STATUS:
            self.gcs.send_raw(self._sys_status(), to=addr, msgs=1)
        elif msg_id == _M.MAVLINK_MSG_ID_MISSION_CURRENT:
            self.runner.send_current()
            self.gcs.send(*self.runner.outbox, to=addr)
            self.runner.outbox.clear()

    def _autopilot_version(self) -> Message:
        caps = _CAPABILITIES | self.params.capabilities
        return _M.MAVLink_autopilot_version_message(caps, _version_word(), 0, 0, 0, b"\0" * 8, b"\0" * 8,
                                                    b"\0" * 8, 0, 0, 0, b"\0" * 18)

    # -- reporting ----------------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        wall = time.monotonic() - self._t_start
        sim = self.ap.nav.t if self.counters.steps else 0.0
        return {
            "name": "autopilot",
            "exit_reason": self.exit_reason,
            "exit_code": self.exit_code,
            "steps": self.counters.steps,
            "sim_time_s": sim,
            "wall_time_s": wall,
            "cpu_time_s": time.process_time() - self._cpu_start,
            "mode": self.ap.modes.mode.name,
            "counters": asdict(self.counters),
            "links": {"sil": self.sil.stats.as_dict(), "gcs": self.gcs.stats.as_dict()},
            "params": self.params.stats.as_dict(),
            "param_saver": self.saver.stats.as_dict() if self.saver is not None else None,
            "guard": {"refused": dict(self.guard.stats.refused),
                      "refused_senders": list(self.guard.stats.refused_senders),
                      "signed": self.guard.signed, "allow": sorted(self.guard.allow)},
            "missions": dict(self.missions.stats),
            "tests": self.ap.test.test_id,
        }

    def summary(self) -> str:
        s = self.stats()
        c = self.counters
        rtf = s["sim_time_s"] / s["wall_time_s"] if s["wall_time_s"] > 0 else 0.0
        return (f"{c.steps} steps, {s['sim_time_s']:.2f} s simulated in {s['wall_time_s']:.2f} s "
                f"({rtf:.1f}x), mode {s['mode']}; {c.repeated_states} repeated and {c.stale_states} stale "
                f"states, {c.bad_states} bad; {c.commands} commands ({c.commands_refused} refused); "
                f"exit {self.exit_code}: {self.exit_reason}")


def main(argv: Sequence[str] | None = None, *, restore_signals: bool = True) -> int:
    """``python -m autopilot``: parse, bind, fly, report; the exit code.

    ``restore_signals=False`` (the program itself) keeps our handlers after
    the return, so no signal between here and the interpreter's exit can
    turn the exit code into a death by signal."""
    try:
        cfg = parse_args(sys.argv[1:] if argv is None else argv)
    except ConfigError as exc:
        print(f"autopilot: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    # Signals are ours from before the start until the very end, so a SIGTERM
    # while the parameters load, or during the shutdown (the supervisor's
    # while a SIL-link-lost exit writes its stats), ends with the documented
    # exit code and stats, never the default handler's death by signal.
    proc: AutopilotProcess | None = None
    pending: list[str] = []

    def on_signal(num: int, frame: object) -> None:
        reason = f"signal {signal.Signals(num).name}"
        if proc is not None:
            proc.stop(reason)  # once the exit code is decided, it stays
        else:
            pending.append(reason)

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        try:
            proc = AutopilotProcess(cfg)
        except (QpsilError, OSError) as exc:
            print(f"autopilot: error: {exc}", file=sys.stderr)
            return EXIT_ERROR
        with proc:
            if pending:
                proc.stop(pending[0])
            if cfg.port_file is not None:
                ports: dict[str, Any] = {"gcs": format_endpoint(proc.gcs.address),
                                         "sil": format_endpoint(proc.sil.address)}
                if proc.gcs_fallback_from is not None:
                    ports["gcs_taken"] = proc.gcs_fallback_from
                write_json_atomic(cfg.port_file, ports)
            try:
                code = proc.run()
            except Exception as exc:  # a bug: leave a readable log and the stats
                proc.exit_code, proc.exit_reason = EXIT_ERROR, f"crashed: {type(exc).__name__}: {exc}"
                raise
            finally:
                if proc.saver is not None:
                    proc.saver.flush()
                if cfg.stats_path is not None:
                    write_json_atomic(cfg.stats_path, proc.stats())
        return code
    finally:
        if restore_signals:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
