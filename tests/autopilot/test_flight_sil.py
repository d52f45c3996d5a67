"""The autopilot process flying the real flight process (JSBSim) in lockstep
over loopback UDP: the flight of issue 3 section 4, the paper's manual gains,
and the SIL-link failsafe. Figures are printed (run with ``-s`` to see them).
"""

from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest

from kernel.dialect import mavlink as M
from kernel.telemetry import FlightMode

from .silrig import SilRig, step_metrics, window

pytestmark = pytest.mark.sil

FLIGHT = """
[scenario]
name = "acceptance"
[[step]]
action = "arm"
[[step]]
action = "takeoff"
height_m = 10.0
[[step]]
action = "hover"
duration_s = 60.0
[[step]]
action = "transition"
[[step]]
action = "cruise"
duration_s = 70.0
[[step]]
action = "back_transition"
[[step]]
action = "hover"
duration_s = 10.0
[[step]]
action = "land"
"""


def test_takeoff_hover_transition_cruise_back_transition_land(tmp_path):
    with SilRig(tmp_path) as rig:
        items = rig.upload_scenario(FLIGHT)
        assert rig.command(M.MAV_CMD_MISSION_START, 0, len(items) - 1) == M.MAV_RESULT_ACCEPTED
        rig.release()
        done = rig.run_until(lambda r: any(seq == len(items) - 1 for _, seq in r.reached), 240.0)
        rig.poll(0.3)
        code, stats = rig.stop()
        log = rig.log_text()
    assert done, f"mission did not complete: {rig.rec.texts[-5:]}\n{log[-2000:]}"
    assert code == 0 and stats["exit_reason"] == "signal SIGTERM"
    assert stats["counters"]["bad_states"] == 0
    assert not [x for x in rig.rec.texts if x[1] <= M.MAV_SEVERITY_ERROR], rig.rec.texts
    t, a = rig.rec.arrays()
    reached = dict((seq, tt) for tt, seq in rig.rec.reached)
    # items: 0 arm, 1 takeoff, 2 hover 60, 3 transition, 4 cruise 70, 5 back-tr, 6 hover 10, 7 land
    t_arm, t_takeoff = reached[0], reached[1]
    takeoff_s = t_takeoff - t_arm
    hover = window(t, a, t_takeoff, reached[2])
    alt_err = float(np.max(np.abs(hover["alt"] - 10.0)))
    roll_max = math.degrees(float(np.max(np.abs(hover["roll"]))))
    pitch_max = math.degrees(float(np.max(np.abs(hover["pitch"]))))
    transition_s = reached[3] - reached[2]
    cruise = window(t, a, reached[3] + 10.0, reached[4])  # 60 s after 10 s of settling
    cruise_alt_err = float(np.max(np.abs(cruise["alt"] - 10.0)))
    cruise_aspd_err = float(np.max(np.abs(cruise["airspeed"] - 18.0)))
    whole_cruise = window(t, a, reached[3], reached[4])
    back_s = reached[5] - reached[4]
    land_s = reached[7] - reached[6]
    print(f"\nSIL flight: takeoff to 10 m in {takeoff_s:.2f} s; hover 60 s: |alt err| max {alt_err:.3f} m, "
          f"|roll| max {roll_max:.2f} deg, |pitch| max {pitch_max:.2f} deg; transition {transition_s:.1f} s; "
          f"cruise 60 s (after 10 s): |alt err| max {cruise_alt_err:.2f} m, |airspeed err| max "
          f"{cruise_aspd_err:.2f} m/s (whole 70 s: {float(np.max(np.abs(whole_cruise['alt'] - 10))):.2f} m, "
          f"{float(np.max(np.abs(whole_cruise['airspeed'] - 18))):.2f} m/s); back-transition {back_s:.1f} s; "
          f"landing {land_s:.1f} s; {stats['steps']} steps, {stats['sim_time_s']:.0f} s simulated in "
          f"{stats['wall_time_s']:.1f} s wall")
    assert takeoff_s < 60.0
    assert alt_err < 0.5 and roll_max < 2.0 and pitch_max < 2.0
    assert cruise["mode"].min() == cruise["mode"].max() == FlightMode.CRUISE
    assert cruise_alt_err < 3.0 and cruise_aspd_err < 1.5
    assert a["mode"][-1] == FlightMode.DISARMED
    assert rig.rec.heartbeats[-1].base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED == 0


STEP = """
[scenario]
name = "manual-step"
[[step]]
action = "arm"
[[step]]
action = "takeoff"
height_m = 10.0
[[step]]
action = "hover"
duration_s = 3.0
[[step]]
action = "test"
axis = "roll"
signal = "step"
injection = "setpoint"
amplitude = 0.2
[[step]]
action = "hover"
duration_s = 10.0
[[step]]
action = "test"
axis = "pitch"
signal = "step"
injection = "setpoint"
amplitude = 0.2
"""

MANUAL = {"Q_RLL_P": 1.5, "Q_RLL_I": 0.08, "Q_RLL_D": 0.0, "Q_PIT_P": 0.5, "Q_PIT_I": 0.08, "Q_PIT_D": 0.0}


def fly_steps(tmp_path, params):
    # the nominal airframe: what the gains' character (Table 7 against the defaults) is about
    with SilRig(tmp_path, params=params, flight_args=("--airframe", "nominal")) as rig:
        items = rig.upload_scenario(STEP)
        rig.command(M.MAV_CMD_MISSION_START, 0, len(items) - 1)
        rig.release()
        assert rig.run_until(lambda r: any(s == len(items) - 1 for _, s in r.reached), 120.0), rig.rec.texts
        rig.stop()
    t, a = rig.rec.arrays()
    out = {}
    for axis, test_id in (("roll", 1), ("pitch", 2)):
        sel = np.nonzero(a["test_id"] == test_id)[0]
        sp = a[f"{axis}_sp"]
        base = sp[sel[0]]  # the setpoint the step starts from (the frozen outer-loop value)
        i0 = next(i for i in sel if sp[i] - base > 0.1)
        t0 = t[i0]
        w = window(t, a, t0, t0 + 4.0)
        out[axis] = step_metrics(t[(t >= t0) & (t < t0 + 4.0)] - t0, w[axis], a[axis][i0 - 1], 0.2)
        assert w[f"{axis}_kp"][0] == params.get(f"Q_{axis[:3].upper().replace('ROL', 'RLL')}_P", w[f"{axis}_kp"][0])
    return out


def test_paper_manual_gains_stable_but_visibly_untuned(tmp_path):
    manual = fly_steps(tmp_path / "manual", MANUAL)
    default = fly_steps(tmp_path / "default", {})
    for name, m in (("manual (Table 7)", manual), ("default", default)):
        print(f"\n0.2 rad steps in hover, {name}: " + "; ".join(
            f"{ax}: overshoot {v['overshoot_pct']:.1f} %, rise {v['rise_s']:.2f} s, peak {v['peak_s']:.2f} s, "
            f"level after 4 s {v['final']:.2f}" for ax, v in m.items()))
    # stable: both settle near the step
    assert 0.6 < manual["roll"]["final"] < 1.2 and 0.8 < manual["pitch"]["final"] < 1.2
    # visibly untuned: roll rings, pitch is sluggish, against the defaults
    assert manual["roll"]["overshoot_pct"] > 30.0 > default["roll"]["overshoot_pct"] + 15.0
    assert manual["pitch"]["rise_s"] > 1.8 * default["pitch"]["rise_s"]


def test_flight_process_vanishing_is_a_failsafe_and_a_nonzero_exit(tmp_path):
    with SilRig(tmp_path, params={"FS_SIL_TMO": 1.0}) as rig:
        rig.release()
        assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert rig.command(M.MAV_CMD_NAV_VTOL_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == M.MAV_RESULT_ACCEPTED
        assert rig.run_until(lambda r: r.t > 3.0, 30.0)
        rig.flight.send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        rig.flight.wait(5)
        assert rig.run_until(lambda r: rig.ap.poll() is not None, 15.0)
        waited = time.monotonic() - t_kill
        rig.poll(0.2)
        code = rig.ap.wait(5)
        stats = rig.ap_stats()
        log = rig.log_text()
    assert code == 3, log
    assert "sil link lost" in stats["exit_reason"]
    assert stats["mode"] == "FAILSAFE"
    assert waited >= 1.0  # not before FS_SIL_TMO
    crit = [text for _, sev, text in rig.rec.texts if sev == M.MAV_SEVERITY_CRITICAL]
    assert crit and "SIL link lost" in crit[0]
    assert "FAILSAFE" in log


def _mavutil(port: int):
    """pymavlink's own client, as an independent ground station would use it."""
    import os

    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    return mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                      source_component=190, dialect="common")


def test_parameter_round_trip_with_mavutil_takes_effect_in_flight(tmp_path):
    from autopilot.config import PARAMS

    with SilRig(tmp_path) as rig:
        rig.release()
        assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert rig.command(M.MAV_CMD_NAV_VTOL_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == 0
        assert rig.run_until(lambda r: r.t > 10.0 and rig.mode() == FlightMode.HOVER, 60.0)
        conn = _mavutil(rig.ap_addr[1])
        try:
            conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            # list all
            conn.mav.param_request_list_send(1, 1)
            got: dict[int, tuple[str, float]] = {}
            end = time.monotonic() + 20.0
            count = None
            while time.monotonic() < end and (count is None or len(got) < count):
                rig.poll(0.0)
                m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
                if m is None:
                    if count is not None:  # re-request what the stream lost, by index
                        for i in range(count):
                            if i not in got:
                                conn.mav.param_request_read_send(1, 1, b"", i)
                    continue
                count = m.param_count
                got[m.param_index] = (m.param_id, m.param_value)
            assert count == len(PARAMS)
            assert [got[i][0] for i in range(count)] == [s.name for s in PARAMS]
            # read one, by name and by index
            idx = [s.name for s in PARAMS].index("Q_RLL_P")
            conn.mav.param_request_read_send(1, 1, b"Q_RLL_P", -1)
            m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=3.0)
            while m is not None and m.param_id != "Q_RLL_P":
                m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=3.0)
            assert m.param_value == pytest.approx(2.5) and m.param_index == idx
            # set one and see it fly
            conn.mav.param_set_send(1, 1, b"Q_RLL_P", 1.8, M.MAV_PARAM_TYPE_REAL32)
            m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=3.0)
            while m is not None and m.param_id != "Q_RLL_P":
                m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=3.0)
            assert m is not None and m.param_value == pytest.approx(1.8)
        finally:
            conn.close()
        t_set = rig.rec.t
        assert rig.run_until(lambda r: r.t > t_set + 1.0, 30.0)
        t, a = rig.rec.arrays()
        flown = a["roll_kp"][t > t_set + 0.5]
        before = a["roll_kp"][t < t_set - 0.5]
        assert before[-1] == pytest.approx(2.5) and np.all(flown == pytest.approx(1.8))
        # saved off the control loop: on disk within about a second (10 s:
        # generous for a loaded machine)
        path, end, saved = tmp_path / "params.json", time.monotonic() + 10.0, ""
        while '"Q_RLL_P": 1.8' not in saved and time.monotonic() < end:
            saved = path.read_text() if path.exists() else ""
            time.sleep(0.05)
        assert '"Q_RLL_P": 1.8' in saved
        rig.stop()


def test_ground_link_loss_lands_the_vehicle(tmp_path):
    with SilRig(tmp_path, params={"FS_GCS_ACT": 2, "FS_GCS_TMO": 1.0}) as rig:
        rig.release()
        hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
        rig.gcs.send(hb, to=rig.ap_addr)
        assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert rig.command(M.MAV_CMD_NAV_VTOL_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == 0

        def beating(r) -> bool:  # the GCS lives until the hover (however long the machine takes)
            rig.gcs.send(hb, to=rig.ap_addr)
            return rig.mode() == FlightMode.HOVER and r.t > 8.0

        assert rig.run_until(beating, 120.0)
        # the GCS falls silent: after FS_GCS_TMO wall seconds the vehicle lands and disarms
        assert rig.run_until(lambda r: rig.mode() == FlightMode.LAND, 10.0)
        assert rig.run_until(lambda r: rig.mode() == FlightMode.DISARMED, 120.0)
        rig.poll(0.5)
        rig.stop()
    texts = [text for _, _, text in rig.rec.texts]
    assert any(text.startswith("ground link lost after") and text.endswith("land") for text in texts)
    assert any(text.startswith("landed") for text in texts)


def test_real_time_clock_hover_from_an_airborne_start(tmp_path):
    with SilRig(tmp_path, ic="hover:10", realtime_speed=4.0) as rig:
        rig.release()
        assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert rig.run_until(lambda r: r.t > 12.0, 30.0)
        code, stats = rig.stop()
        flight = rig.flight_stats()
    t, a = rig.rec.arrays()
    hover = window(t, a, 2.0, 12.0)
    assert np.all(hover["mode"] == FlightMode.HOVER)  # armed in the air: hover at once
    assert float(np.max(np.abs(hover["alt"] - hover["alt_sp"]))) < 0.5
    assert math.degrees(float(np.max(np.abs(hover["roll"])))) < 2.0
    c = flight["counters"]
    # the clock is the wall here: how many replies were on time depends on the
    # machine's load, so only check that the autopilot kept up at all
    assert code == 0 and c["accepted"] > 0
    assert stats["counters"]["repeated_states"] == 0
