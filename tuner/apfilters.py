"""ArduPilot's controller building blocks as vectorised numpy: one lane per
candidate gain set (arrays of shape (S,)), so a DE population runs at once.

Each is the firmware's arithmetic (ArduPilot master 2026-12, files named),
reproduced from its documented behaviour:

* :func:`lowpass_alpha`: ``calc_lowpass_alpha_dt`` (AP_Math/filter): the
  first-order low-pass of AC_PID's target, error and derivative filters,
  ``alpha = dt / (dt + 1 / (2 pi f))``, 1 (no filter) for f <= 0;
* :class:`Biquad`: LowPassFilter2p, the 2-pole Butterworth low-pass of the
  IMU's gyro (``INS_GYRO_FILTER``), started at its first sample;
* :func:`sqrt_controller` (AP_Math/control.cpp): the angle loop's
  square-root controller, linear within ``accel / P^2`` of the target,
  ``sqrt(2 accel (|e| - accel / (2 P^2)))`` beyond, limited to ``|e| / dt``;
* :class:`AcPid`: AC_PID::update_all (AC_PID.cpp): target filter (FLTT),
  error filter (FLTE), derivative of the filtered error through the D
  filter (FLTD), integrator with IMAX that only shrinks while the output
  is limited, P and D scaled by the slew limiter's modifier, the PD sum
  limit PDMX; feed-forward FF x filtered target and D_FF x its derivative;
  reset to the first sample (no derivative kick) as the firmware's
  ``_reset_filter``;
* :class:`SlewLimiter` (AP_Math/SlewLimiter.cpp): the P+D gain reduction
  when the P+D output's slew rate keeps exceeding SMAX: the slew rate
  low-passed at 25 Hz, exceedance events of alternating sign recorded (two
  of each needed within the 300 ms windows, else the input decays with
  tau), peaks held 300 ms then decayed, attack filtered, modifier
  ``SMAX / (SMAX + 1.5 (rate - SMAX))``. A single clean step does not
  trigger it; a ringing one does.
"""

from __future__ import annotations

import math

import numpy as np

SLEW_CUTOFF_HZ = 25.0  # SlewLimiter's slew-rate filter (DERIVATIVE_CUTOFF_FREQ)
SLEW_WINDOW_S = 0.3  # WINDOW_MS
SLEW_EVENTS = 2  # N_EVENTS
SLEW_MODIFIER_GAIN = 1.5  # MODIFIER_GAIN


def lowpass_alpha(dt: float, hz: np.ndarray | float) -> np.ndarray:
    """First-order low-pass coefficient per lane (1 where ``hz <= 0``)."""
    f = np.asarray(hz, dtype=float)
    with np.errstate(divide="ignore"):
        rc = np.where(f > 0, 1.0 / (2.0 * math.pi * np.where(f > 0, f, 1.0)), 0.0)
    return np.where(f > 0, dt / (dt + rc), 1.0)


class Biquad:
    """LowPassFilter2p (2-pole Butterworth) at ``cutoff_hz`` sampled at ``rate_hz``;
    ``cutoff_hz <= 0`` passes the signal through."""

    def __init__(self, rate_hz: float, cutoff_hz: float, lanes: int) -> None:
        self.on = cutoff_hz > 0 and cutoff_hz < rate_hz / 2
        if self.on:
            ohm = math.tan(math.pi * cutoff_hz / rate_hz)
            c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
            self.b0 = ohm * ohm / c
            self.b1 = 2.0 * self.b0
            self.b2 = self.b0
            self.a1 = 2.0 * (ohm * ohm - 1.0) / c
            self.a2 = (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c
        self.d1 = np.zeros(lanes)
        self.d2 = np.zeros(lanes)
        self.started = False

    def reset(self, x: np.ndarray) -> None:
        """Steady state at ``x`` (the firmware resets to its first sample)."""
        if self.on:
            dc = 1.0 + self.a1 + self.a2
            self.d1 = np.array(x / dc, dtype=float)
            self.d2 = self.d1.copy()
        self.started = True

    def __call__(self, x: np.ndarray) -> np.ndarray:
        if not self.on:
            return x
        if not self.started:
            self.reset(x)
        d0 = x - self.d1 * self.a1 - self.d2 * self.a2
        out = d0 * self.b0 + self.d1 * self.b1 + self.d2 * self.b2
        self.d2 = self.d1
        self.d1 = d0
        return out


def sqrt_controller(error: np.ndarray, p: np.ndarray, second_ord_lim: np.ndarray, dt: float) -> np.ndarray:
    """AP_Math's sqrt_controller per lane (module doc)."""
    e = np.asarray(error, dtype=float)
    p = np.asarray(p, dtype=float)
    lim = np.asarray(second_ord_lim, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        linear_dist = np.where(p > 0, lim / np.where(p > 0, p * p, 1.0), 0.0)
        ae = np.abs(e)
        root = np.sqrt(np.maximum(2.0 * lim * (ae - linear_dist / 2.0), 0.0))
        beyond = np.where(p > 0, ae > linear_dist, True)
        root_p0 = np.sqrt(np.maximum(2.0 * lim * ae, 0.0))
        shaped = np.where(p > 0, np.where(beyond, np.sign(e) * root, e * p), np.sign(e) * root_p0)
    rate = np.where(lim > 0, shaped, e * p)
    if dt > 0:
        rate = np.clip(rate, -ae / dt, ae / dt)
    return rate


class SlewLimiter:
    """AP_Math's SlewLimiter per lane (module doc). ``smax`` (S,) (0: off),
    ``tau`` s; ``now`` s is the firmware's clock (events before any run are
    at 0, long ago)."""

    def __init__(self, smax: np.ndarray, tau: float, lanes: int, now_s: float = 100.0) -> None:
        self.smax = np.broadcast_to(np.asarray(smax, dtype=float), (lanes,)).copy()
        self.tau = float(tau)
        self.now = float(now_s)
        self.last = np.zeros(lanes)
        self.slew = np.zeros(lanes)
        self.pos_ev = np.zeros((lanes, SLEW_EVENTS))
        self.neg_ev = np.zeros((lanes, SLEW_EVENTS))
        self.pos_i = np.zeros(lanes, dtype=np.intp)
        self.neg_i = np.zeros(lanes, dtype=np.intp)
        self.pos_stored = np.zeros(lanes, dtype=bool)
        self.neg_stored = np.zeros(lanes, dtype=bool)
        self.max_pos = np.zeros(lanes)
        self.max_neg = np.zeros(lanes)
        self.max_pos_t = np.zeros(lanes)
        self.max_neg_t = np.zeros(lanes)
        self.mod_rate = np.zeros(lanes)
        self.lanes = np.arange(lanes)

    def modifier(self, sample: np.ndarray, dt: float) -> np.ndarray:
        self.now += dt
        now = self.now
        smax = self.smax
        a = 2.0 * math.pi * dt * SLEW_CUTOFF_HZ
        alpha = a / (a + 1.0)
        self.slew = self.slew + alpha * ((sample - self.last) / dt - self.slew)
        self.last = np.array(sample, dtype=float)
        rate = self.slew
        decay = min(dt, self.tau) / self.tau
        new_pos = ~self.pos_stored & (rate > smax)
        if new_pos.any():
            self.pos_i = _slew_event(new_pos, self.pos_ev, self.pos_i, now, self.lanes)
            self.pos_stored |= new_pos
            self.neg_stored &= ~new_pos
        new_neg = ~self.neg_stored & (rate < -smax)
        if new_neg.any():
            self.neg_i = _slew_event(new_neg, self.neg_ev, self.neg_i, now, self.lanes)
            self.neg_stored |= new_neg
            self.pos_stored &= ~new_neg
        oldest = np.minimum(self.pos_ev.min(axis=1), self.neg_ev.min(axis=1))
        self.max_pos, self.max_pos_t = _slew_peak(rate, self.max_pos, self.max_pos_t, now, smax, decay)
        self.max_neg, self.max_neg_t = _slew_peak(-rate, self.max_neg, self.max_neg_t, now, smax, decay)
        raw = 0.5 * (self.max_pos + self.max_neg)
        late = now - oldest - (SLEW_EVENTS + 1) * SLEW_WINDOW_S
        inp = np.where(late > 0, raw * np.exp(-np.maximum(late, 0.0) / self.tau), raw)
        attack = min(2.0 * decay, 1.0)
        self.mod_rate = np.minimum((1.0 - attack) * self.mod_rate + attack * inp, inp)
        over = (self.mod_rate > smax) & (smax > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            mod = np.where(over, smax / (smax + SLEW_MODIFIER_GAIN * (self.mod_rate - smax)), 1.0)
        return np.where(smax > 0, mod, 1.0)


def _slew_event(new: np.ndarray, ev: np.ndarray, i: np.ndarray, now: float, lanes: np.ndarray) -> np.ndarray:
    """Record a slew event at ``now`` on the lanes in ``new`` in their ring
    ``ev`` of SLEW_EVENTS; returns the rings' next indices."""
    idx = np.where(i >= SLEW_EVENTS, 0, i)
    ev[lanes[new], idx[new]] = now
    return np.where(new, idx + 1, i)


def _slew_peak(rate: np.ndarray, peak: np.ndarray, t: np.ndarray, now: float, smax: float | np.ndarray,
               decay: float) -> tuple[np.ndarray, np.ndarray]:
    """One direction's peak slew rate (``rate`` signed so that direction is
    positive) and its time: a new peak is held (at most 10 ``smax``), an old
    one decays once it is older than SLEW_WINDOW_S."""
    up = rate > peak
    peak = np.where(up, np.minimum(rate, 10.0 * smax),
                    np.where(now - t > SLEW_WINDOW_S, peak * (1.0 - decay), peak))
    return peak, np.where(up, now, t)


class AcPid:
    """AC_PID::update_all per lane (module doc). Gains are (S,) arrays (or
    scalars): kp, ki, kd, kff, kdff, imax, pdmax; filter frequencies fltt,
    flte, fltd (Hz); smax and ``slew_scale`` (45 in ArduPlane's fixed-wing
    controllers, 1 in the multicopter's)."""

    def __init__(self, lanes: int, dt: float, *, kp, ki, kd, kff=0.0, kdff=0.0, imax=0.5, pdmax=0.0,
                 fltt=0.0, flte=0.0, fltd=0.0, smax=0.0, slew_tau: float = 1.0, slew_scale: float = 1.0) -> None:
        def lane(x) -> np.ndarray:
            return np.broadcast_to(np.asarray(x, dtype=float), (lanes,)).copy()

        self.kp, self.ki, self.kd, self.kff, self.kdff = lane(kp), lane(ki), lane(kd), lane(kff), lane(kdff)
        self.imax, self.pdmax = lane(imax), lane(pdmax)
        self.aT, self.aE, self.aD = lowpass_alpha(dt, lane(fltt)), lowpass_alpha(dt, lane(flte)), \
            lowpass_alpha(dt, lane(fltd))
        self.slew = SlewLimiter(lane(smax), slew_tau, lanes)
        self.slew_scale = float(slew_scale)
        self.target = np.zeros(lanes)
        self.error = np.zeros(lanes)
        self.derivative = np.zeros(lanes)
        self.target_derivative = np.zeros(lanes)
        self.integrator = np.zeros(lanes)
        self.P = np.zeros(lanes)
        self.D = np.zeros(lanes)
        self.ff = np.zeros(lanes)
        self.dt = float(dt)
        self.reset_filter = True

    def update(self, target: np.ndarray, measurement: np.ndarray, limit: np.ndarray | bool = False,
               pd_scale: float | np.ndarray = 1.0) -> np.ndarray:
        """P + I + D of one period (AC_PID returns these; FF and D_FF are in
        :attr:`ff`, which the caller adds as the firmware's callers do)."""
        dt = self.dt
        if self.reset_filter:
            self.reset_filter = False
            self.target = np.array(target, dtype=float)
            self.error = self.target - measurement
            self.derivative = np.zeros_like(self.target)
            self.target_derivative = np.zeros_like(self.target)
        else:
            target_last, error_last = self.target, self.error
            self.target = target_last + self.aT * (target - target_last)
            self.error = error_last + self.aE * ((self.target - measurement) - error_last)
            self.derivative = self.derivative + self.aD * ((self.error - error_last) / dt - self.derivative)
            self.target_derivative = (self.target - target_last) / dt
        grow = ~np.asarray(limit, dtype=bool) | ((self.integrator > 0) & (self.error < 0)) | \
            ((self.integrator < 0) & (self.error > 0))
        i_new = np.clip(self.integrator + self.error * self.ki * dt, -self.imax, self.imax)
        self.integrator = np.where(self.ki != 0, np.where(grow, i_new, self.integrator), 0.0)
        p = self.error * self.kp
        d = self.derivative * self.kd
        mod = self.slew.modifier((self.P + self.D) * self.slew_scale, dt)
        p, d = p * mod * pd_scale, d * mod * pd_scale
        s = np.abs(p + d)
        over = (self.pdmax > 0) & (s > self.pdmax)
        with np.errstate(divide="ignore", invalid="ignore"):
            k = np.where(over, self.pdmax / np.where(over, s, 1.0), 1.0)
        self.P, self.D = p * k, d * k
        self.ff = self.target * self.kff + self.target_derivative * self.kdff
        return self.P + self.D + self.integrator


__all__ = ["lowpass_alpha", "Biquad", "sqrt_controller", "SlewLimiter", "AcPid"]
