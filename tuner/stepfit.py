"""The identified model checked, and corrected, on a held step flown in the SIL.

The attitude models are identified from small zero-mean sweeps (Table 2
amplitudes), so a 0.2 rad step held for seconds goes where they have not
been: 94-98 % of the step lies outside the range they saw, and the flight
path the new attitude brings about (a quad sliding sideways, an aircraft
climbing or sideslipping) acts back on the attitude over seconds, which a
model of a few lags at 100 Hz cannot hold. A held step flown with known
gains (the collect flight flies one per mode and axis) shows both, and
:func:`calibrate` fits, by simulating the same closed loop on the model:

* ``gain``, ``delay``: the command's effectiveness at the step's amplitude
  (x the identified one) and extra whole control periods of delay (the
  surfaces' rate limit: a step asks for full travel, which the sweeps never
  did), fitted on the rise (the first :data:`RISE_WINDOW_S`);
* the flight-path load (:class:`tuner.closedloop.FlightLoad`, a first-order
  lag of the angle added to the command), fitted on the whole hold.

Grid searches, vectorised over lanes (one closed-loop run per stage), then
a finer grid around the best: deterministic, no local minimum of a
descent. Several steps (say, both directions, or several flights) are
fitted together (the sum of their squared errors), which averages a gust or
sensor noise out rather than fitting it. The calibration is kept only if it
explains the step better than the model alone (:attr:`Calibration.rms_before`
against :attr:`Calibration.rms_after`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from kernel.gains import Gains

from .closedloop import ClosedLoop, FlightLoad, PlantSet, PlantVariant
from .errors import TunerError

#: The rise the effectiveness and the delay are fitted on, s from the onset.
RISE_WINDOW_S = 0.8
GAINS = tuple(float(x) for x in np.round(np.arange(0.6, 1.61, 0.05), 3))
DELAYS = (0, 1, 2, 3)
#: The load is searched by its rate, gain / tau (command per rad per s: a
#: long tau makes it a ramp over the hold, whose rate is what a held step
#: shows), and its tau.
LOAD_RATES = tuple(float(x) for x in np.linspace(-2.0, 2.0, 81))  # command per rad per s
LOAD_TAUS = tuple(float(x) for x in np.geomspace(0.2, 100.0, 19))  # s


@dataclass(frozen=True, eq=False)
class HeldStep:
    """One held step as flown: ``t`` (N,) s from the onset, ``y`` (N,) rad
    (angle minus the reference before the step), ``setpoint`` (N,) rad
    relative to that reference, the tuned axis's ``gains`` as flown, and
    ``hold`` the other loops' gains (a joint model's held axis)."""

    t: np.ndarray
    y: np.ndarray
    setpoint: np.ndarray
    gains: Gains
    hold: dict[str, Gains] | None = None
    label: str = "step"

    def __post_init__(self) -> None:
        for name in ("t", "y", "setpoint"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.ndim != 1 or len(a) < 10 or not np.isfinite(a).all():
                raise TunerError(f"held step {self.label}: {name} must be a finite (N,) array, N >= 10")
            object.__setattr__(self, name, a)
        if not len(self.t) == len(self.y) == len(self.setpoint):
            raise TunerError(f"held step {self.label}: t, y and setpoint differ in length")


@dataclass(frozen=True)
class Calibration:
    """The model's corrections from held steps (:func:`calibrate`).

    ``gain`` effectiveness factor, ``delay`` extra control periods,
    ``load`` the flight-path load; ``rms_before``/``rms_after`` rad: the
    model's error against the steps alone and with the corrections;
    ``steps`` how many steps were fitted; ``edges`` the fitted values that
    sit on the edge of their search range (then the fit is a bound).
    """

    gain: float = 1.0
    delay: int = 0
    load: FlightLoad = FlightLoad()
    rms_before: float = math.nan
    rms_after: float = math.nan
    steps: int = 0
    edges: tuple[str, ...] = ()

    @property
    def variant(self) -> PlantVariant:
        return PlantVariant(self.gain, self.delay)

    @property
    def is_identity(self) -> bool:
        return self.gain == 1.0 and self.delay == 0 and self.load.gain == 0.0

    def __str__(self) -> str:
        if self.steps == 0:
            return "no held step: the model as identified"
        parts = [f"effectiveness x{self.gain:.3g}", f"+{self.delay} period{'s' if self.delay != 1 else ''}",
                 f"flight-path load {self.load}"]
        fit = f"RMS {1e3 * self.rms_before:.2f} -> {1e3 * self.rms_after:.2f} mrad on {self.steps} step" \
              + ("s" if self.steps != 1 else "")
        edge = f"; at the edge of the search: {', '.join(self.edges)}" if self.edges else ""
        return f"{', '.join(parts)} ({fit}{edge})"


def calibrated(loop: ClosedLoop, cal: Calibration) -> ClosedLoop:
    """``loop`` around the corrected plant: the model through ``cal``'s
    variant (if not the identity), with its flight-path load on the tuned loop."""
    model = loop.model if (cal.gain == 1.0 and cal.delay == 0) else PlantSet(loop.model, [cal.variant])
    loads = dict(loop.loads)
    if cal.load.gain:
        loads[loop.tuned] = cal.load
    return loop.around(model, loads=loads)


def _errors(loop: ClosedLoop, steps: Sequence[HeldStep], variants: Sequence[PlantVariant],
            lam: np.ndarray, tau: np.ndarray, window_s: float | None) -> np.ndarray:
    """Sum over the steps of the squared error of each lane: one lane per
    (variant, load) pair, variants in blocks of len(lam)."""
    V, K = len(variants), len(lam)
    set_loop = loop.around(PlantSet(loop.model, list(variants)), loads={})
    axis = loop.loop_names.index(loop.tuned)
    total = np.zeros(V * K)
    for st in steps:
        n = len(st.t) if window_s is None else max(10, min(len(st.t), int(round(window_s / loop.dt))))
        sp = np.zeros((n, len(loop.loop_names)))
        sp[:, axis] = st.setpoint[:n]
        hold = {**loop.hold, **(st.hold or {})}
        full = np.empty((V * K, len(loop.loop_names), 3))
        for i, name in enumerate(loop.loop_names):
            full[:, i] = st.gains.as_array() if name == loop.tuned else Gains.of(hold[name]).as_array()
        tr = set_loop.simulate(full, sp, load=(np.tile(lam, V), np.tile(tau, V)))
        e = tr.output(loop.tuned) - st.y[:n]
        with np.errstate(over="ignore", invalid="ignore"):
            err = np.where(tr.diverged, np.inf, np.sum(e * e, axis=1))
            total = total + np.nan_to_num(err, nan=np.inf, posinf=np.inf)
    return total


def _samples(steps: Sequence[HeldStep], dt: float, window_s: float | None) -> int:
    return sum(len(s.t) if window_s is None else min(len(s.t), int(round(window_s / dt))) for s in steps)


def calibrate(loop: ClosedLoop, steps: Sequence[HeldStep]) -> Calibration:
    """Fit the effectiveness, the delay and the flight-path load of ``loop``'s
    tuned axis to held ``steps`` (see the module doc). ``loop`` is the loop
    around the identified model; the steps' gains are flown on it."""
    steps = list(steps)
    if not steps:
        return Calibration()
    n_all = _samples(steps, loop.dt, None)
    zero = np.zeros(1)
    one = np.ones(1)
    before = math.sqrt(float(_errors(loop, steps, [PlantVariant()], zero, one, None)[0]) / n_all)

    # 1. effectiveness and delay on the rise
    variants = [PlantVariant(g, d) for d in DELAYS for g in GAINS]
    rise = _errors(loop, steps, variants, zero, one, RISE_WINDOW_S)
    best = variants[int(np.argmin(rise))]

    # 2. the load over the whole hold, with that plant
    rate_grid, tau_grid = np.meshgrid(np.asarray(LOAD_RATES), np.asarray(LOAD_TAUS))
    rate, tau = rate_grid.ravel(), tau_grid.ravel()
    err = _errors(loop, steps, [best], rate * tau, tau, None)
    k = int(np.argmin(err))
    rate0, tau0 = float(rate[k]), float(tau[k])

    # 3. all four together on a finer grid around that (the load bends the
    # rise a little, so the delay is searched again beside its first fit)
    dg, dr = 0.025, LOAD_RATES[1] - LOAD_RATES[0]
    ratio = LOAD_TAUS[1] / LOAD_TAUS[0]
    gains = [round(best.gain + i * dg, 4) for i in (-2, -1, 0, 1, 2) if best.gain + i * dg > 0.05]
    rg, tg = np.meshgrid(rate0 + dr * np.linspace(-1.0, 1.0, 9), tau0 * ratio ** np.linspace(-1.0, 1.0, 7))
    lam, tau = (rg * tg).ravel(), tg.ravel()
    delays = [d for d in (best.delay - 1, best.delay, best.delay + 1) if d in DELAYS]
    fine_variants = [PlantVariant(g, d) for d in delays for g in gains]
    err = _errors(loop, steps, fine_variants, lam, tau, None)
    k = int(np.argmin(err))
    v = fine_variants[k // len(lam)]
    load = FlightLoad(float(lam[k % len(lam)]), float(tau[k % len(lam)]))
    after = math.sqrt(float(err[k]) / n_all)
    if not after < before:
        return Calibration(rms_before=before, rms_after=before, steps=len(steps))
    edges = []
    if v.gain <= GAINS[0] or v.gain >= GAINS[-1]:
        edges.append(f"effectiveness x{v.gain:g}")
    if v.delay == DELAYS[-1]:
        edges.append(f"delay +{v.delay}")
    if abs(load.gain / load.tau) >= LOAD_RATES[-1]:
        edges.append(f"load rate {load.gain / load.tau:+.3g}/rad/s")
    if load.tau <= LOAD_TAUS[0]:
        edges.append(f"load tau {load.tau:.3g} s")
    return Calibration(float(v.gain), int(v.delay), load, before, after, len(steps), tuple(edges))
