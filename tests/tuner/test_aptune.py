"""DE over ArduPilot's gains on a known plant: better than stock, seeded,
inside the documented ranges, named as ArduPilot names them."""

import numpy as np
import pytest

from tests.tuner.test_apmodels import PARAMS, rate_plant
from tuner import aploops, aptune
from tuner.paramranges import ARDUPILOT_RANGES, limit


def test_de_beats_the_stock_gains_on_the_model_and_is_repeatable():
    sp = aploops.spec("quad", "roll")
    loop = aploops.build(sp, rate_plant(("mix_roll", "vy_sq")), PARAMS)
    plants = [aptune.Plant(loop, label="quad")]
    stock = aptune.stock_values("quad", "roll", PARAMS)
    s = aptune.TuneSettings(population=10, generations=6, seed=3)
    a = aptune.tune("quad", "roll", plants, stock, s)
    b = aptune.tune("quad", "roll", plants, stock, s)
    assert a.best == b.best and a.cost <= a.stock_cost
    assert a.predicted["quad"]["tuned"]["cost"] <= a.predicted["quad"]["stock"]["cost"] + 1e-9
    bounds = aptune.bounds("quad", "roll")
    assert all(bounds[k][0] <= v <= bounds[k][1] for k, v in a.best.items())
    pushed = a.params()
    assert set(pushed) == {"Q_A_ANG_RLL_P", "Q_A_RAT_RLL_P", "Q_A_RAT_RLL_I", "Q_A_RAT_RLL_D", "Q_A_RAT_RLL_FF",
                           "Q_A_ACCEL_R_MAX"}
    limit(pushed, ARDUPILOT_RANGES)  # inside every documented range


def test_fixed_wing_bounds_and_a_tiny_d_is_the_term_off():
    b = aptune.bounds("fw", "pitch")
    assert b["tconst"] == (0.4, 1.0) and b["rate_p"] == (0.08, 0.35) and b["rate_d"] == (0.0, 0.03)
    res = aptune.TuneResult("fw", "pitch", ("rate_d",), {"rate_d": 0.0004}, {"rate_d": 0.0}, 1.0, 2.0,
                            np.zeros(0), 0, {})
    assert res.params() == {"PTCH_RATE_D": 0.0}


def test_the_cost_ranks_a_settled_step_before_a_slow_one():
    t = np.arange(900) / 300.0
    fast = 0.2 * (1 - np.exp(-t / 0.05))
    slow = 0.2 * (1 - np.exp(-t / 0.8))
    j, _ = aptune.cost(t, np.stack([fast, slow]), np.zeros((2, 900), bool), np.zeros(2, bool), 0.2)
    assert j[0] < j[1]
    div, _ = aptune.cost(t, np.stack([fast]), np.zeros((1, 900), bool), np.ones(1, bool), 0.2)
    assert div[0] >= 10.0


def test_one_fixed_wing_set_flies_no_plant_worse_than_the_stock_gains():
    """One fixed-wing gain set flies cruise and the held transition: DE may
    not buy one plant's gain with the other's settling or overshoot, which
    the comparison with stock judges per mode (the module doc)."""
    surf = rate_plant(("aileron",), b=(0.05, 0.05), pole=(0.95, 0.6))
    two = rate_plant(("aileron", "mix_roll"), b=(0.01, 0.01), extra=((0.0014, 0.0093),))
    plants = [aptune.Plant(aploops.build(aploops.spec("fw", "roll"), surf, PARAMS, airspeed=18.0), label="fw"),
              aptune.Plant(aploops.build(aploops.spec("transition", "roll"), two, PARAMS, airspeed=11.0),
                           label="transition")]
    stock = aptune.stock_values("fw", "roll", PARAMS)
    res = aptune.tune("fw", "roll", plants, stock, aptune.TuneSettings(population=10, generations=8, seed=1))
    assert res.cost < res.stock_cost
    for label, p in res.predicted.items():
        s, t = p["stock"], p["tuned"]
        assert t["overshoot_pct"] <= s["overshoot_pct"] + 0.05, (label, s, t)
        assert not np.isfinite(s["settling_time"]) or t["settling_time"] <= s["settling_time"] + 0.01, (label, s, t)
    # the term itself: a candidate worse than stock on one plant pays for it there
    obj = aptune.Objective(res.keys, plants, aptune.TuneSettings(), reference=np.array([stock[k] for k in res.keys]))
    plain = aptune.Objective(res.keys, plants, aptune.TuneSettings())
    x = np.array([[stock[k] for k in res.keys]])
    ref = obj.reference
    margin = sum(aptune.W_WORSE_SETTLING * aptune.SETTLE_MARGIN * r[0] for r in ref)
    assert obj(x)[0] == pytest.approx(plain(x)[0] + margin)  # the stock gains pay only the settling margin
