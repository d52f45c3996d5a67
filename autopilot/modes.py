"""The flight-mode state machine: which mode, what it holds, what a command may do.

Modes (:class:`kernel.telemetry.FlightMode`) and how they end::

    DISARMED --arm (ground)--> HOVER, landed (rotors at idle spin)
             --arm (in the air: an airborne initial condition)--> HOVER or CRUISE
    HOVER (landed) --takeoff--> TAKEOFF --height reached--> HOVER
    HOVER --transition--> TRANSITION --airspeed T_ASPD--> CRUISE
          (a held transition stops at its airspeed and stays in TRANSITION)
    TRANSITION --timeout T_TMO--> BACK_TRANSITION (abort)
    CRUISE / TRANSITION --back-transition--> BACK_TRANSITION --slow--> HOVER
    HOVER / TAKEOFF --land--> LAND --touchdown--> DISARMED
    CRUISE / TRANSITION --land--> BACK_TRANSITION --slow--> LAND
    any --loss of state--> FAILSAFE (motors off); FAILSAFE only disarms

What each mode holds (the :class:`Targets`): HOVER position, altitude and
heading; TAKEOFF climbs to its height over the take-off point; TRANSITION
holds the altitude and heading with the lift rotors while the pusher
accelerates; CRUISE altitude, airspeed and heading on the wing;
BACK_TRANSITION altitude and heading while the vehicle slows with the
pusher off; LAND descends over its point.

Command validation: every command returns an :class:`Outcome` with the
MAVLink result (ACCEPTED, DENIED when the command makes no sense in the
current mode or its value is out of range, FAILED when no state has arrived
yet) and a one-line reason for a refusal. A refusal changes nothing.

The machine is pure (no clock, no I/O): it reads the simulated time from
:class:`autopilot.nav.Nav`, and queues events (severity, text) in
:attr:`ModeMachine.events` for the process to send as STATUSTEXT.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from kernel.dialect import mavlink
from kernel.telemetry import FlightMode, Regime

from .config import AutopilotConfig
from .nav import Nav

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
FAILED = mavlink.MAV_RESULT_FAILED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED

INFO = mavlink.MAV_SEVERITY_INFO
NOTICE = mavlink.MAV_SEVERITY_NOTICE
WARNING = mavlink.MAV_SEVERITY_WARNING
ERROR = mavlink.MAV_SEVERITY_ERROR
CRITICAL = mavlink.MAV_SEVERITY_CRITICAL

#: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces a disarm in flight.
FORCE_MAGIC = 21196.0
#: Below this height (m) with no vertical or horizontal motion the vehicle
#: is on the ground (the SIL's terrain is flat at the home elevation).
GROUND_HEIGHT_M = 1.0
#: How long the touchdown conditions must hold, s.
TOUCHDOWN_S = 1.0
#: Height above the ground at which a take-off counts as airborne, m.
LIFTOFF_M = 0.3
#: A take-off is complete within this of its height, m.
TAKEOFF_TOL_M = 0.3
#: A held transition counts as held after this long within tolerance, s.
HOLD_SETTLE_S = 2.0

_REGIME = {
    FlightMode.DISARMED: Regime.QUAD, FlightMode.TAKEOFF: Regime.QUAD,
    FlightMode.HOVER: Regime.QUAD, FlightMode.LAND: Regime.QUAD,
    FlightMode.FAILSAFE: Regime.QUAD, FlightMode.TRANSITION: Regime.TRANSITION,
    FlightMode.BACK_TRANSITION: Regime.TRANSITION, FlightMode.CRUISE: Regime.FW,
}


@dataclass(frozen=True)
class Outcome:
    """A command's MAVLink result and, for a refusal, the reason."""

    result: int
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.result == ACCEPTED


_OK = Outcome(ACCEPTED)


def _denied(reason: str) -> Outcome:
    return Outcome(DENIED, reason)


class Targets:
    """What the current mode holds: ``alt_sp`` m up, ``north_sp`` /
    ``east_sp`` m, ``heading_sp`` rad, ``airspeed_sp`` m/s (cruise),
    ``hold_airspeed`` m/s (0 = the transition is not held), ``ground_alt``
    m (height of the vehicle on the ground when it was armed)."""

    __slots__ = ("alt_sp", "north_sp", "east_sp", "heading_sp", "airspeed_sp", "hold_airspeed",
                 "ground_alt")

    def __init__(self) -> None:
        self.alt_sp = 0.0
        self.north_sp = 0.0
        self.east_sp = 0.0
        self.heading_sp = 0.0
        self.airspeed_sp = 0.0
        self.hold_airspeed = 0.0
        self.ground_alt = 0.0


class ModeMachine:
    """Modes, targets and command validation (see the module docstring)."""

    def __init__(self, cfg: AutopilotConfig) -> None:
        self.cfg = cfg
        self.mode = FlightMode.DISARMED
        self.armed = False
        self.landed = True
        self.have_state = False
        self.t_mode = 0.0
        self.tg = Targets()
        self.tg.airspeed_sp = cfg.cruise.airspeed
        self.after_back = FlightMode.HOVER
        self.events: list[tuple[int, str]] = []
        self._hold_since: float | None = None
        self.hold_reached = False
        self.transition_aborted = 0  # counts aborts (the mission watches it)
        self._still_since: float | None = None
        self.failsafe_reason = ""
        self.crash_reason = ""  # set by height_lost, cleared at the next arming

    # -- helpers -----------------------------------------------------------
    def set_config(self, cfg: AutopilotConfig) -> None:
        if cfg.cruise.airspeed != self.cfg.cruise.airspeed and self.tg.airspeed_sp == self.cfg.cruise.airspeed:
            self.tg.airspeed_sp = cfg.cruise.airspeed
        self.cfg = cfg

    @property
    def regime(self) -> Regime:
        return _REGIME[self.mode]

    def event(self, severity: int, text: str) -> None:
        self.events.append((severity, text))

    def _enter(self, mode: FlightMode, nav: Nav, why: str = "") -> None:
        if mode != self.mode:
            self.event(INFO, f"mode {mode.name}" + (f": {why}" if why else ""))
        self.mode = mode
        self.t_mode = nav.t
        self._still_since = None

    def _capture_position(self, nav: Nav) -> None:
        self.tg.north_sp = nav.north
        self.tg.east_sp = nav.east

    def on_ground(self, nav: Nav) -> bool:
        """Low, still and not moving over the ground: the vehicle sits on it
        (airspeed says nothing here: the wind blows over a parked vehicle)."""
        return nav.alt < GROUND_HEIGHT_M and abs(nav.climb) < 0.3 and nav.ground_speed < 0.5

    def _go_hover(self, nav: Nav, why: str, *, keep_alt: bool = False) -> None:
        self._capture_position(nav)
        if not keep_alt:
            self.tg.alt_sp = nav.alt
        self.tg.heading_sp = nav.yaw
        self._enter(FlightMode.HOVER, nav, why)

    def _go_back_transition(self, nav: Nav, then: FlightMode, why: str = "") -> None:
        self.after_back = then
        self.tg.hold_airspeed = 0.0
        self.hold_reached = False
        if self.mode != FlightMode.BACK_TRANSITION:
            self.tg.heading_sp = nav.yaw
            self._enter(FlightMode.BACK_TRANSITION, nav, why)

    def _start_transition(self, nav: Nav, hold: float) -> Outcome:
        cfg = self.cfg.transition
        if self.landed:
            return _denied("on the ground: take off first")
        if nav.alt < cfg.alt_min:
            return _denied(f"height {nav.alt:.1f} m below T_ALT_MIN {cfg.alt_min:g} m")
        self.tg.hold_airspeed = hold
        self.hold_reached = False
        self._hold_since = None
        self.tg.heading_sp = nav.yaw
        self._enter(FlightMode.TRANSITION, nav,
                    f"held at {hold:g} m/s" if hold > 0.0 else "to fixed wing")
        return _OK

    # -- commands ------------------------------------------------------------
    def arm(self, nav: Nav) -> Outcome:
        if not self.have_state:
            return Outcome(FAILED, "no vehicle state received yet")
        if self.mode == FlightMode.FAILSAFE:
            return _denied(f"in FAILSAFE ({self.failsafe_reason}): disarm, then restart")
        if self.armed:
            return _OK
        self.armed = True
        self.crash_reason = ""
        if self.on_ground(nav):
            self.landed = True
            self.tg.ground_alt = nav.alt
            self._go_hover(nav, "armed on the ground")
        else:
            # An airborne initial condition: fly on from where the vehicle is.
            self.landed = False
            self.tg.ground_alt = 0.0
            if nav.airspeed >= self.cfg.transition.airspeed:
                self._capture_position(nav)
                self.tg.alt_sp = nav.alt
                self.tg.heading_sp = nav.yaw
                self._enter(FlightMode.CRUISE, nav, f"armed in the air at {nav.airspeed:.1f} m/s")
            else:
                self._go_hover(nav, "armed in the air")
        return _OK

    def disarm(self, nav: Nav, force: bool = False) -> Outcome:
        if not self.armed and self.mode != FlightMode.FAILSAFE:
            return _OK
        if not (force or self.landed or self.mode == FlightMode.FAILSAFE or self.on_ground(nav)):
            return _denied(f"flying in {self.mode.name}: land first "
                           f"(or force with param2 = {FORCE_MAGIC:.0f})")
        self._disarm(nav, "forced" if force and not self.landed else "")
        return _OK

    def _disarm(self, nav: Nav, why: str = "") -> None:
        self.armed = False
        self.landed = True
        self.tg.hold_airspeed = 0.0
        self._enter(FlightMode.DISARMED, nav, why or "disarmed")

    def takeoff(self, nav: Nav, height: float) -> Outcome:
        if not self.armed:
            return _denied("not armed: arm first")
        if self.mode == FlightMode.FAILSAFE:
            return _denied("in FAILSAFE")
        if not self.landed:
            return _denied(f"already flying ({self.mode.name})")
        h = self.cfg.hover.takeoff_alt if (math.isnan(height) or height <= 0.0) else float(height)
        if not (math.isfinite(h) and 1.0 <= h <= 100.0):
            return _denied(f"takeoff height {h:g} m outside 1..100 m")
        self._capture_position(nav)
        self.tg.alt_sp = h
        self.tg.heading_sp = nav.yaw
        self._enter(FlightMode.TAKEOFF, nav, f"to {h:g} m")
        return _OK

    def land(self, nav: Nav) -> Outcome:
        if not self.armed:
            return _denied("not armed")
        m = self.mode
        if m == FlightMode.FAILSAFE:
            return _denied("in FAILSAFE")
        if m in (FlightMode.TRANSITION, FlightMode.CRUISE):
            self._go_back_transition(nav, FlightMode.LAND, "to land")
            return _OK
        if m == FlightMode.BACK_TRANSITION:
            self.after_back = FlightMode.LAND
            return _OK
        if m != FlightMode.LAND:
            self._capture_position(nav)
            self.tg.heading_sp = nav.yaw
            self._enter(FlightMode.LAND, nav)
        return _OK

    def vtol_transition(self, nav: Nav, state: float) -> Outcome:
        if not self.armed:
            return _denied("not armed")
        m = self.mode
        if state == mavlink.MAV_VTOL_STATE_FW:
            if m == FlightMode.CRUISE:
                return _OK
            if m == FlightMode.TRANSITION:
                if self.tg.hold_airspeed > 0.0:
                    self.tg.hold_airspeed = 0.0
                    self.t_mode = nav.t  # a fresh timeout for the rest of the way
                    self.event(INFO, "transition hold released: on to fixed wing")
                return _OK
            if m in (FlightMode.HOVER, FlightMode.BACK_TRANSITION):
                return self._start_transition(nav, 0.0)
            return _denied(f"no transition to fixed wing from {m.name}")
        if state == mavlink.MAV_VTOL_STATE_MC:
            if m in (FlightMode.HOVER, FlightMode.BACK_TRANSITION):
                return _OK
            if m in (FlightMode.TRANSITION, FlightMode.CRUISE):
                self._go_back_transition(nav, FlightMode.HOVER)
                return _OK
            return _denied(f"no transition to multicopter from {m.name}")
        return _denied(f"VTOL transition state {state!r}: expected 3 (multicopter) or 4 (fixed wing)")

    def transition_hold(self, nav: Nav, airspeed: float) -> Outcome:
        """MAV_CMD_USER_2: hold a transition at ``airspeed`` m/s (0 = release)."""
        cfg = self.cfg.transition
        if not math.isfinite(airspeed) or airspeed < 0.0:
            return _denied(f"hold airspeed {airspeed!r} must be >= 0 m/s")
        if airspeed == 0.0:
            if self.mode == FlightMode.TRANSITION and self.tg.hold_airspeed > 0.0:
                return self.vtol_transition(nav, mavlink.MAV_VTOL_STATE_FW)
            self.tg.hold_airspeed = 0.0
            return _OK
        lo, hi = 3.0, cfg.airspeed - cfg.hold_tol
        if not lo <= airspeed <= hi:
            return _denied(f"hold airspeed {airspeed:g} m/s outside {lo:g}..{hi:g} m/s "
                           f"(below T_ASPD - T_HOLD_TOL)")
        if not self.armed:
            return _denied("not armed")
        if self.mode == FlightMode.TRANSITION:
            self.tg.hold_airspeed = airspeed
            self.hold_reached = False
            self._hold_since = None
            self.t_mode = nav.t
            self.event(INFO, f"transition held at {airspeed:g} m/s")
            return _OK
        if self.mode == FlightMode.HOVER:
            return self._start_transition(nav, airspeed)
        return _denied(f"a transition hold starts from HOVER or a running TRANSITION, not {self.mode.name}")

    def change_speed(self, airspeed: float) -> Outcome:
        c = self.cfg.cruise
        if airspeed == -1.0:
            return _OK
        if not (math.isfinite(airspeed) and c.airspeed_min <= airspeed <= c.airspeed_max):
            return _denied(f"airspeed {airspeed:g} m/s outside F_ASPD_MIN..F_ASPD_MAX "
                           f"({c.airspeed_min:g}..{c.airspeed_max:g})")
        self.tg.airspeed_sp = float(airspeed)
        return _OK

    def change_altitude(self, nav: Nav, alt: float) -> Outcome:
        """MAV_CMD_DO_CHANGE_ALTITUDE: a new height above home (m) for the
        altitude hold of hover, a held transition or cruise."""
        if not self.armed or self.landed:
            return _denied("not flying")
        if self.mode not in (FlightMode.HOVER, FlightMode.TRANSITION, FlightMode.CRUISE):
            return _denied(f"no altitude hold to change in {self.mode.name}")
        if not (math.isfinite(alt) and 1.0 <= alt <= 500.0):
            return _denied(f"altitude {alt!r} m outside 1..500 m above home")
        self.tg.alt_sp = float(alt)
        self.event(INFO, f"altitude setpoint {alt:g} m")
        return _OK

    def set_mode(self, nav: Nav, custom_mode: float) -> Outcome:
        try:
            want = FlightMode(int(custom_mode))
        except (ValueError, OverflowError):
            return _denied(f"unknown custom mode {custom_mode!r}")
        if want == self.mode:
            return _OK
        if want == FlightMode.DISARMED:
            return self.disarm(nav)
        if want == FlightMode.FAILSAFE:
            return _denied("FAILSAFE cannot be commanded")
        if not self.armed:
            return _denied("not armed: arm first")
        m = self.mode
        if want == FlightMode.TAKEOFF:
            return self.takeoff(nav, math.nan)
        if want == FlightMode.LAND:
            return self.land(nav)
        if want == FlightMode.HOVER:
            if m in (FlightMode.TAKEOFF, FlightMode.LAND):
                self._go_hover(nav, f"from {m.name}")
                return _OK
            return self.vtol_transition(nav, mavlink.MAV_VTOL_STATE_MC)
        if want in (FlightMode.TRANSITION, FlightMode.CRUISE):
            return self.vtol_transition(nav, mavlink.MAV_VTOL_STATE_FW)
        if want == FlightMode.BACK_TRANSITION:
            if m in (FlightMode.TRANSITION, FlightMode.CRUISE):
                return self.vtol_transition(nav, mavlink.MAV_VTOL_STATE_MC)
            return _denied(f"no back-transition from {m.name}")
        return _denied(f"cannot switch from {m.name} to {want.name}")  # pragma: no cover

    def can_test(self) -> str:
        """"" if an attitude test may start now, else why not."""
        m = self.mode
        if m == FlightMode.HOVER and not self.landed:
            return ""
        if m == FlightMode.CRUISE:
            return ""
        if m == FlightMode.TRANSITION:
            if self.tg.hold_airspeed <= 0.0:
                return "transition not held: hold it at an airspeed first (MAV_CMD_USER_2)"
            if not self.hold_reached:
                return f"transition not yet settled at {self.tg.hold_airspeed:g} m/s"
            return ""
        return f"attitude tests run in HOVER, a held TRANSITION or CRUISE, not {m.name}" + (
            " (on the ground)" if m == FlightMode.HOVER else "")

    # -- failsafes -------------------------------------------------------------
    def failsafe(self, nav: Nav, reason: str) -> None:
        """Motors off at once (loss of state or of the SIL link)."""
        if self.mode == FlightMode.FAILSAFE:
            return
        self.failsafe_reason = reason
        self.armed = False
        self.event(CRITICAL, f"FAILSAFE: {reason}: motors off")
        self._enter(FlightMode.FAILSAFE, nav, reason)

    def height_lost(self, nav: Nav, reason: str) -> None:
        """The vehicle lost its height (:func:`autopilot.crash.lost_height`):
        an ERROR event; forward flight goes back to hover, a hover that sits
        on the ground idles there."""
        if self.crash_reason:
            return
        self.crash_reason = reason
        self.event(ERROR, reason)
        if self.mode in (FlightMode.TRANSITION, FlightMode.CRUISE, FlightMode.BACK_TRANSITION):
            self._go_back_transition(nav, FlightMode.HOVER, "lost height")
        elif self.mode == FlightMode.HOVER:
            self.landed = True

    def gcs_lost(self, nav: Nav) -> str:
        """Apply FS_GCS_ACT; returns what was done (for the event text)."""
        action = self.cfg.failsafe.gcs_action
        if action == 0 or not self.armed or self.landed:
            return "continue"
        m = self.mode
        if action == 1:
            if m in (FlightMode.TRANSITION, FlightMode.CRUISE):
                self._go_back_transition(nav, FlightMode.HOVER, "ground link lost")
            elif m == FlightMode.TAKEOFF:
                self._go_hover(nav, "ground link lost")
            elif m == FlightMode.BACK_TRANSITION:
                self.after_back = FlightMode.HOVER
            return "hover"
        if m in (FlightMode.TRANSITION, FlightMode.CRUISE, FlightMode.BACK_TRANSITION):
            self._go_back_transition(nav, FlightMode.LAND, "ground link lost")
        elif m != FlightMode.LAND:
            self._capture_position(nav)
            self._enter(FlightMode.LAND, nav, "ground link lost")
        return "land"

    # -- per step ----------------------------------------------------------------
    def update(self, nav: Nav) -> None:
        """Automatic mode changes at this step (call before the control law)."""
        m = self.mode
        tg = self.tg
        if m == FlightMode.HOVER:
            if self.landed:
                delay = self.cfg.hover.disarm_delay
                if delay > 0.0 and nav.t - self.t_mode >= delay:
                    self._disarm(nav, f"auto-disarm: {delay:g} s on the ground without a takeoff")
        elif m == FlightMode.TAKEOFF:
            if self.landed and (nav.alt > tg.ground_alt + LIFTOFF_M):
                self.landed = False
                self.event(INFO, "liftoff")
            if not self.landed and nav.alt >= tg.alt_sp - TAKEOFF_TOL_M:
                self._go_hover(nav, f"takeoff complete at {nav.alt:.1f} m", keep_alt=True)
        elif m == FlightMode.TRANSITION:
            cfg = self.cfg.transition
            if tg.hold_airspeed > 0.0:
                if abs(nav.airspeed - tg.hold_airspeed) <= cfg.hold_tol:
                    if self._hold_since is None:
                        self._hold_since = nav.t
                    if not self.hold_reached and nav.t - self._hold_since >= HOLD_SETTLE_S:
                        self.hold_reached = True
                        self.event(INFO, f"transition held at {nav.airspeed:.1f} m/s")
                else:
                    self._hold_since = None
                if not self.hold_reached and nav.t - self.t_mode > cfg.timeout:
                    self._abort_transition(nav)
            elif nav.airspeed >= cfg.airspeed:
                self._capture_position(nav)
                self._enter(FlightMode.CRUISE, nav, f"transition complete at {nav.airspeed:.1f} m/s")
            elif nav.t - self.t_mode > cfg.timeout:
                self._abort_transition(nav)
        elif m == FlightMode.BACK_TRANSITION:
            cfg = self.cfg.transition
            slow = nav.ground_speed < cfg.bt_speed and nav.airspeed < cfg.blend_lo
            if slow or nav.t - self.t_mode > cfg.bt_timeout:
                if not slow:
                    self.event(WARNING, f"back-transition still at {nav.ground_speed:.1f} m/s "
                                        f"after {cfg.bt_timeout:g} s: hovering anyway")
                if self.after_back == FlightMode.LAND:
                    self._capture_position(nav)
                    self._enter(FlightMode.LAND, nav, "back-transition complete")
                else:
                    self._go_hover(nav, "back-transition complete", keep_alt=True)
        elif m == FlightMode.LAND:
            still = (nav.alt < GROUND_HEIGHT_M and abs(nav.climb) < 0.15 and nav.ground_speed < 0.5)
            if still:
                if self._still_since is None:
                    self._still_since = nav.t
                elif nav.t - self._still_since >= TOUCHDOWN_S:
                    self.event(INFO, f"landed at {nav.north:.1f} N {nav.east:.1f} E")
                    self._disarm(nav, "landed")
            else:
                self._still_since = None

    def _abort_transition(self, nav: Nav) -> None:
        self.transition_aborted += 1
        self.event(WARNING, f"transition aborted: {nav.airspeed:.1f} m/s after "
                            f"{nav.t - self.t_mode:.0f} s (T_TMO {self.cfg.transition.timeout:g} s)")
        self._go_back_transition(nav, FlightMode.HOVER, "transition aborted")
