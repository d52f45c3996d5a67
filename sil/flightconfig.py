"""The flight process's configuration: a frozen :class:`FlightConfig`,
validated once, and its command line (``python -m sil.flight --help``)."""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from kernel.errors import ConfigError
from kernel.state import TURBULENCE, InitialCondition, Wind, check_seed
from sil.wire.link import Address, parse_endpoint

EXIT_USAGE = 2
#: The SIL link to qpsil's autopilot, or ArduPilot SITL's JSON physics interface (sil.ardupilot.backend).
BACKENDS = ("sil", "ardupilot-json")
JSON_PORT = 9002
#: ``--sensors``: a small autopilot's sensors (sil.sensors.SensorSpec.typical) or the truth.
SENSOR_SETS = ("typical", "ideal")
#: ``--airframe``: drawn from the seed (sil.airframe.Airframe.draw) or the nominal one.
AIRFRAMES = ("varied", "nominal")


@dataclass(frozen=True)
class FlightConfig:
    """The flight process's configuration, validated once (the CLI option
    named in each error)."""

    bind: Address = ("127.0.0.1", 0)
    autopilot: Address | None = None
    control: Address | None = None
    lockstep: bool = True
    speed: float = 1.0
    physics_rate_hz: float = 400.0
    control_rate_hz: float = 100.0
    ic: InitialCondition = field(default_factory=lambda: InitialCondition("ground"))
    wind: Wind = field(default_factory=Wind)
    seed: int = 0
    sensors: str = "typical"
    airframe: str = "varied"
    duration_s: float | None = None
    timeout_s: float = 10.0
    resend_s: float = 0.5
    paused: bool = False
    aircraft_dir: Path | None = None
    port_file: Path | None = None
    stats_path: Path | None = None
    backend: str = "sil"
    parm: Path | None = None
    tap: Address | None = None

    def __post_init__(self) -> None:
        def positive(opt: str, v: float) -> None:
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"{opt}: must be a positive number, got {v!r}")

        positive("--physics-rate", self.physics_rate_hz)
        positive("--control-rate", self.control_rate_hz)
        positive("--speed", self.speed)
        positive("--timeout", self.timeout_s)
        positive("--resend", self.resend_s)
        if self.duration_s is not None:
            positive("--duration", self.duration_s)
        if self.control_rate_hz > self.physics_rate_hz:
            raise ConfigError(f"--control-rate: {self.control_rate_hz:g} Hz exceeds "
                              f"--physics-rate {self.physics_rate_hz:g} Hz")
        ratio = self.physics_rate_hz / self.control_rate_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError(f"--control-rate: {self.control_rate_hz:g} Hz must divide "
                              f"--physics-rate {self.physics_rate_hz:g} Hz "
                              f"({ratio:.3f} physics steps per control step)")
        # ic and wind validated themselves (kernel.state)
        check_seed(self.seed, "--seed")
        if self.backend not in BACKENDS:
            raise ConfigError(f"--backend: expected one of {', '.join(BACKENDS)}, got {self.backend!r}")
        if self.sensors not in SENSOR_SETS:
            raise ConfigError(f"--sensors: expected one of {', '.join(SENSOR_SETS)}, got {self.sensors!r}")
        if self.airframe not in AIRFRAMES:
            raise ConfigError(f"--airframe: expected one of {', '.join(AIRFRAMES)}, got {self.airframe!r}")

    @property
    def substeps(self) -> int:
        """Physics steps per control step."""
        return round(self.physics_rate_hz / self.control_rate_hz)

    @property
    def control_period_s(self) -> float:
        return 1.0 / self.control_rate_hz

    def time_usec(self, step: int) -> int:
        """Simulation time of control step ``step``, us."""
        return round(step * 1e6 / self.control_rate_hz)


class _ArgParser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line instead of usage + error
        raise ConfigError(message)


def _endpoint_arg(text: str) -> Address:
    try:
        return parse_endpoint(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def build_parser() -> argparse.ArgumentParser:
    p = _ArgParser(prog="python -m sil.flight",
                   description="qpsil SIL flight process: JSBSim quadplane behind a MAVLink/UDP link.")
    p.add_argument("--backend", choices=BACKENDS, default="sil",
                   help="sil: the SIL link to qpsil's autopilot (default); ardupilot-json: ArduPilot SITL's "
                        "JSON physics interface (arduplane --model JSON)")
    p.add_argument("--bind", type=_endpoint_arg, default=None, metavar="udp:HOST:PORT",
                   help="local address (port 0 = any free port; default udp:127.0.0.1:0, with "
                        f"--backend ardupilot-json udp:127.0.0.1:{JSON_PORT})")
    p.add_argument("--parm", type=Path, default=None, metavar="FILE",
                   help="ardupilot-json: the parameter file ArduPilot was given, for its SERVOn_* "
                        "functions (default: the shipped sil/aircraft/quadplane/ardupilot.parm)")
    p.add_argument("--tap", type=_endpoint_arg, default=None, metavar="udp:HOST:PORT",
                   help="ardupilot-json: copy every servo frame and reply here (the logger's json tap)")
    p.add_argument("--autopilot", type=_endpoint_arg, default=None, metavar="udp:HOST:PORT",
                   help="the autopilot's address (default: the first sender of a HEARTBEAT)")
    p.add_argument("--control", type=_endpoint_arg, default=None, metavar="udp:HOST:PORT",
                   help="the supervisor: the only sender whose MAV_CMD_DO_PAUSE_CONTINUE is obeyed "
                        "(default: any sender)")
    clock = p.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", dest="lockstep", action="store_true", default=True,
                       help="advance only when the autopilot has answered (default)")
    clock.add_argument("--realtime", dest="lockstep", action="store_false",
                       help="pace to the wall clock times --speed")
    p.add_argument("--speed", type=float, default=None, help="real-time factor with --realtime (default 1)")
    p.add_argument("--physics-rate", type=float, default=400.0, metavar="HZ", help="default 400")
    p.add_argument("--control-rate", type=float, default=100.0, metavar="HZ",
                   help="state/actuator exchange rate; must divide the physics rate (default 100)")
    p.add_argument("--ic", default="ground", metavar="ground|hover:H|cruise:V:H",
                   help="initial condition: on the ground (default), hovering H m above it, or "
                        "trimmed level cruise at V m/s true airspeed, H m above ground")
    p.add_argument("--heading", type=float, default=0.0, metavar="DEG", help="initial heading (default 0)")
    p.add_argument("--wind", default="0,0,0", metavar="N,E,D",
                   help="steady wind towards N, E, D in m/s (default 0,0,0)")
    p.add_argument("--turbulence", default="none", choices=TURBULENCE)
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the turbulence, the sensor errors and the airframe's variation (default 0)")
    p.add_argument("--sensors", default="typical", choices=SENSOR_SETS,
                   help="HIL_SENSOR errors: a small autopilot's (default) or none (ideal)")
    p.add_argument("--airframe", default="varied", choices=AIRFRAMES,
                   help="mass, CG and thrust within their spread, drawn from the seed (default), or nominal")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="simulated seconds to fly, then exit 0 (default: until stopped)")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S",
                   help="lockstep: give up after this long without a reply (default 10)")
    p.add_argument("--resend", type=float, default=0.5, metavar="S",
                   help="lockstep: resend the state after this long without a reply (default 0.5)")
    p.add_argument("--paused", action="store_true",
                   help="hold before t = 0 until MAV_CMD_DO_PAUSE_CONTINUE (param1 = 1)")
    p.add_argument("--aircraft", type=Path, default=None, metavar="DIR",
                   help="JSBSim aircraft folder (default: the bundled quadplane)")
    p.add_argument("--port-file", type=Path, default=None, help='write {"sil": "udp:HOST:PORT"} here after binding')
    p.add_argument("--stats", type=Path, default=None, help="write JSON counters here at exit")
    return p


def parse_args(argv: Sequence[str]) -> FlightConfig:
    """The validated configuration for a command line (ConfigError if bad)."""
    a = build_parser().parse_args(list(argv))
    if a.speed is not None and a.lockstep:
        raise ConfigError("--speed: only applies with --realtime")
    try:
        ic = InitialCondition.from_arg(a.ic, heading_deg=a.heading)
    except ConfigError as exc:
        raise ConfigError(f"{'--heading' if exc.key == 'heading_deg' else '--ic'}: {exc}") from None
    try:
        wind = Wind.from_arg(a.wind, turbulence=a.turbulence)
    except ConfigError as exc:
        raise ConfigError(f"{'--turbulence' if exc.key == 'turbulence' else '--wind'}: {exc}") from None
    if a.backend != "ardupilot-json" and (a.parm is not None or a.tap is not None):
        raise ConfigError("--parm and --tap: only apply with --backend ardupilot-json")
    bind = a.bind if a.bind is not None else (
        ("127.0.0.1", JSON_PORT) if a.backend == "ardupilot-json" else ("127.0.0.1", 0))
    return FlightConfig(
        backend=a.backend, parm=a.parm, tap=a.tap,
        bind=bind, autopilot=a.autopilot, control=a.control, lockstep=a.lockstep,
        speed=1.0 if a.speed is None else a.speed,
        physics_rate_hz=a.physics_rate, control_rate_hz=a.control_rate, ic=ic,
        wind=wind, seed=a.seed, sensors=a.sensors, airframe=a.airframe,
        duration_s=a.duration, timeout_s=a.timeout, resend_s=a.resend, paused=a.paused,
        aircraft_dir=a.aircraft, port_file=a.port_file, stats_path=a.stats,
    )


# -- counters ----------------------------------------------------------------


