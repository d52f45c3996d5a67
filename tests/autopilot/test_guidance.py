import math
from dataclasses import replace

import pytest

from autopilot.config import default_config
from autopilot.guidance import ClimbController, FixedWingGuidance, PositionController, wrap_pi

DT = 0.01
CFG = default_config()


def test_climb_holds_hover_thrust_at_rest_and_compensates_tilt():
    c = ClimbController(CFG.climb, DT)
    assert c.update(10.0, 10.0, 0.0, 1.0) == pytest.approx(CFG.climb.hover_thrust)
    tilted = c.update(10.0, 10.0, 0.0, math.cos(0.3))
    assert tilted == pytest.approx(CFG.climb.hover_thrust / math.cos(0.3), rel=1e-3)


def test_climb_rate_setpoint_is_limited():
    c = ClimbController(CFG.climb, DT)
    assert c.climb_rate_setpoint(100.0, 0.0) == CFG.climb.vz_up_max
    assert c.climb_rate_setpoint(0.0, 100.0) == -CFG.climb.vz_dn_max
    assert c.climb_rate_setpoint(10.5, 10.0) == pytest.approx(0.5 * CFG.climb.alt_p)


def point_mass_climb(c: ClimbController, alt_sp: float, seconds: float, t_max_per_frac=20.0):
    """Vertical point mass: accel = t_max_per_frac * (thrust - hover)."""
    alt = climb = 0.0
    hist = []
    for _ in range(int(seconds / DT)):
        thr = c.update(alt_sp, alt, climb, 1.0)
        climb += t_max_per_frac * (thr - CFG.climb.hover_thrust) * DT
        alt += climb * DT
        hist.append(alt)
    return hist


def test_climb_loop_settles_without_large_overshoot():
    c = ClimbController(CFG.climb, DT)
    hist = point_mass_climb(c, 10.0, 30.0)
    assert hist[-1] == pytest.approx(10.0, abs=0.05)
    assert max(hist) < 10.5


def test_climb_gain_change_is_bumpless_including_hover_thrust():
    c = ClimbController(CFG.climb, DT)
    for _ in range(50):
        before = c.update(10.0, 9.0, 0.5, 1.0)
    c.set_gains(replace(CFG.climb, hover_thrust=0.55, vz_p=0.3))
    after = c.update(10.0, 9.0, 0.5, 1.0)
    assert abs(after - before) < 0.01


def test_climb_integrator_does_not_wind_up_on_the_ground():
    c = ClimbController(CFG.climb, DT)
    for _ in range(3000):  # 30 s pushing against the ground
        thr = c.update(10.0, 0.0, 0.0, 1.0)
    assert thr == CFG.climb.thrust_max or thr <= CFG.climb.thrust_max
    assert abs(c.pid.integrator) <= c.pid.i_max + 1e-12


def test_position_error_north_tilts_nose_down_heading_north():
    p = PositionController(CFG.position, DT)
    roll, pitch = p.update(5.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw=0.0)
    assert pitch < 0.0 and abs(roll) < 1e-9
    p.reset()
    roll, pitch = p.update(5.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw=math.pi / 2)  # heading east: north is left
    assert roll < 0.0 and abs(pitch) < 1e-9


def test_position_velocity_and_tilt_limits():
    p = PositionController(CFG.position, DT)
    vn, ve = p.velocity_setpoint(1000.0, 1000.0, 0.0, 0.0)
    assert math.hypot(vn, ve) == pytest.approx(CFG.position.vel_max)
    roll, pitch = p.update(1000.0, 0.0, 0.0, 0.0, -20.0, 0.0, 0.0)
    assert abs(pitch) <= CFG.position.tilt_max + 1e-12
    assert abs(pitch) == pytest.approx(math.atan(CFG.position.acc_max / 9.80665))


def test_lateral_speed_hold_rolls_against_drift():
    p = PositionController(CFG.position, DT)
    roll = p.lateral(0.0, 0.0, 2.0, yaw=0.0)  # drifting right (east) while heading north
    assert roll < 0.0


def test_fixed_wing_loops_signs():
    f = FixedWingGuidance(CFG.fixed_wing, DT)
    assert f.pitch_setpoint(100.0, 90.0) > CFG.fixed_wing.pitch_trim
    f.reset()
    assert f.pitch_setpoint(100.0, 110.0) < CFG.fixed_wing.pitch_trim
    assert f.throttle(18.0, 16.0) > CFG.fixed_wing.thr_trim
    assert f.roll_setpoint(0.5, 0.0) > 0.0
    assert f.roll_setpoint(math.pi, 0.0) == pytest.approx(-CFG.fixed_wing.roll_max)  # wrap: -pi
    assert abs(f.roll_setpoint(3.0, 0.0)) == pytest.approx(CFG.fixed_wing.roll_max)


def test_pitch_limit_override_does_not_wind_up():
    f = FixedWingGuidance(CFG.fixed_wing, DT)
    for _ in range(2000):
        sp = f.pitch_setpoint(200.0, 100.0, pitch_max=0.1)
    assert sp == pytest.approx(0.1)
    assert f.alt_pid.out_max == pytest.approx(CFG.fixed_wing.pitch_max - CFG.fixed_wing.pitch_trim)
    # the integrator stopped at the override: the error reversing shows at once
    assert f.pitch_setpoint(100.0, 101.0) < 0.1


def test_wrap_pi():
    assert wrap_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_pi(-3 * math.pi / 2) == pytest.approx(math.pi / 2)
