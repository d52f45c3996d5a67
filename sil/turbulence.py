"""Dryden continuous turbulence (MIL-F-8785C, MIL-HDBK-1797) in the time
domain, pure numpy, stationary and bounded in every flight condition,
hover included. The flight feeds it to JSBSim (:mod:`sil.fdm` writes the
gust to ``atmosphere/gust-*-fps``, which JSBSim adds to the steady wind);
``docs/air-and-sensors.md`` has the derivation, the sources and the
measured figures.

Why not JSBSim's own Dryden model (``turb-type`` 4, ``FGWinds``): it
advects the spatial spectra at the true airspeed, which contains the
previous step's gust (the gust feeds its own filter coefficients) and has
no lower bound, so in hover its time constants L/V and gains swing with
every gust and the Tustin recursion with coefficients changing every step
does not keep its variance: in a 1.8 m/s wind at 10 m, "light" grew to an
east gust std of 3.3 m/s (spec 1.46) and 11.5 m/s peak airspeed.

What this model does instead: each Dryden shaping filter written as a
stochastic differential equation in *distance travelled* s, normalised by
its scale length, ``dz = A z d(s/L) + B dW(s/L)`` with unit output
variance (Taylor's frozen-turbulence hypothesis), advanced exactly (matrix
exponential and the exact noise covariance of the step) over
``ds = V dt`` with ``V = max(|v_ground - w_mean|, v_min)``: the speed
through the *mean* air mass, gust excluded (no feedback), floored at
``v_min`` (1 m/s). The stationary covariance of a normalised filter does
not depend on V or L, so whatever the history of V and of the height the
state stays N(0, P) and the gust std is sigma(h) at every instant, for
every seed and every dt; the state starts in that distribution (no warm-up).

The floor ``v_min``: MIL-F-8785C's spectra are spatial and give no
advection speed for a hovering vehicle (MathWorks' Dryden blocks: the
frozen-turbulence assumption holds only when the aircraft's speed is large
against the wind and the gusts). Real eddies decorrelate by their own
evolution over a Lagrangian time of order L/sigma, as if advected at about
sigma (1.46 m/s for light turbulence at 10 m); 1 m/s is the conservative
(slowest decorrelation) end, bounding the time constants at L/v_min.

Axes: the gusts are generated in the turbulence frame (x horizontal along
the relative mean flow, y to its right, z down; MIL-F-8785C low-altitude
model) and rotated to NED; the frame follows the flow's azimuth when it is
faster than ``v_min`` and keeps its sign continuous (u -> -u, v -> -v is a
symmetry of the statistics), so it never jumps.

Intensities and scales (MIL-F-8785C, 3.7.1-3.7.3; h in ft above ground,
floored at 10 ft):

* low altitude (h < 1000 ft): L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2,
  sigma_w = 0.1 W20, sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4,
  W20 (wind at 20 ft) 15 / 30 / 45 kt for light / moderate / severe;
* medium/high altitude (h > 2000 ft): isotropic, L = 1750 ft, sigma from
  the probability-of-exceedance curves of Fig. 7 (light 1e-2, moderate
  1e-3, severe 1e-5; digitised as in JSBSim's ``FGWinds.cpp``);
* in between, sigma and L interpolated linearly.

Spectra (one-sided in spatial frequency Omega, rad/m):
``Phi_u = sigma_u^2 (2 L_u / pi) / (1 + (L_u Omega)^2)``,
``Phi_v,w = sigma^2 (L / pi) (1 + 3 (L Omega)^2) / (1 + (L Omega)^2)^2``;
in time ``omega = V Omega`` and ``Phi(omega) = Phi(Omega) / V``.
Transfer functions with s' = s L / V: u ``sqrt(2) / (1 + s')``; v, w
``(1 + sqrt(3) s') / (1 + s')^2``, state A = [[0, 1], [-1, -2]], B = [0, 1]',
output C = [1, sqrt(3)], stationary P = I/4.

Optional rotary gusts (MIL-HDBK-1797 Dryden forms, wingspan b): p_g a
first-order process over 4b/pi; q_g = -dw_g/dx and r_g = dv_g/dx low-passed
over 4b/pi and 3b/pi (an approximation while V dt << b). JSBSim takes no
external rotary gust, so the flight uses u, v, w only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from kernel.errors import ConfigError

FT = 0.3048  # m per ft
KNOT = 1852.0 / 3600.0  # m/s per kt

LEVELS = ("light", "moderate", "severe")
#: Wind speed at 20 ft per level, kt (MIL-F-8785C 3.7.3.4).
W20_KNOTS = {"light": 15.0, "moderate": 30.0, "severe": 45.0}
#: Probability-of-exceedance curve per level (Fig. 7: 3 = 1e-2, 4 = 1e-3, 6 = 1e-5).
POE_INDEX = {"light": 3, "moderate": 4, "severe": 6}

# MIL-F-8785C Fig. 7 (p. 49): rms turbulence amplitude (ft/s) against altitude
# (ft) per probability-of-exceedance curve 1..7 (2e-1, 1e-1, 1e-2, 1e-3, 1e-4,
# 1e-5, 1e-6), as digitised in JSBSim FGWinds.cpp (POE_Table).
_POE_ALT_FT = np.array([500.0, 1750.0, 3750.0, 7500.0, 15000.0, 25000.0, 35000.0,
                        45000.0, 55000.0, 65000.0, 75000.0, 80000.0])
_POE_SIGMA_FPS = {
    1: (3.2, 2.2, 1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    2: (4.2, 3.6, 3.3, 1.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    3: (6.6, 6.9, 7.4, 6.7, 4.6, 2.7, 0.4, 0.0, 0.0, 0.0, 0.0, 0.0),
    4: (8.6, 9.6, 10.6, 10.1, 8.0, 6.6, 5.0, 4.2, 2.7, 0.0, 0.0, 0.0),
    5: (11.8, 13.0, 16.0, 15.1, 11.6, 9.7, 8.1, 8.2, 7.9, 4.9, 3.2, 2.1),
    6: (15.6, 17.6, 23.0, 23.6, 22.1, 20.0, 16.0, 15.1, 12.1, 7.9, 6.2, 5.1),
    7: (18.7, 21.5, 28.4, 30.2, 30.7, 31.0, 25.2, 23.1, 17.5, 10.7, 8.4, 7.2),
}

LOW_ALT_FT = 1000.0
HIGH_ALT_FT = 2000.0
MIN_ALT_FT = 10.0  # the low-altitude formulas are floored at 10 ft
HIGH_ALT_SCALE_FT = 1750.0  # Dryden scale length above 2000 ft (3.7.2.1)

DEFAULT_V_MIN = 1.0  # m/s, see the module docstring
_SQRT3 = math.sqrt(3.0)
_NORMALS_PER_STEP = 6  # u 1, v 2, w 2, p 1: always drawn, so u, v, w never depend on the options


@dataclass(frozen=True)
class DrydenParams:
    """Intensities sigma (m/s) and scale lengths L (m) at one height."""

    sigma_u: float
    sigma_v: float
    sigma_w: float
    L_u: float
    L_v: float
    L_w: float

    @property
    def sigmas(self) -> tuple[float, float, float]:
        return (self.sigma_u, self.sigma_v, self.sigma_w)


def _poe_sigma_mps(poe_index: int, h_ft: float) -> float:
    return float(np.interp(h_ft, _POE_ALT_FT, _POE_SIGMA_FPS[poe_index])) * FT


def dryden_params(h_m: float, w20_mps: float, poe_index: int = 3) -> DrydenParams:
    """MIL-F-8785C intensities and scales at ``h_m`` m above ground for a
    wind of ``w20_mps`` at 20 ft (low altitude) and the
    probability-of-exceedance curve ``poe_index`` (medium/high altitude)."""
    h = max(h_m / FT, MIN_ALT_FT)
    if h <= LOW_ALT_FT:
        k = 0.177 + 0.000823 * h  # 3.7.3.4, Figs. 10-11
        sw = 0.1 * w20_mps
        su = sw / k**0.4
        lu = h / k**1.2 * FT
        return DrydenParams(su, su, sw, lu, lu, h * FT)
    s_hi = _poe_sigma_mps(poe_index, max(h, HIGH_ALT_FT))
    if h >= HIGH_ALT_FT:
        l_hi = HIGH_ALT_SCALE_FT * FT
        return DrydenParams(s_hi, s_hi, s_hi, l_hi, l_hi, l_hi)
    f = (h - LOW_ALT_FT) / (HIGH_ALT_FT - LOW_ALT_FT)  # linear blend 1000..2000 ft
    s = (1 - f) * 0.1 * w20_mps + f * s_hi
    length = ((1 - f) * LOW_ALT_FT + f * HIGH_ALT_SCALE_FT) * FT
    return DrydenParams(s, s, s, length, length, length)


def level_params(level: str) -> tuple[float, int]:
    """(W20 in m/s, probability-of-exceedance curve) of a MIL-F-8785C level."""
    if level not in W20_KNOTS:
        raise ConfigError(f"turbulence level {level!r} is not one of {', '.join(LEVELS)}", key="turbulence")
    return W20_KNOTS[level] * KNOT, POE_INDEX[level]


def spec_params(level: str, h_m: float) -> DrydenParams:
    """The specification's intensities and scales of ``level`` at ``h_m``."""
    return dryden_params(h_m, *level_params(level))


# -- exact discretisation of the normalised shaping filters --------------------

_SERIES_TERMS = 9  # remainder (2x)^9 / 9! < 3e-15 relative for x < 0.05
# I_k(x) = int_0^x s^k e^{-2s} ds = x^(k+1) sum_n c_kn x^n, c_kn = (-2)^n / (n! (n + k + 1)),
# the coefficients highest order first, one triple per power (Horner).
_SERIES = tuple(tuple((-2.0) ** n / (math.factorial(n) * (n + k + 1)) for k in range(3))
                for n in reversed(range(_SERIES_TERMS)))


def _series_i012(x: float) -> tuple[float, float, float]:
    s0 = s1 = s2 = 0.0
    for c0, c1, c2 in _SERIES:
        s0 = s0 * x + c0
        s1 = s1 * x + c1
        s2 = s2 * x + c2
    return x * s0, x * x * s1, x * x * x * s2


def second_order_step(x: float) -> tuple[float, float, float, float, float, float, float]:
    """Exact discretisation over a normalised distance ``x = ds / L`` of
    ``dz = A z dx + B dW``, A = [[0, 1], [-1, -2]], B = [0, 1]':

    Phi = e^{-x} [[1 + x, x], [-x, 1 - x]] (A + I is nilpotent), and the
    Cholesky factor of the step's noise covariance
    Qd = int_0^x g g' ds, g(s) = e^{As} B = e^{-s} [s, 1 - s]':
    Qd = [[I2, I1 - I2], [I1 - I2, I0 - 2 I1 + I2]], I_k = int_0^x s^k e^{-2s} ds.
    Returns (phi11, phi12, phi21, phi22, l11, l21, l22)."""
    e = math.exp(-x)
    if x < 0.05:  # the closed forms lose digits to cancellation here (I2 ~ x^3 / 3)
        i0, i1, i2 = _series_i012(x)
    else:
        e2 = e * e
        i0 = 0.5 * (1.0 - e2)
        i1 = 0.25 * (1.0 - e2 * (1.0 + 2.0 * x))
        i2 = 0.25 * (1.0 - e2 * (1.0 + 2.0 * x + 2.0 * x * x))
    q11, q12, q22 = i2, i1 - i2, i0 - 2.0 * i1 + i2
    l11 = math.sqrt(q11)
    l21 = q12 / l11
    l22 = math.sqrt(max(q22 - l21 * l21, 0.0))
    return e * (1.0 + x), e * x, -e * x, e * (1.0 - x), l11, l21, l22


def first_order_step(x: float) -> tuple[float, float]:
    """``dz = -z dx + sqrt(2) dW`` (unit variance) over ``x``: z' = a z + b n exactly."""
    return math.exp(-x), math.sqrt(-math.expm1(-2.0 * x))


# -- the spectra, for tests and documentation ------------------------------------


def dryden_psd_hz(f_hz: np.ndarray | Sequence[float] | float, V: float,
                  p: DrydenParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One-sided temporal PSDs (m^2/s^2/Hz) of u, v, w at advection speed
    ``V`` m/s: S(f) = 2 pi Phi(Omega = 2 pi f / V) / V (integral over f >= 0
    is sigma^2)."""
    f = np.asarray(f_hz, dtype=float)
    om = 2 * np.pi * f / V

    def lateral(s: float, length: float) -> np.ndarray:
        x2 = (length * om) ** 2
        return 2 * np.pi / V * s**2 * length / np.pi * (1 + 3 * x2) / (1 + x2) ** 2

    su = 2 * np.pi / V * p.sigma_u**2 * 2 * p.L_u / np.pi / (1 + (p.L_u * om) ** 2)
    return su, lateral(p.sigma_v, p.L_v), lateral(p.sigma_w, p.L_w)


def rotary_sigmas(p: DrydenParams, wingspan_m: float) -> tuple[float, float, float]:
    """The specification's rms of p_g, q_g, r_g (rad/s), by integrating
    their (spatial, hence speed-independent) spectra."""
    b = wingspan_m
    sp2 = 0.1 * math.pi**2 * p.sigma_w**2 * (math.pi * p.L_w / (4 * b)) ** (1 / 3) / (p.L_w * b)
    om = np.logspace(-6, 4, 200001)  # spatial frequency rad/m

    def lat(s: float, length: float) -> np.ndarray:
        x2 = (length * om) ** 2
        return s**2 * length / np.pi * (1 + 3 * x2) / (1 + x2) ** 2

    phq = om**2 / (1 + (4 * b * om / np.pi) ** 2) * lat(p.sigma_w, p.L_w)
    phr = om**2 / (1 + (3 * b * om / np.pi) ** 2) * lat(p.sigma_v, p.L_v)
    trap = getattr(np, "trapezoid", None) or np.trapz  # numpy < 2 has only trapz
    return math.sqrt(sp2), math.sqrt(trap(phq, om)), math.sqrt(trap(phr, om))


# -- the generator ---------------------------------------------------------------


class DrydenTurbulence:
    """Stationary Dryden gust generator; one instance per run.

    ``rng``: a ``numpy.random.Generator``, the only source of randomness
    (same seed, same gusts). ``level``: "light", "moderate" or "severe"; or
    give ``w20_mps`` (and ``poe_index``) directly. ``mean_wind_ned``: the
    steady wind (m/s), subtracted from the ground velocity by
    :meth:`step_ned` and orienting the frame at the start. ``wingspan_m``
    enables the rotary gusts.

    :meth:`step` advances by ``dt`` s at ``airspeed`` (m/s relative to the
    *mean* air, floored at ``v_min``) and height ``h_m`` (m above ground)
    and returns the gust in NED (m/s) as a tuple. After a step ``uvw``
    holds the gust in the turbulence frame and ``pqr`` the rotary gusts
    (rad/s; zeros unless ``wingspan_m``).
    """

    def __init__(self, rng: np.random.Generator, level: str = "light", *,
                 w20_mps: float | None = None, poe_index: int | None = None,
                 mean_wind_ned: Sequence[float] = (0.0, 0.0, 0.0), v_min: float = DEFAULT_V_MIN,
                 wingspan_m: float | None = None, azimuth_rad: float | None = None,
                 block: int = 4096) -> None:
        if not isinstance(rng, np.random.Generator):
            raise ConfigError("turbulence: rng must be a numpy.random.Generator")
        lw, li = level_params(level)
        self.level = level
        self.w20_mps = float(lw if w20_mps is None else w20_mps)
        self.poe_index = int(li if poe_index is None else poe_index)
        if self.poe_index not in _POE_SIGMA_FPS:
            raise ConfigError(f"turbulence: poe_index {self.poe_index} is not in 1..7")
        if not (math.isfinite(self.w20_mps) and self.w20_mps >= 0):
            raise ConfigError(f"turbulence: w20_mps must be >= 0, got {w20_mps!r}")
        if not (math.isfinite(v_min) and v_min > 0):
            raise ConfigError(f"turbulence: v_min must be > 0 m/s, got {v_min!r}")
        if wingspan_m is not None and not (math.isfinite(wingspan_m) and wingspan_m > 0):
            raise ConfigError(f"turbulence: wingspan_m must be > 0, got {wingspan_m!r}")
        self.v_min = float(v_min)
        self.wingspan_m = None if wingspan_m is None else float(wingspan_m)
        self.mean_wind_ned = tuple(float(x) for x in mean_wind_ned)
        if len(self.mean_wind_ned) != 3 or not all(math.isfinite(x) for x in self.mean_wind_ned):
            raise ConfigError(f"turbulence: mean_wind_ned must be 3 finite numbers, got {mean_wind_ned!r}")
        self.rng = rng
        self._block = int(block) * _NORMALS_PER_STEP
        self._buf = rng.standard_normal(self._block).tolist()
        self._k = 0
        wn, we = self.mean_wind_ned[0], self.mean_wind_ned[1]
        if azimuth_rad is not None:
            self.azimuth = float(azimuth_rad)
        else:
            self.azimuth = math.atan2(we, wn) if math.hypot(wn, we) > 1e-9 else 0.0
        self._cos, self._sin = math.cos(self.azimuth), math.sin(self.azimuth)
        # Stationary start: z_u ~ N(0, 1), z_v, z_w ~ N(0, I/4), z_p ~ N(0, 1).
        n = rng.standard_normal(6)
        self.zu = float(n[0])
        self.zv = [0.5 * float(n[1]), 0.5 * float(n[2])]
        self.zw = [0.5 * float(n[3]), 0.5 * float(n[4])]
        self.zp = float(n[5])
        self.q_state = 0.0  # filtered gradients start at 0: a transient of a few 4b/(pi V)
        self.r_state = 0.0
        self._h = math.nan
        self._params: DrydenParams | None = None
        self._prev_vw: tuple[float, float] | None = None
        self.uvw = (0.0, 0.0, 0.0)
        self.pqr = (0.0, 0.0, 0.0)
        self.steps = 0

    def params(self, h_m: float) -> DrydenParams:
        """Intensities and scales at ``h_m`` (cached while the height holds)."""
        if h_m != self._h:
            self._params = dryden_params(h_m, self.w20_mps, self.poe_index)
            self._h = h_m
        return self._params  # type: ignore[return-value]

    def _normals(self) -> list[float]:
        k = self._k
        if k + _NORMALS_PER_STEP > self._block:
            self._buf = self.rng.standard_normal(self._block).tolist()
            k = 0
        self._k = k + _NORMALS_PER_STEP
        return self._buf[k:k + _NORMALS_PER_STEP]

    def set_flow_azimuth(self, azimuth_rad: float) -> None:
        """Turn the turbulence frame to the horizontal relative-flow azimuth,
        keeping the axis sign continuous (never a turn of more than 90 deg)."""
        d = math.remainder(azimuth_rad - self.azimuth, 2 * math.pi)
        if d > math.pi / 2:
            d -= math.pi
        elif d < -math.pi / 2:
            d += math.pi
        if d:
            self.azimuth = math.remainder(self.azimuth + d, 2 * math.pi)
            self._cos, self._sin = math.cos(self.azimuth), math.sin(self.azimuth)

    def step(self, dt: float, airspeed: float, h_m: float,
             flow_azimuth: float | None = None) -> tuple[float, float, float]:
        """Advance ``dt`` s at ``airspeed`` m/s and ``h_m`` m; the NED gust, m/s."""
        if not (dt > 0 and math.isfinite(dt)):
            raise ConfigError(f"turbulence: dt must be > 0, got {dt!r}")
        if not (math.isfinite(airspeed) and math.isfinite(h_m)):
            raise ConfigError(f"turbulence: non-finite airspeed {airspeed!r} or height {h_m!r}")
        if flow_azimuth is not None:
            self.set_flow_azimuth(flow_azimuth)
        p = self.params(h_m)
        V = airspeed if airspeed > self.v_min else self.v_min
        ds = V * dt
        n0, n1, n2, n3, n4, n5 = self._normals()

        a, b = first_order_step(ds / p.L_u)
        self.zu = zu = a * self.zu + b * n0

        xv, xw = ds / p.L_v, ds / p.L_w
        f11, f12, f21, f22, l11, l21, l22 = second_order_step(xv)
        z0, z1 = self.zv
        z0, z1 = f11 * z0 + f12 * z1 + l11 * n1, f21 * z0 + f22 * z1 + l21 * n1 + l22 * n2
        self.zv = [z0, z1]
        v = p.sigma_v * (z0 + _SQRT3 * z1)
        if xw != xv:
            f11, f12, f21, f22, l11, l21, l22 = second_order_step(xw)
        z0, z1 = self.zw
        z0, z1 = f11 * z0 + f12 * z1 + l11 * n3, f21 * z0 + f22 * z1 + l21 * n3 + l22 * n4
        self.zw = [z0, z1]
        w = p.sigma_w * (z0 + _SQRT3 * z1)
        u = p.sigma_u * zu

        if self.wingspan_m is not None:
            self._rotary(ds, p, v, w, n5)
        self.uvw = (u, v, w)
        self.steps += 1
        c, s = self._cos, self._sin
        return (u * c - v * s, u * s + v * c, w)

    def _rotary(self, ds: float, p: DrydenParams, v: float, w: float, n: float) -> None:
        b = self.wingspan_m
        assert b is not None
        lp = 4 * b / math.pi
        sp = 0.1 * math.pi**2 * p.sigma_w**2 * (math.pi * p.L_w / (4 * b)) ** (1 / 3) / (p.L_w * b)
        a, c = first_order_step(ds / lp)
        self.zp = a * self.zp + c * n
        if self._prev_vw is None:
            dv = dw = 0.0
        else:
            dv, dw = (v - self._prev_vw[0]) / ds, (w - self._prev_vw[1]) / ds
        self._prev_vw = (v, w)
        cq = math.exp(-ds / lp)
        cr = math.exp(-ds / (3 * b / math.pi))
        self.q_state = cq * self.q_state - (1 - cq) * dw  # q_g = -dw_g/dx (Etkin)
        self.r_state = cr * self.r_state + (1 - cr) * dv  # r_g = +dv_g/dx
        self.pqr = (math.sqrt(sp) * self.zp, self.q_state, self.r_state)

    def step_ned(self, dt: float, v_ground_ned: Sequence[float], h_m: float) -> tuple[float, float, float]:
        """:meth:`step` for a vehicle moving at ``v_ground_ned`` (m/s) through
        the mean wind: the speed and flow azimuth relative to the mean air."""
        mw = self.mean_wind_ned
        rn = float(v_ground_ned[0]) - mw[0]
        re = float(v_ground_ned[1]) - mw[1]
        rd = float(v_ground_ned[2]) - mw[2]
        horiz = math.hypot(rn, re)
        az = math.atan2(re, rn) if horiz > self.v_min else None
        return self.step(dt, math.sqrt(horiz * horiz + rd * rd), h_m, az)

    def run(self, n: int, dt: float, airspeed: float, h_m: float) -> np.ndarray:
        """``n`` steps at fixed conditions: an (n, 3) array of turbulence-frame
        gusts u, v, w, m/s (tests and figures)."""
        out = np.empty((n, 3))
        for i in range(n):
            self.step(dt, airspeed, h_m)
            out[i] = self.uvw
        return out

    # -- explicit state (checkpoint / restore) -------------------------------

    def get_state(self) -> dict:
        """Everything that determines the future gusts (a copy)."""
        return {"zu": self.zu, "zv": list(self.zv), "zw": list(self.zw), "zp": self.zp,
                "q": self.q_state, "r": self.r_state, "prev_vw": self._prev_vw,
                "azimuth": self.azimuth, "buf": list(self._buf), "k": self._k,
                "rng": self.rng.bit_generator.state, "steps": self.steps}

    def set_state(self, st: dict) -> None:
        """Restore a :meth:`get_state`."""
        self.zu, self.zv, self.zw, self.zp = st["zu"], list(st["zv"]), list(st["zw"]), st["zp"]
        self.q_state, self.r_state, self._prev_vw = st["q"], st["r"], st["prev_vw"]
        self.azimuth = st["azimuth"]
        self._cos, self._sin = math.cos(self.azimuth), math.sin(self.azimuth)
        self._buf, self._k, self.steps = list(st["buf"]), st["k"], st["steps"]
        self.rng.bit_generator.state = st["rng"]


__all__ = ["DrydenTurbulence", "DrydenParams", "dryden_params", "level_params", "spec_params",
           "dryden_psd_hz", "rotary_sigmas", "second_order_step", "first_order_step", "LEVELS",
           "DEFAULT_V_MIN"]
