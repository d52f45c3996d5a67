"""The autopilot's typed parameter store: specs, validated writes, atomic persistence.

A :class:`ParamSpec` describes one MAVLink parameter (name of at most 16
characters, ``MAV_PARAM_TYPE``, default, bounds, units, description). A
:class:`ParamStore` holds an ordered table of them: the index of a name is
its position in the table and never changes while the process runs (the
MAVLink parameter protocol requires an invariant table), and every write is
validated before anything changes. A rejected write raises
:class:`~autopilot.errors.ParamError` whose message names the parameter, the
value and the reason, and leaves the stored value as it was.

Nothing here speaks MAVLink or reads a clock: the wire side is
:mod:`autopilot.param_service`.

Persistence
-----------
With a ``path``, every accepted write is saved (``autosave``): at once, or
through :attr:`ParamStore.save_hook` by a writer off the control loop
(:mod:`autopilot.paramsaver`, as the autopilot process does). The
file is written to ``<path>.tmp``, flushed and fsync'ed, then moved over the
old file with :func:`os.replace` (atomic on POSIX) and the directory is
fsync'ed. A kill at any moment therefore leaves either the old file or the
new one, never a torn mix. Only values that differ from their default are
stored (as ArduPilot and PX4 do), so a better default in a new release
reaches every parameter the user never touched.

:meth:`ParamStore.load` never raises on bad content: an unknown name or a
value the spec rejects is reported as one warning line and skipped (the
default stays); a file that cannot be parsed at all is moved aside to
``<path>.corrupt`` and the store keeps its defaults, with a warning saying so
(likewise ``<path>.rejected`` when the values fail
:meth:`ParamStore.check_table` as a set: cross-parameter rules).

File format (JSON, UTF-8)::

    {"format": "qpsil-params", "version": 1,
     "params": {"Q_RLL_P": 1.2, "T_PIT_I": 0.05}}

Integration in the autopilot process
------------------------------------
::

    store = ParamStore(config.PARAMS, path=state_dir / "params.json")
    report = store.load()             # warnings already printed; never raises
    applied = store.version
    ...
    # each control step, before running the controllers:
    if store.version != applied:      # a PARAM_SET was accepted since
        apply_gains(store)            # read store[name] for every gain
        applied = store.version

Listeners (:meth:`ParamStore.add_listener`) are the alternative for code
that wants to hear each accepted change as it happens.
"""

from __future__ import annotations

import json
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator, Mapping

from kernel.errors import ParamError
from kernel.files import write_text_atomic
from kernel.params import FLT_MAX, INT_RANGES, Number, ParamType, check_name, float32, format_value

Listener = Callable[[str, Number], None]
Warn = Callable[[str], None]

FILE_FORMAT = "qpsil-params"
FILE_VERSION = 1


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its name, MAVLink type, default, bounds and meaning.

    ``min`` and ``max`` default to the type's own range (float32 range for
    REAL32). ``units`` is free text ("rad", "1/s", "norm/rad", ...).
    Validated at construction; a bad spec raises ParamError naming it.
    """

    name: str
    type: ParamType = ParamType.REAL32
    default: Number = 0.0
    min: Number | None = None
    max: Number | None = None
    units: str = ""
    description: str = ""

    def __post_init__(self) -> None:
        check_name(self.name)
        try:
            ptype = ParamType(self.type)
        except ValueError:
            raise ParamError(f"{self.name}: unknown MAV_PARAM_TYPE {self.type!r}") from None
        if ptype in (ParamType.UINT64, ParamType.INT64, ParamType.REAL64):
            raise ParamError(
                f"{self.name}: {ptype.name} does not fit PARAM_VALUE's 4-byte value field"
            )
        object.__setattr__(self, "type", ptype)
        if ptype.is_integer:
            t_lo, t_hi = INT_RANGES[ptype]
        else:
            t_lo, t_hi = -FLT_MAX, FLT_MAX
        lo = t_lo if self.min is None else self.min
        hi = t_hi if self.max is None else self.max
        for what, v in (("min", lo), ("max", hi)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
                raise ParamError(f"{self.name}: {what} must be a number, got {v!r}")
            if ptype.is_integer and (float(v) != int(v) or not t_lo <= v <= t_hi):
                raise ParamError(f"{self.name}: {what} {v!r} is not a {ptype.name} value")
        if lo > hi:
            raise ParamError(f"{self.name}: bounds inverted (min {lo!r} > max {hi!r})")
        if ptype.is_integer:
            lo, hi = int(lo), int(hi)
        else:
            lo, hi = float(lo), float(hi)
        object.__setattr__(self, "min", lo)
        object.__setattr__(self, "max", hi)
        try:
            default = self.check(self.default)
        except ParamError as exc:
            raise ParamError(f"default: {exc}") from None
        object.__setattr__(self, "default", default)

    def check(self, value: object) -> Number:
        """The value as it would be stored, or ParamError with the reason.

        Integers must be integral (``3.0`` is fine, ``3.5`` is not); REAL32
        values are rounded to float32 before the bounds are checked, so the
        stored value is exactly what a PARAM_VALUE carries.
        """
        name = self.name
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamError(f"{name}: expected a number, got {value!r}")
        if isinstance(value, float) and math.isnan(value):
            raise ParamError(f"{name}: NaN rejected")
        if isinstance(value, float) and math.isinf(value):
            raise ParamError(f"{name}: {value} rejected (not finite)")
        if self.type.is_integer:
            if isinstance(value, float) and not value.is_integer():
                raise ParamError(
                    f"{name}: {format_value(value)} is not an integer ({self.type.name})"
                )
            v: Number = int(value)
        else:
            try:
                v = float32(float(value))
            except OverflowError:
                raise ParamError(f"{name}: {value!r} outside the float32 range") from None
        if v < self.min:  # type: ignore[operator]
            raise ParamError(
                f"{name}: {format_value(v)} below min {format_value(self.min)}"
            )
        if v > self.max:  # type: ignore[operator]
            raise ParamError(
                f"{name}: {format_value(v)} above max {format_value(self.max)}"
            )
        return v


@dataclass(frozen=True)
class LoadReport:
    """What :meth:`ParamStore.load` did: values taken, lines skipped, why."""

    path: Path
    found: bool
    loaded: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()
    corrupt: bool = False


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


class ParamStore:
    """An ordered, validated table of parameter values.

    ``specs`` fixes the table: index ``i`` is the i-th spec, for the life of
    the store. Values start at their defaults. With ``path`` (and
    ``autosave``), each accepted write is persisted atomically; a failed
    save keeps the value in memory, records the reason in
    :attr:`save_error` and reports it through ``warn`` (default: a line on
    stderr).

    :attr:`version` counts accepted changes; the autopilot compares it once
    per control step to apply new gains at the next step.
    """

    def __init__(
        self,
        specs: Iterable[ParamSpec],
        path: Path | str | None = None,
        *,
        autosave: bool = True,
        warn: Warn = _stderr,
    ) -> None:
        self.specs: tuple[ParamSpec, ...] = tuple(specs)
        self.path: Path | None = Path(path) if path is not None else None
        self.autosave = autosave
        self.warn = warn
        self.version = 0
        self.save_error: str | None = None
        #: Called instead of saving at once after an accepted write (the
        #: autopilot's :class:`autopilot.paramsaver.ParamSaver` saves off the
        #: control loop); None saves in :meth:`set` itself.
        self.save_hook: Callable[[], None] | None = None
        if not self.specs:
            raise ParamError("parameter table is empty")
        if len(self.specs) > 0xFFFF:
            raise ParamError(f"{len(self.specs)} parameters: PARAM_VALUE indexes at most 65535")
        self._index: dict[str, int] = {}
        for i, spec in enumerate(self.specs):
            if not isinstance(spec, ParamSpec):
                raise ParamError(f"parameter table entry {i} is not a ParamSpec: {spec!r}")
            if spec.name in self._index:
                raise ParamError(f"parameter {spec.name} defined twice in the table")
            self._index[spec.name] = i
        self._values: list[Number] = [s.default for s in self.specs]
        self._listeners: list[Listener] = []

    # -- table -------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._values)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def __iter__(self) -> Iterator[str]:
        return (s.name for s in self.specs)

    def __getitem__(self, name: str) -> Number:
        return self.get(name)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.specs)

    def index(self, name: str) -> int:
        """Position of ``name`` in the table; ParamError if unknown."""
        try:
            return self._index[name]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}") from None

    def spec(self, key: str | int) -> ParamSpec:
        """The spec by name or by index; ParamError if there is none."""
        if isinstance(key, int):
            if not 0 <= key < len(self._values):
                raise ParamError(f"parameter index {key} out of range 0..{len(self._values) - 1}")
            return self.specs[key]
        return self.specs[self.index(key)]

    # -- values ------------------------------------------------------------
    def get(self, name: str) -> Number:
        return self._values[self.index(name)]

    def values(self) -> dict[str, Number]:
        """A snapshot {name: value} in table order."""
        return {s.name: v for s, v in zip(self.specs, self._values)}

    def check(self, name: str, value: object) -> Number:
        """What :meth:`set` would store, without storing it (ParamError if rejected)."""
        return self.spec(name).check(value)

    def set(self, name: str, value: object) -> Number:
        """Validate and store ``value``; returns the stored value.

        On rejection raises ParamError and changes nothing. An accepted
        value equal to the current one still counts as a write (it is
        persisted) but does not bump :attr:`version` or call listeners.
        """
        i = self.index(name)
        v = self.specs[i].check(value)
        changed = v != self._values[i]
        self._values[i] = v
        if changed:
            self._changed(name, v)
        if self.autosave and self.path is not None:
            if self.save_hook is not None:
                self.save_hook()
            else:
                self._save_reporting()
        return v

    def reset(self, name: str) -> Number:
        """Set ``name`` back to its default."""
        return self.set(name, self.spec(name).default)

    def add_listener(self, fn: Listener) -> Callable[[], None]:
        """Call ``fn(name, value)`` after each accepted change; returns a remover."""
        self._listeners.append(fn)
        return lambda: self._listeners.remove(fn)

    def _changed(self, name: str, value: Number) -> None:
        self.version += 1
        for fn in list(self._listeners):
            fn(name, value)

    # -- persistence -------------------------------------------------------
    def non_defaults(self) -> dict[str, Number]:
        """{name: value} of every parameter not at its default, table order."""
        return {
            s.name: v
            for s, v in zip(self.specs, self._values)
            if v != s.default
        }

    def save(self, path: Path | str | None = None) -> Path:
        """Write the non-default values atomically (tmp + fsync + replace).

        Raises ParamError naming the file if it cannot be written; the
        previous file, if any, is then left as it was.
        """
        target = Path(path) if path is not None else self.path
        if target is None:
            raise ParamError("no parameter file configured")
        target = Path(target)
        # The shortest text that reads back as the same float32 keeps the file
        # readable (1.8, not 1.7999999523162842) and the round trip exact.
        params = {
            k: float(format_value(v)) if isinstance(v, float) else v
            for k, v in self.non_defaults().items()
        }
        doc = {"format": FILE_FORMAT, "version": FILE_VERSION, "params": params}
        try:
            write_text_atomic(target, json.dumps(doc, indent=1) + "\n", durable=True)
        except OSError as exc:
            raise ParamError(f"cannot save parameters to {target}: {exc.strerror or exc}") from None
        return target

    def _save_reporting(self) -> None:
        try:
            self.save()
        except ParamError as exc:
            self.save_error = str(exc)
            self.warn(f"warning: {exc} (value kept in memory only)")
        else:
            self.save_error = None

    def load(self, path: Path | str | None = None) -> LoadReport:
        """Take the values stored in the file; never raises on bad content.

        Each unknown name or rejected value costs one warning line (sent to
        ``warn`` and kept in the report) and is skipped. An unreadable or
        unparsable file is moved aside to ``<path>.corrupt`` and the
        defaults stay. A missing file is not an error (first start).
        """
        source = Path(path) if path is not None else self.path
        if source is None:
            raise ParamError("no parameter file configured")
        source = Path(source)
        warnings: list[str] = []

        def note(line: str) -> None:
            warnings.append(line)
            self.warn(f"warning: {line}")

        try:
            raw = source.read_bytes()
        except FileNotFoundError:
            return LoadReport(source, found=False)
        except OSError as exc:
            note(f"{source}: cannot read ({exc.strerror or exc}): using defaults")
            return LoadReport(source, found=True, warnings=tuple(warnings), corrupt=True)
        entries, problem = _parse_file(raw)
        if problem is not None:
            where = _move_aside(source, ".corrupt")
            note(f"{source}: corrupt ({problem}): using defaults; {where}")
            return LoadReport(source, found=True, warnings=tuple(warnings), corrupt=True)
        accepted: dict[str, Number] = {}
        for name, value in entries.items():
            if name not in self._index:
                note(f"{source}: unknown parameter {name!r} skipped")
                continue
            i = self._index[name]
            try:
                accepted[name] = self.specs[i].check(value)
            except ParamError as exc:
                default = format_value(self.specs[i].default)
                note(f"{source}: {exc}: skipped (default {default} kept)")
        trial = self.values()
        trial.update(accepted)
        try:
            self.check_table(trial)
        except ParamError as exc:
            where = _move_aside(source, ".rejected")
            note(f"{source}: the stored values do not fit together ({exc}): using defaults; {where}")
            return LoadReport(source, found=True, warnings=tuple(warnings), corrupt=True)
        for name, v in accepted.items():
            i = self._index[name]
            if v != self._values[i]:
                self._values[i] = v
                self._changed(name, v)
        return LoadReport(source, found=True, loaded=tuple(accepted), warnings=tuple(warnings))

    def check_table(self, values: Mapping[str, Number]) -> None:
        """Hook: raise ParamError if ``values`` (a full {name: value} table)
        is inconsistent as a whole (e.g. a lower limit above an upper one).

        :meth:`load` calls it before taking a file's values, so a file that
        passes entry by entry but not as a set leaves the defaults in place
        instead of crashing the process later. The base store accepts all;
        a store with cross-parameter rules overrides it (and checks
        :meth:`set` the same way).
        """
        return None


def _parse_file(raw: bytes) -> tuple[Mapping[str, object], str | None]:
    """The {name: value} entries of a parameter file, or a reason it is unusable."""
    try:
        doc = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        return {}, f"not JSON: {exc}"
    if not isinstance(doc, dict):
        return {}, "top level is not an object"
    if doc.get("format") != FILE_FORMAT:
        return {}, f"format is {doc.get('format')!r}, expected {FILE_FORMAT!r}"
    if doc.get("version") != FILE_VERSION:
        return {}, f"version {doc.get('version')!r} not supported (expected {FILE_VERSION})"
    params = doc.get("params")
    if not isinstance(params, dict):
        return {}, "'params' is not an object"
    return params, None


def _move_aside(source: Path, suffix: str) -> str:
    """Keep an unusable file for inspection (the next save would replace it)."""
    aside = source.with_name(source.name + suffix)
    try:
        os.replace(source, aside)
    except OSError as exc:
        return f"could not move it aside: {exc.strerror or exc}"
    return f"moved to {aside.name}"


