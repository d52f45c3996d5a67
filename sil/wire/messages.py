"""What crosses the SIL link, as typed values: one frozen dataclass per
message, each encoding itself to and decoding itself from pymavlink.

Flight -> autopilot, one datagram per control step, both stamped with the
simulation time ``time_usec`` (t = 0 at the initial condition):

* :class:`SensorSample` <-> ``HIL_SENSOR``: what the IMU, magnetometer,
  barometer and pitot read (built by :mod:`sil.sensors`: a small
  autopilot's errors, or the truth with ``--sensors ideal``); qpsil's
  autopilot estimates its attitude and rates from it.
* :class:`StateSample` <-> ``HIL_STATE_QUATERNION``: the truth state: the
  autopilot's position and velocity (a GPS/INS stand-in), its attitude with
  ``AHRS_SRC`` 0, and the truth it logs beside its estimate; decoding also
  derives what a controller wants: Euler angles from the quaternion and an
  NED position relative to a :class:`Home`.

Autopilot -> flight, answering each state:

* :class:`ActuatorCommand` <-> ``HIL_ACTUATOR_CONTROLS``: ``time_usec``
  echoing the state answered, eight channels per :mod:`kernel.channels`, the
  armed flag and the lockstep flag. Decoding checks every channel and
  reports a :class:`ChannelFault` per channel, so the flight can hold the
  last good value of a bad channel and count it.

Units on the wire are MAVLink's (degE7, mm, cm/s, mG); the dataclasses are
SI (deg for latitude/longitude, m, m/s, m/s^2, rad, rad/s). Integer wire
fields saturate at their type's range instead of failing (a 40 g spike is
sent as 32.767 g); a NaN or infinite value cannot be represented in an
integer field and makes ``encode`` raise ``ValueError`` naming the field.

Round trip: ``X.decode(x.encode())`` equals ``x`` up to the wire's
quantisation (float32, 1e-7 deg, 1 mm, 1 cm/s, 1 mG), and exactly for a value
that was itself decoded. The hot path of the flight process packs the same
field tuples (:func:`state_fields`, :meth:`SensorSample.fields`) straight
into frames with :meth:`sil.wire.link.Link.pack_fields`.

An autopilot's side of one step::

    link.fast_decode(HIL_STATE)              # optional: about 4x faster decode
    for msg in link.recv(timeout=1.0):
        if msg.get_msgId() == HIL_STATE.id:
            s = StateSample.decode(msg)       # s.roll, s.q, -s.down_m, s.airspeed_mps ...
            u = control_law(s)                # 8 channels, kernel.channels order and ranges
            cmd = ActuatorCommand(s.time_usec, u, armed=True, lockstep=True)
            link.send(cmd.encode(), to=flight)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Sequence

from kernel.channels import LOWER, N_CHANNELS, UPPER
from kernel.dialect import Message, mavlink
from kernel.state import GRAVITY_MPS2, HOME, Home, VehicleState, quaternion_to_euler

HIL_STATE = mavlink.MAVLink_hil_state_quaternion_message
HIL_SENSOR = mavlink.MAVLink_hil_sensor_message
HIL_ACTUATORS = mavlink.MAVLink_hil_actuator_controls_message

ARMED_FLAG = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
"""``HIL_ACTUATOR_CONTROLS.mode`` bit: the autopilot is armed."""
LOCKSTEP_FLAG = mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
"""``HIL_ACTUATOR_CONTROLS.flags`` bit: the autopilot runs in lockstep."""

SENSOR_FIELDS_ALL = 0x1FFF
"""``HIL_SENSOR.fields_updated`` with every field fresh: accel, gyro, mag
(bits 0-8), absolute and differential pressure, pressure altitude,
temperature (bits 9-12)."""

_MG_PER_MPS2 = 1000.0 / GRAVITY_MPS2
_INT16 = (-32768, 32767)
_UINT16 = (0, 65535)
_INT32 = (-(2**31), 2**31 - 1)


def _sat(name: str, value: float, scale: float, limits: tuple[int, int]) -> int:
    """``round(value * scale)`` saturated to ``limits`` (the wire type)."""
    try:
        n = round(value * scale)
    except (ValueError, OverflowError):
        raise ValueError(f"{name} = {value!r} cannot be sent") from None
    lo, hi = limits
    return lo if n < lo else (hi if n > hi else n)


# -- state ---------------------------------------------------------------


def _state_args(time_usec: int, qw: float, qx: float, qy: float, qz: float, p: float,
                q: float, r: float, lat_deg: float, lon_deg: float, alt_msl_m: float,
                vn: float, ve: float, vd: float, ias_mps: float, airspeed_mps: float,
                ax: float, ay: float, az: float) -> tuple:
    """SI values to ``HIL_STATE_QUATERNION`` constructor arguments."""
    # Fast path (every control step): all conversions at once, one range
    # check; the per-field path below only runs to saturate or to name the
    # field that cannot be sent.
    k = _MG_PER_MPS2
    try:
        ints = (round(lat_deg * 1e7), round(lon_deg * 1e7), round(alt_msl_m * 1000.0),
                round(vn * 100.0), round(ve * 100.0), round(vd * 100.0),
                round(ias_mps * 100.0), round(airspeed_mps * 100.0),
                round(ax * k), round(ay * k), round(az * k))
    except (ValueError, OverflowError):
        ints = None
    # The sum of the float fields is finite exactly when each one is (bar an
    # overflow no flyable state comes near).
    if ints is not None and math.isfinite(qw + qx + qy + qz + p + q + r):
        lat, lon, alt, ivn, ive, ivd, ias, tas, iax, iay, iaz = ints
        if (-32768 <= ivn <= 32767 and -32768 <= ive <= 32767 and -32768 <= ivd <= 32767
                and 0 <= ias <= 65535 and 0 <= tas <= 65535 and -32768 <= iax <= 32767
                and -32768 <= iay <= 32767 and -32768 <= iaz <= 32767
                and -(2**31) <= alt < 2**31 and -(2**31) <= lat < 2**31 and -(2**31) <= lon < 2**31):
            return (time_usec, (qw, qx, qy, qz), p, q, r, lat, lon, alt, ivn, ive, ivd, ias, tas,
                    iax, iay, iaz)
    for name, v in (("qw", qw), ("qx", qx), ("qy", qy), ("qz", qz), ("p", p), ("q", q), ("r", r)):
        if not math.isfinite(v):
            raise ValueError(f"{name} = {v!r} cannot be sent")
    return (
        time_usec,
        (qw, qx, qy, qz),
        p, q, r,
        _sat("lat_deg", lat_deg, 1e7, _INT32),
        _sat("lon_deg", lon_deg, 1e7, _INT32),
        _sat("alt_msl_m", alt_msl_m, 1000.0, _INT32),
        _sat("vn", vn, 100.0, _INT16),
        _sat("ve", ve, 100.0, _INT16),
        _sat("vd", vd, 100.0, _INT16),
        _sat("ias_mps", ias_mps, 100.0, _UINT16),
        _sat("airspeed_mps", airspeed_mps, 100.0, _UINT16),
        _sat("ax", ax, k, _INT16),
        _sat("ay", ay, k, _INT16),
        _sat("az", az, k, _INT16),
    )


def state_fields(s: VehicleState, time_usec: int) -> tuple:
    """``HIL_STATE_QUATERNION`` constructor arguments for a truth state
    (the flight's per-step path; equal to
    ``StateSample.from_vehicle_state(s, time_usec).fields()``)."""
    return _state_args(time_usec, s.qw, s.qx, s.qy, s.qz, s.p, s.q, s.r, s.lat_deg,
                       s.lon_deg, s.alt_msl_m, s.vn, s.ve, s.vd, s.ias_mps, s.airspeed_mps,
                       s.ax, s.ay, s.az)


@dataclass(frozen=True, slots=True)
class StateSample:
    """The truth state as the autopilot receives it (``HIL_STATE_QUATERNION``).

    Wire fields: ``time_usec`` (us of simulation time), quaternion ``qw..qz``
    (body to NED), body rates ``p, q, r`` (rad/s), ``lat_deg, lon_deg``
    (deg), ``alt_msl_m`` (m), NED velocity ``vn, ve, vd`` (m/s), indicated
    and true airspeed ``ias_mps, airspeed_mps`` (m/s), specific force in body
    axes ``ax, ay, az`` (m/s^2; about (0, 0, -9.81) at rest).

    Derived on decode (and by :meth:`from_values`): ``time_s``; ``roll,
    pitch, yaw`` (rad, ZYX Euler of the quaternion); ``north_m, east_m,
    down_m``, the flat-earth offset from ``home`` (height above home is
    ``-down_m``).
    """

    time_usec: int
    qw: float
    qx: float
    qy: float
    qz: float
    p: float
    q: float
    r: float
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    vn: float
    ve: float
    vd: float
    ias_mps: float
    airspeed_mps: float
    ax: float
    ay: float
    az: float
    home: Home = HOME
    time_s: float = field(init=False)
    roll: float = field(init=False)
    pitch: float = field(init=False)
    yaw: float = field(init=False)
    north_m: float = field(init=False)
    east_m: float = field(init=False)
    down_m: float = field(init=False)

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "time_s", self.time_usec * 1e-6)
        roll, pitch, yaw = quaternion_to_euler(self.qw, self.qx, self.qy, self.qz)
        put(self, "roll", roll)
        put(self, "pitch", pitch)
        put(self, "yaw", yaw)
        n, e, d = self.home.ned(self.lat_deg, self.lon_deg, self.alt_msl_m)
        put(self, "north_m", n)
        put(self, "east_m", e)
        put(self, "down_m", d)

    @classmethod
    def from_vehicle_state(cls, s: VehicleState, time_usec: int, home: Home = HOME) -> "StateSample":
        """The sample for a truth state, before wire quantisation."""
        return cls(time_usec, s.qw, s.qx, s.qy, s.qz, s.p, s.q, s.r, s.lat_deg, s.lon_deg,
                   s.alt_msl_m, s.vn, s.ve, s.vd, s.ias_mps, s.airspeed_mps, s.ax, s.ay, s.az,
                   home)

    def fields(self) -> tuple:
        """``HIL_STATE_QUATERNION`` constructor arguments."""
        return _state_args(self.time_usec, self.qw, self.qx, self.qy, self.qz, self.p, self.q,
                           self.r, self.lat_deg, self.lon_deg, self.alt_msl_m, self.vn,
                           self.ve, self.vd, self.ias_mps, self.airspeed_mps, self.ax,
                           self.ay, self.az)

    def encode(self) -> Message:
        """The ``HIL_STATE_QUATERNION`` message (ValueError on NaN/inf)."""
        return HIL_STATE(*self.fields())

    @classmethod
    def decode(cls, msg: Message, home: Home = HOME) -> "StateSample":
        """From a ``HIL_STATE_QUATERNION``; position relative to ``home``."""
        qw, qx, qy, qz = msg.attitude_quaternion
        g = 1.0 / _MG_PER_MPS2
        return cls(
            msg.time_usec, qw, qx, qy, qz, msg.rollspeed, msg.pitchspeed, msg.yawspeed,
            msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3,
            msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01,
            msg.ind_airspeed * 0.01, msg.true_airspeed * 0.01,
            msg.xacc * g, msg.yacc * g, msg.zacc * g,
            home,
        )


# -- sensors ---------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class SensorSample:
    """One ``HIL_SENSOR`` reading (see :mod:`sil.sensors` for the model).

    ``xacc..zacc`` specific force in body axes, m/s^2; ``xgyro..zgyro`` body
    rates, rad/s; ``xmag..zmag`` magnetic field in body axes, gauss;
    ``abs_pressure_hpa`` static pressure, hPa; ``diff_pressure_hpa`` pitot
    minus static, hPa; ``pressure_alt_m`` ISA altitude of the static
    pressure, m; ``temperature_c`` degC; ``fields_updated`` bitmask of the
    fields that are fresh; ``sensor_id`` the IMU instance.
    """

    time_usec: int
    xacc: float
    yacc: float
    zacc: float
    xgyro: float
    ygyro: float
    zgyro: float
    xmag: float
    ymag: float
    zmag: float
    abs_pressure_hpa: float
    diff_pressure_hpa: float
    pressure_alt_m: float
    temperature_c: float
    fields_updated: int = SENSOR_FIELDS_ALL
    sensor_id: int = 0

    def fields(self) -> tuple:
        """``HIL_SENSOR`` constructor arguments (the same order as the fields)."""
        return (self.time_usec, self.xacc, self.yacc, self.zacc, self.xgyro, self.ygyro,
                self.zgyro, self.xmag, self.ymag, self.zmag, self.abs_pressure_hpa,
                self.diff_pressure_hpa, self.pressure_alt_m, self.temperature_c,
                self.fields_updated, self.sensor_id)

    def encode(self) -> Message:
        """The ``HIL_SENSOR`` message."""
        return HIL_SENSOR(*self.fields())

    @classmethod
    def decode(cls, msg: Message) -> "SensorSample":
        """From a ``HIL_SENSOR``."""
        return cls(msg.time_usec, msg.xacc, msg.yacc, msg.zacc, msg.xgyro, msg.ygyro,
                   msg.zgyro, msg.xmag, msg.ymag, msg.zmag, msg.abs_pressure,
                   msg.diff_pressure, msg.pressure_alt, msg.temperature,
                   msg.fields_updated, msg.id)


# -- actuators -------------------------------------------------------------


class ChannelFault(IntEnum):
    """Verdict on one received actuator channel."""

    OK = 0
    NAN = 1
    INF = 2
    RANGE = 3  # finite but outside kernel.channels LOWER..UPPER


def channel_fault(channel: int, value: float) -> ChannelFault:
    """Check one channel value against :mod:`kernel.channels` (bounds inclusive)."""
    if LOWER[channel] <= value <= UPPER[channel]:
        return ChannelFault.OK
    if value != value:
        return ChannelFault.NAN
    if value in (math.inf, -math.inf):
        return ChannelFault.INF
    return ChannelFault.RANGE


_ALL_OK = (ChannelFault.OK,) * N_CHANNELS
_PAD = (0.0,) * (16 - N_CHANNELS)


@dataclass(frozen=True, slots=True)
class ActuatorCommand:
    """What the autopilot commands for one control period
    (``HIL_ACTUATOR_CONTROLS``).

    ``time_usec`` echoes the ``time_usec`` of the state it answers (the
    flight matches replies by it); ``controls`` holds the eight channels of
    :mod:`kernel.channels` (lift motors and pusher 0..1, surfaces -1..1); the
    wire's channels 8..15 are sent as 0 and ignored on receipt. ``armed`` is
    ``mode & MAV_MODE_FLAG_SAFETY_ARMED`` (a disarmed vehicle's motors do not
    turn whatever the channels say, as with PX4's simulators); ``lockstep``
    is ``flags & HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP``.

    ``faults`` is derived: one :class:`ChannelFault` per channel; a command
    with any fault is still carried as received so the receiver can decide
    (the flight holds the last good value of each faulty channel).
    """

    time_usec: int
    controls: tuple[float, ...]
    armed: bool = False
    lockstep: bool = False
    faults: tuple[ChannelFault, ...] = field(init=False, compare=False)

    def __post_init__(self) -> None:
        u = self.controls
        if len(u) != N_CHANNELS:
            raise ValueError(f"ActuatorCommand: {len(u)} channels, expected {N_CHANNELS}")
        if type(u) is not tuple:
            object.__setattr__(self, "controls", u := tuple(u))
        ok = True
        for ch in range(N_CHANNELS):
            if not LOWER[ch] <= u[ch] <= UPPER[ch]:  # NaN fails this too
                ok = False
                break
        faults = _ALL_OK if ok else tuple(channel_fault(ch, u[ch]) for ch in range(N_CHANNELS))
        object.__setattr__(self, "faults", faults)

    @property
    def valid(self) -> bool:
        """True if every channel is finite and in range."""
        return self.faults is _ALL_OK or all(f is ChannelFault.OK for f in self.faults)

    def merged(self, held: Sequence[float]) -> tuple[float, ...]:
        """The controls with every faulty channel replaced by ``held``'s."""
        if self.faults is _ALL_OK:
            return self.controls
        return tuple(held[ch] if f else self.controls[ch] for ch, f in enumerate(self.faults))

    def fields(self) -> tuple:
        """``HIL_ACTUATOR_CONTROLS`` constructor arguments."""
        return (self.time_usec, self.controls + _PAD, ARMED_FLAG if self.armed else 0,
                LOCKSTEP_FLAG if self.lockstep else 0)

    def encode(self) -> Message:
        """The ``HIL_ACTUATOR_CONTROLS`` message."""
        return HIL_ACTUATORS(*self.fields())

    @classmethod
    def decode(cls, msg: Message) -> "ActuatorCommand":
        """From a ``HIL_ACTUATOR_CONTROLS``; check :attr:`faults`."""
        return cls(msg.time_usec, tuple(msg.controls[:N_CHANNELS]),
                   bool(msg.mode & ARMED_FLAG), bool(msg.flags & LOCKSTEP_FLAG))


__all__ = [
    "ARMED_FLAG", "LOCKSTEP_FLAG", "SENSOR_FIELDS_ALL", "HOME", "Home", "StateSample",
    "SensorSample", "ActuatorCommand", "ChannelFault", "channel_fault", "state_fields",
]
