"""Report sections on the tuning's quality (:mod:`qpsil.report` lists them):
the flown steps against the targets and the QAUTOTUNE anchor, the methods
flown side by side, the model's predictions against the flights, and the
bounds, margins and cost terms behind each tuned gain. Each is a function
of the report's :class:`qpsil.report.Context` returning Markdown lines."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Mapping

from qpsil.comparison import COMPARED, PAPER_IMPROVEMENT_PCT, PAPER_NOTE

from ._text import number

if TYPE_CHECKING:
    from .report import Context

LABEL = {"overshoot_pct": "overshoot %", "rise_time": "rise s", "peak_time": "peak s",
         "settling_time": "2 % settling s", "steady_state_error": "steady error %"}
#: The issue's targets for the tuned 0.2 rad steps flown in the SIL, and
#: the anchor: ArduPilot QAUTOTUNE on its own SITL quadplane, 0.2 rad hover
#: steps, input shaping off (issue 14).
HOVER_TARGET = {"overshoot_pct": 2.0, "settling_time": 0.5, "steady_state_error": 2.0}
FORWARD_SETTLING_S = 1.0
QAUTOTUNE = {"roll": {"overshoot_pct": 0.6, "rise_time": 0.20, "settling_time": 0.33},
             "pitch": {"overshoot_pct": 0.2, "rise_time": 0.21, "settling_time": 0.38}}


def _value(metrics: Mapping[str, Any], m: str, amplitude: float) -> str:
    """A metric as shown: steady error in % of the step; a time never reached is "never"."""
    v = metrics.get(m)
    if m == "steady_state_error":
        return number(None if v is None else 100.0 * v / amplitude, "+.2f")
    return number(v, ".3f", none="never")  # overshoot too: three decimals, as the validation table


def result_table(c: Context) -> list[str]:
    """manual, tuned and the change per mode/axis and metric, with honest means."""
    from .report import _table

    val = c.validation
    results = val.get("results", [])
    if not results:
        return []
    A = float(val.get("amplitude_rad") or 0.2)
    base = val.get("baseline")
    rows = []
    for r in results:
        row = [f"{r['mode']}/{r['axis']}"]
        for m in COMPARED:
            imp = r["improvement_pct"].get(m)
            change = number(imp, "+.1f") + " %" if imp is not None else r["verdicts"].get(m, "")
            row.append(f"{_value(r['baseline']['metrics'], m, A)} → {_value(r['tuned']['metrics'], m, A)} "
                       f"({change})")
        losses = r.get("losses", [])
        row.append("better on all five" if not losses else "not better: " + ", ".join(LABEL[m] for m in losses))
        rows.append(row)
    mean, count = val.get("mean_improvement_pct", {}), val.get("mean_improvement_count", {})
    rows.append(["**mean change**"] + [
        f"**{number(mean.get(m), '+.1f')} %** over {count.get(m, 0)} of {len(results)}"
        + (f" (paper {PAPER_IMPROVEMENT_PCT[m]:.1f} %)" if m in PAPER_IMPROVEMENT_PCT else "")
        for m in COMPARED] + [""])
    everywhere = val.get("beats_baseline")
    lines = [(f"**The tuned gains beat the {base} gains on every metric shown, in every mode/axis.**" if everywhere
              else f"**The tuned gains do not beat the {base} gains on every metric everywhere**: the last column "
                   "says where not."), "",
             _table(["mode/axis"] + [LABEL[m] for m in COMPARED] + ["verdict"], rows), "",
             f"Each cell: {base} → tuned (change, positive is better; where there is no percentage, the verdict: "
             f"a time never reached within the {val.get('horizon_s', 4):g} s window is worse than any time). "
             "Means leave out 0 → 0 (no overshoot either way) and never-reached values, and say how many "
             "mode/axes they cover. Steady error: the mean error over the last quarter of the window, % of the "
             "step. Peak time of a response without overshoot is the time of its highest sample on a flat top: "
             f"it says little. The paper's figures are not the same experiment: {PAPER_NOTE}.", ""]
    return lines


def targets(c: Context) -> list[str]:
    """The tuned steps against the issue's targets, beside the QAUTOTUNE anchor."""
    from .report import _table

    val = c.validation
    results = val.get("results", [])
    if not results:
        return []
    A = float(val.get("amplitude_rad") or 0.2)
    rows = []
    for r in results:
        t = r["tuned"]["metrics"]
        anchor = QAUTOTUNE.get(r["axis"]) if r["mode"] == "quad" else None
        if r["mode"] == "quad":
            ok = [_meets(t.get("overshoot_pct"), HOVER_TARGET["overshoot_pct"]),
                  _meets(t.get("settling_time"), HOVER_TARGET["settling_time"]),
                  _meets(None if t.get("steady_state_error") is None else abs(100 * t["steady_state_error"] / A),
                         HOVER_TARGET["steady_state_error"])]
            target = "overshoot ≤ 2 %, settling ≤ 0.5 s, steady error ≤ 2 %"
        else:
            ok = [_meets(t.get("settling_time"), FORWARD_SETTLING_S)]
            target = "settling ≤ 1.0 s"
        rows.append([f"{r['mode']}/{r['axis']}", _value(t, "overshoot_pct", A), _value(t, "rise_time", A),
                     _value(t, "settling_time", A), _value(t, "steady_state_error", A), target,
                     "met" if all(ok) else "**not met**",
                     "-" if anchor is None else f"{anchor['overshoot_pct']:g} % / {anchor['rise_time']:.2f} s / "
                                                f"{anchor['settling_time']:.2f} s"])
    return ["## The tuned steps against the targets", "",
            _table(["mode/axis", "overshoot %", "rise s", "2 % settling s", "steady error %", "target", "",
                    "QAUTOTUNE (overshoot / rise / settling)"], rows), "",
            f"Flown in the SIL in {_air(c)}, {A:g} rad steps held for the window{_repeats(results)}. "
            "The anchor: ArduPilot's "
            "QAUTOTUNE on ArduPilot's own SITL quadplane, 0.2 rad hover steps with input shaping off: another "
            "airframe (no wing in hover, so none of the sideslip roll moment that makes this quadplane's hover "
            "roll sag) and a cascade of angle and rate loops instead of qpsil's one PID per axis.", ""]


def _repeats(results: list[dict[str, Any]]) -> str:
    n = max((int(r["tuned"].get("repeats", 1)) for r in results), default=1)
    return "" if n <= 1 else (f", each the mean of {n} flown steps (the gusts alone move the attitude by more "
                              "than the 2 % band: qpsil.ensemble)")


def _air(c: Context) -> str:
    """The air and sensors the validation flew with, from its own scenario file."""
    import tomllib

    try:
        wind = tomllib.loads((c.out / "validate" / "validate.toml").read_text()).get("wind", {})
    except (OSError, tomllib.TOMLDecodeError):
        return "the air of the validation scenario (its file is missing)"
    level = str(wind.get("turbulence", "none"))
    air = "calm air" if level == "none" else f"{level} MIL-F-8785C turbulence"
    return f"{air} with {c.opts.sensors} sensors (the autopilot flies its estimate; the metrics are of it)" \
        if c.opts.sensors == "typical" else f"{air} with ideal sensors"


def _meets(value: Any, limit: float) -> bool:
    return value is not None and float(value) <= limit


def methods_flown(c: Context) -> list[str]:
    """manual, Ziegler-Nichols, the ARX design and DE, each flown in the SIL."""
    from .report import _table

    val = c.validation
    results = val.get("results", [])
    if not results:
        return []
    A = float(val.get("amplitude_rad") or 0.2)
    flown: dict[str, dict[str, Any]] = {"manual": {}, "de": {}}
    for r in results:
        label = f"{r['mode']}/{r['axis']}"
        flown["manual"][label] = r["baseline"]
        flown["de"][label] = r["tuned"]
    notes: dict[str, str] = {}
    for mf in val.get("methods", []):
        flown[mf["method"]] = {k: v for k, v in mf["steps"].items()}
        notes.update({f"{mf['method']} {k}": v for k, v in mf.get("notes", {}).items()})
    order = [m for m in ("manual", "ziegler-nichols", "arx", "current", "de") if m in flown]
    rows = []
    for r in results:
        label = f"{r['mode']}/{r['axis']}"
        for method in order:
            s = flown[method].get(label)
            if s is None:
                rows.append([label, method, "-", "-", "-", "-", "-", notes.get(f"{method} {label}", "no design")])
                continue
            g = s.get("gains", {})
            m = s.get("metrics", {})
            rows.append([label, method, " / ".join(number(g.get(k), ".3g") for k in ("kp", "ki", "kd")),
                         _value(m, "overshoot_pct", A), _value(m, "rise_time", A), _value(m, "settling_time", A),
                         _value(m, "steady_state_error", A), ""])
    if len(order) == 2:
        return []
    return ["## The methods compared in flight", "",
            _table(["mode/axis", "method", "kp / ki / kd", "overshoot %", "rise s", "2 % settling s",
                    "steady error %", "why not flown"], rows), "",
            "Every method's gains pushed to its own SIL session, the same scenario, seed and lockstep clock: "
            "the comparison `qpsil tune` makes on the model, made on flights. A method without a design for a "
            "mode/axis flies the manual gains there, and that step is not shown.", ""]


def predictions(c: Context) -> list[str]:
    """Predicted against flown for every metric, within 20 % or why not."""
    from .report import _table

    val = c.validation
    results = [r for r in val.get("results", []) if r.get("prediction_check")]
    if not results:
        return []
    A = float(val.get("amplitude_rad") or 0.2)
    rows, reasons = [], []
    agree = total = 0
    for r in results:
        row = [f"{r['mode']}/{r['axis']}"]
        for m in COMPARED:
            ch = r["prediction_check"][m]
            total += 1
            cell = f"{_value({m: ch['predicted']}, m, A)} / {_value({m: ch['flown']}, m, A)}"
            if ch["agrees"]:
                agree += 1
            else:
                reasons.append(f"{r['mode']}/{r['axis']} {LABEL[m]}: {ch['reason']}")
                cell += f" ({len(reasons)})"
            row.append(cell)
        rows.append(row)
    return ["### The model's prediction against the flight (tuned gains)", "",
            f"{agree} of {total} predicted step metrics are within 20 % of the flown ones (or within a floor: "
            "0.5 points of overshoot, 20 ms of rise, 50 ms of peak or settling, 0.5 % of steady error); the "
            "others are numbered with the reason.", "",
            _table(["mode/axis"] + [f"{LABEL[m]} predicted / flown" for m in COMPARED], rows), ""] + \
        [f"{k}. {t}" for k, t in enumerate(reasons, 1)] + ([""] if reasons else [])


def bounds_margins(c: Context) -> list[str]:
    """Where each tuned gain sits: the box, the margins, the term that decides."""
    from .report import _table

    results = c.tune.get("results", [])
    if not results:
        return []
    rows, notes = [], []
    for r in results:
        de = next((m for m in r["methods"] if m["method"] == "de"), None)
        if de is None or not de.get("gains"):
            continue
        b = r.get("bounds") or {}
        mg = de.get("margins") or {}
        box = " / ".join(f"[{lo:g}, {hi:g}]" for lo, hi in (b.get(k, (0, 0)) for k in ("kp", "ki", "kd")))
        g = de["gains"]
        rows.append([f"{r['mode']}/{r['axis']}", " / ".join(f"{g[k]:.3g}" for k in ("kp", "ki", "kd")),
                     f"{b.get('source', '-')} {box}", number(mg.get("gain_db"), ".1f", none="inf"),
                     number(mg.get("phase_deg"), ".1f"), number(None if mg.get("delay_s") is None
                                                                else 1e3 * mg["delay_s"], ".0f"),
                     str(de.get("decides") or "-").replace("_", " ")])
        for n in r.get("on_bounds", []):
            notes.append(f"{r['mode']}/{r['axis']}: {n}")
        cal = (r.get("calibration") or {}).get("text")
        if cal:
            notes.append(f"{r['mode']}/{r['axis']} model: {cal}")
    margin = c.tune.get("provenance", {}).get("cost_margin", "")
    return ["## Bounds, margins and what decides each gain", "",
            _table(["mode/axis", "kp / ki / kd", "box (kp / ki / kd)", "GM dB", "PM deg", "delay margin ms",
                    "cost term that decides"], rows), "",
            f"The box DE searched and the margins of the tuned gains on the identified model (corrected by its "
            f"held step), every plant of the robust set stable; the stated margins: {margin}. A gain on a bound "
            "says so below, with why. The rate damper (`*_DAMP`) is not tuned: it is inside the identified "
            "plant (the sweeps flew it), and kd, the PID's rate feedback on the measured angle, gives DE the "
            "same freedom on top of it.", ""] + [f"- {n}" for n in notes] + ([""] if notes else [])
