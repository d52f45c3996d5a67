"""The tuning cost: one number per candidate from its step-response metrics.

The paper's objective function is lost from its text (paper-spec.md,
"Tuning"); its comparison is percentage overshoot, rise time and peak time
on a 0.2 rad attitude step. qpsil's default cost is a weighted sum over the
metrics of :mod:`tuner.stepmetrics`, in their own units::

    J = w_os  * overshoot [%]       + w_tr  * rise_time [s]
      + w_tp  * peak_time [s]       + w_ts  * settling_time [s]
      + w_sse * |e_ss| / |A| [%]    + w_itae * ITAE / |A| [s^2]
      + w_u   * int u^2 dt [s]      + w_du  * sum |du|
      + w_sat * time in saturation [s]

Why the default weights (:class:`CostWeights`) are what they are, for a
0.2 rad step over 3 s: each term of a good attitude response (a few %
overshoot, rise ~0.15 s, settled in under 1 s) contributes 0.05-0.3, so no
single term dominates and the paper's three metrics carry most of the
weight:

* overshoot 0.05 per % and rise time 1 per s trade 1 % of overshoot
  against 50 ms of rise time: a faster response is worth a little
  overshoot, not a lot; peak time (0.5 per s) adds the paper's third metric
  and rewards an early, decisive peak over a slow creep;
* settling time (0.5 per s) and ITAE (2 per s^2, normalised by A) punish
  oscillation and a slow integral tail that overshoot and rise time miss;
* steady-state error (0.05 per % of A over the last 20 %) makes the
  integral gain earn its place (the manual tune's ki = 0.08 leaves one);
* control effort (0.1 per s of u^2), command total variation (0.02 per
  unit) and time in saturation (1 per s) keep DE away from a bang-bang
  controller: without them the fastest rise is a kd that slams the
  actuators between limits, which the model's linear-ish fit does not
  predict faithfully and which a real airframe would not thank you for.

Failure handling. Each term is capped (:data:`CAPS`, a time metric at the
horizon T, ``inf`` rise or settling time counts as T), so the cost of a
stable candidate is bounded by ``J_cap = sum(w_i cap_i)``. Then, by
construction:

* stable:   ``J <= J_cap``;
* unstable (error growing or a sustained oscillation, not yet diverged):
  ``J_cap + J_stable``,
  in [J_cap, 2 J_cap];
* diverged (left the divergence bound, or non-finite):
  ``2 J_cap + J_cap * (1 - t_div / T)``, in [2 J_cap, 3 J_cap], so a lane
  that diverges later ranks better (DE can climb out of a bad start).

Every cost is finite, and every unstable or diverged candidate ranks below
every stable one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from .closedloop import ClosedLoop, Gains, Trajectory
from .errors import TunerError
from .stepmetrics import StepMetrics, step_metrics

#: Upper caps of the cost terms, as multiples: times of the horizon T,
#: percentages absolute, ITAE / |A| of T^2, effort of T, variation absolute.
CAPS = {
    "overshoot": 1000.0,        # %
    "rise_time": 1.0,           # x T
    "peak_time": 1.0,           # x T
    "settling_time": 1.0,       # x T
    "steady_state_error": 1000.0,  # % of A
    "itae": 10.0,               # x T^2 (ITAE / |A|)
    "effort": 100.0,            # x T (normalised^2 s)
    "variation": 1.0e4,         # normalised
    "saturation": 1.0,          # x T
}


@dataclass(frozen=True)
class CostWeights:
    """Weights of the default cost (see the module doc for units and why)."""

    overshoot: float = 0.05          # per % overshoot
    rise_time: float = 1.0           # per s
    peak_time: float = 0.5           # per s
    settling_time: float = 0.5       # per s
    steady_state_error: float = 0.05  # per % of the step
    itae: float = 2.0                # per s^2 of ITAE / |A|
    effort: float = 0.1              # per s of u^2 (normalised^2 s)
    variation: float = 0.02          # per unit of command total variation
    saturation: float = 1.0          # per s at an output limit

    def __post_init__(self) -> None:
        total = 0.0
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise TunerError(f"cost weight {f.name} must be a finite number >= 0, got {v!r}")
            object.__setattr__(self, f.name, float(v))
            total += float(v)
        if total == 0.0:
            raise TunerError("cost weights are all zero: the cost would not rank anything")


@dataclass(frozen=True)
class StepTest:
    """The test a candidate is scored on: a step of ``amplitude`` rad held
    for ``duration`` s; steady-state error over the last ``tail`` of it."""

    amplitude: float = 0.2
    duration: float = 3.0
    tail: float = 0.2

    def __post_init__(self) -> None:
        for name in ("amplitude", "duration", "tail"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise TunerError(f"step test {name} must be a finite number, got {v!r}")
        if self.amplitude == 0:
            raise TunerError("step test amplitude must be non-zero (rad)")
        if self.duration <= 0:
            raise TunerError(f"step test duration must be > 0 s, got {self.duration!r}")
        if not 0 < self.tail <= 1:
            raise TunerError(f"step test tail must be a fraction in (0, 1], got {self.tail!r}")


def cost_cap(weights: CostWeights, horizon: float) -> float:
    """J_cap: the largest cost a stable candidate can get over ``horizon`` s."""
    T = float(horizon)
    scale = {"rise_time": T, "peak_time": T, "settling_time": T, "itae": T * T,
             "effort": T, "saturation": T}
    return sum(getattr(weights, k) * cap * scale.get(k, 1.0) for k, cap in CAPS.items())


def step_cost(metrics: StepMetrics, weights: CostWeights = CostWeights(),
              divergence_time: np.ndarray | None = None) -> np.ndarray:
    """Cost of each lane (shape of the metrics' lanes), finite; see the module doc.

    ``divergence_time`` (s, ``inf`` = not diverged) ranks diverged lanes by
    how long they lasted; without it every diverged lane costs 3 J_cap.
    """
    T = metrics.horizon
    A = abs(metrics.amplitude)
    w = weights

    def term(x: np.ndarray, name: str, scale: float = 1.0) -> np.ndarray:
        x = np.nan_to_num(np.asarray(x, dtype=float), nan=0.0, posinf=np.inf)
        return np.minimum(x, CAPS[name] * scale)

    with np.errstate(invalid="ignore"):
        j = (w.overshoot * term(metrics.overshoot_pct, "overshoot")
             + w.rise_time * term(metrics.rise_time, "rise_time", T)
             + w.peak_time * term(metrics.peak_time, "peak_time", T)
             + w.settling_time * term(metrics.settling_time, "settling_time", T)
             + w.steady_state_error * term(100.0 * np.abs(metrics.steady_state_error) / A, "steady_state_error")
             + w.itae * term(metrics.itae / A, "itae", T * T)
             + w.effort * term(metrics.effort, "effort", T)
             + w.variation * term(metrics.variation, "variation")
             + w.saturation * term(metrics.saturation_time, "saturation", T))
    cap = cost_cap(w, T)
    j = np.where(np.isfinite(j), j, cap)
    j = np.where(metrics.unstable, cap + j, j)
    if divergence_time is None:
        lasted = np.zeros(np.shape(j))
    else:
        td = np.broadcast_to(np.asarray(divergence_time, dtype=float), np.shape(j))
        lasted = np.clip(np.where(np.isfinite(td), td, 0.0) / T, 0.0, 1.0)
    return np.where(metrics.diverged, 2.0 * cap + cap * (1.0 - lasted), j)


@dataclass(frozen=True, eq=False)
class Evaluation:
    """Costs (S,), metrics and the closed-loop trajectory of S candidates."""

    gains: np.ndarray
    costs: np.ndarray
    metrics: StepMetrics
    trajectory: Trajectory


class StepObjective:
    """Vectorised tuning objective: (S, 3) gains -> (S,) costs.

    Flies :class:`StepTest` on the tuned axis of ``loop`` for every lane at
    once and scores it with :func:`step_cost`.
    """

    def __init__(self, loop: ClosedLoop, test: StepTest = StepTest(),
                 weights: CostWeights = CostWeights()) -> None:
        if not isinstance(loop, ClosedLoop):
            raise TunerError(f"StepObjective needs a ClosedLoop, got {type(loop).__name__}")
        self.loop, self.test, self.weights = loop, test, weights

    def evaluate(self, gains: np.ndarray | Gains) -> Evaluation:
        """Costs with the metrics and trajectories behind them."""
        g = self.loop.full_gains(gains)[:, self.loop.loop_names.index(self.loop.tuned), :]
        tr = self.loop.step(g, self.test.amplitude, self.test.duration)
        axis = self.loop.tuned
        m = step_metrics(tr.t, tr.output(axis), self.test.amplitude, u=tr.command(axis),
                         saturated=tr.saturation(axis), diverged=tr.diverged, tail=self.test.tail)
        return Evaluation(g, step_cost(m, self.weights, tr.divergence_time), m, tr)

    def __call__(self, gains: np.ndarray) -> np.ndarray:
        """(S, 3) gains -> (S,) costs."""
        return self.evaluate(gains).costs
