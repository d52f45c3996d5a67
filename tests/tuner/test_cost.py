import dataclasses

import numpy as np
import pytest

from tests.tuner.plants import lagged_plant, roll_plant
from tuner.closedloop import ClosedLoop, PidOptions
from tuner.cost import (
    CAPS,
    NOMINAL,
    CostWeights,
    Robustness,
    StepObjective,
    StepTest,
    cost_cap,
    cost_terms,
    step_cost,
)
from tuner.errors import TunerError
from tuner.margins import MarginSpec
from tuner.stepmetrics import StepMetrics

T = 4.0


def metrics(n=1, **overrides):
    """Metrics of n lanes of a decent response, with some fields overridden."""
    base = dict(overshoot_pct=2.0, rise_time=0.2, peak_time=0.45, settling_time=0.6, steady_state_error=0.001,
                itae=0.004, effort=0.05, variation=1.0, saturation_time=0.0, unstable=False, diverged=False)
    base.update(overrides)
    arrays = {k: np.broadcast_to(np.asarray(v), (n,)).copy() for k, v in base.items()}
    return StepMetrics(amplitude=0.2, horizon=T, **arrays)


def worst_stable(n=1):
    return metrics(n, overshoot_pct=np.inf, rise_time=np.inf, peak_time=np.inf, settling_time=np.inf,
                   steady_state_error=-1e9, itae=1e9, effort=1e9, variation=1e9, saturation_time=T)


def test_default_cost_of_a_good_response_is_order_one():
    j = step_cost(metrics())
    assert 0.3 < j[0] < 1.5


def test_each_term_moves_the_cost_the_documented_way():
    w = CostWeights()
    base = step_cost(metrics())[0]
    # overshoot: w_os per %, and w_ex more per % past the 2 % limit
    assert step_cost(metrics(overshoot_pct=1.0))[0] - base == pytest.approx(-1 * w.overshoot)
    assert step_cost(metrics(overshoot_pct=12.0))[0] - base == pytest.approx(10 * w.overshoot + 10 * w.overshoot_excess)
    assert step_cost(metrics(rise_time=0.3))[0] - base == pytest.approx(0.1 * w.rise_time)
    # rise: w_rx more per s past the 0.5 s limit (the attitude loop is the inner loop of the outer ones)
    assert step_cost(metrics(rise_time=0.8))[0] - base == pytest.approx(0.6 * w.rise_time + 0.3 * w.rise_excess)
    assert step_cost(metrics(settling_time=0.9))[0] - base == pytest.approx(0.3 * w.settling_time)
    assert step_cost(metrics(steady_state_error=-0.01))[0] - base == pytest.approx(4.5 * w.steady_state_error)
    assert step_cost(metrics(variation=51.0))[0] - base == pytest.approx(50 * w.variation)
    # never rising or settling counts the horizon
    assert step_cost(metrics(rise_time=np.inf))[0] - base == pytest.approx(
        (T - 0.2) * w.rise_time + T * w.rise_excess)
    assert step_cost(metrics(settling_time=np.inf))[0] - base == pytest.approx((T - 0.6) * w.settling_time)
    # peak time and ITAE weigh nothing by default (the engineer's four terms and the regularisers)
    assert step_cost(metrics(peak_time=2.0, itae=1.0))[0] == pytest.approx(base)


def test_the_terms_add_up_to_the_cost_and_name_the_largest():
    m = metrics(2, settling_time=np.array([0.6, 3.0]))
    terms = cost_terms(m)
    assert set(terms) == {t for t in CostWeights().terms() if getattr(CostWeights(), t)}
    np.testing.assert_allclose(sum(terms.values()), step_cost(m))
    assert max(terms, key=lambda k: terms[k][1]) == "settling_time"


def test_a_chattering_controller_costs_more_than_a_smooth_one():
    smooth = step_cost(metrics(variation=1.0, saturation_time=0.0, effort=0.05))
    bang_bang = step_cost(metrics(rise_time=0.1, variation=400.0, saturation_time=2.5, effort=2.9))
    assert bang_bang[0] > 5 * smooth[0]


def test_stable_costs_are_bounded_and_failures_rank_below_them():
    w = CostWeights()
    cap = cost_cap(w, T)
    worst = step_cost(worst_stable())[0]
    assert worst == pytest.approx(cap)
    good = step_cost(metrics())[0]
    short = step_cost(metrics(), shortfall=np.array([0.3]))[0]
    shorter = step_cost(metrics(), shortfall=np.array([0.6]))[0]
    short_worst = step_cost(worst_stable(), shortfall=np.array([0.999]))[0]
    linear_unstable = step_cost(metrics(), shortfall=np.array([1.2]))[0]
    unstable = step_cost(metrics(unstable=True))[0]
    unstable_worst = step_cost(dataclasses.replace(worst_stable(), unstable=np.array([True])))[0]
    late = step_cost(metrics(diverged=True), divergence_time=np.array([3.9]))[0]
    early = step_cost(metrics(diverged=True), divergence_time=np.array([0.1]))[0]
    unknown = step_cost(metrics(diverged=True))[0]
    assert good < worst <= short < shorter < short_worst <= 2 * cap
    assert unstable == pytest.approx(linear_unstable)
    assert 2 * cap <= unstable < unstable_worst <= 3 * cap
    assert 3 * cap <= late < early <= unknown == 4 * cap
    assert step_cost(metrics(), shortfall=np.array([0.0]))[0] == pytest.approx(good)
    for j in (worst, short, unstable, unstable_worst, late, early, unknown):
        assert np.isfinite(j)


def test_nan_command_metrics_do_not_make_the_cost_nan():
    j = step_cost(metrics(effort=np.nan, variation=np.nan))
    assert np.isfinite(j).all()


def test_cost_is_vectorised():
    m = metrics(3, overshoot_pct=np.array([0.0, 5.0, 10.0]))
    j = step_cost(m)
    assert j.shape == (3,) and np.all(np.diff(j) > 0)


def test_cap_table_matches_the_weights():
    assert set(CAPS) == set(CostWeights().terms())


@pytest.mark.parametrize("kwargs, message", [
    (dict(overshoot=-1.0), "overshoot must be a finite number >= 0"),
    (dict(itae=np.nan), "itae"),
    (dict(effort=True), "effort"),
    (dict(overshoot=0, overshoot_excess=0, rise_time=0, rise_excess=0, peak_time=0, settling_time=0, steady_state_error=0,
          itae=0, effort=0, variation=0, saturation=0), "all zero"),
])
def test_weights_are_validated(kwargs, message):
    with pytest.raises(TunerError, match=message):
        CostWeights(**kwargs)


@pytest.mark.parametrize("kwargs, message", [
    (dict(amplitude=0.0), "non-zero"),
    (dict(duration=-1.0), "duration"),
    (dict(tail=1.5), "tail"),
    (dict(amplitude=float("nan")), "finite"),
])
def test_step_test_is_validated(kwargs, message):
    with pytest.raises(TunerError, match=message):
        StepTest(**kwargs)


def test_objective_on_a_closed_loop():
    obj = StepObjective(ClosedLoop(roll_plant()))
    g = np.array([[1.5, 0.08, 0.0], [4.9, 0.0, 0.37], [0.0, 0.0, 0.0], [2.39, 0.32, 0.34]])
    j = obj(g)
    assert j.shape == (4,) and np.isfinite(j).all()
    for i in range(4):
        assert obj(g[i:i + 1])[0] == pytest.approx(j[i], rel=1e-12)
    assert j[1] < j[0] < j[2]  # a well-damped fast loop beats the manual tune beats no control
    ev = obj.evaluate(g)
    assert ev.trajectory.y.shape == (4, 400, 1)
    assert ev.metrics.overshoot_pct.shape == (4,)


def test_unstable_and_diverging_candidates_rank_below_stable_ones_in_closed_loop():
    plant = lagged_plant(8.0, 40.0, 0.15)  # ultimate gain near 2.7
    stable = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [1.0, 0.05, 0.05], [2.0, 1.0, 0.0]])
    bad = np.array([[3.5, 0.0, 0.0], [5.0, 1.0, 0.0]])
    # the model alone: kp = 0 has no load to drift under, kp = 2 no extra delay to lose its margin to
    limited = StepObjective(ClosedLoop(plant), StepTest(duration=5.0), robustness=NOMINAL)  # limit cycles
    ev = limited.evaluate(np.vstack([stable, bad]))
    assert ev.metrics.unstable[4:].all() and not ev.metrics.diverged.any()
    assert ev.costs[4:].min() > ev.costs[:4].max()
    wide = StepObjective(ClosedLoop(plant, pid=PidOptions(out_min=-50, out_max=50)), StepTest(duration=5.0),
                         robustness=NOMINAL)
    ev = wide.evaluate(np.vstack([stable, bad]))
    assert ev.metrics.diverged[5] and ev.metrics.unstable[4]  # kp = 3.5 grows slowly: not out yet
    assert ev.costs[4:].min() > ev.costs[:4].max()
    assert np.isfinite(ev.costs).all()


def test_objective_needs_a_closed_loop():
    with pytest.raises(TunerError, match="needs a ClosedLoop"):
        StepObjective(roll_plant())


# -- robustness ------------------------------------------------------------------


def test_the_plant_set_is_the_model_and_its_neighbours():
    assert [(v.gain, v.delay) for v in Robustness().plants()] == [(1.0, 0), (1.2, 1), (0.8, 0)]
    assert [(v.gain, v.delay) for v in Robustness(gain=0.1, delay=0).plants()] == [(1.0, 0), (1.1, 0), (0.9, 0)]
    assert [(v.gain, v.delay) for v in Robustness(gain=0.0, delay=2).plants()] == [(1.0, 0), (1.0, 2)]
    assert [(v.gain, v.delay) for v in NOMINAL.plants()] == [(1.0, 0)]
    assert str(NOMINAL) == "nominal model only"
    assert Robustness().load_signs() == (1.0, -1.0) and NOMINAL.load_signs() == ()


@pytest.mark.parametrize("kwargs, message", [
    (dict(gain=1.5), "gain"), (dict(gain=-0.1), "gain"), (dict(delay=-1), "delay"), (dict(delay=1.5), "delay"),
    (dict(load=float("nan")), "load"), (dict(load=0.5, load_tau=0.0), "load_tau"),
])
def test_robustness_is_validated(kwargs, message):
    with pytest.raises(TunerError, match=message):
        Robustness(**kwargs)


def test_the_nominal_block_of_a_robust_objective_is_the_plain_step():
    loop = ClosedLoop(roll_plant())
    g = np.array([[1.5, 0.08, 0.0], [4.9, 0.0, 0.37], [2.39, 0.32, 0.34]])
    robust = StepObjective(loop).evaluate(g)
    plain = StepObjective(loop, robustness=NOMINAL).evaluate(g)
    np.testing.assert_allclose(robust.trajectory.y, plain.trajectory.y, rtol=0, atol=1e-12)
    np.testing.assert_allclose(robust.metrics.overshoot_pct, plain.metrics.overshoot_pct, atol=1e-9)
    np.testing.assert_allclose(plain.scored.overshoot_pct, plain.metrics.overshoot_pct, atol=1e-12)
    assert (robust.scored.overshoot_pct >= robust.metrics.overshoot_pct).all()
    assert (np.abs(robust.scored.steady_state_error) >= np.abs(robust.metrics.steady_state_error)).all()
    assert (robust.costs > plain.costs).all()  # worse plants and loads only add


def test_worst_overshoot_is_that_of_the_worst_plant():
    loop = ClosedLoop(lagged_plant())
    g = np.array([[4.0, 0.0, 0.2]])
    ev = StepObjective(loop, StepTest(duration=3.0), robustness=Robustness(gain=0.2, delay=1, load=0.0)).evaluate(g)
    alone = []
    for gain, delay in ((1.0, 0), (1.2, 1), (0.8, 0)):
        shifted = ClosedLoop(delayed(scaled(lagged_plant(), gain), delay))
        alone.append(float(StepObjective(shifted, StepTest(duration=3.0), robustness=NOMINAL)
                           .evaluate(g).metrics.overshoot_pct[0]))
    assert ev.worst_overshoot[0] == pytest.approx(max(alone), abs=1e-9)
    assert max(alone) > alone[0] + 1.0  # the delay matters for this loop


def test_a_loop_that_only_the_delay_destabilises_ranks_below_robust_ones():
    plant = lagged_plant(8.0, 40.0, 0.15)  # ultimate gain near 2.7
    g = np.array([[1.0, 0.05, 0.05], [2.5, 0.0, 0.0]])
    nominal = StepObjective(ClosedLoop(plant), robustness=NOMINAL).evaluate(g)
    robust = StepObjective(ClosedLoop(plant), robustness=Robustness(delay=3, load=0.0)).evaluate(g)
    assert not nominal.metrics.unstable.any() and not nominal.metrics.diverged.any()
    assert robust.costs[1] > cost_cap(CostWeights(), T) > robust.costs[0]


def test_the_loads_fly_both_ways_and_the_worst_is_scored():
    loop = ClosedLoop(roll_plant())
    g = np.array([[2.0, 0.0, 0.3]])
    rb = Robustness(gain=0.0, delay=0, load=0.5)
    up = StepObjective(loop, StepTest(amplitude=0.2), robustness=rb).evaluate(g)
    down = StepObjective(loop, StepTest(amplitude=-0.2), robustness=rb).evaluate(g)
    # a P-D loop on an integrating plant holds a load of 0.1 at 0.1 / kp = 0.05 rad = 25 % of the step,
    # past the reference one way and short of it the other: both are scored
    assert up.scored.overshoot_pct[0] == pytest.approx(25.0, abs=2.0)
    assert abs(up.scored.steady_state_error[0]) / 0.2 == pytest.approx(0.25, abs=0.02)
    assert down.scored.overshoot_pct[0] == pytest.approx(up.scored.overshoot_pct[0], rel=1e-9)
    # the integrator trims the load out by the end of the window
    pi = StepObjective(loop, StepTest(amplitude=0.2), robustness=rb).evaluate(np.array([[2.0, 2.0, 0.3]]))
    assert abs(pi.scored.steady_state_error[0]) < 0.2 * abs(up.scored.steady_state_error[0])


def test_a_margin_shortfall_ranks_below_every_design_that_keeps_the_margins():
    loop = ClosedLoop(lagged_plant(8.0, 40.0, 0.05))
    g = np.array([[0.5, 0.05, 0.05], [1.5, 0.1, 0.1], [2.2, 0.0, 0.0]])
    obj = StepObjective(loop, margin=MarginSpec(6.0, 45.0))
    ev = obj.evaluate(g)
    keeps = ev.shortfall == 0.0
    assert keeps.any() and (~keeps).any()
    assert ev.costs[~keeps].min() > ev.costs[keeps].max()
    assert ev.margins is not None and ev.margins.phase_deg.shape == (3,)
    plain = StepObjective(loop).evaluate(g)
    np.testing.assert_allclose(plain.costs[keeps], ev.costs[keeps])
    assert plain.margins is None and (plain.shortfall == 0).all()


def test_the_robust_objective_is_deterministic():
    loop = ClosedLoop(lagged_plant())
    g = np.random.default_rng(3).uniform([0, 0, 0], [5, 1, 1], (20, 3))
    a, b = StepObjective(loop)(g), StepObjective(loop)(g)
    assert (a == b).all()
    assert (StepObjective(loop)(g[::-1]) == a[::-1]).all()


def scaled(model, gain):
    """``model`` with its input multiplied by ``gain`` (test helper)."""
    from tests.tuner.plants import LinearNarx
    theta = model.theta.copy()
    theta[model.ny:] *= gain
    return LinearNarx(theta, model.ny, model.nu, model.dt, model.output_names, model.input_names)


def delayed(model, periods):
    """``model`` with ``periods`` more input delay (test helper)."""
    from tests.tuner.plants import LinearNarx
    b = np.concatenate([np.zeros((periods, 1)), model.theta[model.ny:]])
    theta = np.concatenate([model.theta[:model.ny], b])
    return LinearNarx(theta, model.ny, model.nu + periods, model.dt, model.output_names, model.input_names)
