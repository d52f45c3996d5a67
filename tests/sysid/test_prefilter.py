import numpy as np
import pytest

from sysid.arx import fit_arx
from sysid.errors import DataError
from sysid.narx import RegressorLayout
from sysid.prefilter import lowpass
from sysid.rbf import RbfStructure
from sysid.training import train_rbf

from .conftest import DT, closed_loop_r2


def test_passes_the_band_and_removes_noise():
    t = np.arange(3000) * DT
    slow = np.sin(2 * np.pi * 1.9 * t)         # the sweep's top frequency, 12 rad/s
    fast = np.sin(2 * np.pi * 30.0 * t)
    (y, u), = lowpass((slow + fast, slow), DT, 10.0)
    inner = slice(200, -200)
    np.testing.assert_allclose(y[inner, 0], slow[inner], atol=2e-3)
    np.testing.assert_allclose(u[inner, 0], slow[inner], atol=1e-3)
    assert y.shape == (3000, 1)


def test_linear_relation_survives_and_noise_bias_goes():
    rng = np.random.default_rng(0)
    n = 6000
    u = np.repeat(rng.standard_normal(n // 10), 10)  # excitation well inside 10 Hz
    y = np.zeros(n)
    for k in range(2, n):                           # a 100 Hz attitude-like 2nd-order lag
        y[k] = 1.9 * y[k - 1] - 0.905 * y[k - 2] + 0.002 * u[k - 1]
    lay = RegressorLayout(("y",), ("u",), ny=2, nu=1, dt=DT)
    clean = fit_arx(lowpass((y, u), DT)[0], lay)
    np.testing.assert_allclose(clean.a[0, 0], [-1.9, 0.905], atol=2e-3)
    noisy_y = y + 2e-4 * rng.standard_normal(n)
    raw = fit_arx((noisy_y[:, None], u[:, None]), lay)
    filt = fit_arx(lowpass((noisy_y, u), DT)[0], lay)
    truth = np.array([-1.9, 0.905])
    assert np.abs(filt.a[0, 0] - truth).max() < 0.3 * np.abs(raw.a[0, 0] - truth).max()


def test_prefiltered_training_on_noisy_attitude_data(fw_roll):
    rng = np.random.default_rng(1)
    y, u = fw_roll["train"]
    noisy = (y + 5e-4 * rng.standard_normal(y.shape), u)
    lay = RegressorLayout(("roll",), ("roll_cmd",), ny=2, nu=1, dt=DT)
    model = train_rbf(lowpass(noisy, DT), RbfStructure(lay), rng=0).model
    for (yv, _), sig in zip(fw_roll["val"], fw_roll["val_signals"]):
        assert closed_loop_r2(model, yv[:, 0], sig, fw_roll["kp"]) > 0.95


@pytest.mark.parametrize("kw, msg", [({"cutoff_hz": 60.0}, "Nyquist"), ({"cutoff_hz": 0.0}, "cutoff_hz"),
                                     ({"order": 0}, "order"), ({"dt": -1.0}, "dt")])
def test_bad_arguments(kw, msg):
    args = {"dt": DT} | kw
    with pytest.raises(DataError, match=msg):
        lowpass((np.zeros(100), np.zeros(100)), **args)


def test_short_or_bad_segments():
    with pytest.raises(DataError, match="segment 1 has 10 samples"):
        lowpass([(np.zeros(100), np.zeros(100)), (np.zeros(10), np.zeros(10))], DT)
    bad = np.zeros(100)
    bad[3] = np.nan
    with pytest.raises(DataError, match="non-finite"):
        lowpass((bad, np.zeros(100)), DT)
