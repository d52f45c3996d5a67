"""Identification of the plant ArduPilot flies, from the collection flights
(:mod:`qpsil.apcollect`), with the project's ARX and RBF-NNARX paths, judged
on the held-out flight.

Per mode and axis (:mod:`tuner.aploops` names the signals):

* **data**: each flight test of the training flight as one segment at the
  firmware's loop rate (:mod:`qpsil.apdata`), every signal a deviation from
  its mean over the last half second of the test's lead-in (level in the
  test's own mode; the segment starts there): the body rate, the plant's
  inputs (the mixer input recovered from the motors, the surface, in hover
  the body velocity of the tilt's drift);
* **candidates**: for each lag pair of :data:`ORDERS`, least-squares ARX
  on every test and the two-stage ARX
  (``arx-sweep``): the rate dynamics from the sweeps alone, then the drift
  term from what they leave of the stick doublets; in hover also the drift
  model (ARX, velocity from the attitude: the kinematics of a tilted hover,
  identified); in cruise roll the lateral ARX (``arx-lat``: the roll rate
  and the sideslip velocity together from aileron, rudder and roll,
  :attr:`tuner.aploops.AxisSpec.lateral`); then the paper's RBF-NNARX (5 Gaussian neurons, CT training,
  :func:`sysid.training.train_rbf`) on every test at the lags of the best
  linear candidate;
* **choice**: the candidate that best matches the training flight (the
  mean R2 of the closed-loop replay of its replayable tests, stick
  doublets and physics-side signals: the recorded setpoint and injected
  signal through qpsil's model of ArduPilot's loop, :mod:`tuner.aploops`,
  with the gains that flew, against the flown attitude; and of the free
  run of the rate from the recorded inputs of every test, the attitude
  integrated from it: :func:`free_run_r2`), simpler forms first within
  0.002. The free run is what exposes a model trained one
  step ahead that drifts on its own;
* **judged** on the held-out flight (another seed, other signals): one
  step ahead (the rate, the paper's Table 4 figure) and the closed-loop
  replay of each of its tests (the attitude: what tuning relies on).

Writes ``model.json`` (sysid's model file: ``MODE/AXIS`` the chosen rate
model, ``MODE/AXIS/drift`` the drift model, ``MODE/AXIS/arx-N-M`` and
``rbf-N-M`` every candidate, each with its scores) and returns the table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from sysid import modelfile
from sysid.arx import ArxModel, fit_arx
from sysid.errors import SysidError
from sysid.metrics import r2, rmse
from sysid.narx import RegressorLayout, free_run, one_step, signal_ranges
from sysid.rbf import RbfStructure
from sysid.training import train_rbf
from tuner import aploops
from tuner.apcopter import NarxPlant

from .apdata import FlightData

ORDERS = ((2, 2), (2, 3), (3, 3))
PRE_S = 0.5  # trim: the end of each test's lead-in, level in the test's own mode
TIE_R2 = 0.002


class IdentifyError(SysidError):
    """The collection flights cannot identify a mode/axis (names it and why)."""


@dataclass(frozen=True, eq=False)
class TestData:
    """One flight test as deviations at the loop rate (module doc).
    ``setpoint`` (N,) rad and ``injection`` (N,) (in the test's target
    units) are what the closed-loop replay flies; ``replayable`` is False
    for ArduPilot's own SystemID (its chirp is inside the firmware)."""

    mode: str
    axis: str
    signal: str
    kind: str
    t: np.ndarray
    signals: Mapping[str, np.ndarray]
    setpoint: np.ndarray
    injection: np.ndarray
    target: str | None
    airspeed: float
    params: Mapping[str, float]
    label: str

    @property
    def replayable(self) -> bool:
        return self.kind != "systemid"

    def arrays(self, outputs: Sequence[str], inputs: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
        return (np.stack([self.signals[n] for n in outputs], axis=1),
                np.stack([self.signals[n] for n in inputs], axis=1))


_SIGNALS = ("p", "q", "roll", "pitch", "vx", "vy", "vx_sq", "vy_sq", "aileron", "elevator", "rudder", "mix_roll",
            "mix_pitch")


def tests_of(flight: FlightData, *, modes: Sequence[str] = aploops.MODES, axes: Sequence[str] = aploops.AXES,
             kinds: Sequence[str] | None = None) -> list[TestData]:
    """The flight's tests of ``modes``/``axes`` as :class:`TestData` (steps
    excluded unless ``kinds`` names ``step``)."""
    data = flight.loop_rate()
    out = []
    for i, tst in enumerate(flight.tests):
        mode, axis, signal = tst.get("mode"), tst.get("axis"), tst.get("signal")
        kind = tst.get("kind") or ("step" if signal == "step" else "stick")
        if mode not in modes or axis not in axes:
            continue
        if (kinds is None and kind == "step") or (kinds is not None and kind not in kinds):
            continue
        start = float(tst["t_onset"] if kind in ("step", "stick") else tst["t_start"])
        t0 = start - PRE_S
        t1 = float(tst["t_end"]) + (0.5 if kind in ("systemid", "physics") else 0.0)
        w = data.window(t0, t1)
        pre = data.window(t0, start)
        if len(w.t) < 20 or len(pre.t) < 5:
            continue
        sig = {n: w.signal(n) - float(np.mean(pre.signal(n))) for n in _SIGNALS}
        setpoint = np.zeros(len(w.t))
        if kind == "step":
            setpoint[w.t >= float(tst["t_onset"])] = float(tst["amplitude_rad"])
        elif kind == "stick":
            for onset, demand in tst["demands"]:
                setpoint[w.t >= float(onset)] = float(demand)
        injection = w.injection.copy() if kind == "physics" else np.zeros(len(w.t))
        out.append(TestData(mode, axis, signal, kind, w.t - w.t[0], sig, setpoint, injection, tst.get("target"),
                            float(np.mean(pre.airspeed)), flight.params,
                            f"{Path(flight.path).parent.name} test {i + 1} ({mode} {axis} {signal} {kind})"))
    return out


# -- replay ---------------------------------------------------------------------------------------------------


def replay(sp: aploops.AxisSpec, rate_model: Any, test: TestData, *, drift: Any = None,
           gains: Mapping[str, float] | None = None, copter: Mapping[str, float] | None = None) -> Any:
    """The closed-loop model flying ``test`` as it was flown (its setpoint,
    injection and the gains of its flight, or ``gains``): a Response, one lane."""
    loop = aploops.build(sp, rate_model, test.params, drift=drift, airspeed=test.airspeed, copter=copter)
    inj = test.injection if np.any(test.injection) else None
    if inj is not None and sp.mode == "transition" and test.target == "mixer":
        return _replay_mixer(loop, test, gains)
    if inj is not None and sp.mode == "quad" and test.target == "surface":
        inj = None
    return loop.run(test.setpoint, gains, injection=inj, lanes=1)


def _replay_mixer(loop: Any, test: TestData, gains: Mapping[str, float] | None) -> Any:
    """A transition test injected on the lift motors: the signal rides on the
    multicopter rate loop's mixer output."""
    return loop.run(test.setpoint, gains, lanes=1, mixer_injection=test.injection)


def signals(model: Any) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """A model's output and input names."""
    return tuple(str(n) for n in model.output_names), tuple(str(n) for n in model.input_names)


def free_run_r2(sp: aploops.AxisSpec, rate_model: Any, test: TestData) -> float:
    """R2 of the rate the model simulates from the test's recorded inputs
    alone, its outputs fed back (-inf if it diverges). Where the model takes
    the attitude, it is the attitude integrated from the simulated rate, as
    in the loop: the attitude is the plant's state, not a recorded input. Fed
    the flown attitude instead, the forward-flight ARX models whose closed
    loops replay the held-out tests at R2 0.92-0.99 ran away (R2 -1e180 on
    the shared SITL's cruise roll): a small error in the attitude's
    coefficient that the integrated attitude corrects, the recorded one
    cannot."""
    outs, ins = signals(rate_model)
    y, u = test.arrays(outs, ins)
    k_rate = outs.index(sp.rate)
    if sp.attitude not in ins:
        f = free_run(rate_model, y, u)
        return float(np.ravel(r2(y[:, k_rate:k_rate + 1], f[:, k_rate:k_rate + 1]))[0]) if np.all(np.isfinite(f)) \
            else -math.inf
    plant = NarxPlant(rate_model, 1)
    k_att = ins.index(sp.attitude)
    dt = float(rate_model.dt)
    att = prev = 0.0
    sim = np.empty(len(y))
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(len(y)):
            out = plant.predict()
            rate = float(out[0, k_rate])
            att += 0.5 * dt * (rate + prev)
            prev = rate
            inputs = u[k:k + 1].copy()
            inputs[0, k_att] = att
            plant.push(out, inputs)
            sim[k] = rate
    return float(np.ravel(r2(y[:, k_rate:k_rate + 1], sim[:, None]))[0]) if np.all(np.isfinite(sim)) else -math.inf


def closed_loop_r2(sp: aploops.AxisSpec, rate_model: Any, test: TestData, *, drift: Any = None) -> float:
    """R2 of the replayed attitude against the flown one."""
    res = replay(sp, rate_model, test, drift=drift)
    y = test.signals[sp.attitude]
    yhat = res.attitude[0]
    if not np.all(np.isfinite(yhat)) or res.diverged[0]:
        return -math.inf
    return float(np.ravel(r2(y[:, None], yhat[:, None]))[0])


# -- fitting --------------------------------------------------------------------------------------------------


@dataclass
class Candidate:
    name: str
    kind: str
    ny: int
    nu: int
    model: Any
    train_cl: float = -math.inf
    scores: dict[str, Any] = field(default_factory=dict)


def _fit_two_stage(sp: aploops.AxisSpec, sweeps: Sequence[TestData], others: Sequence[TestData],
                   layout: RegressorLayout) -> Any:
    """ARX of the rate from the controls on the sweeps (the small-signal
    dynamics they carry up to the rate loop's band), then the coefficient
    of the slow term (hover: the drift; forward flight: the attitude) by
    least squares on what that model leaves of the other tests (the stick
    doublets: large, slow changes of attitude)."""
    ctrl = sp.controls
    small = fit_arx([t.arrays((sp.rate,), ctrl) for t in sweeps],
                    RegressorLayout((sp.rate,), ctrl, layout.ny, layout.nu, layout.dt))
    b = np.zeros((1, len(layout.input_names), layout.nu))
    b[:, :len(ctrl), :] = small.b
    c_drift = 0.0
    extra = sp.rate_inputs[len(ctrl):]  # the drift regressor (hover) or the attitude (forward flight)
    if extra:
        res, reg = [], []
        for t in others:
            y, u = t.arrays((sp.rate,), ctrl)
            pred = one_step(small, y, u)
            k = len(y) - len(pred)
            res.append(y[k:, 0] - pred[:, 0])
            reg.append(t.signals[extra[0]][k - 1:len(y) - 1])
        x, r = np.concatenate(reg), np.concatenate(res)
        c_drift = float(x @ r / (x @ x)) if float(x @ x) > 0 else 0.0
        b[0, len(ctrl), 0] = c_drift
    segs = [t.arrays((sp.rate,), layout.input_names) for t in list(sweeps) + list(others)]
    return ArxModel(layout, small.a, b, np.zeros(1), signal_ranges(layout, segs))


def _fit(kind: str, segments: list[tuple[np.ndarray, np.ndarray]], layout: RegressorLayout, seed: int) -> Any:
    if kind == "arx":
        return fit_arx(segments, layout)
    return train_rbf(segments, RbfStructure.paper(layout), seed).model


KINDS = ("arx-sweep", "arx", "arx-lat", "rbf")


def identify(sp: aploops.AxisSpec, train: Sequence[TestData], held: Sequence[TestData], *, seed: int = 0,
             kinds: Sequence[str] = KINDS, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Candidates (of ``kinds``), choice and held-out scores of one mode/axis (module doc)."""
    if not train:
        raise IdentifyError(f"{sp.key}: the training flight has no test on it")
    if not held:
        raise IdentifyError(f"{sp.key}: the held-out flight has no test on it")
    dt = 1.0 / float(train[0].params.get("SCHED_LOOP_RATE", 300.0))
    outs, ins = (sp.rate,), sp.rate_inputs
    segs = [t.arrays(outs, ins) for t in train]
    drift = None
    if sp.velocity:
        drift = fit_arx([t.arrays((sp.velocity,), (sp.attitude,)) for t in train],
                        RegressorLayout((sp.velocity,), (sp.attitude,), 1, 1, dt))
    sweeps = [t for t in train if t.signal == "sweep"]
    others = [t for t in train if t.signal != "sweep"]
    cands: list[Candidate] = []
    for kind in kinds:
        if (kind == "arx-sweep" and not (sweeps and others)) or (kind == "arx-lat" and sp.lateral is None):
            continue
        k_outs, k_ins = sp.lateral if kind == "arx-lat" else (outs, ins)  # type: ignore[misc]
        orders = ORDERS
        if kind == "rbf":  # one network, at the lags the best linear candidate chose (training one costs most)
            lin = [c for c in cands if c.model is not None and math.isfinite(c.train_cl)]
            best = max(lin, key=lambda c: c.train_cl) if lin else None
            orders = ((best.ny, best.nu),) if best else ORDERS[:1]
        for ny, nu in orders:
            name = f"{kind}-{ny}-{nu}"
            if progress:
                progress(f"{sp.key} {name}")
            try:
                layout = RegressorLayout(k_outs, k_ins, ny, nu, dt)
                if kind == "arx-sweep":
                    model = _fit_two_stage(sp, sweeps, others, layout)
                elif kind == "arx-lat":  # every output on every regressor: the roll rate and the sideslip together
                    model = fit_arx([t.arrays(k_outs, k_ins) for t in train], layout)
                else:
                    model = _fit(kind, segs, layout, seed)
            except (SysidError, ValueError, np.linalg.LinAlgError) as exc:
                cands.append(Candidate(name, kind, ny, nu, None, scores={"error": str(exc)}))
                continue
            c = Candidate(name, kind, ny, nu, model)
            cl = [closed_loop_r2(sp, model, t, drift=drift) for t in train if t.replayable]
            fr = [free_run_r2(sp, model, t) for t in train]
            c.train_cl = float(np.mean(cl + fr)) if cl or fr else -math.inf
            cands.append(c)
    usable = [c for c in cands if c.model is not None and math.isfinite(c.train_cl)]
    if not usable:
        why = "; ".join(f"{c.name}: {c.scores.get('error', c.train_cl)}" for c in cands)
        raise IdentifyError(f"{sp.key}: no candidate model flies the training tests ({why})")
    best_r2 = max(c.train_cl for c in usable)
    chosen = next(c for c in usable if c.train_cl >= best_r2 - TIE_R2)  # ARX first, low orders first
    for c in cands:
        if c.model is None:
            continue
        c.scores = score(sp, c.model, held, drift=drift)
        c.scores["train_score"] = c.train_cl
    return {"spec": sp, "candidates": cands, "chosen": chosen, "drift": drift,
            "drift_scores": score_drift(sp, drift, held) if drift is not None else {}}


def score(sp: aploops.AxisSpec, model: Any, held: Sequence[TestData], *, drift: Any = None) -> dict[str, Any]:
    """Held-out scores: one step ahead on the rate (R2, RMSE), the closed-loop
    replay of each replayable test (attitude R2, RMSE) and their mean."""
    ys, yh = [], []
    outs, ins = signals(model)
    k_rate = outs.index(sp.rate)
    for t in held:
        y, u = t.arrays(outs, ins)
        pred = one_step(model, y, u)
        ys.append(y[len(y) - len(pred):, k_rate:k_rate + 1])
        yh.append(pred[:, k_rate:k_rate + 1])
    y_all, p_all = np.concatenate(ys), np.concatenate(yh)
    tests = []
    for t in held:
        if not t.replayable:
            continue
        res = replay(sp, model, t, drift=drift)
        y = t.signals[sp.attitude]
        yhat = res.attitude[0]
        ok = bool(np.all(np.isfinite(yhat)) and not res.diverged[0])
        tests.append({"test": t.label, "closed_loop_r2": float(np.ravel(r2(y[:, None], yhat[:, None]))[0]) if ok
                      else None, "closed_loop_rmse": float(np.ravel(rmse(y[:, None], yhat[:, None]))[0]) if ok
                      else None})
    cl = [x["closed_loop_r2"] for x in tests]
    return {"one_step_r2": float(np.ravel(r2(y_all, p_all))[0]), "one_step_rmse": float(np.ravel(rmse(y_all, p_all))[0]),
            "closed_loop_r2": float(np.mean(cl)) if cl and None not in cl else None,
            "closed_loop_min_r2": float(min(cl)) if cl and None not in cl else None, "tests": tests,
            "samples": int(len(y_all))}


def score_drift(sp: aploops.AxisSpec, drift: Any, held: Sequence[TestData]) -> dict[str, Any]:
    ys, yh = [], []
    for t in held:
        y, u = t.arrays((sp.velocity,), (sp.attitude,))  # type: ignore[arg-type]
        pred = one_step(drift, y, u)
        ys.append(y[len(y) - len(pred):])
        yh.append(pred)
    y_all, p_all = np.concatenate(ys), np.concatenate(yh)
    return {"one_step_r2": float(np.ravel(r2(y_all, p_all))[0]), "one_step_rmse": float(np.ravel(rmse(y_all, p_all))[0])}


def save(path: Path, results: Sequence[Mapping[str, Any]], logs: Mapping[str, str], meta: Mapping[str, Any]) -> Path:
    """The model file (module doc)."""
    entries: dict[str, modelfile.ModelEntry] = {}
    for res in results:
        sp = res["spec"]
        ch = res["chosen"]
        entries[sp.key] = modelfile.ModelEntry(ch.model, {"candidate": ch.name}, dict(logs), ch.scores)
        if res["drift"] is not None:
            entries[f"{sp.key}/drift"] = modelfile.ModelEntry(res["drift"], {"kinematics": "velocity from attitude"},
                                                              dict(logs), res["drift_scores"])
        for c in res["candidates"]:
            if c.model is not None:
                entries[f"{sp.key}/{c.name}"] = modelfile.ModelEntry(c.model, {"kind": c.kind}, dict(logs), c.scores)
    return modelfile.save(path, entries, meta=meta)


__all__ = ["TestData", "tests_of", "identify", "score", "replay", "free_run_r2", "signals", "save", "IdentifyError",
           "ORDERS"]
