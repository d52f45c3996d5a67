"""``qpsil push GAINS.toml --to udp:HOST:PORT``: write tuned gains to a MAVLink
autopilot, verified, all or nothing.

Reads the gains file, maps it through a profile (qpsil's own names, or a
documented conversion for ArduPilot QuadPlane / PX4 VTOL), connects, reads
the current values, prints old -> new, then writes and verifies each one;
on any failure everything already changed is set back. ``--dry-run``
stops after printing.

Exit status: 0 applied (or nothing to change, or dry run); 1 a write
failed and every parameter was rolled back; 3 a write failed AND the
rollback did not complete (the table says which parameters to check);
2 an error before anything was written (bad file, unreachable target,
unknown parameter), printed as one line.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ._text import consoles

PROFILE_NAMES = ("qpsil", "ardupilot", "px4")
EXIT_ROLLED_BACK = 1
EXIT_ROLLBACK_FAILED = 3


def add_target_args(p: argparse.ArgumentParser) -> None:
    """The connection options shared by ``push`` and ``params``."""
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--to", metavar="ENDPOINT",
                       help="the autopilot's MAVLink endpoint: udp:HOST:PORT / udpout: (it listens there; "
                            "qpsil run's: udp:127.0.0.1:14600), udpin:HOST:PORT (it sends there), "
                            "tcp:HOST:PORT (ArduPilot SITL: tcp:127.0.0.1:5760), tcpin:HOST:PORT, "
                            "or a serial port /dev/ttyX[,BAUD]")
    where.add_argument("--listen", metavar="udp:HOST:PORT",
                       help="the autopilot sends to this address (e.g. udp:0.0.0.0:14550): "
                            "wait for its HEARTBEAT here and answer its source")
    p.add_argument("--timeout", type=float, default=1.0, metavar="S",
                   help="wait per request before resending (default 1.0 s)")
    p.add_argument("--retries", type=int, default=5, metavar="N",
                   help="attempts per request (default 5; rollback writes get twice as many)")
    p.add_argument("--heartbeat-timeout", type=float, default=5.0, metavar="S",
                   help="wait for the autopilot's HEARTBEAT (default 5 s)")
    p.add_argument("--target-system", type=int, metavar="ID", help="talk to this system id only")
    p.add_argument("--target-component", type=int, metavar="ID", help="talk to this component id only")
    p.add_argument("--encoding", choices=("auto", "c-cast", "bytewise"), default="auto",
                   help="integer parameter encoding (default: from the heartbeat / AUTOPILOT_VERSION)")
    p.add_argument("--signing-key", type=Path, metavar="FILE",
                   help="MAVLink 2 signing key (64 hex digits or a passphrase): sign every frame, "
                        "hear only frames signed with it (docs/security.md)")


def register(p: argparse.ArgumentParser) -> None:
    p.add_argument("gains", type=Path, metavar="GAINS.toml", help="gains file (qpsil tune writes it)")
    add_target_args(p)
    p.add_argument("--profile", choices=PROFILE_NAMES, default="qpsil",
                   help="parameter names and conversion of the target (default qpsil)")
    p.add_argument("--dry-run", action="store_true", help="read and print the change; write nothing")
    p.add_argument("--modes", metavar="MODES",
                   help="push only these modes, comma-separated (quad,transition,fw; default all in the file)")
    p.add_argument("--axes", metavar="AXES",
                   help="push only these axes, comma-separated (roll,pitch,yaw; default all in the file)")
    p.add_argument("--clamp", action="store_true",
                   help="move a converted value outside its documented range to the range's end (and say so) "
                        "instead of refusing the push")


def open_client(args: argparse.Namespace, on_event: Any = None):
    """A connected :class:`qpsil.paramclient.ParamClient` from the shared options."""
    from qpsil.paramclient import ClientConfig, ParamClient
    from sil.wire.params import Encoding
    from sil.wire.signing import load_key

    config = ClientConfig(timeout_s=args.timeout, retries=args.retries,
                          heartbeat_timeout_s=args.heartbeat_timeout)
    encoding = None if args.encoding == "auto" else Encoding(args.encoding)
    return ParamClient.connect(to=args.to, listen=args.listen, config=config,
                               target_system=args.target_system,
                               target_component=args.target_component,
                               encoding=encoding, on_event=on_event,
                               signing_key=load_key(args.signing_key) if args.signing_key else None)


def run(args: argparse.Namespace) -> int:
    from rich.markup import escape

    from kernel import gainsfile
    from tuner import profiles

    from .push import Outcome, push_gains, select

    out, err = consoles()
    modes = _choices("--modes", args.modes, gainsfile.MODES)
    axes = _choices("--axes", args.axes, gainsfile.AXES)
    gains = select(gainsfile.load(args.gains), modes, axes)
    profile = profiles.get(args.profile)
    profile.check(gains.gains)  # refusals need no connection
    from .push import check_against_autopilot

    check_against_autopilot(gains, profile)  # nor do values outside the autopilot's ranges

    def notes(conversion) -> None:
        for note in conversion.notes:
            out.print(f"note: {escape(note)}")

    with open_client(args, on_event=lambda line: err.print(f"[dim]{escape(line)}[/dim]")) as client:
        out.print(f"target: {escape(client.target.describe())}")
        result = push_gains(client, gains, profile, dry_run=args.dry_run, clamp=args.clamp, on_conversion=notes,
                            on_plan=lambda plan: out.print(plan_table(plan)))
    out.print(result_table(result))
    style = "green" if result.ok else "bold red"
    out.print(f"[{style}]{escape(result.outcome.value)}: {escape(result.message)}[/{style}]")
    if result.outcome is Outcome.ROLLBACK_FAILED:
        return EXIT_ROLLBACK_FAILED
    return 0 if result.ok else EXIT_ROLLED_BACK


def _choices(option: str, text: str | None, allowed: tuple[str, ...]) -> tuple[str, ...] | None:
    from ._text import split_list
    from .paramclient import PushError

    if text is None:
        return None
    items = split_list([text])
    bad = [x for x in items if x not in allowed]
    if bad or not items:
        raise PushError(f"{option} {text!r}: choose from {', '.join(allowed)}")
    return tuple(items)


def plan_table(plan) -> Any:
    """old -> new, before anything is written."""
    from rich.markup import escape
    from rich.table import Table

    from kernel.params import format_value
    from qpsil.push import Status

    table = Table(title="change", title_justify="left")
    for col in ("parameter", "from", "old", "", "new"):
        table.add_column(col, justify="right" if col in ("old", "new") else "left")
    for c in plan:
        same = c.status is Status.UNCHANGED
        table.add_row(escape(c.name), escape(c.source), format_value(c.old), "=" if same else "->",
                      format_value(c.requested), style="dim" if same else None)
    return table


def result_table(result) -> Any:
    """What each parameter ended at on the target."""
    from rich.markup import escape
    from rich.table import Table

    from kernel.params import format_value
    from qpsil.push import Status

    colours = {Status.SET: "green", Status.ROLLED_BACK: "yellow", Status.REJECTED: "red",
               Status.FAILED: "red", Status.ROLLBACK_FAILED: "bold red"}
    table = Table(title="result", title_justify="left")
    for col in ("parameter", "old", "requested", "final", "status", "reason"):
        table.add_column(col, justify="right" if col in ("old", "requested", "final") else "left")
    for c in result.changes:
        final = "?" if c.final is None else format_value(c.final)
        colour = colours.get(c.status, "")
        status = f"[{colour}]{c.status.value}[/{colour}]" if colour else c.status.value
        table.add_row(escape(c.name), format_value(c.old), format_value(c.requested), final, status,
                      escape(c.reason))
    return table
