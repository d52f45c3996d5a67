"""ArduPilot's own tuners beside qpsil's tune of its loops: QAUTOTUNE and
QUIKTUNE, each tuned in its own flight as ArduPilot documents it (QAUTOTUNE:
mode 22 from QLOITER, then land and disarm in it, which saves; QUIKTUNE:
aux function 181 in QLOITER, middle position tunes, high saves), the
parameters it saved read back and flown on the same hover steps as the
stock and tuned sets of the validation (:func:`compare`); the comparison
table is :mod:`qpsil.apcomparison`'s (it judges, this module flies: a
change to the table does not refly the tuners).
"""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING, Any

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


__all__ = ["compare"]
