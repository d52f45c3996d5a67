"""`qpsil autotune` end to end on a reduced configuration (quad, roll, short
signals): the report's numbers against the logs they came from, and resume."""

from __future__ import annotations

import json
import shlex
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from kernel.errors import ConfigError
from kernel.telemetry import ctrl_index
from qpsil import autotune as at
from qpsil.autotune import HELD_STEPS_IN_GUSTS, AutotuneOptions, collect_scenario
from sil.log.reader import LogReader
from sil.scenario import parse_scenario

ARGS = ["--modes", "quad", "--axes", "roll", "--sweep-s", "15", "--doublet-s", "4", "--seed", "3"]


def autotune(out: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "qpsil.cli", "autotune", "--out", str(out), *ARGS, *extra],
                          capture_output=True, text=True, timeout=900)


def stage_lines(stderr: str) -> dict[str, str]:
    out = {}
    for line in stderr.splitlines():
        parts = line.split()
        if parts and parts[0] in ("collect", "sysid", "tune", "validate", "report"):
            out[parts[0]] = line
    return out


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("autotune") / "at"
    r = autotune(out)
    assert r.returncode == 0, r.stderr
    return out, r.stderr


@pytest.mark.sil
def test_every_stage_runs_and_reports(run_dir):
    out, stderr = run_dir
    lines = stage_lines(stderr)
    assert set(lines) == {"collect", "sysid", "tune", "validate", "report"}
    assert not any("skipped" in v for v in lines.values())
    for name in ("report.md", "report.html", "gains.toml", "model.json", "sysid.json", "tune.json",
                 "timing.json", "collect/session.mcap", "validate/validation.json"):
        assert (out / name).exists(), name
    html = (out / "report.html").read_text()
    assert "data:image/png;base64," in html and "<table>" in html


@pytest.mark.sil
def test_report_numbers_come_from_the_logs(run_dir):
    from qpsil import sysid_report as sr
    from qpsil import sysid_tables as st
    from qpsil import validation

    out, _ = run_dir
    md = (out / "report.md").read_text()
    # identification: refitting from the collected log gives the same table
    report = sr.identify(__import__("qpsil.datasets", fromlist=["load_dataset"]).load_dataset([out / "collect" / "session.mcap"]),
                         sr.SysidOptions(modes=("quad",), axes=("roll",), seed=3))
    saved = json.loads((out / "sysid.json").read_text())["rows"]
    again = st.table_rows(report)
    timing = {"train", "predict/step"}
    assert [{k: v for k, v in r.items() if k not in timing} for r in again] == \
           [{k: v for k, v in r.items() if k not in timing} for r in saved]
    for row in saved:
        assert row["closed-loop R2"] in md
    # gains: the report shows gains.toml, and the tuned flight flew them
    gains = tomllib.loads((out / "gains.toml").read_text())["gains"][0]
    assert f"{gains['kp']:.3f} / {gains['ki']:.3f} / {gains['kd']:.3f}" in md
    t, ctrl = LogReader(out / "validate" / "tuned" / "session.mcap").ctrl()
    flown = ctrl[:, ctrl_index("roll_kp")]
    assert np.any(np.isclose(flown, gains["kp"], rtol=1e-6))
    # validation: re-analysing the flight logs gives the numbers in the report
    saved_v = json.loads((out / "validate" / "validation.json").read_text())
    res = validation.validate(out / "gains.toml", out / "validate",
                              validation.ValidationOptions(modes=("quad",), axes=("roll",), seed=3,
                                                           turbulence=AutotuneOptions(out).turbulence,
                                                           methods=at.FLOWN_METHODS),
                              reanalyse=True)
    assert res.to_json()["results"] == saved_v["results"]
    a = res.axis("quad", "roll")
    for m in ("overshoot_pct", "rise_time", "peak_time", "settling_time"):
        for v in (a.tuned.metrics[m], a.baseline.metrics[m]):
            assert (f"{v:.3f}" if np.isfinite(v) else "never") in md
    # the other methods flew too, and the report shows them beside the targets and the anchor
    assert "## The methods compared in flight" in md and "| quad/roll | arx |" in md
    assert "## The tuned steps against the targets" in md and "QAUTOTUNE" in md
    assert "## Bounds, margins and what decides each gain" in md
    assert len(saved_v["methods"]) == 2 and {m["method"] for m in saved_v["methods"]} == {"ziegler-nichols", "arx"}


@pytest.mark.sil
def test_rerun_resumes_and_same_seed_gives_same_gains(run_dir):
    out, _ = run_dir
    gains_before = (out / "gains.toml").read_bytes()
    r = autotune(out)
    assert r.returncode == 0, r.stderr
    lines = stage_lines(r.stderr)
    assert all("skipped" in lines[s] for s in ("collect", "sysid", "tune", "validate")), r.stderr
    # a lost gains file is re-made, identical (determinism), so validation stays valid
    (out / "gains.toml").unlink()
    r = autotune(out)
    assert r.returncode == 0, r.stderr
    lines = stage_lines(r.stderr)
    assert "skipped" not in lines["tune"] and "skipped" in lines["validate"], r.stderr
    assert (out / "gains.toml").read_bytes() == gains_before
    r = autotune(out, "--force", "tune")
    assert r.returncode == 0, r.stderr
    lines = stage_lines(r.stderr)
    assert "skipped" not in lines["tune"] and "skipped" in lines["sysid"]


def regeneration_commands(md: str) -> list[list[str]]:
    """The report's "Regenerating every number" commands, as argument lists."""
    block = md.split("## Regenerating every number")[1].split("```sh\n")[1].split("```")[0]
    return [shlex.split(line, comments=True) for line in block.splitlines() if line.strip()]


@pytest.mark.sil
def test_the_reports_commands_rewrite_the_same_files(run_dir, tmp_path):
    out, _ = run_dir
    copy = tmp_path / "again"
    shutil.copytree(out, copy)
    commands: dict[str, list[str]] = {}
    for c in regeneration_commands((out / "report.md").read_text()):
        commands.setdefault(c[1], c)  # the first of each verb: the one that rewrites the stage's files
    assert commands["run"][commands["run"].index("--out") + 1] != "collect"  # the original log stays
    writes = {"sysid": ("model.json", "sysid.md"), "tune": ("gains.toml", "tune.json")}
    for verb, files in writes.items():
        args = commands[verb]
        assert args[args.index("--mode") + 1] == "quad" and args[args.index("--axis") + 1] == "roll"
        for name in files:
            (copy / name).unlink()
        shutil.rmtree(copy / "figures" / verb)
        r = subprocess.run([sys.executable, "-m", "qpsil.cli", *args[1:]], cwd=copy,
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        if verb == "sysid":
            made, original = (copy / "model.json").read_bytes(), (out / "model.json").read_bytes()
            again = json.loads(made)
            if again["meta"].get("ranges") == []:  # a `qpsil sysid` that records an empty --range list
                del again["meta"]["ranges"]
                assert again == json.loads(original)
                shutil.copy(out / "model.json", copy / "model.json")  # tune the same bytes
            else:
                assert made == original
    for name in ("gains.toml", "tune.json"):
        assert (copy / name).read_bytes() == (out / name).read_bytes(), name
    assert (copy / "sysid.md").exists()
    for stage in ("sysid", "tune"):
        names = sorted(p.name for p in (out / "figures" / stage).glob("*.png"))
        assert names and names == sorted(p.name for p in (copy / "figures" / stage).glob("*.png")), stage
    # the validation tables from the flights' logs: the same plan (turbulence, repeats) as the stage flew
    args = commands["validate"]
    assert "--reanalyse" in args
    r = subprocess.run([sys.executable, "-m", "qpsil.cli", *args[1:]], cwd=copy, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    again = json.loads((copy / "validate" / "validation.json").read_text())
    assert again["results"] == json.loads((out / "validate" / "validation.json").read_text())["results"]


def test_every_stage_fingerprints_all_the_code(tmp_path, monkeypatch):
    """Each stage's code digest covers sil, autopilot, sysid and tuner (the
    collect flight's signals live in sysid, identification scores through
    tuner and the autopilot's PID) and the qpsil modules it runs."""
    for pkg in (*at.LIBRARY, "qpsil"):
        shutil.copytree(Path(at.__file__).resolve().parent.parent / pkg, tmp_path / pkg,
                        ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(at, "_ROOT", tmp_path)
    job = at.Autotune(AutotuneOptions(out_dir=tmp_path / "out"))

    def codes() -> dict[str, str]:
        return {s.name: s.inputs()[0]["code"] for s in job.stages()}

    before = codes()
    assert list(before) == list(at.STAGES)
    for module in ("sysid/signals.py", "tuner/closedloop.py", "autopilot/pid.py", "sil/link.py"):
        with open(tmp_path / module, "a") as f:
            f.write("\n# changed\n")
        now = codes()
        assert all(now[s] != before[s] for s in before), (module, now, before)
        before = now
    for module, stages in (("sysid_report.py", ["sysid", "heldout"]), ("heldout.py", ["heldout"]),
                           ("cmd_tune.py", ["tune"]), ("report.py", ["report"])):
        with open(tmp_path / "qpsil" / module, "a") as f:
            f.write("\n# changed\n")
        now = codes()
        assert [s for s in now if now[s] != before[s]] == stages, module
        before = now


@pytest.mark.sil
def test_a_failing_stage_says_which_and_what_was_kept(run_dir, tmp_path):
    out, _ = run_dir
    broken = tmp_path / "broken"
    broken.mkdir()
    for name in ("collect",):
        (broken / name).mkdir()
    # a collected log cut short: sysid must fail, naming itself, keeping collect
    data = (out / "collect" / "session.mcap").read_bytes()
    (broken / "collect" / "session.mcap").write_bytes(data[: len(data) // 2])
    state = json.loads((out / "autotune.state.json").read_text())
    state["stages"] = {"collect": {**state["stages"]["collect"],
                                   "outputs": [str(broken / "collect" / "session.mcap")]}}
    (broken / "autotune.state.json").write_text(json.dumps(state))
    r = autotune(broken)
    assert r.returncode == 2
    err = [line for line in r.stderr.splitlines() if "error" in line]
    assert len(err) == 1 and "stage sysid failed" in err[0] and "kept: collect" in err[0], r.stderr
    assert "truncated" in err[0] or "recover" in err[0]


def test_collect_scenario_follows_the_options(tmp_path):
    text = collect_scenario(AutotuneOptions(out_dir=tmp_path, modes=("transition", "fw"), axes=("pitch",),
                                            sweep_s=30))
    sc = parse_scenario(text, "collect.toml")
    tests = [(s.axis, s.signal) for s in sc.steps if s.action == "test"]
    # the held steps (tuner.stepfit): three in turbulence (the default light), fitted together; one in calm air
    assert tests == ([("pitch", "sweep"), ("pitch", "doublet")] + [("pitch", "step")] * HELD_STEPS_IN_GUSTS) * 2
    calm = parse_scenario(collect_scenario(AutotuneOptions(out_dir=tmp_path, modes=("fw",), axes=("roll",),
                                                           turbulence="none")), "calm.toml")
    assert [s.signal for s in calm.steps if s.action == "test"] == ["sweep", "doublet", "step"]
    actions = [s.action for s in sc.steps]
    assert actions.count("transition") == 2 and "back_transition" in actions
    assert sc.params == {"SID_T_REC": 30.0}


@pytest.mark.parametrize("kw, words", [
    ({"modes": ("hover",)}, "--modes: 'hover'"),
    ({"axes": ()}, "--axes: 'nothing'"),
    ({"seed": -1}, "--seed"),
    ({"sweep_s": 1.0}, "--sweep-s"),
    ({"force": ("tuning",)}, "unknown stage 'tuning'"),
])
def test_bad_options(tmp_path, kw, words):
    with pytest.raises(ConfigError, match=words):
        AutotuneOptions(out_dir=tmp_path, **kw)
