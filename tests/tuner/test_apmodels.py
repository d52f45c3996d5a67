"""qpsil's models of ArduPilot's loops (tuner.apfilters, apcopter,
apfixedwing, aploops) on plants whose answer is known, and their
vectorisation: a lane of a population flies as the same gains alone."""

import math
from dataclasses import replace

import numpy as np
import pytest

from sysid.arx import ArxModel
from sysid.narx import RegressorLayout
from tuner import apcopter, apfixedwing, aploops
from tuner.apfilters import AcPid, Biquad, SlewLimiter, lowpass_alpha, sqrt_controller
from tuner.errors import TunerError

DT = 1.0 / 300.0
PARAMS = {"SCHED_LOOP_RATE": 300.0, "Q_M_THST_HOVER": 0.54, "INS_GYRO_FILTER": 20.0, "Q_A_ANG_RLL_P": 4.5,
          "Q_A_ACCEL_R_MAX": 40000.0, "Q_A_RATE_R_MAX": 75.0, "Q_A_RAT_RLL_P": 0.25, "Q_A_RAT_RLL_I": 0.25,
          "Q_A_RAT_RLL_D": 0.0036, "Q_A_RAT_RLL_FLTD": 10.0, "Q_A_RAT_RLL_SMAX": 50.0, "SCALING_SPEED": 15.0,
          "AIRSPEED_MIN": 14.0, "AIRSPEED_MAX": 25.0}


def rate_plant(inputs=("mix_roll",), b=(0.0014, 0.0093), pole=(0.9937, 0.937), extra=()):
    """The hover roll rate as identified (two poles: rotor inflow damping, motor lag)."""
    a1, a2 = -(pole[0] + pole[1]), pole[0] * pole[1]
    lay = RegressorLayout(("p",), inputs, 2, 2, DT)
    bb = np.zeros((1, len(inputs), 2))
    bb[0, 0] = b
    for i, row in enumerate(extra, start=1):
        bb[0, i] = row
    return ArxModel(lay, np.array([[[a1, a2]]]), bb, np.zeros(1))


def test_filters_and_the_square_root_controller():
    assert lowpass_alpha(DT, 0.0) == 1.0 and lowpass_alpha(DT, 20.0) == pytest.approx(DT / (DT + 1 / (2 * math.pi * 20)))
    f = Biquad(300.0, 20.0, 2)
    ys = [f(np.ones(2)) for _ in range(200)]
    assert ys[0][0] == pytest.approx(1.0) and ys[-1][0] == pytest.approx(1.0)  # starts at its first sample
    f2 = Biquad(300.0, 20.0, 1)
    f2.reset(np.zeros(1))
    step = [float(f2(np.ones(1))[0]) for _ in range(100)]
    assert step[0] < 0.1 and max(step) < 1.06 and step[-1] == pytest.approx(1.0, abs=1e-3)
    p, lim = np.array([4.5]), np.array([math.radians(400) / 2])
    lin = lim / p ** 2
    assert sqrt_controller(np.array([0.5 * lin[0]]), p, lim, DT)[0] == pytest.approx(0.5 * lin[0] * 4.5)
    e = np.array([0.2])
    assert sqrt_controller(e, p, lim, DT)[0] == pytest.approx(math.sqrt(2 * lim[0] * (0.2 - lin[0] / 2)))
    below, above = sqrt_controller(lin * (1 - 1e-9), p, lim, DT), sqrt_controller(lin * (1 + 1e-9), p, lim, DT)
    assert below[0] == pytest.approx(above[0], rel=1e-6)  # continuous where the laws meet
    assert sqrt_controller(-e, p, lim, DT)[0] == -sqrt_controller(e, p, lim, DT)[0]
    assert sqrt_controller(np.array([1e-4]), p, lim, 0.01)[0] == pytest.approx(1e-4 * 4.5)


def test_ac_pid_as_the_firmware_runs_it():
    pid = AcPid(1, DT, kp=0.5, ki=2.0, kd=0.0, kff=0.1, imax=0.05)
    out = pid.update(np.ones(1), np.zeros(1))  # first call: filters reset to the input, no kick
    assert out[0] == pytest.approx(0.5 + 2.0 * DT) and pid.ff[0] == pytest.approx(0.1)
    for _ in range(300):
        out = pid.update(np.ones(1), np.zeros(1))
    assert pid.integrator[0] == pytest.approx(0.05)  # IMAX
    held = AcPid(1, DT, kp=0.0, ki=1.0, kd=0.0)
    held.update(np.ones(1), np.zeros(1), limit=True)
    assert held.integrator[0] == 0.0  # limited: it may shrink, not grow
    d = AcPid(1, DT, kp=0.0, ki=0.0, kd=0.01, fltd=0.0)
    d.update(np.zeros(1), np.zeros(1))
    assert d.update(np.zeros(1), np.full(1, -0.003))[0] == pytest.approx(0.01 * 0.003 / DT)
    cap = AcPid(1, DT, kp=10.0, ki=0.0, kd=0.0, pdmax=0.2)
    assert cap.update(np.ones(1), np.zeros(1))[0] == pytest.approx(0.2)


def test_the_slew_limiter_leaves_a_step_alone_and_cuts_an_oscillation():
    s = SlewLimiter(np.array([50.0]), 1.0, 1)
    mods = [s.modifier(np.array([1.0 if k > 10 else 0.0]), DT)[0] for k in range(300)]
    assert min(mods) == 1.0
    s = SlewLimiter(np.array([50.0]), 1.0, 1)
    mods = [s.modifier(np.array([3.0 * math.sin(2 * math.pi * 8 * k * DT)]), DT)[0] for k in range(600)]
    assert mods[-1] < 0.5


def test_the_copter_loop_flies_the_stock_step_and_lanes_are_independent():
    cfg = apcopter.CopterConfig.of(PARAMS)
    base = apcopter.axis_params("roll", PARAMS)
    loop = apcopter.CopterLoop(rate_plant(), base, cfg)
    r = loop.step(0.2, 3.0)
    assert not r.diverged[0] and abs(r.attitude[0, -1] - 0.2) < 0.005
    assert np.max(r.rate_target) <= math.radians(75.0) + 1e-9  # Q_A_RATE_R_MAX
    gains = {"rate_p": np.array([0.25, 0.45, 5.0]), "angle_p": np.array([4.5, 8.0, 12.0])}
    many = loop.step(0.2, 3.0, gains, lanes=3)
    one = loop.step(0.2, 3.0, {"rate_p": 0.45, "angle_p": 8.0})
    np.testing.assert_allclose(many.attitude[1], one.attitude[0])
    assert many.diverged[2] or np.abs(many.attitude[2, -300:] - 0.2).max() > 0.01  # rate P 5 does not settle
    with pytest.raises(TunerError, match="dt"):
        apcopter.CopterLoop(rate_plant(), base, apcopter.CopterConfig(dt=0.01))


def test_the_drift_feeds_the_signed_square_of_the_velocity():
    drift = ArxModel(RegressorLayout(("vy",), ("roll",), 1, 1, DT), np.array([[[-1.0]]]), np.array([[[9.8 * DT]]]),
                     np.zeros(1))
    sag = rate_plant(("mix_roll", "vy_sq"), extra=((-2.5e-5, 0.0),))
    cfg = apcopter.CopterConfig.of(PARAMS)
    base = apcopter.axis_params("roll", PARAMS)
    flat = apcopter.CopterLoop(rate_plant(), base, cfg).step(0.2, 3.0)
    sagged = apcopter.CopterLoop(sag, base, cfg, drift=drift).step(0.2, 3.0)
    assert sagged.attitude[0, -1] < flat.attitude[0, -1] - 0.003  # the sideslip rolls it back


def test_fixed_wing_and_transition_loops():
    assert apfixedwing.speed_scaler(15.0, PARAMS) == pytest.approx(1.0)
    assert apfixedwing.speed_scaler(5.0, PARAMS) == pytest.approx(max(2.0, 15 / (0.7 * 14)))  # limited
    fw_cfg = apfixedwing.FixedWingConfig.of("roll", 18.0, PARAMS)
    assert not fw_cfg.hold_i and fw_cfg.scaler == pytest.approx(15 / 18)
    assert apfixedwing.FixedWingConfig.of("roll", 11.0, PARAMS).hold_i  # below AIRSPEED_MIN: I held
    assert not apfixedwing.FixedWingConfig.of("pitch", 11.0, PARAMS).hold_i  # pitch: below half of it
    surf = rate_plant(("aileron",), b=(0.05, 0.05), pole=(0.95, 0.6))
    fw = apfixedwing.FixedWingLoop(surf, apfixedwing.axis_params("roll", PARAMS), fw_cfg)
    r = fw.step(0.2, 3.0)
    assert not r.diverged[0] and 0.15 < r.attitude[0, -1] < 0.25 and np.all(np.abs(r.u) <= 1.0)
    two = rate_plant(("aileron", "mix_roll"), b=(0.01, 0.01), extra=((0.0014, 0.0093),))
    sp = aploops.spec("transition", "roll")
    tr = aploops.build(sp, two, PARAMS, airspeed=11.0)
    assert isinstance(tr, apfixedwing.TransitionLoop) and tr.config.reset_i
    rt = tr.step(0.2, 3.0)
    assert not rt.diverged[0] and abs(rt.attitude[0, -1] - 0.2) < 0.03
    weaker = tr.step(0.2, 3.0, copter={"rate_p": 0.01, "rate_i": 0.01})
    assert np.abs(weaker.attitude - rt.attitude).max() > 1e-3  # the lift motors fly the rate loop beside it


def test_the_lateral_cruise_model_gets_arduplanes_aileron_to_rudder_mix():
    # p, vy <- aileron, rudder, roll: the rudder rolls the aircraft the other way through the sideslip
    lay = RegressorLayout(("p", "vy"), ("aileron", "rudder", "roll"), 1, 1, DT)
    a = np.array([[[-0.95], [0.002]], [[0.0], [-0.99]]])  # the sideslip rolls it back (dihedral)
    b = np.zeros((2, 3, 1))
    b[0, 0, 0] = 0.05
    b[1, 1, 0] = 0.5
    b[0, 2, 0] = -1.0 * DT
    b[1, 2, 0] = 9.8 * DT
    lat = ArxModel(lay, a, b, np.zeros(2))
    cfg = apfixedwing.FixedWingConfig.of("roll", 18.0, {**PARAMS, "KFF_RDDRMIX": 0.5})
    assert cfg.rudder_mix == 0.5 and apfixedwing.FixedWingConfig.of("roll", 18.0, PARAMS).rudder_mix == 0.5
    base = apfixedwing.axis_params("roll", PARAMS)
    loop = apfixedwing.FixedWingLoop(lat, base, cfg, rate="p", control="aileron")
    assert loop.rudder_index == 1
    mixed = loop.step(0.2, 3.0)
    unmixed = apfixedwing.FixedWingLoop(lat, base, replace(cfg, rudder_mix=0.0), rate="p", control="aileron").step(0.2, 3.0)
    assert not mixed.diverged[0] and np.abs(mixed.attitude - unmixed.attitude).max() > 1e-3
    assert aploops.spec("fw", "roll").lateral == (("p", "vy"), ("aileron", "rudder", "roll"))
    assert aploops.spec("fw", "pitch").lateral is None and aploops.spec("transition", "roll").lateral is None


def test_specs_name_the_signals_of_each_mode():
    assert aploops.spec("quad", "roll").rate_inputs == ("mix_roll", "vy_sq")
    assert aploops.spec("transition", "pitch").rate_inputs == ("elevator", "mix_pitch", "pitch")
    assert aploops.spec("fw", "roll").rate_inputs == ("aileron", "roll")
    with pytest.raises(TunerError):
        aploops.spec("fw", "yaw")


def test_a_step_is_flown_from_level_flight_as_the_firmware_flies_it():
    # the filters reset to their first sample: a step at the first period would
    # skip the target filter; the model flies LEVEL_S level first, like a replay
    # of a flown step with its lead-in
    drift = ArxModel(RegressorLayout(("vy",), ("roll",), 1, 1, DT), np.array([[[-1.0]]]), np.array([[[9.8 * DT]]]),
                     np.zeros(1))
    sag = rate_plant(("mix_roll", "vy_sq"), extra=((-2.5e-5, 0.0),))
    cfg = apcopter.CopterConfig.of(PARAMS)
    loop = apcopter.CopterLoop(sag, apcopter.axis_params("roll", PARAMS), cfg, drift=drift)
    pre = int(round(apcopter.LEVEL_S / DT))
    n = int(round(3.0 / DT))
    r = loop.step(0.2, 3.0)
    flown = loop.run(np.r_[np.zeros(pre), np.full(n, 0.2)])
    assert r.attitude.shape == (1, n) and r.t[0] == 0.0
    np.testing.assert_allclose(r.attitude[0], flown.attitude[0, pre:])
    cold = loop.run(np.full(n, 0.2))  # from the first period
    assert np.abs(cold.attitude[0] - r.attitude[0]).max() > 1e-3
    more = loop.step(0.2, 3.0, drift_gain=1.5)  # the step passes the drift's variant on
    assert more.attitude[0, -1] < r.attitude[0, -1] - 1e-4
    surf = rate_plant(("aileron",), b=(0.05, 0.05), pole=(0.95, 0.6))
    fw = apfixedwing.FixedWingLoop(surf, apfixedwing.axis_params("roll", PARAMS),
                                   apfixedwing.FixedWingConfig.of("roll", 18.0, PARAMS))
    np.testing.assert_allclose(fw.step(0.2, 3.0).attitude[0],
                               fw.run(np.r_[np.zeros(pre), np.full(n, 0.2)]).attitude[0, pre:])
