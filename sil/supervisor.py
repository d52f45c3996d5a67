"""The session supervisor behind ``qpsil run``: one asyncio program that
starts the logger, flight and autopilot processes, wires their UDP ports,
uploads the scenario to the autopilot as a mission, releases the paused
simulation at t = 0, watches the flight, and stops everything cleanly.

It starts the three processes by module name (``python -m sil.logger``,
``python -m sil.flight``, ``python -m autopilot``) and imports none of them.
Every port is picked by the kernel (bind to port 0, reported through a port
file), so sessions run side by side; only the autopilot's ground link may
ask for a fixed port (``gcs_port``), and takes a free one when another
session holds it (the port file says so). Children run in their own session and
receive SIGTERM if the supervisor itself dies (``PR_SET_PDEATHSIG``), so no
process outlives a session. Each child's stderr goes to ``DIR/<name>.log``
and its counters to ``DIR/<name>.stats.json``; a failure names the process
and quotes the end of its log.

Timeouts of scenario steps are in simulated seconds, measured from the
autopilot's telemetry; a wall-clock watchdog catches a stalled session.

A lockstep session ends at a simulated instant the scenario defines: the
autopilot pauses the flight ``tail_s`` after the mission completes
(``--end-after-mission``) and says so; the supervisor waits for that before
it stops the processes, so the same scenario and seed give the same log.
``sensors`` ("typical" or "ideal") and ``airframe`` ("varied" or "nominal")
go to the flight; with ideal sensors the autopilot flies on the truth
(``AHRS_SRC`` 0), the behaviour before the sensor model.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import ctypes
import json
import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Awaitable, Callable, TypeVar

from kernel import __version__
from kernel.dialect import Message, mavlink
from kernel.errors import ConfigError, QpsilError
from kernel.files import write_json_atomic
from kernel.state import check_seed, format_number
from kernel.telemetry import FlightMode
from sil.errors import SilError
from sil.wire.errors import LinkError
from sil.wire.ids import AP_COMPONENT, AP_SYSTEM, GCS_COMPONENT, GCS_SYSTEM
from sil.wire.link import Link, format_endpoint, parse_endpoint
from sil.wire.signing import Signing, load_key

from .flightconfig import AIRFRAMES, SENSOR_SETS
from .mission import MissionItem, scenario_items
from .scenario import Scenario

# Messages the supervisor decodes; the per-step telemetry is skipped undecoded.
_MONITOR_IDS = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT,
    mavlink.MAVLINK_MSG_ID_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_VFR_HUD,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS,
    mavlink.MAVLINK_MSG_ID_STATUSTEXT,
    mavlink.MAVLINK_MSG_ID_COMMAND_ACK,
    mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
    mavlink.MAVLINK_MSG_ID_MISSION_REQUEST,
    mavlink.MAVLINK_MSG_ID_MISSION_ACK,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT,
    mavlink.MAVLINK_MSG_ID_MISSION_ITEM_REACHED,
    mavlink.MAVLINK_MSG_ID_PARAM_VALUE,
}

_REPLY_TYPES = {"HEARTBEAT", "COMMAND_ACK", "PARAM_VALUE", "MISSION_REQUEST_INT", "MISSION_REQUEST",
                "MISSION_ACK"}

_PR_SET_PDEATHSIG = 1
AUTOPILOTS = ("qpsil", "ardupilot")


def _child_setup() -> None:  # pragma: no cover - runs in the child
    """Die with the supervisor: ask the kernel for SIGTERM when it exits."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


class SessionFailed(SilError):
    """The session could not complete; the message says which part and why."""


@dataclass(frozen=True)
class SessionConfig:
    """Everything ``qpsil run`` needs; validated at construction."""

    scenario: Scenario
    out_dir: Path
    lockstep: bool = True
    speed: float = 1.0
    seed: int = 0
    physics_rate_hz: float = 400.0
    control_rate_hz: float = 100.0
    gcs_targets: tuple[str, ...] = ("udp:127.0.0.1:14550",)
    gcs_port: int = 0  # the autopilot's ground link port; 0 = any free one
    gcs_host: str = "127.0.0.1"  # 0.0.0.0 where a container publishes the port
    # the log's epoch (sil.log.clock): "auto" = fixed in lockstep (same seed,
    # same log times), the wall clock in real time; or fixed, now, ISO 8601, ns
    epoch: str = "auto"
    foxglove_live: str | None = None  # "HOST:PORT": the logger serves the channels on Foxglove's WebSocket
    params_file: Path | None = None
    python: str = sys.executable
    startup_timeout_s: float = 30.0
    stall_timeout_s: float = 30.0
    # Unused here (progress goes to Session's status callback); kept so the
    # callers that still pass it (qpsil run, autotune, validate) work.
    live: bool = True
    extra_params: dict[str, float] = field(default_factory=dict)
    # "qpsil" (python -m autopilot) or "ardupilot" (ArduPlane SITL, sil.ardupilot.session)
    autopilot: str = "qpsil"
    ardupilot_bin: Path | None = None  # default: $QPSIL_ARDUPILOT
    ardupilot_parm: tuple[Path, ...] = ()  # --defaults files (default: the shipped ardupilot.parm)
    #: MAVLink 2 signing key file of the autopilot's ground link: the
    #: autopilot gets it, and the supervisor signs with it.
    signing_key: Path | None = None
    sensors: str = "typical"
    airframe: str = "varied"

    def __post_init__(self) -> None:
        if self.autopilot not in AUTOPILOTS:
            raise ConfigError(f"--autopilot: expected one of {', '.join(AUTOPILOTS)}, got {self.autopilot!r}")
        if not (self.speed > 0 and math.isfinite(self.speed)):
            raise ConfigError(f"--speed must be a positive number, got {self.speed}")
        if self.signing_key is not None:
            load_key(self.signing_key)  # a bad key file is a one-line error before anything starts
        if self.sensors not in SENSOR_SETS:
            raise ConfigError(f"--sensors must be one of {', '.join(SENSOR_SETS)}, got {self.sensors!r}")
        if self.airframe not in AIRFRAMES:
            raise ConfigError(f"--airframe must be one of {', '.join(AIRFRAMES)}, got {self.airframe!r}")
        check_seed(self.seed, "--seed")
        for t in self.gcs_targets:
            parse_endpoint(t, what="--telemetry")
        if self.epoch not in ("auto", "now"):
            from sil.log.clock import parse_epoch

            try:
                parse_epoch(self.epoch)
            except ValueError as exc:
                raise ConfigError(f"--epoch: {exc}") from None
        if isinstance(self.gcs_port, bool) or not isinstance(self.gcs_port, int) \
                or not 0 <= self.gcs_port <= 65535:
            raise ConfigError(f"--gcs: port must be an integer in 0..65535, got {self.gcs_port!r}")


@dataclass
class ChildResult:
    name: str
    returncode: int | None
    stats: dict[str, Any]
    log: Path


@dataclass
class SessionResult:
    ok: bool
    reason: str
    out_dir: Path
    log_path: Path
    sim_time_s: float
    wall_time_s: float
    children: list[ChildResult]
    step_times: list[tuple[int, str, float, float]]  # index, label, start, end (sim s)
    events: list[tuple[float, str]]

    @property
    def real_time_factor(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else 0.0

    def to_json(self) -> dict[str, Any]:
        return {
            "ok": self.ok, "reason": self.reason, "log": str(self.log_path),
            "sim_time_s": self.sim_time_s, "wall_time_s": self.wall_time_s,
            "real_time_factor": self.real_time_factor,
            "steps": [{"index": i, "step": s, "start_s": a, "end_s": b} for i, s, a, b in self.step_times],
            "events": [{"t": t, "text": x} for t, x in self.events],
            "processes": {c.name: {"returncode": c.returncode, "stats": c.stats, "log": str(c.log)}
                          for c in self.children},
        }


class _Child:
    """One supervised process."""

    def __init__(self, name: str, out_dir: Path) -> None:
        self.name = name
        self.log = out_dir / f"{name}.log"
        self.stats_path = out_dir / f"{name}.stats.json"
        self.port_file = out_dir / ".ports" / f"{name}.json"
        self.proc: asyncio.subprocess.Process | None = None
        self.expected_exit = False

    async def start(self, python: str, module: str, args: list[str]) -> None:
        self.port_file.parent.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(FileNotFoundError):
            self.port_file.unlink()
        cmd = [python, "-m", module, *args, "--port-file", str(self.port_file),
               "--stats", str(self.stats_path)]
        env = dict(os.environ, PYTHONUNBUFFERED="1", MAVLINK20="1")
        with open(self.log, "ab") as log:
            log.write(("$ " + " ".join(cmd) + "\n").encode())
            log.flush()
            try:
                self.proc = await asyncio.create_subprocess_exec(
                    *cmd, stdin=asyncio.subprocess.DEVNULL, stdout=log, stderr=log, env=env,
                    start_new_session=True, preexec_fn=_child_setup)
            except OSError as exc:
                raise SessionFailed(f"{self.name} process would not start: {exc}") from None

    async def ports(self, timeout: float) -> dict[str, str]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc is not None and self.proc.returncode is not None:
                raise SessionFailed(f"{self.name} process exited with code {self.proc.returncode} "
                                    f"while starting: {self.tail()}")
            try:
                return json.loads(self.port_file.read_text())
            except (FileNotFoundError, json.JSONDecodeError):
                await asyncio.sleep(0.02)
        raise SessionFailed(f"{self.name} process did not report its ports within {timeout:g} s: {self.tail()}")

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.returncode is None

    def tail(self, lines: int = 3) -> str:
        try:
            text = self.log.read_text(errors="replace").strip().splitlines()
        except OSError:
            return "(no log)"
        body = [line for line in text if not line.startswith("$ ")]
        return " | ".join(body[-lines:]) if body else f"(empty log {self.log})"

    async def stop(self, grace_s: float) -> None:
        if not self.running:
            return
        self.expected_exit = True
        assert self.proc is not None
        with contextlib.suppress(ProcessLookupError):
            self.proc.send_signal(signal.SIGTERM)
        try:
            await asyncio.wait_for(self.proc.wait(), grace_s)
        except asyncio.TimeoutError:
            with contextlib.suppress(ProcessLookupError):
                self.proc.kill()
            await self.proc.wait()

    def result(self) -> ChildResult:
        try:
            stats = json.loads(self.stats_path.read_text())
        except (OSError, json.JSONDecodeError):
            stats = {}
        return ChildResult(self.name, self.proc.returncode if self.proc else None, stats, self.log)


class Session:
    """One SIL session. ``await Session(cfg).run()`` returns a SessionResult."""

    def __init__(self, cfg: SessionConfig, *, status: Callable[[dict[str, Any]], None] | None = None,
                 event: Callable[[float, str], None] | None = None,
                 before_release: Callable[[dict[str, str]], Any] | None = None,
                 ready: Callable[[dict[str, Any]], None] | None = None) -> None:
        """``ready(autopilot_ports)`` is called once the autopilot has bound its
        links (``"gcs"``: the ground link's endpoint; ``"gcs_taken"``: the
        port asked for, when another process held it). ``before_release(autopilot_ports)`` runs (in a worker thread) once the
        autopilot is up and the scenario parameters are set, before the
        mission is uploaded and the simulation released: the place to push
        gains over MAVLink to the autopilot's ``gcs`` port. Its exception
        fails the session with its message."""
        self.cfg = cfg
        self.before_release = before_release
        self.ready_cb = ready
        self.live_url: str | None = None
        self.autopilot_ports: dict[str, str] = {}
        self.scenario = cfg.scenario
        self.items: list[MissionItem] = scenario_items(cfg.scenario)
        self.out = cfg.out_dir
        self.status_cb = status
        self.event_cb = event
        self.children = {n: _Child(n, self.out) for n in ("logger", "flight", "autopilot")}
        self.link: Link | None = None
        self.ap_addr: tuple[str, int] | None = None
        self.flight_addr: tuple[str, int] | None = None
        # Replies the set-up waits for are queued, so a burst (a parameter
        # list) loses nothing between two waits.
        self._inbox: collections.deque[Message] = collections.deque(maxlen=4000)
        self._inbox_event = asyncio.Event()
        self._chunks: dict[int, list[str]] = {}
        # live state from telemetry
        self.sim_time = 0.0
        self.mode: int | None = None
        self.armed = False
        self.current_item = -1
        self.step_index = -1
        self.step_started = 0.0
        self.step_times: list[tuple[int, str, float, float]] = []
        self.events: list[tuple[float, str]] = []
        self.mission_done = asyncio.Event()
        self.session_end = asyncio.Event()  # the autopilot paused the flight (lockstep)
        self.failure: str | None = None
        self.failed = asyncio.Event()
        self.last_telemetry = time.monotonic()
        self.t_release = 0.0
        self.t_end = 0.0

    # -- message plumbing ----------------------------------------------------
    def _on_readable(self, link: Link | None = None) -> None:
        link = link or self.link
        assert link is not None
        try:
            batch = link.recv_from(0.0)
        except LinkError as exc:  # the socket itself failed: the session cannot go on
            asyncio.get_running_loop().remove_reader(link.fileno())  # no busy loop on a broken socket
            self._fail(f"supervisor: {exc}")
            return
        for msg, addr in batch:
            self._dispatch(msg, addr)

    def _dispatch(self, msg: Message, addr: tuple[str, int]) -> None:
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (AP_SYSTEM, AP_COMPONENT):
            self.last_telemetry = time.monotonic()
            if kind == "HEARTBEAT":
                self.ap_addr = addr
                self.mode = msg.custom_mode
                self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            elif kind == "ATTITUDE":
                self.sim_time = max(self.sim_time, msg.time_boot_ms / 1000.0)
            elif kind == "MISSION_CURRENT":
                self._on_item(msg.seq)
            elif kind == "MISSION_ITEM_REACHED":
                self._on_item(msg.seq + 1)
                if msg.seq >= len(self.items) - 1:
                    self._close_step()
                    self.mission_done.set()
            elif kind == "STATUSTEXT":
                text = self._statustext(msg)
                if text is not None:
                    self._event(text)
                    if text.startswith(_END_TEXT):
                        self.session_end.set()
                    if msg.severity <= mavlink.MAV_SEVERITY_ERROR and self.t_release > 0:
                        self._fail(f"autopilot: {text}")
        if kind in _REPLY_TYPES:
            self._inbox.append(msg)
            self._inbox_event.set()

    def _statustext(self, msg: Message) -> str | None:
        """Reassemble MAVLink 2 STATUSTEXT chunks (same ``id``); None until complete."""
        raw = msg.text.decode(errors="replace") if isinstance(msg.text, bytes) else msg.text
        text = raw.rstrip("\x00")
        ident = getattr(msg, "id", 0)
        if ident == 0:
            return text
        self._chunks.setdefault(ident, []).append(text)
        if len(raw) < 50 or len(self._chunks[ident]) > 20:  # the last chunk is short
            return "".join(self._chunks.pop(ident))
        return None

    async def _expect(self, pred: Callable[[Message], bool], timeout: float) -> Message | None:
        """The first queued or arriving reply matching ``pred``, or None after ``timeout`` s."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while True:
            if self.failure:
                raise SessionFailed(self.failure)
            for i, m in enumerate(self._inbox):
                if pred(m):
                    del self._inbox[i]
                    return m
            remaining = deadline - loop.time()
            if remaining <= 0:
                return None
            self._inbox_event.clear()
            try:
                await asyncio.wait_for(self._inbox_event.wait(), remaining)
            except asyncio.TimeoutError:
                return None

    def _send_ap(self, msg: Message) -> None:
        assert self.link is not None and self.ap_addr is not None
        self.link.send(msg, to=self.ap_addr)

    def _event(self, text: str) -> None:
        self.events.append((self.sim_time, text))
        if self.event_cb:
            self.event_cb(self.sim_time, text)

    def _fail(self, reason: str) -> None:
        if self.failure is None:
            self.failure = reason
            self.failed.set()
            self._inbox_event.set()  # a set-up step waiting for a reply gives up now

    def _on_item(self, seq: int) -> None:
        if seq <= self.current_item or seq < 0:
            return
        self.current_item = seq
        idx = self.items[seq].step_index if seq < len(self.items) else len(self.scenario.steps)
        if idx != self.step_index:
            self._close_step()
            self.step_index = idx
            self.step_started = self.sim_time

    def _close_step(self) -> None:
        if 0 <= self.step_index < len(self.scenario.steps):
            if not self.step_times or self.step_times[-1][0] != self.step_index:
                self.step_times.append((self.step_index, self.scenario.steps[self.step_index].describe(),
                                        self.step_started, self.sim_time))
                # A step may start and end between two looks of the monitor
                # (a lockstep session runs tens of simulated seconds per wall
                # second): judge its timeout when it ends, too.
                self._check_timeout()

    def _check_timeout(self) -> None:
        steps = self.scenario.steps
        if 0 <= self.step_index < len(steps):
            step = steps[self.step_index]
            if self.sim_time - self.step_started > step.timeout_s:
                self._fail(f"step {self.step_index + 1} ({step.describe()}, {self.scenario.path}:"
                           f"{step.line}) timed out after {step.timeout_s:g} s of simulation "
                           f"(mode {_mode_name(self.mode)})")

    # -- set-up ----------------------------------------------------------------
    def _flight_args(self) -> list[str]:
        cfg, ic, wind = self.cfg, self.scenario.initial, self.scenario.wind
        # Numbers exactly (a scenario's 123.4567 m is what the flight gets), and
        # as --opt=VALUE: argparse takes a separate "-1,0,0" for an option.
        args = ["--bind", "udp:127.0.0.1:0", f"--ic={ic.to_arg()}",
                f"--heading={format_number(ic.heading_deg)}", f"--wind={wind.to_arg()}",
                f"--turbulence={wind.turbulence}", f"--seed={cfg.seed}", f"--sensors={cfg.sensors}",
                f"--airframe={cfg.airframe}",
                f"--physics-rate={format_number(cfg.physics_rate_hz)}",
                f"--control-rate={format_number(cfg.control_rate_hz)}", "--paused"]
        args += ["--lockstep"] if cfg.lockstep else ["--realtime", f"--speed={format_number(cfg.speed)}"]
        return args

    def _autopilot_args(self, flight: str, logger_ports: dict[str, str]) -> list[str]:
        cfg = self.cfg
        assert self.link is not None
        args = ["--sim", flight, "--gcs-bind", f"udp:{cfg.gcs_host}:{cfg.gcs_port}",
                "--gcs-target", format_endpoint(self.link.address),
                "--tap-sil", logger_ports["tap_sil"], "--tap-gcs", logger_ports["tap_gcs"],
                "--params", str(cfg.params_file or (self.out / "params.json")),
                "--control-rate", f"{cfg.control_rate_hz:g}"]
        if cfg.gcs_port:
            args.append("--gcs-bind-fallback")
        for target in cfg.gcs_targets:
            args += ["--gcs-target", target]
        if cfg.signing_key is not None:
            args += ["--signing-key", str(Path(cfg.signing_key).resolve())]
        # The autopilot releases the flight when the mission starts (and ends
        # a lockstep session): the whole exchange passes its taps in one order.
        args.append("--release-on-mission")
        if cfg.lockstep:
            args += ["--lockstep", f"--end-after-mission={format_number(self.scenario.tail_s)}"]
        else:
            args += ["--realtime"]
        return args

    async def _set_params(self, params: dict[str, float]) -> None:
        for name, value in params.items():
            pid = name.encode()
            ok = False
            for _ in range(5):
                self._send_ap(mavlink.MAVLink_param_set_message(
                    AP_SYSTEM, AP_COMPONENT, pid, float(value), mavlink.MAV_PARAM_TYPE_REAL32))
                echo = await self._expect(lambda m, pid=pid: m.get_type() == "PARAM_VALUE"
                                          and _param_name(m) == pid.decode(), 1.0)
                if echo is not None:
                    if abs(echo.param_value - value) <= 1e-6 * max(1.0, abs(value)):
                        ok = True
                    else:
                        raise SessionFailed(f"autopilot rejected scenario parameter {name} = {value:g} "
                                            f"(kept {echo.param_value:g}); see {self.children['autopilot'].log}")
                    break
            if not ok:
                raise SessionFailed(f"autopilot did not answer PARAM_SET {name} within 5 s")

    async def _read_params(self) -> dict[str, float]:
        got: dict[int, tuple[str, float]] = {}
        count = None
        self._send_ap(mavlink.MAVLink_param_request_list_message(AP_SYSTEM, AP_COMPONENT))
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            msg = await self._expect(lambda m: m.get_type() == "PARAM_VALUE", 0.5)
            if msg is None:
                if count is None:
                    self._send_ap(mavlink.MAVLink_param_request_list_message(AP_SYSTEM, AP_COMPONENT))
                    continue
                for idx in range(count):
                    if idx not in got:
                        self._send_ap(mavlink.MAVLink_param_request_read_message(
                            AP_SYSTEM, AP_COMPONENT, b"", idx))
                continue
            count = msg.param_count
            got[msg.param_index] = (_param_name(msg), float(msg.param_value))
            if len(got) >= count:
                break
        return {name: value for _, (name, value) in sorted(got.items())}

    async def _command(self, addr: tuple[str, int], command: int, *params: float,
                       component: int = AP_COMPONENT, tries: int = 5, link: Link | None = None) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        link = link or self.link
        assert link is not None
        for attempt in range(tries):
            link.send(mavlink.MAVLink_command_long_message(
                AP_SYSTEM, component, command, attempt, *p), to=addr)
            ack = await self._expect(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command
                                     and m.get_srcComponent() == component, 1.0)
            if ack is not None:
                return ack.result
        raise SessionFailed(f"no COMMAND_ACK for command {command} from {format_endpoint(addr)} "
                            f"after {tries} tries")

    async def _upload_mission(self) -> None:
        n = len(self.items)
        for attempt in range(5):
            self._send_ap(mavlink.MAVLink_mission_count_message(
                AP_SYSTEM, AP_COMPONENT, n, mavlink.MAV_MISSION_TYPE_MISSION))
            while True:
                msg = await self._expect(lambda m: m.get_type() in (
                    "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"), 2.0)
                if msg is None:
                    break  # resend the count
                if msg.get_type() == "MISSION_ACK":
                    if msg.type == mavlink.MAV_MISSION_ACCEPTED:
                        return
                    name = mavlink.enums["MAV_MISSION_RESULT"][msg.type].name \
                        if msg.type in mavlink.enums["MAV_MISSION_RESULT"] else str(msg.type)
                    raise SessionFailed(f"autopilot rejected the scenario mission: {name}")
                if 0 <= msg.seq < n:
                    self._send_ap(self.items[msg.seq].to_mavlink(msg.seq, AP_SYSTEM, AP_COMPONENT))
        raise SessionFailed("mission upload to the autopilot timed out (no MISSION_ACK after 5 tries)")

    def _write_metadata(self, params: dict[str, float]) -> None:
        meta = {
            "scenario": self.scenario.source,
            "scenario_name": self.scenario.name,
            "seed": str(self.cfg.seed),
            "wind": self.scenario.wind.to_arg(),
            "turbulence": self.scenario.wind.turbulence,
            "sensors": self.cfg.sensors,
            "airframe": self.cfg.airframe,
            "clock": "lockstep" if self.cfg.lockstep else f"realtime x{self.cfg.speed:g}",
            "physics_rate_hz": f"{self.cfg.physics_rate_hz:g}",
            "control_rate_hz": f"{self.cfg.control_rate_hz:g}",
            "params": json.dumps(params, sort_keys=True),
            "qpsil_version": __version__,
        }
        write_json_atomic(self.out / "metadata.json", meta)

    # -- the session -------------------------------------------------------------
    async def run(self) -> SessionResult:
        self.out.mkdir(parents=True, exist_ok=True)  # else there is nowhere to say why
        t0 = time.monotonic()
        loop = asyncio.get_running_loop()
        ok, reason = False, ""
        watchers: list[asyncio.Task] = []
        try:
            (self.out / "scenario.toml").write_text(self.scenario.source)
            if self.cfg.params_file is None:
                # the session's own parameter storage starts as the vehicle's defaults: a
                # folder flown into before keeps what that flight saved (a push), and the
                # session would then depend on what the folder held, not on its seed
                (self.out / "params.json").unlink(missing_ok=True)
            key = load_key(self.cfg.signing_key) if self.cfg.signing_key is not None else None
            self.link = Link("supervisor", system_id=GCS_SYSTEM, component_id=GCS_COMPONENT,
                             accept_ids=_MONITOR_IDS, signing=Signing(key) if key is not None else None)
            loop.add_reader(self.link.fileno(), self._on_readable)
            logger, flight, autopilot = (self.children[n] for n in ("logger", "flight", "autopilot"))
            epoch = self.cfg.epoch if self.cfg.epoch != "auto" else ("fixed" if self.cfg.lockstep else "now")
            await logger.start(self.cfg.python, "sil.logger",
                               ["--out", str(self.out / "session.mcap"),
                                "--metadata", str(self.out / "metadata.json"), f"--epoch={epoch}"]
                               + (["--reproducible"] if self.cfg.lockstep else [])
                               + ([f"--live={self.cfg.foxglove_live}"] if self.cfg.foxglove_live else []))
            logger_ports = await logger.ports(self.cfg.startup_timeout_s)
            await flight.start(self.cfg.python, "sil.flight", self._flight_args())
            flight_ports = await flight.ports(self.cfg.startup_timeout_s)
            self.flight_addr = parse_endpoint(flight_ports["sil"], what="flight port file")
            await autopilot.start(self.cfg.python, "autopilot",
                                  self._autopilot_args(flight_ports["sil"], logger_ports))
            self.autopilot_ports = await autopilot.ports(self.cfg.startup_timeout_s)
            if self.ready_cb is not None:
                self.ready_cb({**self.autopilot_ports, **({"live": self.live_url} if self.live_url else {})})
            write_json_atomic(self.out / "pids.json",
                              {n: c.proc.pid for n, c in self.children.items() if c.proc is not None},
                              indent=None)
            for child in self.children.values():
                watchers.append(asyncio.create_task(self._watch(child)))
            hb = await self._expect(lambda m: m.get_type() == "HEARTBEAT"
                                    and (m.get_srcSystem(), m.get_srcComponent()) == (AP_SYSTEM, AP_COMPONENT),
                                    self.cfg.startup_timeout_s)
            if self.failure:
                raise SessionFailed(self.failure)
            if hb is None:
                raise SessionFailed(f"no HEARTBEAT from the autopilot within {self.cfg.startup_timeout_s:g} s: "
                                    f"{autopilot.tail()}")
            params = {**self.scenario.params, **self.cfg.extra_params}
            if self.cfg.sensors == "ideal":
                params.setdefault("AHRS_SRC", 0.0)  # the truth, as before the sensor model
            if params:
                await self._set_params(params)
            if self.before_release is not None:
                try:
                    await loop.run_in_executor(None, self.before_release, dict(self.autopilot_ports))
                except Exception as exc:  # the hook's own error, reported as the session's
                    raise SessionFailed(f"before release: {exc}") from None
            all_params = await self._read_params()
            self._write_metadata(all_params)
            await self._upload_mission()
            result = await self._command(self.ap_addr, mavlink.MAV_CMD_MISSION_START, 0, len(self.items) - 1)
            if result != mavlink.MAV_RESULT_ACCEPTED:
                raise SessionFailed(f"autopilot refused to start the mission (MAV_RESULT {result})")
            self.t_release = time.monotonic()
            self.last_telemetry = self.t_release
            await self._monitor()
            if self.cfg.lockstep and not self.failure:
                await self._await_end()
            self.t_end = time.monotonic()
            if self.failure:
                raise SessionFailed(self.failure)
            ok, reason = True, "scenario complete"
        except SessionFailed as exc:
            reason = str(exc)
        except (QpsilError, KeyError, OSError) as exc:
            # a bad port file, a link that would not bind, a file not written:
            # the session fails with the reason, and summary.json still says it
            what = f"a port file lacks the key {exc}" if isinstance(exc, KeyError) else str(exc)
            reason = f"session set-up failed: {what}"
        except asyncio.CancelledError:
            task = asyncio.current_task()
            if task is not None:
                task.uncancel()
            reason = "interrupted"
        finally:
            for w in watchers:
                w.cancel()
            for link in (self.link,):
                if link is not None:
                    loop.remove_reader(link.fileno())
            await asyncio.gather(self.children["flight"].stop(5.0), self.children["autopilot"].stop(5.0))
            await asyncio.sleep(0.2)  # let the logger drain the last datagrams
            await self.children["logger"].stop(15.0)
            for link in (self.link,):
                if link is not None:
                    link.close()
        wall = (self.t_end or time.monotonic()) - (self.t_release or t0)
        res = SessionResult(ok=ok, reason=reason, out_dir=self.out, log_path=self.out / "session.mcap",
                            sim_time_s=self.sim_time, wall_time_s=wall,
                            children=[c.result() for c in self.children.values()],
                            step_times=self.step_times, events=self.events)
        write_json_atomic(self.out / "summary.json", res.to_json())
        return res

    async def _watch(self, child: _Child) -> None:
        assert child.proc is not None
        code = await child.proc.wait()
        if not child.expected_exit:
            how = f"was killed by signal {-code}" if code < 0 else f"exited with code {code}"
            self._fail(f"{child.name} process {how}: {child.tail()}")

    async def _monitor(self) -> None:
        while not self.mission_done.is_set() and not self.failed.is_set():
            await asyncio.sleep(0.1)
            if self.status_cb:
                self.status_cb(self.status())
            self._check_timeout()
            if time.monotonic() - self.last_telemetry > self.cfg.stall_timeout_s:
                self._fail(f"no telemetry from the autopilot for {self.cfg.stall_timeout_s:g} s "
                           f"(simulation stalled at t = {self.sim_time:.2f} s)")

    async def _await_end(self) -> None:
        """Wait for the autopilot's end of session (the flight paused at the
        scenario's tail), or fail after a stall."""
        deadline = time.monotonic() + self.cfg.stall_timeout_s
        while not self.session_end.is_set() and not self.failed.is_set():
            if time.monotonic() > deadline:
                self._fail(f"no end of session {self.scenario.tail_s:g} s after the mission "
                           f"(simulation at t = {self.sim_time:.2f} s)")
                return
            await asyncio.sleep(0.02)

    def status(self) -> dict[str, Any]:
        wall = time.monotonic() - self.t_release if self.t_release else 0.0
        steps = self.scenario.steps
        label = steps[self.step_index].describe() if 0 <= self.step_index < len(steps) else "-"
        return {"sim_time": self.sim_time, "mode": _mode_name(self.mode), "armed": self.armed,
                "step": self.step_index + 1, "steps": len(steps), "label": label,
                "rtf": self.sim_time / wall if wall > 0 else 0.0}


_END_TEXT = "end of session:"  # autopilot.process's STATUSTEXT when it pauses the flight


def _param_name(msg: Message) -> str:
    pid = msg.param_id
    if isinstance(pid, bytes):
        pid = pid.decode(errors="replace")
    return pid.rstrip("\x00")


def _mode_name(mode: int | None) -> str:
    if mode is None:
        return "-"
    try:
        return FlightMode(mode).name.lower().replace("_", "-")
    except ValueError:
        return str(mode)


def make_session(cfg: SessionConfig, **kw: Any) -> Any:
    """The session for ``cfg.autopilot``: :class:`Session` (qpsil's autopilot)
    or :class:`sil.ardupilot.session.ArduPilotSession` (ArduPlane SITL); both
    ``await session.run()`` to a :class:`SessionResult`."""
    if cfg.autopilot == "ardupilot":
        from sil.ardupilot.session import ArduPilotSession

        return ArduPilotSession(cfg, **kw)
    return Session(cfg, **kw)


T = TypeVar("T")


def run_cancellable(work: Callable[[], Awaitable[T]]) -> T:
    """``asyncio.run(work())`` with SIGINT and SIGTERM cancelling it (on the
    main thread, where signals arrive); the CancelledError reaches the caller."""

    async def main() -> T:
        task = asyncio.current_task()
        loop = asyncio.get_running_loop()
        handlers = threading.current_thread() is threading.main_thread()
        if handlers:
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.add_signal_handler(sig, task.cancel)  # type: ignore[union-attr]
        try:
            return await work()
        finally:
            if handlers:
                for sig in (signal.SIGINT, signal.SIGTERM):
                    loop.remove_signal_handler(sig)

    return asyncio.run(main())


def run_session(cfg: SessionConfig, **kw: Any) -> SessionResult:
    """Run one session to the end (blocking). Ctrl-C / SIGTERM stop it cleanly."""
    return run_cancellable(lambda: make_session(cfg, **kw).run())
