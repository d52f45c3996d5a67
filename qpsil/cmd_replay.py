"""``qpsil replay FILE``: re-emit a logged session so a ground station
watches the flight again.

Messages go out in simulation-time order, paced to simulation time x
``--speed`` (0: as fast as possible), to ``--to`` (default
udp:127.0.0.1:14550, where QGroundControl and MAVProxy listen). See
:mod:`sil.replay` for what is re-numbered, kept alive and left out.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ._text import consoles
from .verbosity import Lines
from .verbosity import add_arguments as add_verbosity


def register(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE", type=Path, help="session .mcap")
    p.add_argument("--speed", type=float, default=1.0, metavar="X",
                   help="x simulation time (default 1 = as flown; 0 = as fast as possible)")
    p.add_argument("--to", default="udp:127.0.0.1:14550", metavar="ENDPOINT",
                   help="where to send: udp:HOST:PORT (default udp:127.0.0.1:14550), udpin:HOST:PORT "
                        "(to whoever writes there), tcp:HOST:PORT, tcpin:HOST:PORT or /dev/ttyX[,BAUD]")
    p.add_argument("--link", choices=("sil", "gcs", "all"), default="gcs",
                   help="which recorded link to re-emit (default gcs, what a ground station saw; the sil "
                        "link's states come from component 25, which ground stations count as a second "
                        "vehicle)")
    p.add_argument("--include-ground", action="store_true",
                   help="also re-send what ground stations sent to the vehicle (commands!)")
    p.add_argument("--keep-seq", action="store_true",
                   help="keep the recorded sequence numbers (byte-identical frames)")
    p.add_argument("--no-heartbeat", action="store_true",
                   help="do not repeat heartbeats to keep the ground station's link alive")
    p.add_argument("--start", type=float, metavar="S", help="from this simulation time (s)")
    p.add_argument("--end", type=float, metavar="S", help="up to this simulation time (s)")
    p.add_argument("--check", action="store_true",
                   help="feed the recorded states to a fresh autopilot in lockstep and report "
                        "the largest difference from the recorded actuator commands")
    p.add_argument("--tolerance", type=float, default=0.0, metavar="X",
                   help="with --check: largest difference that still passes (default 0: exact)")
    add_verbosity(p, verbose="progress as a line every 5 s, also when stderr is not a terminal")


def run(args: argparse.Namespace) -> int:
    if args.check:
        return _check(args)

    from sil.log.reader import LogReader
    from sil.replay import ReplayConfig, replay
    from sil.wire.endpoints import parse

    parse(args.to, what="--to")  # a bad connection string is one line before anything is read
    target = args.to
    cfg = ReplayConfig(speed=args.speed, links=("sil", "gcs") if args.link == "all" else (args.link,),
                       include_ground=args.include_ground, renumber=not args.keep_seq,
                       heartbeat_s=0.0 if args.no_heartbeat else 1.0,
                       start_s=args.start, end_s=args.end)
    reader = LogReader(args.file)  # fail on a bad file before printing anything
    t0, t1 = (v / 1e9 for v in reader.time_range_ns())
    con = consoles()[1]
    pace = "as fast as possible" if args.speed == 0 else f"x{args.speed:g}"
    con.print(f"replaying {args.file} ({t0:.3f} .. {t1:.3f} s simulated) to {args.to}, {pace}")
    status = con.status("starting") if not (args.quiet or args.verbose) and con.is_terminal else None
    lines = Lines(args.verbose, every_s=5.0)

    def progress(sim_s: float, stats) -> None:
        lines("replay", f"t = {sim_s:.3f} / {t1:.3f} s, {stats.messages} messages")
        if status is not None:
            status.update(f"t = {sim_s:8.3f} / {t1:.3f} s   {stats.messages} messages")

    if status is not None:
        status.start()
    try:
        stats = replay(args.file, target, cfg, progress=progress)
    finally:
        if status is not None:
            status.stop()
    extra = f", {stats.heartbeats_added} keep-alive heartbeats" if stats.heartbeats_added else ""
    errors = f", {stats.send_errors} send errors" if stats.send_errors else ""
    con.print(f"sent {stats.messages} messages in {stats.datagrams} datagrams "
              f"({stats.sim_start_s:.3f} .. {stats.sim_end_s:.3f} s simulated, "
              f"{stats.wall_s:.2f} s wall){extra}{errors}; skipped {stats.skipped}")
    return 0 if stats.send_errors == 0 else 1


def _check(args: argparse.Namespace) -> int:
    """``--check``: re-run a fresh autopilot on the recorded states."""

    from kernel.channels import NAMES

    from .replay_check import check

    con = consoles()[1]
    con.print(f"checking {args.file}: a fresh autopilot in lockstep on the recorded states")
    status = con.status("starting") if not args.quiet and con.is_terminal else None

    def progress(steps: int, sim_s: float) -> None:
        if status is not None:
            status.update(f"t = {sim_s:8.2f} s   {steps} steps compared")

    if status is not None:
        status.start()
    try:
        res = check(args.file, progress=progress)
    finally:
        if status is not None:
            status.stop()
    where = ""
    if res.max_diff > 0:
        ch = NAMES[res.worst_channel] if 0 <= res.worst_channel < len(NAMES) else f"channel {res.worst_channel}"
        where = f" (at t = {res.worst_time_s:.2f} s, {ch}; {res.differing_steps} steps differ)"
    con.print(f"{res.steps} control steps compared, {res.gcs_messages} ground-station messages replayed"
              + (f", {res.missing} steps without a recorded reply" if res.missing else "")
              + f"; largest difference from the recorded actuator commands: {res.max_diff:.3g}{where}",
              highlight=False)
    ok = res.identical or res.max_diff <= args.tolerance
    con.print("replays exactly" if res.identical else ("within tolerance" if ok else "DIFFERS"))
    return 0 if ok else 1
