"""The ArduPilot collection plans, their signals, and the mixer recovered
from the motors (qpsil.apcollect, qpsil.apdata): no firmware needed."""

import numpy as np
import pytest

from kernel import channels
from kernel.errors import ConfigError
from qpsil.apcollect import CollectOptions, mixer_scale, plan
from qpsil.apdata import mixer_inputs, thrust_of_command
from sil.ardupilot.session import check_scenario
from sil.scenario import parse_scenario
from sysid.signals import TABLE2_AMPLITUDE, Axis, Regime

P = {"Q_M_SPIN_MIN": 0.15, "Q_M_SPIN_MAX": 0.95, "Q_M_THST_EXPO": 0.7}


def test_the_mixer_is_recovered_exactly_from_the_motors():
    rng = np.random.default_rng(1)
    thr, roll, pitch, yaw = 0.54, rng.uniform(-0.1, 0.1, 50), rng.uniform(-0.1, 0.1, 50), rng.uniform(-0.05, 0.05, 50)
    T = (thr + 0.5 * np.outer(roll, channels.ROLL_SIGN) + 0.5 * np.outer(pitch, channels.PITCH_SIGN)
         + 0.5 * np.outer(yaw, channels.YAW_SIGN))
    e = 0.7  # ArduPilot's thrust curve forward: cmd = min + (max - min) ((e - 1) + sqrt((1 - e)^2 + 4 e T)) / 2e
    cmd = 0.15 + 0.8 * ((e - 1) + np.sqrt((1 - e) ** 2 + 4 * e * T)) / (2 * e)
    np.testing.assert_allclose(thrust_of_command(cmd, P), T, atol=1e-12)
    m = mixer_inputs(cmd, P)
    for name, want in (("roll", roll), ("pitch", pitch), ("yaw", yaw)):
        np.testing.assert_allclose(m[name], want, atol=1e-12)
    np.testing.assert_allclose(m["thrust"], thr, atol=1e-12)


def test_the_plans_are_scenarios_ardupilot_flies():
    opts = CollectOptions(sweep_s=10.0)
    for held in (False, True):
        text, planner = plan(opts, held_out=held)
        scen = parse_scenario(text)
        check_scenario(scen)
        tests = [(i, s) for i, s in enumerate(scen.steps) if s.action == "test"]
        assert {(s.axis, s.signal, s.injection) for _, s in tests} >= {("roll", "doublet", "setpoint")}
        assert scen.seed == (1 if held else 0)
        for i, s in tests:
            if s.injection == "output" and not (s.signal == "sweep" and i < 12):
                got = planner.waveform(i, s, "fw", 600.0)
                if got is not None:
                    samples, target = got
                    assert target in ("surface", "mixer") and np.max(np.abs(samples)) <= s.amplitude + 1e-12
    text, planner = plan(opts)
    scen = parse_scenario(text)
    i, sweep = next((i, s) for i, s in enumerate(scen.steps) if s.signal == "sweep")
    assert sweep.amplitude == pytest.approx(TABLE2_AMPLITUDE[(Regime.QUAD, Axis.ROLL)] * mixer_scale(), abs=1e-4)
    assert planner.systemid(i, sweep) == {"SID_F_START_HZ": 0.5, "SID_F_STOP_HZ": 8.0, "SID_T_FADE_IN": 2.0,
                                          "SID_T_FADE_OUT": 1.0}
    fw = [s for s in scen.steps if s.action == "test" and s.signal == "sweep" and s.injection == "output"]
    assert len(fw) == 2 + 2 * 2 + 2  # hover SystemID, transition surface + mixer, cruise surface; per axis


def test_options_are_checked():
    with pytest.raises(ConfigError, match="--modes"):
        CollectOptions(modes=("hover",))
    with pytest.raises(ConfigError, match="--sweep-s"):
        CollectOptions(sweep_s=1.0)
    assert CollectOptions(modes=("fw", "quad")).modes == ("quad", "fw")
