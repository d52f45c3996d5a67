"""Step-response metrics, vectorised over lanes.

A response ``y`` (..., N) to a reference step of size ``A`` (rad) applied
at ``t[0]`` from 0, sampled at times ``t`` (N,) s. All times are measured
from ``t[0]``. With ``r = y / A`` the normalised response (so a negative
step works the same way):

overshoot_pct
    ``100 * max(0, max(r) - 1)``, %: relative to the *reference* A, not to
    the final value as MATLAB's ``stepinfo`` does, because the reference is
    what the loop is asked to reach (a response with a steady-state error
    is not excused its overshoot).
rise_time
    10-90 % rise time, s: from the first time ``r`` reaches 0.1 to the first
    time it reaches 0.9, each by linear interpolation between samples.
    ``inf`` if the response never reaches 0.9 within the horizon.
peak_time
    Time of the first global maximum of ``r``, s, refined by a parabola
    through the three samples around it. As in ``stepinfo``, defined for
    any response: a monotone one peaks at the end of the horizon.
settling_time
    2 % settling time, s: the time after which ``|r - 1| <= 0.02`` for the
    rest of the horizon (band about the reference), interpolated at the
    last band entry. ``inf`` if the last sample is outside the band. (The
    tuner's cost may ask a narrower ``band`` of its predictions.)
steady_state_error
    ``A - mean(y)`` over the last ``tail`` fraction of the horizon, rad
    (signed: positive = short of the reference).
itae
    Integral of time-weighted absolute error ``int t |A - y| dt``,
    trapezoidal, rad*s^2.
effort
    Integral of the squared command ``int u^2 dt`` with the command held
    over each period (zero-order hold, as the autopilot applies it),
    normalised^2 * s. ``nan`` without ``u``.
variation
    Total variation of the command ``sum |u[k] - u[k-1]|`` over the record,
    normalised: large for a chattering (bang-bang) controller even when its
    mean square is modest. ``nan`` without ``u``.
saturation_time
    Time the command spent at an output limit (zero-order hold), s. ``0``
    without saturation flags.
unstable
    True if the loop is not converging although it has not left the
    divergence bound: either the error grows (the largest ``|A - y|`` over
    the last quarter of the horizon exceeds that over the quarter before by
    more than 5 % and exceeds the initial error ``|A|``), or it oscillates
    without decaying (a limit cycle, e.g. an unstable loop held by the
    output limits: peak-to-peak of y over the last quarter at least 90 % of
    that over the quarter before, wider than the 2 % band on both sides,
    with at least 2 crossings of its mean, i.e. a full period in the
    window). A slow stable oscillation whose error stays below the step
    size is not flagged.
diverged
    As given (from the closed-loop simulation). For diverged lanes every
    response metric (overshoot, times, steady-state error, ITAE) is ``inf``;
    command metrics are those of the record as simulated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from .errors import TunerError

RISE_LOW, RISE_HIGH = 0.1, 0.9
SETTLING_BAND = 0.02
GROWTH_RATIO = 1.05
SUSTAIN_RATIO = 0.9
SUSTAIN_CROSSINGS = 2


@dataclass(frozen=True, eq=False)
class StepMetrics:
    """Metrics of S lanes (arrays of the lanes' leading shape); see the module doc for definitions and units."""

    amplitude: float
    horizon: float
    overshoot_pct: np.ndarray
    rise_time: np.ndarray
    peak_time: np.ndarray
    settling_time: np.ndarray
    steady_state_error: np.ndarray
    itae: np.ndarray
    effort: np.ndarray
    variation: np.ndarray
    saturation_time: np.ndarray
    unstable: np.ndarray
    diverged: np.ndarray

    def lane(self, i: int) -> "StepMetrics":
        """The metrics of lane ``i`` alone (0-d arrays)."""
        kw = {f.name: getattr(self, f.name) for f in fields(self)}
        for f in fields(self):
            if f.name not in ("amplitude", "horizon"):
                kw[f.name] = np.asarray(kw[f.name][i])
        return StepMetrics(**kw)

    def as_dict(self) -> dict[str, float]:
        """Scalar metrics as floats (only for a single lane)."""
        out = {}
        for f in fields(self):
            v = np.asarray(getattr(self, f.name))
            if v.size != 1:
                raise TunerError(f"as_dict needs a single lane, {f.name} has shape {v.shape}")
            out[f.name] = float(v.reshape(()))
        return out


def step_metrics(
    t: np.ndarray,
    y: np.ndarray,
    amplitude: float,
    *,
    u: np.ndarray | None = None,
    saturated: np.ndarray | None = None,
    diverged: np.ndarray | None = None,
    tail: float = 0.2,
    band: float = SETTLING_BAND,
) -> StepMetrics:
    """Step metrics of ``y`` (..., N) for a step of ``amplitude`` rad at t[0].

    ``t`` (N,) increasing sample times, s; ``u`` (..., N) normalised
    commands; ``saturated`` (..., N) bool; ``diverged`` (...,) bool; ``tail``
    fraction of the horizon averaged for the steady-state error; ``band``
    the settling band, a fraction of the step (2 %).
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.ndim != 1 or len(t) < 3:
        raise TunerError(f"step metrics need t of shape (N,) with N >= 3, got {t.shape}")
    if y.shape[-1:] != t.shape:
        raise TunerError(f"step metrics: y has shape {y.shape}, its last axis must match t {t.shape}")
    dts = np.diff(t)
    if not (dts > 0).all():
        raise TunerError("step metrics: t must be strictly increasing")
    A = float(amplitude)
    if not math.isfinite(A) or A == 0.0:
        raise TunerError(f"step amplitude must be finite and non-zero, got {amplitude!r}")
    if not 0.0 < tail <= 1.0:
        raise TunerError(f"tail must be a fraction in (0, 1], got {tail!r}")
    if not 0.0 < band < 1.0:
        raise TunerError(f"settling band must be a fraction in (0, 1), got {band!r}")
    lead = y.shape[:-1]
    tr = t - t[0]
    dt_hold = np.append(dts, dts[-1])  # zero-order hold: sample k lasts until k+1
    horizon = float(tr[-1] + dts[-1])
    div = np.zeros(lead, dtype=bool) if diverged is None else np.broadcast_to(np.asarray(diverged, dtype=bool), lead)

    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        r = y / A
        finite = np.isfinite(r).all(axis=-1)
        r = np.where(np.isfinite(r), r, 0.0)
        peak_idx = np.argmax(r, axis=-1)
        r_peak = np.take_along_axis(r, peak_idx[..., None], axis=-1)[..., 0]
        overshoot = 100.0 * np.maximum(0.0, r_peak - 1.0)
        peak_time = _refine_peak(tr, r, peak_idx)
        t_high = _first_crossing(tr, r, RISE_HIGH)
        rise = np.where(np.isinf(t_high), np.inf, t_high - _first_crossing(tr, r, RISE_LOW))
        settling = _settling(tr, r, band)
        n_tail = max(1, int(round(tail * len(t))))
        sse = A - y[..., -n_tail:].mean(axis=-1)
        err = np.abs(A - y)
        itae = np.trapezoid(tr * err, tr, axis=-1) if hasattr(np, "trapezoid") else np.trapz(tr * err, tr, axis=-1)
        unstable = _unstable(y, err, abs(A))

        if u is not None:
            u = np.asarray(u, dtype=float)
            if u.shape != y.shape:
                raise TunerError(f"step metrics: u has shape {u.shape}, expected {y.shape}")
            effort = (u * u * dt_hold).sum(axis=-1)
            variation = np.abs(np.diff(u, axis=-1)).sum(axis=-1)
        else:
            effort = np.full(lead, np.nan)
            variation = np.full(lead, np.nan)
        if saturated is not None:
            sat = np.asarray(saturated, dtype=bool)
            if sat.shape != y.shape:
                raise TunerError(f"step metrics: saturated has shape {sat.shape}, expected {y.shape}")
            sat_time = (sat * dt_hold).sum(axis=-1)
        else:
            sat_time = np.zeros(lead)

    bad = div | ~finite
    inf = np.inf
    return StepMetrics(
        amplitude=A,
        horizon=horizon,
        overshoot_pct=np.where(bad, inf, overshoot),
        rise_time=np.where(bad, inf, rise),
        peak_time=np.where(bad, inf, peak_time),
        settling_time=np.where(bad, inf, settling),
        steady_state_error=np.where(bad, inf, sse),
        itae=np.where(bad, inf, itae),
        effort=effort,
        variation=variation,
        saturation_time=sat_time,
        unstable=unstable & ~bad,
        diverged=bad,
    )


def _first_crossing(t: np.ndarray, r: np.ndarray, level: float) -> np.ndarray:
    """Interpolated time r first reaches ``level`` (inf if never)."""
    above = r >= level
    k = np.argmax(above, axis=-1)
    hit = np.take_along_axis(above, k[..., None], axis=-1)[..., 0]
    km1 = np.maximum(k - 1, 0)
    r1 = np.take_along_axis(r, k[..., None], axis=-1)[..., 0]
    r0 = np.take_along_axis(r, km1[..., None], axis=-1)[..., 0]
    t1, t0 = t[k], t[km1]
    frac = np.where(r1 > r0, (level - r0) / np.where(r1 > r0, r1 - r0, 1.0), 1.0)
    tc = np.where(k == 0, t[0], t0 + np.clip(frac, 0.0, 1.0) * (t1 - t0))
    return np.where(hit, tc, np.inf)


def _settling(t: np.ndarray, r: np.ndarray, band: float = SETTLING_BAND) -> np.ndarray:
    """Time of the last entry into the band |r - 1| <= band (inf if outside at the end)."""
    n = r.shape[-1]
    outside = np.abs(r - 1.0) > band
    # index of the last sample outside the band (-1 if none)
    last = n - 1 - np.argmax(outside[..., ::-1], axis=-1)
    none = ~outside.any(axis=-1)
    at_end = outside[..., -1]
    j = np.clip(last, 0, n - 2)
    r0 = np.take_along_axis(r, j[..., None], axis=-1)[..., 0]
    r1 = np.take_along_axis(r, (j + 1)[..., None], axis=-1)[..., 0]
    edge = np.where(r0 > 1.0, 1.0 + band, 1.0 - band)
    denom = r1 - r0
    frac = np.where(denom != 0.0, (edge - r0) / np.where(denom != 0.0, denom, 1.0), 1.0)
    ts = t[j] + np.clip(frac, 0.0, 1.0) * (t[j + 1] - t[j])
    return np.where(none, t[0], np.where(at_end, np.inf, ts))


def _refine_peak(t: np.ndarray, r: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Peak time at sample k, refined by the parabola through k-1, k, k+1 (interior peaks)."""
    n = r.shape[-1]
    kc = np.clip(k, 1, n - 2)
    rm = np.take_along_axis(r, (kc - 1)[..., None], axis=-1)[..., 0]
    r0 = np.take_along_axis(r, kc[..., None], axis=-1)[..., 0]
    rp = np.take_along_axis(r, (kc + 1)[..., None], axis=-1)[..., 0]
    curv = rm - 2.0 * r0 + rp
    shift = np.where(curv < 0.0, 0.5 * (rm - rp) / np.where(curv < 0.0, curv, -1.0), 0.0)
    h = np.where(shift >= 0.0, t[np.minimum(kc + 1, n - 1)] - t[kc], t[kc] - t[kc - 1])
    refined = t[kc] + np.clip(shift, -0.5, 0.5) * h
    interior = (k > 0) & (k < n - 1)
    return np.where(interior, refined, t[k])


def _unstable(y: np.ndarray, err: np.ndarray, scale: float) -> np.ndarray:
    """Growing error or a sustained oscillation over the last two quarters (module doc)."""
    n = err.shape[-1]
    q = max(2, n // 4)
    late, before = slice(n - q, n), slice(n - 2 * q, n - q)
    growing = (err[..., late].max(axis=-1) > GROWTH_RATIO * err[..., before].max(axis=-1)) \
        & (err[..., late].max(axis=-1) > scale)
    ptp_late = np.ptp(y[..., late], axis=-1)
    ptp_before = np.ptp(y[..., before], axis=-1)
    d = y[..., late] - y[..., late].mean(axis=-1, keepdims=True)
    crossings = (np.signbit(d[..., 1:]) != np.signbit(d[..., :-1])).sum(axis=-1)
    sustained = (ptp_late >= SUSTAIN_RATIO * ptp_before) & (ptp_late > 2 * SETTLING_BAND * scale) \
        & (crossings >= SUSTAIN_CROSSINGS)
    return growing | sustained
