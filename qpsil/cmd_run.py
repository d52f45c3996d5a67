"""``qpsil run SCENARIO``: fly one SIL session and log it to MCAP.

The first line printed names the autopilot's ground link, where a ground
station or ``qpsil params`` / ``qpsil push --to`` reaches the vehicle:
``udp:127.0.0.1:14600`` unless ``--gcs PORT`` says otherwise, or a free port
(said on that line) when another session holds it.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from sil.log.live import DEFAULT_PORT as LIVE_PORT
from sil.wire.ids import GCS_PORT

from .verbosity import add_arguments as add_verbosity


def register(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", metavar="SCENARIO",
                   help="a built-in scenario name (hover, transition, sweep-quad, sweep-transition, "
                        "sweep-fw, collect, step-roll, step-pitch) or a TOML file")
    p.add_argument("--out", metavar="DIR", type=Path,
                   help="session directory (default logs/<scenario>-<time>)")
    clock = p.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", dest="lockstep", action="store_true", default=True,
                       help="physics waits for each control reply: deterministic, as fast as possible (default)")
    clock.add_argument("--realtime", dest="lockstep", action="store_false",
                       help="physics paced to the wall clock")
    p.add_argument("--speed", type=float, default=1.0, metavar="X", help="real-time speed factor (with --realtime)")
    p.add_argument("--seed", type=int, default=None, metavar="N",
                   help="random seed of the turbulence, the sensor errors and the airframe's variation; "
                        "default: the scenario's, else 0")
    p.add_argument("--turbulence", choices=("none", "light", "moderate", "severe"), default=None,
                   help="MIL-F-8785C turbulence (default: the scenario's [wind] table)")
    p.add_argument("--wind", metavar="N,E,D", default=None,
                   help="steady wind towards N, E, D in m/s (default: the scenario's [wind] table)")
    p.add_argument("--sensors", choices=("typical", "ideal"), default="typical",
                   help="a small autopilot's sensors, the estimator flying on them (default), or the truth")
    p.add_argument("--airframe", choices=("varied", "nominal"), default="varied",
                   help="mass, CG and thrust drawn from the seed within their spread (default), or nominal")
    p.add_argument("--gcs", type=_gcs, default=("127.0.0.1", GCS_PORT), metavar="[HOST:]PORT",
                   help=f"the autopilot's ground link (default 127.0.0.1:{GCS_PORT}; a free port if another "
                        "session holds it; port 0 = any free port; HOST 0.0.0.0 in a container)")
    p.add_argument("--telemetry", action="append", metavar="udp:HOST:PORT",
                   help="send telemetry to this ground station (default udp:127.0.0.1:14550; repeatable)")
    p.add_argument("--no-telemetry", "--no-gcs", dest="no_telemetry", action="store_true",
                   help="send telemetry to no ground station (the ground link still answers)")
    p.add_argument("--epoch", default="auto", metavar="fixed|now|ISO",
                   help="the log's time base: log_time = epoch + simulated time (default: fixed "
                        "2025-01-01T00:00:00Z in lockstep, so the same seed gives the same log; now in real time)")
    p.add_argument("--live", nargs="?", const=LIVE_PORT, default=None, type=int, metavar="PORT",
                   help=f"serve the session live on Foxglove's WebSocket protocol on 127.0.0.1 "
                        f"(default port {LIVE_PORT}; 0 = any free one)")
    p.add_argument("--params", type=Path, metavar="FILE",
                   help="autopilot parameter file to start from (kept up to date by the autopilot)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="set an autopilot parameter before t = 0 (repeatable)")
    p.add_argument("--autopilot", choices=("qpsil", "ardupilot"), default="qpsil",
                   help="who flies: qpsil's PID autopilot (default) or ArduPlane SITL firmware through its "
                        "JSON physics backend (docs/ardupilot.md)")
    p.add_argument("--ardupilot-bin", type=Path, metavar="PATH",
                   help="the arduplane SITL binary (default: $QPSIL_ARDUPILOT)")
    p.add_argument("--signing-key", type=Path, metavar="FILE",
                   help="MAVLink 2 signing key of the autopilot's ground link (64 hex digits or a "
                        "passphrase): everything on it is signed, unsigned frames are dropped")
    add_verbosity(p, quiet="only the ground link line, the result and errors",
                  verbose="also each process's log lines as the session ends")


def _gcs(text: str) -> tuple[str, int]:
    host, sep, port_text = text.rpartition(":")
    try:
        port = int(port_text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected [HOST:]PORT with a UDP port number, got {text!r}") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"port {port} out of range 0..65535")
    return (host if sep else "127.0.0.1"), port


def _parse_sets(items: list[str]) -> dict[str, float]:
    from kernel.errors import ConfigError

    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            if not sep or not name:
                raise ValueError
            out[name.strip()] = float(value)
        except ValueError:
            raise ConfigError(f"--set expects NAME=VALUE with a number, got {item!r}") from None
    return out


def with_weather(scenario: Any, wind: str | None, turbulence: str | None) -> Any:
    """The scenario with its [wind] replaced by the command line's."""
    import dataclasses

    from kernel.errors import ConfigError
    from kernel.state import Wind

    if wind is None and turbulence is None:
        return scenario
    old = scenario.wind
    try:
        new = Wind.from_arg(wind, turbulence or old.turbulence) if wind is not None else \
            dataclasses.replace(old, turbulence=turbulence)
    except ConfigError as exc:
        raise ConfigError(f"--wind: {exc}") from None
    return dataclasses.replace(scenario, wind=new)


def run(args: argparse.Namespace) -> int:
    from rich.live import Live
    from rich.table import Table
    from rich.text import Text

    from sil.scenario import load_scenario
    from sil.supervisor import SessionConfig, run_session

    scenario = with_weather(load_scenario(args.scenario), args.wind, args.turbulence)
    seed = args.seed if args.seed is not None else (scenario.seed or 0)
    out = args.out or Path("logs") / f"{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    from kernel.files import out_dir

    out_dir(out, what="--out")
    telemetry: tuple[str, ...] = () if args.no_telemetry else tuple(args.telemetry or ("udp:127.0.0.1:14550",))
    cfg = SessionConfig(scenario=scenario, out_dir=out, lockstep=args.lockstep, speed=args.speed,
                        seed=seed, gcs_targets=telemetry, gcs_host=args.gcs[0], gcs_port=args.gcs[1],
                        epoch=args.epoch, params_file=args.params,
                        foxglove_live=None if args.live is None else f"udp:127.0.0.1:{args.live}",
                        extra_params=_parse_sets(args.set), live=not args.quiet,
                        autopilot=args.autopilot, ardupilot_bin=args.ardupilot_bin,
                        signing_key=args.signing_key, sensors=args.sensors, airframe=args.airframe)
    if args.autopilot == "ardupilot":
        from sil.ardupilot.session import check_scenario
        from sil.ardupilot.sitl import find_binary

        find_binary(args.ardupilot_bin)  # one line on a missing binary, before anything starts
        check_scenario(scenario)
    from ._text import consoles

    console = consoles()[1]  # not a terminal: wide and unwrapped, whatever COLUMNS says
    clock = "lockstep" if args.lockstep else f"real time x{args.speed:g}"
    who = "" if args.autopilot == "qpsil" else ", ArduPilot SITL"

    def ready(ports: dict[str, Any]) -> None:
        # the first line: where a ground station or `qpsil params --to` reaches the vehicle
        taken = ports.get("gcs_taken")
        why = f" (port {taken} is held by another session)" if taken else ""
        console.print(f"qpsil run [bold]{scenario.name}[/]: ground link [bold]{ports['gcs']}[/]{why}; "
                      f"{clock}, seed {seed}{who} -> {out}")
        if ports.get("live"):
            console.print(f"  live in Foxglove: Open connection, Foxglove WebSocket, [bold]{ports['live']}[/]")

    import contextlib

    line = Text("starting...")
    show_live = not args.quiet and console.is_terminal
    live = (Live(line, console=console, refresh_per_second=4, transient=True)
            if show_live else contextlib.nullcontext())

    def status(s: dict[str, Any]) -> None:
        line.plain = (f"t = {s['sim_time']:7.1f} s  mode {s['mode']:<15} step {s['step']}/{s['steps']} "
                      f"{s['label']:<26} x{s['rtf']:.1f} real time")

    def event(t: float, text: str) -> None:
        if not args.quiet:
            console.print(f"  [dim]{t:7.2f} s[/] {text}")

    with live:
        extra = {}
        if cfg.autopilot == "ardupilot":  # who plans the physics-side sweeps and doublets it may fly
            from .apcollect import ScenarioPlanner

            extra["planner"] = ScenarioPlanner()
        result = run_session(cfg, status=status, event=event, ready=ready, **extra)

    table = Table(title=f"session {scenario.name}: {'complete' if result.ok else 'FAILED'}", title_justify="left")
    table.add_column("process")
    table.add_column("exit")
    table.add_column("messages out / in", justify="right")
    table.add_column("errors")
    for child in result.children:
        sent, recv, errors = _counts(child.stats)
        table.add_row(child.name, "-" if child.returncode is None else str(child.returncode),
                      f"{sent} / {recv}", errors or "none")
    if not args.quiet:
        console.print(table)
    if args.verbose:
        for child in result.children:
            console.rule(f"{child.name}: {child.log}")
            console.print(_log_text(child.log), markup=False)
    console.print(f"session {scenario.name} {'complete' if result.ok else 'FAILED'}: simulated "
                  f"{result.sim_time_s:.1f} s in {result.wall_time_s:.1f} s wall, real-time factor "
                  f"{result.real_time_factor:.1f}; log: {result.log_path}")
    if not result.ok:
        console.print(f"[red]qpsil run: error:[/] {result.reason}", markup=True, highlight=False)
        return 130 if result.reason == "interrupted" else 1
    return 0


def _log_text(path: Path, lines: int = 40) -> str:
    """The last ``lines`` lines of a process log (its command line left out)."""
    try:
        text = path.read_text(errors="replace").splitlines()
    except OSError as exc:
        return f"(cannot read: {exc})"
    body = [line for line in text if not line.startswith("$ ")]
    return "\n".join(body[-lines:]) or "(empty)"


_ERROR_WORDS = ("bad", "unknown", "error", "timeout", "late", "missing", "lost", "drop", "reject",
                "invalid", "nan", "range", "gap")


def _counts(stats: dict[str, Any]) -> tuple[int, int, str]:
    """Total messages sent and received, and the non-zero error counters."""
    sent = recv = 0
    errors: list[str] = []

    def walk(prefix: str, node: Any) -> None:
        nonlocal sent, recv
        if isinstance(node, dict):
            for k, v in node.items():
                walk(f"{prefix}.{k}" if prefix else str(k), v)
        elif isinstance(node, (int, float)) and not isinstance(node, bool):
            leaf = prefix.rsplit(".", 1)[-1]
            if leaf == "tx_msgs":
                sent += int(node)
            elif leaf == "rx_msgs":
                recv += int(node)
            elif node and any(w in leaf.lower() for w in _ERROR_WORDS):
                errors.append(f"{prefix} {node:g}")

    walk("", stats)
    return sent, recv, ", ".join(errors)
