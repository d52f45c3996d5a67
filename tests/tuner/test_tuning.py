"""tuner.tuning: model choice, DE and comparison designs on one model and
cost, the frozen results and the gains file with provenance."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from autopilot.config import PARAMS
from kernel import gainsfile
from kernel.gains import Gains
from sysid import modelfile
from sysid.arx import ArxModel
from sysid.errors import ModelFileError
from sysid.narx import RegressorLayout
from tuner import tuning
from tuner.baselines import PAPER_MANUAL
from tuner.cost import NOMINAL, Robustness
from tuner.de import DESettings
from tuner.errors import TunerError

from .synthmodels import write_model_file

DEFAULTS = {p.name: p.default for p in PARAMS}

FAST = tuning.TuneOptions(de=DESettings(population=8, generations=6, seed=3))


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    """quad roll and pitch (RBF), fixed-wing roll (ARX only)."""
    path = tmp_path_factory.mktemp("models") / "models.json"
    return write_model_file(path, {"quad/roll": "rbf", "quad/pitch": "rbf", "fw/roll": "arx"},
                            training={"quad/pitch": {"damp": 0.15}})


@pytest.fixture(scope="module")
def tuned(model_path):
    return tuning.tune_file(model_path, options=FAST)


# -- model choice --------------------------------------------------------------------


def test_covers_the_modes_and_axes_of_its_per_mode_models(model_path):
    mf, _ = tuning.load_model_file(model_path)
    assert tuning.coverage(mf) == {"quad": ("roll", "pitch"), "fw": ("roll",)}
    choices = tuning.select_models(mf)
    assert [(c.label, c.key, c.kind, c.scope) for c in choices] == [
        ("quad/roll", "quad/roll", "rbf", "per-mode"), ("quad/pitch", "quad/pitch", "rbf", "per-mode"),
        ("fw/roll", "fw/roll", "arx", "per-mode")]
    assert "no tuner marker" in choices[0].reason
    assert choices[2].arx_key == "fw/roll"  # an ARX model is its own ARX design model
    assert choices[0].arx_key is None


def test_unified_model_covers_every_mode_and_per_mode_is_preferred(tmp_path):
    path = write_model_file(tmp_path / "m.json", {"quad/roll": "rbf", "unified/roll": "arx"})
    mf, _ = tuning.load_model_file(path)
    auto = {c.mode: (c.key, c.scope) for c in tuning.select_models(mf)}
    assert auto == {"quad": ("quad/roll", "per-mode"), "transition": ("unified/roll", "unified"),
                    "fw": ("unified/roll", "unified")}
    # the ARX design of quad/roll uses the unified ARX model when the mode has none of its own
    quad = tuning.select_models(mf, modes=["quad"])[0]
    assert quad.arx_key == "unified/roll"
    unified = tuning.select_models(mf, modes=["quad"], prefer="unified")[0]
    assert unified.key == "unified/roll" and "--prefer unified" in unified.reason
    with pytest.raises(TunerError, match=r"no model for fw/roll \(a fw/... model"):
        tuning.select_models(mf, modes=["fw"], prefer="per-mode")


def test_the_files_marker_decides(tmp_path):
    path = write_model_file(tmp_path / "m.json", {"quad/roll": "rbf", "unified/roll": "arx"},
                            meta={tuning.MARKER_KEY: {"quad/roll": "unified/roll"}})
    mf, _ = tuning.load_model_file(path)
    (c,) = tuning.select_models(mf, modes=["quad"])
    assert c.key == "unified/roll" and "marked" in c.reason
    bad = write_model_file(tmp_path / "b.json", {"quad/roll": "rbf"},
                           meta={tuning.MARKER_KEY: {"quad/roll": "quad/pitch"}})
    with pytest.raises(TunerError, match=r"names 'quad/pitch' for quad/roll, which is not a model"):
        tuning.select_models(tuning.load_model_file(bad)[0])


@pytest.mark.parametrize("kw, message", [
    ({"modes": ["transition"]}, r"no model covers transition \(models: quad/roll, quad/pitch, fw/roll\)"),
    ({"modes": ["fw"], "axes": ["pitch"]}, r"no model for fw/pitch"),
    ({"modes": ["hover"]}, r"cannot tune mode 'hover': choose from quad, transition, fw"),
    ({"axes": ["yaw"]}, r"cannot tune axis 'yaw': choose from roll, pitch"),
])
def test_a_mode_or_axis_the_file_lacks_is_one_line(model_path, kw, message):
    mf, _ = tuning.load_model_file(model_path)
    with pytest.raises(TunerError, match=message) as err:
        tuning.select_models(mf, **kw)
    assert "\n" not in str(err.value)


# -- the surrogate ---------------------------------------------------------------------


def _arx(outputs, inputs, b_extra=0.0):
    m, k = len(outputs), len(inputs)
    a = np.zeros((m, m, 2))
    b = np.zeros((m, k, 1))
    for i in range(m):
        a[i, i] = (-1.9, 0.9)
        b[i, i, 0] = 0.002
        if k > m:
            b[i, -1, 0] = b_extra
    return ArxModel(RegressorLayout(tuple(outputs), tuple(inputs), 2, 1, 0.01), a, b, np.zeros(m))


def test_joint_model_holds_the_other_axis_and_unified_model_its_airspeed():
    model = _arx(("roll", "pitch"), ("roll_cmd", "pitch_cmd", "airspeed"))
    loop = tuning.build_loop(model, "fw", "pitch", tuning.TuneOptions(), airspeed=18.0)
    assert loop.tuned == "pitch" and loop.hold == {"roll": PAPER_MANUAL["roll"]}
    assert loop.scheduling == {"airspeed": 18.0}
    current = tuning.build_loop(model, "fw", "pitch", tuning.TuneOptions(hold="current"), airspeed=0.0)
    assert current.hold["roll"] == tuning.current_gains("fw", "roll")[0]
    # the autopilot's PID limits and derivative filter, not the PID class defaults by accident
    from autopilot.attitude import D_CUTOFF_HZ, OUT_LIMIT
    assert (loop.out_min, loop.out_max) == (-OUT_LIMIT, OUT_LIMIT)
    assert loop.pid.d_cutoff_hz == D_CUTOFF_HZ
    with pytest.raises(TunerError, match=r"inputs \['flap'\] that the tuner cannot hold"):
        tuning.build_loop(_arx(("roll",), ("roll_cmd", "flap")), "quad", "roll", tuning.TuneOptions(), airspeed=0)
    with pytest.raises(TunerError, match="no pitch loop"):
        tuning.build_loop(_arx(("roll",), ("roll_cmd",)), "quad", "pitch", tuning.TuneOptions(), airspeed=0)


def test_unified_model_is_tuned_at_each_modes_airspeed(tmp_path):
    # airspeed enters additively here, so the operating point changes the trim the PID must hold
    path = modelfile.save(tmp_path / "u.json", {"unified/roll": _arx(("roll",), ("roll_cmd", "airspeed"), 1e-5)})
    options = tuning.TuneOptions(de=DESettings(population=6, generations=2), compare=(),
                                 airspeed={"transition": 12.5})
    result = tuning.tune_file(path, modes=["transition", "fw"], options=options)
    assert [a.airspeed_mps for a in result.axes] == [12.5, 18.0]
    entries = result.gains_entries()
    assert [e.airspeed_mps for e in entries] == [12.5, 18.0]
    assert result.axes[0].tuned.prediction.cost != result.axes[1].tuned.prediction.cost


def test_trim_and_airspeed_from_the_training_record(tmp_path):
    trims = {"fw pitch sweep (test 11, s.mcap 390.0-450.0 s)": {"pitch_cmd": -0.07, "roll_cmd": 0.03},
             "fw pitch doublet (test 12, s.mcap 455.0-461.0 s)": {"pitch_cmd": -0.09, "roll_cmd": 0.03},
             "transition pitch sweep (test 7, s.mcap)": {"pitch_cmd": -0.5}}
    path = write_model_file(tmp_path / "m.json", {"fw/pitch": "arx", "unified/pitch": "arx"},
                            training={"fw/pitch": {"trim": trims, "airspeed_mps": 18.216},
                                      "unified/pitch": {"airspeed_mps": {"quad": 0.02, "transition": 11.3,
                                                                         "fw": 18.2}}})
    mf, _ = tuning.load_model_file(path)
    fw, tr = tuning.select_models(mf, modes=["fw", "transition"], axes=["pitch"])
    assert tuning.trim_command(fw.entry, "fw", "pitch") == pytest.approx(-0.08)
    assert tuning.trim_command(fw.entry, "quad", "pitch") == 0.0
    assert tuning.operating_airspeed(fw, tuning.TuneOptions()) == 18.22
    assert tr.scope == "unified" and tuning.operating_airspeed(tr, tuning.TuneOptions()) == 11.3
    assert tuning.operating_airspeed(tr, tuning.TuneOptions(airspeed={"transition": 12.0})) == 12.0
    result = tuning.tune_file(path, modes=["fw"], options=FAST)
    (a,) = result.axes
    assert a.trim_cmd == pytest.approx(-0.08) and a.airspeed_mps == 18.22
    loop = tuning.build_loop(fw.model, "fw", "pitch", FAST, airspeed=18.22, trim_cmd=a.trim_cmd)
    assert (loop.out_min, loop.out_max) == (pytest.approx(-0.92), pytest.approx(1.08))  # the absolute clip, shifted
    assert result.provenance()["fw_pitch_trim_cmd"] == pytest.approx(-0.08)


# -- tuning ----------------------------------------------------------------------------


def test_every_method_on_the_same_model_and_cost(tuned):
    assert [a.label for a in tuned.axes] == ["quad/roll", "quad/pitch", "fw/roll"]
    for a in tuned.axes:
        assert [m.method for m in a.methods] == ["manual", "current", "ziegler-nichols", "arx", "de"]
        # the paper's Table 7, and the autopilot's parameter defaults (<Q|F>_<RLL|PIT>_<P|I|D>)
        assert a.method("manual").gains == {"roll": Gains(1.5, 0.08, 0.0), "pitch": Gains(0.5, 0.08, 0.0)}[a.axis]
        base = a.mode[0].upper() + "_" + {"roll": "RLL", "pitch": "PIT"}[a.axis]
        current = a.method("current").gains
        assert np.array_equal(np.float32(current.as_array()), [np.float32(DEFAULTS[f"{base}_{t}"]) for t in "PID"])
        for m in a.methods:
            if m.gains is None:
                assert m.prediction is None and m.note  # says why not
                assert math.isnan(m.cost)
            else:
                # each prediction is the cost DE minimised (margins included), recomputed for these gains
                loop = tuning.build_loop(tuning.select_models(tuning.load_model_file(tuned.model_path)[0],
                                                              modes=[a.mode], axes=[a.axis])[0].model,
                                         a.mode, a.axis, FAST, airspeed=a.airspeed_mps)
                assert tuning.predict(loop, m.gains, margin=FAST.margin).cost == pytest.approx(m.cost, rel=1e-12)
                assert set(m.prediction.margins) == {"gain_db", "phase_deg", "delay_s", "stable"}
                assert m.prediction.decides in m.prediction.terms
        assert a.tuned.cost <= a.method("manual").cost
        assert a.de.history.best_cost[-1] == pytest.approx(a.de.cost)


def test_arx_design_uses_the_arx_model_or_says_it_linearised(tuned):
    assert "on the ARX model fw/roll" in tuned.axis("fw", "roll").method("arx").note
    assert "linearised at trim (no ARX model of quad/roll" in tuned.axis("quad", "roll").method("arx").note


def test_tuned_gains_are_float32_and_scored_as_rounded(tuned):
    for a in tuned.axes:
        g = a.tuned.gains
        raw = a.de.gains
        for v, r in zip((g.kp, g.ki, g.kd), (raw.kp, raw.ki, raw.kd)):
            assert np.float32(v) == np.float32(r)   # the float32 of DE's optimum: what the autopilot stores
            assert repr(v) == str(np.float32(v))    # written as that float32's shortest text
        assert a.tuned.cost == pytest.approx(a.de.cost, rel=1e-5, abs=1e-6)
        box = np.array(a.bounds.as_tuple())  # the plant's box, within the autopilot's ranges
        assert a.bounds.source == "plant" and np.all(box[:, 1] <= [10.0, 10.0, 2.0])
        assert np.all(g.as_array() >= box[:, 0]) and np.all(g.as_array() <= box[:, 1] + 1e-6)


def test_paper_bounds_keep_the_papers_box_and_say_when_a_gain_sits_on_it(model_path):
    paper = tuning.tune_file(model_path, modes=["quad"], axes=["roll"],
                             options=dataclasses.replace(FAST, bounds="paper", compare=()))
    a = paper.axes[0]
    assert a.bounds.as_tuple() == ((0.0, 5.0), (0.0, 1.0), (0.0, 1.0)) and a.bounds.source == "paper"
    g = a.tuned.gains
    for name, value, (lo, hi) in zip(("kp", "ki", "kd"), g.as_array(), a.bounds.as_tuple()):
        if value >= hi - 0.005 * (hi - lo):
            assert any(n.startswith(f"{name} = ") and "upper bound" in n for n in a.bound_notes)
    doc = a.to_json()
    assert doc["bounds"]["source"] == "paper" and doc["on_bounds"] == list(a.bound_notes)


def test_a_held_step_corrects_the_model_and_is_recorded(model_path):
    from tests.tuner.test_stepfit import held_step_of

    mf, _ = tuning.load_model_file(model_path)
    choice = tuning.select_models(mf, modes=["quad"], axes=["roll"])[0]
    loop = tuning.build_loop(choice.model, "quad", "roll", FAST, airspeed=0.0)
    step = held_step_of(loop, Gains(2.0, 0.2, 0.3), load=(-1.5, 4.0))
    r = tuning.tune_file(model_path, modes=["quad"], axes=["roll"], options=dataclasses.replace(FAST, compare=()),
                         held={"quad/roll": [step]})
    cal = r.axes[0].calibration
    assert cal.steps == 1 and cal.rms_after < 0.2 * cal.rms_before
    assert cal.load.gain / cal.load.tau == pytest.approx(-1.5 / 4.0, rel=0.2)
    prov = r.provenance()
    assert tuning.calibration_from(prov, "quad", "roll").load == cal.load
    assert tuning.calibration_from(prov, "quad", "pitch").is_identity


def test_damper_and_airspeed_per_entry(tuned):
    by = {(e.mode, e.axis): e for e in tuned.gains_entries()}
    assert by[("quad", "pitch")].gains.damp == 0.15  # recorded by the model's training
    assert tuned.axis("quad", "pitch").damp_source == "model file"
    assert by[("quad", "roll")].gains.damp == tuning.current_gains("quad", "roll")[1]
    assert tuned.axis("quad", "roll").damp_source == "autopilot default"
    assert by[("quad", "roll")].airspeed_mps is None
    assert by[("fw", "roll")].airspeed_mps == 18.0


def test_gains_file_round_trips_with_provenance(tuned, model_path, tmp_path):
    path = tuned.write_gains(tmp_path / "gains.toml")
    gf = gainsfile.load(path, expect_axes={"roll", "pitch"})
    assert gf.gains == tuned.gains_entries()
    p = gf.provenance
    assert p["model_sha256"] == modelfile.sha256_file(model_path)
    assert p["model_file"] == "models.json" and p["seed"] == 3
    assert (path.parent / p["model_path"]).resolve() == model_path.resolve()  # validation finds it from here
    assert (p["de_population"], p["de_generations"], p["de_strategy"]) == (8, 6, "rand1bin")
    assert p["de_kp_bounds"] == [0.0, 5.0] and p["qpsil_version"] == tuning.qpsil_version()
    assert p["quad_roll_cost"] == tuned.axis("quad", "roll").tuned.cost
    assert p["fw_roll_model"] == "fw/roll (arx, per-mode)"
    assert p["quad_pitch_pred_overshoot_pct"] == tuned.axis("quad", "pitch").tuned.metric("overshoot_pct")
    assert p["cost"] == "tuner.cost robust step cost" and p["cost_robustness"] == str(Robustness())
    assert "time" not in " ".join(p)  # no clock in the file: same inputs, same bytes
    doc = json.loads(json.dumps(tuned.to_json(), allow_nan=False))
    assert doc["results"][0]["methods"][-1]["method"] == "de"
    assert len(doc["results"][0]["de"]["best_cost"]) == FAST.de.generations + 1


def test_gains_file_is_written_atomically(tuned, tmp_path):
    path = tuned.write_gains(tmp_path / "gains.toml")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gains.toml"]   # no temporary file left
    with pytest.raises(TunerError, match=r"gains.toml/x.toml: cannot write") as err:
        tuned.write_gains(path / "x.toml")   # a file is not a directory
    assert "\n" not in str(err.value)
    assert gainsfile.load(path).gains == tuned.gains_entries()


def test_same_model_and_seed_same_gains_file(model_path, tuned):
    again = tuning.tune_file(model_path, options=FAST)
    assert again.gains_toml() == tuned.gains_toml()
    other = tuning.tune_file(model_path, modes=["quad"], axes=["roll"],
                             options=tuning.TuneOptions(de=DESettings(population=8, generations=6, seed=4)))
    assert other.gains_toml() != tuned.gains_toml()


def test_paper_settings_by_default_and_progress_per_generation(model_path):
    seen = []
    result = tuning.tune_file(model_path, modes=["fw"], options=tuning.TuneOptions(compare=()),
                              progress=lambda label, g, n, best: seen.append((label, g, n, best)))
    (a,) = result.axes
    box = a.bounds
    assert a.de.evaluations == 20 * 51
    assert a.de.settings == dataclasses.replace(DESettings(), kp_bounds=box.kp, ki_bounds=box.ki, kd_bounds=box.kd)
    assert [s[1] for s in seen] == list(range(51)) and {s[0] for s in seen} == {"fw/roll"}
    assert [m.method for m in a.methods] == ["de"]
    # stopping from the progress callback keeps the best so far
    stopped = tuning.tune_file(model_path, modes=["fw"], options=tuning.TuneOptions(compare=()),
                               progress=lambda label, g, n, best: g >= 3)
    assert stopped.axes[0].de.stopped_early and "stopped early" in stopped.axes[0].tuned.note


# -- bad input ---------------------------------------------------------------------------


@pytest.mark.parametrize("bounds, message", [
    ({"kp_bounds": (5.0, 0.0)}, r"DE bound kp_bounds = \(5.0, 0.0\) is inverted"),
    ({"ki_bounds": (0.5, 0.5)}, r"DE bound ki_bounds = \(0.5, 0.5\) is empty"),
])
def test_inverted_or_empty_bounds(bounds, message):
    with pytest.raises(TunerError, match=message):
        tuning.TuneOptions(de=DESettings(**bounds))


def test_bad_options_are_one_line():
    with pytest.raises(TunerError, match="hold must be one of manual, current"):
        tuning.TuneOptions(hold="paper")
    with pytest.raises(TunerError, match="operating airspeed given for unknown mode 'cruise'"):
        tuning.TuneOptions(airspeed={"cruise": 18.0})
    with pytest.raises(TunerError, match="unknown comparison method 'pso'"):
        tuning.TuneOptions(compare=("pso",))
    with pytest.raises(TunerError, match="TuneOptions.robustness must be a Robustness"):
        tuning.TuneOptions(robustness=0.2)
    with pytest.raises(TunerError, match="bounds must be one of plant, paper"):
        tuning.TuneOptions(bounds="wide")
    with pytest.raises(TunerError, match="bounds from the plant need margins"):
        tuning.TuneOptions(margin=None)


def test_robust_metrics_are_reported_and_nominal_robustness_is_the_model_alone(model_path, tuned):
    de = tuned.axis("quad", "roll").tuned
    p = de.prediction
    assert p.scored["overshoot_pct"] >= p.metrics["overshoot_pct"]  # the worst plant's: tests/tuner/test_cost.py
    doc = de.to_json()
    assert doc["scored"]["overshoot_pct"] == p.scored["overshoot_pct"] and doc["decides"] == p.decides
    assert sum(doc["terms"].values()) == pytest.approx(p.cost)
    plain = tuning.tune_file(model_path, modes=["quad"], axes=["roll"],
                             options=dataclasses.replace(FAST, robustness=NOMINAL))
    q = plain.axes[0].method("manual").prediction
    m = tuned.axis("quad", "roll").method("manual").prediction
    assert q.metrics == pytest.approx(m.metrics, rel=1e-9) and q.cost <= m.cost
    assert q.scored["overshoot_pct"] == pytest.approx(q.metrics["overshoot_pct"])


def test_model_file_of_another_version_or_missing(model_path, tmp_path):
    doc = json.loads(model_path.read_text())
    doc["version"] = 2
    wrong = tmp_path / "v2.json"
    wrong.write_text(json.dumps(doc))
    with pytest.raises(ModelFileError, match=r"v2.json: model file version 2 is not supported"):
        tuning.tune_file(wrong, options=FAST)
    with pytest.raises(ModelFileError, match="nope.json"):
        tuning.tune_file(tmp_path / "nope.json", options=FAST)


def test_predictions_say_where_they_leave_the_identified_range(tuned):
    a = tuned.axis("quad", "roll")
    model_range = tuning.select_models(tuning.load_model_file(tuned.model_path)[0], modes=["quad"],
                                       axes=["roll"])[0].model.ranges
    lo, hi = model_range["roll"]
    y = a.tuned.prediction.y
    frac = float(np.mean((y < lo) | (y > hi)))
    assert hi < 0.2  # the synthetic sweep stays well inside the 0.2 rad step, as Table 2's do
    assert a.tuned.prediction.outside["roll"] == pytest.approx(frac)
    assert tuned.to_json()["results"][0]["methods"][-1]["outside_identified_range"]["roll"] == pytest.approx(frac)


def test_a_held_step_no_stabilising_design_survives_is_not_used_and_said_so(model_path, monkeypatch):
    """A single held step in gusts can fit a load that leaves no design with
    the margins (measured: hover pitch in light turbulence, +10.6/rad over
    141 s): the model as identified is tuned on, and the notes say why."""
    from tests.tuner.test_stepfit import held_step_of

    mf, _ = tuning.load_model_file(model_path)
    choice = tuning.select_models(mf, modes=["quad"], axes=["roll"])[0]
    loop = tuning.build_loop(choice.model, "quad", "roll", FAST, airspeed=0.0)
    step = held_step_of(loop, Gains(2.0, 0.2, 0.3), load=(-1.5, 4.0))
    real = tuning.search_bounds

    def no_design_when_corrected(loop, options, mode, axis):
        if loop.loads:  # the corrected model (its flight-path load)
            raise TunerError("no P or PD design keeps the margins")
        return real(loop, options, mode, axis)

    monkeypatch.setattr(tuning, "search_bounds", no_design_when_corrected)
    r = tuning.tune_file(model_path, modes=["quad"], axes=["roll"], options=dataclasses.replace(FAST, compare=()),
                         held={"quad/roll": [step]})
    a = r.axes[0]
    assert a.calibration.is_identity and a.bounds.source == "plant"
    assert any("held-step correction" in n and "not used" in n for n in a.bound_notes), a.bound_notes
