"""System identification from session logs to a model file, with the
paper's Table 4 and Figs. 14-16: what ``qpsil sysid`` and ``qpsil autotune``
run.

For every flight mode and axis with a sweep (training) and a doublet
(validation), on the same data (:mod:`sysid.dataset`):

* the per-mode RBF-NNARX model of one axis (``MODE/AXIS``: roll from
  roll_cmd), 5 Gaussian neurons by default. Unless ``ny``/``nu`` are given,
  the lags are chosen among :data:`DEFAULT_ORDERS` by the simulation
  error on the *training* sweep (:func:`training_score`: closed loop, and
  free run where it applies; the validation doublets stay unseen until
  scoring), as the paper chose its regressors by trial and error;
* the joint roll+pitch RBF model of the mode (``MODE/roll+pitch``, Table 3's
  six regressors with ny = 2, nu = 1), trained on both axes' sweeps;
* the unified RBF model of each axis across the three modes
  (``unified/AXIS``: the command and airspeed in, Gaussians gated on
  airspeed blending local linear models, :meth:`sysid.rbf.RbfStructure.scheduled`
  with its default neurons, one per regime), its lags chosen the same way
  among those the per-mode models chose;
* the ARX baseline with the per-mode model's lags, by least squares
  (``MODE/AXIS/arx``).

Each is scored on the validation doublets of every mode and axis it covers:

* one step ahead (measured regressors, what the paper's Table 4 reports),
  beside the persistence predictor y(t) = y(t-1);
* closed-loop simulation: the recorded attitude setpoint and injected test
  signal through the autopilot's own PID (:class:`tuner.closedloop.ClosedLoop`,
  the autopilot's limits and derivative filter) with the gains that flew,
  around the model, from the measured state at the segment start;
  compared with the flown attitude. This is what tuning relies on;
* open-loop free run from the recorded input alone, where the mode's
  attitude dynamics are stable on their own (:data:`FREE_RUN_MODES`: fixed
  wing). In hover and in a held transition the attitude integrates the
  command (no aerodynamic restoring moment to speak of), so any error in
  the model's gain becomes a drift: those cells read
  :data:`INTEGRATING` and the figure is kept for information only;
* training time (one fit) and prediction time per step (one regression
  vector per call), measured here (the numeric cores read no clock); they
  go into the report, not into the model file, which the same logs and
  seed reproduce byte for byte.

The recommendation for the tuner (per mode and axis, the model with the
best validation closed-loop R2, simpler forms first on a tie) is written to
the model file's ``meta.tune_models`` (:data:`tuner.tuning.MARKER_KEY`).
Any validation R2 below ``warn_r2`` (0.9) is a warning in the report and
in the file; a test during which the trim moved (an unsettled vehicle) is
a note.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from sysid import modelfile
from sysid.arx import fit_arx
from sysid.dataset import AXES, MODES, Dataset, Segment
from sysid.errors import DataError, SysidError
from sysid.metrics import r2
from sysid.narx import RegressorLayout, free_run, layout_of
from sysid.prefilter import DEFAULT_HIGHPASS_RAD_S, highpass
from sysid.rbf import RbfStructure
from sysid.training import CtSettings, train_rbf

from .sysid_scores import (
    FREE_RUN_MODES,
    INTEGRATING,
    Metric,
    Validation,
    closed_loop,
    prediction_time_us,
    validate,
)

#: Candidate (ny, nu) of the per-mode and unified models when none is given.
DEFAULT_ORDERS: tuple[tuple[int, int], ...] = ((2, 1), (2, 2), (3, 2))
#: The paper's lags (Table 3), used by the joint model unless told otherwise.
PAPER_ORDER = (2, 1)
#: Window of the training free runs in the lag selection, s (a doublet's length).
SELECT_WINDOW_S = 6.0
#: A trim that moves by more than this fraction of the command's spread, or
#: by more than this airspeed (m/s), during a test gets a note.
DRIFT_NOTE = 0.02
DRIFT_NOTE_AIRSPEED = 0.5
#: The paper's Table 4 (one step ahead): (R2, RMSE rad, mean computing time s).
PAPER_TABLE4: Mapping[tuple[str, str], tuple[float, float, float]] = MappingProxyType({
    ("quad", "pitch"): (0.956, 0.0046, 4.96e-3), ("quad", "roll"): (0.988, 0.0056, 4.96e-3),
    ("transition", "pitch"): (0.975, 0.0064, 4.97e-3), ("transition", "roll"): (0.957, 0.0116, 4.97e-3),
    ("fw", "pitch"): (0.996, 0.0032, 4.99e-3), ("fw", "roll"): (0.936, 0.0080, 4.99e-3)})
#: Order of preference on a tie in the recommendation (the simpler surrogate first).
SCOPE_RANK = {"per-mode": 0, "unified": 1, "joint": 2, "arx": 3, "paper": 4}
#: Closed-loop R2 closer than this count as a tie in the recommendation.
TIE = 0.002

#: progress(label, done, total): called before each model is fitted.
Progress = Callable[[str, int, int], None]


# -- options --------------------------------------------------------------------------


@dataclass(frozen=True)
class SysidOptions:
    """What to identify and how (validated once).

    ``modes``/``axes``: None = every mode/axis with training and validation
    data; ``n_hidden``: Gaussian neurons; ``ny``/``nu``: lags (None: chosen
    among ``orders`` by the training closed-loop error; the joint model
    then takes :data:`PAPER_ORDER`); ``seed``: training seed (k-means and
    sample order); ``joint``/``unified``/``arx``: fit those models too;
    ``ct``: CT training settings; ``warn_r2``: validation R2 below this is
    a warning; ``timing_steps``: simulated steps timed per model.
    """

    modes: tuple[str, ...] | None = None
    axes: tuple[str, ...] | None = None
    n_hidden: int = 5
    ny: int | None = None
    nu: int | None = None
    orders: tuple[tuple[int, int], ...] = DEFAULT_ORDERS
    seed: int = 0
    joint: bool = True
    unified: bool = True
    arx: bool = True
    paper: bool = True
    ct: CtSettings = CtSettings()
    warn_r2: float = 0.9
    timing_steps: int = 2000
    prefilter_rad_s: float = DEFAULT_HIGHPASS_RAD_S

    def __post_init__(self) -> None:
        for name, allowed in (("modes", MODES), ("axes", AXES)):
            v = getattr(self, name)
            if v is None:
                continue
            if isinstance(v, str):
                v = (v,)
            v = tuple(dict.fromkeys(v))
            bad = [x for x in v if x not in allowed]
            if bad or not v:
                raise SysidError(f"sysid {name}: {bad[0] if bad else 'none'!r} is not one of {', '.join(allowed)}")
            object.__setattr__(self, name, v)
        for name in ("n_hidden", "ny", "nu", "seed", "timing_steps"):
            v = getattr(self, name)
            if v is None and name in ("ny", "nu"):
                continue
            low = 0 if name == "seed" else 1
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise SysidError(f"sysid {name} must be an integer >= {low}, got {v!r}")
            object.__setattr__(self, name, int(v))
        orders = tuple((int(a), int(b)) for a, b in self.orders)
        if not orders or any(a < 1 or b < 1 for a, b in orders):
            raise SysidError(f"sysid orders must be (ny, nu) pairs >= 1, got {self.orders!r}")
        object.__setattr__(self, "orders", orders)
        if not isinstance(self.ct, CtSettings):
            raise SysidError(f"sysid ct must be a CtSettings, got {type(self.ct).__name__}")
        w = self.warn_r2
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(w):
            raise SysidError(f"sysid warn_r2 must be a number, got {w!r}")
        f = self.prefilter_rad_s
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not (math.isfinite(f) and 0 <= f <= 10):
            raise SysidError(f"sysid prefilter_rad_s must be 0 (off) .. 10 rad/s, got {f!r}")

    def candidate_orders(self) -> tuple[tuple[int, int], ...]:
        """The (ny, nu) to try: the given ones (a missing one filled from
        each candidate), else every candidate."""
        if self.ny is not None and self.nu is not None:
            return ((self.ny, self.nu),)
        out = [(self.ny or a, self.nu or b) for a, b in self.orders]
        return tuple(dict.fromkeys(out))

    def joint_order(self) -> tuple[int, int]:
        return (self.ny or PAPER_ORDER[0], self.nu or PAPER_ORDER[1])

    def to_dict(self) -> dict[str, Any]:
        return {"modes": list(self.modes) if self.modes else None, "axes": list(self.axes) if self.axes else None,
                "n_hidden": self.n_hidden, "ny": self.ny, "nu": self.nu, "orders": [list(o) for o in self.orders],
                "seed": self.seed, "joint": self.joint, "unified": self.unified, "arx": self.arx,
                "paper": self.paper,
                "ct": self.ct.to_dict(), "warn_r2": self.warn_r2, "prefilter_rad_s": self.prefilter_rad_s}


@dataclass(frozen=True, eq=False)
class FittedModel:
    """One identified model, how it was trained and how it scored.

    ``key``: its model-file key; ``scope``: "per-mode", "joint", "unified"
    or "arx"; ``mode``: a flight mode or "unified"; ``train_s``: wall time
    of the training call, s; ``predict_us``: wall time of one prediction
    (one regression vector per call), us; ``selection``: the lag orders tried and
    their training closed-loop R2; ``validation``: by ``MODE/AXIS``.
    """

    key: str
    kind: str
    scope: str
    mode: str
    model: Any
    train_s: float
    predict_us: float
    n_train: int
    training_segments: tuple[Segment, ...]
    selection: tuple[Mapping[str, Any], ...]
    validation: Mapping[str, Validation]

    @property
    def order(self) -> tuple[int, int]:
        return (self.model.ny, self.model.nu)

    def training_record(self, options: SysidOptions, ct: CtSettings | None) -> dict[str, Any]:
        """The model file's ``training`` of this model (read back by the tuner:
        ``damp`` and ``airspeed_mps``). No wall times: they measure the
        machine, not the model, and the same logs and seed must give the
        same file byte for byte (the gains file records its hash)."""
        segs = self.training_segments
        damp: Any
        airspeed: Any
        # Airspeed: the mean over every training sample (of the mode).
        def mean_airspeed(ss: Sequence[Segment]) -> float:
            return float(np.concatenate([x.airspeed for x in ss]).mean())

        if self.scope == "unified":
            damp = {f"{s.mode}/{s.axis}": float(s.damp[s.axis_index]) for s in segs}
            airspeed = {s.mode: mean_airspeed([x for x in segs if x.mode == s.mode]) for s in segs}
        else:
            outs = self.model.output_names
            damp = {a: float(segs[0].damp[AXES.index(a)]) for a in outs}
            if len(outs) == 1:
                damp = damp[outs[0]]
            airspeed = mean_airspeed(segs)
        rec: dict[str, Any] = {
            "method": "least squares (Eq. 21)" if self.kind == "arx" else "CT recursive prediction error (Eq. 25)",
            "scope": self.scope, "seed": options.seed, "n_samples": self.n_train, "segments": [s.label for s in segs],
            "trim": {s.label: {"roll": s.trim.y[0], "pitch": s.trim.y[1], "roll_cmd": s.trim.u[0],
                               "pitch_cmd": s.trim.u[1], "airspeed": s.trim.airspeed,
                               "window_s": [s.trim.start_s, s.trim.end_s]} for s in segs},
            "gains_flown": {s.label: {a: dict(zip(("kp", "ki", "kd"), s.gains[i].tolist()))
                                      for i, a in enumerate(AXES)} for s in segs},
            "damp": damp, "airspeed_mps": airspeed,
            "prefilter_rad_s": 0.0 if self.scope == "paper" else options.prefilter_rad_s,
        }
        if ct is not None:
            rec["settings"] = ct.to_dict()
        if self.selection:
            rec["selection"] = [{k: v for k, v in s.items() if k != "train_s"} for s in self.selection]
        return rec

    def scores_record(self, warnings: Sequence[str]) -> dict[str, Any]:
        return {"validation": {k: v.to_dict() for k, v in self.validation.items()},
                "warnings": [w for w in warnings if w.startswith(self.key + " ")]}


@dataclass(frozen=True)
class Recommendation:
    """The model the tuner should use for one mode/axis, and why."""

    mode: str
    axis: str
    key: str
    reason: str
    closed_loop_r2: float | None


@dataclass(frozen=True, eq=False)
class SysidReport:
    """Everything :func:`identify` produced (frozen)."""

    dataset: Dataset
    options: SysidOptions
    pairs: tuple[tuple[str, str], ...]
    models: tuple[FittedModel, ...]
    recommendations: tuple[Recommendation, ...]
    warnings: tuple[str, ...]
    stored_keys: tuple[str, ...]
    notes: tuple[str, ...] = ()

    def model(self, key: str) -> FittedModel:
        for m in self.models:
            if m.key == key:
                return m
        raise SysidError(f"no model {key!r} (have {', '.join(m.key for m in self.models)})")

    def candidates(self, mode: str, axis: str) -> list[tuple[FittedModel, Validation]]:
        """Every model scored on ``mode``/``axis``, per-mode first."""
        out = [(m, m.validation[f"{mode}/{axis}"]) for m in self.models if f"{mode}/{axis}" in m.validation]
        return sorted(out, key=lambda mv: (SCOPE_RANK[mv[0].scope], mv[0].key))

    def recommendation(self, mode: str, axis: str) -> Recommendation:
        for r in self.recommendations:
            if (r.mode, r.axis) == (mode, axis):
                return r
        raise SysidError(f"no recommendation for {mode}/{axis}")

    def tune_models(self) -> dict[str, str]:
        """``MODE/AXIS`` -> model key, for the model file's ``meta.tune_models``."""
        return {f"{r.mode}/{r.axis}": r.key for r in self.recommendations}

    def meta(self, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
        from tuner.tuning import MARKER_KEY, qpsil_version

        return {"tool": "qpsil sysid", "qpsil_version": qpsil_version(), "options": self.options.to_dict(),
                "logs": dict(self.dataset.logs), "pairs": [f"{m}/{a}" for m, a in self.pairs],
                MARKER_KEY: self.tune_models(),
                "recommendation": {f"{r.mode}/{r.axis}": {"key": r.key, "reason": r.reason}
                                   for r in self.recommendations},
                "warnings": list(self.warnings), "skipped": list(self.dataset.skipped),
                "notes": list(self.notes), **dict(extra or {})}

    def entries(self) -> dict[str, modelfile.ModelEntry]:
        """Model-file entries of the models that can be stored (see :attr:`stored_keys`)."""
        out = {}
        for m in self.models:
            if m.key not in self.stored_keys:
                continue
            ct = None if m.kind == "arx" else (CtSettings.paper() if m.scope == "paper" else self.options.ct)
            used = {s.log for s in m.training_segments}
            out[m.key] = modelfile.ModelEntry(
                m.model, m.training_record(self.options, ct),
                {k: v for k, v in self.dataset.logs.items() if k in used}, m.scores_record(self.warnings))
        return out

    def save(self, path: str | os.PathLike, meta: Mapping[str, Any] | None = None) -> Path:
        """Write the model file (atomically)."""
        return modelfile.save(path, self.entries(), meta=self.meta(meta))


# -- fitting --------------------------------------------------------------------------


def _data(segs: Sequence[Segment], outputs: tuple[str, ...], inputs: tuple[str, ...],
          prefilter_rad_s: float = 0.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Training data of each segment; with ``prefilter_rad_s`` the outputs
    and plant inputs (not the scheduling input) through the same zero-phase
    high-pass (:func:`sysid.prefilter.highpass`): the fit then explains what
    the excitation caused, not the trim that gusts move slowly."""
    out = [s.data(outputs, inputs) for s in segs]
    if prefilter_rad_s <= 0.0:
        return out
    cmd = [j for j, n in enumerate(inputs) if n.endswith("_cmd")]
    filtered = []
    for (y, u), s in zip(out, segs):
        u = u.copy()
        u[:, cmd] = highpass(u[:, cmd], s.dt, prefilter_rad_s)
        filtered.append((highpass(y, s.dt, prefilter_rad_s), u))
    return filtered


def _train(kind: str, layout: RegressorLayout, segs: Sequence[Segment], options: SysidOptions,
           structure: Callable[[RegressorLayout], RbfStructure] | None = None,
           ct: CtSettings | None = None, prefilter_rad_s: float | None = None) -> tuple[Any, float, int]:
    """(model, training wall time s, samples) for one layout."""
    data = _data(segs, layout.output_names, layout.input_names,
                 options.prefilter_rad_s if prefilter_rad_s is None else prefilter_rad_s)
    t0 = time.perf_counter()
    try:
        if kind == "arx":
            model = fit_arx(data, layout)
            n = sum(len(y) - layout.lag for y, _ in data)
        else:
            st = structure(layout) if structure else RbfStructure(layout, options.n_hidden)
            res = train_rbf(data, st, options.seed, ct or options.ct)
            model, n = res.model, res.n_samples
    except DataError as exc:
        raise DataError(f"{layout.output_names} from {', '.join(s.label for s in segs)}: {exc}") from None
    return model, time.perf_counter() - t0, n


def _windows_free_run_r2(model: Any, seg: Segment, window: int) -> float:
    """Free-run R2 of the test axis over consecutive windows of ``seg``, each
    started from the measured state (pooled over the windows)."""
    p = layout_of(model).lag
    j = model.output_names.index(seg.axis)
    y, u = seg.data(model.output_names, model.input_names)
    meas, sim = [], []
    for a in range(0, len(y) - window + 1, window):
        with np.errstate(over="ignore", invalid="ignore"):
            f = free_run(model, y[a:a + window], u[a:a + window])[p:, j]
        meas.append(y[a + p:a + window, j])
        sim.append(f)
    if not meas:
        return -math.inf
    v = float(r2(np.concatenate(meas), np.concatenate(sim)))
    return v if math.isfinite(v) else -math.inf


def training_score(model: Any, segs: Sequence[Segment]) -> float:
    """The lag-selection criterion: the worst simulation R2 on the training
    segments. Each segment's closed-loop simulation (what tuning relies
    on) and, in :data:`FREE_RUN_MODES`, its free run over
    :data:`SELECT_WINDOW_S` windows from measured states (the doublet's
    length; the whole sweep would only measure the drift of an almost
    integrating roll)."""
    vals = []
    window = int(round(SELECT_WINDOW_S / segs[0].dt)) if segs else 0
    for seg in segs:
        if seg.axis not in model.output_names:
            continue
        p = layout_of(model).lag
        j = model.output_names.index(seg.axis)
        try:
            sim, div = closed_loop(model, seg)
        except SysidError:
            return -math.inf
        v = float(r2(seg.signal_array(seg.axis)[p:], sim[:, j])) if not div else -math.inf
        vals.append(v if math.isfinite(v) else -math.inf)
        if seg.mode in FREE_RUN_MODES:
            vals.append(_windows_free_run_r2(model, seg, window))
    return float(min(vals)) if vals else -math.inf


def _fit_selected(kind: str, outputs: tuple[str, ...], inputs: tuple[str, ...], segs: Sequence[Segment],
                  orders: Sequence[tuple[int, int]], options: SysidOptions, dt: float,
                  structure: Callable[[RegressorLayout], RbfStructure] | None = None
                  ) -> tuple[Any, float, int, tuple[Mapping[str, Any], ...]]:
    """Fit one model per order and keep the best by training closed-loop R2."""
    tried = []
    best = None
    for ny, nu in orders:
        lay = RegressorLayout(outputs, inputs, ny, nu, dt)
        model, secs, n = _train(kind, lay, segs, options, structure)
        crit = training_score(model, segs) if len(orders) > 1 else math.nan
        tried.append({"ny": ny, "nu": nu, "training_score": crit if math.isfinite(crit) else None,
                      "train_s": secs})
        if best is None or (math.isfinite(crit) and crit > best[3] + 1e-12):
            best = (model, secs, n, crit if math.isfinite(crit) else -math.inf)
    assert best is not None
    for t in tried:
        t["chosen"] = (t["ny"], t["nu"]) == (best[0].ny, best[0].nu)
    return best[0], best[1], best[2], tuple(tried) if len(orders) > 1 else ()


def _key(mode: str, axis: str, variant: str = "") -> str:
    return f"{mode}/{axis}" + (f"/{variant}" if variant else "")


def _storable(key: str) -> bool:
    try:
        modelfile.check_key(key)
    except SysidError:
        return False
    return True


def identify(dataset: Dataset, options: SysidOptions = SysidOptions(), *,
             progress: Progress | None = None) -> SysidReport:
    """Fit, score and compare every model (see the module doc).

    DataError (one line, naming what is missing and where) when a requested
    mode or axis has no training or validation data.
    """
    pairs = dataset.check_modes(options.modes, options.axes)
    modes = tuple(dict.fromkeys(m for m, _ in pairs))
    axes = tuple(a for a in AXES if any(a == x for _, x in pairs))
    dt = dataset.dt
    jobs: list[tuple[str, Callable[[], FittedModel]]] = []
    fitted: dict[str, FittedModel] = {}

    def val_of(model: Any, covers: Sequence[tuple[str, str]]) -> dict[str, Validation]:
        return {f"{m}/{a}": validate(model, dataset.select(m, a, "validation"), m, a) for m, a in covers}

    def timing(model: Any, covers: Sequence[tuple[str, str]]) -> float:
        m, a = covers[0]
        return prediction_time_us(model, dataset.select(m, a, "validation")[0], options.timing_steps)

    def per_mode(mode: str, axis: str) -> Callable[[], FittedModel]:
        def run() -> FittedModel:
            segs = dataset.select(mode, axis, "train")
            model, secs, n, sel = _fit_selected("rbf", (axis,), (axis + "_cmd",), segs,
                                                options.candidate_orders(), options, dt)
            return FittedModel(_key(mode, axis), "rbf", "per-mode", mode, model, secs,
                               timing(model, [(mode, axis)]), n, segs, sel, val_of(model, [(mode, axis)]))
        return run

    def paper(mode: str, axis: str) -> Callable[[], FittedModel]:
        # The paper's literal network and training (Table 3, Eq. 25): raw
        # lags in, absolute output, no linear term, one online CT pass in
        # time order from zero output weights; beside the default for comparison.
        def run() -> FittedModel:
            segs = dataset.select(mode, axis, "train")
            ny, nu = options.joint_order()
            lay = RegressorLayout((axis,), (axis + "_cmd",), ny, nu, dt)
            model, secs, n = _train("rbf", lay, segs, options,
                                    lambda lay: RbfStructure.paper(lay, options.n_hidden), CtSettings.paper(),
                                    prefilter_rad_s=0.0)
            return FittedModel(_key(mode, axis, "paper"), "rbf", "paper", mode, model, secs,
                               timing(model, [(mode, axis)]), n, segs, (), val_of(model, [(mode, axis)]))
        return run

    def arx(mode: str, axis: str) -> Callable[[], FittedModel]:
        def run() -> FittedModel:
            segs = dataset.select(mode, axis, "train")
            ny, nu = fitted[_key(mode, axis)].order
            lay = RegressorLayout((axis,), (axis + "_cmd",), ny, nu, dt)
            model, secs, n = _train("arx", lay, segs, options)
            return FittedModel(_key(mode, axis, "arx"), "arx", "arx", mode, model, secs,
                               timing(model, [(mode, axis)]), n, segs, (), val_of(model, [(mode, axis)]))
        return run

    def joint(mode: str) -> Callable[[], FittedModel]:
        def run() -> FittedModel:
            segs = dataset.select(mode, None, "train")
            ny, nu = options.joint_order()
            lay = RegressorLayout(AXES, tuple(a + "_cmd" for a in AXES), ny, nu, dt)
            model, secs, n = _train("rbf", lay, segs, options)
            covers = [(mode, a) for a in AXES if (mode, a) in pairs]
            return FittedModel(_key(mode, "roll+pitch"), "rbf", "joint", mode, model, secs,
                               timing(model, covers), n, segs, (), val_of(model, covers))
        return run

    def unified(axis: str) -> Callable[[], FittedModel]:
        def run() -> FittedModel:
            segs = tuple(s for m in modes for s in dataset.select(m, axis, "train"))
            covers = [(m, axis) for m in modes if (m, axis) in pairs]

            def structure(lay: RegressorLayout) -> RbfStructure:
                # The core's default neuron count for a scheduled model (one
                # local model per regime), not the per-mode count.
                return RbfStructure.scheduled(lay, ("airspeed",))

            # Candidates: the lags the modes chose for themselves (the unified
            # model must do each mode's job), in the candidates' order.
            chosen = {fitted[_key(m, a)].order for m, a in covers}
            orders = tuple(o for o in options.candidate_orders() if o in chosen) or options.candidate_orders()
            model, secs, n, sel = _fit_selected("rbf", (axis,), (axis + "_cmd", "airspeed"), segs,
                                                orders, options, dt, structure)
            return FittedModel(_key("unified", axis), "rbf", "unified", "unified", model, secs,
                               timing(model, covers), n, segs, sel, val_of(model, covers))
        return run

    for mode, axis in pairs:
        jobs.append((f"{mode}/{axis} RBF", per_mode(mode, axis)))
        if options.arx:
            jobs.append((f"{mode}/{axis} ARX", arx(mode, axis)))
        if options.paper:
            jobs.append((f"{mode}/{axis} RBF paper", paper(mode, axis)))
    if options.joint:
        for mode in modes:
            if all(dataset.select(mode, a, "train") for a in AXES) and any((mode, a) in pairs for a in AXES):
                jobs.append((f"{mode}/roll+pitch RBF", joint(mode)))
    notes: list[str] = [n for m, a in pairs for seg in dataset.select(m, a) for n in _drift_note(seg)]
    for m in MODES:
        for a in AXES:
            have = {s.role for s in dataset.select(m, a)}
            if have and (m, a) not in pairs and (options.modes is None or m in options.modes) \
                    and (options.axes is None or a in options.axes):
                missing = "validation doublet" if "train" in have else "training sweep"
                notes.append(f"{m}/{a} not identified: the logs have no {missing} of it")
    if options.unified:
        for axis in axes:
            if len([m for m in modes if (m, axis) in pairs]) >= 2:
                jobs.append((f"unified/{axis} RBF", unified(axis)))
            else:
                notes.append(f"no unified {axis} model: it needs data from at least two modes")
    for i, (label, job) in enumerate(jobs):
        if progress is not None:
            progress(label, i, len(jobs))
        fm = job()
        fitted[fm.key] = fm
    if progress is not None:
        progress("done", len(jobs), len(jobs))
    models = tuple(fitted.values())
    stored = tuple(k for k in fitted if _storable(k))
    dropped = [k for k in fitted if k not in stored]
    if dropped:
        notes.append(f"not stored in the model file (it takes one model per MODE/AXIS key): {', '.join(dropped)}; "
                     f"their scores are in this report")
    recs = tuple(_recommend(models, mode, axis, stored) for mode, axis in pairs)
    # the paper-literal models are there for comparison: their scores are in the table
    warnings = tuple(w for m in models if m.scope != "paper" for w in _warnings(m, options.warn_r2))
    return SysidReport(dataset, options, pairs, models, recs, warnings, stored, tuple(notes))


def _drift_note(seg: Segment) -> list[str]:
    """A note when the trim moved noticeably during a test (an unsettled
    vehicle: the data hold a ramp the linear trim removal takes out)."""
    d = seg.trim.drift(seg.axis_index)
    if d is None:
        return []
    dy, du, dv = d
    spread = float(np.ptp(seg.u[:, seg.axis_index]))
    if abs(du) <= DRIFT_NOTE * spread and abs(dv) <= DRIFT_NOTE_AIRSPEED:
        return []
    return [f"{seg.label}: the trim moved during the test ({seg.axis}_cmd {du:+.4f}, {seg.axis} {dy:+.4f} rad, "
            f"airspeed {dv:+.2f} m/s from before to after it): the vehicle had not settled; the linear trim "
            f"removal takes the ramp out, a longer settle before the test avoids it"]


def _recommend(models: Sequence[FittedModel], mode: str, axis: str, stored: Sequence[str]) -> Recommendation:
    label = f"{mode}/{axis}"
    cands = [(m, m.validation[label]) for m in models if label in m.validation and m.key in stored]
    if not cands:
        raise SysidError(f"no stored model covers {label}")

    def cl(v: Validation) -> float:
        return v.closed_loop.r2 if v.closed_loop.r2 is not None else -math.inf

    best_r2 = max(cl(v) for _, v in cands)
    close = [(m, v) for m, v in cands if cl(v) >= best_r2 - TIE]
    m, v = min(close, key=lambda mv: (SCOPE_RANK[mv[0].scope], mv[0].key))
    others = ", ".join(f"{o.key} {_fmt(cl(w), '.4f')}" for o, w in cands if o is not m)
    why = (f"closed-loop R2 {_fmt(cl(v), '.4f')} on the validation doublets"
           + (f" (best within {TIE:g} of {best_r2:.4f}; simpler form preferred)" if cl(v) < best_r2 else " (best)")
           + (f"; others: {others}" if others else ""))
    return Recommendation(mode, axis, m.key, why, v.closed_loop.r2)


def _warnings(m: FittedModel, limit: float) -> list[str]:
    out = []
    for label, v in m.validation.items():
        checks = [("one-step", v.one_step), ("closed-loop", v.closed_loop)]
        if v.free_run_applies:
            checks.append(("free-run", v.free_run))
        for what, metric in checks:
            where = f"{m.key} ({_model_label(m)}) on the {label} doublets"
            if metric.r2 is None:
                out.append(f"{where}: the {what} simulation diverged")
            elif metric.r2 < limit:
                out.append(f"{where}: {what} R2 {metric.r2:.3f} is below {limit:g}")
    return out


# -- text ---------------------------------------------------------------------------


def _fmt(x: float | None, spec: str) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return format(x, spec)


def _model_label(m: FittedModel) -> str:
    ny, nu = m.order
    base = {"per-mode": "RBF", "joint": "RBF joint", "unified": "RBF unified", "arx": "ARX",
            "paper": "RBF paper-literal"}[m.scope]
    return f"{base} {ny}/{nu}"


TABLE_COLUMNS = ("mode", "axis", "model", "one-step R2", "one-step RMSE", "closed-loop R2", "closed-loop RMSE",
                 "free-run R2", "free-run RMSE", "persistence R2", "train", "predict/step",
                 "paper R2", "paper RMSE", "paper time")


def run(paths: Sequence[str | os.PathLike], out: str | os.PathLike, options: SysidOptions = SysidOptions(), *,
        ranges: Sequence[Any] = (), figures: str | os.PathLike | None = None,
        progress: Progress | None = None, meta: Mapping[str, Any] | None = None
        ) -> tuple[SysidReport, Path, list[Path]]:
    """Logs to model file (and figures): what ``qpsil sysid`` and
    ``qpsil autotune`` call. Returns (report, model file, figure paths)."""
    from .datasets import load_dataset

    ds = load_dataset(paths, ranges=ranges)
    report = identify(ds, options, progress=progress)
    path = report.save(out, meta)
    from .sysid_tables import write_figures

    figs = write_figures(report, figures) if figures is not None else []
    return report, path, figs


__all__ = ["SysidOptions", "Metric", "Validation", "FittedModel", "Recommendation", "SysidReport", "identify",
           "validate", "closed_loop", "prediction_time_us", "run",
           "PAPER_TABLE4", "DEFAULT_ORDERS", "FREE_RUN_MODES", "INTEGRATING"]
