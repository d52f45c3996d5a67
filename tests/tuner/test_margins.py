"""tuner.margins and tuner.bounds: margins of the autopilot's PID around a
linearised model, checked against python-control (the real thing) and
against plants whose margins are known in closed form; the plant's bounds."""

import math

import numpy as np
import pytest

from kernel.gains import Gains
from tests.tuner.plants import LinearNarx, arx_from_tf, lagged_plant, roll_plant
from tuner.bounds import given_bounds, on_bounds, plant_bounds
from tuner.closedloop import ClosedLoop, FlightLoad, PlantVariant
from tuner.errors import TunerError
from tuner.margins import LoopMargins, MarginSpec, linearise

control = pytest.importorskip("control", reason="python-control cross-checks the margins (pip install control)")

DT = 0.01


def integrator_with_delay(K: float, delay: int) -> LinearNarx:
    """y(k) = y(k-1) + K dt u(k-1-delay): a discrete integrator K/s behind whole periods of delay."""
    theta = np.zeros(1 + 1 + delay)
    theta[0] = 1.0
    theta[-1] = K * DT
    return LinearNarx(theta, 1, 1 + delay, DT, ("roll",), ("roll_cmd",))


def control_loop(loop: ClosedLoop, gains, variant=PlantVariant()):
    """The same loop gain built with python-control from the linearised model."""
    a, b = linearise(loop)
    n = max(len(a), len(b)) + variant.delay
    num = np.r_[0.0, np.zeros(variant.delay), variant.gain * b, np.zeros(n - len(b) - variant.delay)]
    den = np.r_[1.0, a, np.zeros(n - len(a))]
    G = control.tf(num, den, DT)
    z = control.tf([1, 0], [1], DT)
    alpha = 1.0 - math.exp(-2 * math.pi * 20.0 * DT)
    kp, ki, kd = gains
    C = kp + ki * DT * z / (z - 1) + kd * alpha * (z - 1) / (DT * (z - (1 - alpha)))
    return C * G


@pytest.mark.parametrize("plant, gains", [
    (roll_plant(), (1.5, 0.08, 0.0)),
    (roll_plant(), (4.0, 0.5, 0.35)),
    (lagged_plant(8.0, 20.0, 0.05), (2.0, 0.2, 0.3)),
    (arx_from_tf([3.0], [0.15, 1.0, 0.0], DT), (5.0, 1.0, 0.25)),
])
def test_margins_match_python_control(plant, gains):
    loop = ClosedLoop(plant)
    m = LoopMargins(loop, [PlantVariant(), PlantVariant(1.2, 1)])(np.array([gains]), every_plant=True)
    for i, v in enumerate((PlantVariant(), PlantVariant(1.2, 1))):
        L = control_loop(loop, gains, v)
        gm, pm, _, wc = control.margin(L)
        assert m.stable[0, i] == bool(np.all(np.abs(control.poles(control.feedback(L, 1))) < 1.0))
        assert m.phase_deg[0, i] == pytest.approx(pm, abs=0.05)
        if np.isfinite(gm) and gm > 1:
            assert m.gain_db[0, i] == pytest.approx(20 * math.log10(gm), abs=0.02)
        assert m.delay_s[0, i] == pytest.approx(math.radians(pm) / wc, rel=1e-3)


@pytest.mark.parametrize("K, kp, delay", [(10.0, 2.0, 2), (20.0, 1.0, 4), (5.0, 4.0, 6)])
def test_an_integrator_behind_a_delay_has_its_textbook_margins(K, kp, delay):
    """K/s e^(-s tau) under P control: crossover K kp, phase margin 90 deg - K kp tau, gain margin
    pi / (2 tau K kp), delay margin pi / (2 K kp) - tau; here tau is the delay plus the zero-order hold
    (half a period: the discrete integrator K dt / (z - 1) is K/s behind a hold)."""
    loop = ClosedLoop(integrator_with_delay(K, delay))
    m = LoopMargins(loop)(np.array([[kp, 0.0, 0.0]]))
    tau = (delay + 0.5) * DT
    wc = K * kp
    assert m.stable[0, 0]
    assert m.phase_deg[0, 0] == pytest.approx(90.0 - math.degrees(wc * tau), abs=1.5)
    assert m.gain_db[0, 0] == pytest.approx(20 * math.log10(math.pi / (2 * tau * wc)), abs=0.6)
    assert m.delay_s[0, 0] == pytest.approx(math.pi / (2 * wc) - tau, abs=0.004)


def test_unstable_designs_and_shortfalls():
    loop = ClosedLoop(lagged_plant(8.0, 40.0, 0.15))
    M = LoopMargins(loop, [PlantVariant(), PlantVariant(1.2, 1), PlantVariant(0.8)])
    m = M(np.array([[0.3, 0.0, 0.05], [2.5, 0.0, 0.0], [50.0, 0.0, 0.0]]))
    spec = MarginSpec(6.0, 45.0)
    short = m.shortfall(spec)
    assert short[0] == 0.0 and m.meets(spec)[0]
    assert 0.0 < short[1] < 1.0 or short[1] >= 1.0
    assert not m.stable[2].all() and short[2] >= 1.0
    assert m.nominal().phase_deg.shape == (3,)


def test_a_restoring_flight_load_is_part_of_the_plant():
    plant = roll_plant()
    plain = LoopMargins(ClosedLoop(plant))(np.array([[1.0, 0.0, 0.2]]))
    loaded = LoopMargins(ClosedLoop(plant, loads={"roll": FlightLoad(-3.0, 5.0)}))(np.array([[1.0, 0.0, 0.2]]))
    assert plain.stable[0, 0] and loaded.stable[0, 0]
    assert loaded.phase_deg[0, 0] != pytest.approx(plain.phase_deg[0, 0], abs=0.1)


def test_margin_spec_is_validated():
    assert str(MarginSpec()) == "gain margin >= 6 dB, phase margin >= 45 deg"
    for bad in (dict(gain_db=-1.0), dict(phase_deg=95.0), dict(gain_db=float("nan"))):
        with pytest.raises(TunerError, match="margin"):
            MarginSpec(**bad)


# -- bounds ------------------------------------------------------------------------


def test_the_plant_decides_the_box():
    loop = ClosedLoop(lagged_plant(8.0, 20.0, 0.05))
    M = LoopMargins(loop, [PlantVariant(), PlantVariant(1.2, 1), PlantVariant(0.8)])
    spec = MarginSpec(6.0, 45.0)
    b = plant_bounds(M, spec)
    assert b.source == "plant" and b.kp[0] == b.ki[0] == b.kd[0] == 0.0
    # some PD design at the kp bound keeps the margins, none with 30 % more kp does
    kd = np.linspace(0.0, b.kd[1], 200)
    at = np.column_stack([np.full(200, b.kp[1]), np.zeros(200), kd])
    past = at * [1.3, 1.0, 1.0]
    assert M(at).meets(spec).any() and not M(past).meets(spec).any()
    # tighter margins, a smaller box
    tight = plant_bounds(M, MarginSpec(10.0, 60.0))
    assert tight.kp[1] < b.kp[1] and tight.kd[1] <= b.kd[1]
    # the autopilot's range caps it, and it says so
    capped = plant_bounds(M, spec, limits={"kp": (0.0, 0.5), "ki": (0.0, 10.0), "kd": (0.0, 2.0)})
    assert capped.kp == (0.0, 0.5) and "kp" in capped.at_limit
    # a plant no PID can hold: unstable, and its command does nothing
    hopeless = LoopMargins(ClosedLoop(LinearNarx([1.5, 0.0], 1, 1, DT, ("roll",), ("roll_cmd",))))
    with pytest.raises(TunerError, match="no P or PD design keeps"):
        plant_bounds(hopeless, spec)


def test_a_gain_on_a_bound_is_reported_with_why():
    b = given_bounds([(0.0, 5.0), (0.0, 1.0), (0.0, 1.0)])
    notes = on_bounds(Gains(5.0, 0.0, 0.4), b, None, None)
    assert any(n.startswith("kp = 5 sits on its upper bound 5") and "the paper's box" in n for n in notes)
    assert any(n.startswith("ki = 0 sits on its lower bound 0") for n in notes)
    assert not any(n.startswith("kd") for n in notes)
    loop = ClosedLoop(lagged_plant(8.0, 20.0, 0.05))
    M = LoopMargins(loop)
    spec = MarginSpec(6.0, 45.0)
    pb = plant_bounds(M, spec)
    m = M(np.array([[pb.kp[1], 0.1, 0.2]])).nominal()
    notes = on_bounds(Gains(pb.kp[1], 0.1, 0.2), pb, m, spec)
    assert any("keeps the margins" in n for n in notes)
