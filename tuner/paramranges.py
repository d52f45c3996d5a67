"""Documented ranges of the parameters a profile writes, and the check every
push makes before anything is written.

ArduPilot's ranges are the ``@Range`` of each parameter in its source
(AC_AttitudeControl_Multi.cpp, AC_PID.cpp, AP_RollController.cpp,
AP_PitchController.cpp), as extracted in
/work/shared/reference/ardupilot/attitude-param-ranges.md. Ground stations
warn outside them; a tuning tool that writes there silently is writing
values nobody has flown. :func:`limit` refuses them, or with ``clamp``
moves each to the nearest end of its range and says so.

A derivative gain of exactly 0 is accepted below a range that starts above
0 (``RLL_RATE_D`` 0.001..0.03): 0 switches the term off in AC_PID, and the
cascade conversion sets D to 0 on purpose (the gains' derivative is on the
measured angle, which the rate loop's P carries).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping

from .errors import TunerError


class RangeError(TunerError, ValueError):
    """Values outside their documented ranges (names each and the range)."""


@dataclass(frozen=True)
class ParamRange:
    """A documented range, inclusive; ``zero_off``: 0 switches the term off."""

    lo: float
    hi: float
    zero_off: bool = False

    def contains(self, value: float) -> bool:
        return self.lo <= value <= self.hi or (self.zero_off and value == 0.0)

    def clamp(self, value: float) -> float:
        return min(self.hi, max(self.lo, value))

    def __str__(self) -> str:
        return f"{self.lo:g}..{self.hi:g}"


def _rate_pid(prefix: str, p: tuple[float, float], i: tuple[float, float], d: tuple[float, float],
              ff: tuple[float, float]) -> dict[str, ParamRange]:
    return {f"{prefix}_P": ParamRange(*p), f"{prefix}_I": ParamRange(*i),
            f"{prefix}_D": ParamRange(*d, zero_off=True), f"{prefix}_FF": ParamRange(*ff)}


#: ArduPlane's attitude rate loops (attitude-param-ranges.md, ArduPilot master 2026-12).
ARDUPILOT_RANGES: Mapping[str, ParamRange] = MappingProxyType({
    **_rate_pid("Q_A_RAT_RLL", (0.01, 0.5), (0.01, 2.0), (0.0, 0.05), (0.0, 0.5)),
    **_rate_pid("Q_A_RAT_PIT", (0.01, 0.5), (0.01, 2.0), (0.0, 0.05), (0.0, 0.5)),
    **_rate_pid("Q_A_RAT_YAW", (0.10, 2.50), (0.010, 1.0), (0.0, 0.02), (0.0, 0.5)),
    **_rate_pid("RLL_RATE", (0.08, 0.35), (0.01, 0.6), (0.001, 0.03), (0.0, 3.0)),
    **_rate_pid("PTCH_RATE", (0.08, 0.35), (0.01, 0.6), (0.001, 0.03), (0.0, 3.0)),
    "Q_A_ANG_RLL_P": ParamRange(3.0, 12.0),
    "Q_A_ANG_PIT_P": ParamRange(3.0, 12.0),
    "Q_A_ANG_YAW_P": ParamRange(3.0, 12.0),
    "Q_A_ACCEL_R_MAX": ParamRange(0.0, 180000.0),
    "Q_A_ACCEL_P_MAX": ParamRange(0.0, 180000.0),
    "RLL2SRV_TCONST": ParamRange(0.4, 1.0),
    "PTCH2SRV_TCONST": ParamRange(0.4, 1.0),
})


def limit(values: Mapping[str, float], ranges: Mapping[str, ParamRange], *, clamp: bool = False,
          what: str = "target") -> tuple[dict[str, float], tuple[str, ...]]:
    """``values`` checked against ``ranges`` (names without a range pass).

    Returns the values (clamped where needed when ``clamp``) and one note
    per value that was clamped or accepted as a switched-off term. Without
    ``clamp``, any value outside its range raises RangeError listing every
    one of them (nothing has been written at that point).
    """
    out = dict(values)
    notes: list[str] = []
    bad: list[str] = []
    for name, value in values.items():
        r = ranges.get(name)
        if r is None:
            continue
        v = float(value)
        if not math.isfinite(v):
            bad.append(f"{name} = {v}")
            continue
        if r.contains(v):
            if r.zero_off and v == 0.0 and not r.lo <= v <= r.hi:
                notes.append(f"{name} = 0 is below the documented {r} but switches the term off (AC_PID)")
            continue
        if clamp:
            out[name] = r.clamp(v)
            notes.append(f"{name} clamped from {v:.4g} to {out[name]:g} (documented range {r})")
        else:
            bad.append(f"{name} = {v:.4g} (range {r})")
    if bad:
        raise RangeError(f"outside the {what}'s documented ranges: {'; '.join(bad)}; nothing written "
                         "(--clamp moves each to its range and says so)")
    return out, tuple(notes)


__all__ = ["ParamRange", "RangeError", "ARDUPILOT_RANGES", "limit"]
