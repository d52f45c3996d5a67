"""Noticing a lost height: the check that makes a crash fail the test and
the mission instead of passing unnoticed.

Two conditions, judged every control step on the navigation height:

* transition, back-transition or fixed-wing flight below ``FS_FW_ALT``
  (the wing is not where the mission put it: a stall, a gust, a bad gain);
* hover (airborne, not landing, not taking off) with the vehicle on the
  ground: below :data:`autopilot.modes.GROUND_HEIGHT_M`.

The control law (:meth:`autopilot.control.Autopilot.step`) then aborts a
running test with the reason, queues an ERROR event, marks the reason so
that the mission item in progress fails with it
(:class:`autopilot.mission.MissionRunner`), and, in forward flight, goes back
to hover (as ArduPilot's ``Q_ASSIST_ALT`` takes the lift motors back low
down). Pure: no clock, no I/O.
"""

from __future__ import annotations

from kernel.telemetry import FlightMode

from .modes import GROUND_HEIGHT_M

_FORWARD = (FlightMode.TRANSITION, FlightMode.BACK_TRANSITION, FlightMode.CRUISE)


def lost_height(mode: FlightMode, landed: bool, alt: float, fw_floor: float) -> str:
    """"" if the height is fine for ``mode``, else the named reason.

    ``alt`` m above home, ``fw_floor`` the forward-flight floor (m; 0 = off).
    """
    if mode in _FORWARD:
        if fw_floor > 0.0 and alt < fw_floor:
            return (f"lost height: {alt:.1f} m in {mode.name}, below the floor FS_FW_ALT {fw_floor:g} m")
        return ""
    if mode == FlightMode.HOVER and not landed and alt < GROUND_HEIGHT_M:
        return f"lost height: {alt:.2f} m in HOVER, on the ground"
    return ""


__all__ = ["lost_height"]
