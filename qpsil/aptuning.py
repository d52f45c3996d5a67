"""The tune, validate and compare stages of ``qpsil autotune --autopilot
ardupilot`` (:mod:`qpsil.apautotune`): what they compute from the models
and the flights.

* :func:`tune_all`: hover roll and pitch on their own plants, then the
  fixed-wing gains on the cruise and held-transition plants together (the
  transition flying the hover rate gains just tuned); the vehicle's gains
  are the baseline every prediction is compared with;
* :func:`validate`: the stock and the tuned step flights, each step beside
  qpsil's model of it (where a loop of the model's set does not fly better,
  backed off in probe flights and confirmed: :mod:`qpsil.apbackoff`,
  ``refined.toml``), and the model check against the firmware: on the
  stock flight the model's rise time within 10 % of the flown one and its
  overshoot within 10 % of the flown one or 1 percentage point, whichever
  is wider (an overshoot of a few tenths of a per cent is a few tenths of
  a milliradian on 0.2 rad: a relative band there measures nothing); a
  step that reaches 90 % in neither agrees on its rise;
(:mod:`qpsil.apcompare` flies ArduPilot's own tuners beside them.)

A verdict per mode and axis: *better* when the tuned step's ITAE is lower
and its 2 % settling time and overshoot are no worse (an overshoot within
0.5 percentage point of the stock one counts as no worse).
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

import numpy as np

from kernel import gainsfile
from kernel.files import write_text_atomic
from tuner import aploops, aptune

if TYPE_CHECKING:
    from .apautotune import ApAutotune, ApAutotuneOptions

RISE_TOL = 0.10
OVERSHOOT_TOL, OVERSHOOT_FLOOR_PP = 0.10, 1.0
OVERSHOOT_SAME_PP = 0.5
COMPARED = ("overshoot_pct", "rise_time", "settling_time", "steady_state_error", "itae")


def tune_all(models: Mapping[str, Mapping[str, Any]], params: Mapping[str, float], opts: "ApAutotuneOptions",
             airspeed: Mapping[str, Sequence[float]], *,
             progress: Callable[[str, int, int], None] | None = None) -> dict[str, Any]:
    """Every tuned mode/axis (module doc): ``params`` (ArduPilot name ->
    value, the set to push), ``json`` (the tune.json document), a summary."""
    settings = aptune.TuneSettings(population=opts.population, generations=opts.generations, seed=opts.seed,
                                   horizon_s=opts.horizon_s)
    out_params: dict[str, float] = {}
    doc: dict[str, Any] = {"settings": {"population": settings.population, "generations": settings.generations,
                                        "mutation": settings.mutation, "recombination": settings.recombination,
                                        "seed": settings.seed, "amplitude": settings.amplitude,
                                        "horizon_s": settings.horizon_s,
                                        "variants": [list(v) for v in settings.variants]},
                           "axes": []}
    summary = []
    tuned_quad: dict[str, dict[str, float]] = {}

    def speed(mode: str, default: float) -> float:
        v = [x for x in airspeed.get(mode, []) if math.isfinite(x) and x > 1.0]
        return float(np.mean(v)) if v else default

    def record(res: aptune.TuneResult, plants: Sequence[aptune.Plant]) -> None:
        out_params.update(res.params())
        doc["axes"].append({"mode": res.mode, "axis": res.axis, "keys": list(res.keys),
                            "parameters": {k: aptune.param_name(res.mode, res.axis, k) for k in res.keys},
                            "bounds": {k: list(v) for k, v in aptune.bounds(res.mode, res.axis).items()},
                            "stock": res.stock, "tuned": res.best, "pushed": res.params(), "cost": res.cost,
                            "stock_cost": res.stock_cost, "evaluations": res.evaluations,
                            "history": res.history.tolist(), "plants": [p.label for p in plants],
                            "predicted": {k: {"stock": v["stock"], "tuned": v["tuned"]}
                                          for k, v in res.predicted.items()},
                            "curves": {k: {"t": v["t"][::3].tolist(), "stock": v["stock_y"][::3].tolist(),
                                           "tuned": v["tuned_y"][::3].tolist()} for k, v in res.predicted.items()}})
        summary.append(f"{res.mode}/{res.axis} {res.stock_cost:.2f} -> {res.cost:.2f}")

    for axis in opts.axes:
        if "quad" not in opts.modes:
            break
        sp = aploops.spec("quad", axis)
        m = models[sp.key]
        plants = [aptune.Plant(aploops.build(sp, m["rate"], params, drift=m["drift"]), label="quad")]
        res = aptune.tune("quad", axis, plants, aptune.stock_values("quad", axis, params), settings,
                          progress=lambda g, n, c, a=axis: progress(f"quad/{axis}", g, n) if progress else None)
        tuned_quad[axis] = res.best
        record(res, plants)
    for axis in opts.axes:
        plants = []
        for mode in ("fw", "transition"):
            if mode not in opts.modes:
                continue
            sp = aploops.spec(mode, axis)
            m = models[sp.key]
            copter = aptune.copter_rate_gains(params, axis, tuned_quad.get(axis)) if mode == "transition" else None
            v = speed(mode, opts.hold_airspeed_mps if mode == "transition" else 18.0)
            plants.append(aptune.Plant(aploops.build(sp, m["rate"], params, airspeed=v, copter=copter), label=mode))
        if not plants:
            continue
        res = aptune.tune("fw", axis, plants, aptune.stock_values("fw", axis, params), settings,
                          progress=lambda g, n, c, a=axis: progress(f"fw/{axis}", g, n) if progress else None)
        record(res, plants)
    doc["params"] = out_params
    return {"params": out_params, "json": doc, "summary": ", ".join(summary)}


# -- validation ---------------------------------------------------------------------------------------------------

def model_check(flown: Mapping[str, float], model: Mapping[str, float] | None) -> dict[str, Any]:
    """Rise within 10 % and overshoot within max(10 %, 1 point) (module doc)."""
    if model is None:
        return {"ok": False, "why": "the model diverged"}
    r_f, r_m = flown["rise_time"], model["rise_time"]
    o_f, o_m = flown["overshoot_pct"], model["overshoot_pct"]
    both_slow = not math.isfinite(r_f) and not math.isfinite(r_m)  # neither reaches 90 % in the horizon
    rise_ok = both_slow or (math.isfinite(r_f) and math.isfinite(r_m) and abs(r_m - r_f) <= RISE_TOL * r_f)
    o_band = max(OVERSHOOT_TOL * o_f, OVERSHOOT_FLOOR_PP)
    os_ok = abs(o_m - o_f) <= o_band
    return {"ok": bool(rise_ok and os_ok), "rise_flown": r_f, "rise_model": r_m,
            "rise_error_pct": 100.0 * (r_m - r_f) / r_f if r_f and math.isfinite(r_f) else None,
            "overshoot_flown": o_f, "overshoot_model": o_m, "overshoot_band_pp": o_band,
            "rise_ok": bool(rise_ok), "overshoot_ok": bool(os_ok)}


def verdict(stock: Mapping[str, float], tuned: Mapping[str, float], *, overshoot_pp: float = OVERSHOOT_SAME_PP,
            settle_margin: float = 0.0) -> bool:
    """Tuned better than stock (module doc); ``overshoot_pp``: the overshoot
    allowance, points; ``settle_margin``: the fraction of stock's 2 %
    settling the tuned step must settle under (the back-off's probes ask
    for margins, :mod:`qpsil.apbackoff`)."""
    def le(a: float, b: float) -> bool:
        return (not math.isfinite(b)) or (math.isfinite(a) and a <= (1.0 - settle_margin) * b + 1e-9)
    return bool(tuned["itae"] < stock["itae"] and le(tuned["settling_time"], stock["settling_time"])
                and tuned["overshoot_pct"] <= stock["overshoot_pct"] + overshoot_pp)


def _step_json(s: Any) -> dict[str, Any]:
    return {"metrics": dict(s.metrics), "predicted": dict(s.predicted) if s.predicted else None,
            "amplitude": s.amplitude, "t": s.t[::3].tolist(), "y": s.y[::3].tolist(),
            "y_model": s.y_model[::3].tolist() if s.y_model is not None else None}


def validate(run: "ApAutotune", models: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """Fly the stock and the tuned step flights, backing off in flight the
    loops the model's set did not fly better (:mod:`qpsil.apbackoff`,
    unless ``--no-refine``: probes, then the refined set confirmed in a
    flight of its own, written to ``refined.toml``); the validation document."""
    from . import apbackoff
    from .apautotune import tests_time
    from .apflights import SHAPING_OFF, flown_steps, fly, push_gains_hook, steps_scenario

    o = run.opts
    steps = [(m, a) for m in o.modes for a in o.axes]
    text = steps_scenario(steps, seed=o.seed, horizon_s=o.horizon_s)
    gains = gainsfile.load(run.path("gains.toml"))
    run.path("refined.toml").unlink(missing_ok=True)
    for stale in ("model", "backoff"):
        shutil.rmtree(run.path("validate", stale), ignore_errors=True)
    flights: dict[str, Any] = {}
    folders: dict[str, Path] = {}  # flight name -> where its logs are now
    flown: dict[str, list[Any]] = {}

    def fly_set(name: str, folder: Path, gains_file: gainsfile.GainsFile | None
                ) -> tuple[list[Any], dict[str, float], dict[str, float]]:
        pushed: dict[str, float] = {}
        hook = push_gains_hook(gains_file, pushed) if gains_file is not None else None
        flights[name] = fly(name, text, folder, seed=o.seed, ardupilot_bin=o.ardupilot_bin,
                            extra_params=SHAPING_OFF, before_release=hook, status=run._status("validate"))
        folders[name] = folder
        got, params = flown_steps(folder / "session.mcap", horizon_s=o.horizon_s, models=models)
        for k, v in pushed.items():
            have = params.get(k)
            if have is None or abs(float(np.float32(have)) - float(np.float32(v))) > 1e-6 * max(1.0, abs(v)):
                raise RuntimeError(f"the {name} flight flew {k} = {have}, not the {v:g} pushed")
        return got, params, pushed

    def move(name: str, new: str, folder: Path) -> None:
        shutil.move(str(folders.pop(name)), str(folder))
        flights[new], folders[new] = flights.pop(name), folder

    flown["stock"], stock_params, _ = fly_set("stock", run.path("validate", "stock"), None)
    flown["tuned"], _, pushed = fly_set("tuned", run.path("validate", "tuned"), gains)
    axes, checks = _judged(steps, flown, run)
    backoff = None
    moving = apbackoff.failing(apbackoff.groups(steps, gains.params), axes) if o.refine else []
    if moving:
        model_axes = axes
        move("tuned", "model", run.path("validate", "model"))
        stock_steps = {s.label: s.metrics for s in flown["stock"]}
        hover_s = tests_time(_summary(folders["model"]))  # the model's set's flight decided to back off

        def fly_probe(name: str, values: Mapping[str, float], _steps: Any) -> dict[str, Mapping[str, float]]:
            # the whole validation flight, not only the group's steps: each step starts where
            # the validation flight starts it, after the tests before it
            nonlocal hover_s
            folder = run.path("validate", "backoff", name)
            folder.mkdir(parents=True, exist_ok=True)
            write_text_atomic(folder / "gains.toml", gainsfile.dumps((), _provenance(gains, name), values))
            got, _, _ = fly_set(name, folder, gainsfile.load(folder / "gains.toml"))
            hover_s += tests_time(_summary(folder))
            return {s.label: s.metrics for s in got}

        def fly_confirm(attempt: int, values: Mapping[str, float]) -> list[dict[str, Any]]:
            nonlocal axes, checks, pushed, hover_s
            if attempt:  # the confirmation that stepped down stays beside the probes, its flight time counted
                move("tuned", f"confirm-{attempt}", run.path("validate", "backoff", f"confirm-{attempt}"))
                hover_s += tests_time(_summary(folders[f"confirm-{attempt}"]))
            refined = run.path("refined.toml")
            if values:
                write_text_atomic(refined, gainsfile.dumps((), _provenance(gains, "refined in flight"), values))
            else:  # every tuned parameter back at the vehicle's own: nothing to push
                refined.unlink(missing_ok=True)
            flown["tuned"], _, pushed = fly_set("tuned", run.path("validate", "tuned"),
                                                gainsfile.load(refined) if values else None)
            axes, checks = _judged(steps, flown, run)
            return axes

        tuned_params = dict(gains.params)
        _, backoff = apbackoff.search(moving, stock_params, tuned_params, stock_steps, fly_probe)
        apbackoff.confirm(moving, stock_params, tuned_params, backoff, fly_confirm)
        backoff.update(model_axes=model_axes, hover_tests_s=hover_s)
    return {"axes": axes, "pushed": pushed, "improved": sum(a["better"] for a in axes),
            "backoff": backoff,
            "check": {"ok": all(c["ok"] for c in checks), "quad_ok": all(c["ok"] for c in checks
                                                                        if c["key"].startswith("quad")),
                      "steps": checks},
            "flights": {n: {"sim_time_s": r.sim_time_s, "wall_time_s": r.wall_time_s,
                            "log": str(folders[n] / "session.mcap")} for n, r in flights.items()}}


def _summary(folder: Path) -> dict[str, Any]:
    return json.loads((folder / "summary.json").read_text())


def _provenance(gains: gainsfile.GainsFile, how: str) -> dict[str, Any]:
    return {**{k: v for k, v in gains.provenance.items() if isinstance(v, (str, int, float))}, "backoff": how}


def _judged(steps: Sequence[tuple[str, str]], flown: Mapping[str, Sequence[Any]], run: "ApAutotune"
            ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Per mode/axis the stock and tuned steps, the verdict and the model check (on the stock flight)."""
    axes, checks = [], []
    for mode, axis in steps:
        pick = {n: next((s for s in flown[n] if s.mode == mode and s.axis == axis), None) for n in ("stock", "tuned")}
        if pick["stock"] is None or pick["tuned"] is None:
            raise RuntimeError(f"the validation flights have no {mode}/{axis} step (logs in {run.path('validate')})")
        s, t = pick["stock"], pick["tuned"]
        check = model_check(s.metrics, s.predicted)
        check["key"] = f"{mode}/{axis}"
        checks.append(check)
        axes.append({"mode": mode, "axis": axis, "stock": _step_json(s), "tuned": _step_json(t),
                     "better": verdict(s.metrics, t.metrics),
                     "improvement_pct": {m: _improvement(s.metrics[m], t.metrics[m]) for m in COMPARED}})
    return axes, checks


def _improvement(stock: float, tuned: float) -> float | None:
    if not (math.isfinite(stock) and math.isfinite(tuned)) or abs(stock) < 1e-12:
        return None
    return 100.0 * (abs(stock) - abs(tuned)) / abs(stock)


__all__ = ["tune_all", "validate", "model_check", "verdict", "COMPARED"]
