"""Figures of tuning and validation, as PNG files (matplotlib, imported lazily).

* :func:`convergence`: the DE convergence history of each tuned mode/axis
  (best cost so far and the population's median, per generation);
* :func:`predicted_steps`: the model's predicted 0.2 rad step of every
  tuning method for one mode/axis (what ``qpsil tune`` compared);
* :func:`step_figure`: step responses like the paper's Figs. 17-18, one
  panel per flight mode: the setpoint, the baseline (manual) and the tuned
  gains as flown in the SIL, with the model's predictions dashed.

matplotlib is used through its object API (``Figure`` with the Agg
canvas), never ``pyplot``: no global state, no display needed, safe in
worker threads. It is imported only when a figure is drawn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from .errors import TunerError

if TYPE_CHECKING:  # pragma: no cover
    from .tuning import AxisTuning

DPI = 120
#: Colours per method / flight (matplotlib's tab10, fixed so figures compare).
COLOURS = {"setpoint": "black", "manual": "tab:red", "current": "tab:orange", "baseline": "tab:red",
           "ziegler-nichols": "tab:purple", "arx": "tab:green", "de": "tab:blue", "tuned": "tab:blue"}


def _figure(rows: int, cols: int, width: float = 5.0, height: float = 3.4) -> Any:
    try:
        from matplotlib.figure import Figure
    except ImportError:  # pragma: no cover - matplotlib is a dependency
        raise TunerError("figures need matplotlib (pip install matplotlib)") from None
    fig = Figure(figsize=(width * cols, height * rows), dpi=DPI, layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    return fig, axes


def _save(fig: Any, path: Path) -> Path:
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, format="png")
    except OSError as exc:
        raise TunerError(f"{path}: cannot write figure: {exc.strerror or exc}") from None
    return path


def _grid(n: int) -> tuple[int, int]:
    cols = min(n, 2) if n > 1 else 1
    return math.ceil(n / cols), cols


def convergence(results: Sequence["AxisTuning"], path: Path) -> Path:
    """DE convergence of every result in one figure (a panel each), PNG at ``path``."""
    if not results:
        raise TunerError("no tuning results to plot")
    rows, cols = _grid(len(results))
    fig, axes = _figure(rows, cols)
    for i, a in enumerate(results):
        ax = axes[i // cols][i % cols]
        h = a.de.history
        g = h.generations
        ax.plot(g, h.best_cost, color=COLOURS["de"], lw=1.8, label="best")
        ax.plot(g, h.median_cost, color="0.55", lw=1.0, ls="--", label="population median")
        costs = np.concatenate([h.best_cost, h.median_cost])
        if np.all(costs > 0) and costs.max() > 20 * costs.min():  # failures cost ~1000x a good step
            ax.set_yscale("log")
        ax.set_title(f"{a.label}: DE {a.de.settings.strategy}, {a.de.settings.population} x "
                     f"{a.de.settings.generations}", fontsize=10)
        ax.set_xlabel("generation")
        ax.set_ylabel("cost")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        ax.annotate(f"final {a.de.cost:.4g}", xy=(g[-1], h.best_cost[-1]), xytext=(-70, 12),
                    textcoords="offset points", fontsize=8)
    for j in range(len(results), rows * cols):
        axes[j // cols][j % cols].set_visible(False)
    return _save(fig, path)


def predicted_steps(result: "AxisTuning", path: Path, amplitude: float) -> Path:
    """The model's predicted step of every method of ``result``, PNG at ``path``."""
    fig, axes = _figure(1, 1, width=6.5, height=4.0)
    ax = axes[0][0]
    drawn = False
    for m in result.methods:
        p = m.prediction
        if p is None:
            continue
        ax.plot(p.t, p.y, color=COLOURS.get(m.method), lw=2.0 if m.method == "de" else 1.2,
                label=f"{m.method} ({m.gains})")
        drawn = True
    if not drawn:
        raise TunerError(f"{result.label}: no method has a prediction to plot")
    t = result.tuned.prediction.t  # type: ignore[union-attr]
    ax.plot(t, np.full_like(t, amplitude), color=COLOURS["setpoint"], lw=1.0, ls=":", label="setpoint")
    title = f"{result.label}: predicted {amplitude:g} rad step on {result.model_key} ({result.model_kind})"
    if _clip_to_step(ax, amplitude):
        title += " (clipped)"
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"{result.axis} (rad)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    return _save(fig, path)


def _clip_to_step(ax: Any, amplitude: float) -> bool:
    """Keep the axis on the step when a diverging curve would squash it; True if clipped."""
    lo, hi = sorted((-0.5 * amplitude, 2.0 * amplitude))
    y0, y1 = ax.get_ylim()
    if y0 < lo or y1 > hi:
        ax.set_ylim(max(y0, lo), min(y1, hi))
        return True
    return False


@dataclass(frozen=True, eq=False)
class Curve:
    """One line of a step panel: ``t`` s, ``y`` rad; ``kind`` picks the
    colour ("setpoint", "baseline", "tuned", a method name); ``dashed`` for
    a model prediction."""

    label: str
    t: np.ndarray
    y: np.ndarray
    kind: str
    dashed: bool = False


@dataclass(frozen=True, eq=False)
class Panel:
    """One flight mode's step: a title and its curves."""

    title: str
    curves: tuple[Curve, ...] = field(default_factory=tuple)


def step_figure(panels: Sequence[Panel], path: Path, title: str, ylabel: str,
                amplitude: float | None = None) -> Path:
    """Step responses, one panel per mode side by side (the paper's Figs. 17-18).

    With ``amplitude`` (rad), a panel whose curves run far off the step (a
    diverging prediction) is clipped to it and says so.
    """
    if not panels:
        raise TunerError(f"{title}: no step responses to plot")
    fig, axes = _figure(1, len(panels), width=4.6, height=3.6)
    for ax, panel in zip(axes[0], panels):
        for c in panel.curves:
            ax.plot(c.t, c.y, color=COLOURS.get(c.kind), ls="--" if c.dashed else "-",
                    lw=1.0 if c.kind == "setpoint" or c.dashed else 1.7, label=c.label)
        clipped = amplitude is not None and _clip_to_step(ax, amplitude)
        ax.set_title(panel.title + (" (clipped)" if clipped else ""), fontsize=10)
        ax.set_xlabel("time from the step (s)")
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=11)
    return _save(fig, path)
