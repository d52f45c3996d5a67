"""The ``qpsil`` command: one subcommand per user verb.

Each verb lives in its own module ``qpsil.cmd_<verb>`` exposing
``register(subparsers)`` (arguments only, no heavy imports) and
``run(args) -> int``. Errors that are qpsil's to report (``QpsilError``)
print as one line and exit 2, as does an ``OSError`` (the machine refusing: a
full disk, a folder gone); anything else is a bug and shows a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

from kernel.errors import QpsilError

from . import __version__

VERBS: dict[str, str] = {
    "run": "fly a scenario in the SIL and log it to MCAP",
    "replay": "re-emit a logged session over MAVLink, or check it replays exactly",
    "log": "inspect, export, plot or recover an MCAP session log",
    "sysid": "identify RBF-NNARX and ARX attitude models from logs",
    "tune": "tune attitude PID gains on an identified model with DE",
    "validate": "fly step tests in the SIL with baseline and tuned gains",
    "push": "write tuned gains to a MAVLink autopilot, verified, all or nothing",
    "params": "list, get or set parameters of a MAVLink autopilot",
    "autotune": "the whole pipeline: collect, identify, tune, push, validate, report",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="qpsil",
        description="Software-in-the-loop autotuning of quadplane attitude PIDs.",
    )
    parser.add_argument("--version", action="version", version=f"qpsil {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for verb, help_text in VERBS.items():
        try:
            module = importlib.import_module(f"qpsil.cmd_{verb}")
        except ModuleNotFoundError as exc:
            if exc.name != f"qpsil.cmd_{verb}":
                raise
            p = sub.add_parser(verb, help=f"{help_text} (not available in this build)")
            p.set_defaults(_run=_unavailable(verb))
            continue
        p = sub.add_parser(verb, help=help_text, description=help_text)
        module.register(p)
        p.set_defaults(_run=module.run)
    return parser


def _unavailable(verb: str):
    def run(args: argparse.Namespace) -> int:
        print(f"qpsil {verb}: not available in this build", file=sys.stderr)
        return 2

    return run


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except QpsilError as exc:
        print(f"qpsil {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the machine said no (a full disk, a vanished folder): not a bug, one line
        where = f" {exc.filename}" if exc.filename else ""
        print(f"qpsil {args.command}: error:{where}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"qpsil {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
