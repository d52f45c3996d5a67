import numpy as np
import pytest

from sysid.arx import ArxModel
from sysid.errors import DataError
from sysid.metrics import Fit, fit_percent, persistence_r2, predictions, r2, rmse, score
from sysid.narx import RegressorLayout


def test_r2_rmse_fit_known_values():
    y = np.array([1.0, 2.0, 3.0, 4.0])
    assert r2(y, y) == 1.0
    assert r2(y, np.full(4, 2.5)) == 0.0
    yhat = y + np.array([0.5, -0.5, 0.5, -0.5])
    assert r2(y, yhat) == pytest.approx(1 - 1.0 / 5.0)
    assert rmse(y, yhat) == pytest.approx(0.5)
    assert fit_percent(y, yhat) == pytest.approx(100 * (1 - 1.0 / np.sqrt(5.0)))
    assert isinstance(r2(y, y), float)


def test_per_output_columns_and_degenerate_cases():
    y = np.column_stack([np.arange(5.0), np.arange(5.0) ** 2])
    out = r2(y, y * [1.0, 0.0])
    assert out.shape == (2,)
    assert out[0] == 1.0 and out[1] < 0
    assert np.isnan(r2(np.ones(5), np.ones(5)))         # constant data: undefined
    assert r2(np.arange(5.0), np.array([0, 1, np.inf, 3, 4])) == -np.inf
    assert rmse(np.arange(5.0), np.array([0, 1, np.nan, 3, 4])) == np.inf
    with pytest.raises(DataError, match="shapes differ"):
        r2(np.zeros(3), np.zeros(4))


def test_persistence():
    t = np.arange(1000) * 0.01
    y = np.sin(t)
    assert persistence_r2(y) > 0.999          # 100 Hz: repeating the last sample is "excellent"
    # a ramp 0..9: y(t) - y(t-1) = 1, so R2 = 1 - N / (N (N^2 - 1) / 12) over the N = 10 - lag samples scored
    ramp = np.arange(10.0)
    assert persistence_r2(ramp) == pytest.approx(1 - 12 / 80)
    assert persistence_r2(ramp, lag=2) == pytest.approx(1 - 12 / 63)
    noise = np.random.default_rng(0).standard_normal(1000)
    assert persistence_r2(noise) < 0


def test_score_one_step_free_run_persistence():
    lay = RegressorLayout(("y",), ("u",), ny=1, nu=1, dt=0.1)
    truth = ArxModel(lay, a=[[[-0.9]]], b=[[[0.1]]], c=[0.0])
    u = np.random.default_rng(1).standard_normal((300, 1))
    y = truth.simulate(np.zeros((1, 1)), u)
    s = score(truth, [(y[:150], u[:150]), (y[150:], u[150:])])
    assert s.n_samples == 298 and not s.diverged
    assert s.one_step.r2[0] == pytest.approx(1.0) and s.free_run.r2[0] == pytest.approx(1.0)
    assert s.persistence.r2[0] < 0.9
    wrong = ArxModel(lay, a=[[[-0.95]]], b=[[[0.1]]], c=[0.0])
    sw = score(wrong, (y, u))
    assert sw.free_run.r2[0] < sw.one_step.r2[0] < 1.0  # a small one-step error, a larger simulation error
    unstable = ArxModel(lay, a=[[[-3.0]]], b=[[[0.1]]], c=[0.0])
    su = score(unstable, (y, u))
    assert su.diverged and su.free_run.r2[0] < -1e6
    overflow = ArxModel(lay, a=[[[-30.0]]], b=[[[0.1]]], c=[0.0])
    su = score(overflow, (y, u))
    assert su.diverged and su.free_run.r2[0] == -np.inf
    d = su.to_dict()
    assert d["free_run"]["r2"] == [None] and d["diverged"] is True
    assert d["one_step"]["r2"][0] is not None


def test_predictions_per_segment_on_the_samples_a_model_predicts():
    lay = RegressorLayout(("y", "z"), ("u",), ny=2, nu=1, dt=0.1)
    model = ArxModel(lay, a=[[[-0.5, 0.0], [0.0, 0.0]], [[0.0, 0.0], [-0.2, 0.0]]], b=[[[1.0]], [[0.0]]],
                     c=[0.0, 0.0])
    rng = np.random.default_rng(2)
    segs = [(rng.standard_normal((n, 2)), rng.standard_normal((n, 1))) for n in (6, 9)]
    pr = predictions(model, segs)
    assert [a.shape for a in pr.measured] == [(4, 2), (7, 2)]   # t >= lag = 2
    for (y, u), meas, osa, pers in zip(segs, pr.measured, pr.one_step, pr.persistence):
        np.testing.assert_array_equal(meas, y[2:])
        np.testing.assert_array_equal(pers, y[1:-1])
        # y(t) = 0.5 y(t-1) + u(t-1); z(t) = 0.2 z(t-1)
        np.testing.assert_allclose(osa, np.column_stack([0.5 * y[1:-1, 0] + u[1:-1, 0], 0.2 * y[1:-1, 1]]))
    np.testing.assert_array_equal(pr.pooled("measured", 1), np.concatenate([segs[0][0][2:, 1], segs[1][0][2:, 1]]))
    assert pr.pooled("free_run").shape == (11, 2)
    np.testing.assert_allclose(pr.free_run[0][:, 1], segs[0][0][1, 1] * 0.2 ** np.arange(1, 5))


def test_fit_of():
    f = Fit.of(np.arange(4.0)[:, None], np.arange(4.0)[:, None])
    assert f.r2 == (1.0,) and f.rmse == (0.0,) and f.fit == (100.0,)
