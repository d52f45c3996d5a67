"""qpsil.validation: the plan, step extraction from ctrl records in a real
MCAP log (written with sil.log's writer), the comparison and the
model's predictions; and one short validation flown in the SIL."""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
import time
import tomllib
from pathlib import Path
from types import MappingProxyType

import numpy as np
import pytest

from kernel import gainsfile
from kernel.dialect import mavlink
from kernel.gains import Gains
from kernel.telemetry import (
    CTRL_ARRAY_ID,
    CTRL_FIELDS,
    CTRL_NAME,
    Axis,
    FlightMode,
    Injection,
    Regime,
    Signal,
    ctrl_index,
)
from kernel.testpoints import FORWARD_TEST_HEIGHT_M, FW_SETTLE_S
from qpsil import comparison, validation
from qpsil.comparison import FlownStep, ValidationError, judged
from qpsil.validation import ValidationOptions
from sil.log.format import message_schema
from sil.log.records import RecordEncoder
from sil.log.writer import LogWriter
from sil.scenario import parse_scenario
from tests.sil.test_supervisor import SHORT
from tests.tuner.synthmodels import write_model_file
from tuner import tuning
from tuner.baselines import PAPER_MANUAL
from tuner.de import DESettings
from tuner.stepmetrics import step_metrics

DT = 0.01
QUIET = 100  # samples of the test's quiet second before the step


# -- a ctrl log from the surrogate itself ------------------------------------------------


def write_ctrl_log(path, rows: np.ndarray) -> None:
    """MCAP with one DEBUG_FLOAT_ARRAY "ctrl" record per row, as the logger writes them."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    enc = RecordEncoder("gcs")
    w = LogWriter(path)
    channel = None
    for k, row in enumerate(rows):
        data = [float(v) for v in row] + [0.0] * (58 - len(row))
        frame = mavlink.MAVLink_debug_float_array_message(k * 10_000, CTRL_NAME.encode(), CTRL_ARRAY_ID,
                                                          data).pack(mav)
        (rec,) = enc.datagram(frame)
        if channel is None:
            channel = w.add_json_channel(rec.codec.topic, message_schema(rec.codec.cls))
        w.add_message(channel, rec.time_ns, 0, rec.data, k)
    w.finish()


class Flight:
    """Builds ctrl rows test by test: quiet lead-in, then the closed loop of
    ``loop`` (a tuner.closedloop.ClosedLoop) under ``gains``."""

    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []
        self.test_id = 0

    def idle(self, n: int, mode: FlightMode, regime: Regime) -> None:
        for _ in range(n):
            r = np.zeros(len(CTRL_FIELDS))
            r[ctrl_index("mode")], r[ctrl_index("regime")] = mode, regime
            self.rows.append(r)

    def step(self, loop, gains: Gains, *, axis: str, mode: FlightMode, regime: Regime, amplitude: float = 0.2,
             n: int = 400, reference: float = 0.0, offset: float = 0.0, signal: Signal = Signal.STEP,
             damp: float = 0.1, trim_cmd: float = 0.0) -> np.ndarray:
        """A test; returns the response y after the onset (the surrogate's own)."""
        self.test_id += 1
        sp = np.zeros(QUIET + n)
        sp[QUIET:] = amplitude
        tr = loop.simulate(loop.full_gains(gains)[0], sp)
        y, u = tr.output(loop.tuned)[0], tr.command(loop.tuned)[0]
        for k in range(QUIET + n):
            r = np.zeros(len(CTRL_FIELDS))
            c = {"mode": mode, "regime": regime, "test_id": self.test_id, "test_axis": Axis[axis.upper()],
                 "test_signal": signal, "test_injection": Injection.SETPOINT,
                 "test_value": sp[k], f"{axis}_sp": reference + sp[k], axis: reference + offset + y[k],
                 f"{axis}_cmd": trim_cmd + u[k], f"{axis}_kp": gains.kp, f"{axis}_ki": gains.ki, f"{axis}_kd": gains.kd,
                 f"{axis}_damp": damp}
            for name, v in c.items():
                r[ctrl_index(name)] = v
            self.rows.append(r)
        self.idle(50, mode, regime)
        return y[QUIET:]

    def write(self, path) -> None:
        write_ctrl_log(path, np.array(self.rows))


@pytest.fixture(scope="module")
def tuned_files(tmp_path_factory):
    """An ARX model file of quad roll/pitch and fw roll, and gains tuned on it."""
    folder = tmp_path_factory.mktemp("v")
    model = write_model_file(folder / "model.json", {"quad/roll": "arx", "quad/pitch": "arx", "fw/roll": "arx"})
    result = tuning.tune_file(model, options=tuning.TuneOptions(de=DESettings(population=8, generations=6),
                                                                compare=()))
    gains = result.write_gains(folder / "gains.toml")
    return model, gains, result


def _loop(model_path, mode, axis):
    mf, _ = tuning.load_model_file(model_path)
    (choice,) = tuning.select_models(mf, modes=[mode], axes=[axis])
    return tuning.build_loop(choice.model, mode, axis, tuning.TuneOptions(),
                             airspeed=tuning.OPERATING_AIRSPEED[mode])


# -- extraction ------------------------------------------------------------------------


def test_extracts_each_setpoint_step_in_reference_coordinates(tuned_files, tmp_path):
    model, _, _ = tuned_files
    roll = _loop(model, "quad", "roll")
    fw = _loop(model, "fw", "roll")
    f = Flight()
    f.idle(30, FlightMode.HOVER, Regime.QUAD)
    y1 = f.step(roll, PAPER_MANUAL["roll"], axis="roll", mode=FlightMode.HOVER, regime=Regime.QUAD,
                reference=0.05, offset=0.0)
    f.step(roll, PAPER_MANUAL["roll"], axis="roll", mode=FlightMode.HOVER, regime=Regime.QUAD, signal=Signal.SWEEP)
    y3 = f.step(fw, Gains(2.0, 0.3, 0.1), axis="roll", mode=FlightMode.CRUISE, regime=Regime.FW, amplitude=-0.2,
                reference=-0.02, offset=0.004, damp=0.05, n=150, trim_cmd=-0.08)  # ends 1.5 s after the step
    f.write(tmp_path / "s.mcap")

    steps = comparison.steps_from_log(tmp_path / "s.mcap", horizon_s=3.0)
    assert [(s.label, s.test_id) for s in steps] == [("quad/roll", 1), ("fw/roll", 3)]  # the sweep is skipped
    a, b = steps
    assert a.amplitude == pytest.approx(0.2) and a.reference == pytest.approx(0.05) and a.complete
    assert len(a.t) == 300 and a.t[0] == 0.0 and a.t[1] == pytest.approx(DT)
    np.testing.assert_allclose(a.y, y1[:300], atol=1e-7)  # float32 in the log
    np.testing.assert_allclose(a.setpoint, 0.2, atol=1e-7)
    want = step_metrics(a.t, y1[:300], 0.2).as_dict()
    for k in ("overshoot_pct", "rise_time", "peak_time", "settling_time"):
        assert a.metrics[k] == pytest.approx(want[k], rel=1e-4, abs=1e-6)
    assert np.float32(a.gains.as_array()).tolist() == np.float32([1.5, 0.08, 0.0]).tolist()  # as logged
    assert b.amplitude == pytest.approx(-0.2) and b.initial_error == pytest.approx(0.004, abs=1e-7)
    assert not b.complete and len(b.t) == 150 and b.gains.damp == pytest.approx(0.05)
    assert b.trim_cmd == pytest.approx(-0.08) and a.trim_cmd == 0.0
    np.testing.assert_allclose(b.y, 0.004 + y3[:150], atol=1e-7)


def test_an_empty_or_missing_log(tmp_path):
    write_ctrl_log(tmp_path / "e.mcap", np.zeros((0, len(CTRL_FIELDS))))
    assert comparison.steps_from_log(tmp_path / "e.mcap") == []
    from sil.log.errors import LogError
    with pytest.raises(LogError):
        comparison.steps_from_log(tmp_path / "none.mcap")


# -- plan ------------------------------------------------------------------------------


def test_plan_flies_what_the_file_holds(tuned_files):
    _, gains, _ = tuned_files
    gf = gainsfile.load(gains)
    p = validation.plan(gf)
    assert p.steps == (("quad", "roll"), ("quad", "pitch"), ("fw", "roll"))
    assert p.baseline_name == "manual" and p.baseline[("fw", "roll")] == PAPER_MANUAL["roll"]
    assert p.tuned_params["Q_RLL_P"] == gf.gains[0].gains.kp and p.tuned_params["Q_RLL_DAMP"] == gf.gains[0].gains.damp
    assert p.baseline_params["Q_PIT_P"] == 0.5 and p.baseline_params["F_RLL_DAMP"] == gf.gains[2].gains.damp
    assert p.horizon_s == 4.0  # the tuner's step: held 4 s, long enough to see a sag
    sc = parse_scenario(p.scenario_text, "validate.toml")
    tests = [(s.axis, s.amplitude, s.duration_s) for s in sc.steps if s.action == "test"]
    assert tests == [("roll", 0.2, 6.0), ("pitch", 0.2, 6.0), ("roll", 0.2, 6.0)]
    actions = [s.action for s in sc.steps]
    assert "transition" in actions and not any(s.hold_airspeed_mps for s in sc.steps)  # no transition steps
    current = validation.plan(gf, ValidationOptions(against="current", modes=("quad",), axes=("pitch",)))
    assert current.steps == (("quad", "pitch"),)
    assert dict(current.baseline_params) == {"Q_PIT_DAMP": gf.gains[1].gains.damp}  # defaults fly as they are
    assert current.baseline[("quad", "pitch")] == tuning.current_gains("quad", "pitch")[0]
    quad = parse_scenario(current.scenario_text, "v.toml")
    assert [s.action for s in quad.steps] == ["arm", "takeoff", "hover", "test", "hover"]


def test_every_step_starts_from_settled_flight():
    steps = (("quad", "roll"), ("quad", "pitch"), ("transition", "roll"), ("fw", "pitch"))
    sc = parse_scenario(validation.validation_scenario(steps), "v.toml")
    before = [sc.steps[i - 1] for i, s in enumerate(sc.steps) if s.action == "test"]
    assert [(s.action, s.duration_s) for s in before] == [("hover", validation.SETTLE_S)] * 2 + [
        ("cruise", validation.SETTLE_S), ("cruise", FW_SETTLE_S)]
    assert validation.SETTLE_S >= 8.0  # the outer loops' recovery after a step (module doc)
    assert [s.height_m for s in sc.steps if s.action == "climb"] == [FORWARD_TEST_HEIGHT_M]
    assert [s.action for s in parse_scenario(validation.validation_scenario(steps[:2]), "q.toml").steps
            ].count("climb") == 0  # hover steps stay at the takeoff height
    short = parse_scenario(validation.validation_scenario(steps, settle_s=2.0), "v.toml")
    assert {s.duration_s for s in short.steps if s.action in ("hover", "cruise")} == {2.0, FW_SETTLE_S}


def test_transition_is_flown_at_the_tuned_airspeed():
    gf = gainsfile.parse(tomllib.loads(gainsfile.dumps([
        gainsfile.GainsEntry.of("transition", "pitch", 2.0, 0.5, 0.2, damp=0.1, airspeed_mps=12.0)])))
    sc = parse_scenario(validation.plan(gf).scenario_text, "v.toml")
    assert [s.hold_airspeed_mps for s in sc.steps if s.action == "transition"] == [12.0]


def _gains_file(tmp_path, name, entries, prov=None):
    path = tmp_path / name
    path.write_text(gainsfile.dumps(entries, prov))
    return gainsfile.load(path)


@pytest.mark.parametrize("opts, message", [
    ({"modes": ("transition",)}, r"no transition gains to validate \(the file has quad/roll\)"),
    ({"axes": ("pitch",)}, r"no pitch gains to validate in quad \(the file has quad/roll\)"),
    ({"modes": ("quad",), "axes": ("roll", "pitch")}, r"no quad/pitch gains to validate"),
    ({"against": "other.toml"}, r"other.toml: no such gains file"),
])
def test_bad_requests_are_one_line_before_anything_flies(tmp_path, opts, message):
    gf = _gains_file(tmp_path, "g.toml", [gainsfile.GainsEntry.of("quad", "roll", 2.0, 0.3, 0.1, damp=0.1)])
    with pytest.raises((ValidationError, gainsfile.GainsFileError), match=message) as err:
        validation.plan(gf, ValidationOptions(**opts))
    assert "\n" not in str(err.value)


def test_another_axis_set_and_a_baseline_without_the_steps(tmp_path):
    yaw = _gains_file(tmp_path, "yaw.toml", [gainsfile.GainsEntry.of("quad", "yaw", 1.0, 0.1, 0.0)])
    with pytest.raises(ValidationError, match="validation flies roll and pitch steps; the file has yaw gains"):
        validation.plan(yaw)
    tuned = _gains_file(tmp_path, "t.toml", [gainsfile.GainsEntry.of("quad", "roll", 2.0, 0.3, 0.1),
                                             gainsfile.GainsEntry.of("quad", "pitch", 2.0, 0.3, 0.1)])
    _gains_file(tmp_path, "other.toml", [gainsfile.GainsEntry.of("quad", "roll", 1.0, 0.1, 0.0)])
    with pytest.raises(ValidationError, match=r"other.toml: the baseline gains file has no quad/pitch gains"):
        validation.plan(tuned, ValidationOptions(against=str(tmp_path / "other.toml")))
    # relative to the tuned file's folder, and its gains are the baseline
    p = validation.plan(tuned, ValidationOptions(against="other.toml", axes=("roll",)))
    assert p.baseline[("quad", "roll")] == Gains(1.0, 0.1, 0.0) and p.baseline_name == "other.toml"


def test_options_are_checked():
    with pytest.raises(ValidationError, match="cannot validate mode 'cruise'"):
        ValidationOptions(modes=("cruise",))
    with pytest.raises(ValidationError, match="cannot validate axis 'yaw'"):
        ValidationOptions(axes=("yaw",))
    with pytest.raises(ValidationError, match="step amplitude must be within"):
        ValidationOptions(amplitude=2.0)


# -- comparison and predictions -----------------------------------------------------------


def _flights(tuned_files, tmp_path, tuned_gains=None):
    model, gains, result = tuned_files
    gf = gainsfile.load(gains)
    p = validation.plan(gf, ValidationOptions(modes=("quad",), axes=("roll",)))
    roll = _loop(model, "quad", "roll")
    tg = tuned_gains or result.axis("quad", "roll").tuned.gains
    for name, g in (("baseline", PAPER_MANUAL["roll"]), ("tuned", tg)):
        f = Flight()
        f.idle(20, FlightMode.HOVER, Regime.QUAD)
        f.step(roll, g, axis="roll", mode=FlightMode.HOVER, regime=Regime.QUAD)
        f.write(tmp_path / f"{name}.mcap")
    steps = [comparison.steps_from_log(tmp_path / f"{n}.mcap") for n in ("baseline", "tuned")]
    return gf, p, steps


def test_improvement_and_a_prediction_that_matches_its_own_flight(tuned_files, tmp_path):
    gf, p, (b, t) = _flights(tuned_files, tmp_path)
    predictor = comparison.Predictor(tuned_files[0], gf)
    r = comparison.compare(p, b, t, predictor=predictor, gains_path=gf.path)
    (a,) = r.axes
    expect = {}
    for m in ("overshoot_pct", "rise_time", "peak_time"):
        bm, tm = a.baseline.metrics[m], a.tuned.metrics[m]
        assert math.isfinite(bm) and math.isfinite(tm) and bm > 0
        expect[m] = 100 * (bm - tm) / bm
        assert a.improvement_pct[m] == pytest.approx(expect[m])
    # these "flights" were flown by the surrogate: the prediction is the flight (to float32)
    assert a.predicted_tuned.rms_error < 1e-6 and a.predicted_baseline.rms_error < 1e-6
    for m in ("overshoot_pct", "rise_time", "peak_time"):
        assert abs(a.prediction_error(m)) < 1e-3
    assert "model quad/roll of model.json" in a.prediction_note
    doc = json.loads(json.dumps(r.to_json(), allow_nan=False))
    assert doc["paper_improvement_pct"] == {"overshoot_pct": 58.5, "rise_time": 74.0, "peak_time": 65.0}
    # tuned better on the paper's three metrics (an overshoot as low as the baseline's counts)
    flown = {m: (a.baseline.metrics[m], a.tuned.metrics[m]) for m in expect}
    beats = all(tm < bm or (m == "overshoot_pct" and tm == bm) for m, (bm, tm) in flown.items())
    assert doc["results"][0]["beats_baseline"] is beats and a.beats_baseline is beats
    assert doc["mean_improvement_pct"]["rise_time"] == pytest.approx(expect["rise_time"])   # one axis
    png = validation.figures(r, tmp_path / "fig")
    assert [x.name for x in png] == ["step-roll.png"] and png[0].read_bytes()[:4] == b"\x89PNG"


def test_flown_gains_must_be_those_pushed(tuned_files, tmp_path):
    gf, p, (b, t) = _flights(tuned_files, tmp_path, tuned_gains=Gains(1.0, 0.1, 0.1))
    with pytest.raises(ValidationError, match=r"the tuned flight's quad/roll step flew kp/ki/kd 1/0.1/0.1, not the"):
        comparison.compare(p, b, t)
    with pytest.raises(ValidationError, match=r"the baseline flight has no quad/roll step in its log \(steps found: none\)"):
        comparison.compare(p, [], t)


def test_wrong_model_file_is_refused(tuned_files, tmp_path):
    _, gains, _ = tuned_files
    other = write_model_file(tmp_path / "model.json", {"quad/roll": "arx"})  # another file, another hash
    with pytest.raises(ValidationError, match="this is not the model the gains were tuned on"):
        comparison.load_predictor(gainsfile.load(gains), ValidationOptions(model=other))
    # found through the provenance but not beside the file: no predictions, and why
    lone = tmp_path / "lone.toml"
    lone.write_text(gains.read_text())
    pred, note = comparison.load_predictor(gainsfile.load(lone), ValidationOptions())
    assert pred is None and "not the model the gains were tuned on" in note  # tmp_path/model.json is another model


@pytest.mark.parametrize("b, t, imp, verdict", [
    (10.0, 4.0, 60.0, "better"), (0.0, 0.0, None, "equal"), (0.0, 3.0, None, "worse"),
    (math.inf, 0.3, None, "better"), (0.3, math.inf, None, "worse"), (2.0, 3.0, -50.0, "worse"),
    (math.inf, math.inf, None, "equal"), (0.500, 0.504, -0.8, "equal"),  # within a control period: equal
])
def test_improvement_definition(b, t, imp, verdict):
    got = comparison.improvement(b, t)
    assert got == (pytest.approx(imp) if imp is not None else None)
    assert comparison.verdict(b, t, "rise_time") == verdict


# -- in the SIL ----------------------------------------------------------------------------


@pytest.mark.sil
def test_validation_flies_both_sessions_with_gains_pushed_over_mavlink(tuned_files, tmp_path):
    model, gains, result = tuned_files
    opts = ValidationOptions(modes=("quad",), axes=("roll",), settle_s=1.0)
    r = validation.validate(gains, tmp_path / "val", opts)
    baseline, tuned = r.flights
    assert baseline.ok and tuned.ok
    tg = result.axis("quad", "roll").tuned.gains
    assert tuned.pushed["Q_RLL_P"] == pytest.approx(tg.kp, rel=1e-6)
    assert baseline.pushed["Q_RLL_P"] == pytest.approx(1.5) and "Q_RLL_DAMP" in tuned.pushed
    (a,) = r.axes
    assert a.label == "quad/roll" and a.baseline.complete and a.tuned.complete
    assert a.tuned.gains.kp == pytest.approx(tg.kp, rel=1e-6)  # the ctrl records say so too
    assert a.baseline.amplitude == pytest.approx(0.2) and abs(a.baseline.initial_error) < 0.02
    for s in (a.baseline, a.tuned):
        assert all(math.isfinite(s.metrics[m]) for m in ("overshoot_pct", "peak_time"))
    assert a.predicted_tuned is not None and math.isfinite(a.predicted_tuned.rms_error)
    doc = json.loads((tmp_path / "val" / "validation.json").read_text())
    assert doc["results"][0]["mode"] == "quad" and doc["flights"][1]["name"] == "tuned"
    assert (tmp_path / "val" / "tuned" / "session.mcap").exists()
    print(f"\nSIL quad/roll: manual {dict((k, round(a.baseline.metrics[k], 3)) for k in comparison.PAPER_METRICS)}"
          f" tuned {dict((k, round(a.tuned.metrics[k], 3)) for k in comparison.PAPER_METRICS)}"
          f" improvement {dict(a.improvement_pct)}")


def test_a_named_mode_flies_the_axes_it_has(tmp_path):
    gf = _gains_file(tmp_path, "g.toml", [gainsfile.GainsEntry.of("quad", "roll", 2.0, 0.3, 0.1),
                                          gainsfile.GainsEntry.of("quad", "pitch", 2.0, 0.3, 0.1),
                                          gainsfile.GainsEntry.of("fw", "roll", 2.0, 0.3, 0.1)])
    assert validation.select_steps(gf, ("fw",), None) == (("fw", "roll"),)
    assert validation.select_steps(gf, None, ("pitch",)) == (("quad", "pitch"),)
    assert validation.select_steps(gf, None, None) == (("quad", "roll"), ("quad", "pitch"), ("fw", "roll"))


def test_the_steps_fly_in_the_turbulence_asked_for():
    steps = (("quad", "roll"), ("fw", "pitch"))
    assert parse_scenario(validation.validation_scenario(steps), "v.toml").wind.turbulence == "none"
    sc = parse_scenario(validation.validation_scenario(steps, turbulence="light"), "v.toml")
    assert sc.wind.turbulence == "light"
    with pytest.raises(validation.ValidationError, match="turbulence must be one of"):
        validation.ValidationOptions(turbulence="gale")


def test_a_method_design_the_autopilot_would_refuse_is_not_flown_and_said_so():
    from qpsil.methodflights import method_pushes

    steps = (("quad", "roll"), ("quad", "pitch"))
    zn = {("quad", "roll"): (Gains(2.75, 19.9, 0.23), "classic ZN"), ("quad", "pitch"): (Gains(2.4, 7.1, 0.2), "")}
    base = {k: Gains(1.5, 0.08, 0.0) for k in steps}
    ((name, pushed, notes),) = method_pushes({"ziegler-nichols": zn}, ["ziegler-nichols"], steps, base, {}, {})
    assert notes == {"quad/roll": "its ki 19.9 is beyond the range 0..10: the autopilot refuses it, not flown"}
    assert pushed.by_key()[("quad", "roll")].gains.pid() == base[("quad", "roll")]  # the baseline flies there
    assert pushed.by_key()[("quad", "pitch")].gains.ki == pytest.approx(7.1)


def test_in_turbulence_each_step_is_flown_three_times_and_judged_on_the_mean():
    from qpsil.ensemble import averaged, repeats_for

    steps = (("quad", "roll"), ("quad", "pitch"))
    sc = parse_scenario(validation.validation_scenario(steps, turbulence="light", repeats=repeats_for("light")), "v")
    assert [s.axis for s in sc.steps if s.action == "test"] == ["roll"] * 3 + ["pitch"] * 3
    assert repeats_for("none") == 1
    t = np.arange(400) * 0.01
    clean = 0.2 * (1.0 - np.exp(-t / 0.1))
    gust = 0.006 * np.sin(2 * np.pi * 0.7 * t)

    def flown(y, test_id):
        m = judged(step_metrics(t, y, 0.2, tail=0.25).as_dict())
        return FlownStep("quad", "roll", test_id, 10.0 * test_id, 0.2, 0.0, 0.0, t, y, np.full_like(y, 0.2),
                         np.zeros_like(y), Gains(2, 0.1, 0.3, 0.1), MappingProxyType(m), True)

    reps = [flown(clean + gust, 1), flown(clean - gust, 2), flown(clean, 3)]
    assert all(not math.isfinite(s.metrics["settling_time"]) for s in reps[:2])  # one step: the gust decides
    (mean,) = averaged(reps)
    assert mean.repeats == 3 and mean.metrics["settling_time"] == pytest.approx(0.39, abs=0.02)
    assert averaged(reps[:1]) == reps[:1]
    with pytest.raises(validation.ValidationError, match="different gains"):
        averaged([reps[0], dataclasses.replace(reps[1], gains=Gains(3, 0.1, 0.3, 0.1))])


# the supervisor tests' short hover, in light turbulence
SHORT_FLIGHT = SHORT.replace('name = "short"', 'name = "short"\n\n[wind]\nnorth_mps = 1.0\nturbulence = "light"')


@pytest.mark.sil
def test_a_push_before_the_release_leaves_the_log_byte_for_byte(tmp_path, monkeypatch):
    """Validation's flights: gains pushed over MAVLink to the paused lockstep
    autopilot, then the flight. The push is a conversation on the wall clock
    (its pace, its heartbeats, the ground station leaving), yet one seed gives
    one file: the seed decides the log, not the machine (nor what the folder
    held from a flight before)."""
    from sil.scenario import parse_scenario
    from sil.supervisor import Session, SessionConfig, run_cancellable

    gains = gainsfile.parse(tomllib.loads(gainsfile.dumps([
        gainsfile.GainsEntry.of("quad", "roll", 2.1, 0.3, 0.12, damp=0.1),
        gainsfile.GainsEntry.of("quad", "pitch", 2.2, 0.25, 0.11, damp=0.1)])))
    scenario = parse_scenario(SHORT_FLIGHT, "short.toml")
    logs, pushed = [], []
    from qpsil.paramclient import ParamClient

    pump = ParamClient._pump
    for k in range(2):
        if k:  # the second push at a slow machine's pace: over two wall seconds longer
            monkeypatch.setattr(ParamClient, "_pump", lambda self, deadline: (time.sleep(0.05), pump(self, deadline))[1])
        got: dict[str, float] = {}
        # into the same folder: the first flight's saved parameters must not carry over
        cfg = SessionConfig(scenario=scenario, out_dir=tmp_path / "s", lockstep=True, seed=3,
                            gcs_targets=(), live=False)
        session = Session(cfg, before_release=validation.push_hook(gains, got))
        (res,) = run_cancellable(lambda: asyncio.gather(session.run()))
        assert res.ok, res.reason
        logs.append(Path(res.log_path).read_bytes())
        pushed.append(got)
    assert pushed[0] == pushed[1] and pushed[0]["Q_RLL_P"] == pytest.approx(2.1)
    assert logs[0] == logs[1]
