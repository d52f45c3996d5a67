"""qpsil's tune of ArduPilot's own hover loops against ArduPilot's own tuners,
on the same JSBSim quadplane flown by ArduPlane SITL, on the same 0.2 rad
steps: overshoot, rise, 2 % settling, steady error, and the flight time
each needed to tune.

1. ``qpsil autotune --autopilot ardupilot`` (default ``--modes quad``; ``--all``
   for hover, transition and cruise) with ``--compare qautotune,quiktune``:
   qpsil's collection flights, identification, DE and validation, then
   QAUTOTUNE (``Q_AUTOTUNE_AGGR`` 0.1) and QUIKTUNE each in its own flight,
   their saved parameters flown on the same steps;
2. with ``--qautotune-default``, QAUTOTUNE once more on roll with
   ArduPilot's default aggressiveness (0.075): its result and the
   messages it stopped on (why the comparison sets 0.1).

Prints the comparison table (from ``DIR/comparison.json``), whether qpsil's
steps are at least as good on overshoot and 2 % settling with no more
flight time, stock against tuned on every flown mode/axis with what was
backed off in flight (``DIR/validate/validation.json``), and the wall time
of each stage.

Run by hand: ``.venv/bin/python benchmarks/bench_ardupilot_tune.py [--out DIR] [--all] [--qautotune-default]``
(needs $QPSIL_ARDUPILOT or --ardupilot-bin; 196 s wall for the default --modes quad on this 2-core machine at load 4).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def fmt(v: object, spec: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "never"
    return format(v, spec)


def table(comparison: dict) -> None:
    axes = comparison["axes"]
    head = f"{'method':<10}" + "".join(f" | {a} ov% rise s settle s sse rad      " for a in axes) + " | tune s"
    print(head)
    print("-" * len(head))
    for r in comparison["rows"]:
        cells = f"{r['method']:<10}"
        for a in axes:
            m = (r.get("steps", {}).get(a) or {}).get("metrics")
            if m:
                cells += (f" | {fmt(m['overshoot_pct'], '5.2f')} {fmt(m['rise_time'], '6.3f')} "
                          f"{fmt(m['settling_time'], '8.3f'):>8} {fmt(m['steady_state_error'], '7.4f')}    ")
            else:
                cells += " | " + "-" * 34
        cells += f" | {fmt(r.get('tune_s'), '6.0f')}  {r.get('result', '')}"
        print(cells)
    for method, v in comparison.get("qpsil_at_least_as_good", {}).items():
        print(f"qpsil vs {method}: " + ("did not complete" if v is None else
                                        ("at least as good" if v["all"] else "NOT at least as good")
                                        + f" {json.dumps(v['axes'])}, flight time {'no more' if v['time'] else 'MORE'}"))


def verdicts(validation: dict) -> None:
    """Stock against tuned on every flown mode/axis, and what was backed off in flight."""
    print(f"{'mode/axis':<17} overshoot %     rise s          2 % settling s    ITAE              verdict")
    for a in validation["axes"]:
        s, t = a["stock"]["metrics"], a["tuned"]["metrics"]
        cells = [f"{fmt(s[k], f)} -> {fmt(t[k], f)}" for k, f in (("overshoot_pct", ".2f"), ("rise_time", ".3f"),
                                                                 ("settling_time", ".3f"), ("itae", ".4f"))]
        print(f"{a['mode'] + '/' + a['axis']:<17} " + "  ".join(f"{c:<16}" for c in cells) + "  "
              + ("better" if a["better"] else "not better"))
    back = validation.get("backoff")
    if back:
        model = {f"{a['mode']}/{a['axis']}": a for a in back["model_axes"]}
        for key, g in back["groups"].items():
            flown = ", ".join(f"{lab} {fmt(model[lab]['tuned']['metrics']['overshoot_pct'], '.2f')} %" for lab in g["steps"])
            probes = ", ".join(f"{p['lam'][key]:g} {'passed' if p['passed'][key] else 'failed'}" for p in back["probes"])
            print(f"backed off {key}: the model's set flew {flown} overshoot; probes {probes}; kept {g['lam']:g}")
    print(f"better than stock on {validation['improved']} of {len(validation['axes'])}")


def qautotune_default(out: Path, binary: str | None) -> None:
    from qpsil.apflights import fly
    from sil.scenario import toml_step

    text = ('[scenario]\nname = "qautotune-default"\n\n' + toml_step("arm") + toml_step("takeoff", height_m=10.0)
            + toml_step("hover", duration_s=3.0))

    async def program(session):
        await session.qautotune(("roll",), watch=("Q_AUTOTUNE_AGGR", "Q_A_RAT_RLL_P", "Q_A_RAT_RLL_D"))

    t0 = time.monotonic()
    fly("tune", text, out, ardupilot_bin=Path(binary) if binary else None, after_step={2: program})
    run = json.loads((out / "summary.json").read_text())["ardupilot_tuning"][0]
    msgs = [m for m in run["messages"] if "%" not in m]
    print(f"QAUTOTUNE roll, Q_AUTOTUNE_AGGR {run['params_before'].get('Q_AUTOTUNE_AGGR')}: {run['result']} "
          f"after {run['tune_s']:.0f} s simulated ({time.monotonic() - t0:.0f} s wall); D "
          f"{run['params_before'].get('Q_A_RAT_RLL_D')} -> {run['params_after'].get('Q_A_RAT_RLL_D')}; "
          f"messages: {'; '.join(msgs[-6:])}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=None, help="run folder (default: a temporary one)")
    p.add_argument("--all", action="store_true", help="tune hover, transition and cruise (default: hover)")
    p.add_argument("--qautotune-default", action="store_true", help="also fly QAUTOTUNE with AGGR 0.075")
    p.add_argument("--ardupilot-bin", default=os.environ.get("QPSIL_ARDUPILOT"))
    a = p.parse_args()
    if not a.ardupilot_bin:
        raise SystemExit("set QPSIL_ARDUPILOT or give --ardupilot-bin")
    with tempfile.TemporaryDirectory() as tmp:
        out = a.out or Path(tmp) / "at"
        cmd = [sys.executable, "-m", "qpsil.cli", "autotune", "--autopilot", "ardupilot", "--out", str(out),
               "--ardupilot-bin", a.ardupilot_bin, "--compare", "qautotune,quiktune"]
        if not a.all:
            cmd += ["--modes", "quad"]
        t0 = time.monotonic()
        done = subprocess.run(cmd, env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True, text=True)
        wall = time.monotonic() - t0
        if done.returncode != 0:
            raise SystemExit(f"autotune failed: {done.stderr.strip()[-600:]}")
        print(done.stderr.strip())
        table(json.loads((out / "comparison.json").read_text()))
        verdicts(json.loads((out / "validate" / "validation.json").read_text()))
        timing = json.loads((out / "timing.json").read_text())
        print(f"wall {wall:.0f} s: " + ", ".join(f"{n} {s['seconds']:.0f} s" for n, s in timing["stages"].items()))
        if a.qautotune_default:
            qautotune_default(out / "qautotune-default", a.ardupilot_bin)
    return 0


if __name__ == "__main__":
    sys.exit(main())
