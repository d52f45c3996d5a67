"""``qpsil tune`` end to end on model files fitted in the test with sysid's own training."""

from __future__ import annotations

import json

import pytest

from kernel import gainsfile
from qpsil.cli import main

from ..tuner.synthmodels import write_model_file

FAST = ["--population", "8", "--generations", "5"]


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    return write_model_file(tmp_path_factory.mktemp("m") / "model.json",
                            {"quad/roll": "rbf", "quad/pitch": "rbf", "fw/roll": "arx"})


def test_tune_writes_gains_comparison_and_figures(model_path, tmp_path, capsys):
    gains = tmp_path / "gains.toml"
    code = main(["tune", str(model_path), "-o", str(gains), "--seed", "2", "--plots", str(tmp_path / "fig"),
                 *FAST])
    out, err = capsys.readouterr()
    assert code == 0, err
    # a comparison table per mode/axis with every method
    for label in ("quad/roll: quad/roll (rbf, per-mode)", "quad/pitch: quad/pitch (rbf, per-mode)",
                  "fw/roll: fw/roll (arx, per-mode)"):
        assert label in out
    for col in ("method", "kp", "cost", "decides", "overshoot %", "rise s", "settling s", "steady err %", "GM dB",
                "PM deg"):
        assert col in out
    # what decides, where the box came from and what sits on it
    assert "de: cost " in out and "bounds: kp [0, " in out and "from the plant" in out
    for method in ("manual", "current", "ziegler-nichols", "arx", "de"):
        assert f"│ {method}" in out
    assert "quad/roll" in err and "8 x 5, seed 2" in err  # progress bars and the plan on stderr
    gf = gainsfile.load(gains, expect_axes={"roll", "pitch"})
    assert [g.label for g in gf.gains] == ["quad/roll", "quad/pitch", "fw/roll"]
    assert all(g.gains.damp is not None for g in gf.gains)
    assert gf.gains[2].airspeed_mps == 18.0 and gf.gains[0].airspeed_mps is None
    assert gf.provenance["seed"] == 2 and gf.provenance["de_population"] == 8
    doc = json.loads((tmp_path / "gains.tune.json").read_text())
    assert [r["mode"] + "/" + r["axis"] for r in doc["results"]] == ["quad/roll", "quad/pitch", "fw/roll"]
    de = doc["results"][0]["methods"][-1]
    assert de["method"] == "de" and de["gains"]["kp"] == gf.gains[0].gains.kp
    figs = sorted(p.name for p in (tmp_path / "fig").iterdir())
    assert figs == ["de-convergence.png", "predicted-fw-roll.png", "predicted-quad-pitch.png",
                    "predicted-quad-roll.png"]
    assert all((tmp_path / "fig" / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for f in figs)


def test_same_seed_same_file_and_axis_mode_selection(model_path, tmp_path, capsys):
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    args = ["--mode", "quad", "--axis", "roll", "--compare", "none", "--quiet", *FAST]
    assert main(["tune", str(model_path), "-o", str(a), *args]) == 0
    assert main(["tune", str(model_path), "-o", str(b), *args]) == 0
    assert a.read_bytes() == b.read_bytes()
    gf = gainsfile.load(a)
    assert [g.label for g in gf.gains] == ["quad/roll"]
    out = capsys.readouterr().out
    assert "│ de" in out and "│ manual" not in out


@pytest.mark.parametrize("extra, message", [
    (["--kp-bounds", "5,1"], "DE bound kp_bounds = (5.0, 1.0) is inverted: low > high"),
    (["--kd-bounds", "0.2,0.2"], "DE bound kd_bounds = (0.2, 0.2) is empty"),
    (["--population", "3"], "DE population must be an integer >= 5, got 3"),
    (["--strategy", "best9bin"], "DE strategy 'best9bin' is not one of"),
    (["--mode", "transition"], "no model covers transition"),
    (["--mode", "fw", "--axis", "pitch"], "no model for fw/pitch"),
    (["--compare", "manual,pso"], "unknown comparison method 'pso'"),
    (["--airspeed", "cruise=18"], "operating airspeed given for unknown mode 'cruise'"),
])
def test_bad_settings_are_one_line_errors(model_path, tmp_path, capsys, extra, message):
    gains = tmp_path / "g.toml"
    assert main(["tune", str(model_path), "-o", str(gains), "--quiet", *FAST, *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("qpsil tune: error: ") and message in err and "\n" not in err
    assert not gains.exists()


def test_bad_model_files_are_one_line_errors(model_path, tmp_path, capsys):
    doc = json.loads(model_path.read_text())
    doc["version"] = 99
    v99 = tmp_path / "v99.json"
    v99.write_text(json.dumps(doc))
    junk = tmp_path / "junk.json"
    junk.write_text("{not json")
    cases = [(v99, "model file version 99 is not supported (this qpsil reads version 1)"),
             (junk, "junk.json: not JSON"),
             (tmp_path / "missing.json", "missing.json: cannot read model file")]
    for path, message in cases:
        assert main(["tune", str(path), "-o", str(tmp_path / "g.toml"), "--quiet"]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and "\n" not in err, err
    assert not (tmp_path / "g.toml").exists()
    assert main(["tune", str(model_path), "-o", str(tmp_path / "no" / "g.toml"), "--quiet"]) == 2
    assert "the folder" in capsys.readouterr().err
