"""``qpsil validate``: bad input is one line and flies nothing; one short
validation flown in the SIL through the command line."""

from __future__ import annotations

import json

import pytest

from kernel import gainsfile
from qpsil.cli import main

from ..tuner.synthmodels import write_model_file


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    """Gains tuned by ``qpsil tune`` on an ARX model of quad roll and pitch."""
    folder = tmp_path_factory.mktemp("cv")
    model = write_model_file(folder / "model.json", {"quad/roll": "arx", "quad/pitch": "arx"})
    gains = folder / "gains.toml"
    assert main(["tune", str(model), "-o", str(gains), "--population", "8", "--generations", "5",
                 "--compare", "none", "--quiet"]) == 0
    return model, gains


def _entries_text(**over):
    e = {"mode": "quad", "axis": "roll", "kp": 2.0, "ki": 0.3, "kd": 0.1}
    e.update(over)
    body = "\n".join(f"{k} = {v}" if not isinstance(v, str) else f'{k} = "{v}"' for k, v in e.items())
    return f'format = "qpsil-gains"\nversion = 1\n\n[[gains]]\n{body}\n'


@pytest.mark.parametrize("text, extra, message", [
    (_entries_text(kp="nan"), [], "kp = nan: must be finite"),
    (_entries_text(ki=-0.1), [], "ki = -0.1: must be >= 0"),
    (_entries_text(axis="yaw"), [], "validation flies roll and pitch steps; the file has yaw gains"),
    (_entries_text(), ["--axes", "roll,pitch"], "no pitch gains to validate in quad (the file has quad/roll)"),
    (_entries_text(), ["--modes", "fw"], "no fw gains to validate (the file has quad/roll)"),
    (_entries_text(), ["--modes", "cruise"], "cannot validate mode 'cruise'"),
    (_entries_text(), ["--against", "missing.toml"], "missing.toml: no such gains file"),
    (_entries_text(), ["--amplitude", "0"], "amplitude must be a finite non-zero number"),
    ('format = "qpsil-gains"\nversion = 3\n', [], "format version 3 is not supported"),
])
def test_bad_input_is_one_line_and_nothing_flies(tmp_path, capsys, text, extra, message):
    path = tmp_path / "g.toml"
    path.write_text(text.replace('"nan"', "nan"))
    out = tmp_path / "out"
    assert main(["validate", str(path), "--out", str(out), "--quiet", *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("qpsil validate: error: ") and message in err and "\n" not in err, err
    assert not out.exists()  # no session was started


def test_reanalyse_needs_an_earlier_validation(tuned, tmp_path, capsys):
    _, gains = tuned
    assert main(["validate", str(gains), "--reanalyse", "--quiet"]) == 2
    assert "--reanalyse needs --out DIR" in capsys.readouterr().err
    assert main(["validate", str(gains), "--reanalyse", "--out", str(tmp_path), "--quiet"]) == 2
    assert "no earlier validation here" in capsys.readouterr().err


def test_a_model_that_is_not_the_tuned_one(tuned, tmp_path, capsys):
    _, gains = tuned
    other = write_model_file(tmp_path / "other.json", {"quad/roll": "arx"})
    assert main(["validate", str(gains), "--model", str(other), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "this is not the model the gains were tuned on" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.sil
def test_validate_flies_and_reports(tuned, tmp_path, capsys):
    model, gains = tuned
    out = tmp_path / "val"
    code = main(["validate", str(gains), "--axes", "pitch", "--out", str(out), "--quiet"])
    text, err = capsys.readouterr()
    assert code == 0, err
    for word in ("mode", "axis", "metric", "manual", "tuned", "improvement", "paper", "predicted",
                 "prediction error", "overshoot (%)", "rise time (s)", "peak time (s)", "58.5 %", "74.0 %",
                 "65.0 %", "settling time (s)", "steady-state error (rad)", "over 1 of 1",
                 "0 -> 0 and never left out", "not the same experiment", "on every metric shown in"):
        assert word in text, word
    doc = json.loads((out / "validation.json").read_text())
    (r,) = doc["results"]
    assert (r["mode"], r["axis"]) == ("quad", "pitch")
    tuned_kp = gainsfile.load(gains).gains[1].gains.kp
    assert r["tuned"]["gains"]["kp"] == pytest.approx(tuned_kp, rel=1e-6)
    assert r["baseline"]["gains"]["kp"] == pytest.approx(0.5)
    assert r["predicted_tuned"] is not None
    assert (out / "step-pitch.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "baseline" / "session.mcap").exists() and (out / "tuned" / "session.mcap").exists()
    # every number regenerated from the logs alone
    assert main(["validate", str(gains), "--axes", "pitch", "--out", str(out), "--reanalyse", "--quiet"]) == 0
    assert json.loads((out / "validation.json").read_text()) == doc
    assert main(["validate", str(gains), "--out", str(out), "--reanalyse", "--quiet"]) == 2
    assert "flew another plan" in capsys.readouterr().err
