"""Flight data of an ArduPilot session (``ardupilot/*`` topics of its MCAP
log) as arrays at the firmware's loop rate, for identification and for the
checks of qpsil's model of ArduPilot's controllers.

The JSON link carries, per physics step (``SIM_RATE_HZ``), the state
ArduPilot was given (the JSBSim truth: body rates, attitude quaternion,
airspeed) and the servo frame it answered with. Read here:

* ``t``: the time of the state each frame answers (simulated s);
* ``p``, ``q``, ``r`` (rad/s) and ``roll``, ``pitch`` (rad): that state;
* ``u``: the eight actuator commands the airframe flew over the next step:
  the servo frame through the session's servo map, or, while a physics-side
  test signal ran, the commands the flight process logged with it
  (PWM-derived + injection); ``injection``: that signal (0 elsewhere);
* ``mix_roll``, ``mix_pitch``, ``mix_yaw``, ``mix_thrust``: ArduPilot's mixer
  inputs recovered from the four lift-motor commands, in its own units: each
  command back through its thrust curve (AP_Motors_Thrust_Linearization:
  ``cmd = SPIN_MIN + (SPIN_MAX - SPIN_MIN) r``, ``thrust = e r^2 + (1 - e) r``
  with ``e = Q_M_THST_EXPO``), then projected on the quad X factors (roll
  and pitch +-0.5, AP_MotorsMatrix; the four factor vectors are
  orthogonal, so the split is exact while no motor saturates). This is what
  the airframe's rotors flew: PID output + FF + SystemID's mixer signal;
* ``aileron``, ``elevator`` (-1..1 of travel = ArduPlane's +-45 "degrees"
  of controller output), ``airspeed`` (m/s);
* ``vx``, ``vy``, ``vz``: the velocity over the ground in body axes (m/s,
  forward, right, down), which couples the attitude back into the moments
  (a tilted hover accelerates sideways; the sideslip rolls the wing), and
  ``vx_sq``, ``vy_sq``, ``vz_sq`` their signed squares ``v |v|``.

:func:`loop_rate` keeps one sample per firmware loop (``SCHED_LOOP_RATE``;
the outputs change on every other frame at 600/300 Hz): the samples where
the outputs change, so ``u[k]`` is the output of loop k, applied until loop
k + 1, and ``y[k]`` the state it was computed from.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from kernel import channels

from .errors import QpsilError


class FlightDataError(QpsilError, ValueError):
    """An ArduPilot session log that cannot give the arrays (names the file and why)."""


@dataclass(frozen=True, eq=False)
class FlightData:
    """One session's JSON link as arrays (module doc); ``params``: the
    parameters it flew (read from the vehicle), ``tests``: its flight tests."""

    path: Path
    t: np.ndarray
    p: np.ndarray
    q: np.ndarray
    r: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    airspeed: np.ndarray
    u: np.ndarray
    injection: np.ndarray
    v_body: np.ndarray
    params: Mapping[str, float]
    tests: tuple[Mapping[str, Any], ...]
    meta: Mapping[str, str] = field(default_factory=dict)

    @property
    def dt(self) -> float:
        return float(np.median(np.diff(self.t))) if len(self.t) > 1 else math.nan

    @property
    def mixer(self) -> dict[str, np.ndarray]:
        """ArduPilot's mixer inputs recovered from the motor commands (module doc)."""
        return mixer_inputs(self.u[:, list(channels.MOTORS)], self.params)

    def signal(self, name: str) -> np.ndarray:
        """A named column: p q r roll pitch airspeed injection aileron elevator
        pusher mix_roll mix_pitch mix_yaw mix_thrust."""
        if name in ("p", "q", "r", "roll", "pitch", "airspeed", "injection"):
            return getattr(self, name)
        if name in ("vx", "vy", "vz"):
            return self.v_body[:, "xyz".index(name[1])]
        if name in ("vx_sq", "vy_sq", "vz_sq"):  # signed square: the drag-like law of a sideslip's moment
            v = self.v_body[:, "xyz".index(name[1])]
            return v * np.abs(v)
        if name in channels.NAMES:
            return self.u[:, channels.NAMES.index(name)]
        if name.startswith("mix_"):
            return self.mixer[name[4:]]
        raise FlightDataError(f"{self.path}: no signal {name!r}")

    def window(self, t0: float, t1: float) -> "FlightData":
        """The samples with t0 <= t < t1."""
        k0, k1 = int(np.searchsorted(self.t, t0)), int(np.searchsorted(self.t, t1))
        return self._select(slice(k0, k1))

    def _select(self, sel: slice) -> "FlightData":
        return replace(self, t=self.t[sel], p=self.p[sel], q=self.q[sel], r=self.r[sel], roll=self.roll[sel],
                       pitch=self.pitch[sel], airspeed=self.airspeed[sel], u=self.u[sel],
                       injection=self.injection[sel], v_body=self.v_body[sel])

    def loop_rate(self) -> "FlightData":
        """One sample per firmware loop (module doc)."""
        rate = float(self.params.get("SIM_RATE_HZ", 0) or round(1.0 / self.dt))
        loop = float(self.params.get("SCHED_LOOP_RATE", rate))
        n = int(round(rate / loop)) if loop > 0 else 1
        if n <= 1:
            return self
        changed = np.any(np.diff(self.u, axis=0) != 0, axis=1)  # frame k+1 differs from frame k
        counts = [int(changed[ph::n].sum()) for ph in range(n)]
        phase = (int(np.argmax(counts)) + 1) % n
        return self._select(slice(phase, None, n))


def thrust_of_command(cmd: np.ndarray, params: Mapping[str, float]) -> np.ndarray:
    """ArduPilot's thrust (0..1) for a lift-motor command (0..1), the inverse
    of its thrust curve (module doc)."""
    smin = float(params.get("Q_M_SPIN_MIN", 0.15))
    smax = float(params.get("Q_M_SPIN_MAX", 0.95))
    e = min(1.0, max(0.0, float(params.get("Q_M_THST_EXPO", 0.65))))
    r = (np.asarray(cmd, dtype=float) - smin) / (smax - smin)
    return e * r * r + (1.0 - e) * r


def mixer_inputs(motors: np.ndarray, params: Mapping[str, float]) -> dict[str, np.ndarray]:
    """(N, 4) motor commands in qpsil's channel order -> ArduPilot's roll,
    pitch, yaw and thrust mixer inputs (module doc)."""
    T = thrust_of_command(motors, params)
    roll_s, pitch_s, yaw_s = (np.asarray(s) for s in (channels.ROLL_SIGN, channels.PITCH_SIGN, channels.YAW_SIGN))
    # T_i = thrust + 0.5 s_r roll + 0.5 s_p pitch + 0.5 s_y yaw: project on each (orthogonal) sign vector
    return {"roll": T @ roll_s / 2.0, "pitch": T @ pitch_s / 2.0, "yaw": T @ yaw_s / 2.0, "thrust": T.mean(axis=1)}


def _euler(qw: np.ndarray, qx: np.ndarray, qy: np.ndarray, qz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    roll = np.arctan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    pitch = np.arcsin(np.clip(2.0 * (qw * qy - qz * qx), -1.0, 1.0))
    return roll, pitch


def _to_body(quat: np.ndarray, v_ned: np.ndarray) -> np.ndarray:
    """NED vectors (N, 3) into body axes with the body-to-NED quaternions (N, 4) w x y z."""
    w, x, y, z = quat.T
    # rows of R (body to NED); body = R^T ned
    r = np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                  np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                  np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)
    return np.einsum("nji,nj->ni", r, v_ned)


def read(path: Path | str) -> FlightData:
    """The arrays of an ArduPilot session's log (module doc)."""
    from sil.ardupilot import default_parm
    from sil.ardupilot.parmfile import read_parm
    from sil.ardupilot.servos import ServoMap
    from sil.log.jsonlink import INJECTION_TOPIC, SERVO_TOPIC, STATE_TOPIC
    from sil.log.reader import LogReader

    path = Path(path)
    try:
        reader = LogReader(path)
    except (OSError, ValueError) as exc:
        raise FlightDataError(f"{path}: cannot read the log: {exc}") from None
    meta = reader.metadata().get("session", {})
    if meta.get("autopilot") != "ardupilot":
        raise FlightDataError(f"{path}: not an ArduPilot session (no autopilot = ardupilot in its metadata)")
    try:
        params = {k: float(v) for k, v in json.loads(meta.get("params", "{}")).items()}
        tests = tuple(json.loads(meta.get("ardupilot_tests", "[]")))
        parm = Path(json.loads(meta.get("ardupilot_defaults", "[]"))[0])
    except (ValueError, TypeError, IndexError, AttributeError):
        raise FlightDataError(f"{path}: unreadable params, tests or defaults in the session metadata") from None
    try:
        servo = ServoMap(read_parm(parm), str(parm))
    except (OSError, ValueError):
        servo = ServoMap(read_parm(default_parm()), str(default_parm()))
    states: dict[int, tuple[float, ...]] = {}
    for rec in reader.messages(STATE_TOPIC):
        d = rec.data
        g, q = d["imu"]["gyro"], d["quaternion"]
        v = d["velocity"]
        states[rec.log_time_ns] = (d["timestamp"], g[0], g[1], g[2], q[0], q[1], q[2], q[3], d.get("airspeed", 0.0),
                                   v[0], v[1], v[2])
    frames: dict[int, list[float]] = {}
    for rec in reader.messages(SERVO_TOPIC):
        frames[rec.log_time_ns] = servo.apply(rec.data["pwm"])
    injected: dict[int, tuple[float, list[float]]] = {}
    for rec in reader.messages(INJECTION_TOPIC):
        injected[rec.log_time_ns] = (float(rec.data["value"]), list(rec.data["u"]))
    keys = sorted(set(states) & set(frames))
    if len(keys) < 10:
        raise FlightDataError(f"{path}: no JSON link in the log (ardupilot/state and ardupilot/servo)")
    s = np.array([states[k] for k in keys], dtype=float)
    u = np.array([injected[k][1] if k in injected else frames[k] for k in keys], dtype=float)
    inj = np.array([injected[k][0] if k in injected else 0.0 for k in keys], dtype=float)
    roll, pitch = _euler(s[:, 4], s[:, 5], s[:, 6], s[:, 7])
    v_body = _to_body(s[:, 4:8], s[:, 9:12])
    return FlightData(path, s[:, 0], s[:, 1], s[:, 2], s[:, 3], roll, pitch, s[:, 8], u, inj, v_body, params,
                      tests, dict(meta))


__all__ = ["FlightData", "FlightDataError", "read", "mixer_inputs", "thrust_of_command"]
