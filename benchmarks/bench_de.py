"""Benchmark: one differential-evolution tuning run (paper settings: 20
individuals x 50 generations = 1,020 candidates, one axis) on the default
closed-loop step cost: a 0.2 rad step held 4 s at 100 Hz (400 control
periods per candidate) and the margin constraint (tuner.margins, 6 dB /
45 deg on the linearised loop, every plant stable).

The default cost is robust (tuner.cost.Robustness): every candidate is
flown on the model, on the two corners of the plant set and under a load
each way, 5 lanes per candidate (100 per generation) in one closed-loop
run; each model is also timed with the model alone (tuner.cost.NOMINAL, no
margins, 20 lanes) to show what robustness costs. The plant's bounds
(tuner.bounds) are found once per mode/axis before DE and timed apart.

Target (issue 6, section 6): at most 1 s per run on this machine. Run by
hand: ``.venv/bin/python benchmarks/bench_de.py``. Prints the figures; no
assertion (machines are shared and noisy).

Models:

* ``arx``: a 2nd-order ARX quad roll plant (ny = 2, nu = 2), the
  ZOH-discretised damped double integrator roll'' = -8 roll' + 20 u;
* ``RbfNarx``: a real sysid RBF model trained on a synthetic sweep;
  with a model file argument (``bench_de.py DIR/model.json``), also every
  single-axis model it marks for the tuner;
* ``rbf``: a stand-in with the arithmetic of ``sysid.rbf.RbfNarx.predict``
  (5 Gaussian neurons over the paper's 3 regressors, ny = 2, nu = 1, with
  the linear term), carrying the same plant in its linear part plus small
  Gaussian bumps: what will be tuned, cost-wise;
* ``joint``: two loops (roll tuned, pitch held by its PID) plus an airspeed
  scheduling input, RBF arithmetic over 7 regressors.
"""

from __future__ import annotations

import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from autopilot.pid import PID  # noqa: E402
from tuner.baselines import PAPER_MANUAL  # noqa: E402
from tuner.bounds import plant_bounds  # noqa: E402
from tuner.closedloop import ClosedLoop  # noqa: E402
from tuner.cost import NOMINAL, Robustness, StepObjective  # noqa: E402
from tuner.de import DESettings, tune  # noqa: E402
from tuner.margins import LoopMargins, MarginSpec  # noqa: E402

DT = 0.01
REPEATS = 5


def roll_arx(a: float = 8.0, b: float = 20.0, dt: float = DT) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of b / (s (s + a)): (a1, a2), (b1, b2)."""
    p = math.exp(-a * dt)
    b1 = b / a * (dt - (1 - p) / a)
    b2 = b / a * ((1 - p) / a - p * dt)
    return np.array([-(1 + p), p]), np.array([b1, b2])


class Arx:
    """y(t) = phi theta: [roll(t-1), roll(t-2), roll_cmd(t-1), roll_cmd(t-2)]."""

    ny, nu, dt = 2, 2, DT
    output_names, input_names = ("roll",), ("roll_cmd",)

    def __init__(self) -> None:
        a, b = roll_arx()
        self.theta = np.concatenate([-a, b])[:, None]

    def predict(self, phi: np.ndarray) -> np.ndarray:
        return phi @ self.theta


class RbfStandIn:
    """The operations of RbfNarx.predict: z = phi A + c; h = exp(k |z - C|^2);
    y = h W + phi G + g. The plant sits in G; the bumps add a mild nonlinearity."""

    def __init__(self, outputs: tuple[str, ...], inputs: tuple[str, ...], G: np.ndarray, seed: int = 0) -> None:
        self.ny, self.nu, self.dt = 2, 1, DT
        self.output_names, self.input_names = outputs, inputs
        n_reg, m = G.shape
        rng = np.random.default_rng(seed)
        self.AT = np.diag(1.0 / np.r_[np.full(2 * m, 0.2), np.full(n_reg - 2 * m, 0.5)])
        self.c = np.zeros(n_reg)
        self.C = rng.normal(0.0, 1.0, (5, n_reg))
        self.k = -0.5 / rng.uniform(0.8, 1.5, 5) ** 2
        self.WyT = rng.normal(0.0, 2e-5, (5, m))
        self.GT = G
        self.g = np.zeros(m)

    def predict(self, phi: np.ndarray) -> np.ndarray:
        z = phi @ self.AT + self.c
        d = z[..., None, :] - self.C
        h = np.exp(np.einsum("...ij,...ij->...i", d, d) * self.k)
        return h @ self.WyT + phi @ self.GT + self.g


def rbf_siso() -> RbfStandIn:
    a, b = roll_arx()
    return RbfStandIn(("roll",), ("roll_cmd",), np.array([[-a[0]], [-a[1]], [b.sum()]]))


def rbf_joint() -> RbfStandIn:
    ar, br = roll_arx(8.0, 20.0)
    ap, bp = roll_arx(6.0, 12.0)
    G = np.zeros((7, 2))  # [roll(t-1,t-2), pitch(t-1,t-2), roll_cmd, pitch_cmd, airspeed]
    G[0:2, 0], G[2:4, 1] = -ar, -ap
    G[4, 0], G[5, 1], G[5, 0] = br.sum(), bp.sum(), 0.1 * br.sum()
    return RbfStandIn(("roll", "pitch"), ("roll_cmd", "pitch_cmd", "airspeed"), G, seed=1)


def per_call_us(fn, n: int = 20000) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


def bench(name: str, loop: ClosedLoop, robustness: Robustness = Robustness(),
          margin: MarginSpec | None = MarginSpec()) -> None:
    obj = StepObjective(loop, robustness=robustness, margin=margin)
    settings = DESettings()
    times, res = [], None
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        res = tune(obj, settings)
        times.append(time.perf_counter() - t0)
    assert res is not None
    steps = res.evaluations // settings.population * round(obj.test.duration / loop.dt)
    best, worst = min(times), max(times)
    manual = float(obj(PAPER_MANUAL[loop.tuned].as_array()[None, :])[0])
    m = res.metrics.as_dict()
    lanes = obj.blocks * settings.population
    print(f"{name:14s} DE run: median {statistics.median(times):.3f} s (min {best:.3f}, max {worst:.3f}, "
          f"{REPEATS} runs), {res.evaluations} candidates, {statistics.median(times) / steps * 1e6:.1f} us "
          f"per control period of {lanes} lanes")
    print(f"               best {res.gains}  cost {res.cost:.3f} (manual {manual:.3f}); overshoot "
          f"{m['overshoot_pct']:.2f} %, rise {m['rise_time']:.3f} s, peak {m['peak_time']:.3f} s, "
          f"settling {m['settling_time']:.3f} s")


def sysid_rbf() -> object:
    """A real ``sysid.rbf.RbfNarx`` (5 neurons, ny 2, nu 1), trained with
    sysid's CT training on a Table-2 sweep through sysid's synthetic
    fixed-wing roll plant."""
    from sysid.narx import RegressorLayout
    from sysid.rbf import RbfStructure
    from sysid.signals import Sweep
    from sysid.synthetic import FW_ROLL
    from sysid.training import train_rbf

    t = np.arange(3000) * DT
    y, u = FW_ROLL.fly(Sweep(0.2, duration_s=30.0).values(t), DT)
    lay = RegressorLayout(("roll",), ("roll_cmd",), 2, 1, DT)
    return train_rbf((y[:, None], u[:, None]), RbfStructure(lay, 5), 0).model


def identified(path: str) -> list[tuple[str, ClosedLoop]]:
    """The loops qpsil tune closes around the models an autotune or sysid run
    marked for the tuner (argument: model.json): the other axis held, a
    scheduling airspeed at the mode's operating airspeed, the trim shift."""
    from tuner import tuning

    mf, _ = tuning.load_model_file(path)
    opts = tuning.TuneOptions()
    return [(c.label, tuning.build_loop(c.model, c.mode, c.axis, opts, airspeed=tuning.operating_airspeed(c, opts),
                                        trim_cmd=tuning.trim_command(c.entry, c.mode, c.axis)))
            for c in tuning.select_models(mf)]


def held_steps_beside(path: str) -> dict:
    """The held steps of collect/session.mcap beside an autotune's model.json, by MODE/AXIS ({} if none)."""
    log = Path(path).resolve().parent / "collect" / "session.mcap"
    if not log.exists():
        return {}
    from qpsil.comparison import held_steps

    return held_steps([log])


def main() -> None:
    print(f"bench_de: python {platform.python_version()}, numpy {np.__version__}, "
          f"{platform.machine()}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} "
          f"(other work on the machine inflates every figure)")
    lanes = np.random.default_rng(0).uniform(0.0, 1.0, (20, 1))
    pid = PID(lanes, lanes, lanes, dt=DT)
    y = np.full((20, 1), 0.05)
    print(f"  PID.update on (20, 1) lanes: {per_call_us(lambda: pid.update(0.2, y)):.1f} us")
    real = sysid_rbf()
    for label, model in (("arx", Arx()), ("rbf", rbf_siso()), ("RbfNarx", real)):
        phi = np.random.default_rng(1).normal(0, 0.1, (20, model.ny + model.nu))
        print(f"  {label} predict on (20, {phi.shape[1]}): {per_call_us(lambda: model.predict(phi)):.1f} us")
    joint = ClosedLoop(rbf_joint(), tuned="roll", hold={"pitch": PAPER_MANUAL["pitch"]}, scheduling={"airspeed": 0.0})
    for label, loop in (("arx", ClosedLoop(Arx())), ("rbf", ClosedLoop(rbf_siso())), ("joint", joint),
                        ("RbfNarx", ClosedLoop(real))):
        bench(label, loop)
        bench(label + " nominal", loop, NOMINAL, None)
    held = held_steps_beside(sys.argv[1]) if len(sys.argv) > 1 else {}
    for label, loop in identified(sys.argv[1]) if len(sys.argv) > 1 else []:
        bench(label[:14], loop)
        t0 = time.perf_counter()
        plant_bounds(LoopMargins(loop, Robustness().plants()))
        print(f"               plant bounds (tuner.bounds) found in {time.perf_counter() - t0:.3f} s")
        if held.get(label):
            from tuner.stepfit import calibrate, calibrated

            t0 = time.perf_counter()
            cal = calibrate(loop, held[label])
            print(f"               held-step fit (tuner.stepfit, {len(held[label])} step(s)) in "
                  f"{time.perf_counter() - t0:.3f} s: {cal}")
            bench(label[:9] + " held", calibrated(loop, cal))  # the loop qpsil autotune tunes
    print(f"load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
