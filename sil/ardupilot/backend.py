"""ArduPilot's JSON physics backend in the flight process:
``python -m sil.flight --backend ardupilot-json``.

ArduPlane SITL started with ``--model JSON:127.0.0.1`` sends one binary servo
frame per physics step to UDP port 9002 (+10 per instance ``-I N``) and
waits for the JSON state before it advances its own clock
(:mod:`sil.wire.apjson`). This server flies qpsil's JSBSim quadplane for it,
in lockstep:

* a frame with a NEW ``frame_count`` is stepped: the servo outputs become
  actuator commands (:class:`sil.ardupilot.servos.ServoMap`, from the
  ``SERVOn_*`` lines of the ``--parm`` file ArduPilot was given), and the
  model advances by ``1/frame_rate``: as many fixed physics steps as bring
  its clock to the sum of ``1/frame_rate`` over the frames, at least one
  (exactly one per frame when ``--physics-rate`` equals SIM_RATE_HZ);
* a REPEATED ``frame_count`` (SITL resends after a second without an
  answer) is answered again, with the same reply, and not stepped;
* a ``frame_count`` that restarts at 0 (SITL restarted) resets the vehicle
  to the initial condition and the timestamp to 0, which SIM_JSON reads as
  a physics reset; any other backwards count is dropped (``out_of_order``);
* wrong magic, short and over-long datagrams are counted and dropped, as
  are frames from another address than ArduPilot's (``foreign``; a
  restarted SITL may come from a new port with ``frame_count`` 0);
* until ArduPilot drives its outputs (every motor at its minimum), the
  placeholder PWM it sends first is held at SAFE (``guarded``).

The reply goes to the sender's address: timestamp (physics time), gyro,
specific force, position and velocity NED from home, the body-to-NED
quaternion and the indicated airspeed. With ``--tap`` each frame and its
reply are copied, as one datagram, to the logger's ``json`` tap.

Exit codes as the SIL flight's: 0 the ``--duration`` was flown or a signal
ended the run, 1 a socket error, 3 no frame for ``--timeout`` s once frames
flowed, 4 the physics diverged. ``--stats`` gets the counters.
"""

from __future__ import annotations

import math
import signal
import socket
import sys
import time
from dataclasses import asdict, dataclass
from typing import Any

from kernel import channels
from kernel.errors import ConfigError, QpsilError
from kernel.files import write_json_atomic
from sil.errors import PhysicsDiverged
from sil.flightconfig import EXIT_USAGE, FlightConfig
from sil.wire.apjson import FrameError, format_state, parse_servo
from sil.wire.link import Address, format_endpoint

from . import default_parm
from .injection import Injector
from .parmfile import read_parm
from .servos import ServoMap

EXIT_OK, EXIT_ERROR, EXIT_TIMEOUT, EXIT_DIVERGED = 0, 1, 3, 4
_POLL_S = 0.05
_CONTROL_EVERY = 30  # frames between polls of the injection control socket (0.05 s at 600 Hz)


@dataclass
class JsonCounters:
    """What the backend counts (see the module doc)."""

    frames: int = 0
    stepped: int = 0
    repeated: int = 0
    frames16: int = 0
    frames32: int = 0
    short: int = 0
    bad_magic: int = 0
    long: int = 0
    out_of_order: int = 0
    gaps: int = 0
    foreign: int = 0
    resets: int = 0
    guarded: int = 0
    physics_steps: int = 0
    replies: int = 0
    reply_errors: int = 0
    tap_errors: int = 0


class JsonBackend:
    """The lockstep JSON physics server (see the module doc).

    ``model``: any object with :class:`sil.fdm.FlightModel`'s API (default:
    the bundled JSBSim quadplane at ``config.physics_rate_hz``).
    """

    def __init__(self, config: FlightConfig, model: Any = None) -> None:
        self.config = config
        parm = config.parm or default_parm()
        self.servos = ServoMap(read_parm(parm), str(parm))
        if model is None:
            from sil.fdm import FlightModel

            model = FlightModel(config.aircraft_dir, physics_rate_hz=config.physics_rate_hz)
        self.model = model
        if config.ic.kind != "ground":
            raise ConfigError(f"--ic {config.ic.to_arg()}: ArduPilot boots on the ground; the JSON "
                              "backend starts from --ic ground only")
        self.counters = JsonCounters()
        self.frame_rates: dict[int, int] = {}
        self.peer: Address | None = None
        self.exit_code: int | None = None
        self.exit_reason = "not started"
        self.error = ""
        self._stop: str | None = None
        self._last_count: int | None = None
        self._reply = b""
        self._wall_first = 0.0
        self._wall_last = 0.0
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            sock.bind(config.bind)
        except OSError as exc:
            sock.close()
            raise ConfigError(f"--bind {format_endpoint(config.bind)}: cannot bind: "
                              f"{exc.strerror or exc}") from None
        sock.settimeout(_POLL_S)
        self.sock = sock
        self.address: Address = sock.getsockname()
        self.tap = config.tap
        self.injector = Injector()
        self._inject_line = b""
        self._since_poll = 0
        self._reset()

    # -- state -------------------------------------------------------------
    def _reset(self) -> None:
        cfg = self.config
        self.model.reset(cfg.ic, cfg.wind, seed=cfg.seed)
        self.model.set_controls(channels.SAFE)
        self._live = False
        self._t_frame = 0.0
        self._state = self.model.state()

    @property
    def sim_time_s(self) -> float:
        return self.model.time_s

    def stop(self, reason: str = "stopped") -> None:
        """End :meth:`run` at the next frame or poll (signal-safe)."""
        if self._stop is None:
            self._stop = reason

    # -- the loop ----------------------------------------------------------
    def run(self) -> int:
        """Serve frames until the duration, stop(), a timeout or a divergence."""
        try:
            self._serve()
        except PhysicsDiverged as exc:
            self._exit(EXIT_DIVERGED, "physics diverged", str(exc))
        except OSError as exc:
            self._exit(EXIT_ERROR, "socket error", str(exc))
        return self.exit_code  # type: ignore[return-value]

    def _exit(self, code: int, reason: str, error: str = "") -> None:
        self.exit_code, self.exit_reason, self.error = code, reason, error

    def _serve(self) -> None:
        cfg = self.config
        recv = self.sock.recvfrom
        end = math.inf if cfg.duration_s is None else cfg.duration_s - 1e-9
        c = self.counters
        while True:
            if self._stop is not None:
                self._exit(EXIT_OK, self._stop)
                return
            try:
                data, addr = recv(512)
            except socket.timeout:
                self.injector.poll(self.sim_time_s)
                if self._wall_first and time.monotonic() - self._wall_last > cfg.timeout_s:
                    self._exit(EXIT_TIMEOUT, "lockstep timeout",
                               f"no servo frame from ArduPilot ({format_endpoint(self.peer or ('?', 0))}) "
                               f"for {cfg.timeout_s:g} s at t = {self.sim_time_s:.3f} s")
                    return
                continue
            except InterruptedError:
                continue
            self._handle(data, addr)
            if self.sim_time_s >= end and c.stepped:
                self._exit(EXIT_OK, "duration reached")
                return

    def _handle(self, data: bytes, addr: Address) -> None:
        c = self.counters
        try:
            frame = parse_servo(data)
        except FrameError as exc:
            setattr(c, exc.kind, getattr(c, exc.kind) + 1)
            return
        count = frame.frame_count
        if addr != self.peer:
            if self.peer is not None and count != 0:
                c.foreign += 1  # a stranger's frame must not fly the vehicle
                return
            if self.peer is not None:
                print(f"flight: ArduPilot now at {format_endpoint(addr)} (frame_count 0)", file=sys.stderr)
            self.peer = addr
        now = time.monotonic()
        if not self._wall_first:
            self._wall_first = now
            print(f"flight: first servo frame from {format_endpoint(addr)}: {frame.frame_rate} Hz, "
                  f"{frame.channels} channels, frame_count {count}", file=sys.stderr, flush=True)
        self._wall_last = now
        c.frames += 1
        if frame.channels == 16:
            c.frames16 += 1
        else:
            c.frames32 += 1
        last = self._last_count
        if last is not None and count == last:
            c.repeated += 1
        elif last is not None and count < last and count != 0:
            c.out_of_order += 1
            return
        else:
            if last is not None and count == 0:
                print(f"flight: frame_count restarted ({last} -> 0): SITL restarted, vehicle reset",
                      file=sys.stderr, flush=True)
                c.resets += 1
                self._reset()
            elif last is not None and count != last + 1:
                c.gaps += 1
            self._last_count = count
            self._step(frame.frame_rate, frame.pwm)
            s = self._state
            try:
                self._reply = format_state(self.model.time_s, (s.p, s.q, s.r), (s.ax, s.ay, s.az),
                                           (s.north_m, s.east_m, s.down_m), (s.vn, s.ve, s.vd),
                                           (s.qw, s.qx, s.qy, s.qz), s.ias_mps)
            except ValueError:
                raise PhysicsDiverged(f"non-finite state at t = {self.model.time_s:.3f} s") from None
        try:
            self.sock.sendto(self._reply, addr)
            c.replies += 1
        except OSError:
            c.reply_errors += 1
        if self.tap is not None:
            try:
                self.sock.sendto(data + self._reply + self._inject_line, self.tap)
            except OSError:
                c.tap_errors += 1

    def _step(self, rate: int, pwm: tuple[int, ...]) -> None:
        c = self.counters
        servos = self.servos
        if not self._live and servos.outputs_initialised(pwm):
            self._live = True
            print(f"flight: ArduPilot drives its outputs from frame {self._last_count} "
                  f"({c.guarded} placeholder frames held at SAFE)", file=sys.stderr, flush=True)
        self._since_poll += 1
        if self._since_poll >= _CONTROL_EVERY:
            self._since_poll = 0
            self.injector.poll(self.model.time_s)
        self._inject_line = b""
        if self._live:
            u = servos.apply(pwm)
            if self.injector.active is not None:
                self._inject_line = self.injector.apply(u, self.model.time_s)
            self.model.set_controls(u)
        else:
            c.guarded += 1
        if rate <= 0:
            rate = int(self.config.physics_rate_hz)
        self.frame_rates[rate] = self.frame_rates.get(rate, 0) + 1
        self._t_frame += 1.0 / rate
        model = self.model
        n = max(1, int(round((self._t_frame - model.time_s) / model.dt)))
        model.run(n)
        c.physics_steps += n
        c.stepped += 1
        self._state = model.state()

    # -- reporting -----------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        run = (self._wall_last - self._wall_first) if self._wall_first else 0.0
        return {
            "process": "flight",
            "backend": "ardupilot-json",
            "exit_reason": self.exit_reason,
            "exit_code": self.exit_code,
            "error": self.error,
            "clock": "lockstep",
            "sim_time_s": self.sim_time_s,
            "run_wall_s": run,
            "real_time_factor": self.sim_time_s / run if run > 0 else None,
            "physics_rate_hz": self.config.physics_rate_hz,
            "frame_rates": {str(k): v for k, v in sorted(self.frame_rates.items())},
            "ardupilot": format_endpoint(self.peer) if self.peer else None,
            "bind": format_endpoint(self.address),
            "servo_map": self.servos.describe(),
            "counters": asdict(self.counters),
            "injection": self.injector.stats(),
            "link": {"rx_msgs": self.counters.frames, "tx_msgs": self.counters.replies},  # frames in, replies out
        }

    def summary(self) -> str:
        s = self.stats()
        c = self.counters
        rtf = f" ({s['real_time_factor']:.1f}x real time)" if s["real_time_factor"] else ""
        return (f"flight: ardupilot-json, {c.stepped} frames stepped, {s['sim_time_s']:.3f} s simulated in "
                f"{s['run_wall_s']:.2f} s{rtf}; exit {self.exit_code}: {self.exit_reason}\n"
                f"flight: frames {c.frames} ({c.frames16} x16, {c.frames32} x32), {c.repeated} repeated, "
                f"{c.gaps} gaps, {c.out_of_order} out of order, {c.foreign} foreign, {c.resets} resets, "
                f"{c.guarded} guarded; dropped {c.short} short, {c.bad_magic} bad magic, {c.long} long")

    def close(self) -> None:
        self.sock.close()
        self.injector.close()

    def __enter__(self) -> "JsonBackend":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def main(cfg: FlightConfig) -> int:
    """The flight process with ``--backend ardupilot-json`` (called by :func:`sil.flight.main`)."""
    backend: JsonBackend | None = None
    pending: list[str] = []

    def on_signal(num: int, frame: object) -> None:
        reason = f"signal {signal.Signals(num).name}"
        if backend is not None:
            backend.stop(reason)
        else:
            pending.append(reason)

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        try:
            backend = JsonBackend(cfg)
        except (QpsilError, OSError) as exc:
            code = EXIT_USAGE if isinstance(exc, ConfigError) else EXIT_ERROR
            print(f"flight: error: {exc}", file=sys.stderr)
            if cfg.stats_path is not None:
                write_json_atomic(cfg.stats_path, {"process": "flight", "exit_reason": "start-up failed",
                                                   "exit_code": code, "error": str(exc)})
            return code
        with backend:
            if pending:
                backend.stop(pending[0])
            print(f"flight: ardupilot-json on {format_endpoint(backend.address)}; {backend.servos.describe()}",
                  file=sys.stderr, flush=True)
            if cfg.port_file is not None:
                write_json_atomic(cfg.port_file, {"json": format_endpoint(backend.address),
                                                  "control": format_endpoint(backend.injector.address)})
            try:
                code = backend.run()
            finally:
                if backend.exit_code is None:
                    backend._exit(EXIT_ERROR, "crashed")
                if cfg.stats_path is not None:
                    write_json_atomic(cfg.stats_path, backend.stats())
            if backend.error:
                print(f"flight: error: {backend.error}", file=sys.stderr)
            print(backend.summary(), file=sys.stderr, flush=True)
        return code
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


__all__ = ["JsonBackend", "JsonCounters", "main"]

