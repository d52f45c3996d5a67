"""The autopilot process's configuration: a frozen :class:`ProcessConfig`,
validated once, and its command line (``python -m autopilot --help``)."""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from kernel.errors import ConfigError
from sil.wire.ids import GCS_PORT
from sil.wire.link import Address, parse_endpoint

from .gcsguard import DEFAULT_ALLOW, parse_allow

EXIT_USAGE = 2


@dataclass(frozen=True)
class ProcessConfig:
    """The command line, validated once."""

    sim: Address
    gcs_bind: Address = ("127.0.0.1", GCS_PORT)
    gcs_bind_fallback: bool = False
    gcs_targets: tuple[Address, ...] = (("127.0.0.1", 14550),)
    tap_sil: Address | None = None
    tap_gcs: Address | None = None
    params_path: Path | None = None
    lockstep: bool = True
    control_rate_hz: float = 100.0
    port_file: Path | None = None
    stats_path: Path | None = None
    signing_key: Path | None = None
    gcs_allow: tuple[int, ...] = DEFAULT_ALLOW
    end_after_mission_s: float | None = None
    release_on_mission: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.control_rate_hz) and 1.0 <= self.control_rate_hz <= 2000.0):
            raise ConfigError(f"--control-rate {self.control_rate_hz!r} Hz is outside 1..2000")
        e = self.end_after_mission_s
        if e is not None and not (math.isfinite(e) and 0.0 <= e <= 3600.0):
            raise ConfigError(f"--end-after-mission {e!r} s is outside 0..3600")


def _endpoint(what: str):
    def parse(text: str) -> Address:
        try:
            return parse_endpoint(text, what=what)
        except ConfigError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    return parse


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m autopilot",
                                description="qpsil's PID autopilot: flies the SIL over MAVLink.")
    p.add_argument("--sim", type=_endpoint("--sim"), required=True, metavar="udp:HOST:PORT",
                   help="the flight process's SIL link")
    p.add_argument("--gcs-bind", type=_endpoint("--gcs-bind"), default=("127.0.0.1", GCS_PORT),
                   metavar="udp:HOST:PORT",
                   help=f"ground link address (default udp:127.0.0.1:{GCS_PORT}; port 0 = any)")
    p.add_argument("--gcs-bind-fallback", action="store_true",
                   help="if the --gcs-bind port is taken, bind a free one instead (and say so)")
    p.add_argument("--gcs-target", type=_endpoint("--gcs-target"), action="append", default=None,
                   metavar="udp:HOST:PORT", help="send telemetry here (repeatable; default udp:127.0.0.1:14550)")
    p.add_argument("--tap-sil", type=_endpoint("--tap-sil"), default=None, metavar="udp:HOST:PORT",
                   help="copy every SIL-link datagram here (the logger)")
    p.add_argument("--tap-gcs", type=_endpoint("--tap-gcs"), default=None, metavar="udp:HOST:PORT",
                   help="copy every ground-link datagram here (the logger)")
    p.add_argument("--params", type=Path, default=None, metavar="FILE",
                   help="parameter file: loaded at start, every accepted change saved atomically")
    clock = p.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", dest="lockstep", action="store_true", default=True,
                       help="answer states with the lockstep flag (default)")
    clock.add_argument("--realtime", dest="lockstep", action="store_false")
    p.add_argument("--control-rate", type=float, default=100.0, metavar="HZ",
                   help="control rate = the flight's state rate (default 100)")
    p.add_argument("--end-after-mission", type=float, default=None, metavar="S", dest="end_after",
                   help="lockstep: pause the flight S simulated seconds after the mission completes "
                        "(the session's deterministic end)")
    p.add_argument("--release-on-mission", action="store_true",
                   help="release the paused flight (MAV_CMD_DO_PAUSE_CONTINUE) when a mission starts")
    p.add_argument("--port-file", type=Path, default=None, help='write {"gcs": ..., "sil": ...} here after binding')
    p.add_argument("--stats", type=Path, default=None, help="write JSON counters here at exit")
    p.add_argument("--signing-key", type=Path, default=None, metavar="FILE",
                   help="MAVLink 2 signing key of the ground link (64 hex digits or a passphrase): "
                        "sign everything sent, drop what is not signed with it (docs/security.md)")
    p.add_argument("--gcs-allow", default=None, metavar="SYSIDS",
                   help="without a key: system ids that may command, set parameters and upload "
                        "missions (comma-separated; default 255, qpsil's tools)")
    return p


def parse_args(argv: Sequence[str]) -> ProcessConfig:
    """Parse the command line; ConfigError with a one-line reason."""
    parser = build_parser()

    def error(message: str) -> None:
        raise ConfigError(message)

    parser.error = error  # type: ignore[assignment]
    a = parser.parse_args(list(argv))
    targets = tuple(a.gcs_target) if a.gcs_target else (("127.0.0.1", 14550),)
    allow = parse_allow(a.gcs_allow) if a.gcs_allow is not None else DEFAULT_ALLOW
    return ProcessConfig(sim=a.sim, gcs_bind=a.gcs_bind, gcs_bind_fallback=a.gcs_bind_fallback,
                         gcs_targets=targets, tap_sil=a.tap_sil,
                         tap_gcs=a.tap_gcs, params_path=a.params, lockstep=a.lockstep,
                         control_rate_hz=a.control_rate, port_file=a.port_file, stats_path=a.stats,
                         signing_key=a.signing_key, gcs_allow=allow,
                         end_after_mission_s=a.end_after, release_on_mission=a.release_on_mission)


