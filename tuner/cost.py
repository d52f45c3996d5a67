"""The tuning cost: one number per candidate from its step responses.

A candidate flies a held attitude step (:class:`StepTest`, 0.2 rad for
4 s, the window validation flies) on every plant of a set
(:class:`Robustness`): the identified model (corrected by its held step
when there is one, :mod:`tuner.stepfit`), the two corners of its
uncertainty (more effective and one control period late; less effective),
and the model under a slow load in each direction. The cost prices what an
engineer reads off a step, on the worst plant of the set::

    J = w_os  * overshoot [%] + w_ex * overshoot past 2 % [%]   (worst of the set and the loads)
      + w_tr  * 10-90 % rise time [s] + w_rx * rise past 0.5 s [s]   (the model)
      + w_ts  * 2 % settling time [s]       (worst of the set)
      + w_sse * |steady error| / |A| [%]    (worst of the set and the loads, the last second)
      + w_u * int u^2 dt + w_du * sum |du| + w_sat * time saturated   (the model)

The weights, and why each, are written once: docs/tuning.md ("The cost").
:func:`cost_terms` gives each term's share, so ``qpsil tune`` can say which
term decides.

Stability margins (:mod:`tuner.margins`) are a constraint: a candidate that
falls short of the :class:`tuner.margins.MarginSpec` on any plant of the set
ranks below every one that keeps it, by how far short it is. Failures have
finite costs that rank below everything stable: with ``J_cap`` the largest
cost of a stable candidate (every term capped, :data:`CAPS`),

* stable, margins kept:            ``J <= J_cap``;
* stable, margins short by s (0-1): ``J_cap (1 + 0.9 s) + 0.1 J`` in [J_cap, 2 J_cap];
* unstable (the linearised loop, or the step: growing or a limit cycle):
  ``2 J_cap + J``, in [2 J_cap, 3 J_cap];
* diverged on any plant: ``3 J_cap + J_cap (1 - t_div / T)``, in
  [3 J_cap, 4 J_cap] (a lane that diverges later ranks better).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from kernel.gains import Gains
from tuner.closedloop import ClosedLoop, PlantSet, PlantVariant, Trajectory

from .errors import TunerError
from .margins import LoopMargins, Margins, MarginSpec
from .stepmetrics import SETTLING_BAND, StepMetrics, step_metrics

#: Upper caps of the cost terms: times as multiples of the horizon T,
#: percentages absolute, ITAE / |A| of T^2, effort of T, variation absolute.
CAPS = {
    "overshoot": 1000.0,        # %
    "overshoot_excess": 1000.0,  # % past the limit
    "rise_time": 1.0,           # x T
    "rise_excess": 1.0,         # x T past the limit
    "peak_time": 1.0,           # x T
    "settling_time": 2.0,       # x T (never settled: T and more, see cost_terms)
    "steady_state_error": 1000.0,  # % of A
    "itae": 10.0,               # x T^2 (ITAE / |A|)
    "effort": 100.0,            # x T (normalised^2 s)
    "variation": 1.0e4,         # normalised
    "saturation": 1.0,          # x T
}
_SCALE_T = {"rise_time": 1, "rise_excess": 1, "peak_time": 1, "settling_time": 1, "itae": 2, "effort": 1, "saturation": 1}


#: Fields of CostWeights that are limits of a term, not weights.
_LIMITS = ("overshoot_limit", "rise_limit")


@dataclass(frozen=True)
class CostWeights:
    """Weights of the default cost. Units: per %, per s, per s^2 (ITAE),
    per normalised^2 s (effort), per unit (variation); ``overshoot_excess``
    is per % of overshoot past ``overshoot_limit`` (%), on top of
    ``overshoot``; ``rise_excess`` per s of rise time past ``rise_limit``
    (s), on top of ``rise_time``. Why each value: docs/tuning.md, "The
    cost"."""

    overshoot: float = 0.1
    overshoot_excess: float = 1.0
    overshoot_limit: float = 2.0
    rise_time: float = 1.0
    rise_excess: float = 10.0
    rise_limit: float = 0.5
    settling_time: float = 1.0
    steady_state_error: float = 0.1
    peak_time: float = 0.0
    itae: float = 0.0
    effort: float = 0.05
    variation: float = 0.01
    saturation: float = 0.5

    def __post_init__(self) -> None:
        total = 0.0
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise TunerError(f"cost weight {f.name} must be a finite number >= 0, got {v!r}")
            object.__setattr__(self, f.name, float(v))
            total += float(v) if f.name not in _LIMITS else 0.0
        if total == 0.0:
            raise TunerError("cost weights are all zero: the cost would not rank anything")

    def __str__(self) -> str:
        return ", ".join(f"{f.name}={getattr(self, f.name):g}" for f in fields(self) if getattr(self, f.name))

    def terms(self) -> tuple[str, ...]:
        """The names of the cost's terms (the weights, without the limit)."""
        return tuple(f.name for f in fields(self) if f.name not in _LIMITS)


@dataclass(frozen=True)
class StepTest:
    """The test a candidate is scored on: a step of ``amplitude`` rad held
    for ``duration`` s; steady error over the last ``tail`` of it; the
    settling time the cost prices is into ``settling_band`` of the step
    (1.5 %: the 2 % that flights are judged by, with a margin for the
    model's error late in the hold, docs/tuning.md). The metrics shown of a
    prediction are always the 2 % ones."""

    amplitude: float = 0.2
    duration: float = 4.0
    tail: float = 0.25
    settling_band: float = 0.015

    def __post_init__(self) -> None:
        for name in ("amplitude", "duration", "tail", "settling_band"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise TunerError(f"step test {name} must be a finite number, got {v!r}")
        if self.amplitude == 0:
            raise TunerError("step test amplitude must be non-zero (rad)")
        if self.duration <= 0:
            raise TunerError(f"step test duration must be > 0 s, got {self.duration!r}")
        if not 0 < self.tail <= 1:
            raise TunerError(f"step test tail must be a fraction in (0, 1], got {self.tail!r}")
        if not 0 < self.settling_band <= SETTLING_BAND:
            raise TunerError(f"step test settling_band must be a fraction in (0, {SETTLING_BAND:g}], "
                             f"got {self.settling_band!r}")


@dataclass(frozen=True)
class Robustness:
    """The plants a candidate is scored on besides the model (docs/tuning.md).

    ``gain``: control effectiveness varies by x(1 +- gain); ``delay``:
    extra control periods of delay on the more effective corner; ``load``:
    a load on the plant input, normalised command per rad of step, building
    up as ``1 - exp(-t / load_tau)`` (s), flown once in each direction.
    Zero switches each one off.
    """

    gain: float = 0.2
    delay: int = 1
    load: float = 0.1
    load_tau: float = 0.5

    def __post_init__(self) -> None:
        for name, hi in (("gain", 0.9), ("load", 10.0), ("load_tau", 60.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not 0 <= v <= hi:
                raise TunerError(f"robustness {name} must be a number in [0, {hi:g}], got {v!r}")
            object.__setattr__(self, name, float(v))
        d = self.delay
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or not 0 <= d <= 10:
            raise TunerError(f"robustness delay must be a whole number of control periods 0..10, got {d!r}")
        object.__setattr__(self, "delay", int(d))
        if self.load > 0 and self.load_tau <= 0:
            raise TunerError("robustness load_tau must be > 0 s when there is a load")

    def plants(self) -> tuple[PlantVariant, ...]:
        """The plant set, nominal first, then the corners of the uncertainty
        box: the fastest plant (more effective and delayed: the least phase
        margin) and the slowest (less effective, no extra delay)."""
        out = [PlantVariant()]
        if self.gain or self.delay:
            out.append(PlantVariant(1.0 + self.gain, self.delay))
        if self.gain:
            out.append(PlantVariant(1.0 - self.gain))
        return tuple(out)

    def load_signs(self) -> tuple[float, ...]:
        """The load's directions: with the step, and against it."""
        return (1.0, -1.0) if self.load else ()

    def __str__(self) -> str:
        parts = []
        if self.gain:
            parts.append(f"effectiveness x(1 +- {self.gain:g})")
        if self.delay:
            parts.append(f"+{self.delay} control period{'s' if self.delay > 1 else ''}")
        if self.load:
            parts.append(f"load +-{self.load:g}/rad of step, tau {self.load_tau:g} s")
        return ", ".join(parts) or "nominal model only"


#: Robustness off: the model alone, one lane per candidate.
NOMINAL = Robustness(gain=0.0, delay=0, load=0.0)


def cost_cap(weights: CostWeights, horizon: float) -> float:
    """J_cap: the largest cost a stable candidate can get over ``horizon`` s."""
    T = float(horizon)
    return sum(getattr(weights, k) * cap * T ** _SCALE_T.get(k, 0) for k, cap in CAPS.items())


def cost_terms(metrics: StepMetrics, weights: CostWeights = CostWeights(),
               band: float = SETTLING_BAND, settling_error: np.ndarray | None = None,
               model_overshoot: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Each weighted, capped term of the cost per lane (terms with weight 0
    left out). A response that never settles into ``band`` costs the horizon
    T and T more per band-width its steady error (``settling_error``, rad:
    that of the plants settling is scored on; default the metrics') lies
    outside the band (up to 2 T), so that DE is led back into the band
    rather than left on a plateau. The overshoot past the limit is the
    model's own (``model_overshoot``, %; default the metrics'): the limit is
    what the step flown on that plant must keep, the worst plant's
    overshoot is priced by ``overshoot``."""
    T = metrics.horizon
    A = abs(metrics.amplitude)
    err = metrics.steady_state_error if settling_error is None else settling_error
    with np.errstate(invalid="ignore"):
        outside = np.clip((np.abs(np.asarray(err, dtype=float)) / A - band) / band, 0.0, 1.0)
        settling = np.where(np.isinf(metrics.settling_time), T * (1.0 + np.nan_to_num(outside, nan=1.0)),
                            metrics.settling_time)
    raw = {"overshoot": metrics.overshoot_pct, "rise_time": metrics.rise_time, "peak_time": metrics.peak_time,
           "settling_time": settling,
           "steady_state_error": 100.0 * np.abs(metrics.steady_state_error) / A,
           "itae": metrics.itae / A, "effort": metrics.effort, "variation": metrics.variation,
           "saturation": metrics.saturation_time}
    own = metrics.overshoot_pct if model_overshoot is None else model_overshoot
    raw["overshoot_excess"] = np.maximum(np.asarray(own, dtype=float) - weights.overshoot_limit, 0.0)
    with np.errstate(invalid="ignore"):  # never risen: inf, capped at the horizon below
        raw["rise_excess"] = np.maximum(np.asarray(metrics.rise_time, dtype=float) - weights.rise_limit, 0.0)
    out = {}
    with np.errstate(invalid="ignore"):
        for name, x in raw.items():
            w = getattr(weights, name)
            if w:
                x = np.nan_to_num(np.asarray(x, dtype=float), nan=0.0, posinf=np.inf)
                out[name] = w * np.minimum(x, CAPS[name] * T ** _SCALE_T.get(name, 0))
    return out


def step_cost(metrics: StepMetrics, weights: CostWeights = CostWeights(),
              divergence_time: np.ndarray | None = None, *, shortfall: np.ndarray | None = None,
              band: float = SETTLING_BAND, settling_error: np.ndarray | None = None,
              model_overshoot: np.ndarray | None = None) -> np.ndarray:
    """Cost of each lane (shape of the metrics' lanes), finite; see the module doc.

    ``metrics`` are those to score (the objective puts the plant set's worst
    there); ``shortfall`` (lanes' shape, a fraction: :meth:`tuner.margins.Margins.shortfall`)
    how far short of the margins each lane falls, >= 1 when not stable;
    ``divergence_time`` (s, ``inf`` = not diverged) ranks diverged lanes by
    how long they lasted; without it every diverged lane costs 4 J_cap.
    """
    T = metrics.horizon
    terms = cost_terms(metrics, weights, band, settling_error, model_overshoot)
    j = sum(terms.values()) if terms else np.zeros(np.shape(metrics.overshoot_pct))
    cap = cost_cap(weights, T)
    j = np.where(np.isfinite(j), j, cap)
    unstable = np.asarray(metrics.unstable, dtype=bool)
    if shortfall is not None:
        s = np.asarray(shortfall, dtype=float)
        unstable = unstable | (s >= 1.0)
        j = np.where((s > 0.0) & (s < 1.0), cap * (1.0 + 0.9 * np.clip(s, 0.0, 1.0)) + 0.1 * j, j)
    j = np.where(unstable, 2.0 * cap + j, j)
    if divergence_time is None:
        lasted = np.zeros(np.shape(j))
    else:
        td = np.broadcast_to(np.asarray(divergence_time, dtype=float), np.shape(j))
        lasted = np.clip(np.where(np.isfinite(td), td, 0.0) / T, 0.0, 1.0)
    return np.where(metrics.diverged, 3.0 * cap + cap * (1.0 - lasted), j)


@dataclass(frozen=True, eq=False)
class Evaluation:
    """S candidates scored: ``costs`` (S,); ``metrics`` the model's own
    (nominal plant, no extra load); ``scored`` the metrics the cost priced
    (worst of the set where the module doc says so); ``terms`` each
    weighted term (S,); the model's ``trajectory``; ``margins`` on the
    model, with every plant's stability (None when the margin constraint is off) and their
    ``shortfall`` (S,)."""

    gains: np.ndarray
    costs: np.ndarray
    metrics: StepMetrics
    scored: StepMetrics
    terms: dict[str, np.ndarray]
    trajectory: Trajectory
    margins: Margins | None
    shortfall: np.ndarray

    @property
    def worst_overshoot(self) -> np.ndarray:
        return self.scored.overshoot_pct

    def decides(self, i: int = 0) -> str:
        """The term with the largest share of lane ``i``'s cost."""
        return max(self.terms, key=lambda k: float(self.terms[k][i])) if self.terms else ""


class StepObjective:
    """Vectorised tuning objective: (S, 3) gains -> (S,) costs.

    Flies :class:`StepTest` on the tuned axis of ``loop`` for every lane at
    once, on the plants and loads of ``robustness`` (one block of S lanes
    each, in one closed-loop run: :class:`tuner.closedloop.PlantSet`), and
    scores it with :func:`step_cost`; ``margin`` (None: off) is the
    constraint of the module doc, on the same plant set linearised.
    """

    def __init__(self, loop: ClosedLoop, test: StepTest = StepTest(),
                 weights: CostWeights = CostWeights(), robustness: Robustness = Robustness(),
                 margin: MarginSpec | None = None) -> None:
        if not isinstance(loop, ClosedLoop):
            raise TunerError(f"StepObjective needs a ClosedLoop, got {type(loop).__name__}")
        if not isinstance(robustness, Robustness):
            raise TunerError(f"StepObjective robustness must be a Robustness, got {type(robustness).__name__}")
        self.loop, self.test, self.weights, self.robustness, self.margin = loop, test, weights, robustness, margin
        self.plants = robustness.plants()
        self.signs = robustness.load_signs()
        blocks = self.plants + (PlantVariant(),) * len(self.signs)
        self.blocks = len(blocks)
        self._loop = loop if self.blocks == 1 else loop.around(_plant_set(loop.model, blocks))
        self._axis = loop.loop_names.index(loop.tuned)
        sp = np.zeros((loop._periods(test.duration), len(loop.loop_names)))
        sp[:, self._axis] = test.amplitude
        self._setpoint = sp
        t = np.arange(len(sp)) * loop.dt
        self._load = (math.copysign(robustness.load * abs(test.amplitude), test.amplitude)
                      * (1.0 - np.exp(-t / robustness.load_tau))) if robustness.load else None
        self._injection: dict[int, np.ndarray] = {}
        self._margins = None if margin is None else LoopMargins(loop, self.plants)

    def _load_injection(self, S: int) -> np.ndarray | None:
        """(N, blocks * S, L) injection: the loads on the last blocks' tuned loop."""
        if self._load is None:
            return None
        inj = self._injection.get(S)
        if inj is None:
            inj = np.zeros((len(self._setpoint), self.blocks * S, len(self.loop.loop_names)))
            first = len(self.plants)
            for i, sign in enumerate(self.signs):
                inj[:, (first + i) * S:(first + i + 1) * S, self._axis] = sign * self._load[:, None]
            inj.setflags(write=False)
            self._injection[S] = inj
        return inj

    def evaluate(self, gains: np.ndarray | Gains) -> Evaluation:
        """Costs with the metrics, terms and trajectories behind them."""
        g = self.loop.full_gains(gains)
        S, B = g.shape[0], self.blocks
        axis = self.loop.tuned
        if B == 1:
            tr = self.loop.step(g[:, self._axis, :], self.test.amplitude, self.test.duration)
        else:
            tr = self._loop.simulate(np.tile(g, (B, 1, 1)), self._setpoint, injection=self._load_injection(S))
        m = step_metrics(tr.t, tr.output(axis), self.test.amplitude, u=tr.command(axis),
                         saturated=tr.saturation(axis), diverged=tr.diverged, tail=self.test.tail,
                         band=self.test.settling_band)

        def blocks(a: np.ndarray) -> np.ndarray:
            return np.asarray(a).reshape(B, S)

        nominal = StepMetrics(**{f.name: (getattr(m, f.name) if f.name in ("amplitude", "horizon")
                                          else blocks(getattr(m, f.name))[0]) for f in fields(m)})
        if self.test.settling_band != SETTLING_BAND:  # the model's own metrics: the 2 % of flights
            y0 = tr.output(axis)[:S]
            nominal = replace(nominal, settling_time=np.where(
                nominal.diverged, np.inf, step_metrics(tr.t, y0, self.test.amplitude).settling_time))
        sse = blocks(m.steady_state_error)
        worst_sse = np.take_along_axis(sse, np.argmax(np.abs(sse), axis=0)[None, :], axis=0)[0]
        P = len(self.plants)
        scored = replace(nominal, overshoot_pct=blocks(m.overshoot_pct).max(axis=0),
                         settling_time=blocks(m.settling_time)[:P].max(axis=0), steady_state_error=worst_sse,
                         unstable=blocks(m.unstable).any(axis=0), diverged=blocks(m.diverged).any(axis=0))
        margins = None
        shortfall = np.zeros(S)
        if self._margins is not None:
            margins = self._margins(g[:, self._axis, :])
            shortfall = margins.shortfall(self.margin)
            margins = margins.nominal()
        band = self.test.settling_band
        plant_sse = np.abs(sse[:P]).max(axis=0)
        costs = step_cost(scored, self.weights, blocks(tr.divergence_time).min(axis=0),
                          shortfall=shortfall if self._margins is not None else None, band=band,
                          settling_error=plant_sse, model_overshoot=nominal.overshoot_pct)
        traj = tr if B == 1 else tr.lanes_of(slice(0, S))
        return Evaluation(g[:, self._axis, :], costs, nominal, scored,
                          cost_terms(scored, self.weights, band, plant_sse, nominal.overshoot_pct), traj, margins,
                          shortfall)

    def __call__(self, gains: np.ndarray) -> np.ndarray:
        """(S, 3) gains -> (S,) costs."""
        return self.evaluate(gains).costs


def _plant_set(model: object, variants: tuple[PlantVariant, ...]) -> PlantSet:
    """``variants`` of ``model``; of a one-variant PlantSet (a model
    corrected by its held step), the variants composed with its own."""
    if isinstance(model, PlantSet) and len(model.variants) == 1:
        base = model.variants[0]
        return PlantSet(model.model, [PlantVariant(base.gain * v.gain, base.delay + v.delay) for v in variants])
    return PlantSet(model, variants)  # type: ignore[arg-type]
