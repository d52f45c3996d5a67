"""What ``qpsil autotune --autopilot ardupilot`` flies to identify
ArduPilot's plant: two collection flights (training, and a held-out one
with other signals and another seed), their scenarios and the planner of
their test signals (:class:`Planner`, the session's
:class:`sil.ardupilot.flighttests.Planner`).

Per regime and axis (the paper's Table 2 amplitudes where they map):

========== ======================================== ===========================================
regime     training flight                          held-out flight
========== ======================================== ===========================================
quad       SystemID chirp on the mixer (SID_AXIS     a mixer doublet on the physics side, 1.5x
           MIX_ROLL/MIX_PITCH), SID_MAGNITUDE =      the chirp's amplitude, 0.3 s pulses; a
           Table 2's amplitude x the mixer scale     stick doublet of 0.15 rad, 2 s pulses
           (qpsil's unit command is 0.45 of
           ArduPilot's: tuner.profiles); a stick
           doublet of 0.2 rad, 3 s pulses
transition the paper's sweep on the surface and      a surface doublet on the physics side; a
(held)     one on the lift motors' mixer (physics    stick doublet of 0.15 rad
           side); a stick doublet of 0.2 rad
fw         the paper's sweep on the surface          a surface doublet; a stick doublet of
           (physics side); a stick doublet, 0.2 rad  0.15 rad
========== ======================================== ===========================================

Why each: the chirps and sweeps carry the rate dynamics up to the rate
loop's crossover; ArduPilot's SystemID holds its start frequency for two
cycles before it sweeps, so the hover chirp runs 0.5..8 Hz (the paper's
0.3..12 rad/s would hold 0.05 Hz for 42 s and stop below the rate loop's
band); the physics-side sweeps run 1..40 rad/s. The stick doublet is the
large, slow excitation a 0.2 rad step is: in hover a tilt held for seconds
builds metres per second of sideslip, whose rolling moment no
small-amplitude chirp shows (measured: the stock 0.2 rad roll step sags by
0.015 rad in 3 s, and a model from the chirps alone misses it).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from kernel.errors import ConfigError
from kernel.telemetry import Axis, Regime
from kernel.testpoints import FORWARD_TEST_HEIGHT_M, TRANSITION_HOLD_MPS
from sil.scenario import Step, toml_step
from sysid.signals import TABLE2_AMPLITUDE, Doublet, Sweep

MODES = ("quad", "transition", "fw")
AXES = ("roll", "pitch")
#: SystemID's chirp in hover (SID_*): band, fades.
SID_F_START_HZ, SID_F_STOP_HZ = 0.5, 8.0
SID_T_FADE_IN, SID_T_FADE_OUT = 2.0, 1.0
#: Physics-side sweeps (rad/s) and fades (s).
SWEEP_OMEGA = (1.0, 40.0)
SWEEP_FADE_S = 1.0
STICK_DOUBLET = {"train": (0.2, 8.0), "held_out": (0.15, 6.0)}  # rad, test window s (1 s lead-in, 1 s settle)
PULSE_S = 0.3  # physics-side doublets' pulses
PULSE_WINDOW_S = 3.0
SETTLE_S = 2.0
FW_SETTLE_S = 5.0  # CRUISE between forward-flight tests (it recovers height and airspeed)
CRUISE_SETTLE_S = 15.0
_REGIME = {"quad": Regime.QUAD, "transition": Regime.TRANSITION, "fw": Regime.FW}
_AXIS = {"roll": Axis.ROLL, "pitch": Axis.PITCH}


def mixer_scale(params: Mapping[str, float] | None = None) -> float:
    """ArduPilot mixer units per unit of qpsil's quad command (roll and pitch
    share it): tuner.profiles.quad_mixer_scale with the vehicle's thrust
    curve (the shipped parameter file's by default)."""
    from sil.ardupilot import default_parm
    from sil.ardupilot.parmfile import read_parm
    from tuner.profiles import quad_mixer_scale

    p = dict(read_parm(default_parm()))
    p.update(params or {})
    return quad_mixer_scale("Q_MIX_RLL", p)[0]


@dataclass(frozen=True)
class CollectOptions:
    """The collection flights: modes, axes, the training sweeps' record time
    (s), the held transition's airspeed (m/s), the seed (the held-out flight
    flies seed + 1)."""

    modes: tuple[str, ...] = MODES
    axes: tuple[str, ...] = AXES
    sweep_s: float = 15.0
    hold_airspeed_mps: float = TRANSITION_HOLD_MPS
    seed: int = 0

    def __post_init__(self) -> None:
        for name, allowed in (("modes", MODES), ("axes", AXES)):
            v = tuple(dict.fromkeys(getattr(self, name)))
            bad = [x for x in v if x not in allowed]
            if bad or not v:
                raise ConfigError(f"--{name}: {bad[0] if bad else 'nothing'!r} is not one of {', '.join(allowed)}")
            object.__setattr__(self, name, tuple(x for x in allowed if x in v))
        if not 5.0 <= self.sweep_s <= 120.0:
            raise ConfigError(f"--sweep-s must be 5..120 s with --autopilot ardupilot, got {self.sweep_s!r}")


@dataclass
class Planner:
    """The test signals of one collection scenario, by step index (the
    session's planner: :class:`sil.ardupilot.flighttests.Planner`)."""

    specs: dict[int, dict[str, Any]] = field(default_factory=dict)

    def waveform(self, index: int, step: Step, regime: str, rate_hz: float) -> tuple[np.ndarray, str] | None:
        spec = self.specs.get(index)
        if spec is None or "target" not in spec:
            return None
        n = int(round(float(spec["window_s"]) * rate_hz))
        t = np.arange(n) / rate_hz
        if spec["signal"] == "sweep":
            sig: Any = Sweep(spec["amplitude"], duration_s=spec["window_s"], omega_min=SWEEP_OMEGA[0],
                             omega_max=SWEEP_OMEGA[1], fade_in_s=SWEEP_FADE_S, fade_out_s=SWEEP_FADE_S)
        else:
            sig = Doublet(spec["amplitude"], half_period_s=PULSE_S, delay_s=0.0,
                          settle_s=spec["window_s"] - 2 * PULSE_S)
        return sig.values(t), str(spec["target"])

    def systemid(self, index: int, step: Step) -> Mapping[str, float]:
        spec = self.specs.get(index, {})
        return dict(spec.get("sid", {}))


class ScenarioPlanner:
    """The planner of any scenario ``qpsil run --autopilot ardupilot`` flies:
    a physics-side sweep is the paper's (Eq. 17-20, 0.3..12 rad/s, T_rec the
    test's window less the 1 s lead-in and a 1 s tail), a doublet two pulses
    of :data:`sysid.signals.DEFAULT_DOUBLET_HALF_S`; on the surface in forward
    flight, on the mixer in hover; SystemID keeps the scenario's SID_*."""

    def waveform(self, index: int, step: Step, regime: str, rate_hz: float) -> tuple[np.ndarray, str] | None:
        from sysid.signals import DEFAULT_DOUBLET_HALF_S, OMEGA_MAX, OMEGA_MIN

        window = float(step.duration_s or 20.0) - 2.0
        if window <= 2 * DEFAULT_DOUBLET_HALF_S:
            return None
        t = np.arange(int(round(window * rate_hz))) / rate_hz
        amp = float(step.amplitude or 0.0)
        if step.signal == "sweep":
            sig: Any = Sweep(amp, duration_s=window, omega_min=OMEGA_MIN, omega_max=OMEGA_MAX)
        else:
            sig = Doublet(amp, half_period_s=DEFAULT_DOUBLET_HALF_S, delay_s=0.0,
                          settle_s=window - 2 * DEFAULT_DOUBLET_HALF_S)
        return sig.values(t), ("mixer" if regime == "quad" else "surface")

    def systemid(self, index: int, step: Step) -> Mapping[str, float]:
        return {}


def plan(opts: CollectOptions, *, held_out: bool = False) -> tuple[str, Planner]:
    """The scenario TOML of a collection flight and its planner (module doc)."""
    scale = mixer_scale()
    planner = Planner()
    body: list[str] = []
    role = "held_out" if held_out else "train"

    def add(action: str, spec: dict[str, Any] | None = None, **keys: Any) -> None:
        if spec is not None:
            planner.specs[len(body)] = spec
        body.append(toml_step(action, **keys))

    def tests(mode: str, hold: str) -> None:
        for axis in opts.axes:
            a2 = TABLE2_AMPLITUDE[(_REGIME[mode], _AXIS[axis])]
            if not held_out:
                if mode == "quad":
                    mag = round(a2 * scale, 4)
                    add("test", {"signal": "sweep", "sid": {"SID_F_START_HZ": SID_F_START_HZ,
                                                            "SID_F_STOP_HZ": SID_F_STOP_HZ,
                                                            "SID_T_FADE_IN": SID_T_FADE_IN,
                                                            "SID_T_FADE_OUT": SID_T_FADE_OUT}},
                        axis=axis, signal="sweep", injection="output", amplitude=mag, duration_s=float(opts.sweep_s))
                else:
                    targets = ("surface", "mixer") if mode == "transition" else ("surface",)
                    for target in targets:
                        amp = a2 if target == "surface" else round(TABLE2_AMPLITUDE[(Regime.QUAD, _AXIS[axis])]
                                                                   * scale, 4)
                        add("test", {"signal": "sweep", "target": target, "amplitude": amp,
                                     "window_s": float(opts.sweep_s)},
                            axis=axis, signal="sweep", injection="output", amplitude=amp,
                            duration_s=float(opts.sweep_s) + 2.0)
                        add(hold, duration_s=FW_SETTLE_S if mode == "fw" else SETTLE_S)
            else:
                target = "mixer" if mode == "quad" else "surface"
                amp = round(1.5 * TABLE2_AMPLITUDE[(Regime.QUAD, _AXIS[axis])] * scale, 4) if mode == "quad" \
                    else round(0.5 * a2, 4)
                add("test", {"signal": "doublet", "target": target, "amplitude": amp, "window_s": PULSE_WINDOW_S},
                    axis=axis, signal="doublet", injection="output", amplitude=amp, duration_s=PULSE_WINDOW_S + 2.0)
                add(hold, duration_s=FW_SETTLE_S if mode == "fw" else SETTLE_S)
            if mode == "quad" and not held_out:
                add(hold, duration_s=SETTLE_S)
            amp, window = STICK_DOUBLET[role]
            add("test", None, axis=axis, signal="doublet", injection="setpoint", amplitude=amp, duration_s=window)
            add(hold, duration_s=FW_SETTLE_S if mode == "fw" else SETTLE_S)

    name = "ap-collect-heldout" if held_out else "ap-collect"
    head = ('[scenario]\n'
            f'name = "{name}"\n'
            f'description = "qpsil autotune --autopilot ardupilot: {"held-out" if held_out else "training"} '
            f'collection on {", ".join(opts.axes)} in {", ".join(opts.modes)}"\n'
            f'seed = {opts.seed + (1 if held_out else 0)}\n\n')
    add("arm")
    add("takeoff", height_m=10.0)
    add("hover", duration_s=3.0)
    if "quad" in opts.modes:
        tests("quad", "hover")
    if "transition" in opts.modes or "fw" in opts.modes:
        add("climb", height_m=FORWARD_TEST_HEIGHT_M)
        if "transition" in opts.modes:
            add("transition", hold_airspeed_mps=float(opts.hold_airspeed_mps))
            add("cruise", duration_s=3.0)
            tests("transition", "cruise")
        if "fw" in opts.modes:
            add("transition")
            add("cruise", duration_s=CRUISE_SETTLE_S)
            tests("fw", "cruise")
        add("back_transition")
    add("land")
    return head + "".join(body), planner


__all__ = ["CollectOptions", "Planner", "ScenarioPlanner", "plan", "mixer_scale", "MODES", "AXES"]
