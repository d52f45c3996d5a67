import math

import numpy as np
import pytest

from autopilot.pid import PID


def test_proportional_only():
    pid = PID(2.0, dt=0.01)
    assert pid.update(0.1, 0.0) == pytest.approx(0.2)


def test_no_derivative_kick_on_setpoint_step():
    pid = PID(0.0, 0.0, 1.0, dt=0.01)
    pid.update(0.0, 0.0)
    assert pid.update(1.0, 0.0) == 0.0  # derivative acts on the measurement only


def test_derivative_opposes_measured_motion_and_is_filtered():
    pid = PID(0.0, 0.0, 1.0, dt=0.01, d_cutoff_hz=0.0, out_min=-100, out_max=100)
    pid.update(0.0, 0.0)
    assert pid.update(0.0, 0.01) == pytest.approx(-1.0)  # dy/dt = 1 rad/s
    filt = PID(0.0, 0.0, 1.0, dt=0.01, d_cutoff_hz=5.0, out_min=-100, out_max=100)
    filt.update(0.0, 0.0)
    first = filt.update(0.0, 0.01)
    assert -1.0 < first < 0.0
    alpha = 1 - math.exp(-2 * math.pi * 5.0 * 0.01)
    assert first == pytest.approx(-alpha)


def test_integrator_accumulates_ki_e_dt():
    pid = PID(0.0, 0.5, 0.0, dt=0.01)
    for _ in range(100):
        out = pid.update(0.1, 0.0)
    assert out == pytest.approx(0.5 * 0.1 * 1.0)


def test_anti_windup_holds_integrator_while_saturated():
    pid = PID(10.0, 5.0, 0.0, dt=0.01)
    for _ in range(500):
        out = pid.update(1.0, 0.0)
    assert out == 1.0
    assert pid.integrator == 0.0  # P alone saturates: never integrated
    # once the error reverses the output leaves saturation at once
    assert pid.update(-0.05, 0.0) < 0.0


def test_integrator_limit():
    pid = PID(0.0, 10.0, 0.0, dt=0.01, i_max=0.3)
    for _ in range(1000):
        pid.update(1.0, 0.0)
    assert pid.integrator == pytest.approx(0.3)


def test_bumpless_gain_change():
    pid = PID(1.0, 0.2, 0.1, dt=0.01)
    y = 0.0
    for k in range(50):
        y += 0.001 * k
        out = pid.update(0.2, y)
    pid.set_gains(3.0, 0.8, 0.5)
    # same error and measurement as the last step: the output must not jump
    again = pid.update(0.2, y)
    assert again == pytest.approx(out, abs=0.2 * 0.8 * 0.01 + 1e-9)


def test_angle_wrap():
    pid = PID(1.0, dt=0.01, out_min=-10, out_max=10, angle_wrap=True)
    assert pid.update(math.pi - 0.1, -math.pi + 0.1) == pytest.approx(-0.2)


def test_vectorised_matches_scalar():
    gains = np.array([[0.5, 0.1, 0.0], [1.5, 0.08, 0.0], [2.39, 0.32, 0.34]])
    vec = PID(gains[:, 0], gains[:, 1], gains[:, 2], dt=0.01)
    scal = [PID(*g, dt=0.01) for g in gains]
    rng = np.random.default_rng(1)
    for _ in range(200):
        y = rng.normal(0, 0.3, size=3)
        out_v = vec.update(0.2, y)
        out_s = [p.update(0.2, float(yi)) for p, yi in zip(scal, y)]
        np.testing.assert_allclose(out_v, out_s, rtol=0, atol=1e-12)


def test_bad_construction():
    with pytest.raises(ValueError, match="dt"):
        PID(1.0, dt=0.0)
    with pytest.raises(ValueError, match="inverted"):
        PID(1.0, dt=0.01, out_min=1.0, out_max=-1.0)


def test_set_limits_moves_the_limits_and_shifts_the_integrator():
    pid = PID(1.0, 1.0, dt=0.1, out_min=-0.4, out_max=0.5)
    pid.update(0.2, 0.0)
    before = pid.integrator
    out_before = 0.3 + pid.update(0.2, 0.0)  # trim 0.3 + PID
    i_max = pid.i_max
    # the trim moves 0.3 -> 0.25: limits up by 0.05, integrator up by 0.05
    pid.set_limits(-0.35, 0.55, shift=0.05)
    assert (pid.out_min, pid.out_max) == (-0.35, 0.55) and pid.i_max == i_max
    assert pid.integrator == pytest.approx(before + 0.02 + 0.05)
    pid.ki = 0.0  # no new integration: the next output is the old total again
    assert 0.25 + pid.update(0.2, 0.0) == pytest.approx(out_before)
    with pytest.raises(ValueError, match="inverted"):
        pid.set_limits(1.0, 0.0)
