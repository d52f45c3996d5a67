"""A mission that loses its height fails, naming why: fixed-wing flight
below FS_FW_ALT, a hover that ends on the ground."""

from __future__ import annotations

from autopilot.crash import lost_height
from autopilot.mission import LOITER_TIME, Item
from kernel.dialect import mavlink as M
from kernel.state import InitialCondition
from kernel.telemetry import FlightMode

from .inproc import InProcessFlight


def test_lost_height_names_the_mode_and_the_floor():
    assert lost_height(FlightMode.CRUISE, False, 3.9, 4.0).startswith("lost height: 3.9 m in CRUISE")
    assert "FS_FW_ALT 4 m" in lost_height(FlightMode.TRANSITION, False, 2.0, 4.0)
    assert lost_height(FlightMode.CRUISE, False, 3.9, 0.0) == ""  # off
    assert lost_height(FlightMode.CRUISE, False, 30.0, 4.0) == ""
    assert "on the ground" in lost_height(FlightMode.HOVER, False, 0.4, 4.0)
    assert lost_height(FlightMode.HOVER, True, 0.2, 4.0) == ""  # landed: where it should be
    assert lost_height(FlightMode.LAND, False, 0.4, 4.0) == ""
    assert lost_height(FlightMode.TAKEOFF, False, 0.4, 4.0) == ""


def test_cruise_below_the_floor_fails_the_test_and_the_mission():
    f = InProcessFlight(params={"FS_FW_ALT": 8.0}, ic=InitialCondition("cruise", airspeed_mps=18.0, height_m=12.0))
    f.step()
    assert f.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).ok
    assert f.mode == FlightMode.CRUISE
    # a mission: a long pitch sweep, then a hold; the altitude hold is sent down through the floor
    f.runner.replace([Item(M.MAV_CMD_USER_1, M.MAV_FRAME_MISSION, (1.0, 3.0, 1.0, 0.2, 0, 0, 60.0)),
                      Item(LOITER_TIME, M.MAV_FRAME_MISSION, (30.0, 0, 0, 0, 0, 0, 0))])
    assert f.runner.start(0, 1).ok
    f.run(1.0)
    assert f.ap.test.active
    f.ap.modes.tg.alt_sp = 2.0
    assert f.run(60.0, until=lambda f: not f.runner.running)
    texts = [t for _, _, t in f.events]
    reason = next(t for t in texts if t.startswith("lost height"))
    assert "CRUISE" in reason and "FS_FW_ALT 8 m" in reason
    assert any(t.startswith("test 1 end: aborted: lost height") for t in texts)
    assert any("mission stopped at item 0" in t and "lost height" in t for t in texts)
    assert f.runner.state != M.MISSION_STATE_COMPLETE
    # and the vehicle is taken back to hover, as a VTOL assist would
    assert f.run(60.0, until=lambda f: f.mode == FlightMode.HOVER)
