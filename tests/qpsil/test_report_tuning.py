"""qpsil.report_tuning and qpsil.predictioncheck: the report's sections on
the tuning's quality, from validation and tuning records, and the check of
each predicted metric against the flown one."""

import dataclasses
import math
from types import MappingProxyType

import numpy as np
import pytest

from kernel.gains import Gains
from qpsil import predictioncheck, report_tuning
from qpsil.autotune import AutotuneOptions
from qpsil.comparison import COMPARED, AxisValidation, FlownStep, Predicted
from qpsil.report import Context

T = np.arange(400) * 0.01


def metrics(os=1.0, rise=0.2, peak=0.4, settle=0.45, sse=0.001):
    return {"overshoot_pct": os, "rise_time": rise, "peak_time": peak, "settling_time": settle,
            "steady_state_error": sse}


def record(mode, axis, base, tuned, losses=(), pred=None, check=None):
    imp = {m: (None if not (math.isfinite(base[m] or math.inf) and base[m]) else 10.0) for m in COMPARED}
    return {"mode": mode, "axis": axis, "baseline": {"metrics": base}, "tuned": {"metrics": tuned},
            "improvement_pct": imp, "verdicts": {m: "better" for m in COMPARED}, "losses": list(losses),
            "prediction_check": check or {}}


def context(tmp_path, results, methods=()):
    val = {"baseline": "manual", "amplitude_rad": 0.2, "horizon_s": 4.0, "results": results,
           "mean_improvement_pct": {m: 10.0 for m in COMPARED},
           "mean_improvement_count": {m: 1 for m in COMPARED}, "beats_baseline": False, "methods": list(methods)}
    return Context(tmp_path, AutotuneOptions(out_dir=tmp_path), {}, {}, {}, val)


def test_the_targets_table_judges_hover_and_forward_flight_and_shows_the_anchor(tmp_path):
    c = context(tmp_path, [
        record("quad", "roll", metrics(50), metrics(os=3.7, settle=None, sse=0.03)),
        record("quad", "pitch", metrics(19), metrics(os=0.24, rise=0.26, settle=0.45, sse=0.001)),
        record("fw", "roll", metrics(6), metrics(settle=1.39))])
    md = "\n".join(report_tuning.targets(c))
    rows = [line for line in md.split("\n") if line.startswith("| quad") or line.startswith("| fw")]
    assert "**not met**" in rows[0] and "never" in rows[0] and "0.6 % / 0.20 s / 0.33 s" in rows[0]
    assert "| met |" in rows[1] and "0.2 % / 0.21 s / 0.38 s" in rows[1]
    assert "settling ≤ 1.0 s" in rows[2] and "**not met**" in rows[2]
    assert "QAUTOTUNE" in md and "its file is missing" in md  # no scenario file: the air is not guessed
    (tmp_path / "validate").mkdir()
    (tmp_path / "validate" / "validate.toml").write_text('[scenario]\nname = "v"\n')
    assert "in calm air with typical sensors" in "\n".join(report_tuning.targets(c))
    (tmp_path / "validate" / "validate.toml").write_text('[scenario]\nname = "v"\n[wind]\nturbulence = "light"\n')
    assert "in light MIL-F-8785C turbulence with typical sensors" in "\n".join(report_tuning.targets(c))
    for r in c.validation["results"]:
        r["tuned"]["repeats"] = 3
    assert "each the mean of 3 flown steps" in "\n".join(report_tuning.targets(c))


def test_the_result_table_says_never_and_how_many_entries_a_mean_covers(tmp_path):
    c = context(tmp_path, [record("quad", "pitch", metrics(os=0.0, settle=None), metrics(os=0.0, settle=0.45),
                                  losses=("peak_time",))])
    md = "\n".join(report_tuning.result_table(c))
    assert "never → 0.450" in md and "over 1 of 1" in md and "not better: peak s" in md
    assert "not the same experiment" in md  # the paper's figures beside, with why they differ


def test_methods_flown_side_by_side_and_why_one_is_missing(tmp_path):
    step = {"gains": {"kp": 2.0, "ki": 0.1, "kd": 0.3}, "metrics": metrics()}
    mf = {"method": "ziegler-nichols", "steps": {"quad/pitch": None},
          "notes": {"quad/pitch": "no sustained oscillation for kp up to 10"}}
    arx = {"method": "arx", "steps": {"quad/pitch": step}, "notes": {}}
    rec = record("quad", "pitch", metrics(19), metrics())
    rec["baseline"]["gains"] = rec["tuned"]["gains"] = {"kp": 1, "ki": 0, "kd": 0}
    md = "\n".join(report_tuning.methods_flown(context(tmp_path, [rec], [mf, arx])))
    assert "| quad/pitch | ziegler-nichols | - |" in md and "no sustained oscillation" in md
    assert "| quad/pitch | arx | 2 / 0.1 / 0.3 |" in md and "| quad/pitch | de |" in md
    assert report_tuning.methods_flown(context(tmp_path, [rec])) == []  # nothing but manual and DE: no section


def flown(y, mode="quad", u0=0.5):
    from qpsil.comparison import judged
    from tuner.stepmetrics import step_metrics

    m = judged(step_metrics(T, y, 0.2, tail=0.25).as_dict())
    u = np.zeros_like(y)
    u[0] = u0
    return FlownStep(mode, "roll", 1, 10.0, 0.2, 0.0, 0.0, T, y, np.full_like(y, 0.2), u, Gains(2, 0.1, 0.3),
                     MappingProxyType(m), True)


def validation_of(y_flown, y_pred, mode="quad", u0=0.5):
    from qpsil.comparison import judged
    from tuner.stepmetrics import step_metrics

    f = flown(y_flown, mode, u0)
    p = Predicted(T, y_pred, MappingProxyType(judged(step_metrics(T, y_pred, 0.2, tail=0.25).as_dict())), 0.0)
    return AxisValidation(mode, "roll", f, f, MappingProxyType({}), MappingProxyType({}), None, p, "")


def response(final=1.0, bump=0.0, at=1.0, rise=0.1):
    r = 1.0 - np.exp(-T / rise) + bump * np.exp(-((T - at) / 0.3) ** 2)
    return 0.2 * (r + (final - 1.0) * (1 - np.exp(-T / 1.5)))


def test_a_prediction_agrees_within_20_percent_or_its_floor():
    assert predictioncheck.agrees("rise_time", 0.23, 0.2) and not predictioncheck.agrees("rise_time", 0.3, 0.2)
    assert predictioncheck.agrees("overshoot_pct", 0.4, 0.1)  # 0.3 points: below the floor
    assert predictioncheck.agrees("settling_time", math.inf, math.inf)
    assert not predictioncheck.agrees("settling_time", 0.4, math.inf)
    same = predictioncheck.check(validation_of(response(), response()))
    assert set(same) == set(COMPARED) and all(a.agrees and not a.reason for a in same.values())


def test_a_miss_says_why():
    # the band's edge: both end near 98 %, one inside the band and one just outside
    edge = predictioncheck.check(validation_of(response(final=0.978), response(final=0.983)))
    assert not edge["settling_time"].agrees and edge["settling_time"].reason.startswith("the band's edge")
    # a late creep past the reference
    creep = predictioncheck.check(validation_of(response(bump=0.03, at=1.3), response()))
    assert not creep["overshoot_pct"].agrees and creep["overshoot_pct"].reason.startswith("a late creep")
    # the surfaces' rate limit: a faster flown rise in fixed wing after a full-travel command
    fast = predictioncheck.check(validation_of(response(rise=0.05), response(rise=0.1), mode="fw", u0=1.0))
    assert not fast["rise_time"].agrees and "rate limit" in fast["rise_time"].reason
    # and otherwise the size of the miss, with no cause invented
    plain = predictioncheck.check(validation_of(response(rise=0.05), response(rise=0.1), mode="quad", u0=0.3))
    assert "misses it by" in plain["rise_time"].reason
    doc = plain["rise_time"].to_json()
    assert doc["agrees"] is False and doc["predicted"] == pytest.approx(plain["rise_time"].predicted)
    # beyond the identified range: the model's command left what the sweeps covered
    v = validation_of(response(rise=0.05), response(rise=0.1), mode="quad", u0=0.3)
    u = np.where(T < 0.05, 1.0, 0.1)
    v = dataclasses.replace(v, predicted_tuned=dataclasses.replace(
        v.predicted_tuned, outside=MappingProxyType({"roll_cmd": 0.05}), cmd_range=(-0.35, 0.35), u=u))
    far = predictioncheck.check(v)
    assert far["rise_time"].reason.startswith("beyond the identified range") and "+1.00" in far["rise_time"].reason
    assert "-0.35 .. +0.35" in far["rise_time"].reason
