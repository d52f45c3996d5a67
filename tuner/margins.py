"""Stability margins of the attitude loop on the identified model, and the
gain bounds they allow.

The loop is the autopilot's PID closed around the tuned channel of the
model linearised at trim (:func:`linearise`: exact for an ARX model, finite
differences of ``predict`` otherwise), each plant of a robustness set being
that channel times its effectiveness and delayed by its whole control
periods. Everything is discrete, at the control period ``dt``, in the
backward-shift ``q = z^-1``::

    G(q) = g q^d B(q) / A(q)          A = 1 + a1 q + ...,  B = b1 q + b2 q^2 + ...
    C(q) = kp + ki dt / (1 - q) + kd alpha (1 - q) / (dt (1 - (1 - alpha) q))

``C`` is :class:`autopilot.pid.PID` seen from the measurement (derivative
on the measurement through its first-order filter, ``alpha`` the filter's
coefficient at the PID's cut-off); the loop gain is ``L = C G``. A flight
load of the loop (:class:`tuner.closedloop.FlightLoad`, ``lambda`` through
the lag ``F(q) = beta / (1 - (1 - beta) q)``) is part of the plant:
``G / (1 - lambda F G)``.

For every candidate (vectorised over lanes) and plant:

* **stable**: every root of ``A (1 - q)(1 - (1 - alpha) q) dt + g q^d B N_C``
  (the closed loop's characteristic polynomial) lies inside the unit circle;
* **gain margin**, dB: ``-20 log10 |L|`` where the Nyquist curve crosses the
  negative real axis inside the unit circle (the smallest; ``inf`` if it
  never does): how much more loop gain makes it unstable;
* **phase margin**, deg: the angle between ``L`` and -1 where ``|L| = 1``
  (the smallest; ``180 + arg L`` for the usual lagging loop, and never
  negative: a stable loop that crosses with a lead is as far from -1);
* **delay margin**, s: the clockwise turn from ``L`` to -1 over the
  crossover frequency (the smallest): the extra delay that makes it unstable.

:mod:`tuner.bounds` turns them into the box the DE searches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from sysid.narx import layout_of

from .closedloop import CMD_SUFFIX, ClosedLoop, PlantVariant
from .errors import TunerError

#: Frequencies the margins are read at: rad/s from this to Nyquist.
OMEGA_MIN = 0.05
N_OMEGA = 600
_CHUNK = 256


@dataclass(frozen=True)
class MarginSpec:
    """The margins a design must keep: ``gain_db`` dB of gain margin and
    ``phase_deg`` deg of phase margin on the model (the nominal plant), with
    every other plant of the robustness set stable (defaults: the classic
    6 dB / 45 deg of MIL-F-9490D for flight controls, which asks them at
    nominal conditions and stability over the gain variations)."""

    gain_db: float = 6.0
    phase_deg: float = 45.0

    def __post_init__(self) -> None:
        for name, hi in (("gain_db", 40.0), ("phase_deg", 89.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not 0 <= v <= hi:
                raise TunerError(f"margin {name} must be a number in [0, {hi:g}], got {v!r}")
            object.__setattr__(self, name, float(v))

    def __str__(self) -> str:
        return f"gain margin >= {self.gain_db:g} dB, phase margin >= {self.phase_deg:g} deg"


@dataclass(frozen=True, eq=False)
class Margins:
    """Margins of S candidates on P plants: arrays (S, P). ``stable`` bool;
    ``gain_db`` dB, ``phase_deg`` deg, ``delay_s`` s (``inf`` when the
    curve never crosses; meaningless where not stable)."""

    stable: np.ndarray
    gain_db: np.ndarray
    phase_deg: np.ndarray
    delay_s: np.ndarray

    def worst(self) -> "Margins":
        """The worst plant of each candidate: (S,) arrays."""
        return Margins(self.stable.all(axis=-1), self.gain_db.min(axis=-1), self.phase_deg.min(axis=-1),
                       self.delay_s.min(axis=-1))

    def shortfall(self, spec: MarginSpec) -> np.ndarray:
        """(S,) how far each candidate falls short of ``spec`` on the nominal
        plant (the first), a fraction >= 0, with every plant stable (0: meets
        it; 1 or more: a plant of the set is not stable)."""
        gm = np.clip((spec.gain_db - self.gain_db[:, 0]) / max(spec.gain_db, 1.0), 0.0, 1.0)
        pm = np.clip((spec.phase_deg - self.phase_deg[:, 0]) / max(spec.phase_deg, 1.0), 0.0, 1.0)
        short = np.maximum(gm, pm)
        return np.where(self.stable.all(axis=-1), short, 1.0 + short)

    def nominal(self) -> "Margins":
        """The nominal plant's margins (the first): (S,) arrays."""
        return Margins(self.stable.all(axis=-1), self.gain_db[:, 0], self.phase_deg[:, 0], self.delay_s[:, 0])

    def meets(self, spec: MarginSpec) -> np.ndarray:
        return self.shortfall(spec) <= 0.0


def linearise(loop: ClosedLoop, step: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    """Tuned channel of ``loop``'s model as ARX coefficients (a, b).

    ``y(t) = -sum a_i y(t-i) + sum b_j u(t-j)`` with a (ny,), b (nu,):
    central differences of ``predict`` at trim (loop inputs and outputs 0,
    held inputs at their values), step ``step`` in regressor units. Exact
    for a linear model; a linearisation otherwise. Cross-coupling from the
    other loops is left out.
    """
    model = loop.model
    lay = layout_of(model)
    ny = lay.ny
    phi0 = np.zeros(lay.n_reg)
    for name, value in loop.scheduling.items():
        phi0[lay.block(name)] = value
    j = loop.output_names.index(loop.tuned)
    y_block, u_block = lay.block(loop.tuned), lay.block(loop.tuned + CMD_SUFFIX)
    cols = [*range(y_block.start, y_block.stop), *range(u_block.start, u_block.stop)]
    probe = np.repeat(phi0[None, :], 2 * len(cols), axis=0)
    for r, c in enumerate(cols):
        probe[2 * r, c] += step
        probe[2 * r + 1, c] -= step
    with np.errstate(all="ignore"):
        out = np.asarray(model.predict(probe), dtype=float)[:, j]
    deriv = (out[0::2] - out[1::2]) / (2.0 * step)
    if not np.isfinite(deriv).all():
        raise TunerError(f"the model's {loop.tuned!r} channel could not be linearised at trim (non-finite)")
    return -deriv[:ny], deriv[ny:]


def _filter_alpha(loop: ClosedLoop) -> float:
    """The PID's derivative filter coefficient (1: no filter)."""
    return float(loop.pid.build(0.0, 0.0, 0.0, loop.dt)._d_alpha)


def _pid_polys(gains: np.ndarray, dt: float, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """C = N / D in powers of q: N (S, 3), D (3,)."""
    beta = 1.0 - alpha
    kp, ki, kd = gains[:, 0:1], gains[:, 1:2], gains[:, 2:3]
    one_q_beta = np.polymul([1.0, -1.0], [1.0, -beta])      # (1 - q)(1 - beta q)
    N = kp * dt * one_q_beta + ki * dt * dt * np.array([1.0, -beta, 0.0]) \
        + kd * alpha * np.array([1.0, -2.0, 1.0])
    return N, dt * one_q_beta


class LoopMargins:
    """Margins of PID candidates around ``loop``'s linearised tuned channel
    on the plants ``plants`` (nominal first). Build once, call per population."""

    def __init__(self, loop: ClosedLoop, plants: Sequence[PlantVariant] = (PlantVariant(),), *,
                 coefficients: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        self.a, self.b = coefficients if coefficients is not None else linearise(loop)
        self.dt = loop.dt
        self.alpha = _filter_alpha(loop)
        self.plants = tuple(plants)
        fl = loop.loads.get(loop.tuned)
        self.load_gain = fl.gain if fl is not None else 0.0
        self.load_beta = 1.0 - math.exp(-self.dt / fl.tau) if fl is not None else 1.0
        w = np.geomspace(OMEGA_MIN, math.pi / self.dt * 0.999, N_OMEGA)
        self.omega = w
        q = np.exp(-1j * w * self.dt)
        A = np.polyval(np.r_[1.0, self.a][::-1], q)
        B = np.polyval(np.r_[0.0, self.b][::-1], q)
        F = self.load_beta / (1.0 - (1.0 - self.load_beta) * q)
        G = [v.gain * q ** v.delay * B / A for v in self.plants]
        self._G = np.stack([g / (1.0 - self.load_gain * F * g) for g in G])  # (P, F)
        self._q = q

    def __call__(self, gains: np.ndarray, *, every_plant: bool = False) -> Margins:
        """Margins of (S, 3) gains: stability on every plant, (S, P); the
        margins on the nominal plant, (S, 1), or on every plant with
        ``every_plant``, (S, P)."""
        g = np.atleast_2d(np.asarray(gains, dtype=float))
        N, D = _pid_polys(g, self.dt, self.alpha)
        qq = self._q
        G = self._G if every_plant else self._G[:1]
        den = np.polyval(D[::-1], qq)
        out = []
        for i in range(0, len(g), _CHUNK):  # (chunk, P, F) complex arrays stay small
            n = N[i:i + _CHUNK]
            C = (n[:, 0:1] + n[:, 1:2] * qq + n[:, 2:3] * qq * qq) / den  # (S, F)
            out.append(_margins(C[:, None, :] * G[None, :, :], self.omega))
        gm, pm, dm = (np.concatenate([o[j] for o in out]) for j in range(3))
        return Margins(self._stable(N, D, g[:, 1] == 0.0), gm, pm, dm)

    def _stable(self, N: np.ndarray, D: np.ndarray, no_i: np.ndarray) -> np.ndarray:
        """(S, P): the closed loop's roots inside the unit circle."""
        # all in ascending powers of q: A Fd D - lambda beta B D + B N Fd
        A = np.r_[1.0, self.a]
        S = N.shape[0]
        Fd = np.array([1.0, -(1.0 - self.load_beta)]) if self.load_gain else np.ones(1)
        out = np.empty((S, len(self.plants)), dtype=bool)
        AFD = np.convolve(np.convolve(A, Fd), D)
        for i, v in enumerate(self.plants):
            B = v.gain * np.r_[np.zeros(1 + v.delay), self.b]
            BNF = _convolve_rows(N, np.convolve(B, Fd))
            P = np.zeros((S, max(len(AFD), BNF.shape[1], len(B) + len(D) - 1)))
            P[:, :len(AFD)] += AFD
            P[:, :BNF.shape[1]] += BNF
            if self.load_gain:
                BD = -self.load_gain * self.load_beta * np.convolve(B, D)
                P[:, :len(BD)] += BD
            # ki = 0: the PID's integrator cancels out of the loop (its state
            # holds), a root at z = 1 exactly; divided out so that rounding
            # cannot put it outside the unit circle
            if no_i.any():
                Q = np.cumsum(P[no_i], axis=1)[:, :-1]  # P = (1 - q) Q
                out[no_i, i] = _schur_stable(Q)
            if (~no_i).any():
                out[~no_i, i] = _schur_stable(P[~no_i])
        return out


def _convolve_rows(rows: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Each row of ``rows`` (S, n) convolved with ``k``: (S, n + len(k) - 1)."""
    n = rows.shape[1]
    T = np.zeros((n, n + len(k) - 1))
    for j in range(n):
        T[j, j:j + len(k)] = k
    return rows @ T


def _schur_stable(P: np.ndarray) -> np.ndarray:
    """(S,) all roots in z inside the unit circle, for polynomials in q
    (rows, ascending powers: P(q) = p0 + p1 q + ...; z^n P(1/z) in z)."""
    S, n = P.shape
    while n > 1 and np.all(P[:, n - 1] == 0.0):
        n -= 1
    P = P[:, :n]
    if n == 1:
        return np.ones(S, dtype=bool)
    lead = P[:, 0:1]
    ok = np.abs(lead[:, 0]) > 0
    lead = np.where(ok[:, None], lead, 1.0)
    comp = np.zeros((S, n - 1, n - 1))
    comp[:, 0, :] = -P[:, 1:] / lead
    if n > 2:
        comp[:, 1:, :-1] = np.eye(n - 2)
    with np.errstate(all="ignore"):
        roots = np.linalg.eigvals(np.nan_to_num(comp, nan=0.0, posinf=1e300, neginf=-1e300))
    # a root on the unit circle to rounding is the PID's integrator when ki = 0
    # (its state cancels out of the loop and holds): not a loss of stability
    return ok & (np.abs(roots).max(axis=1) < 1.0 + 1e-9)


def _margins(L: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gain (dB), phase (deg) and delay (s) margins of loop gains L (..., F)."""
    re, im = L.real, L.imag
    mag = np.abs(L)
    # phase crossover: the curve crosses the negative real axis (Im changes sign with Re < 0)
    s0, s1 = im[..., :-1], im[..., 1:]
    cross = (np.signbit(s0) != np.signbit(s1)) & (s0 != s1)
    f = np.where(cross, s0 / np.where(cross, s0 - s1, 1.0), 0.0)
    re_c = re[..., :-1] + f * (re[..., 1:] - re[..., :-1])
    inside = cross & (re_c < 0.0) & (re_c > -1.0)
    with np.errstate(divide="ignore"):
        gm = np.where(inside, -20.0 * np.log10(np.where(inside, -re_c, 1.0)), np.inf).min(axis=-1)
    # gain crossover: |L| through 1
    lm = np.log(np.maximum(mag, 1e-300))
    c0, c1 = lm[..., :-1], lm[..., 1:]
    gx = (np.signbit(c0) != np.signbit(c1)) & (c0 != c1)
    h = np.where(gx, c0 / np.where(gx, c0 - c1, 1.0), 0.0)
    Lc = L[..., :-1] + h * (L[..., 1:] - L[..., :-1])
    ph = np.degrees(np.angle(Lc))  # (-180, 180]
    # the angle between L and -1 on the unit circle (either way round), and
    # the clockwise turn a delay needs to bring L onto -1
    pm_all = 180.0 - np.abs(ph)
    turn = np.mod(ph + 180.0, 360.0)
    lw = np.log(omega)
    wc = np.exp(lw[:-1] + h * (lw[1:] - lw[:-1]))
    pm = np.where(gx, pm_all, np.inf).min(axis=-1)
    dm = np.where(gx, np.radians(turn) / wc, np.inf).min(axis=-1)
    return gm, pm, dm
