"""RBF-NNARX: a Gaussian radial-basis-function network over the NARX
regression vector (the paper's model, sec. 4-5, Table 3).

The map from phi(t) to y(t), in four stages::

    x = T phi                          fixed linear re-expression of the lags
    z = (x - x_mean) / x_std           normalised regressors
    h_j = exp(-|z - c_j|^2 / (2 s_j^2))    j = 1..n_hidden (Gaussian layer)
    o = W h + b  [+ L z]               linear output layer (normalised units)
    y(t) = [y(t-1) +] y_mean + y_std o

The paper's network is ``regressors="lags"`` (T = I), ``target="absolute"``
and no linear term. At 100 Hz that form has to build a near-identity map
(y(t) ~ 2 y(t-1) - y(t-2)) out of five bumps, which is why its one-step R2
(0.94-0.99 in Table 4) is below that of simply repeating the last sample.
The defaults here keep the same Gaussian layer and linear output layer but
give it inputs and a target it can resolve:

* ``regressors="differences"``: T maps each signal's lags to its latest
  value and successive differences, [y(t-1), y(t-1) - y(t-2), ...]. Same
  information, but the angular-rate-like difference gets its own scale in
  the normalisation instead of vanishing beside the angle.
* ``target="increment"``: the network predicts y(t) - y(t-1), so the
  integrator of an attitude angle is exact and the network's error does
  not pile up as a level error in simulation.
* ``linear=True``: the output layer also sees z directly ("RBF network with
  linear terms"): the linear ARX part is in the model, the Gaussians model
  what is not linear (saturation, airspeed scheduling).

All trained parameters live in one flat vector :attr:`RbfNarx.theta`,
ordered ``[centres (H x nz), log widths (H), weights (m x H), bias (m),
linear (m x nz)]``; centres and widths are in normalised units (z).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from .errors import DataError, SysidError
from .narx import RegressorLayout, simulate_generic

TARGETS = ("absolute", "increment")
REGRESSOR_FORMS = ("lags", "differences")


@dataclass(frozen=True)
class RbfStructure:
    """Structure of an RBF-NNARX model (everything but the numbers).

    ``layout``: signals, lags and sample period; ``n_hidden``: Gaussian
    neurons; ``target``, ``regressors``, ``linear``: see the module doc.
    """

    layout: RegressorLayout
    n_hidden: int = 5
    target: str = "increment"
    regressors: str = "differences"
    linear: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.layout, RegressorLayout):
            raise DataError(f"RbfStructure.layout must be a RegressorLayout, got {type(self.layout).__name__}")
        h = self.n_hidden
        if isinstance(h, bool) or not isinstance(h, (int, np.integer)) or h < 1:
            raise DataError(f"RbfStructure.n_hidden must be an integer >= 1, got {h!r}")
        object.__setattr__(self, "n_hidden", int(h))
        if self.target not in TARGETS:
            raise DataError(f"RbfStructure.target must be one of {TARGETS}, got {self.target!r}")
        if self.regressors not in REGRESSOR_FORMS:
            raise DataError(f"RbfStructure.regressors must be one of {REGRESSOR_FORMS}, got {self.regressors!r}")
        if not isinstance(self.linear, bool):
            raise DataError(f"RbfStructure.linear must be true or false, got {self.linear!r}")

    @classmethod
    def paper(cls, layout: RegressorLayout, n_hidden: int = 5) -> "RbfStructure":
        """The paper's literal network: raw lags in, absolute output, no linear term."""
        return cls(layout, n_hidden, target="absolute", regressors="lags", linear=False)

    @property
    def n_z(self) -> int:
        return self.layout.n_reg

    @property
    def n_params(self) -> int:
        h, nz, m = self.n_hidden, self.n_z, self.layout.n_out
        return h * nz + h + m * h + m + (m * nz if self.linear else 0)

    def transform(self) -> np.ndarray:
        """T (n_reg x n_reg): phi -> x (identity for ``regressors="lags"``)."""
        lay = self.layout
        n = lay.n_reg
        T = np.eye(n)
        if self.regressors == "differences":
            blocks = [lay.ny] * lay.n_out + [lay.nu] * lay.n_in
            start = 0
            for size in blocks:
                for i in range(1, size):
                    T[start + i, start + i - 1] = 1.0
                    T[start + i, start + i] = -1.0
                start += size
        return T

    def base(self) -> np.ndarray:
        """B (m x n_reg): the part of y(t) not predicted (y(t-1) for increments)."""
        lay = self.layout
        B = np.zeros((lay.n_out, lay.n_reg))
        if self.target == "increment":
            B[np.arange(lay.n_out), lay.output_lag1_index()] = 1.0
        return B

    def to_dict(self) -> dict[str, Any]:
        lay = self.layout
        return {"output_names": list(lay.output_names), "input_names": list(lay.input_names),
                "ny": lay.ny, "nu": lay.nu, "dt": lay.dt, "n_hidden": self.n_hidden,
                "target": self.target, "regressors": self.regressors, "linear": self.linear}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "RbfStructure":
        lay = RegressorLayout(tuple(d["output_names"]), tuple(d["input_names"]),
                              d["ny"], d["nu"], d["dt"])
        return cls(lay, d["n_hidden"], d["target"], d["regressors"], d["linear"])


@dataclass(frozen=True)
class Normalisation:
    """Affine scaling of the regressors x = T phi and of the target.

    ``x_mean``, ``x_std`` (n_reg,); ``y_mean``, ``y_std`` (m,), in the units
    of x and of the target (rad for angles and their increments).
    """

    x_mean: np.ndarray
    x_std: np.ndarray
    y_mean: np.ndarray
    y_std: np.ndarray

    def __post_init__(self) -> None:
        for name in ("x_mean", "x_std", "y_mean", "y_std"):
            arr = np.array(getattr(self, name), dtype=float).reshape(-1)
            if not np.all(np.isfinite(arr)):
                raise DataError(f"Normalisation.{name} is not finite: {arr}")
            if name.endswith("std") and np.any(arr <= 0):
                raise DataError(f"Normalisation.{name} must be > 0: {arr}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @classmethod
    def fit(cls, x: np.ndarray, target: np.ndarray) -> "Normalisation":
        """Mean and standard deviation of each column; a constant column
        keeps std 1 (it carries no information, and must not blow up)."""
        def stats(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            mean = a.mean(axis=0)
            std = a.std(axis=0)
            scale = np.maximum(np.abs(mean), 1.0)
            return mean, np.where(std > 1e-12 * scale, std, 1.0)
        xm, xs = stats(x)
        ym, ys = stats(target)
        return cls(xm, xs, ym, ys)

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k).tolist() for k in ("x_mean", "x_std", "y_mean", "y_std")}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Normalisation":
        return cls(*(np.asarray(d[k], dtype=float) for k in ("x_mean", "x_std", "y_mean", "y_std")))


def _frozen(a: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
    arr = np.array(a, dtype=float)
    if arr.shape != shape:
        raise SysidError(f"RbfNarx {what} has shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise SysidError(f"RbfNarx {what} is not finite")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class RbfNarx:
    """An RBF-NNARX model (implements :class:`sysid.narx.NarxModel`).

    ``centres`` (H, n_reg) and ``widths`` (H,) in normalised regressor
    units; ``weights`` (m, H), ``bias`` (m,) and ``linear`` (m, n_reg; zeros
    when the structure has no linear term) in normalised target units.
    """

    structure: RbfStructure
    norm: Normalisation
    centres: np.ndarray
    widths: np.ndarray
    weights: np.ndarray
    bias: np.ndarray
    linear: np.ndarray | None = None
    _fast: tuple = field(init=False, repr=False)

    def __post_init__(self) -> None:
        st = self.structure
        h, nz, m = st.n_hidden, st.n_z, st.layout.n_out
        s = object.__setattr__
        s(self, "centres", _frozen(self.centres, (h, nz), "centres"))
        s(self, "widths", _frozen(self.widths, (h,), "widths"))
        if np.any(self.widths <= 0):
            raise SysidError(f"RbfNarx widths must be > 0, got {self.widths}")
        s(self, "weights", _frozen(self.weights, (m, h), "weights"))
        s(self, "bias", _frozen(self.bias, (m,), "bias"))
        lin = np.zeros((m, nz)) if self.linear is None else self.linear
        s(self, "linear", _frozen(lin, (m, nz), "linear"))
        if not st.linear and np.any(self.linear != 0):
            raise SysidError("RbfNarx has linear weights but its structure has linear=False")
        n = self.norm
        if n.x_mean.shape != (nz,) or n.y_mean.shape != (m,):
            raise SysidError(f"RbfNarx normalisation is for {n.x_mean.shape[0]} regressors and "
                             f"{n.y_mean.shape[0]} outputs, the structure has {nz} and {m}")
        # Fold T, the normalisation, the base term and the linear layer into
        # two matrices so predict() is a handful of array operations:
        #   z = phi A^T + c,  y = h Wy^T + phi G^T + g
        A = st.transform() / n.x_std[:, None]
        c = -n.x_mean / n.x_std
        G = st.base() + n.y_std[:, None] * (self.linear @ A)
        g = n.y_mean + n.y_std * (self.bias + self.linear @ c)
        Wy = n.y_std[:, None] * self.weights
        s(self, "_fast", (np.ascontiguousarray(A.T), c, self.centres,
                          -0.5 / self.widths ** 2, np.ascontiguousarray(Wy.T),
                          np.ascontiguousarray(G.T), g))

    # -- NarxModel --------------------------------------------------------------
    @property
    def ny(self) -> int:
        return self.structure.layout.ny

    @property
    def nu(self) -> int:
        return self.structure.layout.nu

    @property
    def dt(self) -> float:
        return self.structure.layout.dt

    @property
    def output_names(self) -> tuple[str, ...]:
        return self.structure.layout.output_names

    @property
    def input_names(self) -> tuple[str, ...]:
        return self.structure.layout.input_names

    @property
    def layout(self) -> RegressorLayout:
        return self.structure.layout

    def predict(self, phi: np.ndarray) -> np.ndarray:
        """y(t) (..., m), rad, from regression vectors phi (..., n_reg)."""
        AT, c, C, k, WyT, GT, g = self._fast
        phi = np.asarray(phi, dtype=float)
        z = phi @ AT + c
        d = z[..., None, :] - C
        h = np.exp(np.einsum("...ij,...ij->...i", d, d) * k)
        return h @ WyT + phi @ GT + g

    def hidden(self, phi: np.ndarray) -> np.ndarray:
        """Gaussian layer outputs h (..., H) for phi (..., n_reg)."""
        AT, c, C, k = self._fast[:4]
        d = (np.asarray(phi, dtype=float) @ AT + c)[..., None, :] - C
        return np.exp(np.einsum("...ij,...ij->...i", d, d) * k)

    def simulate(self, y0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Free run from the input: ``y0`` (..., lag, m) initial outputs,
        ``u`` (..., N, k) inputs; returns (..., N, m) (see sysid.narx.free_run)."""
        return simulate_generic(self, y0, u)

    # -- parameters -------------------------------------------------------------
    @property
    def theta(self) -> np.ndarray:
        """All trained parameters as one flat vector (see module doc for the order)."""
        parts = [self.centres.ravel(), np.log(self.widths), self.weights.ravel(), self.bias]
        if self.structure.linear:
            parts.append(self.linear.ravel())
        return np.concatenate(parts)

    def with_theta(self, theta: np.ndarray) -> "RbfNarx":
        """The same structure and normalisation with parameters ``theta``."""
        C, logw, W, b, L = unpack_theta(self.structure, np.asarray(theta, dtype=float))
        return RbfNarx(self.structure, self.norm, C, np.exp(logw), W, b, L)

    def jacobian(self, phi: np.ndarray) -> np.ndarray:
        """d y / d theta, (..., n_params, m), in output units per parameter unit."""
        A = self.structure.transform() / self.norm.x_std[:, None]
        z = np.asarray(phi, dtype=float) @ A.T - self.norm.x_mean / self.norm.x_std
        pi = output_gradient(self.structure, self.centres, np.log(self.widths), self.weights, z)
        return pi * self.norm.y_std

    # -- serialisation ----------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        params = {"centres": self.centres.tolist(), "widths": self.widths.tolist(),
                  "weights": self.weights.tolist(), "bias": self.bias.tolist()}
        if self.structure.linear:
            params["linear"] = self.linear.tolist()
        return {"kind": "rbf", "structure": self.structure.to_dict(),
                "normalisation": self.norm.to_dict(), "parameters": params}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "RbfNarx":
        st = RbfStructure.from_dict(d["structure"])
        p = d["parameters"]
        return cls(st, Normalisation.from_dict(d["normalisation"]), p["centres"], p["widths"],
                   p["weights"], p["bias"], p["linear"] if st.linear else None)

    def __repr__(self) -> str:
        lay = self.layout
        st = self.structure
        return (f"RbfNarx({'+'.join(lay.output_names)} <- {'+'.join(lay.input_names)}, ny={lay.ny}, "
                f"nu={lay.nu}, dt={lay.dt}, hidden={st.n_hidden}, target={st.target}, "
                f"regressors={st.regressors}, linear={st.linear})")


def unpack_theta(st: RbfStructure, theta: np.ndarray) -> tuple[np.ndarray, ...]:
    """Views (C, log widths, W, b, L) into a flat parameter vector."""
    h, nz, m = st.n_hidden, st.n_z, st.layout.n_out
    if theta.shape != (st.n_params,):
        raise SysidError(f"parameter vector has shape {theta.shape}, the structure needs ({st.n_params},)")
    i = 0
    C = theta[i:i + h * nz].reshape(h, nz); i += h * nz
    logw = theta[i:i + h]; i += h
    W = theta[i:i + m * h].reshape(m, h); i += m * h
    b = theta[i:i + m]; i += m
    L = theta[i:i + m * nz].reshape(m, nz) if st.linear else np.zeros((m, nz))
    return C, logw, W, b, L


def output_gradient(st: RbfStructure, C: np.ndarray, logw: np.ndarray, W: np.ndarray,
                    z: np.ndarray) -> np.ndarray:
    """Pi = d o / d theta, (..., n_params, m), of the normalised output o at
    normalised regressors z (..., nz). Analytic::

        d o_i / d c_j      = W_ij h_j (z - c_j) / s_j^2
        d o_i / d log s_j  = W_ij h_j |z - c_j|^2 / s_j^2
        d o_i / d W_ij = h_j,  d o_i / d b_i = 1,  d o_i / d L_i = z
    """
    h_n, nz, m = st.n_hidden, st.n_z, st.layout.n_out
    inv2 = np.exp(-2.0 * logw)
    d = z[..., None, :] - C                      # (..., H, nz)
    r2 = np.einsum("...ij,...ij->...i", d, d)    # (..., H)
    h = np.exp(-0.5 * r2 * inv2)
    g = W * (h * inv2)[..., None, :]             # (..., m, H)
    lead = z.shape[:-1]
    pi = np.zeros(lead + (st.n_params, m))
    i = 0
    pi[..., i:i + h_n * nz, :] = np.moveaxis((g[..., :, :, None] * d[..., None, :, :]), -3, -1
                                             ).reshape(lead + (h_n * nz, m))
    i += h_n * nz
    pi[..., i:i + h_n, :] = np.swapaxes(g * r2[..., None, :], -1, -2)
    i += h_n
    for o in range(m):
        pi[..., i + o * h_n:i + (o + 1) * h_n, o] = h
    i += m * h_n
    for o in range(m):
        pi[..., i + o, o] = 1.0
    i += m
    if st.linear:
        for o in range(m):
            pi[..., i + o * nz:i + (o + 1) * nz, o] = z
    return pi


def regressor_gradient(model: RbfNarx, phi: np.ndarray) -> np.ndarray:
    """d y / d phi, (..., m, n_reg), of the model's output at regression
    vectors phi (..., n_reg): the Jacobian the free-run sensitivities chain
    through (d h_j / d z = -h_j (z - c_j) / s_j^2)."""
    AT, c, C, k, WyT, GT, g = model._fast
    z = np.asarray(phi, dtype=float) @ AT + c
    d = z[..., None, :] - C
    h = np.exp(np.einsum("...ij,...ij->...i", d, d) * k)
    dh_dz = (2.0 * k * h)[..., None] * d                 # (..., H, nz)
    dy_dz = np.einsum("hm,...hz->...mz", WyT, dh_dz)       # (..., m, nz)
    return dy_dz @ AT.T + GT.T


__all__ = ["RbfStructure", "Normalisation", "RbfNarx", "unpack_theta", "output_gradient",
           "regressor_gradient", "TARGETS", "REGRESSOR_FORMS"]
