"""Backing an ArduPilot set off toward stock in flight (qpsil.apbackoff):
the search on a stand-in flight whose overshoot grows with how far the set
moves, and on ArduPlane SITL a cruise pitch set that overshoots, backed off
until it flies better than stock (needs $QPSIL_ARDUPILOT)."""

import json
import math
from pathlib import Path

import pytest

from kernel import gainsfile
from qpsil import apbackoff
from tuner.aptune import stored_value

STOCK = {"PTCH2SRV_TCONST": 0.5, "PTCH_RATE_P": 0.04, "PTCH_RATE_I": 0.15, "PTCH_RATE_D": 0.0, "PTCH_RATE_FF": 0.345,
         "Q_A_RAT_PIT_P": 0.25}
TUNED = {"PTCH2SRV_TCONST": 0.4, "PTCH_RATE_P": 0.12, "PTCH_RATE_I": 0.55, "PTCH_RATE_D": 0.0067,
         "PTCH_RATE_FF": 0.16, "Q_A_RAT_PIT_P": 0.49}
STOCK_STEP = {"overshoot_pct": 0.0, "settling_time": math.inf, "itae": 0.18, "rise_time": math.inf}


def test_groups_follow_the_loops_arduplane_flies_and_their_steps():
    found = apbackoff.groups([("quad", "pitch"), ("transition", "pitch"), ("fw", "pitch")], TUNED)
    assert [(g.key, g.labels) for g in found] == [("quad/pitch", ("quad/pitch",)),
                                                   ("fw/pitch", ("transition/pitch", "fw/pitch"))]
    assert found[0].params == ("Q_A_RAT_PIT_P",)  # only what the tuned set holds
    axes = [{"mode": "quad", "axis": "pitch", "better": True}, {"mode": "transition", "axis": "pitch", "better": True},
            {"mode": "fw", "axis": "pitch", "better": False}]
    assert [g.key for g in apbackoff.failing(found, axes)] == ["fw/pitch"]  # one step of the loop is enough


def test_a_blend_stays_in_the_documented_ranges_and_lam_zero_leaves_the_vehicles_own():
    names = ("PTCH_RATE_P", "PTCH_RATE_D", "PTCH2SRV_TCONST")
    half = apbackoff.blend(STOCK, TUNED, names, 0.1)
    assert half["PTCH_RATE_P"] >= 0.08  # 0.048 on the line: ArduPlane's own 0.04 is under the documented 0.08
    assert half["PTCH_RATE_D"] == 0.0  # 0.00067 is under RATE_D's 0.001: the term off, as AC_PID reads it
    assert half["PTCH2SRV_TCONST"] == pytest.approx(0.49, abs=1e-6)
    assert half["PTCH_RATE_I"] == TUNED["PTCH_RATE_I"]  # not in names
    none = apbackoff.blend(STOCK, TUNED, names, 0.0)
    assert not set(names) & set(none) and none["PTCH_RATE_I"] == TUNED["PTCH_RATE_I"]


def test_stored_values_round_into_the_documented_range():
    assert stored_value("PTCH_RATE_P", 0.08) >= 0.08  # float32(0.08) is 0.0799999982
    assert stored_value("PTCH_RATE_P", 0.35) <= 0.35
    assert stored_value("RLL_RATE_D", 0.0005) == 0.0


def _flight(threshold: float, flights: list):
    """A stand-in flight: overshoot grows past ``threshold`` of the way from stock to tuned."""
    def fly(name, values, steps):
        flights.append((name, dict(values), list(steps)))
        lam = (values["PTCH_RATE_I"] - STOCK["PTCH_RATE_I"]) / (TUNED["PTCH_RATE_I"] - STOCK["PTCH_RATE_I"])
        over = max(0.0, 10.0 * (lam - threshold))
        return {f"{m}/{a}": {"overshoot_pct": over, "settling_time": math.inf, "itae": 0.18 - 0.1 * lam,
                             "rise_time": 1.0} for m, a in steps}
    return fly


def test_the_search_keeps_the_largest_lam_that_flew_better():
    group = apbackoff.groups([("transition", "pitch"), ("fw", "pitch")], TUNED)
    flights: list = []
    final, record = apbackoff.search(group, STOCK, TUNED, {"transition/pitch": STOCK_STEP, "fw/pitch": STOCK_STEP},
                                     _flight(0.8, flights))
    assert [p["lam"]["fw/pitch"] for p in record["probes"]] == [0.5, 0.75, 0.875]
    assert [p["passed"]["fw/pitch"] for p in record["probes"]] == [True, True, False]
    assert record["groups"]["fw/pitch"]["lam"] == 0.75
    assert final["PTCH_RATE_I"] == pytest.approx(0.15 + 0.75 * 0.40, rel=1e-6)
    assert final["Q_A_RAT_PIT_P"] == TUNED["Q_A_RAT_PIT_P"]  # another loop: untouched
    assert all(steps == [("transition", "pitch"), ("fw", "pitch")] for _, _, steps in flights)
    assert len(flights) == apbackoff.PROBES


def test_a_loop_that_flies_better_nowhere_goes_back_to_the_vehicles_own_gains():
    group = apbackoff.groups([("fw", "pitch")], TUNED)
    final, record = apbackoff.search(group, STOCK, TUNED, {"fw/pitch": STOCK_STEP}, _flight(0.0, []))
    assert record["groups"]["fw/pitch"]["lam"] == 0.0
    assert "PTCH_RATE_I" not in final and final["Q_A_RAT_PIT_P"] == TUNED["Q_A_RAT_PIT_P"]
    assert record["groups"]["fw/pitch"]["flown"]["PTCH_RATE_P"] == STOCK["PTCH_RATE_P"]


def test_a_confirmation_that_fails_steps_down_to_the_next_lam_that_passed():
    record = {"probes": [{"lam": {"fw/pitch": 0.5}, "passed": {"fw/pitch": True}},
                         {"lam": {"fw/pitch": 0.75}, "passed": {"fw/pitch": True}},
                         {"lam": {"fw/pitch": 0.875}, "passed": {"fw/pitch": False}}]}
    assert apbackoff.lower(record, "fw/pitch", 0.75) == 0.5
    assert apbackoff.lower(record, "fw/pitch", 0.5) == 0.0  # none under it: stock
    group = apbackoff.groups([("fw", "pitch")], TUNED)
    out = apbackoff.refined(group, STOCK, TUNED, {"fw/pitch": 0.5})
    assert out["PTCH_RATE_I"] == pytest.approx(0.35, rel=1e-6) and out["Q_A_RAT_PIT_P"] == TUNED["Q_A_RAT_PIT_P"]


def test_the_confirming_flight_steps_down_and_an_all_stock_set_pushes_nothing():
    group = apbackoff.groups([("fw", "pitch")], {k: v for k, v in TUNED.items() if k.startswith("PTCH")})
    tuned = {k: v for k, v in TUNED.items() if k.startswith("PTCH")}
    record = {"probes": [{"lam": {"fw/pitch": 0.5}, "passed": {"fw/pitch": True}},
                         {"lam": {"fw/pitch": 0.75}, "passed": {"fw/pitch": True}}],
              "groups": {"fw/pitch": {"lam": 0.75}}}
    flown = []

    def fly(attempt, values, better=(False, True)):
        flown.append(dict(values))
        return [{"mode": "fw", "axis": "pitch", "better": better[attempt]}]

    final = apbackoff.confirm(group, STOCK, tuned, record, fly)
    assert [c["lam"]["fw/pitch"] for c in record["confirmations"]] == [0.75, 0.5]  # stepped down once, confirmed
    assert record["groups"]["fw/pitch"]["lam"] == 0.5 and final == flown[-1]
    assert final["PTCH_RATE_I"] == pytest.approx(0.35, rel=1e-6)
    # nothing better anywhere: down to stock, and the set to push is empty (the vehicle keeps its own)
    record = {"probes": [{"lam": {"fw/pitch": 0.5}, "passed": {"fw/pitch": False}}], "groups": {"fw/pitch": {"lam": 0.0}}}
    flown.clear()
    final = apbackoff.confirm(group, STOCK, tuned, record, lambda a, v: fly(a, v, (False, False)))
    assert final == {} and flown == [{}] and record["groups"]["fw/pitch"]["flown"]["PTCH_RATE_P"] == 0.04
    # a limit the vehicle leaves off (0) is not the low end of a line
    quad = {"Q_A_ACCEL_R_MAX": 140000.0}
    assert apbackoff.blend({"Q_A_ACCEL_R_MAX": 0.0}, quad, ("Q_A_ACCEL_R_MAX",), 0.5)["Q_A_ACCEL_R_MAX"] == 140000.0


def test_a_probe_passes_only_with_margin_on_settling_and_overshoot():
    stock = {"overshoot_pct": 0.5, "settling_time": 2.0, "itae": 0.1}
    assert apbackoff.passes(stock, {"overshoot_pct": 0.7, "settling_time": 1.9, "itae": 0.09})
    assert not apbackoff.passes(stock, {"overshoot_pct": 0.8, "settling_time": 1.9, "itae": 0.09})
    assert not apbackoff.passes(stock, {"overshoot_pct": 0.5, "settling_time": 1.99, "itae": 0.09})  # within 2 %
    assert not apbackoff.passes(stock, {"overshoot_pct": 0.5, "settling_time": None, "itae": 0.09})  # never
    assert not apbackoff.passes(stock, {"overshoot_pct": 0.5, "settling_time": 1.5, "itae": 0.1})


@pytest.mark.sil
def test_an_overshooting_cruise_pitch_set_is_backed_off_in_flight_on_the_firmware(tmp_path):
    from qpsil.apautotune import ApAutotune, ApAutotuneOptions, clean
    from qpsil.aptuning import validate
    from tests.sil.ardupilot.rig import binary

    bin_ = binary()
    out = tmp_path / "at"
    out.mkdir()
    aggressive = {"PTCH2SRV_TCONST": 0.4, "PTCH_RATE_P": 0.15, "PTCH_RATE_I": 0.6, "PTCH_RATE_D": 0.005,
                  "PTCH_RATE_FF": 0.2}
    (out / "gains.toml").write_text(gainsfile.dumps((), {"tool": "test"}, aggressive))
    run = ApAutotune(ApAutotuneOptions(out_dir=out, modes=("fw",), axes=("pitch",), compare=(), ardupilot_bin=bin_))
    doc = validate(run, {})
    back = doc["backoff"]
    assert back is not None, doc["axes"]  # the set overshoots a 0.2 rad climb in cruise: not better than stock
    assert not back["model_axes"][0]["better"]
    assert len(back["probes"]) == apbackoff.PROBES
    lam = back["groups"]["fw/pitch"]["lam"]
    assert lam < 1.0
    refined = gainsfile.load(out / "refined.toml")
    assert doc["pushed"] == pytest.approx({k: v for k, v in refined.params.items()})  # flown as written, read back
    for name in ("model", "tuned"):
        assert (out / "validate" / name / "session.mcap").exists(), name
    for p in back["probes"]:  # each probe flew the whole validation flight
        assert (out / "validate" / "backoff" / p["name"] / "session.mcap").exists()
    conf = back["confirmations"]  # the refined set flown again on its own: the tuned flight
    assert 1 <= len(conf) <= apbackoff.CONFIRMATIONS and conf[-1]["lam"]["fw/pitch"] == lam
    assert conf[-1]["better"]["fw/pitch"] == (axis_better := doc["axes"][0]["better"])
    assert all(Path(f["log"]).exists() for f in doc["flights"].values())  # the model's set's flight where it is now
    assert axis_better or lam == 0.0 or len(conf) == apbackoff.CONFIRMATIONS  # else it would have stepped down
    json.dumps(clean(doc), allow_nan=False)  # what the stage writes (never-settled steps as null)
