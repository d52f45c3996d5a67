import dataclasses

import numpy as np
import pytest

import tuner.de as de
from tests.tuner.plants import roll_plant
from tuner.baselines import PAPER_MANUAL
from tuner.closedloop import ClosedLoop
from tuner.cost import StepObjective
from tuner.de import DESettings, tune
from tuner.errors import TunerError


@pytest.fixture(scope="module")
def objective():
    return StepObjective(ClosedLoop(roll_plant()))


class Spy:
    """Wraps an objective and records the populations it is called with and the costs it returned."""

    def __init__(self, inner):
        self.inner, self.calls, self.costs = inner, [], []

    def __call__(self, gains):
        self.calls.append(np.array(gains))
        out = self.inner(gains)
        self.costs.append(np.array(out, dtype=float))
        return out

    def evaluate(self, gains):
        return self.inner.evaluate(gains)


def test_defaults_are_the_papers_tables_5_and_6():
    s = DESettings()
    assert (s.population, s.generations, s.mutation, s.recombination, s.strategy) == (20, 50, 0.9, 0.95, "rand1bin")
    assert s.bounds.tolist() == [[0.0, 5.0], [0.0, 1.0], [0.0, 1.0]]
    assert s.candidates == 1020


def test_scipy_is_configured_as_the_paper(objective, monkeypatch):
    seen = {}
    real = de.differential_evolution

    def spy(func, bounds, **kwargs):
        seen.update(kwargs, bounds=bounds)
        return real(func, bounds, **kwargs)

    monkeypatch.setattr(de, "differential_evolution", spy)
    tune(objective, DESettings(generations=2))
    assert seen["strategy"] == "rand1bin"
    assert seen["mutation"] == 0.9 and isinstance(seen["mutation"], float)  # constant F, no dither
    assert seen["recombination"] == 0.95
    assert seen["init"].shape == (20, 3)
    assert seen["polish"] is False and seen["vectorized"] is True and seen["updating"] == "deferred"
    assert seen["maxiter"] == 2
    assert ("rng" in seen) or ("seed" in seen)


def test_one_call_per_generation_of_exactly_the_population(objective):
    spy = Spy(objective)
    res = tune(spy, DESettings(generations=6))
    assert [c.shape for c in spy.calls] == [(20, 3)] * 7
    assert res.evaluations == 140 and res.generations == 6
    lo, hi = DESettings().bounds.T
    for c in spy.calls:
        assert (c >= lo).all() and (c <= hi).all()


def test_initial_population_is_a_latin_hypercube_in_the_bounds():
    s = DESettings()
    pop = s.initial_population(np.random.default_rng(7))
    assert pop.shape == (20, 3)
    unit = (pop - s.bounds[:, 0]) / (s.bounds[:, 1] - s.bounds[:, 0])
    for d in range(3):  # one individual per stratum in every dimension
        assert sorted(np.floor(unit[:, d] * 20).astype(int).tolist()) == list(range(20))
    assert np.array_equal(pop, s.initial_population(np.random.default_rng(7)))
    uni = dataclasses.replace(s, init="uniform").initial_population(np.random.default_rng(7))
    assert uni.shape == (20, 3) and (uni >= s.bounds[:, 0]).all() and (uni <= s.bounds[:, 1]).all()


def test_same_seed_same_gains_and_history(objective):
    s = DESettings(generations=8, seed=11)
    a, b = tune(objective, s), tune(objective, s)
    assert a.gains == b.gains and a.cost == b.cost
    assert np.array_equal(a.history.best_cost, b.history.best_cost)
    assert np.array_equal(a.history.best_gains, b.history.best_gains)
    assert np.array_equal(a.history.median_cost, b.history.median_cost)
    c = tune(objective, dataclasses.replace(s, seed=12))
    assert not np.array_equal(a.history.best_gains, c.history.best_gains)


def test_history_is_what_the_objective_saw_and_ends_at_the_result(objective):
    spy = Spy(objective)
    res = tune(spy, DESettings(generations=10))
    h = res.history
    assert len(h.best_cost) == len(spy.costs) == 11 and h.best_gains.shape == (11, 3)
    energies = None
    for g, (pop, costs) in enumerate(zip(spy.calls, spy.costs)):
        # Generation g: the best cost of every candidate evaluated so far, the
        # first candidate that reached it, and the median over the population,
        # where a trial replaces its parent (same index) when it is no worse
        # (deferred updating), the best moved to the first slot after each generation.
        seen = np.concatenate(spy.costs[:g + 1])
        assert h.best_cost[g] == seen.min()
        k = int(np.argmin(seen))
        assert np.array_equal(h.best_gains[g], np.concatenate(spy.calls[:g + 1])[k])
        energies = costs.copy() if energies is None else np.minimum(energies, costs)
        assert h.median_cost[g] == np.median(energies)
        # scipy then moves the best individual to slot 0 (its _promote_lowest_energy)
        best = int(np.argmin(energies))
        energies[[0, best]] = energies[[best, 0]]
    assert h.best_cost[-1] < h.best_cost[0]   # the run improved on the initial population
    assert h.best_cost[-1] == pytest.approx(res.cost, rel=1e-12)
    assert np.array_equal(h.best_gains[-1], res.gains.as_array())
    assert h.generations.tolist() == list(range(11))


def test_progress_is_told_every_generation_and_can_stop_the_run(objective):
    told = []

    def progress(gen, total, best, gains):
        told.append((gen, total, best, tuple(gains)))
        return gen >= 3

    res = tune(objective, DESettings(generations=20), progress=progress)
    assert [t[0] for t in told] == [0, 1, 2, 3]
    assert all(t[1] == 20 for t in told)
    assert res.stopped_early and res.generations == 3
    assert res.evaluations == 20 * 4
    assert "stop" in res.message


def test_full_paper_run_beats_the_manual_gains(objective):
    res = tune(objective)
    assert res.evaluations == 1020 and res.generations == 50 and not res.stopped_early
    manual = objective(PAPER_MANUAL["roll"].as_array()[None, :])[0]
    assert res.cost < manual
    m = res.metrics.as_dict()
    assert m["overshoot_pct"] < 10 and m["rise_time"] < 0.39  # the manual tune's rise time on this plant
    g = res.gains.as_array()
    assert (g >= 0).all() and g[0] <= 5 and g[1] <= 1 and g[2] <= 1


def test_non_finite_costs_are_refused(objective):
    class Bad(Spy):
        def __call__(self, gains):
            out = self.inner(gains)
            out[0] = np.nan
            return out

    with pytest.raises(TunerError, match="non-finite cost"):
        tune(Bad(objective), DESettings(generations=1))


@pytest.mark.parametrize("kwargs, message", [
    (dict(kp_bounds=(5.0, 0.0)), "DE bound kp_bounds = (5.0, 0.0) is inverted"),
    (dict(ki_bounds=(0.5, 0.5)), "DE bound ki_bounds = (0.5, 0.5) is empty"),
    (dict(kd_bounds=(-1.0, 1.0)), "kd_bounds = (-1.0, 1.0) goes below 0"),
    (dict(kd_bounds=(0.0, float("inf"))), "kd_bounds = (0.0, inf) is not finite"),
    (dict(kp_bounds=(1.0,)), "DE bound kp_bounds must be a pair"),
    (dict(population=4), "population must be an integer >= 5"),
    (dict(generations=-1), "generations"),
    (dict(mutation=0.0), "mutation must be a number in (0.0, 2.0]"),
    (dict(mutation=(0.5, 1.0)), "mutation"),
    (dict(recombination=1.5), "recombination"),
    (dict(strategy="rand3bin"), "strategy 'rand3bin'"),
    (dict(init="sobol"), "init 'sobol'"),
    (dict(seed=-1), "seed"),
    (dict(tol=-0.1), "tol"),
])
def test_bad_settings_are_one_line_errors(kwargs, message):
    with pytest.raises(TunerError) as err:
        DESettings(**kwargs)
    assert message in str(err.value) and "\n" not in str(err.value)
