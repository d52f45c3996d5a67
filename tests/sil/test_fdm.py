"""sil.fdm.FlightModel: initial conditions, controls, state, wind and
turbulence, determinism, divergence and error reporting, on the real
JSBSim model."""

from __future__ import annotations

import dataclasses
import math
import os
import shutil

import numpy as np
import pytest

from kernel import channels as ch
from kernel.errors import ConfigError
from kernel.state import HOME_ELEVATION_M, HOME_LAT_DEG, HOME_LON_DEG, VehicleState
from sil import fdm as fdm_module
from sil.errors import ModelError, PhysicsDiverged
from sil.fdm import DEFAULT_AIRCRAFT_DIR, FlightModel, InitialCondition, Wind

HOVER = InitialCondition("hover", height_m=10.0)
CRUISE = InitialCondition("cruise", height_m=100.0, airspeed_mps=18.0)


@pytest.fixture(scope="module")
def model() -> FlightModel:
    return FlightModel()


def trajectory(model: FlightModel, ic, wind=Wind(), seed=0, seconds=2.0, controls=None):
    """States at 100 Hz holding ``controls`` (default: the trim)."""
    model.reset(ic, wind, seed)
    model.set_controls(controls if controls is not None else model.trim_controls)
    out = []
    for _ in range(round(seconds * 100)):
        model.run(4)
        out.append(model.state())
    return out


def as_array(states: list[VehicleState]) -> np.ndarray:
    return np.array([[v for v in dataclasses.astuple(s) if not isinstance(v, (bool, tuple))] for s in states])


# -- initial conditions ---------------------------------------------------


def test_ground_start_rests_on_the_skids_at_home(model):
    model.reset(InitialCondition("ground", heading_deg=45.0))
    s = model.state()
    assert model.time_s == 0.0 and s.time_s == 0.0
    assert s.on_ground
    assert model.trim_controls == ch.SAFE
    assert s.lat_deg == pytest.approx(HOME_LAT_DEG, abs=1e-9)
    assert s.lon_deg == pytest.approx(HOME_LON_DEG, abs=1e-9)
    assert s.north_m == pytest.approx(0.0, abs=1e-6) and s.east_m == pytest.approx(0.0, abs=1e-6)
    assert 0.1 < s.alt_agl_m < 0.2 and s.down_m == pytest.approx(HOME_ELEVATION_M - s.alt_msl_m)
    assert math.degrees(s.yaw) == pytest.approx(45.0)
    assert s.az == pytest.approx(-9.78, abs=0.01) and abs(s.ax) < 1e-4 and abs(s.ay) < 1e-4


def test_hover_start_is_at_rest_at_height_with_the_rotors_spun_up(model):
    model.reset(HOVER)
    s = model.state()
    assert not s.on_ground
    assert s.alt_agl_m == pytest.approx(10.0, abs=1e-6) and s.down_m == pytest.approx(-10.0, abs=1e-6)
    assert math.hypot(s.vn, s.ve) < 1e-9 and abs(s.vd) < 1e-9
    u = model.trim_controls
    assert all(0.6 < u[m] < 0.8 for m in ch.MOTORS) and u[ch.PUSHER] == 0.0
    rpm_max = model.property("propulsion/rotors/rpm-max")
    assert s.motor_rpm == pytest.approx([u[m] * rpm_max for m in ch.MOTORS])  # no spin-up transient


def test_cruise_start_is_trimmed_at_airspeed_height_and_heading(model):
    model.reset(dataclasses.replace(CRUISE, heading_deg=90.0))
    s = model.state()
    assert s.airspeed_mps == pytest.approx(18.0, abs=1e-6)
    assert s.alt_agl_m == pytest.approx(100.0, abs=1e-6)
    assert s.ve == pytest.approx(18.0 * math.cos(s.pitch - s.alpha_rad), abs=0.01)
    assert abs(s.vn) < 0.05 and abs(s.vd) < 1e-3
    assert s.pitch == pytest.approx(s.alpha_rad, abs=1e-6)  # level: flight path angle 0
    assert s.pusher_rpm == pytest.approx(
        model.trim_controls[ch.PUSHER] * model.property("propulsion/pusher/rpm-max"))
    assert s.dynamic_pressure_pa == pytest.approx(0.5 * 1.2133 * 18.0**2, rel=0.01)  # ISA at 100 m


@pytest.mark.parametrize("ic", [InitialCondition("ground"), HOVER, CRUISE], ids=lambda ic: ic.kind)
def test_holding_trim_controls_shows_no_transient(model, ic):
    states = trajectory(model, ic, seconds=2.0)
    first, last = states[0], states[-1]
    for attr in ("roll", "pitch", "p", "q", "r", "airspeed_mps", "alt_agl_m"):
        assert abs(getattr(last, attr) - getattr(first, attr)) < 2e-3, attr
    assert max(abs(s.q) for s in states) < 1e-3  # no kick in the first steps either


def test_time_counts_exact_physics_steps(model):
    model.reset(HOVER)
    model.run(1)
    assert model.time_s == 1 / 400
    model.run(399)
    assert model.time_s == 1.0 and model.state().time_s == 1.0
    model.reset(HOVER)
    assert model.time_s == 0.0


def test_cruise_below_stall_is_a_config_error(model):
    with pytest.raises(ConfigError, match=r"no level cruise trim at 8 m/s"):
        model.reset(InitialCondition("cruise", height_m=100.0, airspeed_mps=8.0))


@pytest.mark.parametrize("make, match", [
    (lambda: InitialCondition("taxi"), "kind 'taxi'"),
    (lambda: InitialCondition("hover", height_m=-1.0), "height_m"),
    (lambda: InitialCondition("cruise", airspeed_mps=float("nan")), "airspeed_mps"),
    (lambda: Wind(turbulence="hurricane"), "turbulence 'hurricane'"),
    (lambda: Wind(north_mps=float("inf")), "north_mps"),
])
def test_bad_configuration_is_a_one_line_config_error(make, match):
    with pytest.raises(ConfigError, match=match) as err:
        make()
    assert "\n" not in str(err.value)


def test_every_turbulence_name_is_a_mil_f_8785c_level():
    from kernel.state import TURBULENCE
    from sil.turbulence import LEVELS

    assert TURBULENCE == ("none", *LEVELS)


def test_reset_checks_its_arguments(model):
    with pytest.raises(ConfigError, match="seed"):
        model.reset(HOVER, Wind(), seed=-1)
    with pytest.raises(ConfigError, match="InitialCondition"):
        model.reset("hover")  # type: ignore[arg-type]


# -- controls and state ---------------------------------------------------


def test_set_controls_needs_all_eight_channels(model):
    with pytest.raises(ConfigError, match="8 channels, got 4"):
        model.set_controls([0.5] * 4)


def test_state_quaternion_matches_the_euler_angles(model):
    model.reset(dataclasses.replace(CRUISE, heading_deg=-120.0))
    u = list(model.trim_controls)
    u[ch.AILERON] += 0.3
    model.set_controls(u)
    model.run(200)
    s = model.state()
    q = np.array([s.qw, s.qx, s.qy, s.qz])
    assert np.linalg.norm(q) == pytest.approx(1.0)
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(2 * (w * y - z * x))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    assert (roll, pitch, yaw) == pytest.approx((s.roll, s.pitch, s.yaw), abs=1e-9)
    assert s.roll > 0.1 and -math.pi <= s.yaw < math.pi


def test_state_air_data_is_consistent(model):
    model.reset(dataclasses.replace(CRUISE, height_m=1000.0))
    s = model.state()
    assert s.ias_mps < s.airspeed_mps  # thinner air at 1000 m
    assert s.static_pressure_pa == pytest.approx(89875.0, rel=2e-3)  # ISA 1000 m
    assert s.temperature_c == pytest.approx(8.5, abs=0.1)
    assert s.dynamic_pressure_pa == pytest.approx(0.5 * 1.1117 * s.airspeed_mps**2, rel=2e-3)


def test_specific_force_in_steady_flight_is_minus_gravity_in_body_axes(model):
    model.reset(CRUISE)
    s = model.state()
    g = math.sqrt(s.ax**2 + s.ay**2 + s.az**2)
    assert g == pytest.approx(9.78, abs=0.01)
    assert s.ax == pytest.approx(g * math.sin(s.pitch), abs=1e-3)


# -- wind and turbulence --------------------------------------------------


def test_steady_wind_is_relative_to_the_air_in_cruise(model):
    model.reset(CRUISE, Wind(north_mps=-5.0, east_mps=2.0))
    s = model.state()
    assert s.airspeed_mps == pytest.approx(18.0, abs=1e-6)
    # ground velocity = air velocity (a small trim sideslip) + wind
    assert s.vn == pytest.approx(18.0 * math.cos(s.pitch - s.alpha_rad) - 5.0, abs=1e-3)
    assert s.ve == pytest.approx(2.0 + 18.0 * math.sin(s.beta_rad), abs=1e-3)
    model.set_controls(model.trim_controls)
    model.run(400)
    assert model.state().airspeed_mps == pytest.approx(18.0, abs=0.01)


def test_wind_pushes_a_hovering_aircraft_downwind(model):
    states = trajectory(model, HOVER, Wind(east_mps=6.0), seconds=2.0)
    assert states[0].airspeed_mps == pytest.approx(6.0, abs=0.05)
    assert states[-1].ve > 0.5 and states[-1].east_m > 0.3


def test_no_turbulence_means_the_seed_does_not_matter(model):
    a = as_array(trajectory(model, CRUISE, Wind(north_mps=3.0), seed=1, seconds=1.0))
    b = as_array(trajectory(model, CRUISE, Wind(north_mps=3.0), seed=2, seconds=1.0))
    assert np.array_equal(a, b)


@pytest.mark.parametrize("ic", [HOVER, CRUISE], ids=lambda ic: ic.kind)
def test_same_seed_same_turbulent_trajectory_even_across_instances(model, ic):
    wind = Wind(north_mps=2.0, east_mps=1.0, turbulence="moderate")
    a = trajectory(model, ic, wind, seed=7, seconds=2.0)
    b = trajectory(FlightModel(), ic, wind, seed=7, seconds=2.0)
    assert a == b  # every field, bit for bit


def test_different_seeds_give_different_turbulence(model):
    wind = Wind(turbulence="light")
    a = as_array(trajectory(model, CRUISE, wind, seed=1, seconds=2.0))
    b = as_array(trajectory(model, CRUISE, wind, seed=2, seconds=2.0))
    assert not np.array_equal(a, b)


def test_turbulence_intensity_grows_with_the_level(model):
    spread = {}
    for level in ("light", "moderate", "severe"):
        states = trajectory(model, CRUISE, Wind(turbulence=level), seed=3, seconds=4.0)
        spread[level] = np.std([s.airspeed_mps for s in states])
    assert 0.0 < spread["light"] < spread["moderate"] < spread["severe"]


def test_a_reset_restarts_the_turbulence_sequence(model):
    wind = Wind(turbulence="moderate")
    a = as_array(trajectory(model, CRUISE, wind, seed=5, seconds=1.0))
    trajectory(model, HOVER, wind, seed=9, seconds=0.5)  # something else in between
    b = as_array(trajectory(model, CRUISE, wind, seed=5, seconds=1.0))
    assert np.array_equal(a, b)


# -- divergence and errors ------------------------------------------------


def test_nan_control_input_raises_physics_diverged_naming_time_and_state(model):
    model.reset(HOVER)
    u = list(model.trim_controls)
    u[ch.MOTOR_FL] = float("nan")
    model.set_controls(u)
    with pytest.raises(PhysicsDiverged) as err:
        for _ in range(100):
            model.run(4)
    text = str(err.value)
    assert "t=0.0100 s" in text and "p=nan" in text and "\n" not in text


def test_an_impossible_body_rate_raises_physics_diverged(model, monkeypatch):
    monkeypatch.setattr(fdm_module, "MAX_BODY_RATE_RADPS", 0.5)
    model.reset(HOVER)
    u = list(model.trim_controls)
    for m, sign in zip(ch.MOTORS, ch.ROLL_SIGN):
        u[m] += 0.1 * sign
    model.set_controls(u)
    with pytest.raises(PhysicsDiverged, match=r"physics diverged at t=0\.\d+ s: p=0\.5"):
        for _ in range(100):
            model.run(4)


def test_missing_model_is_a_model_error_naming_the_path(tmp_path):
    with pytest.raises(ModelError, match=str(tmp_path / "nowhere" / "nowhere.xml")):
        FlightModel(tmp_path / "nowhere")


def test_broken_model_is_a_model_error_naming_the_file(tmp_path):
    broken = tmp_path / "quadplane"
    broken.mkdir()
    text = (DEFAULT_AIRCRAFT_DIR / "quadplane.xml").read_text()
    (broken / "quadplane.xml").write_text(text[: len(text) // 2])  # truncated XML
    with pytest.raises(ModelError, match=r"quadplane\.xml"):
        FlightModel(broken)


def test_a_copy_of_the_model_elsewhere_loads(tmp_path):
    shutil.copytree(DEFAULT_AIRCRAFT_DIR, tmp_path / "quadplane")
    m = FlightModel(tmp_path / "quadplane", physics_rate_hz=200.0)
    m.reset(HOVER)
    m.run(200)
    assert m.time_s == 1.0 and m.state().alt_agl_m == pytest.approx(10.0, abs=0.01)


def test_physics_rate_is_checked():
    with pytest.raises(ConfigError, match="physics_rate_hz"):
        FlightModel(physics_rate_hz=0.0)


def test_nothing_is_written_to_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    m = FlightModel()
    trajectory(m, CRUISE, Wind(turbulence="light"), seconds=0.5)
    assert os.listdir(tmp_path) == []


def test_after_an_evaluation_the_model_must_be_reset_before_it_flies(model):
    model.reset(HOVER)
    model.body_accelerations(model.trim_controls, height_m=10.0)
    with pytest.raises(ConfigError, match="before reset"):
        model.run(1)
    model.reset(HOVER)
    model.run(1)
    with pytest.raises(ConfigError, match="8 channels"):
        model.body_accelerations([0.0] * 3)


@pytest.mark.parametrize("ic, level", [(InitialCondition("hover", height_m=10.0), "light"),
                                       (InitialCondition("cruise", airspeed_mps=18.0, height_m=30.0), "moderate")])
def test_the_physics_flies_the_dryden_gusts_of_sil_turbulence(ic, level):
    """Every physics step JSBSim's total wind is the steady wind plus the
    gust of sil.turbulence for that step, advected by the vehicle's speed
    through the mean air at its height: the statistics the turbulence tests
    check (std and spectrum against MIL-F-8785C) are the physics' own."""
    from sil.fdm import FT, FlightModel
    from sil.seeds import rng_for
    from sil.turbulence import DrydenTurbulence

    wind = Wind(1.8, -0.5, 0.0, level)
    m = FlightModel()
    m.reset(ic, wind, seed=5)
    m.set_controls(m.trim_controls)
    f = m.jsbsim
    ref = DrydenTurbulence(rng_for(5, "turbulence"), level, mean_wind_ned=(1.8, -0.5, 0.0))
    for _ in range(400):
        v = (f["velocities/v-north-fps"] * FT, f["velocities/v-east-fps"] * FT, f["velocities/v-down-fps"] * FT)
        g = ref.step_ned(m.dt, v, f["position/h-agl-ft"] * FT)
        m.run(1)
        total = (f["atmosphere/total-wind-north-fps"] * FT, f["atmosphere/total-wind-east-fps"] * FT,
                 f["atmosphere/total-wind-down-fps"] * FT)
        assert total == pytest.approx((1.8 + g[0], -0.5 + g[1], g[2]), abs=1e-9)
        assert m.gust_ned == g
    assert max(abs(x) for x in ref.uvw) > 0.01  # the gusts are there
    assert f["atmosphere/turb-type"] == 0  # and JSBSim's own turbulence is not
