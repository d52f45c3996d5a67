"""The attitude estimator on HIL_SENSOR: against the truth in hover and in
turning fixed-wing flight (where an accelerometer-levelling filter tilts),
in turbulence, with a small autopilot's sensor errors; and as a pure core."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.estimator import AttitudeEstimator, euler_of
from kernel.state import InitialCondition, Wind, euler_to_quaternion
from kernel.telemetry import FlightMode, ctrl_index
from sil.sensors import SensorSpec

from .inproc import InProcessFlight


def _errors(f: InProcessFlight, start: int) -> dict[str, np.ndarray]:
    a = np.array(f.ctrl[start:])
    out = {}
    for name in ("roll", "pitch", "yaw", "p", "q", "r"):
        e = a[:, ctrl_index(name)] - a[:, ctrl_index(name + "_true")]
        out[name] = np.remainder(e + math.pi, 2 * math.pi) - math.pi if name == "yaw" else e
    return out


def test_hover_in_light_turbulence_flies_on_the_estimate():
    f = InProcessFlight(ic=InitialCondition("hover", height_m=10.0), wind=Wind(1.8, 0.0, 0.0, "light"),
                        sensors=SensorSpec.typical(), seed=3)
    f.step()
    assert f.command(400, 1.0).ok  # arm in the air: HOVER
    assert f.run(40.0)
    assert f.mode == FlightMode.HOVER
    e = _errors(f, 500)  # after the 2 s settling at high gain and a margin
    # the accelerometer's bias (3 mg residual + 5 mg drift, 1 sigma) tilts the
    # estimate by as many mrad and no filter sees it: a bound of 3 sigma, and
    # what is left over is small
    for name, bound in (("roll", 0.02), ("pitch", 0.02), ("yaw", 0.03)):
        assert np.abs(e[name]).max() < bound, (name, np.abs(e[name]).max())
        assert (e[name] - e[name].mean()).std() < 0.003, name
    for name in ("p", "q", "r"):  # the gyro noise (3.4e-3 rad/s per sample) and a small bias
        assert e[name].std() < 0.006 and abs(e[name].mean()) < 0.003, name
    alt = np.array(f.ctrl)[500:, ctrl_index("alt")]
    assert np.abs(alt - 10.0).max() < 1.5


def test_banked_turn_in_cruise_does_not_tilt_the_estimate():
    # a 90 deg heading change at 30 deg of bank: the centripetal acceleration
    # is in the accelerometer, the velocity-aided correction takes it out
    f = InProcessFlight(ic=InitialCondition("cruise", airspeed_mps=18.0, height_m=50.0),
                        sensors=SensorSpec.typical(), seed=4)
    f.step()
    assert f.command(400, 1.0).ok
    assert f.mode == FlightMode.CRUISE
    f.run(3.0)
    f.ap.modes.tg.heading_sp = math.pi / 2
    assert f.run(25.0)
    a = np.array(f.ctrl)
    assert np.abs(a[:, ctrl_index("roll_true")]).max() > 0.4  # it did bank
    e = _errors(f, 300)
    assert np.abs(e["roll"]).max() < 0.025 and np.abs(e["pitch"]).max() < 0.025
    assert np.abs(e["yaw"]).max() < 0.05


def test_pure_core_levels_and_tracks_a_rotation():
    est = AttitudeEstimator()
    q = euler_to_quaternion(0.2, -0.1, 0.5)
    g = 9.80665
    # specific force at rest in body axes: -g times the body's down vector
    w, x, y, z = q
    down = (2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z)
    accel = tuple(-g * d for d in down)
    field = (0.4, 0.0, 0.1)
    # earth field in body axes: R^T m
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    mag = tuple(R.T @ np.array(field))
    for k in range(500):
        assert est.update(k * 0.01, 0.01, (0.0, 0.0, 0.0), accel, mag, (0.0, 0.0, 0.0), armed=False)
    roll, pitch, yaw = euler_of(est.q)
    assert (roll, pitch) == pytest.approx((0.2, -0.1), abs=1e-3)
    assert yaw == pytest.approx(0.5, abs=0.02)  # magnetic north: the field's inclination does not matter
    assert not est.update(5.0, 0.01, (math.nan, 0.0, 0.0), accel, mag, (0.0, 0.0, 0.0))
