import numpy as np
import pytest

from sysid.arx import ArxModel
from sysid.errors import DataError
from sysid.narx import NarxModel, RegressorLayout, check_excitation, free_run, one_step, simulate_generic


def lay2x2():
    return RegressorLayout(("roll", "pitch"), ("roll_cmd", "pitch_cmd", "airspeed"), ny=2, nu=2, dt=0.01)


def test_regressor_layout_and_names():
    lay = RegressorLayout(("roll",), ("roll_cmd",))
    assert (lay.ny, lay.nu, lay.n_reg, lay.lag) == (2, 1, 3, 2)
    assert lay.regressor_names() == ("roll(t-1)", "roll(t-2)", "roll_cmd(t-1)")
    joint = RegressorLayout(("roll", "pitch"), ("roll_cmd", "pitch_cmd"))
    assert joint.n_reg == 6  # Table 3: 2 outputs x 2 lags + 2 inputs x 1 lag


def test_build_matches_definition():
    lay = lay2x2()
    rng = np.random.default_rng(0)
    y = rng.standard_normal((20, 2))
    u = rng.standard_normal((20, 3))
    phi, target = lay.build(y, u)
    assert phi.shape == (18, lay.n_reg) and target.shape == (18, 2)
    t = 7  # row t - lag
    expect = [y[t - 1, 0], y[t - 2, 0], y[t - 1, 1], y[t - 2, 1],
              u[t - 1, 0], u[t - 2, 0], u[t - 1, 1], u[t - 2, 1], u[t - 1, 2], u[t - 2, 2]]
    np.testing.assert_array_equal(phi[t - 2], expect)
    np.testing.assert_array_equal(target[t - 2], y[t])
    np.testing.assert_array_equal(lay.output_lag1_index(), [0, 2])


def test_block_is_where_each_signal_sits_in_phi():
    lay = lay2x2()
    names = lay.regressor_names()
    for name in lay.output_names + lay.input_names:
        b = lay.block(name)
        assert names[b] == tuple(f"{name}(t-{i})" for i in range(1, 3))
    assert lay.block("airspeed") == slice(8, 10)
    with pytest.raises(DataError, match="'yaw' is not a signal"):
        lay.block("yaw")


def test_shift_and_initial_phi_reproduce_build():
    lay = RegressorLayout(("a", "b"), ("u",), ny=3, nu=2)
    rng = np.random.default_rng(1)
    y = rng.standard_normal((30, 2))
    u = rng.standard_normal((30, 1))
    phi_all, _ = lay.build(y, u)
    phi = lay.initial_phi(y[:3], u[:3])
    np.testing.assert_array_equal(phi, phi_all[0])
    for t in range(3, 29):
        phi = lay.shift(phi, y[t], u[t])
        np.testing.assert_array_equal(phi, phi_all[t - 2])


def test_segments_are_checked():
    lay = RegressorLayout(("roll",), ("roll_cmd",))
    y = np.zeros(10)
    u = np.linspace(0, 1, 10)
    (ys, us), = lay.segments((y, u))
    assert ys.shape == (10, 1)
    bad = u.copy()
    bad[4] = np.nan
    with pytest.raises(DataError, match=r"segment 1 input 'roll_cmd' is not finite at sample 4"):
        lay.segments([(y, u), (y, bad)], "sweep.mcap")
    with pytest.raises(DataError, match="needs at least 3"):
        lay.segments((y[:2], u[:2]))
    with pytest.raises(DataError, match="expected"):
        lay.segments((np.zeros((10, 2)), u))
    with pytest.raises(DataError, match="10 output samples but 9"):
        lay.segments((y, u[:9]))
    with pytest.raises(DataError, match="no data"):
        lay.segments([])


def test_check_excitation_names_the_signal():
    lay = RegressorLayout(("roll",), ("roll_cmd", "airspeed"))
    y = np.linspace(0, 1, 50)[:, None]
    u = np.column_stack([np.sin(np.arange(50.0)), np.full(50, 18.0)])
    with pytest.raises(DataError, match="input 'airspeed' has no excitation"):
        check_excitation(lay, [(y, u)])


@pytest.mark.parametrize("bad", [{"ny": 0}, {"nu": 1.5}, {"dt": 0.0}, {"dt": float("nan")}])
def test_layout_validation(bad):
    kw = dict(output_names=("roll",), input_names=("roll_cmd",)) | bad
    with pytest.raises(DataError, match=next(iter(bad))):
        RegressorLayout(**kw)
    with pytest.raises(DataError, match="repeated"):
        RegressorLayout(("roll", "roll"), ("u",))


def test_generic_simulation_batches_and_matches_recursion():
    lay = RegressorLayout(("y",), ("u",), ny=2, nu=1, dt=0.1)
    model = ArxModel(lay, a=[[[-1.2, 0.5]]], b=[[[0.3]]], c=[0.0])
    assert isinstance(model, NarxModel)
    rng = np.random.default_rng(2)
    u = rng.standard_normal((3, 40, 1))
    y0 = rng.standard_normal((3, 2, 1))
    sim = simulate_generic(model, y0, u)
    assert sim.shape == (3, 40, 1)
    for i in range(3):
        y = np.zeros(40)
        y[:2] = y0[i, :, 0]
        for t in range(2, 40):
            y[t] = 1.2 * y[t - 1] - 0.5 * y[t - 2] + 0.3 * u[i, t - 1, 0]
        np.testing.assert_allclose(sim[i, :, 0], y, rtol=1e-12, atol=1e-12)
    # one-step on the simulated record is exact for the true model
    np.testing.assert_allclose(one_step(model, sim[0], u[0]), sim[0, 2:], atol=1e-12)
    np.testing.assert_allclose(free_run(model, sim[0], u[0]), sim[0], atol=1e-12)


def test_signal_ranges_and_what_leaves_them():
    from sysid.narx import checked_ranges, outside_ranges, signal_ranges

    lay = RegressorLayout(("roll",), ("roll_cmd", "airspeed"))
    y = np.linspace(-0.1, 0.2, 50)[:, None]
    u = np.column_stack([np.linspace(-0.3, 0.3, 50), np.full(50, 18.0)])
    r = signal_ranges(lay, [(y, u), (y[:10] * 2, u[:10])])
    assert r["roll"] == pytest.approx((-0.2, 0.2)) and r["airspeed"] == (18.0, 18.0)
    with pytest.raises(TypeError):
        r["roll"] = (0, 1)  # read-only
    assert outside_ranges(r, lay, y, u) == {}
    out = outside_ranges(r, lay, np.array([[0.0], [0.3], [0.5], [0.1]]), np.zeros((4, 2)) + [0.0, 18.0])
    assert out == {"roll": 0.5}
    assert outside_ranges(r, lay, np.array([[0.22]]), np.array([[0.0, 18.0]]), margin=0.1) == {}
    with pytest.raises(DataError, match="'pitch', which is not a signal"):
        checked_ranges(lay, {"pitch": (0, 1)}, "RbfNarx")
    with pytest.raises(DataError, match="min <= max"):
        checked_ranges(lay, {"roll": (1, 0)}, "RbfNarx")
    with pytest.raises(DataError, match="pair"):
        checked_ranges(lay, {"roll": 1.0}, "RbfNarx")
