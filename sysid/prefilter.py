"""Zero-phase low-pass prefilter for identification data.

At 100 Hz an attitude angle moves a few mrad per sample, so even small
measurement noise is a large part of the differences y(t-1) - y(t-2) the
model sees, and an equation-error fit (ARX least squares, one-step CT
training) is biased by it towards too little dynamics. Filtering input and
output with the same linear filter L leaves a linear input-output relation
unchanged (A(q) L y = B(q) L u + L e) while removing the noise above the
band of interest (Ljung, "System Identification", 2nd ed., sec. 14.4), so
the fit is made where the excitation is. The sweep stops at 12 rad/s
(1.9 Hz): a cut-off of 10 Hz keeps every excited frequency untouched.

Zero phase (forward-backward Butterworth, ``scipy.signal.sosfiltfilt``),
so it is for offline training data only; validate on unfiltered data.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import DataError
from .narx import DataLike

DEFAULT_CUTOFF_HZ = 10.0


def lowpass(data: DataLike, dt: float, cutoff_hz: float = DEFAULT_CUTOFF_HZ,
            order: int = 4) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each segment's y and u filtered by the same zero-phase Butterworth
    low-pass (``cutoff_hz`` Hz, ``order``), ``dt`` the sample period in s.

    ``data``: one (y, u) pair or a list of them (arrays (N, m), (N, k), or
    1-D for one signal). Returns a list of filtered float (N, .) pairs.
    """
    from scipy.signal import butter, sosfiltfilt

    if not (math.isfinite(dt) and dt > 0):
        raise DataError(f"prefilter: dt must be a positive sample period in s, got {dt!r}")
    nyquist = 0.5 / dt
    if not (math.isfinite(cutoff_hz) and 0 < cutoff_hz < nyquist):
        raise DataError(f"prefilter: cutoff_hz must be between 0 and the Nyquist frequency "
                        f"{nyquist:g} Hz, got {cutoff_hz!r}")
    if isinstance(order, bool) or not isinstance(order, int) or order < 1:
        raise DataError(f"prefilter: order must be an integer >= 1, got {order!r}")
    sos = butter(order, cutoff_hz / nyquist, output="sos")
    pad = 3 * (2 * len(sos) + 1)
    if isinstance(data, tuple) and len(data) == 2 and isinstance(data[0], np.ndarray):
        data = [data]
    out = []
    for i, (y, u) in enumerate(data):
        y = np.asarray(y, dtype=float)
        u = np.asarray(u, dtype=float)
        y2 = y[:, None] if y.ndim == 1 else y
        u2 = u[:, None] if u.ndim == 1 else u
        if len(y2) <= pad or len(u2) <= pad:
            raise DataError(f"prefilter: segment {i} has {min(len(y2), len(u2))} samples, "
                            f"needs more than {pad}")
        if not (np.all(np.isfinite(y2)) and np.all(np.isfinite(u2))):
            raise DataError(f"prefilter: segment {i} has non-finite samples")
        out.append((sosfiltfilt(sos, y2, axis=0), sosfiltfilt(sos, u2, axis=0)))
    if not out:
        raise DataError("prefilter: no data segments")
    return out


#: Default high-pass corner of the identification prefilter, rad/s: above
#: the slow wander gusts leave in the trim (u and v gusts vary at V / L, below
#: 0.15 rad/s at the test points), below most of the Table 2 sweep (0.3 ..
#: 12 rad/s), whose first seconds it thins out; chosen by the held-out
#: scores (docs/air-and-sensors.md: 0, 0.2, 0.3 and 0.5 rad/s compared).
DEFAULT_HIGHPASS_RAD_S = 0.5


def highpass(x: np.ndarray, dt: float, corner_rad_s: float = DEFAULT_HIGHPASS_RAD_S,
             order: int = 2) -> np.ndarray:
    """``x`` (N,) or (N, k) through a zero-phase Butterworth high-pass
    (``corner_rad_s`` rad/s, forward-backward, so its order doubles):
    the prefilter L of Ljung's sec. 14.4 applied to remove what the
    excitation did not cause (a slowly moving trim) rather than noise."""
    from scipy.signal import butter, sosfiltfilt

    if not (math.isfinite(dt) and dt > 0):
        raise DataError(f"prefilter: dt must be a positive sample period in s, got {dt!r}")
    nyquist = math.pi / dt
    if not (math.isfinite(corner_rad_s) and 0 < corner_rad_s < nyquist):
        raise DataError(f"prefilter: the high-pass corner must be between 0 and {nyquist:g} rad/s, "
                        f"got {corner_rad_s!r}")
    sos = butter(order, corner_rad_s / nyquist, "highpass", output="sos")
    x = np.asarray(x, dtype=float)
    pad = 3 * (2 * len(sos) + 1)
    if len(x) <= pad:
        raise DataError(f"prefilter: {len(x)} samples, needs more than {pad}")
    if not np.all(np.isfinite(x)):
        raise DataError("prefilter: non-finite samples")
    return sosfiltfilt(sos, x, axis=0)
