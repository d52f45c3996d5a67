"""A SIL session flown by real ArduPlane firmware: ``qpsil run SCENARIO
--autopilot ardupilot``.

The same scenario files as qpsil's own autopilot flies, through MAVLink:

1. start the logger, the flight process with the JSON physics backend
   (``python -m sil.flight --backend ardupilot-json``) on the instance's
   JSON port, and ``arduplane --model JSON:127.0.0.1 --defaults <parm>`` in
   ``DIR/ardupilot`` (its scratch folder: EEPROM, dataflash logs), on a free
   instance (:func:`sil.ardupilot.sitl.reserve_instance`);
2. connect to its MAVLink port (TCP 5760 + 10 I, which the simulation waits
   for), tapped to the logger's ``gcs`` tap so ArduPilot's stream is in the
   log under ``mavlink/<NAME>``, as qpsil's autopilot's is; ask for the
   telemetry rates; set the scenario's ``[params]`` (ArduPilot's names);
   run the ``before_release`` hook with ``{"gcs": "tcp:...:5762 + 10 I"}``
   (SERIAL1: a push goes there); read every parameter for the metadata;
3. wait until ArduPilot is ready to arm (pre-arm checks, 3D fix, EKF
   position), then fly each step:

   ==================  =======================================================
   arm                 GUIDED (QLOITER if no takeoff follows), arm
   takeoff height_m    MAV_CMD_NAV_TAKEOFF in GUIDED (a VTOL takeoff); done
                       within 0.3 m and 0.3 m/s of the height; then QLOITER
   hover duration_s    QLOITER, sticks centred (holds position and height)
   climb height_m      QLOITER, throttle stick up or down, then centred
   test                a step: QSTABILIZE in hover, FBWA in forward flight,
                       the stick at the demand after 1 s level; a sweep in
                       hover: ArduPilot's SystemID in QHOVER; any other
                       test: injected on the physics side of the JSON link
                       (sil.ardupilot.flighttests has them all)
   transition          CRUISE with the throttle stick at AIRSPEED_CRUISE;
                       done at "Transition done"; with hold_airspeed_mps:
                       FBWA below AIRSPEED_MIN (ArduPlane's transition
                       airspeed wait), the throttle stick on an airspeed
                       loop until the airspeed holds
   cruise duration_s   CRUISE (airspeed_mps: the throttle stick asks for it);
                       in a held transition, FBWA holding the airspeed
   back_transition     QLOITER; done below 1 m/s ground speed in a VTOL mode
   land                QLAND; done when ArduPilot disarms
   disarm              disarm
   ==================  =======================================================

   Not flown by ArduPilot, refused before anything starts (file:line): a
   climb in forward flight, yaw tests, setpoint sweeps or doublets outside
   the hover, an initial condition other than the ground. ``after_step``
   hooks run a program after a step (QAUTOTUNE, QUIKTUNE).

The physics answers every servo frame (lockstep); ``--realtime --speed X``
paces SITL itself at X times real time (its ``--speedup``), the default
lets it run as fast as the physics answers. Timeouts are in simulated
seconds (the scenario's, the boot's
:data:`READY_TIMEOUT_S`); a wall-clock watchdog catches a stalled session.
Step tests are kept in the metadata (``ardupilot_tests``: axis, demand as
flown, stick, onset by ArduPilot's RC_CHANNELS, end), which the logger
writes into the MCAP ``session`` record, so the log alone is enough to
measure them.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import json
import os
import signal
import time
from pathlib import Path
from typing import Any, Awaitable, Callable, Mapping

from kernel import __version__
from kernel.dialect import Message, mavlink
from kernel.errors import ConfigError, QpsilError
from kernel.files import write_json_atomic
from kernel.state import format_number
from sil.scenario import Scenario, Step
from sil.supervisor import _PR_SET_PDEATHSIG, ChildResult, SessionConfig, SessionFailed, SessionResult, _Child
from sil.wire.endpoints import parse
from sil.wire.errors import LinkError
from sil.wire.link import parse_endpoint
from sil.wire.params import param_id_text
from sil.wire.stream import StreamLink

from . import default_parm
from .flighttests import Control, FlightTests, Planner
from .parmfile import read_parm
from .plane import MODES, VTOL_MODES, Sticks, mode_name, ready_to_arm
from .sitl import Instance, Reservation, command, find_binary, reserve_instance

READY_TIMEOUT_S = 180.0  # simulated s from boot to ready-to-arm (measured: 24.8 s)
LEAD_IN_S = 1.0  # level QSTABILIZE before a step (sysid.signals.DEFAULT_DELAY_S)
TAKEOFF_TOL_M, TAKEOFF_TOL_MPS = 0.3, 0.3
STOPPED_MPS = 1.0
_RC_PERIOD_S = 0.05  # wall s between RC overrides
_AP = (1, 1)
#: Telemetry asked for (Hz of simulated time); the 100 Hz ones time the step tests.
RATES_HZ = {
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 100, mavlink.MAVLINK_MSG_ID_RC_CHANNELS: 100,
    mavlink.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT: 100, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 25,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10, mavlink.MAVLINK_MSG_ID_VFR_HUD: 10,
    mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 25, mavlink.MAVLINK_MSG_ID_SYS_STATUS: 4,
    193: 4, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 4,  # 193: EKF_STATUS_REPORT (ardupilotmega), for the log
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 4, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 4,
}
# Decoded by the session (the rest only goes to the log, undecoded).
_WANT = {mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_RC_CHANNELS,
         mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_VFR_HUD,
         mavlink.MAVLINK_MSG_ID_SYS_STATUS, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
         mavlink.MAVLINK_MSG_ID_STATUSTEXT, mavlink.MAVLINK_MSG_ID_COMMAND_ACK, mavlink.MAVLINK_MSG_ID_PARAM_VALUE,
         mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION}
_SUPPORTED = ("arm", "disarm", "takeoff", "climb", "hover", "test", "transition", "cruise", "back_transition",
              "land")


def check_scenario(scenario: Scenario) -> None:
    """ConfigError (file:line) for what ArduPilot cannot fly (module doc)."""
    where = scenario.path or scenario.name
    if scenario.initial.kind != "ground":
        raise ConfigError(f"{where}: [initial] kind {scenario.initial.kind!r}: with --autopilot ardupilot a "
                          "session starts on the ground (ArduPilot boots there)")
    regime = "quad"
    for i, step in enumerate(scenario.steps):
        at = f"{where}:{step.line}: step {i + 1} ({step.describe()})"
        if step.action not in _SUPPORTED:
            raise ConfigError(f"{at}: not flown with --autopilot ardupilot")
        if step.action == "transition":
            if step.hold_airspeed_mps is not None and regime != "quad":
                raise ConfigError(f"{at}: a held transition starts from the hover")
            regime = "transition" if step.hold_airspeed_mps is not None else "fw"
        elif step.action == "back_transition":
            regime = "quad"
        elif step.action == "climb" and regime != "quad":
            raise ConfigError(f"{at}: a climb in forward flight is not flown with --autopilot ardupilot "
                              "(climb in hover, before the transition)")
        elif step.action == "test":
            if step.axis == "yaw":
                raise ConfigError(f"{at}: with --autopilot ardupilot tests are on roll or pitch")
            inj = step.injection or ("setpoint" if step.signal == "step" else "output")
            if step.signal == "step" and inj != "setpoint":
                raise ConfigError(f"{at}: with --autopilot ardupilot a step is a setpoint step (the stick)")
            if step.signal == "sweep" and inj == "setpoint" and regime != "quad":
                raise ConfigError(f"{at}: a setpoint sweep is flown only in hover (SystemID, SID_AXIS 1/2); "
                                  "in forward flight sweeps are injected on the outputs")
            if step.duration_s is not None and step.duration_s <= LEAD_IN_S:
                raise ConfigError(f"{at}: duration_s must exceed the {LEAD_IN_S:g} s level lead-in")


def _firmware_setup() -> None:  # pragma: no cover - runs in the child
    """Die with the supervisor, by SIGKILL: arduplane ignores SIGTERM once its
    physics is gone (it keeps resending servo frames), and the supervisor's
    death takes the flight process with it."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    except OSError:
        pass


class _Firmware(_Child):
    """arduplane as a supervised child (not a ``python -m`` module)."""

    async def start_command(self, cmd: list[str], cwd: Path) -> None:
        cwd.mkdir(parents=True, exist_ok=True)
        with open(self.log, "ab") as log:
            log.write(("$ " + " ".join(cmd) + f"   (in {cwd})\n").encode())
            log.flush()
            try:
                self.proc = await asyncio.create_subprocess_exec(
                    *cmd, cwd=cwd, stdin=asyncio.subprocess.DEVNULL, stdout=log, stderr=log,
                    start_new_session=True, preexec_fn=_firmware_setup)
            except OSError as exc:
                raise SessionFailed(f"arduplane would not start: {exc}") from None


class ArduPilotSession(FlightTests):
    """One session flown by ArduPlane SITL (see the module doc);
    ``await ArduPilotSession(cfg).run()`` returns a SessionResult."""

    def __init__(self, cfg: SessionConfig, *, status: Callable[[dict[str, Any]], None] | None = None,
                 event: Callable[[float, str], None] | None = None,
                 before_release: Callable[[dict[str, str]], Any] | None = None,
                 ready: Callable[[dict[str, Any]], None] | None = None,
                 planner: Planner | None = None,
                 after_step: Mapping[int, Callable[["ArduPilotSession"], Awaitable[Any]]] | None = None) -> None:
        """``ready(ports)`` is called once ArduPilot's ports are known (``gcs``:
        where a ground station or ``qpsil push`` reaches it), as for the
        Python autopilot's session. ``planner``: who plans its test signals
        (:class:`sil.ardupilot.flighttests.Planner`); ``after_step``:
        coroutines run after the step of that index (0-based), e.g. a tuning
        program (:meth:`FlightTests.qautotune`)."""
        check_scenario(cfg.scenario)
        if cfg.signing_key is not None:
            raise ConfigError("--signing-key with --autopilot ardupilot: ArduPilot keeps its own signing key "
                              "(SETUP_SIGNING); qpsil signs only its own autopilot's ground link")
        self.ready_cb = ready
        self.binary = find_binary(cfg.ardupilot_bin)
        self.parm = [Path(p) for p in (cfg.ardupilot_parm or (default_parm(),))]
        self.servo_parm = self.parm[0]
        defaults: dict[str, float] = {}
        for p in self.parm:
            defaults.update(read_parm(p))
        self.sim_rate_hz = float(defaults.get("SIM_RATE_HZ", 1200.0))
        self.cfg = cfg
        self.scenario = cfg.scenario
        self.out = cfg.out_dir
        self.status_cb, self.event_cb, self.before_release = status, event, before_release
        self.children: dict[str, _Child] = {"logger": _Child("logger", self.out),
                                            "flight": _Child("flight", self.out),
                                            "ardupilot": _Firmware("ardupilot", self.out)}
        self.link: StreamLink | None = None
        self._tap_gcs: tuple[str, int] | None = None
        self.reservation: Reservation | None = None
        self.instance: Instance | None = None
        self.autopilot_ports: dict[str, str] = {}
        self._inbox: list[Message] = []
        self._wake = asyncio.Event()
        self._chunks: dict[int, list[str]] = {}
        self.sim_time = 0.0
        self.mode: int | None = None
        self.armed = False
        self.health: int | None = None
        self.gps_fix: int | None = None
        self.has_position = False
        self.height = 0.0
        self.vz = 0.0
        self.groundspeed = 0.0
        self.airspeed = 0.0
        self.rc_echo: list[tuple[float, int, int]] = []  # (t, chan1, chan2) as ArduPilot reads them
        self.rc = [1500, 1500, 1000, 1500]
        self.texts: list[tuple[float, str]] = []
        self.events: list[tuple[float, str]] = []
        self.step_times: list[tuple[int, str, float, float]] = []
        self.tests: list[dict[str, Any]] = []
        self.params: dict[str, float] = {}
        self.sticks = Sticks()
        self.failure: str | None = None
        self.version = ""
        self.step_index = -1
        self.last_telemetry = time.monotonic()
        self.t_release = 0.0
        self.t_end = 0.0
        self.planner = planner
        self.after_step = dict(after_step or {})
        self.control: Control | None = None
        self.regime = "quad"
        self.throttle = 0.0
        self.hold_stick: int | None = None
        self.hold_target = 0.0
        self.hold_i = 0.0
        self.tuning_runs: list[dict[str, Any]] = []

    # -- messages --------------------------------------------------------------
    def _on_readable(self) -> None:
        assert self.link is not None
        try:
            batch = self.link.recv(0.0)
        except LinkError as exc:
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(self.link.fileno())
            self._fail(f"ardupilot link: {exc}")
            return
        if not self.link.connected:
            self._fail(f"ardupilot closed its MAVLink port ({self.link.stats.last_error})")
        for msg in batch:
            self._dispatch(msg)

    def _dispatch(self, msg: Message) -> None:
        if (msg.get_srcSystem(), msg.get_srcComponent()) != _AP:
            return
        kind = msg.get_type()
        self.last_telemetry = time.monotonic()
        if kind == "HEARTBEAT":
            if msg.type != mavlink.MAV_TYPE_GCS:
                if msg.custom_mode != self.mode and self.mode is not None:
                    self._event(f"mode {mode_name(msg.custom_mode)}")
                self.mode = msg.custom_mode
                self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        elif kind == "ATTITUDE" or kind == "SYSTEM_TIME":
            self.sim_time = max(self.sim_time, msg.time_boot_ms / 1000.0)
        elif kind == "LOCAL_POSITION_NED":
            self.height, self.vz = -msg.z, -msg.vz
            self.has_position = True
        elif kind == "VFR_HUD":
            self.groundspeed, self.airspeed, self.throttle = msg.groundspeed, msg.airspeed, msg.throttle
        elif kind == "RC_CHANNELS":
            self.rc_echo.append((msg.time_boot_ms / 1000.0, msg.chan1_raw, msg.chan2_raw))
            del self.rc_echo[:-3000]  # 30 s at 100 Hz: a test looks back at its stick changes
        elif kind == "SYS_STATUS":
            self.health = msg.onboard_control_sensors_health
        elif kind == "GPS_RAW_INT":
            self.gps_fix = msg.fix_type
        elif kind == "STATUSTEXT":
            text = self._statustext(msg)
            if text is not None:
                self.texts.append((self.sim_time, text))
                self._event(text)
                if text.startswith("ArduPlane V") and not self.version:
                    self.version = text
                if (self.armed and msg.severity <= mavlink.MAV_SEVERITY_CRITICAL
                        and not text.startswith("PreArm")):
                    self._fail(f"ardupilot: {text}")
        elif kind in ("COMMAND_ACK", "PARAM_VALUE", "AUTOPILOT_VERSION"):
            self._inbox.append(msg)
            del self._inbox[:-2000]
        self._wake.set()

    def _statustext(self, msg: Message) -> str | None:
        text = param_id_text(msg.text) if isinstance(msg.text, bytes) else msg.text.rstrip("\x00")
        ident = getattr(msg, "id", 0)
        if not ident:
            return text
        self._chunks.setdefault(ident, []).append(text)
        if len(text) < 50 or len(self._chunks[ident]) > 20:
            return "".join(self._chunks.pop(ident))
        return None

    def _event(self, text: str) -> None:
        self.events.append((self.sim_time, text))
        if self.event_cb:
            self.event_cb(self.sim_time, text)

    def _fail(self, reason: str) -> None:
        if self.failure is None:
            self.failure = reason
        self._wake.set()

    def _send(self, msg: Message) -> None:
        assert self.link is not None
        self.link.send(msg)

    # -- waiting -----------------------------------------------------------------
    async def _until(self, pred: Callable[[], bool], sim_timeout: float, what: str) -> None:
        """Until ``pred()``; SessionFailed after ``sim_timeout`` simulated s, on
        a failure, or when the telemetry stalls for stall_timeout_s wall s."""
        t0 = self.sim_time
        while True:
            if self.failure:
                raise SessionFailed(self.failure)
            if pred():
                return
            if self.sim_time - t0 > sim_timeout:
                raise SessionFailed(f"{what}: not done within {sim_timeout:g} s of simulation "
                                    f"(mode {mode_name(self.mode)}, height {self.height:.2f} m, "
                                    f"groundspeed {self.groundspeed:.1f} m/s)")
            if time.monotonic() - self.last_telemetry > self.cfg.stall_timeout_s:
                raise SessionFailed(f"{what}: no telemetry from ArduPilot for {self.cfg.stall_timeout_s:g} s "
                                    f"(simulation stalled at t = {self.sim_time:.2f} s): "
                                    f"{self.children['ardupilot'].tail()}")
            self._wake.clear()
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._wake.wait(), 0.05)

    async def _sim_sleep(self, seconds: float, what: str) -> None:
        t_end = self.sim_time + seconds
        await self._until(lambda: self.sim_time >= t_end, seconds + 5.0, what)

    async def _reply(self, pred: Callable[[Message], bool], timeout_s: float) -> Message | None:
        deadline = time.monotonic() + timeout_s
        while True:
            for i, m in enumerate(self._inbox):
                if pred(m):
                    del self._inbox[i]
                    return m
            if self.failure:
                raise SessionFailed(self.failure)
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self._wake.clear()
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._wake.wait(), min(left, 0.05))

    async def _command(self, cmd: int, *params: float, tries: int = 5) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(tries):
            self._send(mavlink.MAVLink_command_long_message(*_AP, cmd, attempt, *p))
            ack = await self._reply(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd, 1.0)
            if ack is not None:
                return ack.result
        raise SessionFailed(f"no COMMAND_ACK from ArduPilot for command {cmd} after {tries} tries")

    async def _set_mode(self, name: str) -> None:
        number = MODES[name]
        for _ in range(5):
            result = await self._command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                         number)
            if result != mavlink.MAV_RESULT_ACCEPTED:
                raise SessionFailed(f"ArduPilot refused mode {name} (MAV_RESULT {result}) in "
                                    f"{mode_name(self.mode)}: {self._last_text()}")
            with contextlib.suppress(SessionFailed):
                await self._until(lambda: self.mode == number, 2.0, f"mode {name}")
            if self.mode == number:
                return
        raise SessionFailed(f"ArduPilot did not enter {name} (still {mode_name(self.mode)})")

    def _last_text(self) -> str:
        return self.texts[-1][1] if self.texts else "(no STATUSTEXT)"

    async def _set_params(self, params: dict[str, float]) -> None:
        for name, value in params.items():
            for _ in range(5):
                self._send(mavlink.MAVLink_param_set_message(*_AP, name.encode(), float(value),
                                                             mavlink.MAV_PARAM_TYPE_REAL32))
                echo = await self._reply(lambda m, n=name: m.get_type() == "PARAM_VALUE"
                                         and param_id_text(m.param_id) == n, 1.0)
                if echo is None:
                    continue
                if abs(echo.param_value - value) > 1e-6 * max(1.0, abs(value)):
                    raise SessionFailed(f"ArduPilot rejected parameter {name} = {value:g} (kept "
                                        f"{echo.param_value:g}): {self._last_text()}")
                self.params[name] = float(echo.param_value)
                break
            else:
                raise SessionFailed(f"ArduPilot did not answer PARAM_SET {name} (is it one of its parameters?)")

    async def _read_params(self) -> dict[str, float]:
        self._send(mavlink.MAVLink_param_request_list_message(*_AP))
        got: dict[str, float] = {}
        count = None
        while True:
            m = await self._reply(lambda m: m.get_type() == "PARAM_VALUE", 2.0)
            if m is None:
                break
            got[param_id_text(m.param_id)] = float(m.param_value)
            count = m.param_count
            if len(got) >= count:
                break
        if count is not None and len(got) < count:
            self._event(f"parameter list: {len(got)} of {count} arrived (the metadata has those)")
        return got

    # -- RC --------------------------------------------------------------------
    @property
    def rc(self) -> list[int]:
        """The sticks (PWM us, channels 1-4) the RC override holds."""
        return self._rc

    @rc.setter
    def rc(self, values: list[int]) -> None:
        # Sent at once, not at the RC loop's next wall-clock tick: in lockstep
        # that tick is several simulated tenths later, and a mode change sent
        # right after (GUIDED -> QLOITER after the takeoff) must find the
        # throttle already centred, or QLOITER sinks on the arm step's low stick.
        self._rc = list(values)
        self.send_rc()

    def set_stick(self, channel: int, pwm: int) -> None:
        """One stick (0-based channel), sent at once."""
        self._rc[channel] = int(pwm)
        self.send_rc()

    def send_rc(self) -> None:
        if self.link is not None and self.link.connected:
            ch = list(self._rc) + [0] * 14  # 0: channel released
            self._send(mavlink.MAVLink_rc_channels_override_message(*_AP, *ch[:18]))

    async def _rc_loop(self) -> None:
        while True:
            self.send_rc()
            await asyncio.sleep(_RC_PERIOD_S)

    # -- the steps -------------------------------------------------------------
    async def _step(self, i: int, step: Step) -> None:
        a = step.action
        what = f"step {i + 1} ({step.describe()}, {self.scenario.path}:{step.line})"
        t = step.timeout_s
        nxt = self.scenario.steps[i + 1].action if i + 1 < len(self.scenario.steps) else ""
        if a == "arm":
            self.rc = [1500, 1500, 1000, 1500]
            await self._set_mode("GUIDED" if nxt == "takeoff" else "QLOITER")
            for _ in range(5):
                result = await self._command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                if result == mavlink.MAV_RESULT_ACCEPTED:
                    break
                await self._sim_sleep(1.0, what)
            else:
                raise SessionFailed(f"{what}: ArduPilot refused to arm: {self._last_text()}")
            await self._until(lambda: self.armed, t, what)
        elif a == "disarm":
            await self._command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
            await self._until(lambda: not self.armed, t, what)
        elif a == "takeoff":
            h = float(step.height_m or 0.0)
            if self.mode != MODES["GUIDED"]:
                await self._set_mode("GUIDED")
            result = await self._command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, h)
            if result != mavlink.MAV_RESULT_ACCEPTED:
                raise SessionFailed(f"{what}: ArduPilot refused the VTOL takeoff (MAV_RESULT {result}): "
                                    f"{self._last_text()}")
            await self._until(lambda: abs(self.height - h) < TAKEOFF_TOL_M and abs(self.vz) < TAKEOFF_TOL_MPS,
                              t, what)
            self.rc = [1500, 1500, 1500, 1500]
            await self._set_mode("QLOITER")
        elif a == "hover":
            self.rc = [1500, 1500, 1500, 1500]
            if self.mode not in (MODES["QLOITER"], MODES["QHOVER"]):
                await self._set_mode("QLOITER")
            await self._sim_sleep(float(step.duration_s or 0.0), what)
        elif a == "climb":
            await self._climb(float(step.height_m or 0.0), t, what)
        elif a == "test":
            await self._flight_test(i, step, what)
        elif a == "transition" and step.hold_airspeed_mps is not None:
            await self._held_transition(step, what)
        elif a == "transition":
            self.rc = [1500, 1500, self.sticks.airspeed_pwm(self.params.get("AIRSPEED_CRUISE", 18.0)), 1500]
            n = len(self.texts)
            await self._set_mode("CRUISE")
            await self._until(lambda: any(x == "Transition done" for _, x in self.texts[n:]), t, what)
            self.regime = "fw"
        elif a == "cruise" and self.regime == "transition":
            await self._hold_airspeed(t, what, duration=float(step.duration_s or 0.0))
        elif a == "cruise":
            v = step.airspeed_mps if step.airspeed_mps is not None else self.params.get("AIRSPEED_CRUISE", 18.0)
            self.rc = [1500, 1500, self.sticks.airspeed_pwm(v), 1500]
            if self.mode != MODES["CRUISE"]:
                await self._set_mode("CRUISE")
            await self._sim_sleep(float(step.duration_s or 0.0), what)
        elif a == "back_transition":
            self.rc = [1500, 1500, 1500, 1500]
            self.regime, self.hold_stick = "quad", None
            await self._set_mode("QLOITER")
            await self._until(lambda: self.groundspeed < STOPPED_MPS and self.mode in VTOL_MODES, t, what)
        elif a == "land":
            self.rc = [1500, 1500, 1500, 1500]
            await self._set_mode("QLAND")
            await self._until(lambda: not self.armed, t, what)

    async def _climb(self, h: float, timeout: float, what: str) -> None:
        if self.mode not in (MODES["QLOITER"], MODES["QHOVER"]):
            await self._set_mode("QLOITER")
        up = h > self.height
        for fast, slow_within in ((300, 2.0), (100, 0.2)):
            self.rc = [1500, 1500, 1500 + (fast if up else -fast), 1500]
            await self._until(lambda: (self.height >= h - slow_within) if up else (self.height <= h + slow_within),
                              timeout, what)
        self.rc = [1500, 1500, 1500, 1500]
        await self._until(lambda: abs(self.vz) < TAKEOFF_TOL_MPS, timeout, what)

    async def _test(self, step: Step, what: str) -> None:
        axis = step.axis or "roll"
        pwm, demand = self.sticks.angle_pwm(axis, float(step.amplitude or 0.0))
        ch = 0 if axis == "roll" else 1
        self.rc = [1500, 1500, 1500, 1500]
        await self._set_mode("QSTABILIZE")
        t_start = self.sim_time
        await self._sim_sleep(LEAD_IN_S, what)
        self.set_stick(ch, pwm)
        t_cmd = self.sim_time
        duration = float(step.duration_s or 6.0)
        await self._sim_sleep(duration - LEAD_IN_S, what)
        self.rc = [1500, 1500, 1500, 1500]
        t_end = self.sim_time
        onset = next((t for t, c1, c2 in self.rc_echo if t >= t_cmd - 0.5 and (c1, c2)[ch] == pwm), None)
        self.tests.append({"mode": "quad", "axis": axis, "signal": "step", "injection": "setpoint",
                           "amplitude_rad": demand, "requested_rad": step.amplitude,
                           "stick_pwm": pwm, "channel": ch + 1, "t_start": t_start, "t_command": t_cmd,
                           "t_onset": onset, "t_end": t_end, "flight_mode": "QSTABILIZE"})
        if onset is None:
            raise SessionFailed(f"{what}: ArduPilot's RC_CHANNELS never showed the step's stick ({pwm} us)")
        await self._set_mode("QLOITER")

    # -- set-up and the session ------------------------------------------------
    def _flight_args(self, json_port: int, tap_json: str) -> list[str]:
        cfg, wind = self.cfg, self.scenario.wind
        return ["--backend", "ardupilot-json", "--bind", f"udp:127.0.0.1:{json_port}",
                f"--parm={self.servo_parm}", f"--tap={tap_json}",
                f"--physics-rate={format_number(self.sim_rate_hz)}", f"--wind={wind.to_arg()}",
                f"--turbulence={wind.turbulence}", f"--seed={cfg.seed}", "--timeout=60"]

    def _write_metadata(self) -> None:
        cfg = self.cfg
        meta = {
            "scenario": self.scenario.source, "scenario_name": self.scenario.name, "seed": str(cfg.seed),
            "clock": "lockstep" if cfg.lockstep else f"realtime x{cfg.speed:g} (SITL --speedup)",
            "autopilot": "ardupilot", "ardupilot_binary": str(self.binary),
            "ardupilot_version": self.version, "ardupilot_instance": str(self.instance.number if self.instance else ""),
            "ardupilot_defaults": json.dumps([str(p) for p in self.parm]),
            "physics_rate_hz": format_number(self.sim_rate_hz),
            "params": json.dumps(self.params, sort_keys=True), "ardupilot_tests": json.dumps(self.tests),
            "ardupilot_tuning": json.dumps(self.tuning_runs),
            "qpsil_version": __version__,
        }
        write_json_atomic(self.out / "metadata.json", meta)

    async def _connect(self, port: int) -> StreamLink:
        deadline = time.monotonic() + self.cfg.startup_timeout_s
        fw = self.children["ardupilot"]
        while True:
            if fw.proc is not None and fw.proc.returncode is not None:
                raise SessionFailed(f"arduplane exited with code {fw.proc.returncode} while starting: {fw.tail()}")
            try:
                return StreamLink("ardupilot", parse(f"tcp:127.0.0.1:{port}"), tap=self._tap_gcs,
                                  accept_ids=_WANT, connect_timeout_s=1.0)
            except LinkError:
                if time.monotonic() > deadline:
                    raise SessionFailed(f"arduplane's MAVLink port {port} did not open within "
                                        f"{self.cfg.startup_timeout_s:g} s: {fw.tail()}") from None
                await asyncio.sleep(0.1)

    async def run(self) -> SessionResult:
        self.out.mkdir(parents=True, exist_ok=True)
        t0 = time.monotonic()
        loop = asyncio.get_running_loop()
        ok, reason = False, ""
        watchers: list[asyncio.Task] = []
        rc_task: asyncio.Task | None = None
        try:
            (self.out / "scenario.toml").write_text(self.scenario.source)
            self.reservation = reserve_instance()
            self.instance = inst = self.reservation.instance
            logger, flight, fw = (self.children[n] for n in ("logger", "flight", "ardupilot"))
            await logger.start(self.cfg.python, "sil.logger", ["--out", str(self.out / "session.mcap"),
                                                                "--metadata", str(self.out / "metadata.json")])
            ports = await logger.ports(self.cfg.startup_timeout_s)
            self._tap_gcs = parse_endpoint(ports["tap_gcs"], what="logger port file")
            self._write_metadata()
            await flight.start(self.cfg.python, "sil.flight", self._flight_args(inst.json_port, ports["tap_json"]))
            flight_ports = await flight.ports(self.cfg.startup_timeout_s)
            if "control" in flight_ports:
                self.control = Control(parse_endpoint(flight_ports["control"], what="flight port file"))
            serial2 = None
            if self.cfg.gcs_targets:
                host, port = parse_endpoint(self.cfg.gcs_targets[0], what="--telemetry")
                serial2 = f"udpclient:{host}:{port}"
            # lockstep: SITL runs as fast as the physics answers; real time: it paces itself
            speedup = 1000.0 if self.cfg.lockstep else self.cfg.speed
            await fw.start_command(command(self.binary, inst, self.parm, heading_deg=self.scenario.initial.heading_deg,
                                           serial2=serial2, speedup=speedup),
                                   self.out / "ardupilot")  # type: ignore[attr-defined]
            write_json_atomic(self.out / "pids.json",
                              {n: c.proc.pid for n, c in self.children.items() if c.proc is not None}, indent=None)
            self.link = await self._connect(inst.mavlink_port)
            self.t_release = time.monotonic()
            loop.add_reader(self.link.fileno(), self._on_readable)
            for child in self.children.values():
                watchers.append(asyncio.create_task(self._watch(child)))
            rc_task = asyncio.create_task(self._rc_loop())
            await self._until(lambda: self.mode is not None, 30.0, "ArduPilot's first HEARTBEAT")
            for msg_id, hz in RATES_HZ.items():
                self._send(mavlink.MAVLink_command_long_message(*_AP, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                                msg_id, 1e6 / hz, 0, 0, 0, 0, 0))
            params = {**self.scenario.params, **self.cfg.extra_params}
            if any(k.startswith("SID_") for k in params):
                # SID_AXIS enables the other SID_* parameters: it goes first
                params = {"SID_AXIS": params.get("SID_AXIS", 10.0), **params}
            if params:
                await self._set_params(params)
            self.autopilot_ports = {"gcs": f"tcp:127.0.0.1:{inst.gcs_port}",
                                    "mavlink": f"tcp:127.0.0.1:{inst.mavlink_port}"}
            if self.ready_cb is not None:
                self.ready_cb(dict(self.autopilot_ports))
            if self.before_release is not None:
                try:
                    await loop.run_in_executor(None, self.before_release, dict(self.autopilot_ports))
                except Exception as exc:
                    raise SessionFailed(f"before release: {exc}") from None
            self.params = await self._read_params()
            self.sticks = Sticks.of(self.params)
            self._write_metadata()
            await self._until(lambda: ready_to_arm(self.health, self.gps_fix, self.has_position), READY_TIMEOUT_S,
                              "ArduPilot ready to arm")
            self._event("ready to arm")
            for i, step in enumerate(self.scenario.steps):
                self.step_index = i
                start = self.sim_time
                self._status()
                status_task = asyncio.create_task(self._status_loop())
                try:
                    await self._step(i, step)
                    hook = self.after_step.get(i)
                    if hook is not None:
                        await hook(self)
                finally:
                    status_task.cancel()
                self.step_times.append((i, step.describe(), start, self.sim_time))
            self.step_index = len(self.scenario.steps)
            self.t_end = time.monotonic()
            ok, reason = True, "scenario complete"
        except SessionFailed as exc:
            reason = str(exc)
        except (QpsilError, KeyError, OSError) as exc:
            what = f"a port file lacks the key {exc}" if isinstance(exc, KeyError) else str(exc)
            reason = f"session set-up failed: {what}"
        except asyncio.CancelledError:
            task = asyncio.current_task()
            if task is not None:
                task.uncancel()
            reason = "interrupted"
        finally:
            self.t_end = self.t_end or time.monotonic()
            for w in watchers:
                w.cancel()
            if rc_task is not None:
                rc_task.cancel()
            if self.control is not None:
                self.control.close()
            if self.link is not None:
                with contextlib.suppress(Exception):
                    loop.remove_reader(self.link.fileno())
            with contextlib.suppress(OSError):
                self._write_metadata()
            if self.link is not None:
                # we close first: the TIME_WAIT is then on our ephemeral port,
                # not on the instance's port the next session binds
                self.link.close()
            await self.children["ardupilot"].stop(5.0)
            await self.children["flight"].stop(5.0)
            await asyncio.sleep(0.2)
            await self.children["logger"].stop(15.0)
            if self.reservation is not None:
                self.reservation.release()
        wall = self.t_end - (self.t_release or t0)
        res = SessionResult(ok=ok, reason=reason, out_dir=self.out, log_path=self.out / "session.mcap",
                            sim_time_s=self.sim_time, wall_time_s=wall,
                            children=[self._result(c) for c in self.children.values()],
                            step_times=self.step_times, events=self.events)
        summary = res.to_json()
        summary["autopilot"] = "ardupilot"
        summary["ardupilot_tests"] = self.tests
        summary["ardupilot_tuning"] = self.tuning_runs
        write_json_atomic(self.out / "summary.json", summary)
        return res

    def _result(self, child: _Child) -> ChildResult:
        res = child.result()
        if child.name == "ardupilot" and self.link is not None:
            res.stats.update({"link": self.link.stats.as_dict(), "instance": self.instance.number if self.instance
                              else None, "binary": str(self.binary), "pid": os.getpid()})
        return res

    async def _watch(self, child: _Child) -> None:
        assert child.proc is not None
        code = await child.proc.wait()
        if not child.expected_exit:
            how = f"was killed by signal {-code}" if code < 0 else f"exited with code {code}"
            self._fail(f"{child.name} process {how}: {child.tail()}")

    async def _status_loop(self) -> None:
        while True:
            await asyncio.sleep(0.1)
            self._status()

    def _status(self) -> None:
        if self.status_cb is None:
            return
        steps = self.scenario.steps
        wall = time.monotonic() - self.t_release if self.t_release else 0.0
        label = steps[self.step_index].describe() if 0 <= self.step_index < len(steps) else "-"
        self.status_cb({"sim_time": self.sim_time, "mode": mode_name(self.mode).lower(), "armed": self.armed,
                        "step": self.step_index + 1, "steps": len(steps), "label": label,
                        "rtf": self.sim_time / wall if wall > 0 else 0.0})


__all__ = ["ArduPilotSession", "check_scenario", "READY_TIMEOUT_S", "RATES_HZ"]

