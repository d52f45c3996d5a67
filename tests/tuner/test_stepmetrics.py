import math

import numpy as np
import pytest
from scipy.optimize import brentq

from tuner.errors import TunerError
from tuner.stepmetrics import step_metrics

DT = 1e-3
T = np.arange(0.0, 6.0, DT)
ZETAS = np.array([0.15, 0.3, 0.5, 0.7, 0.9])
WN = 8.0
A = 0.2


def second_order(t, zeta, wn):
    """Unit step response of wn^2 / (s^2 + 2 zeta wn s + wn^2), 0 < zeta < 1."""
    wd = wn * math.sqrt(1 - zeta ** 2)
    phase = math.acos(zeta)
    return 1.0 - np.exp(-zeta * wn * t) * np.sin(wd * t + phase) / math.sqrt(1 - zeta ** 2)


@pytest.fixture(scope="module")
def underdamped():
    y = A * np.stack([second_order(T, z, WN) for z in ZETAS])
    return step_metrics(T, y, A)


def test_overshoot_and_peak_time_of_second_order(underdamped):
    os_exact = 100 * np.exp(-ZETAS * np.pi / np.sqrt(1 - ZETAS ** 2))
    tp_exact = np.pi / (WN * np.sqrt(1 - ZETAS ** 2))
    assert underdamped.overshoot_pct == pytest.approx(os_exact, rel=1e-5)
    assert underdamped.peak_time == pytest.approx(tp_exact, abs=DT / 10)


def test_rise_time_of_second_order_matches_root_finding(underdamped):
    for zeta, tr in zip(ZETAS, underdamped.rise_time):
        f = lambda t, lvl: second_order(np.array([t]), zeta, WN)[0] - lvl  # noqa: E731
        t_peak = np.pi / (WN * math.sqrt(1 - zeta ** 2))
        exact = brentq(f, 0, t_peak, args=(0.9,)) - brentq(f, 0, t_peak, args=(0.1,))
        assert tr == pytest.approx(exact, abs=1e-5)


def test_settling_time_of_second_order(underdamped):
    for zeta, ts in zip(ZETAS, underdamped.settling_time):
        wd = WN * math.sqrt(1 - zeta ** 2)
        # the envelope enters the band here; the response itself within the last half period before
        t_env = -math.log(0.02 * math.sqrt(1 - zeta ** 2)) / (zeta * WN)
        assert t_env - math.pi / wd <= ts <= t_env + DT
        # exact: the last band crossing, by root finding on the analytic response
        g = lambda t: abs(second_order(np.array([t]), zeta, WN)[0] - 1.0) - 0.02  # noqa: E731
        grid = np.arange(0.0, t_env + DT, DT / 4)
        vals = np.abs(second_order(grid, zeta, WN) - 1.0) - 0.02
        k = np.nonzero(vals > 0)[0][-1]
        exact = brentq(g, grid[k], grid[k + 1])
        assert ts == pytest.approx(exact, abs=1e-5)
        assert ts == pytest.approx(4.0 / (zeta * WN), rel=0.35)  # the textbook 4 / (zeta wn)


def test_first_order_response():
    tau = np.array([0.05, 0.2, 0.5])
    y = A * (1 - np.exp(-T[None, :] / tau[:, None]))
    m = step_metrics(T, y, A, tail=0.1)
    assert m.rise_time == pytest.approx(tau * math.log(9), abs=1e-6)
    assert m.settling_time == pytest.approx(tau * math.log(50), abs=1e-5)
    assert (m.overshoot_pct == 0).all()
    # monotone: peaks at the end, as stepinfo (the fastest lane reaches 1.0 in floating point earlier)
    assert m.peak_time[1:] == pytest.approx(T[-1])
    Tf = T[-1]
    itae = A * tau ** 2 * (1 - np.exp(-Tf / tau) * (1 + Tf / tau))
    assert m.itae == pytest.approx(itae, rel=1e-4)  # trapezoid error ~ (dt / tau)^2
    tail = T[-600:]
    assert m.steady_state_error == pytest.approx(A * np.exp(-tail[None, :] / tau[:, None]).mean(axis=1), rel=1e-9)
    assert m.horizon == pytest.approx(6.0)
    assert not m.unstable.any() and not m.diverged.any()


def test_negative_step_is_the_mirror_image():
    y = A * second_order(T, 0.4, WN)
    up = step_metrics(T, y, A).as_dict()
    down = step_metrics(T, -y, -A).as_dict()
    for k in ("overshoot_pct", "rise_time", "peak_time", "settling_time", "itae"):
        assert down[k] == pytest.approx(up[k])
    assert down["steady_state_error"] == pytest.approx(-up["steady_state_error"])


def test_response_that_never_rises():
    m = step_metrics(T, np.zeros((2, len(T))), A)
    assert np.isinf(m.rise_time).all() and np.isinf(m.settling_time).all()
    assert (m.overshoot_pct == 0).all()
    assert m.steady_state_error == pytest.approx([A, A])
    half = step_metrics(T, 0.5 * A * (1 - np.exp(-T / 0.1)), A)
    assert np.isinf(half.rise_time) and np.isinf(half.settling_time)


def test_diverged_and_non_finite_lanes_get_inf_metrics():
    y = np.stack([A * (1 - np.exp(-T / 0.1))] * 3)
    y[2, 100:] = np.nan
    m = step_metrics(T, y, A, u=np.zeros_like(y), diverged=np.array([False, True, False]))
    assert m.diverged.tolist() == [False, True, True]
    for field in (m.overshoot_pct, m.rise_time, m.peak_time, m.settling_time, m.steady_state_error, m.itae):
        assert np.isfinite(field[0]) and np.isinf(field[1:]).all()


def test_unstable_loops_are_flagged():
    t = np.arange(0.0, 3.0, 0.01)
    grows = A * (1 - np.exp(0.8 * t) * np.cos(12 * t))
    limit_cycle = A * (1 + 0.5 * np.sin(15 * t))
    decays = A * second_order(t, 0.05, 10.0)          # light damping, still converging
    slow = A * second_order(t, 0.3, 1.2)              # period longer than the horizon
    drift = A * (1 + 3 * t)                           # runs away without oscillating
    m = step_metrics(t, np.stack([grows, limit_cycle, decays, slow, drift]), A)
    assert m.unstable.tolist() == [True, True, False, False, True]


def test_command_metrics():
    t = np.arange(5) * 0.1
    y = np.full((1, 5), A)
    u = np.array([[1.0, 1.0, -1.0, 0.5, 0.5]])
    sat = np.array([[True, True, True, False, False]])
    m = step_metrics(t, y, A, u=u, saturated=sat)
    assert m.effort == pytest.approx([(1 + 1 + 1 + 0.25 + 0.25) * 0.1])
    assert m.variation == pytest.approx([0 + 2 + 1.5 + 0])
    assert m.saturation_time == pytest.approx([0.3])
    bare = step_metrics(t, y, A)
    assert np.isnan(bare.effort).all() and (bare.saturation_time == 0).all()


def test_lane_and_as_dict():
    y = A * np.stack([second_order(T, z, WN) for z in (0.3, 0.6)])
    m = step_metrics(T, y, A)
    d = m.lane(1).as_dict()
    assert d["overshoot_pct"] == pytest.approx(float(m.overshoot_pct[1]))
    assert d["amplitude"] == A
    with pytest.raises(TunerError, match="single lane"):
        m.as_dict()


@pytest.mark.parametrize("kwargs, message", [
    (dict(t=np.arange(10.0), y=np.zeros(9), amplitude=A), "last axis must match t"),
    (dict(t=np.r_[0.0, 1.0, 1.0, 2.0], y=np.zeros(4), amplitude=A), "strictly increasing"),
    (dict(t=np.arange(10.0), y=np.zeros(10), amplitude=0.0), "non-zero"),
    (dict(t=np.arange(10.0), y=np.zeros(10), amplitude=A, tail=0.0), "tail"),
    (dict(t=np.arange(10.0), y=np.zeros(10), amplitude=A, u=np.zeros(9)), "u has shape"),
])
def test_bad_input(kwargs, message):
    with pytest.raises(TunerError, match=message):
        step_metrics(**kwargs)
