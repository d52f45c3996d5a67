"""What every identified model shares: the NarxModel protocol, the layout
of the regression vector, and prediction one step ahead and in free run.

A model is discrete at ``dt`` (the control period, s) in deviation-from-trim
coordinates: outputs are attitude angles (rad), inputs normalised commands
(-1..1) and scheduling variables (e.g. airspeed, m/s). The regression
vector at time t, for outputs y_1..y_m and inputs u_1..u_k, is::

    phi(t) = [y_1(t-1..t-ny), ..., y_m(t-1..t-ny), u_1(t-1..t-nu), ..., u_k(t-1..t-nu)]

and the model maps it to y(t). Data are arrays ``y`` of shape (N, m) and
``u`` of shape (N, k), one row per sample; several separate records (test
segments) are passed as a list of such pairs and never joined, so no
regressor straddles two records.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Mapping, Protocol, Sequence, Union, runtime_checkable

import numpy as np

from .errors import DataError

Segments = Sequence[tuple[np.ndarray, np.ndarray]]
DataLike = Union[tuple[np.ndarray, np.ndarray], Segments]


@runtime_checkable
class NarxModel(Protocol):
    """An identified discrete-time model y(t) = f(phi(t)) (see module doc)."""

    ny: int
    nu: int
    dt: float
    output_names: tuple[str, ...]
    input_names: tuple[str, ...]

    def predict(self, phi: np.ndarray) -> np.ndarray:
        """(..., n_reg) regression vectors -> (..., n_out) outputs, vectorised."""
        ...


def _names(owner: str, field: str, names: Sequence[str]) -> tuple[str, ...]:
    if isinstance(names, str):
        raise DataError(f"{owner}.{field} must be a sequence of names, got the string {names!r}")
    out = tuple(str(n) for n in names)
    if not out:
        raise DataError(f"{owner}.{field} must name at least one signal")
    if len(set(out)) != len(out):
        raise DataError(f"{owner}.{field} has repeated names: {out}")
    return out


@dataclass(frozen=True)
class RegressorLayout:
    """The regression vector of a NARX model: which signals, which lags.

    ``ny`` lags of each output, ``nu`` lags of each input (both >= 1),
    ``dt`` the sample period in s.
    """

    output_names: tuple[str, ...]
    input_names: tuple[str, ...]
    ny: int = 2
    nu: int = 1
    dt: float = 0.01

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "output_names", _names("RegressorLayout", "output_names", self.output_names))
        s(self, "input_names", _names("RegressorLayout", "input_names", self.input_names))
        for name in ("ny", "nu"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise DataError(f"RegressorLayout.{name} must be an integer >= 1, got {v!r}")
            s(self, name, int(v))
        if not (isinstance(self.dt, (int, float)) and math.isfinite(self.dt) and self.dt > 0):
            raise DataError(f"RegressorLayout.dt must be a positive sample period in s, got {self.dt!r}")
        s(self, "dt", float(self.dt))

    @property
    def n_out(self) -> int:
        return len(self.output_names)

    @property
    def n_in(self) -> int:
        return len(self.input_names)

    @property
    def n_reg(self) -> int:
        return self.n_out * self.ny + self.n_in * self.nu

    @property
    def lag(self) -> int:
        """Samples of history a regression vector needs: max(ny, nu)."""
        return max(self.ny, self.nu)

    def regressor_names(self) -> tuple[str, ...]:
        """Names of the entries of phi, e.g. ``("roll(t-1)", "roll(t-2)", "roll_cmd(t-1)")``."""
        out = [f"{n}(t-{i})" for n in self.output_names for i in range(1, self.ny + 1)]
        out += [f"{n}(t-{i})" for n in self.input_names for i in range(1, self.nu + 1)]
        return tuple(out)

    def block(self, name: str) -> slice:
        """Positions in phi of every lag of the signal ``name``, lag 1 first:
        an output's ``ny`` entries or an input's ``nu``."""
        if name in self.output_names:
            j = self.output_names.index(name)
            return slice(j * self.ny, (j + 1) * self.ny)
        if name in self.input_names:
            start = self.n_out * self.ny + self.input_names.index(name) * self.nu
            return slice(start, start + self.nu)
        raise DataError(f"{name!r} is not a signal of the regressor (outputs {self.output_names}, "
                        f"inputs {self.input_names})")

    def output_lag1_index(self) -> np.ndarray:
        """Positions in phi of y_j(t-1), one per output."""
        return np.arange(self.n_out) * self.ny

    def segments(self, data: DataLike, where: str = "data") -> list[tuple[np.ndarray, np.ndarray]]:
        """Check and normalise ``data`` to a list of (y (N, m), u (N, k)) float arrays.

        Raises DataError naming the segment for a wrong shape, NaN/inf, or a
        segment shorter than ``lag + 1`` samples.
        """
        if isinstance(data, tuple) and len(data) == 2 and isinstance(data[0], np.ndarray):
            data = [data]
        out = []
        for i, item in enumerate(data):
            try:
                y, u = item
            except (TypeError, ValueError):
                raise DataError(f"{where}: segment {i} must be a pair (y, u)") from None
            y = np.asarray(y, dtype=float)
            u = np.asarray(u, dtype=float)
            if y.ndim == 1 and self.n_out == 1:
                y = y[:, None]
            if u.ndim == 1 and self.n_in == 1:
                u = u[:, None]
            if y.ndim != 2 or y.shape[1] != self.n_out:
                raise DataError(f"{where}: segment {i} y has shape {y.shape}, expected (N, {self.n_out}) "
                                f"for outputs {self.output_names}")
            if u.ndim != 2 or u.shape[1] != self.n_in:
                raise DataError(f"{where}: segment {i} u has shape {u.shape}, expected (N, {self.n_in}) "
                                f"for inputs {self.input_names}")
            if len(y) != len(u):
                raise DataError(f"{where}: segment {i} has {len(y)} output samples but {len(u)} input samples")
            if len(y) < self.lag + 1:
                raise DataError(f"{where}: segment {i} has {len(y)} samples, needs at least {self.lag + 1}")
            for arr, names, kind in ((y, self.output_names, "output"), (u, self.input_names, "input")):
                bad = ~np.isfinite(arr)
                if bad.any():
                    col = int(np.nonzero(bad.any(axis=0))[0][0])
                    row = int(np.nonzero(bad[:, col])[0][0])
                    raise DataError(f"{where}: segment {i} {kind} {names[col]!r} is not finite "
                                    f"at sample {row} ({arr[row, col]})")
            out.append((y, u))
        if not out:
            raise DataError(f"{where}: no data segments")
        return out

    def build(self, y: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Regression vectors and targets of one segment.

        Returns ``phi`` (N - lag, n_reg) and ``target`` (N - lag, m): row r
        is time t = lag + r.
        """
        n = len(y)
        p = self.lag
        cols = [y[p - i:n - i, j] for j in range(self.n_out) for i in range(1, self.ny + 1)]
        cols += [u[p - i:n - i, j] for j in range(self.n_in) for i in range(1, self.nu + 1)]
        return np.stack(cols, axis=1), y[p:].copy()

    def build_all(self, data: DataLike, where: str = "data") -> tuple[np.ndarray, np.ndarray]:
        """:meth:`build` over every segment of ``data``, rows concatenated."""
        parts = [self.build(y, u) for y, u in self.segments(data, where)]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def shift_index(self) -> np.ndarray:
        """Gather index taking ``concat([phi(t), y(t), u(t)])`` to phi(t+1)."""
        n_reg, m = self.n_reg, self.n_out
        idx = []
        for j in range(m):
            idx.append(n_reg + j)
            idx += [j * self.ny + i for i in range(self.ny - 1)]
        base = m * self.ny
        for j in range(self.n_in):
            idx.append(n_reg + m + j)
            idx += [base + j * self.nu + i for i in range(self.nu - 1)]
        return np.asarray(idx, dtype=np.intp)

    def shift(self, phi: np.ndarray, y: np.ndarray, u: np.ndarray) -> np.ndarray:
        """phi(t+1) from phi(t), y(t) (..., m) and u(t) (..., k); vectorised."""
        return np.concatenate([phi, y, u], axis=-1)[..., self.shift_index()]

    def initial_phi(self, y_hist: np.ndarray, u_hist: np.ndarray) -> np.ndarray:
        """phi(t) from the ``lag`` samples before t: y_hist (..., lag, m),
        u_hist (..., lag, k), oldest first."""
        p = self.lag
        cols = [y_hist[..., p - i, j] for j in range(self.n_out) for i in range(1, self.ny + 1)]
        cols += [u_hist[..., p - i, j] for j in range(self.n_in) for i in range(1, self.nu + 1)]
        return np.stack(cols, axis=-1)


def check_excitation(layout: RegressorLayout, segments: Segments) -> None:
    """Raise DataError naming the first input or output that never changes
    over all segments: a constant signal cannot be identified."""
    for k, (names, kind) in enumerate(((layout.output_names, "output"), (layout.input_names, "input"))):
        values = np.concatenate([np.asarray(s[k], dtype=float).reshape(len(s[k]), -1) for s in segments])
        for j, name in enumerate(names):
            col = values[:, j]
            if np.ptp(col) <= 1e-12 * max(1.0, float(np.abs(col).max())):
                raise DataError(f"{kind} {name!r} has no excitation: constant {col[0]:g} over all "
                                f"{len(col)} samples")


Ranges = Mapping[str, tuple[float, float]]


def signal_ranges(layout: RegressorLayout, data: DataLike) -> Ranges:
    """(min, max) of every output and input over ``data``: the envelope a
    model was identified in (outside it the Gaussians say nothing and the
    linear part extrapolates)."""
    segments = layout.segments(data, "range data")
    out: dict[str, tuple[float, float]] = {}
    for k, names in enumerate((layout.output_names, layout.input_names)):
        values = np.concatenate([s[k] for s in segments])
        for j, name in enumerate(names):
            out[name] = (float(values[:, j].min()), float(values[:, j].max()))
    return MappingProxyType(out)


def checked_ranges(layout: RegressorLayout, ranges: Mapping[str, Any] | None, owner: str) -> Ranges | None:
    """Validate a ranges mapping (names of the layout, finite lo <= hi); read-only copy."""
    if ranges is None:
        return None
    known = layout.output_names + layout.input_names
    out: dict[str, tuple[float, float]] = {}
    for name, pair in ranges.items():
        if name not in known:
            raise DataError(f"{owner} ranges name {name!r}, which is not a signal of the model {known}")
        try:
            lo, hi = (float(v) for v in pair)
        except (TypeError, ValueError):
            raise DataError(f"{owner} range of {name!r} must be a pair (min, max), got {pair!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise DataError(f"{owner} range of {name!r} must be finite with min <= max, got {pair!r}")
        out[name] = (lo, hi)
    return MappingProxyType(out)


def outside_ranges(ranges: Ranges, layout: RegressorLayout, y: np.ndarray, u: np.ndarray,
                   margin: float = 0.0) -> dict[str, float]:
    """Fraction of samples of each signal outside its identified range,
    widened by ``margin`` times the range's width on each side; only the
    signals that leave it. ``y`` (..., m), ``u`` (..., k)."""
    out = {}
    for arr, names in ((np.asarray(y), layout.output_names), (np.asarray(u), layout.input_names)):
        for j, name in enumerate(names):
            if name not in ranges:
                continue
            lo, hi = ranges[name]
            pad = margin * (hi - lo)
            col = arr[..., j]
            frac = float(np.mean((col < lo - pad) | (col > hi + pad))) if col.size else 0.0
            if frac > 0:
                out[name] = frac
    return out


def layout_of(model: NarxModel) -> RegressorLayout:
    """The regressor layout a model declares."""
    return RegressorLayout(model.output_names, model.input_names, model.ny, model.nu, model.dt)


def one_step(model: NarxModel, y: np.ndarray, u: np.ndarray) -> np.ndarray:
    """One-step-ahead prediction over one segment: (N - lag, m), row r is t = lag + r."""
    phi, _ = layout_of(model).build(y, u)
    return model.predict(phi)


def free_run(model: NarxModel, y: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Simulate from the input alone.

    ``y`` gives the initial condition (its first ``lag`` rows, shape
    (..., N_or_lag, m)); ``u`` (..., N, k) the input sequence. Leading dims
    broadcast (a batch of simulations). Returns (..., N, m): the first
    ``lag`` rows are the given initial outputs, the rest simulated. A
    simulation that diverges is carried on as inf/NaN (never raised): score
    it, do not trust it.
    """
    lay = layout_of(model)
    sim = getattr(model, "simulate", None)
    if sim is not None:
        return sim(y[..., :lay.lag, :], u)
    return simulate_generic(model, y[..., :lay.lag, :], u)


def simulate_generic(model: NarxModel, y0: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Free-run simulation with ``model.predict`` one step at a time (see :func:`free_run`)."""
    lay = layout_of(model)
    p = lay.lag
    u = np.asarray(u, dtype=float)
    y0 = np.asarray(y0, dtype=float)
    n = u.shape[-2]
    lead = np.broadcast_shapes(y0.shape[:-2], u.shape[:-2])
    out = np.empty(lead + (n, lay.n_out))
    out[..., :p, :] = y0[..., :p, :]
    u = np.broadcast_to(u, lead + u.shape[-2:])
    phi = lay.initial_phi(out[..., :p, :], u[..., :p, :])
    idx = lay.shift_index()
    predict = model.predict
    # [phi(t), y(t), u(t)] in one buffer, gathered into phi(t+1)
    buf = np.empty(lead + (lay.n_reg + lay.n_out + lay.n_in,))
    b_phi = buf[..., :lay.n_reg]
    b_y = buf[..., lay.n_reg:lay.n_reg + lay.n_out]
    b_u = buf[..., lay.n_reg + lay.n_out:]
    with np.errstate(over="ignore", invalid="ignore"):
        for t in range(p, n):
            yt = predict(phi)
            out[..., t, :] = yt
            b_phi[...] = phi
            b_y[...] = yt
            b_u[...] = u[..., t, :]
            phi = buf[..., idx]
    return out
