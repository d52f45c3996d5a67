"""qpsil.refine and ``qpsil tune --refine-in-sil``: DE from the model's
gains scored by batch-SIL flights; the same gains on one worker or two; the
refined gains never fly worse than the model's in the same worlds."""

from __future__ import annotations

import numpy as np
import pytest

from kernel import gainsfile
from kernel.errors import ConfigError
from kernel.gains import Gains
from qpsil.cluster import Cluster, ClusterSpec
from qpsil.refine import SMOOTH, RefineSettings, refine, search_box, tuning_bounds


def test_search_box_around_the_model_within_the_bounds():
    box = search_box(Gains(1.0, 0.0, 0.5), 0.4)
    np.testing.assert_allclose(box, [[0.6, 1.4], [0.0, 0.04], [0.3, 0.7]])
    at_bound = search_box(Gains(5.0, 1.0, 0.0), 0.4)
    assert at_bound[0, 1] == 5.0 and at_bound[0, 0] == pytest.approx(3.0)
    assert at_bound[1, 1] == 1.0 and at_bound[1, 0] < 1.0 and at_bound[2, 0] == 0.0 and at_bound[2, 1] > 0.0


def test_search_box_in_the_bounds_the_gains_were_tuned_in():
    """Gains tuned in the plant's bounds (issue 14) can lie beyond the paper's:
    the box is in the file's bounds, never below 0 (a negative gain is refused
    by the autopilot: the default autotune's refine stage failed on ki -0.187)."""
    entry = gainsfile.GainsEntry.of("transition", "roll", 9.97, 3.33, 1.83)
    gains = gainsfile.GainsFile(None, (entry,), {}, {"transition_roll_kp_bounds": [0.0, 10.0],
                                                     "transition_roll_ki_bounds": [0.0, 10.0],
                                                     "transition_roll_kd_bounds": [0.0, 1.9]})
    bounds = tuning_bounds(gains, entry)
    assert bounds == ((0.0, 10.0), (0.0, 10.0), (0.0, 1.9))
    box = search_box(entry.gains, 0.4, bounds)
    assert np.all(box[:, 0] >= 0.0) and np.all(box[:, 0] < box[:, 1])
    assert box[1, 0] <= 3.33 <= box[1, 1] and box[0, 1] == 10.0
    # without a record: the paper's box, and a gain beyond it is searched from its edge, never below 0
    paper = tuning_bounds(gainsfile.GainsFile(None, (entry,), {}, {}), entry)
    assert paper == ((0.0, 5.0), (0.0, 1.0), (0.0, 1.0))
    box = search_box(entry.gains, 0.4, paper)
    assert np.all(box[:, 0] >= 0.0) and np.all(box[:, 1] <= [5.0, 1.0, 1.0]) and np.all(box[:, 0] < box[:, 1])


def test_settings_are_checked():
    for kw, match in (({"population": 4}, "population"), ({"spread": 0.0}, "spread"),
                      ({"variations": -1}, "variations"), ({"generations": 1.5}, "generations")):
        with pytest.raises(ConfigError, match=match):
            RefineSettings(**kw)
    assert SMOOTH.turbulence == ("none",) and SMOOTH.wind_mps <= 3.0


@pytest.mark.sil
def test_refinement_is_the_same_on_one_worker_or_two(tmp_path):
    entries = [gainsfile.GainsEntry("quad", "pitch", Gains(0.8, 0.05, 0.02))]
    path = tmp_path / "g.toml"
    path.write_text(gainsfile.dumps(entries))
    gains = gainsfile.load(path)
    settings = RefineSettings(population=5, generations=1, variations=1, seed=2)
    out = []
    for workers in (1, 2):
        with Cluster(ClusterSpec(workers=workers)) as c:
            out.append(refine(gains, c, settings))
    a, b = (r.axes[0] for r in out)
    assert (a.refined.kp, a.refined.ki, a.refined.kd) == (b.refined.kp, b.refined.ki, b.refined.kd)
    assert a.to_json()["refined_flights"] == b.to_json()["refined_flights"]
    assert a.evaluations == 5 * 2
    assert a.cost(a.refined_flights) <= a.cost(a.model_flights)
    assert len(a.model_flights) == 2 and a.model_flights[0].variation.index == -1
    (tmp_path / "r.toml").write_text(out[0].gains_toml("g.toml"))
    again = gainsfile.load(tmp_path / "r.toml")
    assert "refined_in_sil" in again.provenance and again.gains[0].gains.kp == pytest.approx(a.refined.kp)
    assert again.gains[0].gains.damp == gains.gains[0].gains.damp


@pytest.mark.sil
def test_tune_refine_in_sil_writes_both_gain_sets(tmp_path, capsys):
    from qpsil.cli import main
    from tests.tuner.synthmodels import write_model_file

    model = write_model_file(tmp_path / "model.json", {"quad/roll": "rbf"})
    gains = tmp_path / "gains.toml"
    code = main(["tune", str(model), "-o", str(gains), "--population", "5", "--generations", "2", "--compare", "none",
                 "--refine-in-sil", "--refine-population", "5", "--refine-generations", "1",
                 "--refine-variations", "0", "--workers", "1"])
    out, err = capsys.readouterr()
    assert code == 0, err
    model_only, refined = gainsfile.load(gains), gainsfile.load(tmp_path / "gains.refined.toml")
    assert "refined in the SIL" in out and "model kp/ki/kd" in out and "flown cost" in out
    assert (tmp_path / "gains.refine.json").exists()
    assert refined.gains[0].gains.damp == model_only.gains[0].gains.damp
    assert "refined_in_sil" in refined.provenance and "refined_in_sil" not in model_only.provenance
