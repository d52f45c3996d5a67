"""The other tuning methods flown too: Ziegler-Nichols and the ARX design in the SIL.

``qpsil tune`` designs, on the same model and cost, the paper's manual
gains, Ziegler-Nichols and a PX4-style ARX design beside DE (``tune.json``).
Validation flies the manual (baseline) and DE (tuned) gains; with
``--methods`` it flies a session per other method as well, the same
scenario, seed and lockstep clock, each pushed its method's gains (where a
method has none for a mode/axis, the session flies the baseline's gains
there and that step is left out, saying why), so the report compares the
methods on flights, not only on the model.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping, Sequence

from kernel import gainsfile
from kernel.gains import Gains

from .comparison import COMPARED, FlightInfo, FlownStep, ValidationError, steps_from_log

#: Methods validation can fly besides the baseline and DE.
FLYABLE = ("ziegler-nichols", "arx", "current")


@dataclass(frozen=True, eq=False)
class MethodFlight:
    """One method's session: its flight, and per ``MODE/AXIS`` the flown
    step (None where the method has no gains there; ``notes`` says why)."""

    method: str
    flight: FlightInfo
    steps: Mapping[str, FlownStep | None]
    notes: Mapping[str, str]

    def to_json(self) -> dict[str, Any]:
        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        out = {}
        for label, s in self.steps.items():
            out[label] = None if s is None else {
                "gains": {"kp": s.gains.kp, "ki": s.gains.ki, "kd": s.gains.kd},
                "metrics": {k: num(s.metrics[k]) for k in COMPARED}}
        return {"method": self.method, "log": str(self.flight.log), "steps": out, "notes": dict(self.notes)}


def load_designs(path: Path) -> dict[str, dict[tuple[str, str], tuple[Gains | None, str]]]:
    """Method -> (mode, axis) -> (gains or None, note) from a ``tune.json``."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValidationError(f"{path}: cannot read the tuning comparison ({exc})") from None
    out: dict[str, dict[tuple[str, str], tuple[Gains | None, str]]] = {}
    for r in data.get("results", []):
        for m in r.get("methods", []):
            g = m.get("gains")
            out.setdefault(m["method"], {})[(r["mode"], r["axis"])] = (
                None if g is None else Gains(g["kp"], g["ki"], g["kd"]), str(m.get("note", "")))
    return out


def method_pushes(designs: Mapping[str, Mapping[tuple[str, str], tuple[Gains | None, str]]],
                  methods: Sequence[str], steps: Sequence[tuple[str, str]],
                  baseline: Mapping[tuple[str, str], Gains], dampers: Mapping[str, float],
                  damp_of: Mapping[tuple[str, str], float | None]
                  ) -> list[tuple[str, gainsfile.GainsFile, dict[str, str]]]:
    """What each method's session is pushed: its gains where it has them,
    the baseline's elsewhere (noted), with the tuned file's dampers."""
    out = []
    for method in methods:
        if method not in FLYABLE:
            raise ValidationError(f"cannot fly method {method!r}: choose from {', '.join(FLYABLE)}")
        have = designs.get(method)
        if have is None:
            raise ValidationError(f"the tuning comparison has no {method!r} designs (it has "
                                  f"{', '.join(designs) or 'none'})")
        entries, notes = [], {}
        for mode, axis in steps:
            g, note = have.get((mode, axis), (None, "not designed for this mode/axis"))
            if g is not None and (beyond := _beyond_range(g, mode, axis)):
                g, note = None, f"its {beyond}: the autopilot refuses it, not flown"
            if g is None:
                notes[f"{mode}/{axis}"] = note or "no design"
                g = baseline[(mode, axis)]
            entries.append(gainsfile.GainsEntry(mode, axis, g.with_damp(damp_of.get((mode, axis)))))
        out.append((method, gainsfile.GainsFile(None, tuple(entries), MappingProxyType(dict(dampers)),
                                                MappingProxyType({})), notes))
    return out


def _beyond_range(g: Gains, mode: str, axis: str) -> str:
    """The gains of ``g`` outside the autopilot's parameter ranges, as text ("" if none)."""
    from tuner.tuning import parameter_ranges

    return ", ".join(f"{k} {v:.4g} is beyond the range {lo:g}..{hi:g}"
                     for k, (lo, hi) in parameter_ranges(mode, axis).items()
                     if not lo <= (v := float(getattr(g, k))) <= hi)


def flown_methods(flights: Sequence[FlightInfo], pushes: Sequence[tuple[str, gainsfile.GainsFile, dict[str, str]]],
                  steps: Sequence[tuple[str, str]], horizon_s: float) -> tuple[MethodFlight, ...]:
    """Each method's flown steps from its session's log."""
    out = []
    for info, (method, _, notes) in zip(flights, pushes):
        from .ensemble import averaged

        found = {s.label: s for s in averaged(steps_from_log(info.log, horizon_s))}
        by_label: dict[str, FlownStep | None] = {}
        for mode, axis in steps:
            label = f"{mode}/{axis}"
            if label in notes:
                by_label[label] = None
            elif label not in found:
                raise ValidationError(f"the {method} flight has no {label} step in its log")
            else:
                by_label[label] = found[label]
        out.append(MethodFlight(method, info, MappingProxyType(by_label), MappingProxyType(dict(notes))))
    return tuple(out)
