"""``qpsil sysid``: the command line on synthetic session logs (real MCAP):
the table, the model file, figures, ranges, strictness and bad input; and
one short real SIL session flown and identified end to end."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from qpsil.cli import main
from sysid import modelfile
from sysid.modelfile import sha256_file
from tests.sysid.sessions import Session
from tuner import tuning
from tuner.tuning import MARKER_KEY


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Quad and fixed-wing roll (sweep + doublet), and a hover-only log."""
    d = tmp_path_factory.mktemp("cli")
    s = Session()
    s.collect(modes=("quad", "fw"), axes=("roll",), sweep_s=15.0)
    hover = Session()
    hover.collect(modes=("quad",), axes=("roll",), sweep_s=15.0)
    return s.write(d / "session.mcap"), hover.write(d / "hover.mcap")


def test_table_model_file_figures_and_report(logs, tmp_path, capsys):
    log, _ = logs
    out = tmp_path / "model.json"
    code = main(["sysid", str(log), "-o", str(out), "--figures", str(tmp_path / "figs"),
                 "--report", str(tmp_path / "sysid.md"), "--no-joint", "--quiet"])
    text = capsys.readouterr()
    assert code == 0, text.err
    for s in ("System identification on the validation doublets", "paper R2", "persist. R2", "n/a: integrating",
              "0.988", "0.936", "tuner models", "model file:"):
        assert s in text.out, s
    mf = modelfile.load(out)
    assert set(mf.keys()) == {"quad/roll", "quad/roll/arx", "quad/roll/paper", "fw/roll", "fw/roll/arx",
                              "fw/roll/paper", "unified/roll"}
    assert set(mf.meta[MARKER_KEY]) == {"quad/roll", "fw/roll"}
    assert sorted(p.name for p in (tmp_path / "figs").iterdir()) == ["sysid_fw_roll.png", "sysid_quad_roll.png"]
    md = (tmp_path / "sysid.md").read_text()
    assert md.startswith("| mode | axis | model |") and "Recommended models" in md


def test_mode_axis_lags_neurons_and_seed(logs, tmp_path, capsys):
    log, _ = logs
    out = tmp_path / "m.json"
    code = main(["sysid", str(log), "-o", str(out), "--mode", "fw", "--axis", "roll", "--ny", "2", "--nu", "1",
                 "--neurons", "4", "--seed", "7", "--no-unified", "--quiet"])
    assert code == 0, capsys.readouterr().err
    mf = modelfile.load(out)
    assert set(mf.keys()) == {"fw/roll", "fw/roll/arx", "fw/roll/paper"}
    assert mf["fw/roll/paper"].training["settings"]["epochs"] == 1  # the paper's one online pass
    m = mf.model("fw/roll")
    assert (m.ny, m.nu, m.structure.n_hidden) == (2, 1, 4)
    assert mf["fw/roll"].training["seed"] == 7 and "selection" not in mf["fw/roll"].training


def test_the_model_file_is_the_one_autotune_writes(logs, tmp_path, capsys):
    """``qpsil sysid LOG -o model.json --seed N`` and qpsil autotune's sysid
    stage (every mode and axis) write the same file, byte for byte: the
    report's commands regenerate the pipeline's files."""
    import shutil

    from qpsil.autotune import Autotune, AutotuneOptions

    log, _ = logs
    at = Autotune(AutotuneOptions(out_dir=tmp_path / "at", seed=2))
    at.log.parent.mkdir(parents=True)
    shutil.copyfile(log, at.log)
    at._sysid()
    out = tmp_path / "cli.json"
    code = main(["sysid", str(at.log), "-o", str(out), "--seed", "2", "--quiet"])
    assert code == 0, capsys.readouterr().err
    assert modelfile.load(out).meta["options"]["seed"] == 2
    assert out.read_bytes() == at.model.read_bytes()


def test_a_time_range_adds_data(logs, tmp_path, capsys):
    log, _ = logs
    out = tmp_path / "r.json"
    # The quad roll sweep runs from 1.5 s for 15 s: its last 5 s also as validation data.
    code = main(["sysid", str(log), "-o", str(out), "--mode", "quad", "--range", "quad:roll:11.5:16.4:validation",
                 "--no-unified", "--no-joint", "--quiet"])
    assert code == 0, capsys.readouterr().err
    mf = modelfile.load(out)
    segs = mf["quad/roll"].scores["validation"]["quad/roll"]["segments"]
    assert len(segs) == 2 and "range" in segs[1]
    assert mf.meta["ranges"] == ["quad:roll:11.5:16.4:validation"]   # the file says what it was fitted on


def test_strict_exits_1_on_warnings(logs, tmp_path, capsys):
    log, _ = logs
    code = main(["sysid", str(log), "-o", str(tmp_path / "s.json"), "--mode", "quad", "--no-unified", "--no-joint",
                 "--warn-r2", "1.5", "--strict", "--quiet"])
    text = capsys.readouterr()
    assert code == 1
    assert "warning: quad/roll (RBF" in text.err and "is below 1.5" in text.err
    assert (tmp_path / "s.json").exists()  # the model file is written all the same


@pytest.mark.parametrize("args, message", [
    (["missing.mcap"], "qpsil sysid: error: cannot read log: missing.mcap: no such file"),
    (["HOVER", "--mode", "fw"], "qpsil sysid: error: hover.mcap: no fixed-wing (fw) tests (the logs have: quad roll"),
    (["HOVER", "--axis", "pitch"], "qpsil sysid: error: hover.mcap: no quad pitch tests"),
    (["HOVER", "--range", "quad:roll:5"], "qpsil sysid: error: time range 'quad:roll:5' is not MODE:AXIS:T0:T1[:ROLE]"),
    (["HOVER", "--neurons", "0"], "qpsil sysid: error: sysid n_hidden must be an integer >= 1, got 0"),
    (["HOVER", "--mode", "cruise"], "qpsil sysid: error: sysid modes: 'cruise' is not one of quad, transition, fw"),
])
def test_bad_input_is_one_line_and_exit_2(logs, tmp_path, capsys, monkeypatch, args, message):
    _, hover = logs
    monkeypatch.chdir(tmp_path)
    argv = ["sysid", *[str(hover) if a == "HOVER" else a for a in args], "-o", str(tmp_path / "x.json"), "--quiet"]
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith(message), err
    assert not (tmp_path / "x.json").exists()


#: The short session: hover, one roll sweep of 15 s (SID_T_REC) and one doublet.
SHORT_STEPS = (("arm", {}), ("takeoff", {"height_m": 10.0}), ("hover", {"duration_s": 5.0}),
               ("test", {"axis": "roll", "signal": "sweep"}), ("hover", {"duration_s": 3.0}),
               ("test", {"axis": "roll", "signal": "doublet"}), ("hover", {"duration_s": 3.0}))


def short_scenario() -> str:
    text = '[scenario]\nname = "sysid-short"\n\n[params]\nSID_T_REC = 15.0\n\n'
    for action, kw in SHORT_STEPS:
        text += f'[[step]]\naction = "{action}"\n' + "".join(
            f"{k} = {json.dumps(v)}\n" for k, v in kw.items()) + "\n"
    return text


@pytest.mark.sil
def test_a_short_sil_session_to_a_model_file(tmp_path):
    """Fly a hover roll sweep and doublet in the real SIL (qpsil run), then
    identify from its log with the real command line."""
    scenario = tmp_path / "short.toml"
    scenario.write_text(short_scenario())
    session = tmp_path / "session"
    run = subprocess.run([sys.executable, "-m", "qpsil.cli", "run", str(scenario), "--out", str(session),
                          "--no-gcs", "--gcs", "0", "--quiet"], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    log = session / "session.mcap"
    model = tmp_path / "model.json"
    ident = subprocess.run([sys.executable, "-m", "qpsil.cli", "sysid", str(log), "-o", str(model), "--figures",
                            str(tmp_path / "figs"), "--quiet"], capture_output=True, text=True, timeout=300)
    assert ident.returncode == 0, ident.stdout + ident.stderr
    assert "quad" in ident.stdout and "n/a: integrating" in ident.stdout and "tuner models" in ident.stdout

    mf = modelfile.load(model)
    assert set(mf.keys()) == {"quad/roll", "quad/roll/arx", "quad/roll/paper"}
    assert mf.meta[MARKER_KEY] == {"quad/roll": mf.meta["recommendation"]["quad/roll"]["key"]}
    for key in mf.keys():
        e = mf[key]
        assert e.logs == {"session.mcap": sha256_file(log)}
        assert e.training["damp"] == pytest.approx(0.1)  # Q_RLL_DAMP, as flown
        # the pitot in hover: its noise floor (sqrt(2 sigma / rho), about 1.6 m/s) and offset, not zero
        assert e.training["airspeed_mps"] < 4.0
        (seg,) = e.training["segments"]
        assert seg.startswith("quad roll sweep (test 1, session.mcap")
        assert e.training["gains_flown"][seg]["roll"] == pytest.approx({"kp": 2.5, "ki": 0.5, "kd": 0.35})
        v = e.scores["validation"]["quad/roll"]
        assert v["segments"][0].startswith("quad roll doublet (test 2")
        # The scores are computed: one step ahead, closed loop; free run marked as not applying.
        if not key.endswith("/paper"):  # the paper-literal network predicts worse (it is there to compare)
            assert 0.9 < v["one_step"]["r2"] <= 1.0
        assert v["one_step"]["rmse"] > 0
        assert v["closed_loop"]["r2"] is not None and v["closed_loop"]["rmse"] > 0
        assert v["free_run_applies"] is False and v["free_run"]["note"] == "n/a: integrating"
        assert 0.9 < v["persistence_r2"] < 1.0
    assert (tmp_path / "figs" / "sysid_quad_roll.png").stat().st_size > 10_000
    # The tuner takes the file as it is.
    (choice,) = tuning.select_models(mf)
    assert choice.key == mf.meta[MARKER_KEY]["quad/roll"] and "marked for the tuner" in choice.reason
    assert json.loads(model.read_text())["format"] == "qpsil-sysid-model"
