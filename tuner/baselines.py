"""Comparison designs for ``qpsil tune``: the paper's manual gains,
Ziegler-Nichols from the model's ultimate gain, and an analytical design
from a 2nd-order ARX model in the spirit of PX4's autotune.

Each returns a :class:`Baseline`: the gains (or ``None`` with the reason
when the method does not apply) and a note on how they were found, so the
comparison table can say so instead of inventing numbers.

Ziegler-Nichols (ultimate-gain method)
    A P-only loop (ki = kd = 0) around the model, the autopilot's PID with
    its limits, excited by a small setpoint step; kp is swept over
    (0, kp_max] on one vectorised simulation, then the bracket between the
    last decaying and the first non-decaying lane is refined. The ultimate
    gain Ku is the smallest kp whose oscillation does not decay (peak-to-peak
    over the last quarter of the run >= that over the second quarter, or
    the lane diverges or saturates); the period Tu is the mean spacing of the
    upward zero crossings of the oscillation at Ku. Classic ZN PID:
    Kp = 0.6 Ku, Ti = Tu / 2, Td = Tu / 8, in the parallel form of
    :class:`autopilot.pid.PID`: kp = 0.6 Ku, ki = kp / Ti = 1.2 Ku / Tu,
    kd = kp Td = 0.075 Ku Tu. A well-damped attitude plant often has no
    ultimate gain below kp_max; then there is no ZN design and the baseline
    says so.

ARX pole placement (PX4-style)
    PX4's ``mc_autotune_attitude_control`` identifies a 2nd-order ARX model
    of the rate response by recursive least squares and computes PID gains
    with the generalised minimum variance control (GMVC) design of
    Yamamoto, Fujii and Kaneda (1998, "Design and implementation of a
    self-tuning PID controller") from a desired rise time, a damping index
    and a detuning factor, within sanity bounds. qpsil does the same on the
    identified model's tuned channel::

        A(z^-1) y(t) = z^-1 B(z^-1) u(t),  A = 1 + a1 z^-1 + a2 z^-2

    (exact for an ARX model with ny <= 2; any other model is linearised at
    trim by finite differences of its ``predict``). With B replaced by its
    static gain B(1), as GMVC does, the PID (incremental form, derivative
    and integral as in autopilot.pid) gives the closed-loop characteristic
    polynomial ``(1 - z^-1) A + z^-1 B(1) S`` with S of degree 2 (three
    coefficients <-> kp, ki, kd), which is solved exactly for a desired
    cubic ``P(z^-1) (1 - q z^-1)``:

    * ``P``: the dominant pair of Yamamoto / PX4: rise-time parameter
      sigma (s) and damping index delta in [0, 1] (0 critical damping, 1
      near Butterworth): mu = 0.25 (1 - delta) + 0.51 delta, continuous
      poles (-1 +- j sqrt(4 mu - 1)) / (2 mu sigma) mapped by z = exp(s dt);
    * ``q``: GMVC puts the third pole at the origin (deadbeat). On an
      attitude-angle plant at 100 Hz that needs kd = dt a2 / B(1) (about 5
      for a quad roll axis) whatever the rise time, far outside any sane
      bound, so by default qpsil places it as a slow integral pole,
      q = exp(-dt / (ratio * sigma)); ``integral_ratio=None`` restores
      GMVC's deadbeat pole;
    * detuning lambda (relative here: all gains / (1 + lambda)) as PX4's;
    * sanity bounds: with ``rise_time=None`` the fastest sigma on a grid
      whose gains all lie within the bounds is taken (PX4 clamps its gains;
      choosing the rise time that fits is the gentler equivalent); a given
      sigma whose gains fall outside is clipped, and the note says so.

    The design places the poles of the loop with the PID's proportional
    term on the measurement (GMVC's I-PD form); autopilot.pid acts on the
    error, which adds a zero, so the step response overshoots more than the
    design's prototype. That difference is part of what the comparison
    shows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from kernel.gains import Gains
from tuner.closedloop import CMD_SUFFIX, ClosedLoop, finite

from .errors import TunerError
from .margins import linearise

#: Table 7 of the paper: manually tuned attitude gains.
PAPER_MANUAL: Mapping[str, Gains] = {
    "roll": Gains(1.50, 0.08, 0.00),
    "pitch": Gains(0.50, 0.08, 0.00),
}
#: Table 7 of the paper: its DE result (for reference, from its own model).
PAPER_DE: Mapping[str, Gains] = {
    "roll": Gains(2.39, 0.32, 0.34),
    "pitch": Gains(1.80, 0.22, 0.01),
}

DEFAULT_BOUNDS = ((0.0, 5.0), (0.0, 1.0), (0.0, 1.0))


@dataclass(frozen=True)
class Baseline:
    """A comparison design: ``gains`` (None if the method does not apply)
    and a one-line ``note`` on how it was obtained or why not; ``details``
    holds the method's figures (Ku, Tu, sigma, ...)."""

    method: str
    axis: str
    gains: Gains | None
    note: str
    details: Mapping[str, float] = field(default_factory=dict)


def manual(axis: str) -> Baseline:
    """The paper's manual gains for ``axis`` ("roll" or "pitch")."""
    if axis not in PAPER_MANUAL:
        raise TunerError(f"the paper has manual gains for {tuple(PAPER_MANUAL)}, not {axis!r}")
    return Baseline("manual", axis, PAPER_MANUAL[axis], "paper Table 7 (hand-tuned in SIL)")


# -- Ziegler-Nichols ---------------------------------------------------------------

@dataclass(frozen=True)
class UltimateGain:
    """Result of the P-only sweep: Ku (normalised/rad) and Tu (s), or why not."""

    found: bool
    ku: float
    tu: float
    reason: str


def _sustained(loop: ClosedLoop, kp: np.ndarray, amplitude: float, duration: float):
    """Per lane: True if the P-only oscillation does not decay; and the trajectory."""
    g = np.column_stack([kp, np.zeros_like(kp), np.zeros_like(kp)])
    tr = loop.step(g, amplitude, duration)
    y = tr.output(loop.tuned)
    n = y.shape[1]
    q = n // 4
    early = np.ptp(y[:, q:2 * q], axis=1)
    late = np.ptp(y[:, 3 * q:], axis=1)
    sat = tr.saturation(loop.tuned)[:, n // 2:].any(axis=1)
    # A lane that barely moves at all has not "sustained" anything.
    moving = late > 1e-6 * abs(amplitude)
    return tr.diverged | sat | ((late >= early) & moving), tr


def _period(t: np.ndarray, y: np.ndarray) -> float:
    """Mean spacing of upward zero crossings of y - mean(y), s (nan if < 2)."""
    d = y - y.mean()
    k = np.nonzero((d[:-1] < 0.0) & (d[1:] >= 0.0))[0]
    if len(k) < 2:
        return math.nan
    tc = t[k] + (t[k + 1] - t[k]) * (-d[k]) / (d[k + 1] - d[k])
    return float(np.mean(np.diff(tc)))


def ultimate_gain(loop: ClosedLoop, kp_max: float = 5.0, *, amplitude: float = 0.02,
                  duration: float = 20.0, lanes: int = 32, refinements: int = 3) -> UltimateGain:
    """Ultimate gain and period of ``loop``'s tuned axis by a P-only sweep.

    ``amplitude`` rad: the small excitation step (kept small so the loop
    stays linear and unsaturated); ``duration`` s per run (several periods
    of the oscillation); ``lanes`` kp values per run; ``refinements`` runs
    that narrow the bracket around Ku by a factor ``lanes`` each.
    """
    kp_max = finite(kp_max, "kp_max", positive=True)
    amplitude = finite(amplitude, "amplitude", positive=True)
    duration = finite(duration, "duration", positive=True)
    if lanes < 2 or refinements < 0:
        raise TunerError(f"ultimate_gain needs lanes >= 2 and refinements >= 0, got {lanes}, {refinements}")
    lo, hi = 0.0, kp_max
    kp = np.linspace(kp_max / lanes, kp_max, lanes)
    found = False
    for _ in range(refinements + 1):
        sus, _ = _sustained(loop, kp, amplitude, duration)
        if not sus.any():
            if not found:
                return UltimateGain(False, math.nan, math.nan,
                                    f"no sustained oscillation for kp up to {kp_max:g}: the P-only loop "
                                    f"stays stable, so there is no ultimate gain within the bound")
            lo = kp[-1]
        else:
            found = True
            i = int(np.argmax(sus))
            hi = kp[i]
            lo = kp[i - 1] if i > 0 else lo
        kp = np.linspace(lo, hi, lanes + 1)[1:]
    ku = 0.5 * (lo + hi)
    _, tr = _sustained(loop, np.array([hi]), amplitude, duration)
    y = tr.output(loop.tuned)[0]
    half = len(y) // 2
    tu = _period(tr.t[half:], y[half:])
    if not math.isfinite(tu):
        return UltimateGain(False, ku, math.nan,
                            f"kp = {ku:.4g} does not decay but no oscillation period could be measured "
                            f"(a drift, not an oscillation): no Ziegler-Nichols design")
    return UltimateGain(True, ku, tu, f"ultimate gain {ku:.4g} at period {tu:.4g} s")


def ziegler_nichols(loop: ClosedLoop, kp_max: float = 5.0, **kwargs: float) -> Baseline:
    """Classic Ziegler-Nichols PID from :func:`ultimate_gain` (see module doc)."""
    ug = ultimate_gain(loop, kp_max, **kwargs)  # type: ignore[arg-type]
    details = {"ku": ug.ku, "tu": ug.tu}
    if not ug.found:
        return Baseline("ziegler-nichols", loop.tuned, None, ug.reason, details)
    g = Gains(0.6 * ug.ku, 1.2 * ug.ku / ug.tu, 0.075 * ug.ku * ug.tu)
    return Baseline("ziegler-nichols", loop.tuned, g,
                    f"classic ZN PID from Ku = {ug.ku:.4g}, Tu = {ug.tu:.4g} s", details)


# -- ARX pole placement (PX4-style) -----------------------------------------------------

@dataclass(frozen=True)
class ArxDesign:
    """Settings of :func:`arx_design` (see the module doc).

    ``rise_time`` sigma, s (None: the fastest that fits the bounds, from
    ``search``); ``damping_index`` delta in [0, 1]; ``integral_ratio``
    third pole at exp(-dt / (ratio sigma)), None for GMVC's deadbeat pole;
    ``detune`` lambda >= 0; ``bounds`` the sanity bounds (low, high) of kp,
    ki, kd.
    """

    rise_time: float | None = None
    damping_index: float = 0.0
    integral_ratio: float | None = 10.0
    detune: float = 0.0
    bounds: tuple[tuple[float, float], ...] = DEFAULT_BOUNDS
    search: tuple[float, ...] = tuple(float(x) for x in np.geomspace(0.03, 3.0, 61))

    def __post_init__(self) -> None:
        if self.rise_time is not None:
            finite(self.rise_time, "ArxDesign.rise_time", positive=True)
        d = self.damping_index
        if not isinstance(d, (int, float)) or not 0.0 <= d <= 1.0:
            raise TunerError(f"ArxDesign.damping_index must be in [0, 1], got {d!r}")
        if self.integral_ratio is not None:
            finite(self.integral_ratio, "ArxDesign.integral_ratio", positive=True)
        if not isinstance(self.detune, (int, float)) or not 0.0 <= self.detune < math.inf:
            raise TunerError(f"ArxDesign.detune must be a finite number >= 0, got {self.detune!r}")
        b = np.asarray(self.bounds, dtype=float)
        if b.shape != (3, 2) or not np.isfinite(b).all() or not (b[:, 0] < b[:, 1]).all():
            raise TunerError(f"ArxDesign.bounds must be three increasing (low, high) pairs, got {self.bounds!r}")
        if not self.search or min(self.search) <= 0:
            raise TunerError("ArxDesign.search must be a non-empty list of rise times > 0 s")


#: The tuned channel linearised at trim: :func:`tuner.margins.linearise`.
arx_coefficients = linearise


def second_order(a: np.ndarray, b: np.ndarray, dt: float, seconds: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    """A 2nd-order ARX (a1, a2), (b1, b2) fitted by least squares to the
    response of the ARX ``(a, b)`` to a logarithmic chirp of 0.05-10 Hz
    (deterministic), as PX4's autotune fits its 2nd-order model to a
    flight's response."""
    n = int(round(seconds / dt))
    t = np.arange(n) * dt
    f0, f1 = 0.05, 10.0
    u = np.sin(2 * math.pi * f0 * seconds / math.log(f1 / f0) * (np.exp(t / seconds * math.log(f1 / f0)) - 1))
    y = np.zeros(n)
    for k in range(n):
        acc = 0.0
        for i, ai in enumerate(a, 1):
            if k - i >= 0:
                acc -= ai * y[k - i]
        for j, bj in enumerate(b, 1):
            if k - j >= 0:
                acc += bj * u[k - j]
        y[k] = acc
    X = np.column_stack([-y[1:-1], -y[:-2], u[1:-1], u[:-2]])
    theta, *_ = np.linalg.lstsq(X, y[2:], rcond=None)
    return theta[:2], theta[2:]


def _place(a: np.ndarray, b_static: float, dt: float, sigma: float, delta: float,
           ratio: float | None, detune: float) -> np.ndarray:
    """kp, ki, kd placing (1 - z^-1) A + z^-1 B(1) S at P(z^-1)(1 - q z^-1)."""
    mu = 0.25 * (1.0 - delta) + 0.51 * delta
    s = complex(-1.0, math.sqrt(4.0 * mu - 1.0)) / (2.0 * mu * sigma)
    z = np.exp(s * dt)
    q = 0.0 if ratio is None else math.exp(-dt / (ratio * sigma))
    want = np.polymul([1.0, -2.0 * z.real, abs(z) ** 2], [1.0, -q])
    a_full = np.zeros(2)
    a_full[:len(a)] = a
    have = np.polymul([1.0, -1.0], [1.0, a_full[0], a_full[1]])
    s0, s1, s2 = (want[1:] - have[1:]) / b_static
    kd = s2 * dt
    kp = -s1 - 2.0 * s2
    ki = (s0 + s1 + s2) / dt
    return np.array([kp, ki, kd]) / (1.0 + detune)


def arx_design(loop: ClosedLoop, settings: ArxDesign = ArxDesign()) -> Baseline:
    """PID gains by pole placement on the 2nd-order ARX of the tuned channel (module doc)."""
    a, b = arx_coefficients(loop)
    reduced = ""
    if len(a) > 2:
        a, b = second_order(a, b, loop.dt)
        reduced = f" (a 2nd-order ARX fitted to the ny = {len(arx_coefficients(loop)[0])} model's chirp response, " \
                  f"as PX4 fits one in flight)"
    b_static = float(b.sum())
    if not abs(b_static) > 1e-12:
        return Baseline("arx", loop.tuned, None,
                        f"the model's {loop.tuned}{CMD_SUFFIX} -> {loop.tuned} static gain B(1) is zero: "
                        f"nothing to design on")
    bounds = np.asarray(settings.bounds, dtype=float)
    dt = loop.dt
    gmvc = settings.integral_ratio is None
    what = "GMVC deadbeat third pole" if gmvc else f"integral pole at {settings.integral_ratio:g} sigma"
    details = {"a1": float(a[0]), "a2": float(a[1]) if len(a) > 1 else 0.0, "b_static": b_static}

    def design(sigma: float) -> np.ndarray:
        return _place(a, b_static, dt, sigma, settings.damping_index, settings.integral_ratio, settings.detune)

    if settings.rise_time is None:
        for sigma in sorted(settings.search):
            g = design(sigma)
            if np.isfinite(g).all() and ((g >= bounds[:, 0]) & (g <= bounds[:, 1])).all():
                details["sigma"] = sigma
                return Baseline("arx", loop.tuned, Gains.of(g),
                                f"pole placement on the 2nd-order ARX{reduced}, {what}, fastest rise-time "
                                f"parameter within the bounds: sigma = {sigma:.3g} s", details)
        return Baseline("arx", loop.tuned, None,
                        f"no rise-time parameter in [{min(settings.search):g}, {max(settings.search):g}] s gives "
                        f"gains within the bounds ({what})", details)
    sigma = float(settings.rise_time)
    g = design(sigma)
    details["sigma"] = sigma
    if not np.isfinite(g).all():
        return Baseline("arx", loop.tuned, None, f"the design at sigma = {sigma:g} s is not finite", details)
    clipped = np.clip(g, bounds[:, 0], bounds[:, 1])
    note = f"pole placement on the 2nd-order ARX, {what}, sigma = {sigma:g} s"
    if not np.array_equal(clipped, g):
        note += f" (gains {np.round(g, 4).tolist()} clipped to the sanity bounds)"
    return Baseline("arx", loop.tuned, Gains.of(clipped), note, details)
