"""The model's predictions against the flights: within 20 %, or why not.

For every mode/axis and metric of a validation, the tuned gains' predicted
step metric (the model as corrected by its held step, :mod:`tuner.stepfit`)
against the flown one. A metric agrees when it is within :data:`TOLERANCE`
of the flown value or within an absolute :data:`FLOOR` of it (20 % of a
0.3 % overshoot is a hundredth of a degree: below what a flight repeats
to). Where they do not agree, :func:`check` says why with the first of a
few checks that fits, each read off the two responses:

* *the band's edge*: a 2 % settling time flips (to "never", or by seconds)
  when the response runs along the band's edge: late in the hold the model
  and the flight differ by a few tenths of a percent of the step, and a
  response that ends within 1 % of the edge is decided by that;
* *a late creep*: an overshoot that peaks late (after 0.8 s) is a slow
  flight-path load pushing past the reference, whose fit on the held step
  is a first-order lag of the angle, not the flight's whole dynamics;
* *the surfaces' rate limit*: in transition and fixed wing the step asks for
  full surface travel; the rate-limited servos (15 full scales/s) give it
  later and the response then catches up, which the model, identified on
  small sweeps, smooths over (rise and peak times);
* *beyond the identified range*: the step's command leaves the range the
  model was identified in (a 0.2 rad step under a stiff PID asks for a
  full-scale command at once; the sweeps stayed within about a third of it),
  and there the model extrapolates (overshoot, rise, peak and settling; the
  steady error is of the hold, back within range);
* otherwise the model misses it, which is said with the size of the miss.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from .comparison import COMPARED, AxisValidation

TOLERANCE = 0.20
FLOOR: Mapping[str, float] = {"overshoot_pct": 0.5, "rise_time": 0.02, "peak_time": 0.05, "settling_time": 0.05,
                              "steady_state_error": 0.001}
#: The band the settling time is judged by (tuner.stepmetrics), and the
#: distance from its edge within which the edge decides.
BAND, EDGE = 0.02, 0.01
SURFACE_MODES = ("transition", "fw")


@dataclass(frozen=True)
class Agreement:
    """One metric: predicted and flown (``inf`` = never), whether they agree, and why not."""

    metric: str
    predicted: float
    flown: float
    agrees: bool
    reason: str

    def to_json(self) -> dict[str, Any]:
        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {"predicted": num(self.predicted), "flown": num(self.flown), "agrees": self.agrees,
                "reason": self.reason}


def agrees(metric: str, predicted: float, flown: float) -> bool:
    """Within 20 % of the flown value or its absolute floor (both never: agree)."""
    if math.isinf(predicted) or math.isinf(flown):
        return math.isinf(predicted) and math.isinf(flown)
    if metric == "steady_state_error":
        predicted, flown = abs(predicted), abs(flown)
    return abs(predicted - flown) <= max(TOLERANCE * abs(flown), FLOOR[metric])


def check(a: AxisValidation) -> dict[str, Agreement]:
    """Every compared metric of ``a``'s tuned flight against its prediction
    (empty without a prediction)."""
    p = a.predicted_tuned
    if p is None:
        return {}
    out = {}
    for m in COMPARED:
        pv, fv = float(p.metrics[m]), float(a.tuned.metrics[m])
        ok = agrees(m, pv, fv)
        out[m] = Agreement(m, pv, fv, ok, "" if ok else _reason(m, pv, fv, a))
    return out


def _reason(metric: str, predicted: float, flown: float, a: AxisValidation) -> str:
    p = a.predicted_tuned
    assert p is not None
    A = a.tuned.amplitude
    r_f = a.tuned.y / A
    n = min(len(p.y), len(r_f))
    r_p = p.y[:n] / A
    if metric == "settling_time":
        start = int(min(_index(a.tuned.t, predicted), _index(a.tuned.t, flown), n - 1))
        late_f, late_p = np.abs(r_f[start:n] - 1.0), np.abs(r_p[start:n] - 1.0)
        if late_f.size and max(late_f.max(), late_p.max()) <= BAND + EDGE:
            return (f"the band's edge: from {a.tuned.t[start]:.2f} s the flown response stays within "
                    f"{100 * late_f.max():.1f} % of the reference and the predicted within "
                    f"{100 * late_p.max():.1f} %, against a 2 % band: tenths of a percent of model error decide it")
    if metric in ("overshoot_pct", "peak_time", "settling_time"):
        k = int(np.argmax(r_f[:n]))
        if r_f[k] > 1.0 and a.tuned.t[k] > 0.8:
            return (f"a late creep: the flown response peaks at {a.tuned.t[k]:.2f} s ({100 * (r_f[k] - 1):.1f} % over), "
                    f"pushed past the reference by a slow flight-path load the held-step fit (a lag of the angle) "
                    f"holds only in part")
    if metric in ("rise_time", "peak_time") and a.mode in SURFACE_MODES and abs(a.tuned.u[0]) >= 0.9:
        return ("the surfaces' rate limit: the step asks for full travel at once, which the rate-limited servos "
                "give later and then catch up on; the model, identified on small sweeps, smooths that over")
    off = p.outside.get(a.axis + "_cmd", 0.0)
    if metric != "steady_state_error" and off > 0.0 and p.cmd_range is not None and p.u is not None:
        lo, hi = p.cmd_range
        return (f"beyond the identified range: the step's command reaches {float(np.max(p.u)):+.2f} / "
                f"{float(np.min(p.u)):+.2f} from trim, the model was identified on {lo:+.2f} .. {hi:+.2f} "
                f"({100 * off:.0f} % of the step outside it): there it extrapolates, and the sweeps would "
                f"have to ask for more to cover it")
    if math.isinf(predicted) != math.isinf(flown):
        return (f"{'the flight' if math.isinf(flown) else 'the model'} never gets there within the "
                f"{a.tuned.t[-1] + a.tuned.t[1]:.0f} s window and the other does: the model misses it")
    miss = 100 * abs(predicted - flown) / abs(flown) if flown else math.inf
    return f"the model misses it by {miss:.0f} % (no cause found by the checks of qpsil.predictioncheck)"


def _index(t: np.ndarray, time: float) -> int:
    if not math.isfinite(time):
        return len(t) - 1
    return int(np.searchsorted(t, time))
