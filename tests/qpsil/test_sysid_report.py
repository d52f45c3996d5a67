"""qpsil.sysid_report: models fitted and scored on synthetic session logs
(real MCAP written with sil.log's writer): the closed-loop plumbing
against a known loop, the lag selection, scores, recommendation, the model
file the tuner reads, warnings, tables and figures."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kernel.telemetry import Signal
from qpsil import sysid_report as sr
from qpsil import sysid_tables as st
from qpsil.datasets import load_dataset
from sysid import modelfile
from sysid.arx import ArxModel
from sysid.errors import DataError, SysidError
from sysid.narx import RegressorLayout
from sysid.signals import Doublet, Sweep
from tests.sysid.sessions import DT, Session
from tuner import tuning
from tuner.closedloop import ClosedLoop

#: An attitude that integrates a lagged rate (poles 1 and 0.95), as in hover.
LOOP_PLANT = ArxModel(RegressorLayout(("roll",), ("roll_cmd",), 2, 1, DT), [[[-1.95, 0.95]]], [[[0.004]]], [0.0])
LOOP_GAINS = (1.2, 0.4, 0.08)


def _fly(inj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The autopilot's PID (LOOP_GAINS) around LOOP_PLANT, setpoint 0, ``inj`` on its output."""
    loop = ClosedLoop(LOOP_PLANT, pid=tuning.autopilot_pid_options())
    tr = loop.simulate(np.array([[LOOP_GAINS]]), np.zeros(len(inj)), injection=inj)
    return tr.y[0, :, 0], tr.u[0, :, 0]


@pytest.fixture(scope="module")
def loop_log(tmp_path_factory):
    """A quad roll sweep and doublet flown by the PID around LOOP_PLANT."""
    s = Session()
    t_sweep = np.arange(2000) * DT
    t_dbl = np.arange(600) * DT
    flown = {}
    for name, code, inj in (("sweep", Signal.SWEEP, Sweep(0.05, duration_s=20.0).values(t_sweep)),
                            ("doublet", Signal.DOUBLET, Doublet(0.05).values(t_dbl))):
        y, u = _fly(inj)
        s.record("quad", "roll", code, inj, y, u, gains=LOOP_GAINS)
        flown[name] = y
    s.quiet("quad", 2.0)
    return s.write(tmp_path_factory.mktemp("loop") / "loop.mcap"), flown


def test_closed_loop_replays_the_flown_loop(loop_log):
    path, flown = loop_log
    ds = load_dataset([path])
    for seg in ds.select("quad", "roll"):
        assert seg.gains[0].tolist() == pytest.approx(LOOP_GAINS)
        sim, diverged = sr.closed_loop(LOOP_PLANT, seg)
        assert not diverged
        # Samples t >= lag of the segment: its quiet window, then the test.
        lag = 2
        np.testing.assert_allclose(sim[seg.pre_samples - lag:, 0], flown[seg.signal], rtol=1e-4, atol=1e-7)
        np.testing.assert_allclose(sim[:seg.pre_samples - lag, 0], 0.0, atol=1e-9)
    v = sr.validate(LOOP_PLANT, ds.select("quad", "roll", "validation"), "quad", "roll")
    assert v.closed_loop.r2 > 0.99999 and v.one_step.r2 > 0.99999
    assert not v.free_run_applies and v.free_run.note == sr.INTEGRATING
    assert 0.99 < v.persistence_r2 < 1.0


def test_identify_recovers_the_known_loop_and_picks_lags(loop_log):
    path, _ = loop_log
    ds = load_dataset([path])
    rep = sr.identify(ds, sr.SysidOptions(joint=False, unified=False))
    assert rep.pairs == (("quad", "roll"),)
    rbf = rep.model("quad/roll")
    # Two output lags and one input lag are the plant's own; the selection tried every candidate.
    assert [(s["ny"], s["nu"]) for s in rbf.selection] == list(sr.DEFAULT_ORDERS)
    assert sum(s["chosen"] for s in rbf.selection) == 1
    arx = rep.model("quad/roll/arx")
    assert arx.order == rbf.order
    for m in (rbf, arx):
        v = m.validation["quad/roll"]
        assert v.one_step.r2 > 0.9999 and v.closed_loop.r2 > 0.999
    if arx.order == (2, 1):
        np.testing.assert_allclose(arx.model.a, LOOP_PLANT.a, atol=1e-3)
    assert rep.warnings == ()


@pytest.fixture(scope="module")
def collect_log(tmp_path_factory):
    """The synthetic plants of every mode and axis: 20 s sweeps and 6 s doublets."""
    s = Session()
    s.collect(sweep_s=20.0)
    return s.write(tmp_path_factory.mktemp("collect") / "session.mcap")


@pytest.fixture(scope="module")
def report(collect_log):
    return sr.identify(load_dataset([collect_log]), sr.SysidOptions(seed=3))


def test_every_model_is_fitted_and_scored(report):
    assert report.pairs == tuple((m, a) for m in ("quad", "transition", "fw") for a in ("roll", "pitch"))
    keys = {m.key for m in report.models}
    assert keys == ({f"{m}/{a}" for m, a in report.pairs} | {f"{m}/{a}/arx" for m, a in report.pairs}
                    | {f"{m}/{a}/paper" for m, a in report.pairs}
                    | {f"{m}/roll+pitch" for m in ("quad", "transition", "fw")} | {"unified/roll", "unified/pitch"})
    # the paper-literal network and training beside ours: shown, never recommended here
    assert all(r.key.split("/")[-1] != "paper" for r in report.recommendations)
    for m in report.models:
        assert m.train_s > 0 and m.predict_us > 0 and m.n_train > 0
        for label, v in m.validation.items():
            mode = label.split("/")[0]
            assert v.free_run_applies == (mode == "fw")
            assert v.one_step.r2 is not None and v.one_step.rmse >= 0
            assert len(v.traces) == 1 and set(v.traces[0]) == {"t", "measured", "one_step", "closed_loop", "free_run"}
    joint = report.model("fw/roll+pitch")
    assert set(joint.validation) == {"fw/roll", "fw/pitch"} and joint.order == sr.PAPER_ORDER
    unified = report.model("unified/roll")
    assert unified.model.input_names == ("roll_cmd", "airspeed")
    assert set(unified.validation) == {"quad/roll", "transition/roll", "fw/roll"}
    # The per-mode models fit the known plants (P loops, tanh effectors) closely.
    for mode, axis in report.pairs:
        v = report.model(f"{mode}/{axis}").validation[f"{mode}/{axis}"]
        assert v.one_step.r2 > 0.999, (mode, axis)
        assert v.closed_loop.r2 > 0.97, (mode, axis)


def test_recommendation_goes_into_the_model_file_the_tuner_reads(report, tmp_path):
    path = report.save(tmp_path / "model.json")
    mf = modelfile.load(path)
    assert set(mf.keys()) == set(report.stored_keys) == {m.key for m in report.models}
    marker = mf.meta[tuning.MARKER_KEY]
    assert marker == report.tune_models() and set(marker) == {f"{m}/{a}" for m, a in report.pairs}
    for r in report.recommendations:
        cands = {m.key: v.closed_loop.r2 for m, v in report.candidates(r.mode, r.axis)}
        assert r.key in cands and cands[r.key] >= max(cands.values()) - sr.TIE
        assert "closed-loop R2" in r.reason
    choices = tuning.select_models(mf)
    assert {(c.mode, c.axis): c.key for c in choices} == {(r.mode, r.axis): r.key for r in report.recommendations}
    assert all("marked for the tuner" in c.reason for c in choices)
    quad = next(c for c in choices if (c.mode, c.axis) == ("quad", "roll"))
    assert quad.arx_key == ("quad/roll" if quad.kind == "arx" else "quad/roll/arx")
    # The tuner reads the damper and airspeed the model was identified with.
    e = mf["fw/pitch"]
    assert e.training["damp"] == pytest.approx(0.1) and e.training["airspeed_mps"] == pytest.approx(18.0, abs=1e-4)
    assert mf["unified/roll"].training["damp"]["transition/roll"] == pytest.approx(0.1)
    assert e.logs == {"session.mcap": modelfile.sha256_file(report.dataset.paths[0])}
    assert e.scores["validation"]["fw/pitch"]["free_run_applies"] is True
    assert mf["quad/roll"].scores["validation"]["quad/roll"]["free_run"]["note"] == sr.INTEGRATING
    assert "train_s" not in json.dumps(e.training)  # no wall times in the file


def test_same_log_same_seed_same_model_file(collect_log, tmp_path):
    options = sr.SysidOptions(modes=("transition",), axes=("roll",), seed=5, joint=False, unified=False)
    a = sr.identify(load_dataset([collect_log]), options).save(tmp_path / "a.json").read_bytes()
    b = sr.identify(load_dataset([collect_log]), options).save(tmp_path / "b.json").read_bytes()
    assert a == b
    other = sr.identify(load_dataset([collect_log]), sr.SysidOptions(modes=("transition",), axes=("roll",), seed=6,
                                                                    joint=False, unified=False))
    assert other.save(tmp_path / "c.json").read_bytes() != a


def test_a_low_validation_r2_is_a_warning_never_silent(collect_log):
    rep = sr.identify(load_dataset([collect_log]), sr.SysidOptions(modes=("fw",), axes=("roll",), joint=False,
                                                                  unified=False, warn_r2=1.1))
    assert {w.split(" ")[0] for w in rep.warnings} == {"fw/roll", "fw/roll/arx"}
    assert any(w.startswith("fw/roll (RBF ") and " on the fw/roll doublets: closed-loop R2 " in w
               and w.endswith(" is below 1.1") for w in rep.warnings)
    assert any("free-run" in w for w in rep.warnings)  # fixed wing: the free run counts
    md = st.markdown(rep)
    assert "Warnings:" in md and rep.warnings[0] in md
    assert rep.meta()["warnings"] == list(rep.warnings)
    entry = rep.entries()["fw/roll"]
    assert entry.scores["warnings"] and all(w.startswith("fw/roll ") for w in entry.scores["warnings"])


def test_table_rows_beside_the_paper(report):
    rows = st.table_rows(report)
    assert set(rows[0]) == set(sr.TABLE_COLUMNS)
    firsts = [r for r in rows if r["mode"]]
    assert [(r["mode"], r["axis"]) for r in firsts] == list(report.pairs)
    for r in firsts:
        paper = sr.PAPER_TABLE4[(r["mode"], r["axis"])]
        assert r["paper R2"] == f"{paper[0]:.3f}" and r["paper RMSE"] == f"{paper[1]:.4f}"
        assert r["persistence R2"].startswith("0.9")
    by_mode: dict[str, list[dict[str, str]]] = {}
    mode = ""
    for r in rows:
        mode = r["mode"] or mode
        by_mode.setdefault(mode, []).append(r)
    assert all(r["free-run R2"] == sr.INTEGRATING for m in ("quad", "transition") for r in by_mode[m])
    assert all(r["free-run R2"] not in (sr.INTEGRATING, "-") for r in by_mode["fw"])
    assert sum(r["model"].endswith(" *") for r in rows) == len(report.pairs)
    md = st.markdown(report)
    assert md.startswith("| mode | axis | model |") and "meta.tune_models" in md
    assert "for information" in md  # the free runs that do not apply are shown, not hidden


def test_figures_like_figs_14_to_16(report, tmp_path):
    paths = st.write_figures(report, tmp_path / "figs")
    assert [p.name for p in paths] == [f"sysid_{m}_{a}.png" for m, a in report.pairs]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000


def test_requested_mode_missing(loop_log):
    path, _ = loop_log
    ds = load_dataset([path])
    with pytest.raises(DataError, match=r"loop.mcap: no fixed-wing \(fw\) tests"):
        sr.identify(ds, sr.SysidOptions(modes=("fw",)))
    with pytest.raises(DataError, match=r"loop.mcap: no quad pitch tests"):
        sr.identify(ds, sr.SysidOptions(axes=("pitch",)))


def test_fixed_lags_and_unified_needs_two_modes(loop_log):
    path, _ = loop_log
    rep = sr.identify(load_dataset([path]), sr.SysidOptions(ny=3, nu=2, arx=False, paper=False))
    m = rep.model("quad/roll")
    assert m.order == (3, 2) and m.selection == ()
    assert "no unified roll model: it needs data from at least two modes" in rep.notes
    assert [x.key for x in rep.models] == ["quad/roll"]  # no pitch sweep: no joint model


@pytest.mark.parametrize("kw, match", [
    ({"modes": ("cruise",)}, "'cruise' is not one of"),
    ({"axes": ("yaw",)}, "'yaw' is not one of"),
    ({"n_hidden": 0}, "n_hidden must be an integer >= 1"),
    ({"ny": 0}, "ny must be an integer >= 1"),
    ({"orders": ()}, "orders must be"),
    ({"warn_r2": float("nan")}, "warn_r2 must be a number"),
])
def test_bad_options(kw, match):
    with pytest.raises(SysidError, match=match):
        sr.SysidOptions(**kw)


def test_candidate_orders():
    assert sr.SysidOptions().candidate_orders() == sr.DEFAULT_ORDERS
    assert sr.SysidOptions(ny=4).candidate_orders() == ((4, 1), (4, 2))
    assert sr.SysidOptions(ny=2, nu=2).candidate_orders() == ((2, 2),)
    assert sr.SysidOptions(nu=3).joint_order() == (2, 3)


def test_a_mode_axis_without_validation_data_is_noted_not_dropped_silently(tmp_path):
    s = Session()
    s.test("quad", "roll", "sweep", 10.0)
    s.test("quad", "roll", "doublet")
    s.test("quad", "pitch", "sweep", 10.0)
    s.quiet("quad", 2.0)
    rep = sr.identify(load_dataset([s.write(tmp_path / "s.mcap")]), sr.SysidOptions(joint=False, orders=((2, 1),)))
    assert rep.pairs == (("quad", "roll"),)
    assert "quad/pitch not identified: the logs have no validation doublet of it" in rep.notes
