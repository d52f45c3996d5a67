"""tuner.stepfit: the model corrected by a held step, on synthetic plants whose
effectiveness, delay and flight-path load are known, also with sensor noise
and a gust in the flight."""

import numpy as np
import pytest

from kernel.gains import Gains
from tests.tuner.plants import lagged_plant, roll_plant
from tuner.closedloop import ClosedLoop, FlightLoad, PlantSet, PlantVariant
from tuner.errors import TunerError
from tuner.stepfit import Calibration, HeldStep, calibrate, calibrated


def held_step_of(loop, gains, *, load=(0.0, 1.0), gain=1.0, delay=0, seconds=5.0, amplitude=0.2,
                 noise=0.0, gust=None, seed=0):
    """A held step 'flown' on ``loop``'s model made ``gain`` x as effective,
    ``delay`` periods late and with the flight load ``load`` (gain, tau);
    ``noise`` rad of white sensor noise on the recorded angle, ``gust`` a
    (start s, length s, command) pulse on the plant input."""
    n = int(round(seconds / loop.dt))
    truth = loop.around(PlantSet(loop.model, [PlantVariant(gain, delay)]), loads={})
    sp = np.zeros((n, len(loop.loop_names)))
    sp[:, loop.loop_names.index(loop.tuned)] = amplitude
    inj = None
    if gust is not None:
        t = np.arange(n) * loop.dt
        inj = np.zeros_like(sp)
        inj[(t >= gust[0]) & (t < gust[0] + gust[1]), loop.loop_names.index(loop.tuned)] = gust[2]
    tr = truth.simulate(truth.full_gains(gains), sp, injection=inj, load=(np.array([load[0]]), np.array([load[1]])))
    y = tr.output(loop.tuned)[0]
    if noise:
        y = y + np.random.default_rng(seed).normal(0.0, noise, y.shape)
    return HeldStep(tr.t, y, sp[:, 0], Gains.of(gains), label="synthetic")


@pytest.fixture(scope="module")
def loop():
    return ClosedLoop(lagged_plant(8.0, 20.0, 0.03))


def test_the_plain_model_needs_no_correction(loop):
    cal = calibrate(loop, [held_step_of(loop, Gains(2.0, 0.2, 0.3))])
    assert cal.gain == pytest.approx(1.0, abs=0.03) and cal.delay == 0
    assert abs(cal.load.gain * 0.2) < 0.02  # a load of at most 1 % of full command
    assert cal.rms_after <= cal.rms_before + 1e-12


@pytest.mark.parametrize("gain, delay, load", [
    (1.2, 1, (-1.5, 4.0)),     # a quad's sag: more effective, a period late, a restoring load
    (0.85, 0, (0.4, 0.5)),     # a spiral's creep: a quick load the way the step goes
    (1.0, 2, (-3.0, 60.0)),    # a ramp over the hold: only its rate shows
])
def test_known_corrections_are_found(loop, gain, delay, load):
    step = held_step_of(loop, Gains(2.0, 0.2, 0.3), gain=gain, delay=delay, load=load)
    cal = calibrate(loop, [step])
    assert cal.gain == pytest.approx(gain, abs=0.06) and cal.delay == delay
    # what the hold shows of the load is its effect over the hold: compare that
    t = step.t
    want = load[0] * (1 - np.exp(-t / load[1]))
    got = cal.load.gain * (1 - np.exp(-t / cal.load.tau))
    assert np.max(np.abs(got - want)) * 0.2 < 0.01
    assert cal.rms_after < 0.2 * cal.rms_before
    # the corrected loop flies the step as the 'flight' did
    fixed = calibrated(loop, cal)
    sp = np.full((len(t), 1), 0.2)
    y = fixed.simulate(fixed.full_gains(step.gains), sp).output("roll")[0]
    assert np.sqrt(np.mean((y - step.y) ** 2)) == pytest.approx(cal.rms_after, rel=1e-6)


def test_noise_and_a_gust_do_not_fool_the_fit(loop):
    """0.5 mrad of sensor noise (more than a gyro-fed estimate, i12's HIL_SENSOR) and a 0.3 s gust of 10 %
    command in mid-hold (one way in one flight, the other way in the other): the fit still finds the load,
    and two steps average the gusts out."""
    clean = calibrate(loop, [held_step_of(loop, Gains(2.0, 0.2, 0.3), gain=1.1, load=(-1.0, 3.0))])
    noisy = [held_step_of(loop, Gains(2.0, 0.2, 0.3), gain=1.1, load=(-1.0, 3.0), noise=5e-4, seed=s,
                          gust=(2.0 + s, 0.3, 0.1 * (-1) ** s)) for s in (1, 2)]
    one, both = calibrate(loop, noisy[:1]), calibrate(loop, noisy)
    for cal in (one, both):
        assert cal.gain == pytest.approx(1.1, abs=0.06)
        assert cal.load.gain / cal.load.tau == pytest.approx(clean.load.gain / clean.load.tau, rel=0.35)
    t = np.linspace(0, 5, 50)

    def effect(c):
        return c.load.gain * (1 - np.exp(-t / c.load.tau))

    # in command for a 0.2 rad step: within 2 % of full command of the clean fit
    assert 0.2 * np.max(np.abs(effect(both) - effect(clean))) < 0.02
    assert 0.2 * np.max(np.abs(effect(one) - effect(clean))) < 0.03


def test_no_steps_is_the_identity_and_bad_steps_are_refused(loop):
    cal = calibrate(loop, [])
    assert cal == Calibration() and cal.is_identity and "no held step" in str(cal)
    assert calibrated(loop, cal).model is loop.model and not calibrated(loop, cal).loads
    with pytest.raises(TunerError, match="finite"):
        HeldStep(np.arange(20) * 0.01, np.full(20, np.nan), np.zeros(20), Gains(1, 0, 0))
    with pytest.raises(TunerError, match="differ in length"):
        HeldStep(np.arange(20) * 0.01, np.zeros(19), np.zeros(20), Gains(1, 0, 0))


def test_a_flight_load_in_the_closed_loop_is_a_lag_of_the_angle():
    plant = roll_plant()
    loop = ClosedLoop(plant, loads={"roll": FlightLoad(-2.0, 1.0)})
    plain = ClosedLoop(plant)
    tr, tp = loop.step([[2.0, 0.0, 0.3]], 0.2, 4.0), plain.step([[2.0, 0.0, 0.3]], 0.2, 4.0)
    # a P-D loop holds a restoring load at a lower angle: y = kp (A - y) / (kp + |gain|)
    assert tr.output("roll")[0, -1] == pytest.approx(0.2 * 2.0 / (2.0 + 2.0), rel=0.02)
    assert tp.output("roll")[0, -1] == pytest.approx(0.2, rel=0.02)
    # the recorded command is the PID's, not the load's
    np.testing.assert_allclose(tr.command("roll")[0, -1], 2.0 * (0.2 - tr.output("roll")[0, -1]), atol=2e-3)
    with pytest.raises(TunerError, match="not a loop"):
        ClosedLoop(plant, loads={"pitch": FlightLoad(-1.0, 1.0)})
    with pytest.raises(TunerError, match="tau"):
        FlightLoad(1.0, 0.0)
