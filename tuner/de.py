"""Differential evolution of PID gains: scipy's solver configured as the paper.

Tables 5-6 of the paper: DE/rand/1 with binomial crossover, 20 individuals,
F = 0.9, CR = 0.95, 50 generations, D = 3 with kp in [0, 5], ki in [0, 1],
kd in [0, 1]. :class:`DESettings` holds exactly that by default and lets
every figure be changed (validated once, one-line errors).

How it maps onto ``scipy.optimize.differential_evolution``:

* ``init`` is an explicit (population, 3) array, a Latin hypercube drawn
  from the seeded Generator and scaled to the bounds, so the population is
  exactly ``population`` individuals (scipy's ``popsize`` is a multiplier);
* ``mutation`` is the constant F (a float: no dither), ``recombination`` CR;
* ``vectorized=True`` (hence ``updating="deferred"``, the original Storn
  and Price scheme): each generation is one call of the vectorised cost on
  the whole trial population; the run is ``population * (generations + 1)``
  candidates (the initial population, then one trial per individual and
  generation);
* ``polish=False``: the result is DE's own; ``tol = atol = 0`` by default so
  it runs all generations, as the paper's fixed iteration count;
* the solver's random stream comes from the same seed (``rng=``, or
  ``seed=`` on scipy < 1.15): same seed, same gains and history.

A ``callback`` records the best cost and individual of every generation
(generation 0 is the initial population) and can stop the run; the optional
``progress`` callable is told each generation (a CLI drives a progress bar
with it; this module imports no UI) and stops the run by returning True.
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np
from scipy.optimize import differential_evolution
from scipy.stats import qmc

from kernel.gains import Gains

from .cost import Evaluation
from .errors import TunerError
from .stepmetrics import StepMetrics

STRATEGIES = ("rand1bin", "rand1exp", "best1bin", "best1exp", "rand2bin", "rand2exp",
              "best2bin", "best2exp", "currenttobest1bin", "currenttobest1exp",
              "randtobest1bin", "randtobest1exp")
INIT_METHODS = ("latinhypercube", "uniform")
# scipy 1.15 renamed seed= to rng= (SPEC 7); pyproject allows scipy >= 1.13.
_RNG_KEYWORD = "rng" if "rng" in inspect.signature(differential_evolution).parameters else "seed"
_QMC_RNG_KEYWORD = "rng" if "rng" in inspect.signature(qmc.LatinHypercube).parameters else "seed"

#: progress(generation, generations, best_cost, best_gains) -> stop?
ProgressFn = Callable[[int, int, float, np.ndarray], "bool | None"]


class Objective(Protocol):
    """A vectorised objective: (S, 3) gains -> (S,) costs, and the details."""

    def __call__(self, gains: np.ndarray) -> np.ndarray: ...

    def evaluate(self, gains: np.ndarray) -> Evaluation: ...


def _bound(name: str, b: object) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in b)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise TunerError(f"DE bound {name} must be a pair (low, high), got {b!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise TunerError(f"DE bound {name} = ({lo}, {hi}) is not finite")
    if lo > hi:
        raise TunerError(f"DE bound {name} = ({lo}, {hi}) is inverted: low > high")
    if lo == hi:
        raise TunerError(f"DE bound {name} = ({lo}, {hi}) is empty: low == high")
    if lo < 0:
        raise TunerError(f"DE bound {name} = ({lo}, {hi}) goes below 0: PID gains are >= 0")
    return lo, hi


@dataclass(frozen=True)
class DESettings:
    """Differential-evolution settings (defaults: the paper's Tables 5-6).

    ``population`` individuals (>= 5), ``generations`` after the initial
    one, ``mutation`` F in (0, 2], ``recombination`` CR in [0, 1],
    ``strategy`` a scipy strategy name, bounds per gain as (low, high),
    ``seed`` for the initial population and the solver, ``init`` how the
    initial population is drawn, ``tol``/``atol`` scipy's convergence
    tolerances (0: run every generation).
    """

    population: int = 20
    generations: int = 50
    mutation: float = 0.9
    recombination: float = 0.95
    strategy: str = "rand1bin"
    kp_bounds: tuple[float, float] = (0.0, 5.0)
    ki_bounds: tuple[float, float] = (0.0, 1.0)
    kd_bounds: tuple[float, float] = (0.0, 1.0)
    seed: int = 0
    init: str = "latinhypercube"
    tol: float = 0.0
    atol: float = 0.0

    def __post_init__(self) -> None:
        s = object.__setattr__
        for name, low in (("population", 5), ("generations", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise TunerError(f"DE {name} must be an integer >= {low}, got {v!r}")
            s(self, name, int(v))
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise TunerError(f"DE seed must be an integer >= 0, got {self.seed!r}")
        s(self, "seed", int(self.seed))
        for name, lo, hi in (("mutation", 0.0, 2.0), ("recombination", 0.0, 1.0)):
            v = getattr(self, name)
            ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
            if not ok or not (lo < v <= hi if name == "mutation" else lo <= v <= hi):
                rng = f"({lo}, {hi}]" if name == "mutation" else f"[{lo}, {hi}]"
                raise TunerError(f"DE {name} must be a number in {rng}, got {v!r}")
            s(self, name, float(v))
        if self.strategy not in STRATEGIES:
            raise TunerError(f"DE strategy {self.strategy!r} is not one of {', '.join(STRATEGIES)}")
        if self.init not in INIT_METHODS:
            raise TunerError(f"DE init {self.init!r} is not one of {', '.join(INIT_METHODS)}")
        for name in ("kp_bounds", "ki_bounds", "kd_bounds"):
            s(self, name, _bound(name, getattr(self, name)))
        for name in ("tol", "atol"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise TunerError(f"DE {name} must be a finite number >= 0, got {v!r}")
            s(self, name, float(v))

    @property
    def bounds(self) -> np.ndarray:
        """(3, 2) array of (low, high) for kp, ki, kd."""
        return np.array([self.kp_bounds, self.ki_bounds, self.kd_bounds])

    @property
    def candidates(self) -> int:
        """Candidates a full run evaluates: population * (generations + 1)."""
        return self.population * (self.generations + 1)

    def initial_population(self, rng: np.random.Generator) -> np.ndarray:
        """(population, 3) initial individuals within the bounds."""
        b = self.bounds
        if self.init == "latinhypercube":
            unit = qmc.LatinHypercube(d=3, **{_QMC_RNG_KEYWORD: rng}).random(self.population)
        else:
            unit = rng.random((self.population, 3))
        return b[:, 0] + unit * (b[:, 1] - b[:, 0])


@dataclass(frozen=True, eq=False)
class DEHistory:
    """Convergence per generation (index 0 = the initial population).

    ``best_cost`` (G+1,) the best cost so far; ``best_gains`` (G+1, 3) its
    individual; ``median_cost`` (G+1,) the population's median cost.
    """

    best_cost: np.ndarray
    best_gains: np.ndarray
    median_cost: np.ndarray

    @property
    def generations(self) -> np.ndarray:
        return np.arange(len(self.best_cost))


@dataclass(frozen=True, eq=False)
class DEResult:
    """Outcome of one DE run: the best gains, their cost and metrics."""

    gains: Gains
    cost: float
    metrics: StepMetrics
    history: DEHistory
    evaluations: int
    generations: int
    stopped_early: bool
    message: str
    settings: DESettings = field(repr=False)


def tune(objective: Objective, settings: DESettings = DESettings(), *,
         progress: ProgressFn | None = None, start: np.ndarray | None = None) -> DEResult:
    """Minimise ``objective`` over the gains with differential evolution.

    ``start``: (k, 3) known designs (the comparison methods' gains) that take
    the place of the first k members of the initial population, clipped to
    the bounds: DE then starts from the best of them and of the Latin
    hypercube, rather than from the hypercube's luck alone.

    ``objective`` maps (S, 3) gains ``[kp, ki, kd]`` to (S,) finite costs
    (e.g. :class:`tuner.cost.StepObjective`). ``progress(generation,
    generations, best_cost, best_gains)`` is called after the initial
    population and after each generation; returning True stops the run
    after the generation in progress (at once, if returned after one).
    """
    seeds = np.random.SeedSequence(settings.seed).spawn(2)
    init = settings.initial_population(np.random.default_rng(seeds[0]))
    if start is not None and len(start):
        known = np.clip(np.asarray(start, dtype=float).reshape(-1, 3), settings.bounds[:, 0], settings.bounds[:, 1])
        known = known[np.isfinite(known).all(axis=1)][: settings.population // 2]
        init[: len(known)] = known
    best_cost: list[float] = []
    best_gains: list[np.ndarray] = []
    median_cost: list[float] = []
    evaluations = 0
    stop = {"asked": False}

    def record(costs: np.ndarray, pop: np.ndarray, generation: int) -> bool:
        i = int(np.argmin(costs))
        if best_cost and best_cost[-1] <= costs[i]:
            best_cost.append(best_cost[-1])
            best_gains.append(best_gains[-1])
        else:
            best_cost.append(float(costs[i]))
            best_gains.append(np.array(pop[i], dtype=float))
        median_cost.append(float(np.median(costs)))
        if progress is not None and progress(generation, settings.generations, best_cost[-1], best_gains[-1]):
            stop["asked"] = True
        return stop["asked"]

    def func(x: np.ndarray) -> np.ndarray:
        nonlocal evaluations
        gains = np.asarray(x, dtype=float).T  # scipy passes (3, S)
        costs = np.asarray(objective(gains), dtype=float).reshape(-1)
        if costs.shape != (gains.shape[0],):
            raise TunerError(f"objective returned {costs.shape} costs for {gains.shape[0]} candidates")
        if not np.isfinite(costs).all():
            raise TunerError("objective returned a non-finite cost; it must rank failures with finite costs")
        if evaluations == 0:
            record(costs, gains, 0)
        evaluations += gains.shape[0]
        return costs

    def callback(intermediate_result) -> bool:
        res = intermediate_result
        return record(np.asarray(res.population_energies), np.asarray(res.population), int(res.nit))

    kwargs = {_RNG_KEYWORD: np.random.default_rng(seeds[1])}
    res = differential_evolution(
        func, settings.bounds, strategy=settings.strategy, maxiter=settings.generations,
        popsize=settings.population, init=init, mutation=settings.mutation,
        recombination=settings.recombination, tol=settings.tol, atol=settings.atol,
        polish=False, vectorized=True, updating="deferred", callback=callback, **kwargs)

    x = np.asarray(res.x, dtype=float)
    best = objective.evaluate(x[None, :])
    return DEResult(
        gains=Gains.of(x),
        cost=float(best.costs[0]),
        metrics=best.metrics.lane(0),
        history=DEHistory(np.array(best_cost), np.array(best_gains), np.array(median_cost)),
        evaluations=evaluations,
        generations=len(best_cost) - 1,
        stopped_early=stop["asked"],
        message=str(res.message),
        settings=settings,
    )
