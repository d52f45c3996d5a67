"""ArduPilot's own tuners beside qpsil's tune of its loops: QAUTOTUNE and
QUIKTUNE, each tuned in its own flight as ArduPilot documents it (QAUTOTUNE:
mode 22 from QLOITER, then land and disarm in it, which saves; QUIKTUNE:
aux function 181 in QLOITER, middle position tunes, high saves), the
parameters it saved read back and flown on the same hover steps as the
stock and tuned sets of the validation (:func:`compare`); the comparison
table (:func:`comparison`).
"""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING, Any, Mapping, Sequence

from tuner import apcopter

from .aptuning import _step_json

if TYPE_CHECKING:
    from .apautotune import ApAutotune


def _watch() -> tuple[str, ...]:
    names: list[str] = []
    for axis in ("roll", "pitch"):
        names += list(apcopter.param_names(axis).values())
    return tuple(dict.fromkeys(names))


def compare(run: "ApAutotune") -> dict[str, Any]:
    """QAUTOTUNE and QUIKTUNE (module doc): each one's tuning flight and its
    step flight (:func:`comparison` sets them beside stock and qpsil)."""
    from sil.scenario import toml_step

    from .apflights import SHAPING_OFF, flown_steps, fly, push_params_hook, steps_scenario

    o = run.opts
    axes = tuple(o.axes)
    steps_text = steps_scenario([("quad", a) for a in axes], seed=o.seed, horizon_s=o.horizon_s)
    watch = _watch()
    methods = []
    for method in o.compare:
        folder = run.path("compare", method)
        params = {"Q_AUTOTUNE_AGGR": float(o.qautotune_aggr)} if method == "qautotune" else {}
        head = (f'[scenario]\nname = "{method}"\ndescription = "ArduPilot\'s {method.upper()} on '
                f'{", ".join(axes)}, as its documentation runs it"\nseed = {o.seed}\n\n')
        if params:
            head += "[params]\n" + "".join(f"{k} = {v!r}\n" for k, v in params.items()) + "\n"
        body = toml_step("arm") + toml_step("takeoff", height_m=10.0) + toml_step("hover", duration_s=5.0)
        if method == "quiktune":
            body += toml_step("land")

        async def program(session: Any, method: str = method) -> None:
            if method == "qautotune":
                await session.qautotune(axes, watch=watch)
            else:
                await session.quiktune(axes, watch=watch)

        res = fly("tune", head + body, folder / "tune", seed=o.seed, ardupilot_bin=o.ardupilot_bin,
                  after_step={2: program}, status=run._status("compare"))
        summary = json.loads((folder / "tune" / "summary.json").read_text())
        runs = summary.get("ardupilot_tuning", [])
        info = runs[-1] if runs else {"ok": False, "result": "no tuning run recorded", "tune_s": math.nan}
        before, after = info.get("params_before", {}), info.get("params_after", {})
        changed = {k: v for k, v in after.items() if k in before and abs(v - before[k]) > 1e-9 * max(1.0, abs(v))}
        row: dict[str, Any] = {"method": method, "ok": bool(info.get("ok")), "result": info.get("result"),
                               "tune_s": float(info.get("tune_s", math.nan)), "flight_s": res.sim_time_s,
                               "params": changed, "params_before": before, "messages": info.get("messages", []),
                               "set": params, "steps": {}}
        if row["ok"]:
            pushed: dict[str, float] = {}
            fly("steps", steps_text, folder / "steps", seed=o.seed, ardupilot_bin=o.ardupilot_bin,
                extra_params=SHAPING_OFF, before_release=push_params_hook(changed, pushed),
                status=run._status("compare"))
            flown, _ = flown_steps(folder / "steps" / "session.mcap", horizon_s=o.horizon_s)
            row["steps"] = {s.axis: _step_json(s) for s in flown if s.mode == "quad"}
        methods.append(row)
    return {"axes": list(axes), "methods": methods}


def comparison(compare_doc: Mapping[str, Any], validation: Mapping[str, Any],
               collect: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The comparison table's rows: stock and qpsil from the validation
    flights (their hover steps fly the same scenario prefix as the
    baselines' step flights), then each of ArduPilot's tuners; and whether
    qpsil's tune is at least as good as each (:func:`_at_least`).
    ``collect``: the summaries of the two collection flights (qpsil's
    tuning flight time is their hover tests)."""
    from .apautotune import tests_time

    axes = list(compare_doc["axes"])
    ours = {a["axis"]: a for a in validation["axes"] if a["mode"] == "quad"}
    qpsil_row = {"method": "qpsil", "ok": True, "result": "identified and tuned on the model",
                 "tune_s": sum(tests_time(c) for c in collect), "tune_train_s": tests_time(collect[0]),
                 "flight_s": sum(float(c.get("sim_time_s", 0.0)) for c in collect),
                 "steps": {a: v["tuned"] for a, v in ours.items()}}
    stock_row = {"method": "stock", "ok": True, "result": "the shipped parameters", "tune_s": 0.0,
                 "steps": {a: v["stock"] for a, v in ours.items()}}
    methods = list(compare_doc["methods"])
    return {"axes": axes, "rows": [stock_row, qpsil_row] + methods,
            "qpsil_at_least_as_good": _at_least(qpsil_row, methods, axes)}


def _at_least(ours: Mapping[str, Any], methods: Sequence[Mapping[str, Any]], axes: Sequence[str]) -> dict[str, Any]:
    """On each axis: qpsil's overshoot and 2 % settling no worse than each
    baseline's that completed, and no more tuning flight time."""
    out: dict[str, Any] = {}
    for m in methods:
        if not m["ok"] or not m["steps"]:
            out[m["method"]] = None
            continue
        per = {}
        for a in axes:
            q, b = ours["steps"][a]["metrics"], m["steps"][a]["metrics"]
            settle_q, settle_b = q["settling_time"], b["settling_time"]
            settle_ok = (not math.isfinite(settle_b)) or (math.isfinite(settle_q) and settle_q <= settle_b + 1e-9)
            per[a] = {"overshoot": bool(q["overshoot_pct"] <= b["overshoot_pct"] + 1e-9), "settling": bool(settle_ok)}
        out[m["method"]] = {"axes": per, "time": bool(ours["tune_s"] <= m["tune_s"]),
                            "all": bool(all(v["overshoot"] and v["settling"] for v in per.values())
                                        and ours["tune_s"] <= m["tune_s"])}
    return out


__all__ = ["compare", "comparison"]
