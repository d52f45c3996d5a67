"""The autotune report's section on the batch-SIL stages: the model-only and
the SIL-refined gains side by side as flown (refine.json), and both proven
over the same Monte Carlo campaign (montecarlo/*.json): pass/fail per
mode/axis, the distributions, the worst flight named with its variation,
the figures. Read from the files the stages left, as every section is."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ._text import number

if TYPE_CHECKING:
    from .report import Context


def _q(stats: dict[str, Any], spec: str) -> str:
    # a quantile is None in the JSON where that many flights never reached the metric
    return "/".join(number(stats.get(p), spec, none="never" if stats.get("never") else "-")
                    for p in ("p50", "p95", "p100"))


def section(c: "Context") -> list[str]:
    from .autotune_scale import load_results
    from .report import _figures, _table

    res = load_results(c.out)
    ref, camps = res["refine"], res["montecarlo"]
    if not ref and not camps:
        return []
    lines = ["## Robustness: refined in the SIL, proven by Monte Carlo", ""]
    if ref:
        s = ref["settings"]
        lines += [f"The model-only gains (`gains.toml`) were refined by DE in the batch SIL (`refined.toml`): "
                  f"{s['population']} candidates x ({s['generations']} + 1) generations per mode/axis, each "
                  f"flown nominally and in {s['variations']} smooth-air variation(s) (wind, mass and CG, "
                  f"actuator constants), scored by the tuner's cost of the flown step. Flown in those same "
                  f"worlds:", ""]
        rows = []
        for a in ref["axes"]:
            m, r = a["model"], a["refined"]
            mn, rn = a["model_flights"][0]["metrics"], a["refined_flights"][0]["metrics"]
            rows.append([f"{a['mode']}/{a['axis']}", f"{m['kp']:.3f} / {m['ki']:.3f} / {m['kd']:.3f}",
                         f"{r['kp']:.3f} / {r['ki']:.3f} / {r['kd']:.3f}",
                         f"{a['model_cost']:.3f} → {a['refined_cost']:.3f}",
                         f"{number(mn.get('overshoot_pct'), '.1f', none='never')} → "
                         f"{number(rn.get('overshoot_pct'), '.1f', none='never')}",
                         f"{number(mn.get('rise_time'), '.3f', none='never')} → "
                         f"{number(rn.get('rise_time'), '.3f', none='never')}",
                         f"{number(mn.get('peak_time'), '.3f', none='never')} → "
                         f"{number(rn.get('peak_time'), '.3f', none='never')}"])
        lines += [_table(["mode/axis", "model-only kp / ki / kd", "refined kp / ki / kd", "flown cost",
                          "overshoot % (nominal)", "rise s (nominal)", "peak s (nominal)"], rows), "",
                  f"{ref['run']['flights']} flights in {ref['run']['wall_s']:.0f} s on {ref['run']['workers']} "
                  f"worker(s); {ref['run']['retried']} retried.", ""]
    if camps:
        first = next(iter(camps.values()))
        spec, lim = first["spec"], first["limits"]
        v = spec["variations"]
        lines += [f"Each gain set flew every mode/axis's {spec['amplitude']:g} rad step nominally and in "
                  f"{spec['runs']} worlds drawn from seed {spec['seed']} (the same worlds for both sets): wind up "
                  f"to {v['wind_mps']:g} m/s from any direction, turbulence {'/'.join(v['turbulence'])}, mass "
                  f"x(1 ± {v['mass']:g}), CG ±{v['cg_x_m'] * 1000:g} mm x / ±{v['cg_y_m'] * 1000:g} mm y, "
                  f"rotor and pusher thrust x(1 ± {v['thrust']:g}), motor and servo time constants x(1 ± "
                  f"{v['motor_tau']:g}) / x(1 ± {v['servo_tau']:g}), servo rate x(1 ± {v['servo_rate']:g}), "
                  f"every sensor error 0-{v['sensor_noise']:g}x the typical sensors' and an IMU delay of 0-"
                  f"{v['sensor_delay_s'] * 1000:g} ms (the HIL_SENSOR readings the autopilot's estimator flies on); "
                  f"the nominal flight with the {spec.get('sensors', 'ideal')} sensors. "
                  f"A flight passes with overshoot ≤ {lim['overshoot_pct']:g} %, rise ≤ {lim['rise_time']:g} s"
                  + (f", settling ≤ {lim['settling_time']:g} s" if lim.get("settling_time") else "")
                  + f", |steady-state error| ≤ {lim['steady_state_error']:g} rad; a mode/axis passes with "
                  f"{100 * lim['pass_rate']:.0f} % of its flights and its nominal one.", ""]
        rows = []
        for name, data in camps.items():
            for a in data["axes"]:
                st = a["stats"]
                w = a["worst"]
                rows.append([f"{a['mode']}/{a['axis']}", name, "pass" if a["passed"] else "**FAIL**",
                             f"{100 * a['pass_rate']:.0f} %", _q(st["overshoot_pct"], ".1f"),
                             _q(st["rise_time"], ".3f"), _q(st["settling_time"], ".2f"),
                             f"#{w['index']}: " + ("; ".join(w["failures"]) or "within the limits")])
        order = [f"{a['mode']}/{a['axis']}" for a in first["axes"]]
        rows.sort(key=lambda r: order.index(r[0]) if r[0] in order else len(order))
        lines += [_table(["mode/axis", "gains", "verdict", "flights passing", "overshoot % p50/p95/max",
                          "rise s p50/p95/max", "settling s p50/p95/max", "worst flight"], rows), ""]
        worst = []
        for name, data in camps.items():
            for a in data["axes"]:
                worst.append(f"- {a['mode']}/{a['axis']}, {name}: flight #{a['worst']['index']} "
                             f"(seed {a['worst']['seed']}): {a['worst']['describe']}")
        lines += ["Worst flights (largest of each metric over its limit) and their worlds:", ""] + worst + [""]
        runs = "; ".join(f"{name}: {d['run']['flights']} flights in {d['run']['wall_s']:.0f} s on "
                         f"{d['run']['workers']} worker(s), {d['run']['retried']} retried"
                         for name, d in camps.items())
        lines += [f"Campaigns: {runs}. Rerun with `qpsil montecarlo gains.toml --runs {spec['runs']} --seed "
                  f"{spec['seed']}` (and `refined.toml`); see docs/scale.md.", ""]
        lines += _figures(c.out, "montecarlo")
    return lines


__all__ = ["section"]
