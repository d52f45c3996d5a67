"""Figures of a Monte Carlo campaign, drawn from its JSON (``montecarlo.json``):
one PNG per mode/axis with the envelope of the step responses (the varied
flights' range, their 5-95 % band and median, the nominal flight, the
setpoint) and a histogram of each metric with its limit. Optionally a
second campaign (the model-only gains beside the refined ones) in the same
figure. matplotlib's object API with the Agg canvas (no pyplot), imported
when a figure is drawn."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .montecarlo import METRICS

DPI = 110
_LABEL = {"overshoot_pct": "overshoot %", "rise_time": "rise time s", "settling_time": "settling time s",
          "steady_state_error": "steady-state error rad"}
_LIMIT = {"overshoot_pct": "overshoot_pct", "rise_time": "rise_time", "settling_time": "settling_time",
          "steady_state_error": "steady_state_error"}
COLOURS = ("tab:blue", "tab:orange")


def _values(axis: Mapping[str, Any], metric: str) -> np.ndarray:
    vals = [math.inf if f["metrics"][metric] is None else f["metrics"][metric] for f in axis["flights"] if f["ok"]]
    return np.array(vals, dtype=float)


def axis_figure(campaigns: Mapping[str, Mapping[str, Any]], mode: str, axis: str, path: Path) -> Path:
    """The envelope and histograms of ``mode/axis`` for each named campaign
    JSON (``{"model-only": {...}, "refined": {...}}``, or one)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13, 4.2), dpi=DPI, layout="constrained")
    grid = fig.add_gridspec(2, 4, width_ratios=(2.2, 1, 1, 0.01))
    env_ax = fig.add_subplot(grid[:, 0])
    hist_axes = [fig.add_subplot(grid[r, 1 + c]) for r in range(2) for c in range(2)]
    amplitude = None
    title_parts = []
    found = {name: next((x for x in data["axes"] if x["mode"] == mode and x["axis"] == axis), None)
             for name, data in campaigns.items()}
    bins = {}
    for metric in METRICS:  # the same bins for every campaign, so the bars compare
        allv = np.concatenate([_values(a, metric) for a in found.values() if a is not None] or [np.zeros(0)])
        allv = allv[np.isfinite(allv)]
        bins[metric] = np.linspace(allv.min(), allv.max() if allv.max() > allv.min() else allv.min() + 1e-6, 21) \
            if allv.size else 20
    for k, ((name, data), colour) in enumerate(zip(campaigns.items(), COLOURS)):
        a = found[name]
        if a is None:
            continue
        amplitude = data["spec"]["amplitude"]
        env = a["envelope"]
        t = np.asarray(env["t"], dtype=float)
        if len(t) and "p0" in env and k == 0:
            env_ax.fill_between(t, env["p0"], env["p100"], color=colour, alpha=0.15, lw=0,
                                label=f"{name}: range of {len(a['flights'])} flights")
            env_ax.fill_between(t, env["p5"], env["p95"], color=colour, alpha=0.3, lw=0, label=f"{name}: 5-95 %")
            env_ax.plot(t, env["p50"], color=colour, lw=1.0, ls="--", label=f"{name}: median")
        elif len(t) and "p0" in env:  # a second campaign in lines over the first's bands
            env_ax.plot(t, env["p0"], color=colour, lw=0.7, ls=":", label=f"{name}: range of {len(a['flights'])} flights")
            env_ax.plot(t, env["p100"], color=colour, lw=0.7, ls=":")
            env_ax.plot(t, env["p5"], color=colour, lw=0.9, ls="-.", label=f"{name}: 5-95 %")
            env_ax.plot(t, env["p95"], color=colour, lw=0.9, ls="-.")
            env_ax.plot(t, env["p50"], color=colour, lw=1.0, ls="--", label=f"{name}: median")
        nom = np.asarray(env["nominal"], dtype=float)
        if len(nom):
            env_ax.plot(np.arange(len(nom)) * 0.01, nom, color=colour, lw=1.6, label=f"{name}: nominal")
        title_parts.append(f"{name} {'pass' if a['passed'] else 'FAIL'} ({100 * a['pass_rate']:.0f} %)")
        limits = data["limits"]
        for ax, metric in zip(hist_axes, METRICS):
            v = _values(a, metric)
            finite = v[np.isfinite(v)]
            if finite.size:
                ax.hist(finite, bins=bins[metric], color=colour, alpha=0.55 if k == 0 else 0.9,
                        histtype="stepfilled" if k == 0 else "step", lw=1.2, label=name)
            never = int(v.size - finite.size)
            lim = limits.get(_LIMIT[metric])
            if lim is not None and math.isfinite(lim):
                ax.axvline(lim, color="black", lw=0.8, ls=":")
                if metric == "steady_state_error":
                    ax.axvline(-lim, color="black", lw=0.8, ls=":")
            ax.set_xlabel(_LABEL[metric] + (f" ({never} never)" if never else ""), fontsize=8)
            ax.tick_params(labelsize=7)
    if amplitude is not None:
        env_ax.axhline(amplitude, color="black", lw=0.8, label="setpoint")
    env_ax.set_xlabel("time from the step s")
    env_ax.set_ylabel(f"{axis} from the reference rad")
    env_ax.legend(fontsize=7, loc="lower right")
    env_ax.grid(alpha=0.3)
    fig.suptitle(f"{mode}/{axis}: Monte Carlo in the batch SIL: " + "; ".join(title_parts), fontsize=10)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    return path


def figures(campaigns: Mapping[str, Mapping[str, Any]], folder: Path) -> list[Path]:
    """One figure per mode/axis of the first campaign."""
    first = next(iter(campaigns.values()))
    return [axis_figure(campaigns, a["mode"], a["axis"], Path(folder) / f"montecarlo-{a['mode']}-{a['axis']}.png")
            for a in first["axes"]]


__all__ = ["axis_figure", "figures"]
