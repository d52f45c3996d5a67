"""Closed-loop simulation of the autopilot's attitude PID around an
identified model, vectorised over a population of candidate gains.

This is the tuner's surrogate of a flight: the autopilot's own
:class:`autopilot.pid.PID` (imported, so a gain means the same thing here
and in the air) closes the loop around a discrete NARX model from
``qpsil sysid``. Everything is in deviation-from-trim coordinates: the
model's outputs are attitude deviations (rad) and its inputs deviations of
the normalised commands, so trim is ``y = 0, u = 0``.

One *lane* is one candidate (one DE individual); ``S`` lanes run at once,
every array carrying the lane as its first axis. One *loop* is one PID: a
model output ``x`` with a matching command input ``x_cmd`` (``roll`` and
``roll_cmd``). A single-axis model (``roll_cmd -> roll``) has one loop; the
joint model (``roll, pitch`` from ``roll_cmd, pitch_cmd``) has two, and the
axis not being tuned is held at setpoint 0 by its own PID with fixed gains.
Any other model input (a scheduling variable such as ``airspeed``) is held
at a value given by name, or follows a given sequence.

Causal order of one control period k (time ``t = k dt``, ``dt`` the model's
sample period, which is the autopilot's control period)::

    y(k) = model(phi(k))           phi(k) from y(k-1..k-ny), u(k-1..k-nu)
    c(k) = PID(sp(k), y(k))        the autopilot's PID, its own limits
    u(k) = clip(c(k) + inj(k))     plant command: PID output + injected signal

The plant input is the PID output plus the injected test signal, clipped to
the PID's output limits; the autopilot's fixed rate damper acts inside the
identified plant (from ``roll_cmd`` to roll) and so does not appear here.

A lane whose output leaves ``|y| <= divergence_bound`` or stops being finite
is *frozen*: its outputs are held at the last sane value and it is flagged,
so one unstable candidate never NaN-poisons the others (and never slows
them down).

Robustness. :class:`PlantSet` shows one model as several plants at once
(:class:`PlantVariant`: the loop commands scaled by a control-effectiveness
factor and delayed by whole control periods), one block of lanes each, so
a cost can fly every candidate on every plant in a single run
(:meth:`ClosedLoop.around` closes the same loops around it); setpoints and
injections may then differ per lane.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Mapping, Sequence

import numpy as np

from autopilot.pid import PID
from kernel.gains import Gains
from sysid.narx import NarxModel, RegressorLayout

from .errors import TunerError

CMD_SUFFIX = "_cmd"
_CHECK_EVERY = 50  # control periods between "has every lane diverged?" checks


def loop_names(model: NarxModel) -> tuple[str, ...]:
    """The model's loops: its outputs ``x`` with a command input ``x_cmd``, in output order."""
    ins = {str(n) for n in model.input_names}
    return tuple(str(n) for n in model.output_names if str(n) + CMD_SUFFIX in ins)


def exogenous_names(model: NarxModel) -> tuple[str, ...]:
    """The model's inputs that are not loop commands (scheduling variables
    such as ``airspeed``), in input order."""
    commands = {n + CMD_SUFFIX for n in loop_names(model)}
    return tuple(str(n) for n in model.input_names if str(n) not in commands)


@dataclass(frozen=True)
class PlantVariant:
    """One plant of a robustness set: the identified model with every loop
    command (``<output>_cmd`` input) multiplied by ``gain`` (control
    effectiveness, 1 = as identified) and delayed by ``delay`` whole control
    periods (transport delay the model does not have). Scheduling inputs
    are left alone."""

    gain: float = 1.0
    delay: int = 0

    def __post_init__(self) -> None:
        g = self.gain
        if isinstance(g, bool) or not isinstance(g, (int, float)) or not math.isfinite(g) or g <= 0:
            raise TunerError(f"plant variant gain must be a finite number > 0, got {g!r}")
        d = self.delay
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or not 0 <= d <= 50:
            raise TunerError(f"plant variant delay must be a whole number of control periods 0..50, got {d!r}")
        object.__setattr__(self, "gain", float(g))
        object.__setattr__(self, "delay", int(d))

    def __str__(self) -> str:
        return f"gain x{self.gain:g}, +{self.delay} periods"


@dataclass(frozen=True)
class FlightLoad:
    """A slow moment the attitude itself brings about through the flight path.

    A new attitude changes the flight path (a quad slides sideways and its
    rotors' inflow rolls it back; an aircraft climbs, loses airspeed and
    pitches; a banked one sideslips), which the attitude loop feels as a
    moment that builds up over seconds: here a first-order lag of the
    loop's angle, in plant-input units (normalised command)::

        load' = (gain * angle - load) / tau        added to the loop's command

    ``gain`` command per rad (negative: the load opposes the attitude, a
    sag), ``tau`` s. The attitude models, identified from zero-mean sweeps,
    do not contain it; :mod:`tuner.flightload` fits it to a held step.
    """

    gain: float = 0.0
    tau: float = 1.0

    def __post_init__(self) -> None:
        for name, lo in (("gain", -math.inf), ("tau", 0.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not math.isfinite(v) \
                    or not v > lo:
                raise TunerError(f"flight load {name} must be a finite number{' > 0 s' if lo == 0 else ''}, "
                                 f"got {v!r}")
            object.__setattr__(self, name, float(v))

    def __str__(self) -> str:
        return f"{self.gain:+.3g}/rad over tau {self.tau:.3g} s ({self.gain / self.tau:+.3g}/rad/s at first)"


class PlantSet:
    """A NarxModel that is ``model`` seen through several :class:`PlantVariant` s.

    Lanes come in equal blocks, one per variant, in order: of ``n`` lanes,
    lane ``i`` is flown on ``variants[i // (n // len(variants))]``. The
    regressor has ``model.nu + max(delay)`` input lags, so a delayed variant
    reads its commands that many periods further back; each prediction is
    one gather, one product and one call of ``model.predict``.
    """

    def __init__(self, model: NarxModel, variants: Sequence[PlantVariant]) -> None:
        self.model = model
        self.variants = tuple(variants)
        if not self.variants or not all(isinstance(v, PlantVariant) for v in self.variants):
            raise TunerError("a plant set needs at least one PlantVariant")
        ny, nu = _positive_int(model, "ny"), _positive_int(model, "nu")
        extra = max(v.delay for v in self.variants)
        self.ny, self.nu, self.dt = ny, nu + extra, model.dt
        self.output_names = tuple(model.output_names)
        self.input_names = tuple(model.input_names)
        # This set's regressor: the model's, with self.nu input lags.
        wide = RegressorLayout(self.output_names, self.input_names, ny, self.nu, model.dt)
        exo = exogenous_names(model)
        cols, scales = [], []
        for v in self.variants:
            c, sc = list(range(wide.n_out * ny)), [1.0] * (wide.n_out * ny)
            for name in self.input_names:
                delay, gain = (0, 1.0) if name in exo else (v.delay, v.gain)
                start = wide.block(name).start + delay
                c += range(start, start + nu)
                sc += [gain] * nu
            cols.append(c)
            scales.append(sc)
        self._cols = np.asarray(cols, dtype=np.intp)      # (P, n_reg of model)
        self._scales = np.asarray(scales, dtype=float)
        self._n_reg = wide.n_reg
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def _index(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        got = self._cache.get(n)
        if got is None:
            P = len(self.variants)
            if n % P:
                raise TunerError(f"plant set of {P} variants flown on {n} lanes: not whole blocks")
            v = np.repeat(np.arange(P), n // P)
            flat = (np.arange(n)[:, None] * self._n_reg + self._cols[v]).ravel()
            got = self._cache[n] = (flat, self._scales[v])
        return got

    def predict(self, phi: np.ndarray) -> np.ndarray:
        """y (n, m) from regressors phi (n, n_reg) of n lanes in variant blocks."""
        phi = np.asarray(phi, dtype=float)
        flat, scale = self._index(phi.shape[0])
        return self.model.predict(phi.reshape(-1).take(flat).reshape(scale.shape) * scale)


@dataclass(frozen=True)
class PidOptions:
    """The autopilot PID's settings other than gains.

    ``None`` keeps the default of :class:`autopilot.pid.PID`, so the tuner's
    loop is the flying loop unless told otherwise. ``out_min``/``out_max``
    normalised command; ``i_max`` integrator limit (normalised);
    ``d_cutoff_hz`` derivative low-pass cut-off, Hz (0 = no filter).
    """

    out_min: float | None = None
    out_max: float | None = None
    i_max: float | None = None
    d_cutoff_hz: float | None = None

    def shifted(self, trim_cmd: float) -> "PidOptions":
        """These settings in deviation-from-trim coordinates: the output clip
        (absolute, the PID's -1..1 unless set) moved by ``-trim_cmd``, so a
        model of deviations saturates where the aircraft does."""
        if not trim_cmd:
            return self
        lo = -1.0 if self.out_min is None else self.out_min
        hi = 1.0 if self.out_max is None else self.out_max
        return replace(self, out_min=lo - trim_cmd, out_max=hi - trim_cmd)

    def build(self, kp: np.ndarray, ki: np.ndarray, kd: np.ndarray, dt: float) -> PID:
        """A vectorised PID with these settings (errors from PID become TunerError)."""
        kw = {k: getattr(self, k) for k in ("out_min", "out_max", "i_max", "d_cutoff_hz")
              if getattr(self, k) is not None}
        try:
            return PID(kp, ki, kd, dt=dt, **kw)
        except ValueError as err:
            raise TunerError(f"PID options: {err}") from None


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A simulated closed-loop run of S lanes over N control periods.

    Sample k is at ``t[k] = k * dt``. Arrays (lane first):

    * ``setpoint`` (N, L) rad, per loop, or (N, S, L) per lane;
      ``injection`` likewise (normalised) or None;
    * ``y`` (S, N, n_out) model outputs, rad (deviation from trim);
    * ``u`` (S, N, L) plant commands of the loops (PID output + injection,
      clipped), normalised;
    * ``saturated`` (S, N, L) bool: the command sat at an output limit;
    * ``diverged`` (S,) bool; ``divergence_time`` (S,) s, ``inf`` if not
      diverged. After divergence a lane's outputs are frozen at their last
      sane value.
    """

    t: np.ndarray
    dt: float
    output_names: tuple[str, ...]
    loop_names: tuple[str, ...]
    setpoint: np.ndarray
    injection: np.ndarray | None
    y: np.ndarray
    u: np.ndarray
    saturated: np.ndarray
    diverged: np.ndarray
    divergence_time: np.ndarray
    out_min: float
    out_max: float

    @property
    def lanes(self) -> int:
        return self.y.shape[0]

    @property
    def horizon(self) -> float:
        """Simulated time N * dt, s."""
        return len(self.t) * self.dt

    def output(self, name: str) -> np.ndarray:
        """(S, N) trajectory of the output ``name``, rad."""
        return self.y[:, :, _index(self.output_names, name, "output")]

    def command(self, loop: str) -> np.ndarray:
        """(S, N) plant command of ``loop`` (an output name with a PID), normalised."""
        return self.u[:, :, _index(self.loop_names, loop, "loop")]

    def saturation(self, loop: str) -> np.ndarray:
        """(S, N) bool saturation flags of ``loop``'s command."""
        return self.saturated[:, :, _index(self.loop_names, loop, "loop")]

    def lanes_of(self, sel: slice) -> "Trajectory":
        """The trajectory of the lanes ``sel`` alone (e.g. one block of a plant set)."""
        def lanewise(a: np.ndarray | None) -> np.ndarray | None:
            return a[:, sel] if a is not None and a.ndim == 3 else a

        return Trajectory(self.t, self.dt, self.output_names, self.loop_names, lanewise(self.setpoint),
                          lanewise(self.injection), self.y[sel], self.u[sel], self.saturated[sel],
                          self.diverged[sel], self.divergence_time[sel], self.out_min, self.out_max)


def _index(names: tuple[str, ...], name: str, kind: str) -> int:
    try:
        return names.index(name)
    except ValueError:
        raise TunerError(f"unknown {kind} {name!r}: expected one of {names}") from None


def _positive_int(model: object, field: str) -> int:
    v = getattr(model, field, None)
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
        raise TunerError(f"model.{field} must be an integer >= 1, got {v!r}")
    return int(v)


class ClosedLoop:
    """The autopilot's PID loops closed around a NARX model.

    Parameters
    ----------
    model:
        A NarxModel (``sysid.rbf.RbfNarx``, ``sysid.arx.ArxModel`` or any
        object with the protocol), deviation-from-trim coordinates.
    tuned:
        Output name of the axis being tuned (default: the first loop). Its
        gains come with each call; every other loop flies ``hold`` gains.
    hold:
        Fixed gains of the loops not tuned, by output name (required for
        each of them; e.g. the paper's manual gains, ``tuner.baselines``).
    scheduling:
        Values of the model inputs that are not loop commands (e.g.
        ``{"airspeed": 18.0}`` in the model's units), held constant.
    pid:
        The autopilot PID's limits and filter (default: the PID's own).
    divergence_bound:
        A lane whose any output exceeds this magnitude (rad) is frozen and
        flagged as diverged.
    loads:
        :class:`FlightLoad` per loop name: the slow flight-path moment added
        to that loop's command (default none).
    """

    def __init__(
        self,
        model: NarxModel,
        *,
        tuned: str | None = None,
        hold: Mapping[str, Gains | Sequence[float]] | None = None,
        scheduling: Mapping[str, float] | None = None,
        pid: PidOptions = PidOptions(),
        divergence_bound: float = 3.0,
        loads: Mapping[str, FlightLoad] | None = None,
    ) -> None:
        self.model = model
        self.ny = _positive_int(model, "ny")
        self.nu = _positive_int(model, "nu")
        dt = getattr(model, "dt", None)
        if not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt <= 0:
            raise TunerError(f"model.dt must be a positive sample period in s, got {dt!r}")
        self.dt = float(dt)
        if not callable(getattr(model, "predict", None)):
            raise TunerError(f"model {type(model).__name__} has no predict(phi) method")
        outs = tuple(str(n) for n in model.output_names)
        ins = tuple(str(n) for n in model.input_names)
        if not outs or not ins:
            raise TunerError(f"model needs output and input names, got outputs {outs}, inputs {ins}")
        self.output_names, self.input_names = outs, ins
        self.loop_names = loop_names(model)
        if not self.loop_names:
            raise TunerError(f"model has no loop to close: no input named <output>{CMD_SUFFIX} "
                             f"for outputs {outs} among inputs {ins}")
        self.tuned = self.loop_names[0] if tuned is None else tuned
        if self.tuned not in self.loop_names:
            raise TunerError(f"cannot tune {self.tuned!r}: the model's loops are {self.loop_names}")
        hold = dict(hold or {})
        unknown = sorted(set(hold) - set(self.loop_names))
        if unknown:
            raise TunerError(f"hold gains given for {unknown}, which are not loops of the model {self.loop_names}")
        self.hold: dict[str, Gains] = {}
        for name in self.loop_names:
            if name == self.tuned:
                continue
            if name not in hold:
                raise TunerError(f"the model also has a {name!r} loop: give its fixed gains in hold={{{name!r}: ...}}")
            self.hold[name] = Gains.of(hold[name])
        self.exogenous_names = exogenous_names(model)
        scheduling = dict(scheduling or {})
        unknown = sorted(set(scheduling) - set(self.exogenous_names))
        if unknown:
            raise TunerError(f"scheduling values given for {unknown}, which are not held inputs of the model "
                             f"(held inputs: {self.exogenous_names})")
        missing = [n for n in self.exogenous_names if n not in scheduling]
        if missing:
            raise TunerError(f"the model has inputs {missing} with no PID: give their values in scheduling=")
        self.scheduling = {n: finite(scheduling[n], f"scheduling[{n!r}]") for n in self.exogenous_names}
        self.pid = pid
        probe = pid.build(0.0, 0.0, 0.0, self.dt)  # validates the options once
        self.out_min, self.out_max = probe.out_min, probe.out_max
        self.divergence_bound = finite(divergence_bound, "divergence_bound")
        if self.divergence_bound <= 0:
            raise TunerError(f"divergence_bound must be > 0 rad, got {divergence_bound!r}")
        self.loads: dict[str, FlightLoad] = {}
        for name, load in dict(loads or {}).items():
            if name not in self.loop_names:
                raise TunerError(f"flight load given for {name!r}, which is not a loop of the model {self.loop_names}")
            if not isinstance(load, FlightLoad):
                raise TunerError(f"flight load of {name!r} must be a FlightLoad, got {type(load).__name__}")
            if load.gain:
                self.loads[name] = load

        # Internal record layout, one row per sample: z = [y (n_out), loop
        # commands (L, loop order), other inputs (model order)]. The model's
        # regressor is gathered from the record with one precomputed index.
        m, L = len(outs), len(self.loop_names)
        col = {("y", j): j for j in range(m)}
        for i, name in enumerate(self.loop_names):
            col[("u", ins.index(name + CMD_SUFFIX))] = m + i
        for i, name in enumerate(self.exogenous_names):
            col[("u", ins.index(name))] = m + L + i
        self._nz = m + len(ins)
        self._lag = max(self.ny, self.nu)
        base = [(self._lag - lag) * self._nz + col[("y", j)] for j in range(m) for lag in range(1, self.ny + 1)]
        base += [(self._lag - lag) * self._nz + col[("u", i)] for i in range(len(ins)) for lag in range(1, self.nu + 1)]
        self._base = np.asarray(base, dtype=np.intp)
        self._meas = np.asarray([outs.index(n) for n in self.loop_names], dtype=np.intp)
        self._tuned_loop = self.loop_names.index(self.tuned)

    @property
    def n_reg(self) -> int:
        return len(self._base)

    def around(self, model: NarxModel, *, loads: Mapping[str, FlightLoad] | None = None) -> "ClosedLoop":
        """The same loops (tuned axis, held gains, scheduling, PID, bound,
        flight loads unless ``loads`` replaces them) closed around another
        model, e.g. a :class:`PlantSet` of this one."""
        return ClosedLoop(model, tuned=self.tuned, hold=self.hold, scheduling=self.scheduling, pid=self.pid,
                          divergence_bound=self.divergence_bound, loads=self.loads if loads is None else loads)

    # -- public entry points -----------------------------------------------
    def step(self, gains: Gains | Sequence[float] | np.ndarray, amplitude: float = 0.2,
             duration: float = 3.0) -> Trajectory:
        """Step response: setpoint ``amplitude`` (rad) on the tuned axis from t = 0.

        ``gains`` of the tuned loop: (S, 3) ``[kp, ki, kd]`` rows (one lane
        each), or one (3,) / :class:`Gains`. Other loops fly their ``hold``
        gains at setpoint 0. ``duration`` s, rounded to whole periods.
        """
        g = self.full_gains(gains)
        n = self._periods(duration)
        sp = np.zeros(len(self.loop_names))
        sp[self._tuned_loop] = finite(amplitude, "amplitude")
        return self._run(g, np.broadcast_to(sp, (n, len(sp))), None, None, None, None, None,
                         self._load_arrays(g.shape[0], None))

    def full_gains(self, gains: Gains | Sequence[float] | np.ndarray) -> np.ndarray:
        """(S, L, 3) gains of every loop from (S, 3) tuned-axis gains (or one set)."""
        if isinstance(gains, Gains):
            gains = gains.as_array()
        g = np.asarray(gains, dtype=float)
        if g.ndim == 1:
            g = g[None, :]
        if g.ndim != 2 or g.shape[1] != 3:
            raise TunerError(f"gains must have shape (S, 3) = [kp, ki, kd] per lane, got {g.shape}")
        full = np.empty((g.shape[0], len(self.loop_names), 3))
        for i, name in enumerate(self.loop_names):
            full[:, i, :] = g if name == self.tuned else self.hold[name].as_array()
        return full

    def simulate(
        self,
        gains: np.ndarray,
        setpoint: np.ndarray,
        *,
        injection: np.ndarray | None = None,
        exogenous: Mapping[str, float | np.ndarray] | None = None,
        y_past: np.ndarray | None = None,
        u_past: np.ndarray | None = None,
        integrator: np.ndarray | None = None,
        load: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> Trajectory:
        """General closed-loop run (validation of models against flown tests).

        Parameters
        ----------
        gains:
            (S, L, 3) or (L, 3): ``[kp, ki, kd]`` per lane and loop, loops in
            :attr:`loop_names` order (constant over the run).
        setpoint:
            (N, L) attitude setpoints per loop, rad (as flown, test signal
            included when it was injected at the setpoint); (N,) if L == 1;
            (N, S, L) for a setpoint per lane.
        injection:
            (N, L) signal added to the PID outputs, normalised; (N,) if L == 1;
            (N, S, L) per lane.
        exogenous:
            Values or (N,) sequences of held inputs, overriding ``scheduling``.
        y_past, u_past:
            History before t = 0, oldest first: (max(ny, nu), n_out) outputs
            and (max(ny, nu), n_in) inputs in model order (default: trim,
            held inputs at their values).
        integrator:
            (L,) or (S, L) initial PID integrators, normalised (default 0).
        load:
            (gain, tau) of the tuned loop's :class:`FlightLoad` per lane,
            each (S,) (command per rad, s), instead of :attr:`loads`'s.
        """
        L = len(self.loop_names)
        g = np.asarray(gains, dtype=float)
        if g.ndim == 2:
            g = g[None]
        if g.ndim != 3 or g.shape[1:] != (L, 3):
            raise TunerError(f"gains must have shape (S, {L}, 3) for loops {self.loop_names}, got {np.shape(gains)}")
        if not np.isfinite(g).all():
            raise TunerError("gains contain NaN or inf")
        sp = self._per_loop(setpoint, "setpoint", None, g.shape[0])
        n = sp.shape[0]
        inj = None if injection is None else self._per_loop(injection, "injection", n, g.shape[0])
        exo = self._exogenous(exogenous, n)
        hist = self._history(y_past, u_past, exo)
        i0 = None
        if integrator is not None:
            i0 = np.broadcast_to(np.asarray(integrator, dtype=float), (g.shape[0], L))
        return self._run(g, sp, inj, exo, hist, i0, n, self._load_arrays(g.shape[0], load))

    def _load_arrays(self, lanes: int, load: tuple[np.ndarray, np.ndarray] | None
                     ) -> tuple[np.ndarray, np.ndarray] | None:
        """(gain, lag coefficient) of every loop's flight load per lane, (S, L)
        each, or None without loads: ``load`` overrides the tuned loop's."""
        if load is None and not self.loads:
            return None
        L = len(self.loop_names)
        gain, tau = np.zeros((lanes, L)), np.ones((lanes, L))
        for name, fl in self.loads.items():
            i = self.loop_names.index(name)
            gain[:, i], tau[:, i] = fl.gain, fl.tau
        if load is not None:
            lg, lt = (np.broadcast_to(np.asarray(a, dtype=float), (lanes,)) for a in load)
            if not (np.isfinite(lg).all() and np.isfinite(lt).all() and (lt > 0).all()):
                raise TunerError("flight load gains must be finite and taus finite and > 0 s")
            gain[:, self._tuned_loop], tau[:, self._tuned_loop] = lg, lt
        return gain, 1.0 - np.exp(-self.dt / tau)

    # -- argument checking ---------------------------------------------------
    def _periods(self, duration: float) -> int:
        d = finite(duration, "duration")
        n = int(round(d / self.dt))
        if n < 2:
            raise TunerError(f"duration {duration!r} s is shorter than two control periods of {self.dt} s")
        return n

    def _per_loop(self, x: np.ndarray, what: str, n: int | None, lanes: int) -> np.ndarray:
        L = len(self.loop_names)
        a = np.asarray(x, dtype=float)
        if a.ndim == 1 and L == 1:
            a = a[:, None]
        per_lane = a.ndim == 3 and a.shape[1:] == (lanes, L)
        if not (per_lane or (a.ndim == 2 and a.shape[1] == L)) or (n is not None and a.shape[0] != n):
            want = f"({n if n is not None else 'N'}, {L}) or (N, {lanes}, {L})"
            raise TunerError(f"{what} must have shape {want} for loops {self.loop_names}, got {a.shape}")
        if len(a) < 2:
            raise TunerError(f"{what} needs at least 2 samples, got {len(a)}")
        if not np.isfinite(a).all():
            k = int(np.nonzero(~np.isfinite(a.reshape(len(a), -1)).all(axis=1))[0][0])
            raise TunerError(f"{what} is not finite at sample {k}")
        return a

    def _exogenous(self, exogenous: Mapping[str, float | np.ndarray] | None, n: int) -> np.ndarray:
        """(N, n_exo) values of the held inputs."""
        values = dict(self.scheduling)
        for name, v in (exogenous or {}).items():
            if name not in values:
                raise TunerError(f"exogenous input {name!r} is not a held input of the model {self.exogenous_names}")
            values[name] = v
        out = np.empty((n, len(self.exogenous_names)))
        for i, name in enumerate(self.exogenous_names):
            a = np.asarray(values[name], dtype=float)
            if a.ndim == 0:
                out[:, i] = a
            elif a.shape == (n,):
                out[:, i] = a
            else:
                raise TunerError(f"exogenous input {name!r} must be a number or shape ({n},), got {a.shape}")
            if not np.isfinite(out[:, i]).all():
                raise TunerError(f"exogenous input {name!r} is not finite")
        return out

    def _history(self, y_past: np.ndarray | None, u_past: np.ndarray | None, exo: np.ndarray) -> np.ndarray:
        """(lag, nz) record rows before t = 0 in the internal layout."""
        p, m = self._lag, len(self.output_names)
        rows = np.zeros((p, self._nz))
        if y_past is not None:
            y = np.asarray(y_past, dtype=float)
            if y.shape != (p, m):
                raise TunerError(f"y_past must have shape ({p}, {m}) (oldest first), got {y.shape}")
            rows[:, :m] = y
        if u_past is not None:
            u = np.asarray(u_past, dtype=float)
            if u.shape != (p, len(self.input_names)):
                raise TunerError(f"u_past must have shape ({p}, {len(self.input_names)}) "
                                 f"for inputs {self.input_names} (oldest first), got {u.shape}")
            order = [self.input_names.index(n + CMD_SUFFIX) for n in self.loop_names]
            order += [self.input_names.index(n) for n in self.exogenous_names]
            rows[:, m:] = u[:, order]
        else:
            rows[:, m + len(self.loop_names):] = exo[0]
        if not np.isfinite(rows).all():
            raise TunerError("y_past / u_past contain NaN or inf")
        return rows

    # -- the hot loop ----------------------------------------------------------
    def _run(self, g: np.ndarray, sp: np.ndarray, inj: np.ndarray | None, exo: np.ndarray | None,
             hist: np.ndarray | None, i0: np.ndarray | None, n: int | None,
             load: tuple[np.ndarray, np.ndarray] | None = None) -> Trajectory:
        S, L = g.shape[0], g.shape[1]
        n = sp.shape[0] if n is None else n
        m, nz, p = len(self.output_names), self._nz, self._lag
        if exo is None:
            exo = self._exogenous(None, n)
        if hist is None:
            hist = self._history(None, None, exo)
        # Lane-major record: row r of lane s at columns [r*nz, (r+1)*nz).
        z = np.zeros((S, p + n, nz))
        z[:, :p, :] = hist
        z[:, p:, m + L:] = exo
        z = z.reshape(S, (p + n) * nz)
        idx = self._base[None, :] + nz * np.arange(n)[:, None]

        pid = self.pid.build(g[:, :, 0], g[:, :, 1], g[:, :, 2], self.dt)
        if i0 is not None:
            pid.reset(np.array(i0, dtype=float))
        update, predict, gather = pid.update, self.model.predict, z.take
        lo, hi = pid.out_min, pid.out_max
        bound = self.divergence_bound
        meas = self._meas
        if meas.tolist() == list(range(m)):
            sel = None  # every output has a loop, in order: measure y itself
        elif bool(np.all(np.diff(meas) == 1)):
            sel = slice(int(meas[0]), int(meas[-1]) + 1)
        else:
            sel = meas
        z3 = z.reshape(S, p + n, nz)  # a view of the same record
        if load is not None:
            lam, beta = load
            state = np.zeros((S, L))
            cmd = np.zeros((S, n, L))  # the PID's commands; z holds what the model is fed
        last, checked = n, 0
        gone = np.zeros(S, dtype=bool)

        # Lanes are independent element by element (the PID, and a model
        # evaluated row by row), so a lane that blows up cannot reach the
        # others: divergence is found and frozen after the run, and the loop
        # only checks now and then whether every lane is gone.
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            for k in range(n):
                off = (p + k) * nz
                y = predict(gather(idx[k], axis=1))
                if k == 0:
                    y = self._check_prediction(y, S)
                z[:, off:off + m] = y
                ym = y if sel is None else y[:, sel]
                c = update(sp[k], ym)
                if inj is not None:
                    c = np.minimum(np.maximum(c + inj[k], lo), hi)
                if load is not None:
                    # the flight-path moment, beside the command (not clipped with it)
                    cmd[:, k] = c
                    state = state + beta * (lam * ym - state)
                    c = c + state
                z[:, off + m:off + m + L] = c
                if k + 1 - checked >= _CHECK_EVERY:
                    gone |= ~(np.abs(z3[:, p + checked:p + k + 1, :m]) <= bound).all(axis=(1, 2))
                    checked = k + 1
                    if gone.all():
                        last = k + 1
                        break

            yv = z3[:, p:p + last, :m]
            bad = ~(np.abs(yv) <= bound).all(axis=2)  # (S, last): also catches NaN
        diverged = bad.any(axis=1)
        first = np.where(diverged, np.argmax(bad, axis=1), n)
        if diverged.any():
            # Freeze: outputs and commands held at the last sane sample.
            rows = p + np.maximum(first, 0) - 1
            hold = z3[np.arange(S), rows, :m + L]
            after = np.arange(n)[None, :] >= first[:, None]
            z3[:, p:, :m + L] = np.where(after[:, :, None], hold[:, None, :], z3[:, p:, :m + L])
        y_rec = np.ascontiguousarray(z3[:, p:, :m])
        if load is None:
            u_rec = np.ascontiguousarray(z3[:, p:, m:m + L])
        else:
            u_rec = cmd  # the PID's command, as the autopilot logs it
            if diverged.any():
                held = cmd[np.arange(S), np.maximum(first, 1) - 1]
                u_rec = np.where(after[:, :, None], held[:, None, :], cmd)
        return Trajectory(
            t=np.arange(n) * self.dt,
            dt=self.dt,
            output_names=self.output_names,
            loop_names=self.loop_names,
            setpoint=np.array(sp),
            injection=None if inj is None else np.array(inj),
            y=y_rec,
            u=u_rec,
            saturated=(u_rec >= hi) | (u_rec <= lo),
            diverged=diverged,
            divergence_time=np.where(diverged, first * self.dt, np.inf),
            out_min=lo,
            out_max=hi,
        )

    def _check_prediction(self, y: np.ndarray, lanes: int) -> np.ndarray:
        y = np.asarray(y, dtype=float)
        m = len(self.output_names)
        if y.shape != (lanes, m):
            raise TunerError(f"model.predict returned shape {y.shape} for {lanes} regressors, "
                             f"expected ({lanes}, {m}) for outputs {self.output_names}")
        return y


def finite(x: object, what: str, *, positive: bool = False) -> float:
    """``x`` as a finite float (``positive``: also > 0), else a one-line
    TunerError naming ``what``."""
    try:
        f = float(x)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise TunerError(f"{what} must be a number, got {x!r}") from None
    if not math.isfinite(f) or (positive and f <= 0):
        raise TunerError(f"{what} must be {'a finite number > 0' if positive else 'finite'}, got {x!r}")
    return f
