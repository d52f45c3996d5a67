"""Scores of an identified model on recorded tests: one step ahead, the
closed-loop simulation through the autopilot's PID (what tuning relies on)
and the free run, with the persistence predictor beside them; used by the
identification report (:mod:`qpsil.sysid_report`) and by the held-out
scores (:mod:`qpsil.heldout`)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Mapping, Sequence

import numpy as np

from sysid.dataset import AXES, Segment
from sysid.errors import SysidError
from sysid.metrics import predictions, r2, rmse
from sysid.narx import layout_of

#: Modes whose attitude dynamics are stable on their own: a free run applies.
FREE_RUN_MODES = ("fw",)
#: A simulated attitude beyond this (rad) has diverged (the closed loop's own bound).
DIVERGED_RAD = 3.0
INTEGRATING = "n/a: integrating"


# -- scores ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Metric:
    """R2 and RMSE (rad) of one prediction; None where it does not apply
    or the simulation diverged (``note`` says which)."""

    r2: float | None
    rmse: float | None
    note: str = ""

    @classmethod
    def of(cls, y: np.ndarray, yhat: np.ndarray, note: str = "") -> "Metric":
        a, b = float(r2(y, yhat)), float(rmse(y, yhat))
        if not (math.isfinite(a) and math.isfinite(b)):
            return cls(None, None, note or "diverged")
        return cls(a, b, note)

    def to_dict(self) -> dict[str, Any]:
        return {"r2": self.r2, "rmse": self.rmse, "note": self.note}


@dataclass(frozen=True, eq=False)
class Validation:
    """Scores of one model on the validation doublets of one mode/axis.

    ``free_run_applies``: the mode is in :data:`FREE_RUN_MODES` (else the
    free-run figure is for information only); ``traces``: time (s) and the
    measured and predicted test-axis output (rad) of each prediction, per
    segment, for figures.
    """

    mode: str
    axis: str
    one_step: Metric
    closed_loop: Metric
    free_run: Metric
    free_run_applies: bool
    persistence_r2: float
    n_samples: int
    segments: tuple[str, ...]
    notes: tuple[str, ...] = ()
    traces: tuple[Mapping[str, np.ndarray], ...] = ()

    @property
    def label(self) -> str:
        return f"{self.mode}/{self.axis}"

    def to_dict(self) -> dict[str, Any]:
        return {"one_step": self.one_step.to_dict(), "closed_loop": self.closed_loop.to_dict(),
                "free_run": self.free_run.to_dict(), "free_run_applies": self.free_run_applies,
                "persistence_r2": self.persistence_r2, "n_samples": self.n_samples,
                "segments": list(self.segments), "notes": list(self.notes)}


# -- scoring --------------------------------------------------------------------------


def closed_loop(model: Any, seg: Segment) -> tuple[np.ndarray, bool]:
    """Closed-loop simulation of ``seg`` around ``model``: (outputs (N - lag, m)
    rad for samples t >= lag, diverged).

    Every loop of the model (an output ``x`` with an input ``x_cmd``) is
    flown by the autopilot's PID with the gains that flew, tracking the
    recorded setpoint, the recorded output injection added to its command;
    ``airspeed`` follows the recorded airspeed; the first ``lag`` samples
    are the measured history, the integrators start at their estimate.
    """
    from tuner.closedloop import ClosedLoop, exogenous_names, loop_names
    from tuner.errors import TunerError
    from tuner.tuning import autopilot_pid_options

    lay = layout_of(model)
    p = lay.lag
    loops = loop_names(model)
    idx = [AXES.index(n) for n in loops]
    exo = {n: seg.signal_array(n)[p:] for n in exogenous_names(model)}
    tuned = seg.axis if seg.axis in loops else loops[0]
    y, u = seg.data(model.output_names, model.input_names)
    try:
        loop = ClosedLoop(model, tuned=tuned, hold={n: seg.gains[AXES.index(n)] for n in loops if n != tuned},
                          scheduling={k: float(v[0]) for k, v in exo.items()},
                          pid=autopilot_pid_options().shifted(seg.trim.u[AXES.index(tuned)]))
        traj = loop.simulate(seg.gains[idx], seg.setpoint[p:, idx], injection=seg.injection[p:, idx],
                             exogenous=exo, y_past=y[:p], u_past=u[:p], integrator=seg.integrator[idx])
    except TunerError as exc:
        raise SysidError(f"closed-loop simulation of {seg.label}: {exc}") from None
    return traj.y[0], bool(traj.diverged[0])


def validate(model: Any, segments: Sequence[Segment], mode: str, axis: str) -> Validation:
    """Scores of ``model`` on the validation ``segments`` of ``mode``/``axis``
    (pooled over segments on the samples t >= lag of each).

    One step ahead, free run and persistence are :func:`sysid.metrics.predictions`;
    the closed loop is :func:`closed_loop`. A simulation is "diverged" (no
    R2) when the test axis leaves :data:`DIVERGED_RAD`, the closed loop's
    bound, in any segment: an attitude, so a bound in rad, where
    :func:`sysid.metrics.score` (any unit) flags one beyond a multiple of
    the measured range and still scores it.
    """
    j = model.output_names.index(axis)
    pr = predictions(model, [seg.data(model.output_names, model.input_names) for seg in segments])
    cl, traces = [], []
    notes: list[str] = []
    cl_div = False
    for k, seg in enumerate(segments):
        with np.errstate(over="ignore", invalid="ignore"):
            sim_cl, div = closed_loop(model, seg)
        cl_div |= div
        cl.append(sim_cl[:, j])
        if not seg.gains_constant:
            notes.append(f"{seg.label}: the gains changed during the test; the closed loop flies those at its start")
        traces.append(MappingProxyType({"t": seg.t[layout_of(model).lag:], "measured": pr.measured[k][:, j],
                                        "one_step": pr.one_step[k][:, j], "closed_loop": sim_cl[:, j],
                                        "free_run": pr.free_run[k][:, j]}))
    fr_div = any(not np.all(np.abs(f[:, j]) <= DIVERGED_RAD) for f in pr.free_run)  # also NaN
    y_all = pr.pooled("measured", j)
    applies = mode in FREE_RUN_MODES
    fr_note = "" if applies else INTEGRATING
    cl_m = Metric(None, None, "diverged") if cl_div else Metric.of(y_all, np.concatenate(cl))
    if fr_div:
        fr_m = Metric(None, None, "; ".join(x for x in (fr_note, "diverged") if x))
    else:
        fr_m = Metric.of(y_all, pr.pooled("free_run", j), fr_note)
    pers_r2 = float(r2(y_all, pr.pooled("persistence", j)))
    return Validation(mode, axis, Metric.of(y_all, pr.pooled("one_step", j)), cl_m, fr_m, applies, pers_r2,
                      len(y_all), tuple(s.label for s in segments), tuple(notes), tuple(traces))


def prediction_time_us(model: Any, seg: Segment, steps: int) -> float:
    """Wall time of one prediction step, us: ``model.predict`` on one
    regression vector at a time, over up to ``steps`` regressors of ``seg``
    (median of 3 passes; what a sequential simulation pays per step)."""
    lay = layout_of(model)
    phi, _ = lay.build(*seg.data(model.output_names, model.input_names))
    rows = [phi[i] for i in range(min(steps, len(phi)))]
    predict = model.predict
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        for row in rows:
            predict(row)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) / len(rows) * 1e6


__all__ = ["Metric", "Validation", "closed_loop", "validate", "prediction_time_us", "FREE_RUN_MODES",
           "DIVERGED_RAD", "INTEGRATING"]
