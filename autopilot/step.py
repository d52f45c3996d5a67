"""One control step of the autopilot process, without I/O.

:func:`control_step` is what :class:`autopilot.process.AutopilotProcess`
runs on every state it answers, and what the batch SIL
(:mod:`qpsil.batchsil`) runs per step without sockets: the estimator and
the control law on the decoded state and sensor reading, then the mission
at the autopilot's time, giving the reply's fields.
"""

from __future__ import annotations

from kernel.channels import N_CHANNELS
from sil.wire.messages import ARMED_FLAG, LOCKSTEP_FLAG, SensorSample, StateSample

from .control import Autopilot
from .mission import MissionRunner

_PAD = (0.0,) * (16 - N_CHANNELS)


def control_step(ap: Autopilot, runner: MissionRunner, state: StateSample, sample: SensorSample | None = None,
                 lockstep: bool = True) -> tuple:
    """The control law on ``state`` and the step's ``HIL_SENSOR`` ``sample``
    (None: none arrived with this state; the estimator, with AHRS_SRC = 1,
    then coasts on the truth's attitude as :meth:`Autopilot.step` says),
    then the mission at its time: the ``HIL_ACTUATOR_CONTROLS`` constructor
    arguments of the reply (its ``time_usec`` echoing the state's, the armed
    and lockstep flags)."""
    u = ap.step(state, sample)
    runner.step(ap.nav.t)
    return (state.time_usec, (u[0], u[1], u[2], u[3], u[4], u[5], u[6], u[7]) + _PAD,
            ARMED_FLAG if ap.modes.armed else 0, LOCKSTEP_FLAG if lockstep else 0)


__all__ = ["control_step"]
