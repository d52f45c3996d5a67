"""Repeated validation steps, judged on their mean.

In turbulence one step says more about the air than about the gains: in
light MIL-F-8785C turbulence the attitude of the bundled quadplane wanders
4-17 mrad from its setpoint in steady flight (measured before the steps of
a validation flight), against a 2 % settling band of 4 mrad on a 0.2 rad
step. Validation then flies each step :data:`REPEATS_IN_GUSTS` times (each
after the same steady flight) and judges the mean response, as
identification scores the mean of its repeated held-out doublets: the
gusts' variance divided by about the number of repeats, the response the
gains give kept.
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Sequence

import numpy as np

from autopilot.attitude import OUT_LIMIT

from .comparison import FlownStep, ValidationError, judged

#: Repeats of each validation step in turbulence (one in calm air).
REPEATS_IN_GUSTS = 3


def repeats_for(turbulence: str) -> int:
    """How many times validation flies each step in ``turbulence``."""
    return 1 if turbulence == "none" else REPEATS_IN_GUSTS


def averaged(steps: Sequence[FlownStep]) -> list[FlownStep]:
    """One step per mode/axis, in first-flown order: a step flown once as
    it is; repeats as their mean response (``y``, setpoint and command
    sample by sample over the shortest), metrics of the mean, ``repeats``
    the count. ValidationError if repeats flew different gains."""
    from tuner.cost import StepTest
    from tuner.stepmetrics import step_metrics

    groups: dict[str, list[FlownStep]] = {}
    for s in steps:
        groups.setdefault(s.label, []).append(s)
    out = []
    for label, group in groups.items():
        first = group[0]
        if len(group) == 1:
            out.append(first)
            continue
        if any(s.gains != first.gains for s in group):
            raise ValidationError(f"the repeated {label} steps flew different gains: "
                                  f"{', '.join(str(s.gains) for s in group)}")
        n = min(len(s.y) for s in group)
        y = np.mean([s.y[:n] for s in group], axis=0)
        u = np.mean([s.u[:n] for s in group], axis=0)
        sp = np.mean([s.setpoint[:n] for s in group], axis=0)
        sat = np.any([np.abs(s.u[:n]) >= OUT_LIMIT - 1e-9 for s in group], axis=0)
        amplitude = float(np.mean([s.amplitude for s in group]))
        t = first.t[:n]
        m = judged(step_metrics(t, y, amplitude, u=u, saturated=sat, tail=StepTest().tail).as_dict())
        out.append(FlownStep(first.mode, first.axis, first.test_id, first.t_onset, amplitude, first.reference,
                             float(np.mean([s.initial_error for s in group])), t, y, sp, u, first.gains,
                             MappingProxyType(m), all(s.complete for s in group),
                             float(np.mean([s.trim_cmd for s in group])), len(group)))
    return out
