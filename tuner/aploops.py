"""Which of ArduPilot's loops flies each mode and axis, the signals its
plant model takes, and the model of that loop around an identified plant:
the one place identification, tuning and validation agree on it.

=========== ================================== ===================================== ========================
mode        ArduPilot's loop                   plant model (rate <- inputs)          also
=========== ================================== ===================================== ========================
quad        AC_AttitudeControl + Q_A_RAT_*     p <- mix_roll, vy|vy| (q <- mix_pitch, vy <- roll (vx <- pitch):
            (:mod:`tuner.apcopter`)            vx|vx|)                               the tilt's drift
transition  RLL2SRV/PTCH2SRV angle loop ->     p <- aileron, mix_roll, roll (q <-
            RLL_RATE_* on the surface and      elevator, mix_pitch, pitch)
            Q_A_RAT_* on the mixer
fw          AP_RollController /                p <- aileron, roll (q <- elevator,
            AP_PitchController                 pitch); also p, vy <- aileron,
                                               rudder, roll (the sideslip)
=========== ================================== ===================================== ========================

Rates in rad/s, attitudes in rad, velocities m/s in body axes, mixer inputs
in ArduPilot's units, surfaces -1..1; every signal a deviation from the
trim before its test (:mod:`qpsil.apidentify`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

from . import apcopter, apfixedwing
from .errors import TunerError

MODES = ("quad", "transition", "fw")
AXES = ("roll", "pitch")


@dataclass(frozen=True)
class AxisSpec:
    """The signals of one mode and axis (module doc)."""

    mode: str
    axis: str
    rate: str
    controls: tuple[str, ...]
    velocity: str | None = None

    @property
    def attitude(self) -> str:
        return self.axis

    @property
    def drift_input(self) -> str | None:
        """The drift's regressor in the rate model: the velocity's signed
        square ``v |v|`` (a sideslip's moment grows as its dynamic pressure;
        measured in hover: it explains 99.8 % of what a linear rate model
        leaves of a 0.2 rad roll step, the velocity alone 96 %)."""
        return f"{self.velocity}_sq" if self.velocity else None

    @property
    def rate_inputs(self) -> tuple[str, ...]:
        """The rate model's inputs: the controls, then the drift regressor
        (hover) or the attitude (forward flight: the wing's stiffness, the
        moment that pulls the attitude back toward trim)."""
        if self.velocity:
            return self.controls + (self.drift_input,)  # type: ignore[operator]
        return self.controls + (self.attitude,)

    @property
    def lateral(self) -> tuple[tuple[str, ...], tuple[str, ...]] | None:
        """Cruise roll's lateral model, where there is one: outputs (roll rate,
        sideslip velocity ``vy``), inputs (aileron, rudder, roll). The wing's
        dihedral rolls the aircraft back as the bank's sideslip builds; a
        roll-rate model without ``vy`` has nothing to hold that with (on the
        shared SITL's held-out flight: closed-loop replay R2 0.993, worst test
        0.989, against 0.942/0.898; the stock step's overshoot 2.42 %
        modelled against 5.62 % before, 3.12 % flown). The rudder is ArduPlane's aileron-to-rudder
        mix (``KFF_RDDRMIX``), which the loop feeds
        (:class:`tuner.apfixedwing.FixedWingLoop`)."""
        if self.mode == "fw" and self.axis == "roll":
            return (self.rate, "vy"), self.controls + ("rudder", self.attitude)
        return None

    @property
    def surface(self) -> str:
        return "aileron" if self.axis == "roll" else "elevator"

    @property
    def mixer(self) -> str:
        return f"mix_{self.axis}"

    @property
    def key(self) -> str:
        return f"{self.mode}/{self.axis}"


def spec(mode: str, axis: str) -> AxisSpec:
    """The signals of ``mode``/``axis`` (TunerError for another)."""
    if mode not in MODES or axis not in AXES:
        raise TunerError(f"no ArduPilot loop for {mode}/{axis} (modes {', '.join(MODES)}, axes {', '.join(AXES)})")
    rate = "p" if axis == "roll" else "q"
    surface, mixer = ("aileron", "mix_roll") if axis == "roll" else ("elevator", "mix_pitch")
    if mode == "quad":
        return AxisSpec(mode, axis, rate, (mixer,), "vy" if axis == "roll" else "vx")
    if mode == "transition":
        return AxisSpec(mode, axis, rate, (surface, mixer))
    return AxisSpec(mode, axis, rate, (surface,))


def build(sp: AxisSpec, rate_model, params: Mapping[str, float], *, drift=None, airspeed: float = 18.0,
          copter: Mapping[str, float] | None = None):
    """ArduPilot's loop of ``sp`` around ``rate_model`` with the vehicle's
    ``params`` (the gains it flies, overridden per run); ``airspeed`` (m/s)
    sets the fixed-wing speed scaler; ``copter``: the multicopter rate gains
    the transition flies (default: the vehicle's)."""
    if sp.mode == "quad":
        return apcopter.CopterLoop(rate_model, apcopter.axis_params(sp.axis, params),
                                   apcopter.CopterConfig.of(params), rate=sp.rate, control=sp.controls[0],
                                   drift=drift)
    base = apfixedwing.axis_params(sp.axis, params)
    if sp.mode == "fw":
        return apfixedwing.FixedWingLoop(rate_model, base, apfixedwing.FixedWingConfig.of(sp.axis, airspeed, params),
                                         rate=sp.rate, control=sp.surface)
    q = {**apcopter.axis_params(sp.axis, params), **dict(copter or {})}
    return apfixedwing.TransitionLoop(rate_model, base, q,
                                      apfixedwing.FixedWingConfig.of(sp.axis, airspeed, params, transition=True),
                                      rate=sp.rate, control=sp.surface, mixer=sp.mixer,
                                      mix_limit=apcopter.CopterConfig.of(params).mix_limit)


__all__ = ["AxisSpec", "spec", "build", "MODES", "AXES"]
