"""The HIL_SENSOR model: physics of each reading, error statistics, rates,
delays, seeding."""

import dataclasses
import math

import numpy as np
import pytest

from kernel.errors import ConfigError
from kernel.state import euler_to_quaternion
from sil.sensors import (
    BARO_BITS,
    HOME_FIELD,
    IMU_BITS,
    MAG_BITS,
    PITOT_BITS,
    EarthField,
    SensorModel,
    SensorSpec,
    body_field,
    pressure_altitude_m,
)
from tests.sil.wire.test_messages import make_state

FIELD = EarthField(0.4, 0.0, 0.1)


@pytest.mark.parametrize(
    "rpy, expected",
    [
        ((0.0, 0.0, 0.0), (0.4, 0.0, 0.1)),
        ((0.0, 0.0, math.pi / 2), (0.0, -0.4, 0.1)),  # nose east: north is on the left
        ((0.0, 0.0, math.pi), (-0.4, 0.0, 0.1)),
        ((math.pi / 2, 0.0, 0.0), (0.4, 0.1, 0.0)),  # right wing down: down is +y
        ((0.0, math.pi / 2, 0.0), (-0.1, 0.0, 0.4)),  # nose up: down is -x
    ],
)
def test_magnetometer_rotates_earth_field_into_body(rpy, expected):
    assert body_field(*euler_to_quaternion(*rpy), FIELD) == pytest.approx(expected, abs=1e-12)


def test_noise_free_reading_is_the_truth():
    vs = make_state(roll=0.0, pitch=0.0, yaw=0.0)
    s = SensorModel().sample(vs, 5000)
    assert s.time_usec == 5000 and s.fields_updated == 0x1FFF
    assert (s.xacc, s.yacc, s.zacc) == (vs.ax, vs.ay, vs.az)
    assert (s.xgyro, s.ygyro, s.zgyro) == (vs.p, vs.q, vs.r)
    assert (s.xmag, s.ymag, s.zmag) == pytest.approx(
        (HOME_FIELD.north_g, HOME_FIELD.east_g, HOME_FIELD.down_g), abs=1e-12)
    assert s.abs_pressure_hpa == pytest.approx(1012.05)
    assert s.diff_pressure_hpa == pytest.approx(1.876)
    assert s.temperature_c == vs.temperature_c


def test_pressure_altitude_isa():
    assert pressure_altitude_m(1013.25) == pytest.approx(0.0, abs=1e-9)
    assert pressure_altitude_m(898.76) == pytest.approx(1000.0, abs=1.0)  # ISA table
    assert pressure_altitude_m(1012.05) == pytest.approx(10.0, abs=0.2)  # ~8.3 m/hPa
    assert math.isnan(pressure_altitude_m(0.0))


def _readings(model, states):
    return [model.sample(vs, 10_000 * k) for k, vs in enumerate(states)]


def test_errors_are_seeded_and_have_the_configured_spread():
    vs = make_state()
    spec = SensorSpec.typical()
    runs = [_readings(SensorModel(spec, np.random.default_rng(seed)), [vs] * 3000) for seed in (7, 7, 8)]
    assert runs[0] == runs[1]
    assert runs[2][0] != runs[0][0]
    gx = np.array([s.xgyro for s in runs[0]]) - vs.p
    white = spec.gyro_nd * math.sqrt(100.0)  # per-sample sigma at 100 Hz
    # white noise around a bias that drifts far slower than the 30 s here
    assert np.diff(gx).std() / math.sqrt(2) == pytest.approx(white, rel=0.1)
    az = np.array([s.zacc for s in runs[0]]) - vs.az
    assert np.diff(az).std() / math.sqrt(2) == pytest.approx(spec.accel_nd * 10.0, rel=0.1)
    # pressure altitude follows the noisy pressure, so the baro is self-consistent
    assert runs[0][0].pressure_alt_m == pytest.approx(pressure_altitude_m(runs[0][0].abs_pressure_hpa))


def test_biases_differ_per_seed_and_drift_like_gauss_markov():
    vs = make_state()
    spec = SensorSpec.typical()
    means = np.array([[s.xgyro - vs.p for s in _readings(SensorModel(spec, np.random.default_rng(seed)),
                                                             [vs] * 200)] for seed in range(200)]).mean(axis=1)
    # turn-on residual and the stationary drift: sqrt(0.05^2 + 0.05^2) deg/s across seeds
    expected = math.hypot(spec.gyro_bias_rps, spec.gyro_drift_rps)
    assert means.std() == pytest.approx(expected, rel=0.25)


def test_baro_and_pitot_rates_and_hold():
    vs = make_state()
    spec = SensorSpec.typical()
    r = _readings(SensorModel(spec, np.random.default_rng(1)), [vs] * 20)
    for k, s in enumerate(r):
        assert s.fields_updated & (IMU_BITS | MAG_BITS) == IMU_BITS | MAG_BITS
        assert bool(s.fields_updated & BARO_BITS) == (k % 2 == 0)  # 50 Hz of 100
        assert s.fields_updated & PITOT_BITS  # 100 Hz
        if k % 2:
            assert s.abs_pressure_hpa == r[k - 1].abs_pressure_hpa  # held
    lsb = spec.pitot_lsb_pa
    for s in r:
        counts = s.diff_pressure_hpa * 100.0 / lsb
        assert counts == pytest.approx(round(counts), abs=1e-6)  # quantised


def test_delays_read_the_past():
    spec = dataclasses.replace(SensorSpec.ideal(), imu_delay_s=0.005, baro_delay_s=0.02, pitot_delay_s=0.01,
                               baro_sigma_pa=1e-12)  # a negligible error makes it a real model
    states = [make_state(p=0.1 * k) for k in range(10)]
    states = [dataclasses.replace(s, static_pressure_pa=100_000.0 + k, dynamic_pressure_pa=200.0 + k)
              for k, s in enumerate(states)]
    r = _readings(SensorModel(spec, np.random.default_rng(0)), states)
    for k in range(3, 10):
        assert r[k].xgyro == pytest.approx(0.1 * k - 0.05, abs=1e-9)  # half a step late, interpolated
        assert r[k].diff_pressure_hpa == pytest.approx((200.0 + k - 1) / 100.0, abs=1e-9)
        assert r[k].abs_pressure_hpa == pytest.approx((100_000.0 + k - 2) / 100.0, abs=1e-9)


def test_spec_is_validated():
    with pytest.raises(ConfigError, match="gyro_nd"):
        SensorSpec(gyro_nd=-1.0)
    with pytest.raises(ConfigError, match="Generator"):
        SensorModel(SensorSpec.typical())
    with pytest.raises(ConfigError, match="imu_delay_s"):
        SensorModel(dataclasses.replace(SensorSpec.typical(), imu_delay_s=0.02), np.random.default_rng(0))
    assert SensorSpec.ideal().is_ideal and not SensorSpec.typical().is_ideal


def test_fields_path_equals_sample_path():
    vs = make_state()
    assert SensorModel().fields(vs, 3) == SensorModel().sample(vs, 3).fields()
    noisy = [SensorModel(SensorSpec.typical(), np.random.default_rng(1)) for _ in range(2)]
    assert noisy[0].fields(vs, 3) == noisy[1].sample(vs, 3).fields()
