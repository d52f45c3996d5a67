import math

import numpy as np
import pytest

from kernel.gains import Gains
from sysid.arx import fit_arx
from sysid.narx import RegressorLayout
from tests.tuner.plants import JointPlant, LinearNarx, lagged_plant, rate_integrator_plant, roll_plant
from tuner.baselines import (
    PAPER_DE,
    PAPER_MANUAL,
    ArxDesign,
    arx_coefficients,
    arx_design,
    manual,
    second_order,
    ultimate_gain,
    ziegler_nichols,
)
from tuner.closedloop import ClosedLoop
from tuner.cost import StepObjective
from tuner.errors import TunerError


def test_paper_table_7():
    assert PAPER_MANUAL["roll"] == Gains(1.50, 0.08, 0.00)
    assert PAPER_MANUAL["pitch"] == Gains(0.50, 0.08, 0.00)
    assert PAPER_DE["roll"] == Gains(2.39, 0.32, 0.34) and PAPER_DE["pitch"] == Gains(1.80, 0.22, 0.01)
    b = manual("pitch")
    assert (b.method, b.axis, b.gains) == ("manual", "pitch", Gains(0.50, 0.08, 0.00)) and "Table 7" in b.note
    with pytest.raises(TunerError, match="not 'yaw'"):
        manual("yaw")


def root_locus_ultimate(model):
    """Ku and Tu of the P-only loop from the discrete characteristic polynomial."""
    th = model.theta[:, 0]
    c, d = th[:model.ny], th[model.ny:]
    n = max(model.ny, model.nu)

    def radius(kp):
        poly = np.zeros(n + 1)
        poly[0] = 1.0
        poly[1:model.ny + 1] -= c
        poly[1:model.nu + 1] += kp * d
        r = np.roots(poly)
        return r[np.argmax(np.abs(r))]

    lo, hi = 0.0, 100.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if abs(radius(mid)) < 1 else (lo, mid)
    root = radius(hi)
    return hi, 2 * math.pi * model.dt / abs(np.angle(root))


@pytest.mark.parametrize("plant", [lagged_plant(8.0, 40.0, 0.15), lagged_plant(4.0, 30.0, 0.1)], ids=["a", "b"])
def test_ultimate_gain_matches_the_root_locus(plant):
    ku, tu = root_locus_ultimate(plant)
    assert ku < 5
    ug = ultimate_gain(ClosedLoop(plant))
    assert ug.found
    assert ug.ku == pytest.approx(ku, rel=0.02)
    assert ug.tu == pytest.approx(tu, rel=0.03)


def test_ziegler_nichols_formulas():
    loop = ClosedLoop(lagged_plant(8.0, 40.0, 0.15))
    b = ziegler_nichols(loop)
    ku, tu = b.details["ku"], b.details["tu"]
    assert b.method == "ziegler-nichols" and b.axis == "roll"
    assert (b.gains.kp, b.gains.ki, b.gains.kd) == pytest.approx((0.6 * ku, 1.2 * ku / tu, 0.075 * ku * tu))
    # the classic ZN tune is stable on its own plant (though lively)
    ev = StepObjective(loop).evaluate(b.gains)
    assert not ev.metrics.diverged[0] and not ev.metrics.unstable[0]


@pytest.mark.parametrize("plant", [roll_plant(), rate_integrator_plant()], ids=["roll", "rate"])
def test_no_ultimate_gain_is_said_not_invented(plant):
    b = ziegler_nichols(ClosedLoop(plant))
    assert b.gains is None
    assert "no sustained oscillation for kp up to 5" in b.note
    assert math.isnan(b.details["ku"])


def test_ultimate_gain_arguments_are_checked():
    with pytest.raises(TunerError, match="kp_max"):
        ultimate_gain(ClosedLoop(roll_plant()), kp_max=-1)


def test_arx_coefficients_of_a_linear_model_are_exact():
    plant = roll_plant()
    a, b = arx_coefficients(ClosedLoop(plant))
    assert a == pytest.approx(-plant.theta[:2, 0], abs=1e-10)
    assert b == pytest.approx(plant.theta[2:, 0], abs=1e-10)


def test_arx_coefficients_of_a_scheduled_joint_model():
    plant = JointPlant()
    loop = ClosedLoop(plant, tuned="pitch", hold={"roll": (1.5, 0.08, 0)}, scheduling={"airspeed": 27.0})
    a, b = arx_coefficients(loop)
    assert a == pytest.approx(-plant._a[1], abs=1e-9)
    assert b == pytest.approx([plant._b[1] * (27.0 / 18.0) ** 2], rel=1e-6)


def closed_loop_poles(a, b_static, dt, g):
    """Roots (in z) of (1 - z^-1) A + z^-1 B(1) S(kp, ki, kd), S from the PID's incremental form."""
    kp, ki, kd = g.kp, g.ki, g.kd
    s = np.array([ki * dt + kp + kd / dt, -kp - 2 * kd / dt, kd / dt])
    poly = np.polymul([1.0, -1.0], [1.0, a[0], a[1]])
    poly[1:] += b_static * s
    return np.sort_complex(np.roots(poly))


@pytest.mark.parametrize("delta, ratio", [(0.0, 10.0), (1.0, 10.0), (0.5, 4.0), (0.0, None)])
def test_arx_design_places_the_poles(delta, ratio):
    # B = b1 only: the static-gain approximation of the design is exact
    plant = LinearNarx([1.9, -0.9048, 0.0019], 2, 1, 0.01, ("roll",), ("roll_cmd",))
    sigma = 0.3
    wide = ((-1e4, 1e4),) * 3  # no clipping: the pure design (kd < 0 when slower than the plant)
    b = arx_design(ClosedLoop(plant), ArxDesign(rise_time=sigma, damping_index=delta, integral_ratio=ratio,
                                                bounds=wide))
    mu = 0.25 * (1 - delta) + 0.51 * delta
    s = complex(-1, math.sqrt(4 * mu - 1)) / (2 * mu * sigma)
    q = 0.0 if ratio is None else math.exp(-0.01 / (ratio * sigma))
    want = np.sort_complex(np.array([np.exp(s * 0.01), np.exp(s.conjugate() * 0.01), q]))
    got = closed_loop_poles([-1.9, 0.9048], 0.0019, 0.01, b.gains)
    assert got == pytest.approx(want, abs=1e-6)


def test_arx_design_picks_the_fastest_rise_time_within_the_sanity_bounds():
    loop = ClosedLoop(roll_plant())
    settings = ArxDesign()
    b = arx_design(loop, settings)
    g = b.gains.as_array()
    lo, hi = np.asarray(settings.bounds).T
    assert (g >= lo).all() and (g <= hi).all()
    faster = [s for s in settings.search if s < b.details["sigma"]][-1]
    g2 = arx_design(loop, ArxDesign(rise_time=faster, bounds=((0, 1e3),) * 3)).gains.as_array()
    assert ((g2 < lo) | (g2 > hi)).any()
    assert "fastest rise-time parameter" in b.note
    ev = StepObjective(loop).evaluate(b.gains)
    assert not ev.metrics.diverged[0] and not ev.metrics.unstable[0]


def test_gmvc_deadbeat_pole_needs_a_large_kd_on_an_attitude_plant():
    plant = roll_plant()
    loop = ClosedLoop(plant)
    a, b = arx_coefficients(loop)
    given = arx_design(loop, ArxDesign(rise_time=0.3, integral_ratio=None))
    assert "clipped to the sanity bounds" in given.note
    assert given.gains.kd == 1.0
    wide = arx_design(loop, ArxDesign(rise_time=0.3, integral_ratio=None, bounds=((0, 1e4),) * 3))
    assert wide.gains.kd == pytest.approx(plant.dt * a[1] / b.sum(), rel=1e-6)  # dt a2 / B(1)
    auto = arx_design(loop, ArxDesign(integral_ratio=None))
    assert auto.gains is None and "no rise-time parameter" in auto.note


def test_a_higher_order_model_is_designed_on_its_2nd_order_fit():
    third = arx_design(ClosedLoop(lagged_plant()))
    assert third.gains is not None and "fitted to the ny = 3 model" in third.note
    # the fit of a 2nd-order model is that model
    a, b = arx_coefficients(ClosedLoop(roll_plant()))
    a2, b2 = second_order(a, b, 0.01)
    np.testing.assert_allclose(np.r_[a2, b2], np.r_[a, b], rtol=1e-6, atol=1e-12)
    # and the fit of the lagged plant keeps its static gain and slow pole
    a3, b3 = arx_coefficients(ClosedLoop(lagged_plant()))
    a2, b2 = second_order(a3, b3, 0.01)
    assert b2.sum() / (1 + a2.sum()) == pytest.approx(b3.sum() / (1 + a3.sum()), rel=0.05) or abs(1 + a2.sum()) < 1e-3


def test_arx_design_refuses_what_it_cannot_design():
    dead = LinearNarx([1.9, -0.9, 0.0], 2, 1, 0.01, ("roll",), ("roll_cmd",))
    none = arx_design(ClosedLoop(dead))
    assert none.gains is None and "static gain B(1) is zero" in none.note


@pytest.mark.parametrize("kwargs, message", [
    (dict(rise_time=0.0), "rise_time"),
    (dict(damping_index=1.5), "damping_index"),
    (dict(integral_ratio=-1.0), "integral_ratio"),
    (dict(detune=-0.1), "detune"),
    (dict(bounds=((0, 5), (1, 0), (0, 1))), "bounds"),
])
def test_arx_design_settings_are_validated(kwargs, message):
    with pytest.raises(TunerError, match=message):
        ArxDesign(**kwargs)


def test_closed_loop_and_designs_on_a_sysid_arx_model():
    plant = roll_plant()
    rng = np.random.default_rng(5)
    u = np.repeat(rng.uniform(-0.3, 0.3, 300), 10)[:, None]  # steps held 0.1 s
    y = np.zeros((len(u), 1))
    for t in range(2, len(u)):
        y[t] = plant.predict(np.array([y[t - 1, 0], y[t - 2, 0], u[t - 1, 0], u[t - 2, 0]]))
    model = fit_arx((y, u), RegressorLayout(("roll",), ("roll_cmd",), ny=2, nu=2, dt=0.01))
    g = np.array([[1.5, 0.08, 0.0], [2.39, 0.32, 0.34]])
    fitted = ClosedLoop(model).step(g, 0.2, 3.0)
    truth = ClosedLoop(plant).step(g, 0.2, 3.0)
    assert np.allclose(fitted.y, truth.y, atol=1e-6)
    assert arx_design(ClosedLoop(model)).gains is not None
