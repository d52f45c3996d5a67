"""The box differential evolution searches, and whether its optimum sits on it.

Two sources (``qpsil tune --bounds``):

* ``plant`` (default): the plant decides. The largest kp, ki and kd for
  which some PID design keeps the stated margins (:class:`tuner.margins.MarginSpec`)
  on the model with every plant of the robustness set stable, found on geometric grids over the
  linearised loop (:class:`tuner.margins.LoopMargins`): kp and kd from the
  P and PD designs that keep them, ki the largest any of those designs
  carries. The box is the bounding box of the designs that keep the
  margins; inside it the cost's margin constraint keeps DE off the others,
  so what limits a tuned gain is the margin, not a number someone chose.
* ``paper``: Table 6 of the paper (kp in [0, 5], ki and kd in [0, 1]), or
  whatever the DE settings hold.

:func:`on_bounds` says, for tuned gains, which sit on a bound of the box and
whether the margin constraint is what holds them (a margin within
:data:`ACTIVE` of its minimum), each as a sentence the report can print.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from kernel.gains import Gains

from .errors import TunerError
from .margins import LoopMargins, Margins, MarginSpec

#: Where the plant's bounds are searched (geometric grids up to these).
KP_SEARCH = (0.05, 100.0)
KI_SEARCH = (0.05, 200.0)
KD_SEARCH = (0.005, 10.0)
GRID = 40
#: A gain within this fraction of its range from a bound sits on it; a
#: margin within this fraction of its minimum is what holds the design.
ON_BOUND = 0.005
ACTIVE = 0.03
SOURCES = ("plant", "paper")


@dataclass(frozen=True)
class Bounds:
    """The DE box, (low, high) per gain, where it came from (``source``:
    "plant" or "paper"), the margins that decided a plant box, which of its
    high bounds are the search's edge rather than the plant's, and which
    are the autopilot's parameter range (``at_limit``: the plant would allow
    more than the autopilot takes)."""

    kp: tuple[float, float]
    ki: tuple[float, float]
    kd: tuple[float, float]
    source: str
    spec: MarginSpec | None = None
    search_edge: tuple[str, ...] = ()
    at_limit: tuple[str, ...] = ()

    def as_tuple(self) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        return self.kp, self.ki, self.kd

    def of(self, name: str) -> tuple[float, float]:
        return {"kp": self.kp, "ki": self.ki, "kd": self.kd}[name]

    def __str__(self) -> str:
        box = ", ".join(f"{n} [{lo:g}, {hi:g}]" for n, (lo, hi) in zip(("kp", "ki", "kd"), self.as_tuple()))
        if self.source == "plant":
            edge = f"; {', '.join(self.search_edge)} at the search's edge" if self.search_edge else ""
            if self.at_limit:
                edge += f"; {', '.join(self.at_limit)} at the autopilot's parameter range"
            return f"{box} (from the plant: the largest gains that keep {self.spec} with every plant of the set stable{edge})"
        return f"{box} (the paper's Table 6 / as given)"


def plant_bounds(margins: LoopMargins, spec: MarginSpec = MarginSpec(),
                 fixed: dict[str, tuple[float, float]] | None = None,
                 limits: dict[str, tuple[float, float]] | None = None) -> Bounds:
    """The plant's box (module doc), rounded down to 3 significant digits;
    ``fixed`` bounds (by gain name) are kept as given; ``limits`` (by gain
    name, the autopilot's parameter ranges) cap the rest. TunerError if no
    P or PD design keeps the margins."""
    kp = np.geomspace(*KP_SEARCH, GRID)
    kd = np.r_[0.0, np.geomspace(*KD_SEARCH, GRID)]
    P, D = np.meshgrid(kp, kd, indexing="ij")
    pd = np.column_stack([P.ravel(), np.zeros(P.size), D.ravel()])
    ok = margins(pd).meets(spec)
    if not ok.any():
        raise TunerError(f"no P or PD design keeps {spec} with every plant of the set stable, so the plant gives no "
                         f"bounds (use --bounds paper, or lower the margins with --margin)")
    feas = pd[ok]
    kp_max, kd_max = float(feas[:, 0].max()), float(feas[:, 2].max())
    # ki: the largest that some feasible PD design carries (for each kp its
    # lowest, middle and highest feasible kd: the margin is smooth in kd)
    base = []
    for k in np.unique(feas[:, 0]):
        rows = feas[feas[:, 0] == k]
        base += [rows[0], rows[len(rows) // 2], rows[-1]]
    ki = np.geomspace(*KI_SEARCH, GRID)
    cand = np.repeat(np.array(base), len(ki), axis=0)
    cand[:, 1] = np.tile(ki, len(base))
    ok_i = margins(cand).meets(spec)
    ki_max = float(cand[ok_i, 1].max()) if ok_i.any() else float(ki[0])
    box = {"kp": (0.0, _round_down(kp_max)), "ki": (0.0, _round_down(ki_max)), "kd": (0.0, _round_down(kd_max))}
    edge = tuple(n for n, v, hi in (("kp", kp_max, KP_SEARCH[1]), ("ki", ki_max, KI_SEARCH[1]),
                                    ("kd", kd_max, KD_SEARCH[1])) if v >= hi and n not in (fixed or {}))
    at_limit = []
    for name, (lo, hi) in (limits or {}).items():
        if name not in (fixed or {}) and box[name][1] >= hi:
            box[name] = (max(box[name][0], lo), hi)
            at_limit.append(name)
    edge = tuple(n for n in edge if n not in at_limit)
    box.update(fixed or {})
    return Bounds(box["kp"], box["ki"], box["kd"], "plant", spec, edge, tuple(at_limit))


def given_bounds(bounds: Sequence[Sequence[float]]) -> Bounds:
    """A box as given (the DE settings' bounds, the paper's by default)."""
    b = [tuple(float(v) for v in pair) for pair in bounds]
    return Bounds(b[0], b[1], b[2], "paper")  # type: ignore[arg-type]


def on_bounds(gains: Gains, bounds: Bounds, margins: Margins | None, spec: MarginSpec | None) -> tuple[str, ...]:
    """Sentences on every tuned gain that sits on a bound of the box, and on
    an active margin constraint (``margins``: the tuned gains' worst-plant
    margins, (1,) arrays; empty when nothing binds)."""
    notes = []
    active = []
    if margins is not None and spec is not None and bool(margins.stable[0]):
        gm, pm = float(margins.gain_db[0]), float(margins.phase_deg[0])
        if spec.gain_db > 0 and gm <= spec.gain_db * (1 + ACTIVE):
            active.append(f"gain margin {gm:.1f} dB (minimum {spec.gain_db:g})")
        if spec.phase_deg > 0 and pm <= spec.phase_deg * (1 + ACTIVE):
            active.append(f"phase margin {pm:.1f} deg (minimum {spec.phase_deg:g})")
    for name, value in (("kp", gains.kp), ("ki", gains.ki), ("kd", gains.kd)):
        lo, hi = bounds.of(name)
        tol = ON_BOUND * (hi - lo)
        if value >= hi - tol:
            if bounds.source == "plant" and name in bounds.at_limit:
                why = ("the autopilot's parameter range: the plant's margins would allow more, the autopilot "
                       "takes no more")
            elif bounds.source == "plant" and name in bounds.search_edge:
                why = "the edge of the search, not a limit of the plant: the margins would allow more"
            elif bounds.source == "plant":
                why = "the largest value that keeps the margins (with every plant of the set stable)"
            else:
                why = ("a bound of the paper's box, not of the plant: the cost may keep falling past it "
                       "(--bounds plant lets the plant decide)")
            notes.append(f"{name} = {value:.4g} sits on its upper bound {hi:g}: {why}")
        elif value <= lo + tol and lo == 0.0:
            notes.append(f"{name} = {value:.4g} sits on its lower bound 0: the cost is better without that term")
        elif value <= lo + tol:
            notes.append(f"{name} = {value:.4g} sits on its lower bound {lo:g}")
    if active:
        notes.append("the margin constraint holds the design: " + " and ".join(active)
                     + " on the model: faster gains would cost margin")
    return tuple(notes)


def _round_down(x: float) -> float:
    if x <= 0 or not math.isfinite(x):
        return x
    e = math.floor(math.log10(x)) - 2
    return float(f"{math.floor(x / 10 ** e + 1e-9) * 10 ** e:.6g}")
