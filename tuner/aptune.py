"""Differential evolution over the gains ArduPilot exposes, on qpsil's model
of its own loops around the identified plant (the loops of
:mod:`tuner.aploops`, given here as :class:`Plant` s).

What is tuned (model key: ArduPilot's parameter, bounds from its documented
``@Range``, :mod:`tuner.paramranges`):

* **quad**, per axis: the angle P (``Q_A_ANG_*_P``, 3..12), the rate PID's
  P (0.01..0.5), I (0.01..2), D (0..0.05) and FF (0..0.5) (``Q_A_RAT_*``),
  and the angle loop's acceleration limit ``Q_A_ACCEL_*_MAX`` (20000..
  180000 cdeg/s^2; 0, no limit, is left out: the square-root controller is
  part of the structure tuned);
* **fixed wing** (and the transition, which flies the same fixed-wing
  gains with the multicopter rate loop beside them), per axis: the time
  constant (``RLL2SRV_TCONST``/``PTCH2SRV_TCONST``, 0.4..1), the rate
  PID's P (0.08..0.35), I (0.01..0.6), D (0..0.03) and FF (0..3)
  (``RLL_RATE_*``/``PTCH_RATE_*``). ArduPlane has one fixed-wing gain set
  for both: its cost is the sum over the cruise plant and the held
  transition's (at the hover gains just tuned).

The cost of a candidate, per plant (the identified one and its variants,
:data:`VARIANTS`: the control effectiveness x0.8 and x1.25, and in hover
the sideslip's moment x1.5, which the stick doublets identify short of what
a 3 s step builds; the worst counts), of the paper's 0.2 rad step over the
validation horizon:
``J = settling (into COST_BAND, 1.5 %) + W_OVERSHOOT overshoot% + 2 ITAE / (A T) + 2 |steady error| / A
+ 0.5 saturation time``, with an unsettled response counted as
``T + 5 |error at T| / A`` and a diverged or unstable one as ``10 + T``:
the 2 % settling time and the overshoot first (what the comparison with
ArduPilot's own tuners is judged on), the ITAE to rank responses that do
not yet settle (:data:`W_OVERSHOOT`, 0.05 s per point: on hover pitch the
model then predicts no overshoot for the tuned set and 0.31 s of settling;
0.5 s per point gives the same zero overshoot at 0.33 s). The vehicle's own gains are one member of the initial
population, so DE never returns worse than them on the model.

**No worse than the vehicle's own gains** on what the comparison judges
(``qpsil.aptuning.verdict``: ITAE lower, 2 % settling and overshoot no
worse): per plant, the nominal step's settling (the unsettled surrogate
above) beyond the stock gains' costs :data:`W_WORSE_SETTLING` per second
and its overshoot beyond theirs :data:`W_WORSE_OVERSHOOT` per point. Without
it the sum over plants bought a cruise gain with a worse transition (one
fixed-wing gain set flies both): in the shared SITL's run the model itself
predicted transition roll settling 2.03 -> 2.09 s and cruise pitch
overshoot 0 -> 1.19 %, and both flew as "not better". Settling is asked
:data:`SETTLE_MARGIN` (15 %) under the stock gains', a margin for the
model's error and the flights' scatter: with none, transition roll settled
on the model in 1.981 s against stock's 1.982 and flew 1.970 against
1.956; with 5 %, 1.850 against 1.966 on the model and 1.936 against 1.911
flown (the model's error on a slow creep into the band 3-4.5 %, the stock
flight's own settling 1.91-2.07 s over ten flights); with 15 %, 1.761 against
1.960 and 1.759 against 1.946 flown on two collections. The stock gains pay only
that margin, and a candidate that keeps them is always there to fall back on
(DE keeps the vehicle's gains unless it finds a lower cost).

**Overshoot is priced from 99.5 % of the step** (:data:`PEAK_MARGIN`), in
the cost and in the guard: the comparison with QAUTOTUNE judges hover
overshoot against a set that flies none, with no allowance, and a model
response that peaks at the reference flew 0.02-0.03 % over it (hover
pitch, model 0.000 %, two overshoot weights: "not at least as good" by that
hair). With the margin, on two collections: hover pitch 0.00 % and 0.32 s
both times (QAUTOTUNE 0.00 %, 0.36 s). The figures shown stay the plain
overshoot.

Pure numpy and scipy; the population is one vectorised run of the loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from scipy.optimize import differential_evolution
from scipy.stats import qmc

from . import apcopter, apfixedwing
from .de import _QMC_RNG_KEYWORD, _RNG_KEYWORD
from .errors import TunerError
from .paramranges import ARDUPILOT_RANGES
from .stepmetrics import step_metrics

STEP_RAD = 0.2
HORIZON_S = 3.0
#: s of cost per percent of overshoot (module doc).
W_OVERSHOOT = 0.05
#: The settling band the cost prices, a fraction of the step: the 2 % that flights are judged by with a
#: margin for the model's error late in the step (as qpsil's own tuner, tuner.cost.StepTest.settling_band).
#: At 2 % the shared SITL's hover pitch settled on the model at 0.29 s and flew 0.711 s, sitting just
#: under the band's edge.
COST_BAND = 0.015
#: s of cost per second of settling and per point of overshoot beyond the stock gains' (module doc):
#: large against the whole cost of a step (0.3-10 s), so DE trades no judged metric for another plant's.
W_WORSE_SETTLING = 20.0
W_WORSE_OVERSHOOT = 20.0
#: Settling is asked this fraction under the stock gains' (module doc).
SETTLE_MARGIN = 0.15
#: Overshoot is priced from this fraction under the step's level (module doc).
PEAK_MARGIN = 0.005
#: The plants each candidate flies: (control effectiveness, drift coupling) x the identified ones.
VARIANTS = ((1.0, 1.0), (0.8, 1.0), (1.25, 1.0), (1.0, 1.5))
QUAD_KEYS = ("angle_p", "rate_p", "rate_i", "rate_d", "rate_ff", "accel_max")
FW_KEYS = ("tconst", "rate_p", "rate_i", "rate_d", "rate_ff")
ACCEL_BOUNDS = (20000.0, 180000.0)


def bounds(mode: str, axis: str) -> dict[str, tuple[float, float]]:
    """The DE bounds of each tuned key (module doc), from the documented ranges."""
    if mode == "quad":
        names = apcopter.param_names(axis)
        out = {}
        for k in QUAD_KEYS:
            if k == "accel_max":
                out[k] = ACCEL_BOUNDS
            else:
                r = ARDUPILOT_RANGES[names[k]]
                out[k] = (r.lo, r.hi)
        return out
    names = apfixedwing.param_names(axis)
    out = {}
    for k in FW_KEYS:
        r = ARDUPILOT_RANGES[names[k]]
        out[k] = (0.0 if k == "rate_d" else r.lo, r.hi)
    return out


def param_name(mode: str, axis: str, key: str) -> str:
    """ArduPilot's name of a tuned key."""
    return (apcopter.param_names(axis) if mode == "quad" else apfixedwing.param_names(axis))[key]


@dataclass(frozen=True)
class TuneSettings:
    """DE settings (population, generations, F, CR, seed) and the step test."""

    population: int = 30
    generations: int = 60
    mutation: float = 0.7
    recombination: float = 0.9
    seed: int = 0
    amplitude: float = STEP_RAD
    horizon_s: float = HORIZON_S
    variants: tuple[tuple[float, float], ...] = VARIANTS

    def __post_init__(self) -> None:
        if self.population < 5 or self.generations < 0:
            raise TunerError(f"DE needs population >= 5 and generations >= 0, got {self.population}, "
                             f"{self.generations}")
        if not (0 < self.mutation <= 2 and 0 <= self.recombination <= 1):
            raise TunerError(f"DE mutation in (0, 2] and recombination in [0, 1], got {self.mutation}, "
                             f"{self.recombination}")


def priced_overshoot(attitude: np.ndarray, amplitude: float) -> np.ndarray:
    """Overshoot per lane as the cost prices it, % of the step: the peak above
    ``1 - PEAK_MARGIN`` of it (module doc); a lane with NaN counts 200."""
    with np.errstate(invalid="ignore"):
        peak = np.max(attitude / amplitude, axis=-1)
    return np.nan_to_num(100.0 * np.maximum(0.0, peak - (1.0 - PEAK_MARGIN)), nan=200.0, posinf=200.0)


@dataclass(frozen=True, eq=False)
class Scored:
    """A step scored per lane: ``j`` the cost (module doc), ``metrics`` the
    StepMetrics it used (settling into :data:`COST_BAND`), ``settle`` that
    settling, s (an unsettled lane ``T + 5 |error at T| / A``), ``overshoot``
    :func:`priced_overshoot`: the two the guard compares with the stock gains'."""

    j: np.ndarray
    metrics: Any
    settle: np.ndarray
    overshoot: np.ndarray


def score(t: np.ndarray, attitude: np.ndarray, saturated: np.ndarray, diverged: np.ndarray,
          amplitude: float) -> Scored:
    """Every lane's cost and the terms it is made of (module doc)."""
    m = step_metrics(t, attitude, amplitude, saturated=saturated, diverged=diverged, band=COST_BAND)
    T = m.horizon
    err_end = np.abs(amplitude - attitude[:, -1]) / abs(amplitude)
    settle = np.where(np.isfinite(m.settling_time), m.settling_time, T + 5.0 * err_end)
    over = priced_overshoot(attitude, amplitude)
    j = (settle + W_OVERSHOOT * over + 2.0 * m.itae / (abs(amplitude) * T)
         + 2.0 * np.abs(m.steady_state_error) / abs(amplitude) + 0.5 * m.saturation_time)
    bad = m.diverged | m.unstable | ~np.isfinite(j)
    return Scored(np.where(bad, 10.0 + T, j), m, settle, over)


def cost(t: np.ndarray, attitude: np.ndarray, saturated: np.ndarray, diverged: np.ndarray, amplitude: float
         ) -> tuple[np.ndarray, Any]:
    """J per lane (module doc) and the step metrics it used (:func:`score`)."""
    sc = score(t, attitude, saturated, diverged, amplitude)
    return sc.j, sc.metrics


@dataclass(frozen=True)
class Plant:
    """One plant the cost flies: a built loop (:func:`tuner.aploops.build`),
    its weight, and for the transition the multicopter gains beside it."""

    loop: Any
    weight: float = 1.0
    copter: Mapping[str, float] = field(default_factory=dict)
    label: str = ""


@dataclass(frozen=True, eq=False)
class TuneResult:
    mode: str
    axis: str
    keys: tuple[str, ...]
    best: dict[str, float]
    stock: dict[str, float]
    cost: float
    stock_cost: float
    history: np.ndarray
    evaluations: int
    predicted: dict[str, dict[str, Any]]  # plant label -> {"stock": metrics, "tuned": metrics, "t", "stock_y", "tuned_y"}

    def params(self) -> dict[str, float]:
        """ArduPilot's names and the tuned values (rounded as ArduPilot stores
        them: float32); a fixed-wing rate D below its documented 0.001 is 0
        (the term off, as AC_PID reads it)."""
        return {param_name(self.mode, self.axis, k): stored_value(param_name(self.mode, self.axis, k), v)
                for k, v in self.best.items()}


def stored_value(name: str, value: float) -> float:
    """``value`` of ArduPilot parameter ``name`` as the vehicle will hold it:
    float32 (the nearest inside the documented range where the value is),
    and a term whose documented range lets 0 switch it off (a rate D) at 0
    when it is below that range's low end."""
    r = ARDUPILOT_RANGES.get(name)
    if r is not None and r.zero_off and 0.0 <= value < r.lo:
        value = 0.0
    f = np.float32(value)
    if r is not None and r.lo <= value <= r.hi:  # float32 rounding must not leave the range (0.08 -> 0.07999...)
        if float(f) < r.lo:
            f = np.nextafter(f, np.float32(np.inf))
        elif float(f) > r.hi:
            f = np.nextafter(f, np.float32(-np.inf))
    return float(f)


class Objective:
    """The vectorised cost of candidates over ``plants`` (module doc)."""

    def __init__(self, keys: Sequence[str], plants: Sequence[Plant], settings: TuneSettings,
                 reference: np.ndarray | None = None) -> None:
        self.keys, self.plants, self.s = tuple(keys), tuple(plants), settings
        self.n = int(round(settings.horizon_s / plants[0].loop.config.dt))
        #: per plant, the stock gains' nominal (settling s, priced overshoot %): none worse (module doc);
        #: a stock step that diverges bounds nothing (inf)
        self.reference: list[tuple[float, float]] | None = None
        if reference is not None:
            self.reference = []
            for pl in self.plants:
                sc = self._nominal(pl, {k: float(v) for k, v in zip(self.keys, reference)})
                bad = bool(sc.metrics.diverged[0] | sc.metrics.unstable[0])
                self.reference.append((math.inf, math.inf) if bad else (float(sc.settle[0]), float(sc.overshoot[0])))

    def _nominal(self, pl: Plant, values: Mapping[str, float]) -> Scored:
        """One gain set's nominal step on ``pl``, scored."""
        kw: dict[str, Any] = {"copter": dict(pl.copter)} if pl.copter else {}
        r = pl.loop.step(self.s.amplitude, self.s.horizon_s, dict(values), lanes=1, **kw)
        return score(r.t, r.attitude, r.saturated, r.diverged, self.s.amplitude)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """(S, D) candidates -> (S,) costs."""
        S = x.shape[0]
        g = {k: x[:, i] for i, k in enumerate(self.keys)}
        total = np.zeros(S)
        for ip, pl in enumerate(self.plants):
            variants = [v for v in self.s.variants if v[1] == 1.0 or getattr(pl.loop, "drift", None) is not None]
            reps = len(variants)
            gg = {k: np.tile(v, reps) for k, v in g.items()}
            pg = np.repeat(np.asarray([v[0] for v in variants], dtype=float), S)
            kw: dict[str, Any] = {}
            if getattr(pl.loop, "drift", None) is not None:
                kw["drift_gain"] = np.repeat(np.asarray([v[1] for v in variants], dtype=float), S)
            if pl.copter:
                kw["copter"] = {k: np.full(S * reps, v) for k, v in pl.copter.items()}
            r = pl.loop.step(self.s.amplitude, self.s.horizon_s, gg, lanes=S * reps, plant_gain=pg, **kw)
            sc = score(r.t, r.attitude, r.saturated, r.diverged, self.s.amplitude)
            total += pl.weight * sc.j.reshape(reps, S).max(axis=0)
            if self.reference is not None and variants[0] == (1.0, 1.0):
                # the nominal plant's lanes come first (variants keep VARIANTS' order)
                ref_settle, ref_over = self.reference[ip]
                worse = (W_WORSE_SETTLING * np.maximum(0.0, sc.settle[:S] - (1.0 - SETTLE_MARGIN) * ref_settle)
                         + W_WORSE_OVERSHOOT * np.maximum(0.0, sc.overshoot[:S] - ref_over))
                total += pl.weight * np.where(np.isfinite(worse), worse, 0.0)
        return total

    def response(self, values: Mapping[str, float], plant: Plant) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        """The nominal step of one gain set on one plant: t, attitude, metrics."""
        kw: dict[str, Any] = {"copter": dict(plant.copter)} if plant.copter else {}
        r = plant.loop.step(self.s.amplitude, self.s.horizon_s, dict(values), lanes=1, **kw)
        j = score(r.t, r.attitude, r.saturated, r.diverged, self.s.amplitude).j
        # what is shown: the 2 % metrics flights are judged by
        m: dict[str, Any] = step_metrics(r.t, r.attitude, self.s.amplitude, saturated=r.saturated,
                                         diverged=r.diverged).lane(0).as_dict()
        m["cost"] = float(j[0])
        return r.t, r.attitude[0], m


def tune(mode: str, axis: str, plants: Sequence[Plant], stock: Mapping[str, float], settings: TuneSettings = TuneSettings(),
         *, progress: Callable[[int, int, float], None] | None = None) -> TuneResult:
    """DE over the tuned keys of ``mode``/``axis`` (module doc); ``stock``:
    the vehicle's values of those keys (one member of the first population)."""
    b = bounds(mode, axis)
    keys = tuple(b)
    lo = np.array([b[k][0] for k in keys])
    hi = np.array([b[k][1] for k in keys])
    x_stock = np.clip(np.array([float(stock[k]) for k in keys]), lo, hi)
    obj = Objective(keys, plants, settings, reference=x_stock)
    seeds = np.random.SeedSequence(settings.seed).spawn(2)
    unit = qmc.LatinHypercube(d=len(keys), **{_QMC_RNG_KEYWORD: np.random.default_rng(seeds[0])}).random(
        settings.population)
    init = lo + unit * (hi - lo)
    init[0] = x_stock
    history: list[float] = []
    evaluations = [0]

    def func(x: np.ndarray) -> np.ndarray:
        c = obj(np.asarray(x, dtype=float).T)
        evaluations[0] += len(c)
        return c

    def callback(intermediate_result: Any) -> None:
        history.append(float(intermediate_result.fun))
        if progress is not None:
            progress(len(history), settings.generations, history[-1])

    res = differential_evolution(func, list(zip(lo, hi)), strategy="rand1bin", maxiter=settings.generations,
                                 popsize=settings.population, init=init, mutation=settings.mutation,
                                 recombination=settings.recombination, tol=0.0, atol=0.0, polish=False,
                                 vectorized=True, updating="deferred", callback=callback,
                                 **{_RNG_KEYWORD: np.random.default_rng(seeds[1])})
    best = {k: float(v) for k, v in zip(keys, res.x)}
    stock_vals = {k: float(v) for k, v in zip(keys, x_stock)}
    c_best = float(obj(np.asarray(res.x)[None, :])[0])
    c_stock = float(obj(x_stock[None, :])[0])
    if c_stock <= c_best:  # DE found nothing better on the model: keep the vehicle's gains
        best, c_best = dict(stock_vals), c_stock
    predicted = {}
    for pl in plants:
        t, y_s, m_s = obj.response(stock_vals, pl)
        _, y_t, m_t = obj.response(best, pl)
        predicted[pl.label or mode] = {"t": t, "stock_y": y_s, "tuned_y": y_t, "stock": m_s, "tuned": m_t}
    return TuneResult(mode, axis, keys, best, stock_vals, c_best, c_stock, np.array(history), evaluations[0],
                      predicted)


def stock_values(mode: str, axis: str, params: Mapping[str, float]) -> dict[str, float]:
    """The vehicle's values of the tuned keys."""
    base = apcopter.axis_params(axis, params) if mode == "quad" else apfixedwing.axis_params(axis, params)
    return {k: base[k] for k in bounds(mode, axis)}


def copter_rate_gains(params: Mapping[str, float], axis: str, tuned: Mapping[str, float] | None = None
                      ) -> dict[str, float]:
    """The multicopter rate loop's model keys the transition flies: the
    vehicle's, with the tuned hover values over them."""
    base = apcopter.axis_params(axis, params)
    base.update({k: v for k, v in (tuned or {}).items() if k.startswith("rate_")})
    return base


__all__ = ["TuneSettings", "TuneResult", "Plant", "Objective", "tune", "bounds", "param_name", "stock_values",
           "stored_value", "copter_rate_gains", "cost", "QUAD_KEYS", "FW_KEYS", "STEP_RAD", "HORIZON_S"]
