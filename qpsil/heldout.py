"""Scores on a flight the models never saw: ``qpsil sysid --validate-on LOG``
and the held-out stage of ``qpsil autotune``.

Identification scores on the doublets of the flight that trained a model
say how well it fits that flight; a second flight with another seed (other
gusts, other sensor errors, another airframe of the same design) says
whether it holds up. Every model is scored on every test of the held-out
logs it covers (doublets, and sweeps too: all of them unseen), with the
same metrics and the same code as the identification report
(:func:`qpsil.sysid_report.validate`): closed-loop simulation (what tuning
relies on), free run where the attitude is stable on its own (fixed wing;
on the tests injected on the controller output, whose recorded plant input
is mostly the test signal, not the controller's answer to the air), and
one step ahead beside persistence, which says little at 100 Hz and is
kept for comparison with the paper's Table 4.

Each figure twice: over the single tests, pooled, and over the averages of
the tests flown repeatedly (:mod:`sysid.repeats`: N repeats divide the
gusts' variance by about N, as a flight-test engineer averages repeated
manoeuvres); the second is the one the targets are judged on, the first
shows what one test in turbulence says.

Nothing here changes a model or the tuner's choice of model: that choice is
made on the training flight (a choice made on the held-out flight would no
longer be held out).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from sysid.dataset import AXES, MODES, Dataset, Segment
from sysid.repeats import averaged

from .sysid_report import INTEGRATING, Metric, Validation, _fmt, validate

#: Roles of the held-out tests that are scored (all of them: none was seen).
ROLES = ("validation", "train")
#: Trim window before each held-out test, s (load_dataset's pre_s): in
#: turbulence a 1 s mean of the command is not the trim (measured: the
#: fixed-wing roll free run -0.91 on a 1 s window, 0.28 on 1.9 s).
PRE_S = 2.5
COLUMNS = ("mode", "axis", "model", "closed-loop R2", "closed-loop R2 single", "closed-loop RMSE",
           "free-run R2", "free-run R2 single", "one-step R2 (weak)", "persistence R2", "tests")


@dataclass(frozen=True, eq=False)
class HeldOutScore:
    """One model on one mode/axis of the held-out logs: ``single`` over every
    test pooled, ``averaged`` over the averages of repeated tests (None
    without repeats); ``free_run`` and ``free_run_averaged`` on the tests
    injected on the controller output (None without any)."""

    key: str
    mode: str
    axis: str
    tuner: bool
    single: Validation
    averaged: Validation | None
    free_run: Validation | None
    free_run_averaged: Validation | None

    @property
    def validation(self) -> Validation:
        """The figure targets are judged on: the averages where there are repeats."""
        return self.averaged or self.single

    @property
    def free_run_metric(self) -> Metric | None:
        v = self.free_run_averaged or self.free_run
        return v.free_run if v is not None and v.free_run_applies else None

    def to_dict(self) -> dict[str, Any]:
        def d(v: Validation | None) -> Any:
            return None if v is None else v.to_dict()

        return {"key": self.key, "mode": self.mode, "axis": self.axis, "tuner": self.tuner,
                "single": d(self.single), "averaged": d(self.averaged), "free_run": d(self.free_run),
                "free_run_averaged": d(self.free_run_averaged)}


@dataclass(frozen=True, eq=False)
class HeldOut:
    """Every score on the held-out logs (``logs``: name -> SHA-256)."""

    scores: tuple[HeldOutScore, ...]
    logs: Mapping[str, str]
    roles: tuple[str, ...]

    def tuner_scores(self) -> list[HeldOutScore]:
        return [s for s in self.scores if s.tuner]

    def worst(self, metric: str = "closed_loop", modes: Sequence[str] | None = None) -> float | None:
        """The lowest R2 of the tuner's models (None if one diverged or none applies)."""
        vals = []
        for s in self.tuner_scores():
            if modes is not None and s.mode not in modes:
                continue
            if metric == "free_run":
                m = s.free_run_metric
                if m is None:
                    continue
            else:
                m = getattr(s.validation, metric)
            vals.append(m.r2 if m.r2 is not None else -math.inf)
        return min(vals) if vals else None

    def to_dict(self) -> dict[str, Any]:
        return {"logs": dict(self.logs), "roles": list(self.roles), "scores": [s.to_dict() for s in self.scores]}


def covers(key: str, model: Any) -> list[tuple[str, str]]:
    """The (mode, axis) pairs a model of ``key`` answers for: its mode (every
    mode for a unified model) and each of its outputs."""
    mode = key.split("/")[0]
    modes = MODES if mode == "unified" else (mode,)
    return [(m, a) for m in modes for a in model.output_names if a in AXES]


def score(models: Mapping[str, Any], tune_models: Mapping[str, str], dataset: Dataset,
          roles: Sequence[str] = ROLES) -> HeldOut:
    """Score ``models`` (key -> model) on ``dataset``'s tests of ``roles``;
    ``tune_models`` (``MODE/AXIS`` -> key) marks the tuner's."""
    out = []

    def val(model: Any, segs: Sequence[Segment], mode: str, axis: str) -> Validation | None:
        return validate(model, segs, mode, axis) if segs else None

    for key, model in models.items():
        for mode, axis in covers(key, model):
            segs = tuple(s for s in dataset.select(mode, axis) if s.role in roles)
            if not segs:
                continue
            output = tuple(s for s in segs if s.injection_point == "output")
            single = validate(model, segs, mode, axis)
            out.append(HeldOutScore(key, mode, axis, tune_models.get(f"{mode}/{axis}") == key, single,
                                    val(model, averaged(segs), mode, axis), val(model, output, mode, axis),
                                    val(model, averaged(output), mode, axis)))
    order = {m: i for i, m in enumerate(MODES)}
    out.sort(key=lambda s: (order.get(s.mode, 9), AXES.index(s.axis), not s.tuner, s.key))
    return HeldOut(tuple(out), dict(dataset.logs), tuple(roles))


def _r2(m: Metric | None) -> str:
    if m is None:
        return "-"
    return "diverged" if m.r2 is None else _fmt(m.r2, ".4f")


def table_rows(held: HeldOut) -> list[dict[str, str]]:
    """One row per model per mode/axis, the tuner's model first and marked *."""
    rows = []
    last = None
    for s in held.scores:
        v, one = s.validation, s.single
        first = (s.mode, s.axis) != last
        last = (s.mode, s.axis)
        if one.free_run_applies:
            fr = _r2(s.free_run_averaged.free_run) if s.free_run_averaged else "-"
            fr1 = _r2(s.free_run.free_run) if s.free_run else "-"
        else:
            fr = fr1 = INTEGRATING
        n_avg = len(s.averaged.segments) if s.averaged else 0
        rows.append({
            "mode": s.mode if first else "", "axis": s.axis if first else "",
            "model": s.key + (" *" if s.tuner else ""),
            "closed-loop R2": _r2(s.averaged.closed_loop) if s.averaged else "-",
            "closed-loop R2 single": _r2(one.closed_loop),
            "closed-loop RMSE": "-" if v.closed_loop.rmse is None else f"{v.closed_loop.rmse:.2e}",
            "free-run R2": fr, "free-run R2 single": fr1,
            "one-step R2 (weak)": _fmt(one.one_step.r2, ".4f"),
            "persistence R2": _fmt(one.persistence_r2, ".4f"),
            "tests": f"{len(one.segments)}" + (f" ({n_avg} averaged)" if n_avg else ""),
        })
    return rows


def markdown(held: HeldOut) -> str:
    """The held-out table as Markdown, with what it means."""
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for r in table_rows(held):
        lines.append("| " + " | ".join(r[c] for c in COLUMNS) + " |")
    logs = ", ".join(f"{k} ({v[:12]})" for k, v in held.logs.items())
    lines += ["", f"R2 and RMSE (rad) on the tests of {logs}, a flight none of these models was fitted on. "
              "closed-loop: the recorded setpoint and injected signal through the autopilot's PID with the "
              "gains that flew, around the model (what tuning relies on); free-run: the recorded plant input "
              f"alone, on the tests injected on the controller output ({INTEGRATING} in hover and "
              "transition). R2 over the averages of the repeated tests (N repeats: the gusts' variance "
              "divided by about N); \"single\": over every test on its own, pooled. one-step: measured "
              "regressors, beside persistence y(t) = y(t-1), which at 100 Hz scores about as well: it says "
              "little. * = the model the tuner uses (chosen on the training flight)."]
    return "\n".join(lines) + "\n"


__all__ = ["HeldOut", "HeldOutScore", "score", "covers", "table_rows", "markdown", "COLUMNS", "ROLES", "PRE_S"]
