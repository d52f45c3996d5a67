import numpy as np
import pytest

from sysid.arx import ArxModel, fit_arx
from sysid.errors import DataError, SysidError
from sysid.metrics import score
from sysid.narx import NarxModel, RegressorLayout


def simulate_arx(a, b, u, c=0.0, noise=None):
    """y(t) + sum a_l y(t-l) = sum b_l u(t-l) + c + e(t), SISO."""
    y = np.zeros(len(u))
    for t in range(len(u)):
        acc = c + (noise[t] if noise is not None else 0.0)
        for l, al in enumerate(a, 1):
            if t - l >= 0:
                acc -= al * y[t - l]
        for l, bl in enumerate(b, 1):
            if t - l >= 0:
                acc += bl * u[t - l]
        y[t] = acc
    return y


def test_recovers_the_coefficients_of_a_known_system():
    rng = np.random.default_rng(0)
    u = rng.standard_normal(2000)
    a, b = [-1.5, 0.7], [0.5, 0.2]          # poles 0.75 +- 0.37j
    y = simulate_arx(a, b, u)
    lay = RegressorLayout(("y",), ("u",), ny=2, nu=2, dt=0.01)
    model = fit_arx((y[:, None], u[:, None]), lay)
    assert isinstance(model, NarxModel)
    a_hat, b_hat = model.coefficients("y")
    np.testing.assert_allclose(a_hat, [a], atol=1e-10)
    np.testing.assert_allclose(b_hat, [b], atol=1e-10)
    np.testing.assert_allclose(np.abs(model.poles()), np.sqrt(0.7), rtol=1e-8)
    assert model.ranges["u"] == (u.min(), u.max())
    s = score(model, (y[:, None], u[:, None]))
    assert s.one_step.r2[0] == pytest.approx(1.0, abs=1e-12)
    assert s.free_run.r2[0] == pytest.approx(1.0, abs=1e-9)


def test_noise_and_intercept():
    rng = np.random.default_rng(1)
    u = rng.standard_normal(20000)
    e = 0.05 * rng.standard_normal(20000)   # equation error: least squares is consistent
    y = simulate_arx([-0.9], [0.3], u, c=0.1, noise=e)
    lay = RegressorLayout(("y",), ("u",), ny=1, nu=1, dt=0.1)
    model = fit_arx((y[:, None], u[:, None]), lay, intercept=True)
    np.testing.assert_allclose(model.a[0, 0], [-0.9], atol=0.005)
    np.testing.assert_allclose(model.b[0, 0], [0.3], atol=0.005)
    np.testing.assert_allclose(model.c, [0.1], atol=0.01)
    assert fit_arx((y[:, None], u[:, None]), lay).c.tolist() == [0.0]


def test_multi_output_coupled_system():
    rng = np.random.default_rng(2)
    n = 3000
    u = rng.standard_normal((n, 2))
    y = np.zeros((n, 2))
    A1 = np.array([[0.8, 0.1], [-0.05, 0.9]])   # y(t) = A1 y(t-1) + B1 u(t-1)
    B1 = np.array([[0.5, 0.0], [0.1, 0.3]])
    for t in range(1, n):
        y[t] = A1 @ y[t - 1] + B1 @ u[t - 1]
    lay = RegressorLayout(("roll", "pitch"), ("roll_cmd", "pitch_cmd"), ny=1, nu=1, dt=0.01)
    model = fit_arx([(y[:1500], u[:1500]), (y[1500:], u[1500:])], lay)
    np.testing.assert_allclose(model.a[:, :, 0], -A1, atol=1e-10)
    np.testing.assert_allclose(model.b[:, :, 0], B1, atol=1e-10)
    assert model.predict(np.zeros((4, 5, lay.n_reg))).shape == (4, 5, 2)


def test_round_trip_and_validation():
    lay = RegressorLayout(("y",), ("u",), ny=2, nu=1, dt=0.01)
    m = ArxModel(lay, a=[[[-1.9, 0.91]]], b=[[[0.002]]], c=[0.0])
    back = ArxModel.from_dict(m.to_dict())
    phi = np.random.default_rng(3).standard_normal((10, 3))
    np.testing.assert_array_equal(back.predict(phi), m.predict(phi))
    assert back.ranges is None
    ranged = ArxModel(lay, a=[[[-1.9, 0.91]]], b=[[[0.002]]], c=[0.0], ranges={"y": (-0.1, 0.1)})
    assert ArxModel.from_dict(ranged.to_dict()).ranges == {"y": (-0.1, 0.1)}
    with pytest.raises(SysidError, match="ArxModel.predict: phi has shape"):
        m.predict(np.zeros((2, 5)))
    with pytest.raises(SysidError, match="ArxModel.b has shape"):
        ArxModel(lay, a=[[[-1.9, 0.91]]], b=[[[0.002, 0.0]]], c=[0.0])
    with pytest.raises(SysidError, match="not finite"):
        ArxModel(lay, a=[[[np.nan, 0.91]]], b=[[[0.002]]], c=[0.0])
    t = np.arange(100.0)
    with pytest.raises(DataError, match="input 'u' has no excitation"):
        fit_arx((np.sin(t)[:, None], np.zeros((100, 1))), lay)
    with pytest.raises(DataError, match="samples for"):
        fit_arx((np.sin(t[:4])[:, None], np.cos(t[:4])[:, None]), lay)


def test_ridge_shrinks():
    rng = np.random.default_rng(4)
    u = rng.standard_normal(500)
    y = simulate_arx([-0.5], [1.0], u)
    lay = RegressorLayout(("y",), ("u",), ny=1, nu=1, dt=0.01)
    plain = fit_arx((y[:, None], u[:, None]), lay)
    ridge = fit_arx((y[:, None], u[:, None]), lay, ridge=0.1)
    assert abs(ridge.b[0, 0, 0]) < abs(plain.b[0, 0, 0])
