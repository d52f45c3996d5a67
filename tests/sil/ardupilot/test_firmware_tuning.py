"""ArduPilot's own loops tuned on the firmware: qpsil's model of them
checked against ArduPlane SITL with stock gains, QAUTOTUNE completing as
documented, and ``qpsil autotune --autopilot ardupilot`` end to end on a
reduced option set. Needs $QPSIL_ARDUPILOT."""

import json

import pytest

from qpsil import apdata, apidentify
from qpsil.apflights import SHAPING_OFF, flown_steps, fly
from qpsil.aptuning import model_check
from qpsil.cli import main
from sil.scenario import toml_step
from tests.sil.ardupilot.rig import binary
from tuner import aploops

pytestmark = pytest.mark.sil


def test_the_model_of_arducopters_loop_agrees_with_the_firmware_on_a_stock_step(tmp_path):
    binary()
    head = ('[scenario]\nname = "check"\n[params]\nSID_AXIS = 10\nSID_F_START_HZ = 0.5\nSID_F_STOP_HZ = 8.0\n'
            'SID_T_FADE_IN = 2.0\nSID_T_FADE_OUT = 1.0\n\n')
    body = (toml_step("arm") + toml_step("takeoff", height_m=10.0) + toml_step("hover", duration_s=3.0)
            + toml_step("test", axis="roll", signal="sweep", injection="output", amplitude=0.0226, duration_s=12.0)
            + toml_step("hover", duration_s=2.0)
            + toml_step("test", axis="roll", signal="doublet", injection="setpoint", amplitude=0.2, duration_s=8.0)
            + toml_step("hover", duration_s=10.0)
            + toml_step("test", axis="roll", signal="step", injection="setpoint", amplitude=0.2, duration_s=5.0)
            + toml_step("hover", duration_s=2.0) + toml_step("land"))
    res = fly("check", head + body, tmp_path / "check", extra_params=SHAPING_OFF)
    flight = apdata.read(res.log_path)
    sp = aploops.spec("quad", "roll")
    train = apidentify.tests_of(flight, modes=("quad",), axes=("roll",))
    assert [t.kind for t in train] == ["systemid", "stick"]
    ident = apidentify.identify(sp, train, train, kinds=("arx-sweep",))
    model = {"quad/roll": {"rate": ident["chosen"].model, "drift": ident["drift"]}}
    steps, params = flown_steps(res.log_path, models=model)
    assert params["Q_A_RATE_FF_ENAB"] == 0 and params["Q_A_RAT_RLL_P"] == pytest.approx(0.25)  # stock, no shaping
    (step,) = steps
    check = model_check(step.metrics, step.predicted)
    assert check["ok"], check  # rise within 10 %, overshoot within 10 % or 1 point


def test_qautotune_completes_with_its_documented_aggressiveness_and_saves(tmp_path):
    binary()
    text = ('[scenario]\nname = "qautotune"\n[params]\nQ_AUTOTUNE_AGGR = 0.1\n\n'
            + toml_step("arm") + toml_step("takeoff", height_m=10.0) + toml_step("hover", duration_s=3.0))
    watch = ("Q_A_RAT_RLL_P", "Q_A_RAT_RLL_I", "Q_A_RAT_RLL_D", "Q_A_ANG_RLL_P", "Q_A_ACCEL_R_MAX")

    async def program(session):
        await session.qautotune(("roll",), watch=watch)

    fly("tune", text, tmp_path / "tune", after_step={2: program})
    run = json.loads((tmp_path / "tune" / "summary.json").read_text())["ardupilot_tuning"][0]
    assert run["ok"] and run["result"] == "AutoTune: Success" and run.get("saved"), run
    assert 30.0 < run["tune_s"] < 600.0
    changed = [k for k in watch if abs(run["params_after"][k] - run["params_before"][k]) > 1e-6]
    assert "Q_A_RAT_RLL_P" in changed and "Q_A_ANG_RLL_P" in changed  # saved on disarm, read back


def test_autotune_on_ardupilot_end_to_end_reduced(tmp_path):
    binary()
    out = tmp_path / "at"
    assert main(["autotune", "--autopilot", "ardupilot", "--out", str(out), "--modes", "quad", "--axes", "roll",
                 "--sweep-s", "8", "--compare", "none", "--population", "8", "--generations", "4", "--quiet"]) == 0
    for name in ("collect/session.mcap", "heldout/session.mcap", "model.json", "sysid.json", "gains.toml",
                 "tune.json", "validate/validation.json", "report.md", "report.html"):
        assert (out / name).exists(), name
    val = json.loads((out / "validate" / "validation.json").read_text())
    assert set(val["pushed"]) >= {"Q_A_RAT_RLL_P", "Q_A_ANG_RLL_P"}  # pushed and read back from the vehicle
    (axis,) = val["axes"]
    assert axis["mode"] == "quad" and axis["tuned"]["metrics"]["rise_time"] is not None
    report = (out / "report.md").read_text()
    assert "stock against tuned" in report and "against the firmware" in report
    # a rerun resumes: every stage skipped
    assert main(["autotune", "--autopilot", "ardupilot", "--out", str(out), "--modes", "quad", "--axes", "roll",
                 "--sweep-s", "8", "--compare", "none", "--population", "8", "--generations", "4", "--quiet"]) == 0
    state = json.loads((out / "autotune.state.json").read_text())
    assert set(state["stages"]) == {"collect", "heldout", "sysid", "tune", "validate", "report"}
