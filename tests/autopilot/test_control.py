"""The whole control law on the real JSBSim model, in-process (fast): the
ctrl record, test injection, gain changes in flight, the manual gains in
transition and fixed wing, determinism, a non-finite state."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.config import build_config
from kernel.dialect import mavlink as M
from kernel.telemetry import Axis, FlightMode, Injection, Regime, Signal
from sil.wire.messages import StateSample

from .inproc import InProcessFlight
from .silrig import step_metrics

MANUAL = {"RLL": (1.5, 0.08, 0.0), "PIT": (0.5, 0.08, 0.0)}


def hovering(params=None) -> InProcessFlight:
    f = InProcessFlight(params)
    f.step()
    assert f.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).ok
    assert f.command(M.MAV_CMD_NAV_VTOL_TAKEOFF, 0, 0, 0, 0, 0, 0, 10).ok
    assert f.run(30.0, until=lambda f: f.mode == FlightMode.HOVER)
    f.run(3.0)
    return f


def in_regime(regime: Regime, params=None) -> InProcessFlight:
    f = hovering(params)
    if regime is Regime.TRANSITION:
        assert f.command(M.MAV_CMD_USER_2, 11.0).ok
        assert f.run(60.0, until=lambda f: f.ap.modes.hold_reached)
        f.run(3.0)
    elif regime is Regime.FW:
        assert f.command(M.MAV_CMD_DO_VTOL_TRANSITION, 4).ok
        assert f.run(60.0, until=lambda f: f.mode == FlightMode.CRUISE)
        f.run(15.0)
    assert f.ap.modes.regime is regime
    return f


def step(f: InProcessFlight, axis: Axis, seconds: float = 6.0) -> dict[str, float]:
    k0 = len(f.ctrl)
    assert f.command(M.MAV_CMD_USER_1, float(axis), float(Signal.STEP), float(Injection.SETPOINT), 0.2, seconds).ok
    f.run(seconds + 0.5)
    s = f.series(k0)
    name = axis.name.lower()
    sp = s[f"{name}_sp"]
    i0 = int(np.nonzero(sp - sp[0] > 0.1)[0][0])
    n = int(4.0 * f.rate_hz)
    t = np.arange(n) / f.rate_hz
    return step_metrics(t, s[name][i0:i0 + n], s[name][i0 - 1], 0.2)


@pytest.mark.parametrize("regime", [Regime.TRANSITION, Regime.FW])
def test_manual_gains_in_transition_and_fixed_wing_are_stable_and_slower(regime):
    pre = {Regime.TRANSITION: "T", Regime.FW: "F"}[regime]
    params = {f"{pre}_{ax}_{k}": v for ax, g in MANUAL.items() for k, v in zip("PID", g)}
    results = {}
    for label, p in (("manual", params), ("default", {})):
        f = in_regime(regime, p)
        results[label] = {ax: step(f, ax) for ax in (Axis.ROLL, Axis.PITCH)}
        f.run(3.0)
        assert f.ap.modes.regime is regime  # still flying the regime after both steps
    print(f"\n0.2 rad steps, {regime.name.lower()}: " + "; ".join(
        f"{label} {ax.name.lower()}: overshoot {m['overshoot_pct']:.1f} %, rise {m['rise_s']:.2f} s, "
        f"peak {m['peak_s']:.2f} s, level after 4 s {m['final']:.2f}"
        for label, r in results.items() for ax, m in r.items()))
    for ax in (Axis.ROLL, Axis.PITCH):
        man, dflt = results["manual"][ax], results["default"][ax]
        assert man["final"] > 0.3  # stable: it holds most of the step, no divergence
        # visibly untuned: slower to rise or short of the setpoint (or both)
        assert not (man["rise_s"] <= 1.2 * dflt["rise_s"]) or man["final"] < dflt["final"] - 0.1


def test_ctrl_record_is_what_flew_during_an_output_sweep():
    f = hovering()
    k0 = len(f.ctrl)
    assert f.command(M.MAV_CMD_USER_1, float(Axis.PITCH), float(Signal.SWEEP), math.nan, math.nan, 10.0).ok
    f.run(5.0)
    s = f.series(k0)
    live = s["test_axis"] == Axis.PITCH
    assert live.sum() > 400
    assert np.allclose(s["pitch_cmd"][live], np.clip(s["pitch_pid"][live] + s["test_value"][live], -1, 1))
    assert np.all(s["test_signal"][live] == Signal.SWEEP) and np.all(s["test_injection"][live] == Injection.OUTPUT)
    assert np.max(np.abs(s["test_value"])) == pytest.approx(0.10, abs=0.005)  # Table 2, quad pitch
    assert np.allclose(s["roll_cmd"], s["roll_pid"])  # other axes untouched
    assert np.all(s["pitch_kp"] == pytest.approx(2.5)) and np.all(s["pitch_damp"] == pytest.approx(0.1))
    assert np.all(s["aileron"] == 0.0) and np.all(s["blend"] == 0.0)  # quad: rotors only


def test_ctrl_record_in_cruise_maps_commands_to_surfaces():
    f = in_regime(Regime.FW)
    s = f.series(len(f.ctrl) - 200)
    d = build_config({}).attitude[Regime.FW]
    moment = np.clip(s["roll_cmd"] - d.roll.damp * s["p"], -1, 1)
    assert np.allclose(s["aileron"], moment)
    assert np.all(s["thrust_cmd"] == 0.0) and np.all(s["blend"] == 1.0)
    assert np.all(s["airspeed_sp"] == 18.0) and np.all(s["mode"] == FlightMode.CRUISE)


def test_gain_change_in_flight_is_bumpless_and_applies_at_the_next_step():
    f = hovering()
    f.ap.set_config(build_config({"Q_RLL_P": 1.0, "Q_RLL_D": 0.1}))
    k = len(f.ctrl)
    f.run(0.5)
    s = f.series(k - 50)
    assert s["roll_kp"][49] == pytest.approx(2.5) and s["roll_kp"][50] == pytest.approx(1.0)
    jumps = np.abs(np.diff(s["roll_pid"]))
    assert jumps[49] < 0.01


def test_same_inputs_same_flight():
    a, b = hovering(), hovering()
    assert a.ctrl == b.ctrl


def test_a_non_finite_state_turns_the_motors_off():
    f = hovering()
    s = f.model.state()
    good = StateSample.from_vehicle_state(s, 10**9)
    bad = StateSample(good.time_usec + 10_000, good.qw, good.qx, good.qy, good.qz, math.nan, good.q, good.r,
                      good.lat_deg, good.lon_deg, good.alt_msl_m, good.vn, good.ve, good.vd, good.ias_mps,
                      good.airspeed_mps, good.ax, good.ay, good.az)
    u = f.ap.step(bad)
    assert f.mode == FlightMode.FAILSAFE and not f.ap.modes.armed
    assert list(u) == [0.0] * 8
    assert any(sev == M.MAV_SEVERITY_CRITICAL and "not finite" in text for sev, text in f.ap.modes.events)


def test_a_regime_change_aborts_a_running_test():
    f = hovering()
    assert f.command(M.MAV_CMD_USER_1, 0.0, float(Signal.SWEEP), math.nan, math.nan, 30.0).ok
    f.run(1.0)
    assert f.command(M.MAV_CMD_DO_VTOL_TRANSITION, 4).ok
    f.run(0.05)
    assert not f.ap.test.active and f.ap.test.finished_reason == "aborted: flight regime changed"


def test_stop_command_ends_a_test_and_returns_to_normal_flight():
    f = hovering()
    assert f.command(M.MAV_CMD_USER_1, 1.0, float(Signal.STEP), math.nan, 0.1, 20.0).ok
    f.run(2.0)
    assert f.ap.test.active
    assert f.command(M.MAV_CMD_USER_1, -1.0).ok
    f.run(0.05)
    assert not f.ap.test.active and f.ap.test.finished_reason == "stopped by command"
    assert f.series(len(f.ctrl) - 1)["test_axis"][0] == -1
    f.run(8.0)
    assert abs(f.ap.nav.alt - 10.0) < 0.5
    assert abs(f.ap.nav.pitch) < math.radians(2.0)


def test_mission_item_legacy_float_params():
    from autopilot.mission import Item

    tx = M.MAVLink(None, srcSystem=255, srcComponent=190)
    msg = M.MAVLink(None).decode(bytearray(M.MAVLink_mission_item_message(
        1, 1, 0, M.MAV_FRAME_MISSION, M.MAV_CMD_USER_1, 0, 1, 0.0, 3.0, math.nan, math.nan, 12.5, 0.0, 0.0, 0
    ).pack(tx)))
    item = Item.from_message(msg)
    assert item.params[4] == 12.5 and item.x == 12


def test_armed_in_cruise_holds_the_trimmed_flight():
    from sil.fdm import InitialCondition

    f = InProcessFlight(ic=InitialCondition("cruise", height_m=100.0, airspeed_mps=18.0))
    f.step()
    assert f.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).ok
    assert f.mode == FlightMode.CRUISE
    f.run(30.0)
    s = f.series(1)
    assert np.max(np.abs(s["alt"] - 100.0)) < 1.0
    assert np.max(np.abs(s["airspeed"] - 18.0)) < 0.5
    assert np.all(s["mode"] == FlightMode.CRUISE)


def reference_record(ap) -> list[float]:
    """The ctrl record written field by field by name (the record's first,
    plain form): the fast, slice-wise :meth:`Autopilot._record` must give
    exactly this."""
    from autopilot.control import CTRL_LEN
    from kernel.channels import AILERON, ELEVATOR, PUSHER, RUDDER
    from kernel.telemetry import ctrl_index

    c = [0.0] * CTRL_LEN
    mode, regime = ap.modes.mode, ap.modes.regime
    tg, t, nav, att, u = ap.modes.tg, ap.test, ap.nav, ap.att, ap.controls

    def put(name, value):
        c[ctrl_index(name)] = value

    put("mode", float(mode))
    put("regime", float(regime))
    put("blend", ap.blend if regime is Regime.TRANSITION else (1.0 if regime is Regime.FW else 0.0))
    for name, v in zip(("roll_sp", "pitch_sp", "yaw_sp"), ap.att_sp):
        put(name, v)
    put("test_id", float(t.test_id))
    put("test_axis", float(t.axis) if t.active else -1.0)
    put("test_signal", float(t.signal) if t.active else 0.0)
    put("test_injection", float(t.injection) if t.active else 0.0)
    put("test_value", t.value if t.active else 0.0)
    for i, ax in enumerate(("roll", "pitch", "yaw")):
        put(f"{ax}_pid", att.pid_out[i])
        put(f"{ax}_cmd", att.cmd[i])
        g = getattr(att.gains[regime], ax)
        for term in ("kp", "ki", "kd", "damp"):
            put(f"{ax}_{term}", getattr(g, term))
    put("thrust_cmd", ap.thrust)
    put("pusher_cmd", u[PUSHER])
    put("aileron", u[AILERON])
    put("elevator", u[ELEVATOR])
    put("rudder", u[RUDDER])
    for name in ("roll", "pitch", "yaw", "p", "q", "r", "airspeed", "alt"):
        put(name, getattr(nav, name))
    for name in ("roll", "pitch", "yaw", "p", "q", "r"):  # no sensors given: the truth flew
        put(f"{name}_true", getattr(nav, name))
    put("alt_sp", tg.alt_sp)
    put("airspeed_sp", tg.airspeed_sp if regime is Regime.FW else (
        tg.hold_airspeed if regime is Regime.TRANSITION else 0.0))
    return c


def test_the_ctrl_record_is_bit_for_bit_the_field_by_field_record():
    import struct

    f = InProcessFlight()
    fly = f.ap.step
    checked = [0]

    def step_and_compare(state):
        u = fly(state)
        want = reference_record(f.ap)
        assert len(f.ap.ctrl) == len(want)
        assert struct.pack(f"{len(want)}d", *f.ap.ctrl) == struct.pack(f"{len(want)}d", *want), \
            f"t={f.ap.nav.t}: {[(i, a, b) for i, (a, b) in enumerate(zip(f.ap.ctrl, want)) if a != b]}"
        checked[0] += 1
        return u

    f.ap.step = step_and_compare
    f.step()  # disarmed
    assert f.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).ok
    f.run(0.5)  # ground idle
    assert f.command(M.MAV_CMD_NAV_VTOL_TAKEOFF, 0, 0, 0, 0, 0, 0, 10).ok
    assert f.run(30.0, until=lambda f: f.mode == FlightMode.HOVER)
    assert f.command(M.MAV_CMD_USER_1, 0.0, float(Signal.DOUBLET), math.nan, math.nan, 3.0).ok  # output
    f.run(3.5)
    f.ap.set_config(build_config({"Q_RLL_P": 2.0, "T_PIT_DAMP": 0.2}))  # new gains: the record follows
    assert f.command(M.MAV_CMD_USER_1, 1.0, float(Signal.STEP), math.nan, math.nan, 2.0).ok  # setpoint
    f.run(2.5)
    assert f.command(M.MAV_CMD_USER_2, 11.0).ok
    assert f.run(60.0, until=lambda f: f.ap.modes.hold_reached)
    assert f.command(M.MAV_CMD_DO_VTOL_TRANSITION, 4).ok
    assert f.run(60.0, until=lambda f: f.mode == FlightMode.CRUISE)
    f.run(3.0)
    assert f.command(M.MAV_CMD_USER_1, 0.0, float(Signal.SWEEP), math.nan, math.nan, 3.0).ok
    f.run(3.5)
    assert {FlightMode(m) for m in f.series()["mode"]} >= {FlightMode.DISARMED, FlightMode.TAKEOFF, FlightMode.HOVER,
                                                           FlightMode.TRANSITION, FlightMode.CRUISE}
    s = f.model.state()
    good = StateSample.from_vehicle_state(s, 10**9)
    f.ap.step(StateSample(good.time_usec, good.qw, good.qx, good.qy, good.qz, math.nan, good.q, good.r,
                          good.lat_deg, good.lon_deg, good.alt_msl_m, good.vn, good.ve, good.vd, good.ias_mps,
                          good.airspeed_mps, good.ax, good.ay, good.az))  # non-finite: FAILSAFE
    assert f.mode == FlightMode.FAILSAFE and checked[0] > 2500
