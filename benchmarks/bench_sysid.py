"""Benchmark of the sysid cores: training time and prediction time per step.

Targets (issue 5): training on 60 s of 100 Hz data (6000 samples) in at
most 1 s; prediction at most 20 us per step, one step ahead and inside a
simulation loop. Data: the synthetic fixed-wing roll loop of
sysid.synthetic (saturating aileron, rate damper, P attitude controller)
flown with the Table 2 sweep, as the unit tests identify it. Run by hand::

    .venv/bin/python benchmarks/bench_sysid.py

Times are the best of ``--repeat`` runs (the machine is shared and noisy;
the best run is the one least disturbed), with the median beside it.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from sysid.arx import fit_arx
from sysid.metrics import score
from sysid.narx import RegressorLayout
from sysid.rbf import RbfStructure
from sysid.signals import Doublet, Sweep
from sysid.synthetic import FW_PITCH, FW_ROLL, HOVER_ROLL, TRANSITION_ROLL
from sysid.training import CtSettings, train_rbf

DT = 0.01


def fly(plant, signal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    y, u = plant.fly(signal, DT)
    return y[:, None], u[:, None]


def timed(fn, repeat: int) -> tuple[float, float, object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times), out


def per_call(fn, n: int, repeat: int) -> tuple[float, float]:
    def loop():
        for _ in range(n):
            fn()
    best, med, _ = timed(loop, repeat)
    return best / n, med / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    r = args.repeat

    t = np.arange(6000) * DT
    train = fly(FW_ROLL, Sweep(0.2).values(t))
    tv = np.arange(800) * DT
    val = [fly(FW_ROLL, Doublet(0.14).values(tv)), fly(FW_ROLL, Doublet(-0.1, half_period_s=0.8).values(tv))]
    lay = RegressorLayout(("roll",), ("roll_cmd",), ny=2, nu=1, dt=DT)

    rows = []

    def train_row(label: str, structure: RbfStructure, settings: CtSettings, data=train, reps=r,
                  validation=val):
        best, med, res = timed(lambda: train_rbf(data, structure, rng=0, settings=settings), reps)
        rows.append((label, best, med, res, [score(res.model, v) for v in validation]))
        return res

    print(f"training on {len(train[0])} samples ({len(train[0]) * DT:.0f} s at {1 / DT:.0f} Hz); "
          f"best of {r} (median)")
    default = train_row("RBF CT default (3 epochs, staged LS refit)", RbfStructure(lay), CtSettings())
    train_row("RBF CT, joint LS refit", RbfStructure(lay), CtSettings(output_fit="joint"))
    train_row("RBF k-means + least squares only (0 CT epochs)", RbfStructure(lay), CtSettings(epochs=0))
    train_row("RBF paper form, plain CT (one pass in time order)", RbfStructure.paper(lay), CtSettings.paper())
    train_row("RBF CT + simulation fine-tune (H=100, 15 it)", RbfStructure(lay),
              CtSettings(sim_horizon=100, sim_iters=15), reps=max(1, r // 2))
    joint = RegressorLayout(("roll", "pitch"), ("roll_cmd", "pitch_cmd"), ny=2, nu=1, dt=DT)
    # joint model: a 30 s roll sweep and a 30 s pitch sweep, 6000 samples in all
    t30 = np.arange(3000) * DT
    roll30 = fly(FW_ROLL, Sweep(0.2, duration_s=30.0).values(t30))
    pitch30 = fly(FW_PITCH, Sweep(0.2, duration_s=30.0).values(t30))
    zeros = np.zeros((3000, 1))
    joint_data = [(np.hstack([roll30[0], zeros]), np.hstack([roll30[1], zeros])),
                  (np.hstack([zeros, pitch30[0]]), np.hstack([zeros, pitch30[1]]))]
    pitch_val = [fly(FW_PITCH, Doublet(-0.14).values(tv)), fly(FW_PITCH, Doublet(0.1, half_period_s=0.8).values(tv))]
    joint_val = [(np.hstack([a[0], b[0]]), np.hstack([a[1], b[1]])) for a, b in zip(val, pitch_val)]
    train_row("RBF joint roll+pitch (6 regressors), CT default", RbfStructure(joint), CtSettings(),
              data=joint_data, validation=joint_val)
    # unified model: 20 s sweeps in quad, transition and fw (6000 samples),
    # airspeed as the scheduling input, validated on a doublet in each mode
    t20 = np.arange(2000) * DT
    uni_train, uni_val = [], []
    for plant, amp, v in ((HOVER_ROLL, 0.05, 0.0), (TRANSITION_ROLL, 0.10, 10.0), (FW_ROLL, 0.20, 18.0)):
        y_, u_ = fly(plant, Sweep(amp, duration_s=20.0).values(t20))
        uni_train.append((y_, np.hstack([u_, np.full_like(u_, v)])))
        yv_, uv_ = fly(plant, Doublet(0.7 * amp).values(tv))
        uni_val.append((yv_, np.hstack([uv_, np.full_like(uv_, v)])))
    uni = RegressorLayout(("roll",), ("roll_cmd", "airspeed"), ny=2, nu=1, dt=DT)
    train_row("RBF unified, global linear term (3 modes)", RbfStructure(uni), CtSettings(),
              data=uni_train, validation=uni_val)
    train_row("RBF unified, local models gated on airspeed", RbfStructure.scheduled(uni), CtSettings(),
              data=uni_train, validation=uni_val)
    a_best, a_med, arx = timed(lambda: fit_arx(train, lay), r)

    print(f"{'model / training':52s} {'train s':>8s} {'median':>8s} {'params':>6s} "
          f"{'OSA R2':>8s} {'free-run R2':>11s}")
    for label, best, med, res, sc in rows:
        osa = min(min(s.one_step.r2) for s in sc)
        fr = min(min(s.free_run.r2) for s in sc)
        print(f"{label:52s} {best:8.3f} {med:8.3f} {res.model.structure.n_params:6d} {osa:8.5f} {fr:11.4f}")
    sa = [score(arx, v) for v in val]
    print(f"{'ARX least squares (baseline)':52s} {a_best:8.4f} {a_med:8.4f} {3:6d} "
          f"{min(s.one_step.r2[0] for s in sa):8.5f} {min(s.free_run.r2[0] for s in sa):11.4f}")
    pers = min(score(arx, v).persistence.r2[0] for v in val)
    print(f"(R2: worst over the validation doublets and the outputs, for the unified rows one doublet "
          f"per mode; persistence y(t) = y(t-1) scores {pers:.5f} one step ahead)")

    model = default.model
    phi1 = np.array([0.05, 0.049, 0.1])
    phi_batch = lay.build(*train)[0]
    pop = np.broadcast_to(phi1, (50, 3)).copy()
    y0 = train[0][:2]
    u_sim = train[1][:2000]
    print()
    print(f"{'prediction':52s} {'us/step':>8s} {'median':>8s}")
    pred_rows = [
        ("RBF predict, one regression vector", *per_call(lambda: model.predict(phi1), 20000, r)),
        ("ARX predict, one regression vector", *per_call(lambda: arx.predict(phi1), 20000, r)),
        ("RBF predict, population of 50 (per step, all 50)", *per_call(lambda: model.predict(pop), 20000, r)),
    ]
    b, m_, _ = timed(lambda: model.predict(phi_batch), r)
    pred_rows.append(("RBF one-step over 5998 samples (per sample)", b / len(phi_batch) * 1e0,
                      m_ / len(phi_batch)))
    b, m_, _ = timed(lambda: model.simulate(y0, u_sim), r)
    pred_rows.append(("RBF free-run simulation loop (per step)", b / len(u_sim), m_ / len(u_sim)))
    y0p = np.broadcast_to(y0, (50, 2, 1))
    b, m_, _ = timed(lambda: model.simulate(y0p, u_sim), r)
    pred_rows.append(("RBF simulation, 50 lanes at once (per step, all 50)", b / len(u_sim), m_ / len(u_sim)))
    b, m_, _ = timed(lambda: arx.simulate(y0, u_sim), r)
    pred_rows.append(("ARX free-run simulation loop (per step)", b / len(u_sim), m_ / len(u_sim)))
    for label, best, med in pred_rows:
        print(f"{label:52s} {best * 1e6:8.2f} {med * 1e6:8.2f}")


if __name__ == "__main__":
    main()
