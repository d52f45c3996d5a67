"""The comparison with ArduPilot's own tuners judged from what the stages
wrote (JSON: a step that never settled is None)."""

import json
import math

from qpsil.apcomparison import comparison


def _steps(overshoot, settling):
    return {"metrics": {"overshoot_pct": overshoot, "rise_time": 0.2, "settling_time": settling,
                        "steady_state_error": 0.001, "itae": 0.01}}


def _docs(ours, theirs, tune_s=200.0):
    validation = {"axes": [{"mode": "quad", "axis": a, "stock": _steps(0.0, None), "tuned": ours[a]}
                           for a in ours]}
    cmp = {"axes": list(ours), "methods": [{"method": "qautotune", "ok": True, "tune_s": tune_s,
                                            "steps": theirs}]}
    collect = [{"sim_time_s": 300.0}, {"sim_time_s": 200.0}]  # training and held-out flights
    return json.loads(json.dumps(cmp)), json.loads(json.dumps(validation)), collect


def test_never_settled_read_back_from_json_is_infinite(monkeypatch):
    import qpsil.apautotune as apautotune

    monkeypatch.setattr(apautotune, "tests_time", lambda c: 40.0)
    ours = {"roll": _steps(0.0, 0.9), "pitch": _steps(0.0, 0.3)}
    theirs = {"roll": _steps(0.04, None), "pitch": _steps(0.0, 0.36)}
    out = comparison(*_docs(ours, theirs))
    verdict = out["qpsil_at_least_as_good"]["qautotune"]
    assert verdict["all"] and verdict["time"]
    # ours never settling where theirs does is worse; more overshoot is worse; more flight time is worse
    ours = {"roll": _steps(0.0, None), "pitch": _steps(0.48, 0.3)}
    theirs = {"roll": _steps(0.0, 2.0), "pitch": _steps(0.0, 0.36)}
    verdict = comparison(*_docs(ours, theirs, tune_s=30.0))["qpsil_at_least_as_good"]["qautotune"]
    assert verdict["axes"] == {"roll": {"overshoot": True, "settling": False},
                               "pitch": {"overshoot": False, "settling": True}}
    assert not verdict["time"] and not verdict["all"]
    assert math.isclose(out["rows"][1]["tune_s"], 80.0)  # qpsil: the hover tests of both flights


def test_overshoot_is_compared_at_the_tables_resolution_and_probe_flights_count(monkeypatch):
    import qpsil.apautotune as apautotune

    monkeypatch.setattr(apautotune, "tests_time", lambda c: 40.0)
    theirs = {"roll": _steps(0.0, None), "pitch": _steps(0.0, 0.356)}
    hair = {"roll": _steps(0.0, 0.33), "pitch": _steps(0.0041, 0.319)}  # 8 urad over 0.2 rad: shown 0.00
    cmp_doc, validation, collect = _docs(hair, theirs)
    assert comparison(cmp_doc, validation, collect)["qpsil_at_least_as_good"]["qautotune"]["all"]
    over = {"roll": _steps(0.0, 0.33), "pitch": _steps(0.02, 0.319)}  # shown 0.02 against 0.00: worse
    assert not comparison(*_docs(over, theirs))["qpsil_at_least_as_good"]["qautotune"]["axes"]["pitch"]["overshoot"]
    validation["backoff"] = {"hover_tests_s": 25.0, "groups": {}, "probes": []}
    row = comparison(cmp_doc, validation, collect)["rows"][1]
    assert math.isclose(row["tune_s"], 105.0) and "backed off" in row["result"]  # hover steps of probe flights
