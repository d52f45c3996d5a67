"""The control law: one state in, eight actuator channels and a ``ctrl`` record out.

:class:`Autopilot` wires the pieces together for one control step and is
pure (no socket, no clock: the simulated time comes with the state), so it
is tested without a network and the process is only I/O around it::

    state (+ HIL_SENSOR) -> Nav (+ estimator) -> ModeMachine.update -> height check
          -> outer loops (mode) -> test signal -> AttitudeController (regime)
          -> mixers (blend) -> channels

Attitude, body rates and airspeed come from :class:`autopilot.estimator.AttitudeEstimator`
on the sensor sample when ``AHRS_SRC`` is 1 and a sample is given, else from
the truth state; position and velocity always from the state (the SIL's
GPS stand-in). The truth goes into the record beside the estimate.

Per regime (see :mod:`autopilot.attitude` for what the attitude commands mean):

* quad (TAKEOFF, HOVER, LAND): position and altitude hold on the lift
  rotors; surfaces centred, pusher off.
* transition (TRANSITION, BACK_TRANSITION): the lift rotors hold altitude
  and get the attitude commands weighted by airspeed
  (:class:`autopilot.mixer.TransitionSchedule`); the surfaces get them in
  full; the pusher accelerates (T_THR, or the airspeed loop of a held
  transition) or is off (back-transition); pitch is held at T_PIT_SP, roll
  holds zero lateral ground speed, yaw holds the heading.
* fixed wing (CRUISE): altitude by pitch, airspeed by pusher, heading by
  bank, the ball centred by the rudder; the lift rotors ramp down over
  T_RAMP and stop.

The ``ctrl`` record (:data:`kernel.telemetry.CTRL_FIELDS`) is filled from
what actually flew at this step.
"""

from __future__ import annotations

import math

from kernel.channels import AILERON, ELEVATOR, MOTORS, PUSHER, RUDDER, SAFE
from kernel.dialect import mavlink
from kernel.telemetry import CTRL_FIELDS, Axis, FlightMode, Injection, Regime, ctrl_index

from .attitude import AttitudeController, RegimeGains, ball_angle, coordinated_yaw_rate
from .config import AutopilotConfig
from .crash import lost_height
from .estimator import AttitudeEstimator
from .guidance import ClimbController, FixedWingGuidance, PositionController
from .mixer import QuadMixer, TransitionSchedule, mix_fixed_wing
from .modes import DENIED, FORCE_MAGIC, INFO, UNSUPPORTED, WARNING, ModeMachine, Outcome
from .nav import Nav
from .testmode import TestMode

CTRL_LEN = 58  # DEBUG_FLOAT_ARRAY.data length
SPOOL_S = 1.0  # thrust spool-up time at takeoff, s
PUSHER_MEAN_S = 3.0  # time constant of the pusher mean a fixed-wing test holds, s

_ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
_TAKEOFF = (mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_VTOL_TAKEOFF)
_LAND = (mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_VTOL_LAND)
_SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
_VTOL_TRANSITION = mavlink.MAV_CMD_DO_VTOL_TRANSITION
_TEST = mavlink.MAV_CMD_USER_1
_HOLD = mavlink.MAV_CMD_USER_2
_CHANGE_SPEED = mavlink.MAV_CMD_DO_CHANGE_SPEED
_CHANGE_ALT = mavlink.MAV_CMD_DO_CHANGE_ALTITUDE
_QUAD_MODES = (FlightMode.TAKEOFF, FlightMode.HOVER, FlightMode.LAND)


# -- the ctrl record, written group by group (CTRL_FIELDS order) -----------------

def _group(*names: str) -> slice:
    """The slice of the ctrl record holding ``names``, which must follow one
    another in :data:`CTRL_FIELDS` (checked here, at import)."""
    i = ctrl_index(names[0])
    if CTRL_FIELDS[i:i + len(names)] != names:
        raise RuntimeError(f"ctrl layout: {', '.join(names)} are no longer consecutive in CTRL_FIELDS")
    return slice(i, i + len(names))


_R_HEAD = _group("mode", "regime", "blend", "roll_sp", "pitch_sp", "yaw_sp", "test_id")
_R_TEST = _group("test_axis", "test_signal", "test_injection", "test_value")
_R_IDLE_TEST = (-1.0, 0.0, 0.0, 0.0)
_R_PID = _group("roll_pid", "pitch_pid", "yaw_pid")
_R_CMD = _group("roll_cmd", "pitch_cmd", "yaw_cmd")
_R_OUT = _group("thrust_cmd", "pusher_cmd", "aileron", "elevator", "rudder")
_R_NAV = _group("roll", "pitch", "yaw", "p", "q", "r", "airspeed", "alt", "alt_sp", "airspeed_sp")
_GAIN_FIELDS = ("roll_kp", "roll_ki", "roll_kd", "pitch_kp", "pitch_ki", "pitch_kd", "yaw_kp", "yaw_ki",
                "yaw_kd", "roll_damp", "pitch_damp", "yaw_damp")
_R_GAINS = _group(*_GAIN_FIELDS)
_R_TRUTH = _group("roll_true", "pitch_true", "yaw_true", "p_true", "q_true", "r_true")


def _gain_values(g: RegimeGains) -> tuple[float, ...]:
    """One regime's gains in the order of the record's gain fields."""
    out = []
    for name in _GAIN_FIELDS:
        axis, term = name.split("_")
        out.append(getattr(getattr(g, axis), term))
    return tuple(out)


def _mixer(cfg: AutopilotConfig) -> QuadMixer:
    m = cfg.mixer
    return QuadMixer(m.roll_gain, m.pitch_gain, m.yaw_gain, m.thrust_min, m.thrust_max)


class Autopilot:
    """The whole control law for one vehicle.

    ``cfg`` is the parameter-derived configuration, ``dt`` the control
    period (s). Call :meth:`step` once per received state; it returns the
    eight channels (:mod:`kernel.channels`) and leaves the step's telemetry in
    :attr:`ctrl` (a list of :data:`CTRL_LEN` floats, the layout of
    :data:`kernel.telemetry.CTRL_FIELDS`) and the attitude setpoint in
    :attr:`att_sp`.
    """

    def __init__(self, cfg: AutopilotConfig, dt: float) -> None:
        self.cfg = cfg
        self.dt = float(dt)
        self.nav = Nav()
        self.modes = ModeMachine(cfg)
        self.att = AttitudeController(cfg.attitude, dt)
        self.climb = ClimbController(cfg.climb, dt)
        self.pos = PositionController(cfg.position, dt)
        self.fw = FixedWingGuidance(cfg.fixed_wing, dt)
        self.mixer = _mixer(cfg)
        self.schedule = TransitionSchedule(cfg.transition.blend_lo, cfg.transition.blend_hi)
        self.test = TestMode()
        self.est = AttitudeEstimator(cfg.nav.estimator)
        self.truth = (0.0,) * 6  # roll, pitch, yaw, p, q, r of the state, for the record
        self.controls: list[float] = list(SAFE)
        self.ctrl: list[float] = [0.0] * CTRL_LEN
        self.att_sp = [0.0, 0.0, 0.0]
        self.sp_base = [0.0, 0.0, 0.0]  # outer-loop setpoints before any test signal
        self.thrust = 0.0
        self.pusher = 0.0
        self.blend = 0.0
        self._last_mode = FlightMode.DISARMED
        self._cruise_thrust0 = 0.0
        self._frozen = 0.0
        self._test_saved: tuple[float, ...] = ()
        self._pusher_hold = 0.0
        self._pusher_mean = 0.0  # the pusher low-passed over PUSHER_MEAN_S (fixed-wing tests hold it)
        self._idle = True
        # (gains, their ctrl-record values) per regime
        self._gain_record: dict[Regime, tuple[RegimeGains | None, tuple[float, ...]]] = {
            r: (None, ()) for r in Regime}

    # -- configuration -------------------------------------------------------
    def set_config(self, cfg: AutopilotConfig) -> None:
        """New parameters, applied from the next step (gains bumplessly)."""
        if cfg is self.cfg:
            return
        self.att.set_gains(cfg.attitude)
        self.climb.set_gains(cfg.climb)
        self.pos.set_gains(cfg.position)
        self.fw.set_gains(cfg.fixed_wing)
        if cfg.mixer != self.cfg.mixer:
            self.mixer = _mixer(cfg)
        if cfg.transition != self.cfg.transition:
            self.schedule = TransitionSchedule(cfg.transition.blend_lo, cfg.transition.blend_hi)
        self.modes.set_config(cfg)
        if cfg.nav.estimator != self.cfg.nav.estimator:
            self.est.gains = cfg.nav.estimator
        self.cfg = cfg

    # -- commands ------------------------------------------------------------
    def command(self, command: int, p: tuple[float, ...]) -> Outcome:
        """Execute a flight command (COMMAND_LONG or a mission item).

        ``p`` holds param1..param7. Returns the MAVLink result and, for a
        refusal, the reason; a refusal changes nothing. Protocol commands
        (mission start, message requests) are the process's business.
        """
        nav = self.nav
        modes = self.modes
        if command == _ARM:
            if p[0] == 1.0:
                return modes.arm(nav)
            if p[0] == 0.0:
                return modes.disarm(nav, force=p[1] == FORCE_MAGIC)
            return Outcome(DENIED, f"arm param1 must be 1 (arm) or 0 (disarm), got {p[0]!r}")
        if command in _TAKEOFF:
            return modes.takeoff(nav, p[6])
        if command in _LAND:
            return modes.land(nav)
        if command == _SET_MODE:
            if not (math.isfinite(p[0]) and 0.0 <= p[0] <= 255.0):  # MAV_MODE is a uint8 bit field
                return Outcome(DENIED, f"base mode {p[0]!r}: param1 must be a MAV_MODE (0..255)")
            if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return Outcome(DENIED, "only custom modes (param1 with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, "
                                       "param2 = qpsil FlightMode)")
            return modes.set_mode(nav, p[1])
        if command == _VTOL_TRANSITION:
            return modes.vtol_transition(nav, p[0])
        if command == _TEST:
            return self.start_test(p[0], p[1], p[2], p[3], p[4])
        if command == _HOLD:
            return modes.transition_hold(nav, p[0])
        if command == _CHANGE_SPEED:
            if p[0] not in (0.0, 1.0):
                return Outcome(DENIED, f"speed type {p[0]!r}: only 0 (airspeed) is flown")
            return modes.change_speed(p[1])
        if command == _CHANGE_ALT:
            if p[1] not in (float(mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT), float(mavlink.MAV_FRAME_LOCAL_NED)):
                return Outcome(DENIED, f"altitude frame {p[1]!r}: only MAV_FRAME_GLOBAL_RELATIVE_ALT (3)")
            return modes.change_altitude(nav, p[0])
        return Outcome(UNSUPPORTED, f"command {command} not supported")

    def start_test(self, axis: float, signal: float, injection: float, amplitude: float,
                   duration: float) -> Outcome:
        """MAV_CMD_USER_1. ``axis`` -1 stops a running test."""
        if axis == -1.0:
            if self.test.active:
                self._abort_test("stopped by command")
            return Outcome(0)
        why = self.modes.can_test()
        if why:
            return Outcome(DENIED, why)
        regime = self.modes.regime
        why = self.test.start(self.nav.t, regime, axis, signal, injection, amplitude, duration,
                              self.cfg.test)
        if why:
            return Outcome(DENIED, why)
        t = self.test
        self._frozen = self.sp_base[int(t.axis)]
        self._test_saved = (self.pos.pid_n.integrator, self.pos.pid_e.integrator,
                            self.fw.alt_pid.integrator, self.fw.aspd_pid.integrator)
        hold = self.cfg.test.fw_throttle
        # -1: the pusher's recent mean, not its last value, which a gust may
        # have just pushed far from the trim (a low hold stalls the test);
        # < -1: no hold, the airspeed loop keeps flying (in turbulence a
        # throttle held through a minute-long sweep lets the airspeed wander
        # into a stall: measured, a fixed-wing pitch sweep fell from 30 m)
        self._pusher_hold = hold if hold >= 0.0 else (self._pusher_mean if hold >= -1.0 else -1.0)
        self.modes.event(INFO, f"test {t.test_id} start: {t.axis.name.lower()} "
                               f"{t.signal.name.lower()} on the {t.injection.name.lower()}, "
                               f"amplitude {t.amplitude:g}, {t.duration:g} s, {regime.name.lower()}")
        return Outcome(0)

    def _abort_test(self, reason: str) -> None:
        self.test.stop(reason)
        self._end_test(reason)

    def _end_test(self, reason: str) -> None:
        """Back to normal flight after a test (any reason)."""
        t = self.test
        if t.injection is Injection.SETPOINT and self._test_saved:
            n_i, e_i, alt_i, aspd_i = self._test_saved
            self.pos.pid_n.integrator, self.pos.pid_e.integrator = n_i, e_i
            self.fw.alt_pid.integrator = alt_i
            if self.modes.mode == FlightMode.HOVER:
                # resume the position hold from where the test left the vehicle
                self.modes.tg.north_sp = self.nav.north
                self.modes.tg.east_sp = self.nav.east
        if self.modes.regime is Regime.FW and self._test_saved and self._pusher_hold >= 0.0:
            # the pusher was held through the test: its loop resumes where it was
            self.fw.aspd_pid.integrator = self._test_saved[3]
        severity = INFO if reason == "complete" else WARNING
        self.modes.event(severity, f"test {t.test_id} end: {reason}")

    # -- the step -------------------------------------------------------------
    def step(self, state, sensors=None) -> list[float]:
        """Run one control step for a :class:`sil.wire.messages.StateSample`
        and, for the estimator, the step's :class:`sil.wire.messages.SensorSample`."""
        nav = self.nav
        modes = self.modes
        if not nav.update(state):
            modes.failsafe(nav, "state not finite")
        self.truth = (nav.roll, nav.pitch, nav.yaw, nav.p, nav.q, nav.r)
        if sensors is not None and self.cfg.nav.ahrs_src == 1 and nav.valid:
            self._estimate(sensors)
        modes.have_state = True
        if modes.mode != FlightMode.FAILSAFE:
            modes.update(nav)
            if modes.armed:
                why = lost_height(modes.mode, modes.landed, nav.alt, self.cfg.nav.fw_floor)
                if why and not modes.crash_reason:
                    if self.test.active:
                        self._abort_test(f"aborted: {why}")
                    modes.height_lost(nav, why)
        mode = modes.mode
        regime = modes.regime
        if mode != self._last_mode:
            self._on_mode_change(self._last_mode, mode)
            self._last_mode = mode
        test = self.test
        if test.active and (test.regime != regime or mode == FlightMode.BACK_TRANSITION):
            self._abort_test("aborted: flight regime changed")

        if not modes.armed:
            return self._safe(mode, regime)
        if mode == FlightMode.HOVER and modes.landed:
            return self._ground_idle(mode, regime)
        self._idle = False
        self.att.select(regime)
        cfg = self.cfg
        tg = modes.tg
        roll_sp = pitch_sp = 0.0
        yaw_sp = tg.heading_sp
        yaw_meas = nav.yaw
        r_damped = nav.r
        tilt = math.cos(nav.roll) * math.cos(nav.pitch)
        w_rotor = 1.0
        w_surf = 0.0
        lift = True
        thrust = 0.0
        pusher = 0.0

        if mode in _QUAD_MODES:
            if mode == FlightMode.TAKEOFF and modes.landed:
                self.pos.reset()
                self.att.reset()
            else:
                roll_sp, pitch_sp = self.pos.update(tg.north_sp, tg.east_sp, nav.north, nav.east,
                                                    nav.vn, nav.ve, nav.yaw)
            if mode == FlightMode.LAND:
                h = cfg.hover
                vz = h.land_vz if nav.alt < h.land_alt else cfg.climb.vz_dn_max
                thrust = self.climb.update_rate(-vz, nav.climb, tilt)
            else:
                thrust = self.climb.update(tg.alt_sp, nav.alt, nav.climb, tilt)
                if mode == FlightMode.TAKEOFF:
                    spool = nav.t - modes.t_mode
                    if spool < SPOOL_S:
                        s = cfg.mixer.spin_arm
                        cap = s * s + (cfg.climb.hover_thrust * 1.1 - s * s) * spool / SPOOL_S
                        thrust = min(thrust, cap)
        elif regime is Regime.TRANSITION:
            tr = cfg.transition
            w_rotor = self.schedule.rotor_weight(nav.airspeed)
            w_surf = 1.0
            thrust = self.climb.update(tg.alt_sp, nav.alt, nav.climb, tilt)
            roll_sp = self.pos.lateral(0.0, nav.vn, nav.ve, nav.yaw)
            if mode == FlightMode.TRANSITION:
                pitch_sp = tr.pitch_sp
                if tg.hold_airspeed > 0.0:
                    pusher = self.fw.throttle(tg.hold_airspeed, nav.airspeed)
                else:
                    pusher = min(tr.throttle, self.pusher + tr.throttle * self.dt)
            else:
                # Slow down on the wing: pusher off, the elevator holds the
                # altitude (pitching up as the speed bleeds off, to T_BT_PIT),
                # the lift rotors take the weight over as the wing lets go.
                pitch_sp = self.fw.pitch_setpoint(tg.alt_sp, nav.alt, tr.bt_pitch)
                pusher = 0.0
        else:  # fixed wing
            w_rotor = 0.0
            w_surf = 1.0
            ramp = cfg.transition.ramp
            since = nav.t - modes.t_mode
            if ramp > 0.0 and since < ramp:
                thrust = self._cruise_thrust0 * (1.0 - since / ramp)
            else:
                lift = False
            pitch_sp = self.fw.pitch_setpoint(tg.alt_sp, nav.alt)
            roll_sp = self.fw.roll_setpoint(tg.heading_sp, nav.yaw)
            pusher = self.fw.throttle(tg.airspeed_sp, nav.airspeed)
            # the yaw loop centres the ball; its damper ignores the turn rate
            yaw_meas = ball_angle(nav.ay, nav.az)
            r_damped = nav.r - coordinated_yaw_rate(nav.roll, nav.pitch, nav.airspeed)

        base = self.sp_base
        base[0], base[1] = roll_sp, pitch_sp
        base[2] = yaw_sp if regime is not Regime.FW else 0.0
        sp_r, sp_p, sp_y = roll_sp, pitch_sp, base[2]

        # -- the attitude test -----------------------------------------------
        add_r = add_p = add_y = 0.0
        if test.active:
            lim = cfg.test.abort_angle
            if abs(nav.roll) > lim or abs(nav.pitch) > lim:
                self._abort_test(f"aborted: attitude beyond SID_ABORT_ANG {math.degrees(lim):.0f} deg")
            else:
                v = test.sample(nav.t)
                if test.active:
                    ax = test.axis
                    if test.injection is Injection.SETPOINT:
                        if ax is Axis.ROLL:
                            sp_r = self._frozen + v
                        elif ax is Axis.PITCH:
                            sp_p = self._frozen + v
                        else:
                            sp_y = self._frozen + v
                    elif ax is Axis.ROLL:
                        add_r = v
                    elif ax is Axis.PITCH:
                        add_p = v
                    else:
                        add_y = v
                    if regime is Regime.FW and self._pusher_hold >= 0.0:
                        pusher = self._pusher_hold
                else:
                    self._end_test(test.finished_reason)

        m = self.att.update(sp_r, sp_p, sp_y, nav.roll, nav.pitch, yaw_meas, nav.p, nav.q,
                            r_damped, add_r, add_p, add_y)
        u = self.controls
        if lift:
            motors = self.mixer.mix(thrust, w_rotor * m[0], w_rotor * m[1], w_rotor * m[2])
            u[0], u[1], u[2], u[3] = motors
            self.thrust = self.mixer.thrust_used
        else:
            u[0] = u[1] = u[2] = u[3] = 0.0
            self.thrust = 0.0
        pusher, u[AILERON], u[ELEVATOR], u[RUDDER] = mix_fixed_wing(
            w_surf * m[0], w_surf * m[1], w_surf * m[2], pusher)
        u[PUSHER] = pusher
        self.pusher = pusher
        if not test.active:
            self._pusher_mean += (pusher - self._pusher_mean) * min(1.0, self.dt / PUSHER_MEAN_S)
        self.blend = 1.0 - w_rotor
        a = self.att_sp
        a[0], a[1] = sp_r, sp_p
        a[2] = sp_y if regime is not Regime.FW else tg.heading_sp
        self._record(mode, regime)
        return u

    def _estimate(self, s) -> None:
        """Attitude, rates, airspeed and specific force from the sensors."""
        nav = self.nav
        est = self.est
        ok = est.update(nav.t, self.dt, (s.xgyro, s.ygyro, s.zgyro), (s.xacc, s.yacc, s.zacc),
                        (s.xmag, s.ymag, s.zmag), (nav.vn, nav.ve, -nav.climb), armed=self.modes.armed,
                        diff_pressure_pa=s.diff_pressure_hpa * 100.0,
                        static_pressure_pa=s.abs_pressure_hpa * 100.0, temperature_c=s.temperature_c)
        if ok and est.ready:
            nav.roll, nav.pitch, nav.yaw = est.roll, est.pitch, est.yaw
            nav.p, nav.q, nav.r = est.p, est.q_rate, est.r
            nav.airspeed = est.airspeed
            nav.ax, nav.ay, nav.az = s.xacc, s.yacc, s.zacc

    # -- special outputs --------------------------------------------------------
    def _safe(self, mode: FlightMode, regime: Regime) -> list[float]:
        if not self._idle:
            self._reset_loops()
        u = self.controls
        for i in range(8):
            u[i] = SAFE[i]
        self.thrust = self.pusher = 0.0
        self.blend = 0.0
        self._record(mode, regime)
        return u

    def _ground_idle(self, mode: FlightMode, regime: Regime) -> list[float]:
        """Armed on the ground: rotors at idle spin, loops held at rest."""
        if not self._idle:
            self._reset_loops()
        spin = self.cfg.mixer.spin_arm
        u = self.controls
        for ch in MOTORS:
            u[ch] = spin
        u[PUSHER] = u[AILERON] = u[ELEVATOR] = u[RUDDER] = 0.0
        self.mixer.idle(spin)
        self.thrust = spin * spin
        self.pusher = 0.0
        self.blend = 0.0
        self._record(mode, regime)
        return u

    def _reset_loops(self) -> None:
        self._idle = True
        self.att.reset()
        self.climb.reset()
        self.pos.reset()
        self.fw.reset()
        if self.test.active:
            self._abort_test("aborted: disarmed")
        self.att_sp[0] = self.att_sp[1] = self.att_sp[2] = 0.0
        self.sp_base[0] = self.sp_base[1] = self.sp_base[2] = 0.0

    def _on_mode_change(self, old: FlightMode, new: FlightMode) -> None:
        """Hand-overs between loops that a mode change needs."""
        cfg = self.cfg
        if new == FlightMode.CRUISE:
            self._cruise_thrust0 = self.thrust
            if old == FlightMode.TRANSITION:
                # continue the pitch and throttle the transition flew
                fwg = cfg.fixed_wing
                self.fw.reset(pitch_integrator=self.att_sp[1] - fwg.pitch_trim,
                              throttle_integrator=self.pusher - fwg.thr_trim)
            else:  # armed in cruise: start from the trim
                self.fw.reset()
        elif new == FlightMode.TRANSITION and old != FlightMode.TRANSITION:
            self.fw.aspd_pid.reset(integrator=self.pusher - cfg.fixed_wing.thr_trim)
            self.pos.reset()  # its east channel becomes the lateral-speed loop
        elif new in (FlightMode.HOVER, FlightMode.LAND) and old in (
                FlightMode.BACK_TRANSITION, FlightMode.TRANSITION, FlightMode.CRUISE):
            self.pos.reset()
        if new == FlightMode.BACK_TRANSITION and old == FlightMode.TRANSITION:
            self.fw.alt_pid.reset(integrator=self.att_sp[1] - cfg.fixed_wing.pitch_trim)
        if old == FlightMode.CRUISE and new == FlightMode.BACK_TRANSITION:
            # The lift rotors restart from their lowest thrust (the wing still
            # carries the weight) and take it over as the airspeed bleeds off.
            self.climb.reset(integrator=cfg.climb.thrust_min - cfg.climb.hover_thrust)
            self.pos.reset()

    def _record(self, mode: FlightMode, regime: Regime) -> None:
        # Once per step: whole groups by slice, the gains from a per-regime
        # cache (they change only with a parameter write).
        c = self.ctrl
        nav = self.nav
        t = self.test
        u = self.controls
        tg = self.modes.tg
        sp = self.att_sp
        att = self.att
        c[_R_HEAD] = (float(mode), float(regime), self.blend, sp[0], sp[1], sp[2], float(t.test_id))
        c[_R_TEST] = (float(t.axis), float(t.signal), float(t.injection), t.value) if t.active else _R_IDLE_TEST
        c[_R_PID] = att.pid_out
        c[_R_CMD] = att.cmd
        c[_R_OUT] = (self.thrust, u[PUSHER], u[AILERON], u[ELEVATOR], u[RUDDER])
        if regime is Regime.FW:
            airspeed_sp = tg.airspeed_sp
        elif regime is Regime.TRANSITION:
            airspeed_sp = tg.hold_airspeed
        else:
            airspeed_sp = 0.0
        c[_R_NAV] = (nav.roll, nav.pitch, nav.yaw, nav.p, nav.q, nav.r, nav.airspeed, nav.alt, tg.alt_sp,
                   airspeed_sp)
        g = att.gains[regime]
        cached = self._gain_record[regime]
        if cached[0] is not g:
            cached = self._gain_record[regime] = (g, _gain_values(g))
        c[_R_GAINS] = cached[1]
        c[_R_TRUTH] = self.truth
