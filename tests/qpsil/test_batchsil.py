"""qpsil.batchsil: one step flown both ways, a three-process lockstep session
(real JSBSim, real MAVLink over UDP, the real push, the session's MCAP log)
and the batch SIL in this process, gives the same records; flights are
repeatable on a reused model; variations reach the physics."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from kernel.gains import Gains
from kernel.state import Wind
from kernel.telemetry import CTRL_FIELDS
from qpsil.batchsil import (
    HORIZON_S,
    BatchError,
    BatchSIL,
    TestFlight,
    flown_cost,
    gains_file,
    outcome,
    push_values,
)
from qpsil.comparison import extract_steps
from qpsil.validation import push_hook
from qpsil.variations import Variation, VariationLimits, draw, nominal, of_session
from sil.airframe import Airframe
from sil.log.reader import LogReader
from sil.scenario import parse_scenario
from sil.sensors import SensorSpec
from sil.supervisor import SessionConfig, run_session


@pytest.fixture(scope="module")
def sim() -> BatchSIL:
    return BatchSIL()


# -- the same step, both ways --------------------------------------------------------------

# (mode, axis, gains, wind, sensors, airframe): the session's defaults (the
# typical sensors and the estimator, the seed's airframe) and the ideal case
CASES = [
    ("quad", "roll", Gains(1.3, 0.12, 0.06), Wind(), "typical", "varied"),
    ("quad", "roll", Gains(1.3, 0.12, 0.06), Wind(), "ideal", "nominal"),
    ("quad", "pitch", Gains(0.9, 0.05, 0.03), Wind(2.0, -1.5, 0.0, "light"), "typical", "varied"),
    ("transition", "pitch", Gains(1.1, 0.1, 0.04), Wind(), "typical", "varied"),
    ("fw", "roll", Gains(0.8, 0.2, 0.05, damp=0.02), Wind(), "typical", "varied"),
]


@pytest.mark.sil
@pytest.mark.parametrize("mode,axis,gains,wind,sensors,airframe", CASES,
                         ids=[f"{c[0]}-{c[1]}-{c[4]}" for c in CASES])
def test_batch_matches_three_process_session(tmp_path, sim, mode, axis, gains, wind, sensors, airframe):
    flight = TestFlight(mode, axis)
    seed = 7
    gf = gains_file({(mode, axis): gains})
    scenario = parse_scenario(flight.scenario_text(seed, wind), str(tmp_path / "flight.toml"))
    pushed: dict[str, float] = {}
    cfg = SessionConfig(scenario=scenario, out_dir=tmp_path / "session", lockstep=True, seed=seed,
                        gcs_targets=(), live=False, sensors=sensors, airframe=airframe)
    res = run_session(cfg, before_release=push_hook(gf, pushed))
    assert res.ok, res.reason
    assert pushed == push_values(gf)  # what the batch SIL writes is what the push wrote, to the bit
    t_log, ctrl_log = LogReader(res.log_path).ctrl()

    world = of_session(seed, wind, sensors, airframe)
    assert world.sensors() == (SensorSpec.typical() if sensors == "typical" else SensorSpec.ideal())
    rec = sim.fly(flight, gf, world)
    assert rec.ok, rec.reason
    n = len(rec.t)
    assert len(t_log) > n  # the session flew the whole test window; the batch stops at the horizon
    np.testing.assert_allclose(rec.t, t_log[:n], rtol=0, atol=1e-9)
    # every field of every control step: equal up to the log's decimal text of the float32 values
    a, b = rec.ctrl, ctrl_log[:n]
    assert np.array_equal(np.isnan(a), np.isnan(b))
    np.testing.assert_allclose(np.nan_to_num(a), np.nan_to_num(b), rtol=1e-6, atol=1e-12)
    flown = rec.step()
    logged = extract_steps(t_log, ctrl_log, horizon_s=flight.horizon_s)[0]
    assert flown is not None and flown.complete
    np.testing.assert_allclose(flown.y, logged.y[:len(flown.y)], rtol=0, atol=1e-7)
    for k in ("overshoot_pct", "rise_time", "peak_time", "settling_time", "steady_state_error"):
        x, y = flown.metrics[k], logged.metrics[k]
        assert (math.isinf(x) and math.isinf(y)) or x == pytest.approx(y, rel=1e-5, abs=1e-7), k
    g = flown.gains
    assert (g.kp, g.ki, g.kd) == pytest.approx((gains.kp, gains.ki, gains.kd), rel=1e-6)


# -- the batch SIL alone -------------------------------------------------------------------

def test_flight_is_repeatable_on_a_reused_model(sim):
    flight = TestFlight("quad", "roll", horizon_s=1.0)
    first = sim.fly(flight, variation=nominal(3))
    sim.fly(TestFlight("fw", "pitch", horizon_s=1.0), variation=draw(5, 2))  # another world in between
    again = sim.fly(flight, variation=nominal(3))
    fresh = BatchSIL().fly(flight, variation=nominal(3))
    assert first.ok and again.ok and fresh.ok
    assert np.array_equal(first.ctrl, again.ctrl)
    assert np.array_equal(first.ctrl, fresh.ctrl)


def test_step_outcome_and_stop_at_the_horizon(sim):
    flight = TestFlight("quad", "pitch", horizon_s=2.0, settle_s=0.5)
    rec = sim.fly(flight, {("quad", "pitch"): Gains(1.0, 0.05, 0.04)})
    assert rec.ok and rec.reason == ""
    # settle, the test's 1 s lead-in, the horizon and the step at the onset
    assert rec.sim_s == pytest.approx(0.5 + 1.0 + 2.0 + 0.01, abs=0.011)
    out = outcome(rec)
    assert out.ok and out.label == "quad/pitch"
    assert len(out.y) == 200 and 0 < out.cost < flown_cost(None, flight.horizon_s)  # below a missing step's
    assert 0.05 < out.metrics["rise_time"] < 1.0
    i = CTRL_FIELDS.index("pitch_kp")
    assert rec.ctrl[-1, i] == pytest.approx(1.0)


def test_variation_reaches_the_physics(sim):
    flight = TestFlight("quad", "roll", horizon_s=1.0)
    base = sim.fly(flight, variation=nominal(1))
    heavy = Variation(seed=1, airframe=Airframe(mass_kg=5.4))
    slow = Variation(seed=1, motor_tau=1.3)
    for var in (heavy, slow):
        rec = sim.fly(flight, variation=var)
        assert rec.ok
        assert not np.array_equal(rec.ctrl, base.ctrl), var
    # and back to nominal: the model's own values again
    assert np.array_equal(sim.fly(flight, variation=nominal(1)).ctrl, base.ctrl)
    assert sim.model.property("propulsion/rotors/lag-per-s") == pytest.approx(20.0)


def test_sensor_noise_and_delay_reach_the_control_law(sim):
    flight = TestFlight("quad", "roll", horizon_s=1.0)
    typical = Variation(seed=2, sensor_noise=1.0, sensor_delay_s=SensorSpec.typical().imu_delay_s)
    assert typical.sensors() == SensorSpec.typical() and nominal(2).sensors() == SensorSpec.ideal()
    spec = replace(typical, sensor_noise=2.0, sensor_delay_s=0.005).sensors()
    assert spec.gyro_nd == pytest.approx(2 * SensorSpec.typical().gyro_nd) and spec.imu_delay_s == 0.005
    runs = [sim.fly(flight, variation=v) for v in (typical, replace(typical, sensor_noise=2.0),
                                                   replace(typical, sensor_delay_s=0.005), nominal(2))]
    assert all(r.ok for r in runs)
    roll = CTRL_FIELDS.index("roll_pid")  # the roll loop's output: flown on the estimate
    for i in range(len(runs)):
        for j in range(i + 1, len(runs)):
            assert not np.array_equal(runs[i].ctrl[:, roll], runs[j].ctrl[:, roll]), (i, j)
    # the estimate the autopilot flew on is not the truth with real sensors; with ideal ones it is
    est, true = runs[0].step(), runs[0].step(truth=True)
    assert est is not None and true is not None and not np.array_equal(est.y, true.y)
    assert np.array_equal(runs[3].step().y, runs[3].step(truth=True).y)
    assert np.array_equal(outcome(runs[0]).y, true.y.astype(np.float32))  # campaigns judge the truth
    # a campaign's flights draw their sensors within the limits
    for k in range(50):
        v = draw(9, k)
        assert 0 <= v.sensor_noise <= 2.0 and 0 <= v.sensor_delay_s <= 0.005
        assert v.sensors().imu_delay_s == v.sensor_delay_s


def test_a_failed_test_says_why(sim):
    # a transition held above what the autopilot accepts (T_ASPD - T_HOLD_TOL) is refused
    rec = sim.fly(TestFlight("transition", "roll", airspeed_mps=25.0))
    assert not rec.ok
    assert "mission stopped before the test" in rec.reason and "refused" in rec.reason
    assert not outcome(rec).ok


@pytest.mark.parametrize("kw,match", [
    ({"mode": "hover"}, "mode 'hover'"),
    ({"axis": "thrust"}, "axis 'thrust'"),
    ({"amplitude": 0.0}, "non-zero"),
    ({"amplitude": 2.0}, "amplitude"),
    ({"horizon_s": math.nan}, "horizon_s"),
    ({"mode": "quad", "airspeed_mps": 12.0}, "hovers"),
])
def test_bad_flights_are_refused(kw, match):
    args = {"mode": "quad", "axis": "roll", **kw}
    with pytest.raises(BatchError, match=match):
        TestFlight(**args)


def test_variations_are_a_function_of_seed_and_index():
    a, b = draw(11, 4), draw(11, 4)
    assert a == b
    assert draw(11, 5) != a and draw(12, 4) != a
    lim = VariationLimits()
    for i in range(200):
        v = draw(3, i, lim)
        assert v.wind_speed_mps <= lim.wind_mps + 1e-9
        assert abs(v.airframe.mass_kg / 5.0 - 1.0) <= lim.mass + 1e-9
        assert abs(v.airframe.cg_x_m) <= lim.cg_x_m and abs(v.airframe.cg_y_m) <= lim.cg_y_m
        assert all(abs(k - 1.0) <= lim.thrust + 1e-9 for k in (*v.airframe.rotor_thrust, v.airframe.pusher_thrust))
        assert abs(v.motor_tau - 1.0) <= lim.motor_tau and abs(v.servo_tau - 1.0) <= lim.servo_tau
        assert 0.0 <= v.sensor_noise <= lim.sensor_noise and 0.0 <= v.sensor_delay_s <= lim.sensor_delay_s
        assert v.wind.turbulence in lim.turbulence
    assert nominal().nominal and not draw(1, 0).nominal


def test_flights_are_scored_over_the_tuners_window():
    """Refinement and Monte Carlo fly the step as long as DE scored it (the
    sag and the settling of a 4 s hold), not a shorter one of their own."""
    from qpsil.montecarlo import CampaignSpec
    from qpsil.refine import RefineSettings
    from tuner.cost import StepTest

    assert HORIZON_S == StepTest().duration
    assert TestFlight("quad", "roll").horizon_s == RefineSettings().horizon_s == HORIZON_S
    assert CampaignSpec().horizon_s == HORIZON_S
