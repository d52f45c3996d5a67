"""Training of the RBF-NNARX model: k-means centres, then the recursive
prediction-error method with a constant-trace covariance (the paper's CT
algorithm, Eq. 25).

One CT update, for the prediction error e(t) = y(t) - yhat(t) and
Pi(t) = d yhat / d theta (all parameters: centres, widths, weights)::

    K  = P Pi (I + Pi^T P Pi)^-1
    theta += K e
    P' = P - K Pi^T P
    P  = (alpha_max - alpha_min) P' / trace(P') + alpha_min I

P' is positive semi-definite with trace(P'), so after the rescale every
eigenvalue of P lies in [alpha_min, alpha_max] and the trace is constant:
the gain never collapses (the model keeps adapting) and never blows up
(however many parameters the network has). With one output Pi is a vector
and (1 + Pi^T P Pi) a scalar; with several (the joint roll+pitch model) Pi
is a matrix with one column per output.

Everything runs in normalised units (regressors and target scaled to unit
variance), where alpha_min = 0.1 and alpha_max = 10 mean the same thing for
every mode and axis.

What :func:`train_rbf` does, in order:

1. regressors and targets from every data segment (never across two);
   normalisation fitted on them;
2. centres by k-means (k-means++ seeding from ``rng``) in normalised
   regressor space (the gate's coordinates when the structure has one);
   widths from each cluster's spread;
3. output-layer weights by least squares with the initial Gaussians
   (``init_output="lstsq"``; ``"zeros"`` starts from nothing, as a plain
   RPE would); by default staged, the linear term first (:func:`fit_output`);
4. ``epochs`` passes of CT updates over all samples (in a fresh random
   order each epoch by default, or in time order as the paper ran it:
   ``order``). The constant trace keeps forgetting, so in time order the
   model ends up fitted to the last seconds of the record, the fastest part
   of a sweep; shuffled, every part of the record weighs the same. The
   regressors are measured data (series-parallel training), so the order
   changes nothing else;
5. optionally (``refit_output``, default on) a final least-squares refit of
   the output layer with the trained Gaussians: the CT gain never goes
   below alpha_min, so the last updates leave the weights jittering around
   their optimum; the refit settles the linear-in-parameters part (staged
   by default: the linear term is then the least-squares ARX model and the
   Gaussians fit what it leaves, see :func:`fit_output`);
6. optionally (``sim_horizon`` > 0) a fine-tuning of every parameter on
   the simulation error (:func:`refine_simulation`). Off by default: on
   noise-free data the one-step fit already simulates well, and it costs
   about as much again as the CT passes.

The core reads no clock: time the call from outside.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from scipy.cluster.vq import kmeans2
from scipy.linalg import blas

from .errors import DataError, SysidError
from .narx import DataLike, check_excitation, signal_ranges
from .rbf import Normalisation, RbfNarx, RbfStructure, forward, trim_point, unpack_theta

ORDERS = ("time", "shuffled")
INIT_OUTPUTS = ("lstsq", "zeros")
OUTPUT_FITS = ("staged", "joint")

#: callback(update_index, P) after every CT update; P must not be modified.
UpdateCallback = Callable[[int, np.ndarray], None]


@dataclass(frozen=True)
class CtSettings:
    """Settings of CT training (see the module doc).

    ``alpha_min``, ``alpha_max``: eigenvalue bounds of P (Table 3: 0.1, 10);
    ``epochs``: passes over the data; ``order``: "time" | "shuffled";
    ``kmeans_iters``: Lloyd iterations; ``width_scale``: factor on the
    initial widths; ``init_output``: "lstsq" | "zeros"; ``refit_output``:
    final least-squares refit of the output layer; ``output_fit``: how
    those least-squares fits share the work between the linear term and
    the Gaussians of a global model with ``linear=True`` (see
    :func:`fit_output`); ``ridge``: Tikhonov weight of those fits
    (normalised units).
    ``sim_horizon``: if > 0, a last stage that fine-tunes all parameters
    on the simulation error over windows of that many samples (see
    :func:`refine_simulation`); ``sim_stride``: samples between window
    starts (0: half the horizon); ``sim_iters``: its Levenberg-Marquardt
    evaluations.
    """

    epochs: int = 3
    alpha_min: float = 0.1
    alpha_max: float = 10.0
    order: str = "shuffled"
    kmeans_iters: int = 25
    width_scale: float = 1.0
    init_output: str = "lstsq"
    refit_output: bool = True
    output_fit: str = "staged"
    ridge: float = 1e-8
    sim_horizon: int = 0
    sim_stride: int = 0
    sim_iters: int = 15

    def __post_init__(self) -> None:
        if isinstance(self.epochs, bool) or not isinstance(self.epochs, int) or self.epochs < 0:
            raise DataError(f"CtSettings.epochs must be an integer >= 0, got {self.epochs!r}")
        for name in ("alpha_min", "alpha_max", "width_scale"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise DataError(f"CtSettings.{name} must be a positive number, got {v!r}")
        if not self.alpha_min < self.alpha_max:
            raise DataError(f"CtSettings.alpha_min must be below alpha_max, got "
                            f"{self.alpha_min} >= {self.alpha_max}")
        if self.order not in ORDERS:
            raise DataError(f"CtSettings.order must be one of {ORDERS}, got {self.order!r}")
        if self.init_output not in INIT_OUTPUTS:
            raise DataError(f"CtSettings.init_output must be one of {INIT_OUTPUTS}, got {self.init_output!r}")
        if isinstance(self.kmeans_iters, bool) or not isinstance(self.kmeans_iters, int) or self.kmeans_iters < 1:
            raise DataError(f"CtSettings.kmeans_iters must be an integer >= 1, got {self.kmeans_iters!r}")
        if self.output_fit not in OUTPUT_FITS:
            raise DataError(f"CtSettings.output_fit must be one of {OUTPUT_FITS}, got {self.output_fit!r}")
        if not isinstance(self.refit_output, bool):
            raise DataError(f"CtSettings.refit_output must be true or false, got {self.refit_output!r}")
        if not (isinstance(self.ridge, (int, float)) and math.isfinite(self.ridge) and self.ridge >= 0):
            raise DataError(f"CtSettings.ridge must be >= 0, got {self.ridge!r}")
        for name in ("sim_horizon", "sim_stride", "sim_iters"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise DataError(f"CtSettings.{name} must be an integer >= 0, got {v!r}")

    @classmethod
    def paper(cls, epochs: int = 1) -> "CtSettings":
        """The paper's training: one online pass of CT/RPE updates over the
        samples in time order, output weights from zero, no least-squares
        step (``epochs`` > 1 for repeated passes, still in time order)."""
        return cls(epochs=epochs, order="time", init_output="zeros", refit_output=False, output_fit="joint")

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass(frozen=True)
class TrainHistory:
    """One-step loss on the training data at each stage.

    ``stages``: "init", "epoch 1", ..., "refit"; ``mse``: mean squared error
    of the normalised target at each stage (dimensionless, 1 = as bad as
    predicting the target's mean); ``rmse``: (n_stages, m) RMS one-step
    error of y in output units (rad).
    """

    stages: tuple[str, ...]
    mse: tuple[float, ...]
    rmse: tuple[tuple[float, ...], ...]


@dataclass(frozen=True)
class TrainResult:
    model: RbfNarx
    history: TrainHistory
    settings: CtSettings
    n_samples: int
    n_updates: int


# -- k-means -------------------------------------------------------------------


def kmeans(x: np.ndarray, k: int, rng: np.random.Generator, iters: int = 25) -> tuple[np.ndarray, np.ndarray]:
    """k-means with k-means++ seeding from ``rng``, then scipy's Lloyd
    iterations (:func:`scipy.cluster.vq.kmeans2`, at most ``iters``).
    ``x`` (N, d) -> centres (k, d), labels (N,). Deterministic for a given
    ``rng`` state. A cluster that empties keeps its centre (scipy's
    ``missing="warn"``, the warning silenced)."""
    n = len(x)
    if n < k:
        raise DataError(f"k-means: {n} samples for {k} centres")
    seeds = np.empty((k, x.shape[1]))
    seeds[0] = x[rng.integers(n)]
    d2 = ((x - seeds[0]) ** 2).sum(1)
    for j in range(1, k):
        total = d2.sum()
        if total <= 0:
            seeds[j] = x[rng.integers(n)]
        else:
            seeds[j] = x[min(int(np.searchsorted(np.cumsum(d2), rng.random() * total)), n - 1)]
        d2 = np.minimum(d2, ((x - seeds[j]) ** 2).sum(1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "One of the clusters is empty"
        centres, labels = kmeans2(x, seeds, iter=iters, minit="matrix", missing="warn")
    return centres, labels.astype(np.intp)


def initial_widths(x: np.ndarray, centres: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Width of each Gaussian: the RMS distance of its cluster's members to
    its centre, floored at half the distance to the nearest other centre
    (so neighbouring Gaussians overlap) and at 0.1 normalised units."""
    k = len(centres)
    w = np.empty(k)
    cd = np.sqrt(((centres[:, None] - centres[None]) ** 2).sum(-1))
    np.fill_diagonal(cd, np.inf)
    nearest = cd.min(1) if k > 1 else np.full(1, 1.0)
    for j in range(k):
        members = x[labels == j]
        rms = math.sqrt(((members - centres[j]) ** 2).sum(1).mean()) if len(members) else 0.0
        w[j] = max(rms, 0.5 * nearest[j] if math.isfinite(nearest[j]) else 0.0, 0.1)
    return w


# -- the pieces of training ----------------------------------------------------


Anchor = tuple[np.ndarray, np.ndarray]


def _raw_design(st: RbfStructure, C: np.ndarray, logw: np.ndarray, z: np.ndarray) -> np.ndarray:
    zg = z[:, st.gate_index] if st.gate else z
    d = zg[:, None, :] - C
    logits = -0.5 * (d * d).sum(-1) * np.exp(-2.0 * logw)
    if st.local:
        e = np.exp(logits - logits.max(1, keepdims=True))
        h = e / e.sum(1, keepdims=True)
        return np.concatenate([h] + ([(h[:, :, None] * z[:, None, :]).reshape(len(z), -1)] if st.linear else []), 1)
    cols = [np.exp(logits)] + ([np.ones((len(z), 1))] if st.has_bias else []) + ([z] if st.linear else [])
    return np.concatenate(cols, axis=1)


def _output_design(st: RbfStructure, theta: np.ndarray, z: np.ndarray, anchor: Anchor) -> np.ndarray:
    """Columns of the output layer, which is linear in (W, b, L): global
    [h, 1 (if a bias), z (if linear)]; local [hn, hn (x) z (if linear)];
    anchored, their difference from the same columns at the trim point."""
    C, logw = unpack_theta(st, theta)[:2]
    X = _raw_design(st, C, logw, z)
    if st.anchored:
        X = X - _raw_design(st, C, logw, trim_point(st, z, anchor[0]))
    return X


def fit_output(st: RbfStructure, theta: np.ndarray, z: np.ndarray, target: np.ndarray, ridge: float,
               anchor: Anchor, mode: str = "staged") -> None:
    """Least-squares output layer (W, b, L) for the current Gaussians, in
    place in ``theta``; ``z``, ``target`` normalised.

    ``mode="joint"``: one least-squares fit of all output weights.
    ``mode="staged"`` (global models with a linear term): first the linear
    term alone, which is then exactly the least-squares ARX model of the
    same regressors, then the Gaussians on what it leaves. Fitted jointly,
    the Gaussians (smooth, correlated with the regressors) also move the
    linear coefficients, that is the poles, which set what a simulation
    does over seconds; on a SIL collect flight that cost closed-loop
    simulation accuracy in all six modes and axes (R2 0.90-0.994 joint,
    0.964-0.996 staged; quad roll 0.900 -> 0.988). On a strongly
    saturating plant the joint fit is the better one (the linear term
    takes the best linear approximation of the saturation first). Staged, the
    linear dynamics are the ARX model's and the Gaussians can only add to
    them.
    """
    C, logw, W, b, L = unpack_theta(st, theta)
    X = _output_design(st, theta, z, anchor)
    if st.anchored:
        target = target - anchor[1]   # o = X coef + o0
    h = st.n_hidden

    def solve(cols: np.ndarray, t: np.ndarray, free: list[int]) -> np.ndarray:
        # Ridge on everything but the bias, scaled to the data (normalised units).
        reg = np.full(cols.shape[1], ridge * len(z))
        reg[free] = 0.0
        return np.linalg.solve(cols.T @ cols + np.diag(reg), cols.T @ t)   # (ncol, m)

    bias_col = [h] if st.has_bias else []
    if mode == "staged" and st.linear and not st.local:
        rest = solve(X[:, h:], target, [0] if st.has_bias else [])
        coef = np.concatenate([solve(X[:, :h], target - X[:, h:] @ rest, []), rest])
    else:
        coef = solve(X, target, bias_col)
    W[...] = coef[:h].T
    rest = coef[h:]
    if st.has_bias:
        b[...] = rest[0]
        rest = rest[1:]
    if st.linear:
        L[...] = rest.T.reshape(L.shape)


def _normalised_output(st: RbfStructure, theta: np.ndarray, z: np.ndarray, anchor: Anchor) -> np.ndarray:
    return forward(st, theta, z, anchor=anchor)[0]


def ct_pass(st: RbfStructure, theta: np.ndarray, P: np.ndarray, z: np.ndarray, target: np.ndarray,
            order: Sequence[int] | np.ndarray, alpha_min: float, alpha_max: float,
            callback: UpdateCallback | None = None, step0: int = 0, anchor: Anchor | None = None) -> int:
    """One pass of CT updates over the samples in ``order``; ``theta`` and
    ``P`` are updated in place. ``z`` (N, nz) normalised regressors,
    ``target`` (N, m) normalised targets, ``anchor`` (z0, o0) for an
    anchored structure (Normalisation.anchor). Returns the number of updates."""
    if P.shape != (st.n_params, st.n_params) or not P.flags.c_contiguous:
        raise SysidError(f"CT training: P must be a C-contiguous ({st.n_params}, {st.n_params}) array")
    if st.anchored and anchor is None:
        raise SysidError("CT training: an anchored structure needs anchor=(z0, o0)")
    args = (st, theta, P, z, target, order, alpha_min, alpha_max, callback, step0, anchor)
    if st.layout.n_out == 1:
        return _ct_pass_siso(st, theta, P, z, target[:, 0], *args[5:])
    if st.local or st.gate:
        return _ct_pass_generic(*args)
    return _ct_pass_mimo(*args)


def _constant_trace(P: np.ndarray, diag: np.ndarray, span: float, alpha_min: float) -> None:
    """P = (alpha_max - alpha_min) P' / trace(P') + alpha_min I, in place
    (``diag`` a view of P's diagonal, ``span`` = alpha_max - alpha_min)."""
    P *= span / diag.sum()
    diag += alpha_min


def _gaussians(zt: np.ndarray, C: np.ndarray, logw: np.ndarray):
    """d = z - c_j (H, nz), |d|^2 (H,), 1/s^2 (H,), h (H,) at one sample
    (or (..., 1, nz) samples: d (..., H, nz), |d|^2 and h (..., H))."""
    d = zt - C
    r2 = (d * d).sum(-1)
    inv2 = np.exp(-2.0 * logw)
    return d, r2, inv2, np.exp(-0.5 * r2 * inv2)


def _ct_pass_siso(st, theta, P, z, target, order, amin, amax, callback, step0, anchor) -> int:
    # One output: Pi is a vector and the gain's inverse a scalar. Written for
    # the ~20 small-array operations per sample that set the training time:
    # the parameter blocks are views into theta and into Pi, so an update of
    # theta or a write into Pi needs no copying or reassembly, and the
    # covariance update is one in-place BLAS rank-1 update (dger on P's
    # Fortran view; P - v v^T / den is symmetric, so either view will do).
    # Gaussians on a gate and local linear models (see sysid.rbf.forward for
    # g = d o / d logit) are branches; an anchored model evaluates the
    # sample and its trim point as the two rows of one array (without a
    # gate the trim point is the fixed z0; with one, z0 but for the gate
    # signals' coordinates) and takes the difference.
    n = st.n_params
    C, logw, W, b, L = unpack_theta(st, theta)
    w0 = W[0]
    l0 = L[0]
    pi = np.zeros(n)
    piC, piw, piW, pib, piL = unpack_theta(st, pi)
    piW, piL = piW[0], piL[0]
    if st.has_bias:
        pib[0] = 1.0
    gate = st.gate_index if st.gate else None
    anchored = st.anchored
    if anchored:
        o0 = float(anchor[1][0])
        keep = st.gate_signal_index
        zp = np.stack([anchor[0], anchor[0]])   # rows: the sample, its trim point
    diag = P.reshape(-1)[::n + 1]  # a view: P is C-contiguous (checked by ct_pass)
    PF = P.T
    span = amax - amin
    trace = float(diag.sum())
    linear, local = st.linear, st.local
    k = step0
    for t in order:
        zt = z[t]
        if anchored:
            zp[0] = zt
            if gate is not None:
                zp[1, keep] = zt[keep]
            d = (zp if gate is None else zp[:, gate])[:, None, :] - C     # (2, H, ng)
            r2 = (d * d).sum(-1)                                          # (2, H)
            inv2 = np.exp(-2.0 * logw)
            h = np.exp(-0.5 * r2 * inv2)
            if local:
                total = h.sum(1, keepdims=True)
                h = h / total if total.min() > 1e-200 else np.stack([_safe_normalised(r, inv2) for r in r2])
                a = w0 + zp @ l0.T if linear else w0                      # (2, H)
                oo = (h * a).sum(1)
                g = h * (a - oo[:, None]) * inv2
                if linear:
                    np.multiply(h[0][:, None], zp[0], out=piL)
                    piL -= h[1][:, None] * zp[1]
            else:
                oo = h @ w0 + (zp @ l0 if linear else 0.0)
                g = w0 * h * inv2
                if linear:
                    np.subtract(zp[0], zp[1], out=piL)
            o = oo[0] - oo[1] + o0
            x = g[:, :, None] * d
            np.subtract(x[0], x[1], out=piC)
            x = g * r2
            np.subtract(x[0], x[1], out=piw)
            np.subtract(h[0], h[1], out=piW)
        else:
            d, r2, inv2, h = _gaussians(zt if gate is None else zt[gate], C, logw)
            if local:
                h, o, g = _local_terms(h, r2, inv2, w0, l0, zt, linear)
                if linear:
                    np.multiply(h[:, None], zt, out=piL)
            else:
                o = w0 @ h + b[0]
                if linear:
                    o += l0 @ zt
                    piL[...] = zt
                g = w0 * h * inv2
            np.multiply(g[:, None], d, out=piC)
            np.multiply(g, r2, out=piw)
            piW[...] = h
        # Eq. 25 with a scalar (1 + Pi^T P Pi): v = P Pi, K = v / den,
        # P' = P - v v^T / den, trace(P') = trace(P) - v.v / den, then the
        # constant-trace rescale P = span P' / trace(P') + alpha_min I.
        v = P @ pi
        den = 1.0 + pi @ v
        theta += v * ((target[t] - o) / den)
        scale = span / (trace - (v @ v) / den)
        P *= scale
        blas.dger(-scale / den, v, v, a=PF, overwrite_a=True)
        diag += amin
        trace = span + n * amin
        k += 1
        if not k & _CHECK_MASK:
            check_covariance(P, amin, k)
        if callback is not None:
            callback(k, P)
    return k - step0


def _local_terms(h, r2, inv2, w0, l0, z, linear):
    """Local model network at one sample, one output: normalised Gaussians
    hn, output o = sum_j hn_j (w_j + l_j z), and g_j = hn_j (a_j - o) / s_j^2."""
    total = h.sum()
    h = h / total if total > 1e-200 else _safe_normalised(r2, inv2)
    a = w0 + l0 @ z if linear else w0
    o = h @ a
    return h, o, h * (a - o) * inv2


def _safe_normalised(r2: np.ndarray, inv2: np.ndarray) -> np.ndarray:
    """Normalised Gaussians by log-sum-exp, for a sample far from every centre."""
    logits = -0.5 * r2 * inv2
    e = np.exp(logits - logits.max())
    return e / e.sum()


def _ct_pass_mimo(st, theta, P, z, target, order, amin, amax, callback, step0, anchor) -> int:
    # Several outputs share the Gaussian layer; each has its own output
    # weights, so Pi's weight, bias and linear blocks are block-diagonal:
    # they are written through one strided view per output. Global
    # structures without a gate (the joint roll+pitch model), anchored or not.
    H, nz, n = st.n_hidden, st.n_z, st.n_params
    m = st.layout.n_out
    C, logw, W, b, L = unpack_theta(st, theta)
    pi = np.zeros((n, m))
    i0 = H * nz
    piC = pi[:i0]                    # (H nz, m)
    piw = pi[i0:i0 + H]              # (H, m)
    iW = i0 + H
    iL = iW + m * H + (m if st.has_bias else 0)
    pi_w = [pi[iW + o * H:iW + (o + 1) * H, o] for o in range(m)]
    pi_l = [pi[iL + o * nz:iL + (o + 1) * nz, o] for o in range(m)]
    if st.has_bias:
        pi[iW + m * H + np.arange(m), np.arange(m)] = 1.0
    anchored = st.anchored
    if anchored:
        z0, o0 = anchor
    eye = np.eye(m)
    diag = P.reshape(-1)[::n + 1]
    span = amax - amin
    k = step0
    if anchored:
        zp = np.stack([z0, z0])          # rows: the sample, the trim point
    for t in order:
        zt = z[t]
        if anchored:
            zp[0] = zt
            d, r2, inv2, h = _gaussians(zp[:, None, :], C, logw)      # (2, H, nz), (2, H)
            oo = h @ W.T + (zp @ L.T if st.linear else 0.0)             # (2, m)
            o = oo[0] - oo[1] + o0
            g = W * (h * inv2)[:, None, :]                              # (2, m, H)
            x = g[..., None] * d[:, None]
            dC = x[0] - x[1]
            x = g * r2[:, None, :]
            dw = x[0] - x[1]
            h = h[0] - h[1]
            lz = zt - z0
        else:
            d, r2, inv2, h = _gaussians(zt, C, logw)
            o = W @ h + b + (L @ zt if st.linear else 0.0)
            g = W * (h * inv2)                                          # (m, H)
            dC = g[:, :, None] * d
            dw = g * r2
            lz = zt
        if st.linear:
            for view in pi_l:
                view[...] = lz
        for view in pi_w:
            view[...] = h
        piC[...] = dC.reshape(m, i0).T
        piw[...] = dw.T
        _matrix_update(theta, P, diag, pi, target[t] - o, eye, span, amin)
        k += 1
        if not k & _CHECK_MASK:
            check_covariance(P, amin, k)
        if callback is not None:
            callback(k, P)
    return k - step0


def _ct_pass_generic(st, theta, P, z, target, order, amin, amax, callback, step0, anchor) -> int:
    # Any structure (local models, gates): Pi from the vectorised analytic
    # gradient of sysid.rbf.forward, one sample at a time. About twice the
    # cost per sample of the specialised passes above, which it must match
    # on their structures (tested).
    n, m = st.n_params, st.layout.n_out
    eye = np.eye(m)
    diag = P.reshape(-1)[::n + 1]
    span = amax - amin
    k = step0
    for t in order:
        o, pi = forward(st, theta, z[t], gradient=True, anchor=anchor)
        _matrix_update(theta, P, diag, pi, target[t] - o, eye, span, amin)
        k += 1
        if not k & _CHECK_MASK:
            check_covariance(P, amin, k)
        if callback is not None:
            callback(k, P)
    return k - step0


def _matrix_update(theta: np.ndarray, P: np.ndarray, diag: np.ndarray, pi: np.ndarray, err: np.ndarray,
                   eye: np.ndarray, span: float, amin: float) -> None:
    """Eq. 25 in matrix form, in place: V = P Pi, K = V (I + Pi^T V)^-1,
    theta += K e, P' = P - K V^T, then the constant-trace rescale.

    K V^T = V S^-1 V^T is symmetric, but its floating-point product is not
    quite, and the recursion amplifies the antisymmetric part (measured on
    the joint model: tenfold every ~900 updates, eigenvalues [-74, 75] by
    pass 20, training stalled): P is made symmetric again at every update."""
    V = P @ pi
    K = V @ _inv_small(eye + pi.T @ V)
    theta += K @ err
    P -= K @ V.T
    Pt = P.T.copy()
    P += Pt
    P *= 0.5
    _constant_trace(P, diag, span, amin)


#: P is checked every 2**10 updates (and at the end of every pass).
_CHECK_MASK = (1 << 10) - 1


def check_covariance(P: np.ndarray, alpha_min: float, update: int = -1) -> None:
    """Raise SysidError unless P is symmetric and positive definite with every
    eigenvalue at least alpha_min / 2 (the constant-trace update keeps them
    in [alpha_min, alpha_max]; half of alpha_min leaves room for round-off)."""
    where = f" after update {update}" if update >= 0 else ""
    if not np.all(np.isfinite(P)):
        raise SysidError(f"CT training: the covariance P is not finite{where}")
    scale = float(np.abs(P).max()) or 1.0
    asym = float(np.abs(P - P.T).max())
    if asym > 1e-9 * scale:
        raise SysidError(f"CT training: the covariance P is not symmetric{where} (largest |P - P^T| "
                         f"{asym:.3g} of {scale:.3g})")
    try:
        np.linalg.cholesky(P - 0.5 * alpha_min * np.eye(len(P)))
    except np.linalg.LinAlgError:
        lo = float(np.linalg.eigvalsh(0.5 * (P + P.T)).min())
        raise SysidError(f"CT training: the covariance P lost positive definiteness{where} (smallest "
                         f"eigenvalue {lo:.3g}, bound alpha_min = {alpha_min:g})") from None


def _inv_small(S: np.ndarray) -> np.ndarray:
    """Inverse of the m x m innovation matrix (closed form for m = 2, the joint model)."""
    if S.shape == (1, 1):
        return 1.0 / S
    if S.shape == (2, 2):
        a, b_, c, d = S.ravel().tolist()
        det = a * d - b_ * c
        return np.array([[d, -b_], [-c, a]]) / det
    return np.linalg.inv(S)


def prepare(st: RbfStructure, data: DataLike) -> tuple[Normalisation, np.ndarray, np.ndarray]:
    """Normalisation fitted to ``data``, normalised regressors z (N, nz) and
    normalised targets (N, m)."""
    segments = st.layout.segments(data, "training data")
    check_excitation(st.layout, segments)
    phi, y = st.layout.build_all(segments, "training data")
    x = phi @ st.transform().T
    tgt = y - phi @ st.base().T
    norm = Normalisation.fit(x, tgt)
    z = (x - norm.x_mean) / norm.x_std
    return norm, z, (tgt - norm.y_mean) / norm.y_std


def train_rbf(data: DataLike, structure: RbfStructure, rng: np.random.Generator | int,
              settings: CtSettings = CtSettings(),
              callback: UpdateCallback | None = None) -> TrainResult:
    """Fit an RBF-NNARX model to ``data`` by CT training (see module doc).

    ``data``: one (y (N, m), u (N, k)) pair or a list of such segments, in
    the units of the structure's layout (rad; normalised commands).
    ``rng``: numpy Generator (or int seed) for k-means seeding and the
    sample order; same seed, same model. ``callback(k, P)``: called after
    every CT update (for diagnostics and tests; slows training).
    Raises DataError for unusable data, SysidError if training diverges.
    """
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(rng)
    st = structure
    norm, z, tgt = prepare(st, data)
    n_samples = len(z)
    if n_samples < 2 * st.n_params:
        raise DataError(f"training data has {n_samples} samples for {st.n_params} parameters "
                        f"(need at least {2 * st.n_params})")
    s = settings
    theta = np.zeros(st.n_params)
    C, logw, W, b, L = unpack_theta(st, theta)
    zg = z[:, st.gate_index] if st.gate else z
    centres, labels = kmeans(zg, st.n_hidden, rng, s.kmeans_iters)
    C[...] = centres
    logw[...] = np.log(s.width_scale * initial_widths(zg, centres, labels))
    anchor = norm.anchor()
    if s.init_output == "lstsq":
        fit_output(st, theta, z, tgt, s.ridge, anchor, s.output_fit)

    stages: list[str] = []
    mse: list[float] = []
    rmse: list[tuple[float, ...]] = []

    def record(stage: str) -> None:
        if not np.all(np.isfinite(theta)):
            raise SysidError(f"CT training diverged at {stage}: parameters are not finite")
        err = tgt - _normalised_output(st, theta, z, anchor)
        stages.append(stage)
        mse.append(float(np.mean(err ** 2)))
        rmse.append(tuple(float(v) for v in np.sqrt(np.mean(err ** 2, axis=0)) * norm.y_std))

    record("init")
    n = st.n_params
    P = np.eye(n) * ((s.alpha_max - s.alpha_min) / n + s.alpha_min)
    updates = 0
    for epoch in range(s.epochs):
        order = rng.permutation(n_samples) if s.order == "shuffled" else np.arange(n_samples)
        with np.errstate(over="ignore", invalid="ignore"):
            updates += ct_pass(st, theta, P, z, tgt, order, s.alpha_min, s.alpha_max, callback, updates,
                               anchor)
        check_covariance(P, s.alpha_min, updates)
        record(f"epoch {epoch + 1}")
    if s.refit_output:
        fit_output(st, theta, z, tgt, s.ridge, anchor, s.output_fit)
        record("refit")
    C, logw, W, b, L = unpack_theta(st, theta)
    model = RbfNarx(st, norm, C, np.exp(logw), W, b if st.has_bias else None, L if st.linear else None,
                    signal_ranges(st.layout, data))
    if s.sim_horizon > 0:
        model, _, _ = refine_simulation(model, data, s.sim_horizon, s.sim_stride, s.sim_iters)
        theta[...] = model.theta
        record("simulation")
    return TrainResult(model, TrainHistory(tuple(stages), tuple(mse), tuple(rmse)), s,
                       n_samples, updates)


# -- simulation-error fine-tuning ----------------------------------------------


def simulation_windows(model: RbfNarx, data: DataLike, horizon: int, stride: int
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Windows of ``horizon`` samples, starting every ``stride`` samples in
    every segment: initial regression vectors (B, n_reg), inputs (B, H, k)
    and measured outputs (B, H, m)."""
    lay = model.layout
    p = lay.lag
    phis, us, ys = [], [], []
    for y, u in lay.segments(data, "simulation data"):
        for s in range(p, len(y) - horizon + 1, stride):
            phis.append(lay.initial_phi(y[s - p:s], u[s - p:s]))
            us.append(u[s:s + horizon])
            ys.append(y[s:s + horizon])
    if not phis:
        raise DataError(f"simulation fine-tuning: no segment is longer than the horizon of "
                        f"{horizon} samples plus {p}")
    return np.stack(phis), np.stack(us), np.stack(ys)


def simulate_sensitivity(model: RbfNarx, phi0: np.ndarray, u: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Free run of a batch of windows with forward sensitivities.

    ``phi0`` (B, n_reg) regression vectors at the first step, ``u`` (B, H, k)
    the inputs of each step. Returns the simulated outputs (B, H, m) and
    their derivatives with respect to :attr:`RbfNarx.theta`, (B, H, m,
    n_params): dy(t)/dtheta = dy/dtheta|phi + dy/dphi dphi(t)/dtheta,
    where phi's past outputs carry the earlier sensitivities.
    """
    from .rbf import output_gradient, regressor_gradient

    st = model.structure
    lay = model.layout
    B, H, _ = u.shape
    m, n_reg, n_p = lay.n_out, lay.n_reg, st.n_params
    theta = model.theta
    anchor = model.norm.anchor()
    y_std = model.norm.y_std
    idx = lay.shift_index()
    ys = np.empty((B, H, m))
    sens = np.empty((B, H, m, n_p))
    s_phi = np.zeros((B, n_reg, n_p))
    zeros_u = np.zeros((B, lay.n_in, n_p))
    phi = phi0
    for t in range(H):
        yt = model.predict(phi)
        direct = np.swapaxes(output_gradient(st, theta, model.normalised_regressors(phi), anchor), -1, -2)
        st_t = direct * y_std[:, None] + regressor_gradient(model, phi) @ s_phi
        ys[:, t] = yt
        sens[:, t] = st_t
        phi = np.concatenate([phi, yt, u[:, t]], axis=-1)[:, idx]
        s_phi = np.concatenate([s_phi, st_t, zeros_u], axis=1)[:, idx]
    return ys, sens


def refine_simulation(model: RbfNarx, data: DataLike, horizon: int, stride: int = 0,
                      max_nfev: int = 15) -> tuple[RbfNarx, float, float]:
    """Fine-tune all parameters on the free-run (simulation) error.

    One-step training at 100 Hz constrains the increment y(t) - y(t-1)
    well but says little about the slow behaviour (the gain and time
    constant of the rate response) that a simulation integrates; the tuner
    simulates. This stage minimises the sum of squared simulation errors,
    scaled by each output's spread, over windows of ``horizon`` samples
    started from measured states every ``stride`` samples (multiple
    shooting, so an unstable mode such as hover is still trainable), with
    Levenberg-Marquardt on analytic forward sensitivities. Returns the
    refined model and the RMS scaled window error before and after.
    """
    from scipy.optimize import least_squares

    stride = stride or max(1, horizon // 2)
    phi0, u, y = simulation_windows(model, data, horizon, stride)
    scale = np.maximum(y.reshape(-1, y.shape[-1]).std(axis=0), 1e-12)
    cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
    big = 1e3

    def evaluate(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = theta.tobytes()
        if key not in cache:
            cache.clear()
            try:
                trial = model.with_theta(theta)
            except SysidError:
                n = y.size
                cache[key] = (np.full(n, big), np.zeros((n, len(theta))))
                return cache[key]
            with np.errstate(over="ignore", invalid="ignore"):
                ys, sens = simulate_sensitivity(trial, phi0, u)
            r = ((ys - y) / scale).reshape(-1)
            J = (sens / scale[:, None]).reshape(len(r), -1)
            bad = ~np.isfinite(r) | (np.abs(r) > big)
            r = np.where(bad, big, r)
            J = np.where(np.isfinite(J) & ~bad[:, None], J, 0.0)
            cache[key] = (r, J)
        return cache[key]

    theta0 = model.theta
    r0 = evaluate(theta0)[0]
    sol = least_squares(lambda th: evaluate(th)[0], theta0, jac=lambda th: evaluate(th)[1],
                        method="lm", max_nfev=max_nfev, x_scale="jac")
    rms0 = float(np.sqrt(np.mean(r0 ** 2)))
    rms1 = float(np.sqrt(np.mean(sol.fun ** 2)))
    if not rms1 < rms0 or not np.all(np.isfinite(sol.x)):
        return model, rms0, rms0
    return model.with_theta(sol.x), rms0, rms1
