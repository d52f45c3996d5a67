"""Scores on a flight not used to fit the models: ``qpsil.heldout``,
``sysid.repeats`` and ``qpsil sysid --validate-on``."""

from __future__ import annotations

import numpy as np
import pytest

from kernel.telemetry import ctrl_index
from qpsil import heldout
from qpsil import sysid_report as sr
from qpsil.cli import main
from qpsil.datasets import load_dataset
from sysid.repeats import average, averaged, group_repeats
from tests.sysid.sessions import Session


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """A training flight (sweeps and doublets, quad and fw roll) and a
    held-out flight of three repeated doublets per mode, with a disturbance
    added to the measured roll of each repeat (a different one each time)."""
    d = tmp_path_factory.mktemp("held")
    train = Session()
    train.collect(modes=("quad", "fw"), axes=("roll",), sweep_s=20.0)
    held = Session()
    rng = np.random.default_rng(1)
    for mode in ("quad", "fw"):
        for k in range(3):
            angle = held.test(mode, "roll", "doublet")
            n = len(angle)
            bump = 0.2 * np.abs(angle).max() * np.sin(np.arange(n) * 0.01 * rng.uniform(0.5, 2.0) + k)
            # the disturbance on the measured attitude only: no model can explain it
            rows = held.rows
            for j in range(n):
                rows[len(rows) - n + j][ctrl_index("roll")] += bump[j]
    return train.write(d / "train.mcap"), held.write(d / "held.mcap")


def test_repeats_are_grouped_and_averaged(logs):
    _, held = logs
    ds = load_dataset([held])
    groups = group_repeats(ds.select(role="validation"))
    assert sorted((g[0].mode, len(g)) for g in groups) == [("fw", 3), ("quad", 3)]
    for g in groups:
        a = average(g)
        n = a.n
        np.testing.assert_allclose(a.y, np.mean([s.y[:n] for s in g], axis=0))
        np.testing.assert_allclose(a.u, np.mean([s.u[:n] for s in g], axis=0))
        assert "x3 averaged" in a.label
    assert len(averaged(ds.select(role="validation"))) == 2
    assert averaged(ds.select(role="validation"), min_repeats=4) == []


def test_held_out_scores_mark_the_tuner_and_average_the_repeats(logs):
    train, held = logs
    rep = sr.identify(load_dataset([train]), sr.SysidOptions(joint=False, unified=False))
    h = heldout.score({m.key: m.model for m in rep.models}, rep.tune_models(), load_dataset([held]))
    assert {(s.mode, s.axis) for s in h.scores} == {("quad", "roll"), ("fw", "roll")}
    tuner = h.tuner_scores()
    assert {s.key for s in tuner} == set(rep.tune_models().values())
    for s in tuner:
        assert len(s.single.segments) == 3 and s.averaged is not None and len(s.averaged.segments) == 1
        # the disturbances differ per repeat: the average lets the response through
        assert s.averaged.closed_loop.r2 > s.single.closed_loop.r2
        assert s.validation is s.averaged
    fw = next(s for s in tuner if s.mode == "fw")
    assert fw.free_run_metric is not None  # fixed wing, output doublets
    quad = next(s for s in tuner if s.mode == "quad")
    assert quad.free_run_metric is None  # integrating: no free-run figure
    assert h.worst("closed_loop") == min(s.validation.closed_loop.r2 for s in tuner)
    md = heldout.markdown(h)
    assert md.startswith("| mode | axis | model | closed-loop R2 |") and "held.mcap" in md and " * |" in md
    assert h.to_dict()["scores"][0]["single"]["closed_loop"]["r2"] is not None


def test_sysid_validate_on_prints_the_held_out_table_first(logs, tmp_path, capsys):
    train, held = logs
    code = main(["sysid", str(train), "-o", str(tmp_path / "m.json"), "--validate-on", str(held),
                 "--no-joint", "--no-unified", "--quiet", "--report", str(tmp_path / "r.md")])
    out = capsys.readouterr().out
    assert code == 0
    assert out.index("On a held-out flight") < out.index("System identification on the validation doublets")
    md = (tmp_path / "r.md").read_text()
    assert md.startswith("## On a held-out flight") and "## On the training flight" in md
