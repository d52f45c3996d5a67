"""Linear ARX model by least squares (the paper's Eq. 21; the model class
of PX4's autotune): the baseline the RBF-NNARX model must beat.

For each output i, with the same regression vector as the RBF model::

    y_i(t) + sum_j sum_l a[i, j, l] y_j(t-1-l) = sum_j sum_l b[i, j, l] u_j(t-1-l) + c_i + e(t)

``a`` (m, m, ny) couples every output to the past of every output (the
joint roll+pitch model; for one axis it is (1, 1, ny)), ``b`` (m, k, nu)
every input; ``c`` (m,) is an intercept, zero unless fitted (data in
deviation-from-trim coordinates need none). Signs follow Eq. 21: a stable
first-order lag y(t) = 0.9 y(t-1) + 0.1 u(t-1) has a = -0.9, b = 0.1.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from .errors import DataError, SysidError
from .narx import DataLike, Ranges, RegressorLayout, check_excitation, checked_ranges, signal_ranges


@dataclass(frozen=True, eq=False)
class ArxModel:
    """A linear ARX model (implements :class:`sysid.narx.NarxModel`).

    ``a`` (m, m, ny), ``b`` (m, k, nu), ``c`` (m,): see the module doc.
    Units follow the data: a dimensionless, b in output units per input unit.
    ``ranges``: (min, max) of each signal in the fitting data (set by
    :func:`fit_arx`).
    """

    layout: RegressorLayout
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    ranges: Ranges | None = None
    _theta: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        lay = self.layout
        m, k = lay.n_out, lay.n_in
        s = object.__setattr__
        s(self, "ranges", checked_ranges(lay, self.ranges, "ArxModel"))
        for name, shape in (("a", (m, m, lay.ny)), ("b", (m, k, lay.nu)), ("c", (m,))):
            arr = np.array(getattr(self, name), dtype=float)
            if arr.shape != shape:
                raise SysidError(f"ArxModel.{name} has shape {arr.shape}, expected {shape}")
            if not np.all(np.isfinite(arr)):
                raise SysidError(f"ArxModel.{name} is not finite")
            arr.setflags(write=False)
            s(self, name, arr)
        # phi @ theta + c = y(t): phi's output block is [y_j(t-1..t-ny)] per j.
        theta = np.concatenate([-self.a.transpose(1, 2, 0).reshape(m * lay.ny, m),
                                self.b.transpose(1, 2, 0).reshape(k * lay.nu, m)])
        s(self, "_theta", np.ascontiguousarray(theta))

    # -- NarxModel --------------------------------------------------------------
    @property
    def ny(self) -> int:
        return self.layout.ny

    @property
    def nu(self) -> int:
        return self.layout.nu

    @property
    def dt(self) -> float:
        return self.layout.dt

    @property
    def output_names(self) -> tuple[str, ...]:
        return self.layout.output_names

    @property
    def input_names(self) -> tuple[str, ...]:
        return self.layout.input_names

    def predict(self, phi: np.ndarray) -> np.ndarray:
        """y(t) (..., m) from regression vectors phi (..., n_reg)."""
        phi = np.asarray(phi, dtype=float)
        try:
            return phi @ self._theta + self.c
        except ValueError:
            raise SysidError(f"ArxModel.predict: phi has shape {phi.shape}, the model takes "
                             f"(..., {self.layout.n_reg}) regressors {self.layout.regressor_names()}") from None

    @property
    def theta(self) -> np.ndarray:
        """(n_reg, m) least-squares coefficients: y(t) = phi(t) theta + c."""
        return self._theta

    def coefficients(self, output: int | str = 0) -> tuple[np.ndarray, np.ndarray]:
        """(a (m, ny), b (k, nu)) of one output, by index or name (Eq. 21 signs)."""
        i = self.output_names.index(output) if isinstance(output, str) else int(output)
        return self.a[i], self.b[i]

    def poles(self, output: int = 0) -> np.ndarray:
        """Roots of 1 + a_1 z^-1 + ... + a_ny z^-ny for one output's own lags
        (the discrete poles of a single-axis model; |p| < 1 is stable)."""
        return np.roots(np.concatenate([[1.0], self.a[output, output]]))

    def simulate(self, y0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Free run (see :func:`sysid.narx.free_run`)."""
        from .narx import simulate_generic

        return simulate_generic(self, y0, u)

    # -- serialisation ----------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        lay = self.layout
        d = {"kind": "arx",
             "structure": {"output_names": list(lay.output_names), "input_names": list(lay.input_names),
                           "ny": lay.ny, "nu": lay.nu, "dt": lay.dt},
             "parameters": {"a": self.a.tolist(), "b": self.b.tolist(), "c": self.c.tolist()}}
        if self.ranges is not None:
            d["ranges"] = {k: list(v) for k, v in self.ranges.items()}
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ArxModel":
        s = d["structure"]
        lay = RegressorLayout(tuple(s["output_names"]), tuple(s["input_names"]), s["ny"], s["nu"], s["dt"])
        p = d["parameters"]
        return cls(lay, p["a"], p["b"], p["c"], d.get("ranges"))

    def __repr__(self) -> str:
        lay = self.layout
        return (f"ArxModel({'+'.join(lay.output_names)} <- {'+'.join(lay.input_names)}, "
                f"ny={lay.ny}, nu={lay.nu}, dt={lay.dt})")


def fit_arx(data: DataLike, layout: RegressorLayout, *, intercept: bool = False,
            ridge: float = 0.0) -> ArxModel:
    """Least-squares ARX fit (Eq. 21) of every output on the full regression vector.

    ``data``: one (y (N, m), u (N, k)) pair or a list of segments;
    ``intercept``: also fit c; ``ridge``: Tikhonov weight relative to the
    mean squared regressor (0: plain least squares).
    Raises DataError for unusable data (NaN, too short, no excitation).
    """
    segments = layout.segments(data, "ARX data")
    check_excitation(layout, segments)
    phi, y = layout.build_all(segments, "ARX data")
    X = np.concatenate([phi, np.ones((len(phi), 1))], axis=1) if intercept else phi
    if len(X) <= X.shape[1]:
        raise DataError(f"ARX data has {len(X)} samples for {X.shape[1]} coefficients")
    if ridge < 0:
        raise DataError(f"ARX ridge must be >= 0, got {ridge}")
    if ridge > 0:
        scale = np.mean(X ** 2, axis=0)
        A = X.T @ X + np.diag(ridge * len(X) * scale)
        coef = np.linalg.solve(A, X.T @ y)
    else:
        coef = np.linalg.lstsq(X, y, rcond=None)[0]
    m, k = layout.n_out, layout.n_in
    theta = coef[:layout.n_reg]
    a = -theta[:m * layout.ny].reshape(m, layout.ny, m).transpose(2, 0, 1)
    b = theta[m * layout.ny:].reshape(k, layout.nu, m).transpose(2, 0, 1)
    c = coef[layout.n_reg] if intercept else np.zeros(m)
    return ArxModel(layout, a, b, c, signal_ranges(layout, segments))
