"""The report of ``qpsil autotune --autopilot ardupilot``: ``DIR/report.md``
and a self-contained ``DIR/report.html``, laid out as the Python
autopilot's (:mod:`qpsil.report`): the flown result first (stock against
tuned on the firmware, per mode and axis, and the comparison with
ArduPilot's own tuners), the parameters pushed, then how they were found
(the model of ArduPilot's loops checked against the firmware, the tuning,
the identification, the collection), the stage times and the commands.

Every number is read from the files the stages left in ``DIR``
(``validate/validation.json``, ``compare/compare.json``, ``tune.json``,
``sysid.json``, ``collect/summary.json``, ``heldout/summary.json``), the
figures drawn from them into ``DIR/figures/``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Mapping

from ._text import number
from .report import align_tables, markdown_to_html

METRICS = (("overshoot_pct", "overshoot %", ".2f"), ("rise_time", "rise s", ".3f"),
           ("settling_time", "2 % settling s", ".3f"), ("steady_state_error", "steady error rad", ".4f"))


def _load(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _n(v: Any, spec: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "never" if spec.endswith("f") else "-"
    return number(v, spec)


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join(":---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out + [""]


def _settle(m: Mapping[str, Any]) -> str:
    v = m.get("settling_time")
    return "never" if v is None else number(v, ".3f")


# -- figures -----------------------------------------------------------------------------------------------------

def figures(out: Path) -> dict[str, Path]:
    """Step figures from the validation and comparison files (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    made: dict[str, Path] = {}
    folder = out / "figures"
    folder.mkdir(parents=True, exist_ok=True)
    val = _load(out / "validate" / "validation.json") or {}
    model_set = _model_set_steps(val)
    for a in val.get("axes", []):
        fig, ax = plt.subplots(figsize=(6.0, 3.2), dpi=110)
        for name, style in (("stock", "tab:gray"), ("tuned", "tab:blue")):
            s = a[name]
            ax.plot(s["t"], s["y"], color=style, label=f"{name}, flown")
            if s.get("y_model") is not None:
                ax.plot(s["t"], s["y_model"], color=style, ls="--", lw=1, label=f"{name}, model")
        m = model_set.get(f"{a['mode']}/{a['axis']}")
        if m is not None:
            ax.plot(m["t"], m["y"], color="tab:orange", lw=1, label="model's set before backing off, flown")
        made[f"validate/{a['mode']}/{a['axis']}"] = _finish(
            fig, ax, a["stock"]["amplitude"], a["axis"], f"ArduPilot {a['mode']} {a['axis']}: 0.2 rad step",
            folder / f"validate-{a['mode']}-{a['axis']}.png")
    cmp = _joined(out) or {}
    for axis in cmp.get("axes", []):
        fig, ax = plt.subplots(figsize=(6.0, 3.2), dpi=110)
        for row in cmp.get("rows", []):
            s = row.get("steps", {}).get(axis)
            if s:
                ax.plot(s["t"], s["y"], label=row["method"])
        made[f"compare/{axis}"] = _finish(fig, ax, 0.2, axis, f"hover {axis}: stock, qpsil and ArduPilot's tuners",
                                          folder / f"compare-{axis}.png")
    return made


def _finish(fig: Any, ax: Any, amp: float, axis: str, title: str, path: Path) -> Path:
    """A step figure's reference, its 2 % band, labels and legend; saved to ``path``, closed."""
    import matplotlib.pyplot as plt

    ax.axhline(amp, color="k", lw=0.6)
    ax.axhspan(0.98 * amp, 1.02 * amp, color="k", alpha=0.06)
    ax.set(xlabel="s after the step", ylabel=f"{axis} rad", title=title)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


# -- sections ----------------------------------------------------------------------------------------------------

def _result(out: Path, figs: Mapping[str, Path]) -> list[str]:
    val = _load(out / "validate" / "validation.json")
    if not val:
        return ["## Result", "", "(no validation yet)", ""]
    lines = ["## Result: stock against tuned, flown by ArduPlane SITL", "",
             "0.2 rad steps (QSTABILIZE in hover, FBWA in the held transition and in cruise), input shaping off, "
             "the JSBSim truth over 3 s after the onset ArduPilot's RC_CHANNELS showed; the tuned set pushed "
             "before take-off, verified. *better*: lower ITAE, 2 % settling and overshoot no worse.", ""]
    rows = []
    for a in val["axes"]:
        s, t = a["stock"]["metrics"], a["tuned"]["metrics"]
        cells = [f"{a['mode']}/{a['axis']}"]
        for key, _, spec in METRICS:
            cells.append(f"{_n(s.get(key), spec)} -> {_n(t.get(key), spec)}")
        cells += [f"{_n(s.get('itae'), '.4f')} -> {_n(t.get('itae'), '.4f')}", "better" if a["better"] else "not better"]
        rows.append(cells)
    lines += _table(["mode/axis"] + [lab for _, lab, _ in METRICS] + ["ITAE", "verdict"], rows)
    lines += [f"Pushed {len(val['pushed'])} parameters; the tuned flight flew them (read back from the vehicle).", ""]
    lines += _backoff(val)
    for key in sorted(figs):
        if key.startswith("validate/"):
            lines += [f"![{key}]({figs[key].relative_to(out).as_posix()})", ""]
    return lines


def _model_set_steps(val: Mapping[str, Any]) -> dict[str, Any]:
    """The tuned steps of the model's own set where a back-off flew another (mode/axis -> step)."""
    back = val.get("backoff") or {}
    moved = {label for g in back.get("groups", {}).values() for label in g["steps"]}
    return {f"{a['mode']}/{a['axis']}": a["tuned"] for a in back.get("model_axes", [])
            if f"{a['mode']}/{a['axis']}" in moved}


def _backoff(val: Mapping[str, Any]) -> list[str]:
    back = val.get("backoff")
    if not back:
        return []
    from .apbackoff import OVERSHOOT_PP, SETTLE_MARGIN

    lines = ["### Backed off in flight", "",
             "Where the model's set did not fly better than stock, its loop's parameters were moved from stock "
             "toward the model's set by bisection in probe flights (`lam` 0 = stock, 1 = the model's set; a probe "
             f"passes with overshoot within {OVERSHOOT_PP:g} point of stock's and 2 % settling "
             f"{100 * SETTLE_MARGIN:g} % under it: qpsil/apbackoff.py says why); the set that resulted is the tuned "
             "one above (`refined.toml`).", ""]
    rows = []
    model = {f"{a['mode']}/{a['axis']}": a for a in back.get("model_axes", [])}
    for key, g in back["groups"].items():
        flown = "; ".join(f"{label} {_n(model[label]['tuned']['metrics'].get('overshoot_pct'), '.2f')} % overshoot, "
                          f"{'better' if model[label]['better'] else 'not better'}" for label in g["steps"]
                          if label in model)
        rows.append([key, flown, _n(g["lam"], ".3g")])
    lines += _table(["loop", "the model's set flown", "kept lam"], rows)
    rows = []
    for p in back["probes"]:
        for key, lam in p["lam"].items():
            cells = []
            for label, st in p["steps"].items():
                if label not in back["groups"][key]["steps"] or st["metrics"] is None:
                    continue
                m = st["metrics"]
                cells.append(f"{label}: {_n(m.get('overshoot_pct'), '.2f')} %, rise {_n(m.get('rise_time'), '.3f')} s, "
                             f"settling {_n(m.get('settling_time'), '.3f')} s, ITAE {_n(m.get('itae'), '.4f')}")
            rows.append([p["name"], key, _n(lam, ".3g"), "; ".join(cells), "passed" if p["passed"][key] else "failed"])
    lines += _table(["probe", "loop", "lam", "flown", "result"], rows)
    conf = back.get("confirmations") or []
    said = []
    for i, c in enumerate(conf, start=1):
        part = ", ".join(f"{k} at {v:.3g} {'better' if c['better'][k] else 'not better'}" for k, v in c["lam"].items())
        said.append(f"flight {i}: {part}")
    lines.append("The refined set was then flown in a validation flight of its own, the tuned flight above (a "
                 "loop it did not show better steps down to the next lam that passed and flies again): "
                 + ("; ".join(said) if said else "-") + ".")
    return lines + [""]


def _joined(out: Path) -> dict[str, Any] | None:
    """compare.json beside stock and qpsil's validation (qpsil.aptuning.comparison)."""
    from .apcomparison import comparison

    cmp, val = _load(out / "compare" / "compare.json"), _load(out / "validate" / "validation.json")
    collect = [_load(out / n / "summary.json") for n in ("collect", "heldout")]
    if not cmp or not val or None in collect:
        return None
    return {**cmp, **comparison(cmp, val, collect)}  # type: ignore[arg-type]


def _comparison(out: Path, figs: Mapping[str, Path]) -> list[str]:
    cmp = _joined(out)
    if not cmp:
        return []
    lines = ["## Against ArduPilot's own tuners (hover)", "",
             "Each tuner in its own flight as ArduPilot documents it (QAUTOTUNE: mode 22 from QLOITER, land and "
             "disarm in it to save; QUIKTUNE: aux function 181, tune then save), the parameters it saved read "
             "back and flown on the same hover steps as stock and qpsil's. Tuning flight time: the time of the "
             "tuning manoeuvres (QAUTOTUNE: in the mode until *Success*; QUIKTUNE: start to *DONE*; qpsil: its "
             "hover tests in both collection flights and in any back-off flights, lead-ins included). *At least as "
             "good*: overshoot no more (as the table shows it, to 0.01 point) and 2 % settling no later, on both axes, "
             "with no more flight time.", ""]
    header = ["method"]
    for axis in cmp["axes"]:
        header += [f"{axis} overshoot %", f"{axis} rise s", f"{axis} 2 % settling s", f"{axis} steady error rad"]
    header += ["tuning flight s", "result"]
    rows = []
    for r in cmp["rows"]:
        cells = [r["method"]]
        for axis in cmp["axes"]:
            m = (r.get("steps", {}).get(axis) or {}).get("metrics")
            if m:
                cells += [_n(m.get("overshoot_pct"), ".2f"), _n(m.get("rise_time"), ".3f"), _settle(m),
                          _n(m.get("steady_state_error"), ".4f")]
            else:
                cells += ["-"] * 4
        cells += [_n(r.get("tune_s"), ".0f"), str(r.get("result", ""))]
        rows.append(cells)
    lines += _table(header, rows)
    verdicts = cmp.get("qpsil_at_least_as_good", {})
    for method, v in verdicts.items():
        if v is None:
            lines.append(f"- against {method}: it did not complete (see below)")
            continue
        per = ", ".join(f"{a}: overshoot {'ok' if x['overshoot'] else 'WORSE'}, settling "
                        f"{'ok' if x['settling'] else 'WORSE'}" for a, x in v["axes"].items())
        lines.append(f"- against {method}: {'at least as good' if v['all'] else 'NOT at least as good'} ({per}; "
                     f"flight time {'no more' if v['time'] else 'MORE'})")
    lines.append("")
    for key in sorted(figs):
        if key.startswith("compare/"):
            lines += [f"![{key}]({figs[key].relative_to(out).as_posix()})", ""]
    for r in cmp.get("methods", []):
        lines += [f"### {r['method']}", "", f"Result: {r['result']}; {_n(r.get('tune_s'), '.0f')} s tuning, "
                  f"{_n(r.get('flight_s'), '.0f')} s the whole flight."]
        if r.get("set"):
            lines.append("Set before the tune: " + ", ".join(f"`{k} = {v:g}`" for k, v in r["set"].items())
                         + " (docs/ardupilot.md says why).")
        if r.get("params"):
            lines.append("Saved: " + ", ".join(f"`{k}` {r['params_before'].get(k, float('nan')):.4g} -> {v:.4g}"
                                               for k, v in sorted(r["params"].items())))
        msgs = [m for m in r.get("messages", []) if "%" not in m][:12]
        if msgs:
            lines += ["", "Its messages: " + "; ".join(f"*{m}*" for m in msgs)]
        lines.append("")
    return lines


def _parameters(out: Path) -> list[str]:
    tune = _load(out / "tune.json")
    if not tune:
        return []
    val = _load(out / "validate" / "validation.json") or {}
    flown = val.get("pushed") or {}
    backed = bool(val.get("backoff"))
    rows = []
    for a in tune["axes"]:
        for k in a["keys"]:
            name = a["parameters"][k]
            lo, hi = a["bounds"][k]
            if backed:  # a loop backed off all the way is not pushed: the vehicle keeps its own value
                value = _n(flown[name], ".4g") if name in flown else f"{_n(a['stock'][k], '.4g')} (not pushed)"
                rows.append([name, _n(a["stock"][k], ".4g"), _n(a["pushed"][name], ".4g"), value, f"{lo:g}..{hi:g}"])
            else:
                rows.append([name, _n(a["stock"][k], ".4g"), _n(a["pushed"][name], ".4g"), f"{lo:g}..{hi:g}"])
    where = ("`refined.toml` holds them as `[params]` (`gains.toml`: the model's set, before backing off)" if backed
             else "`gains.toml` holds them as `[params]`")
    lines = ["## Parameters pushed", "", "Written with `qpsil push` (profile `ardupilot`: documented ranges, all or "
             f"nothing, each write verified by its echo); {where}.", ""]
    header = ["parameter", "stock"] + (["model's set"] if backed else []) + ["tuned", "DE bounds"]
    return lines + _table(header, rows)


def _check(out: Path) -> list[str]:
    val = _load(out / "validate" / "validation.json")
    if not val:
        return []
    lines = ["## The model of ArduPilot's loops against the firmware", "",
             "The stock flight's steps flown again by qpsil's model (the identified plant inside the firmware's "
             "structure, tuner/apcopter.py and tuner/apfixedwing.py, with the stock parameters): rise within "
             "10 %, overshoot within 10 % or 1 percentage point.", ""]
    rows = []
    for c in val["check"]["steps"]:
        rows.append([c["key"], _n(c.get("rise_flown"), ".3f"), _n(c.get("rise_model"), ".3f"),
                     _n(c.get("rise_error_pct"), "+.1f"), _n(c.get("overshoot_flown"), ".2f"),
                     _n(c.get("overshoot_model"), ".2f"), "ok" if c["ok"] else "outside"])
    lines += _table(["mode/axis", "rise flown s", "rise model s", "rise error %", "overshoot flown %",
                     "overshoot model %", "check"], rows)
    other = (_load(out / "modelcheck.json") or {}).get("sets", [])
    if other:
        lines += ["", "The same replay at the gains qpsil's tune and ArduPilot's tuners flew (not the issue's check, "
                  "which is on stock gains: how far the model holds where the gains were put).", ""]
        rows = []
        for g in other:
            for c in g["steps"]:
                rows.append([g["gains"], c["key"], _n(c.get("rise_flown"), ".3f"), _n(c.get("rise_model"), ".3f"),
                             _n(c.get("overshoot_flown"), ".2f"), _n(c.get("overshoot_model"), ".2f"),
                             _n(c.get("settling_flown"), ".3f"), _n(c.get("settling_model"), ".3f"),
                             "ok" if c["ok"] else "outside"])
        lines += _table(["gains", "mode/axis", "rise flown s", "rise model s", "overshoot flown %", "overshoot model %",
                         "2 % settling flown s", "2 % settling model s", "check"], rows)
    return lines


def _tuning(out: Path) -> list[str]:
    tune = _load(out / "tune.json")
    if not tune:
        return []
    s = tune["settings"]
    lines = ["## Tuning", "", f"DE/rand/1/bin, population {s['population']}, {s['generations']} generations, "
             f"F {s['mutation']}, CR {s['recombination']}, seed {s['seed']}; each candidate flies a "
             f"{s['amplitude']} rad step for {s['horizon_s']} s on the plant and on its variants (control "
             f"effectiveness, drift coupling) {', '.join('x%g/x%g' % tuple(v) for v in s['variants'][1:])} (the "
             "worst counts); the stock gains are one member of the first population (tuner/aptune.py says the "
             "cost).", ""]
    rows = []
    for a in tune["axes"]:
        for plant, p in a["predicted"].items():
            rows.append([f"{a['mode'] if a['mode'] == 'quad' else 'fw gains'}/{a['axis']}", plant,
                         _n(a["stock_cost"], ".3f"), _n(a["cost"], ".3f"),
                         _n(p["stock"]["overshoot_pct"], ".2f") + " -> " + _n(p["tuned"]["overshoot_pct"], ".2f"),
                         _n(p["stock"]["rise_time"], ".3f") + " -> " + _n(p["tuned"]["rise_time"], ".3f"),
                         _settle(p["stock"]) + " -> " + _settle(p["tuned"])])
    lines += _table(["tuned", "plant", "cost stock", "cost tuned", "predicted overshoot %", "predicted rise s",
                     "predicted 2 % settling s"], rows)
    return lines


def _identification(out: Path) -> list[str]:
    sysid = _load(out / "sysid.json")
    if not sysid:
        return []
    lines = ["## Identification", "", "Rate models per mode and axis (model.json), fitted on the training flight, "
             "scored on the held-out one (other signals, another seed): one step ahead on the rate, and the "
             "closed-loop replay of each held-out test through the model of ArduPilot's loop on the attitude.", ""]
    rows = []
    for r in sysid["rows"]:
        rows.append([r["key"] + (" **(chosen)**" if r["chosen"] else ""), r["candidate"],
                     f"{r['output']} <- {', '.join(r['inputs'])}", _n(r.get("one_step_r2"), ".5f"),
                     _n(r.get("one_step_rmse"), ".2e"), _n(r.get("closed_loop_r2"), ".3f"),
                     _n(r.get("closed_loop_min_r2"), ".3f"), _n(r.get("train_score"), ".3f")])
    lines += _table(["mode/axis", "model", "signals", "held-out 1-step R2", "RMSE rad/s", "closed-loop R2",
                     "worst test", "training score"], rows)
    for key, d in sysid.get("drift", {}).items():
        lines.append(f"- {key} drift (velocity from attitude): held-out one-step R2 {_n(d.get('one_step_r2'), '.5f')}")
    return lines + [""]


def _collection(out: Path) -> list[str]:
    lines = ["## Collection", ""]
    rows = []
    for name in ("collect", "heldout"):
        s = _load(out / name / "summary.json")
        if not s:
            continue
        kinds: dict[str, int] = {}
        for t in s.get("ardupilot_tests", []):
            k = f"{t.get('mode')} {t.get('signal')} ({t.get('kind', 'stick')})"
            kinds[k] = kinds.get(k, 0) + 1
        rows.append([name, _n(s.get("sim_time_s"), ".0f"), _n(s.get("wall_time_s"), ".1f"),
                     ", ".join(f"{v} x {k}" for k, v in kinds.items())])
    return lines + _table(["flight", "simulated s", "wall s", "tests"], rows)


def _stages(out: Path, records: Mapping[str, Any]) -> list[str]:
    backed = bool((_load(out / "validate" / "validation.json") or {}).get("backoff"))
    gains = "refined.toml" if backed else "gains.toml"
    rows = [[name, "skipped" if getattr(r, "skipped", False) else _n(getattr(r, "seconds", None), ".1f"),
             getattr(r, "summary", "")] for name, r in records.items()]
    lines = ["## Stages", ""] + _table(["stage", "wall s", "summary"], rows)
    return lines + ["Regenerate: `qpsil autotune --autopilot ardupilot --out DIR` (a rerun resumes; `--force STAGES` "
                    f"redoes stages); `qpsil push DIR/{gains} --profile ardupilot --to tcp:HOST:PORT` pushes the "
                    "set to a vehicle.", ""]




def build_markdown(out: Path, records: Mapping[str, Any]) -> str:
    figs = figures(out)
    lines = ["# qpsil autotune on ArduPilot's own loops", ""]
    for part in (_result(out, figs), _comparison(out, figs), _parameters(out), _check(out), _tuning(out),
                 _identification(out), _collection(out), _stages(out, records)):
        lines += part
    return align_tables("\n".join(lines))


def write_report(out: Path, records: Mapping[str, Any]) -> tuple[Path, Path]:
    md = build_markdown(out, records)
    md_path, html_path = out / "report.md", out / "report.html"
    md_path.write_text(md)
    html_path.write_text(markdown_to_html(md, out))
    return md_path, html_path


__all__ = ["write_report", "build_markdown", "figures"]
