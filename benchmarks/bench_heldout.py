"""Benchmark of identification that holds up: models fitted on one
collection flight (light turbulence, typical sensors) scored on another
flown with another seed, and which measures helped.

Targets (issue 12): the per-mode models the tuner uses reach closed-loop
simulation R2 >= 0.90 and fixed-wing free-run R2 >= 0.85 on the held-out
flight. Run by hand::

    .venv/bin/python benchmarks/bench_heldout.py DIR             # an autotune folder
    .venv/bin/python benchmarks/bench_heldout.py --train A.mcap --heldout B.mcap [--variants]

With an autotune folder it scores ``DIR/model.json`` on
``DIR/heldout/session.mcap`` (the tuner's models, as the report shows them).
``--variants`` refits on the training log with each measure switched on in
turn and scores each on the held-out log (per-mode RBF and ARX models):

* ``paper-era``: no prefilter (the identification before this issue);
* ``prefilter 0.2`` / ``prefilter 0.5``: the zero-phase high-pass of the
  training data (0.5 rad/s is the default);
* ``+ output-error``: the default plus the simulation-error fine-tuning of
  every parameter (sysid.training.refine_simulation, H = 2 s windows).

Each scored over single tests and over the averages of repeated tests
(the figure the targets are judged on).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

from qpsil import heldout
from qpsil import sysid_report as sr
from qpsil.datasets import load_dataset
from sysid import modelfile
from sysid.training import CtSettings
from tuner.tuning import MARKER_KEY

CLOSED_MIN, FREE_MIN = 0.90, 0.85


def _r(x: float | None) -> str:
    return "  div." if x is None else f"{x:6.3f}"


def print_tuner_table(held: heldout.HeldOut) -> bool:
    ok = True
    print(f"{'mode/axis':<18}{'model':<24}{'closed-loop R2':>15}{'(single)':>10}{'free-run R2':>13}"
          f"{'(single)':>10}{'one-step':>10}{'persist.':>10}")
    for s in held.tuner_scores():
        cl = s.validation.closed_loop.r2
        fr_m = s.free_run_metric
        fr = fr_m.r2 if fr_m is not None else None
        fr1 = s.free_run.free_run.r2 if s.free_run is not None and s.free_run.free_run_applies else None
        passed = cl is not None and cl >= CLOSED_MIN and (fr_m is None or (fr is not None and fr >= FREE_MIN))
        ok &= passed
        frs = _r(fr) if fr_m is not None else "   n/a"
        fr1s = _r(fr1) if fr_m is not None else "   n/a"
        print(f"{s.mode + '/' + s.axis:<18}{s.key:<24}{_r(cl):>15}{_r(s.single.closed_loop.r2):>10}"
              f"{frs:>13}{fr1s:>10}{_r(s.single.one_step.r2):>10}{_r(s.single.persistence_r2):>10}"
              f"  {'ok' if passed else 'BELOW TARGET'}")
    return ok


def variants(train: Path, held_log: Path) -> None:
    ds_train = load_dataset([train])
    ds_held = load_dataset([held_log], pre_s=heldout.PRE_S)
    base = sr.SysidOptions(joint=False, unified=False, paper=False)
    runs = [("paper-era (no prefilter)", dataclasses.replace(base, prefilter_rad_s=0.0)),
            ("prefilter 0.2 rad/s", dataclasses.replace(base, prefilter_rad_s=0.2)),
            ("prefilter 0.5 rad/s (default)", base),
            ("default + output-error", dataclasses.replace(base, ct=CtSettings(sim_horizon=200)))]
    pairs = None
    lines = []
    for label, opts in runs:
        t0 = time.perf_counter()
        rep = sr.identify(ds_train, opts)
        fit_s = time.perf_counter() - t0
        held = heldout.score({m.key: m.model for m in rep.models}, rep.tune_models(), ds_held)
        sc = {(s.mode, s.axis): s for s in held.tuner_scores()}
        pairs = pairs or list(sc)
        cells = []
        for p in pairs:
            s = sc.get(p)
            if s is None:
                cells.append("     -")
                continue
            cells.append(f"{_r(s.validation.closed_loop.r2)}/{_r(s.single.closed_loop.r2).strip()}")
        fr = [s.free_run_metric.r2 for s in held.tuner_scores() if s.free_run_metric is not None]
        frs = " ".join(_r(x).strip() for x in fr)
        lines.append(f"{label:<32}" + " ".join(f"{c:>14}" for c in cells) + f"   fw free-run {frs}   "
                     f"(fit {fit_s:.0f} s)")
    print("\nclosed-loop R2 of the tuner's model on the held-out flight, averaged repeats / single tests:")
    print(f"{'variant':<32}" + " ".join(f"{m + '/' + a:>14}" for m, a in pairs or []))
    for line in lines:
        print(line)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dir", nargs="?", type=Path, help="an autotune output folder")
    ap.add_argument("--train", type=Path, help="training collection log")
    ap.add_argument("--heldout", type=Path, help="held-out collection log (another seed)")
    ap.add_argument("--variants", action="store_true", help="refit with each measure and compare")
    a = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f}, python {sys.version.split()[0]}")
    ok = True
    if a.dir is not None:
        mf = modelfile.load(a.dir / "model.json")
        log = a.dir / "heldout" / "session.mcap"
        t0 = time.perf_counter()
        held = heldout.score({k: mf.model(k) for k in mf.keys()}, dict(mf.meta.get(MARKER_KEY, {})),
                             load_dataset([log], pre_s=heldout.PRE_S))
        print(f"{a.dir}: the tuner's models on {log} (scored in {time.perf_counter() - t0:.1f} s)")
        ok = print_tuner_table(held)
        train = a.train or a.dir / "collect" / "session.mcap"
        if a.variants:
            variants(train, log)
    elif a.train and a.heldout:
        rep = sr.identify(load_dataset([a.train]))
        held = heldout.score({m.key: m.model for m in rep.models}, rep.tune_models(),
                             load_dataset([a.heldout], pre_s=heldout.PRE_S))
        ok = print_tuner_table(held)
        if a.variants:
            variants(a.train, a.heldout)
    else:
        ap.error("give an autotune folder, or --train and --heldout")
    print(f"\ntargets: closed-loop R2 >= {CLOSED_MIN}, fixed-wing free-run R2 >= {FREE_MIN}: "
          f"{'met' if ok else 'NOT met'} by every tuner model")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
