"""Scenarios: what a SIL session flies, read from TOML and validated once.

A scenario file::

    [scenario]
    name = "hover"
    description = "take off to 10 m, hover 60 s, land"
    seed = 0                    # optional, 0..2**31-1; `qpsil run --seed` overrides
    tail_s = 1.0                # simulated s flown after the last step; a lockstep
                                # session ends there, at the same instant every run

    [initial]                   # optional; default: on the ground
    kind = "ground"             # ground | hover | cruise
    height_m = 0.0              # hover / cruise: above 0, at most 5000
    airspeed_mps = 18.0         # cruise: 5..60
    heading_deg = 0.0

    [wind]                      # optional; default: calm
    north_mps = 0.0             # each within +-50
    east_mps = 0.0
    down_mps = 0.0
    turbulence = "none"         # none | light | moderate | severe

    [params]                    # optional: autopilot parameters set before t = 0
    Q_RLL_P = 1.5

    [[step]]
    action = "arm"
    [[step]]
    action = "takeoff"
    height_m = 10.0
    timeout_s = 60.0            # every step has a default timeout (simulated s)

Step actions and their keys (all also take ``timeout_s``):

=================  ==============================================================
action             keys (and when the step ends)
=================  ==============================================================
arm, disarm        (when the autopilot reports it)
takeoff            height_m (when the height is reached)
climb              height_m: a new height above home for the altitude hold
                   (hover, held transition, cruise); ends when it is held
hover              duration_s (after that long, holding position and altitude)
test               axis roll|pitch|yaw, signal step|doublet|sweep, injection
                   setpoint|output, amplitude, duration_s (whole seconds;
                   when the test ends)
transition         hold_airspeed_mps: stop the transition at this airspeed
                   and hold it (the "transition" test point); without it, fly
                   the whole transition (when in fixed-wing cruise)
cruise             duration_s, airspeed_mps (after that long, holding altitude,
                   airspeed and heading)
back_transition    (when hovering again)
land               (when landed and disarmed)
=================  ==============================================================

``[initial]`` and ``[wind]`` become :class:`kernel.state.InitialCondition` and
:class:`kernel.state.Wind`, the classes the flight process flies, so their
limits are checked here once. Every error names the file, the line and the key.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from kernel.errors import ConfigError
from kernel.state import IC_KINDS, MAX_SEED, TURBULENCE, InitialCondition, Wind

AXES = ("roll", "pitch", "yaw")
SIGNALS = ("step", "doublet", "sweep")
INJECTIONS = ("setpoint", "output")

_STEP_KEYS: dict[str, frozenset[str]] = {
    "arm": frozenset(),
    "disarm": frozenset(),
    "takeoff": frozenset({"height_m"}),
    "climb": frozenset({"height_m"}),
    "hover": frozenset({"duration_s"}),
    "test": frozenset({"axis", "signal", "injection", "amplitude", "duration_s"}),
    "transition": frozenset({"hold_airspeed_mps"}),
    "cruise": frozenset({"duration_s", "airspeed_mps"}),
    "back_transition": frozenset(),
    "land": frozenset(),
}
ACTIONS = tuple(_STEP_KEYS)
#: Simulated seconds flown after the last step before a lockstep session ends.
DEFAULT_TAIL_S = 1.0
MAX_TAIL_S = 600.0

# Default step timeouts in simulated seconds; duration-bound steps add their
# duration. Generous: a timeout is for a stuck step, not a slow one.
_DEFAULT_TIMEOUT = {
    "arm": 5.0,
    "disarm": 5.0,
    "takeoff": 60.0,  # the paper: 10 m within one minute
    "climb": 90.0,
    "hover": 30.0,
    "test": 200.0,  # a sweep runs its record time plus fades
    "transition": 60.0,
    "cruise": 30.0,
    "back_transition": 60.0,
    "land": 120.0,
}


@dataclass(frozen=True)
class Step:
    """One scenario step; fields not used by the action are None."""

    action: str
    timeout_s: float
    line: int = 0
    height_m: float | None = None
    duration_s: float | None = None
    axis: str | None = None
    signal: str | None = None
    injection: str | None = None
    amplitude: float | None = None
    hold_airspeed_mps: float | None = None
    airspeed_mps: float | None = None

    def describe(self) -> str:
        """A short human label, e.g. ``test roll sweep`` or ``takeoff 10 m``."""
        if self.action == "test":
            return f"test {self.axis} {self.signal}"
        if self.action in ("takeoff", "climb"):
            return f"{self.action} {self.height_m:g} m"
        if self.action in ("hover", "cruise") and self.duration_s is not None:
            return f"{self.action} {self.duration_s:g} s"
        if self.action == "transition" and self.hold_airspeed_mps is not None:
            return f"transition hold {self.hold_airspeed_mps:g} m/s"
        return self.action.replace("_", "-")


@dataclass(frozen=True)
class Scenario:
    name: str
    steps: tuple[Step, ...]
    description: str = ""
    seed: int | None = None
    tail_s: float = DEFAULT_TAIL_S
    initial: InitialCondition = InitialCondition("ground")
    wind: Wind = Wind()
    params: dict[str, float] = field(default_factory=dict)
    source: str = ""  # the TOML text, kept for the session metadata
    path: str = ""


def toml_step(action: str, **keys: Any) -> str:
    """One ``[[step]]`` table as TOML text, for scenarios written by code
    (the autotune collection, the validation flights)."""
    lines = ["[[step]]", f'action = "{action}"']
    for k, v in keys.items():
        lines.append(f'{k} = "{v}"' if isinstance(v, str) else f"{k} = {v!r}")
    return "\n".join(lines) + "\n\n"


# -- locating keys in the source, for error messages ---------------------------

class _Locator:
    """Finds the line of a key inside ``[table]`` or the n-th ``[[array]]``."""

    def __init__(self, text: str, path: str) -> None:
        self.lines = text.splitlines()
        self.path = path

    def table_line(self, table: str, index: int | None = None) -> int:
        pat = re.compile(r"^\s*\[\[\s*%s\s*\]\]" % re.escape(table) if index is not None
                         else r"^\s*\[\s*%s\s*\]" % re.escape(table))
        count = -1
        for i, line in enumerate(self.lines, 1):
            if pat.match(line):
                count += 1
                if index is None or count == index:
                    return i
        return 0

    def key_line(self, table: str | None, key: str, index: int | None = None) -> int:
        start = self.table_line(table, index) if table else 0
        key_pat = re.compile(r'^\s*("?)%s\1\s*=' % re.escape(key))
        for i in range(start, len(self.lines)):
            line = self.lines[i]
            if i >= start + 1 and table and re.match(r"^\s*\[", line):
                break
            if key_pat.match(line):
                return i + 1
        return start

    def error(self, line: int, message: str) -> ConfigError:
        where = f"{self.path}:{line}" if line else self.path
        return ConfigError(f"{where}: {message}")


def _number(loc: _Locator, table: str | None, key: str, value: Any, index: int | None = None,
            *, positive: bool = False, minimum: float | None = None) -> float:
    line = loc.key_line(table, key, index)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise loc.error(line, f"{key} must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise loc.error(line, f"{key} must be finite, got {value!r}")
    if positive and x <= 0.0:
        raise loc.error(line, f"{key} must be > 0, got {value!r}")
    if minimum is not None and x < minimum:
        raise loc.error(line, f"{key} must be >= {minimum:g}, got {value!r}")
    return x


def _choice(loc: _Locator, table: str | None, key: str, value: Any, choices: tuple[str, ...],
            index: int | None = None) -> str:
    if not isinstance(value, str) or value not in choices:
        raise loc.error(loc.key_line(table, key, index),
                        f"{key} must be one of {', '.join(choices)}; got {value!r}")
    return value


def _check_keys(loc: _Locator, table: str, data: dict[str, Any], allowed: set[str] | frozenset[str],
                index: int | None = None, what: str | None = None) -> None:
    for key in data:
        if key not in allowed:
            hint = f" (allowed: {', '.join(sorted(allowed))})" if allowed else " (it takes no keys)"
            raise loc.error(loc.key_line(table, key, index),
                            f"unknown key {key!r} in {what or '[' + table + ']'}{hint}")


def _build(loc: _Locator, table: str, cls: type, **values: Any) -> Any:
    """``cls(**values)``, its own range checks turned into a file:line error
    at the key they name (or the table)."""
    try:
        return cls(**values)
    except ConfigError as exc:
        line = loc.key_line(table, exc.key, None) if exc.key else 0
        raise loc.error(line or loc.table_line(table), f"[{table}] {exc}") from None


def _parse_step(loc: _Locator, i: int, raw: Any) -> Step:
    table = "step"
    line = loc.table_line(table, i)
    if not isinstance(raw, dict):
        raise loc.error(line, f"step {i + 1} must be a table")
    if "action" not in raw:
        raise loc.error(line, f"step {i + 1} has no 'action' (one of {', '.join(ACTIONS)})")
    action = _choice(loc, table, "action", raw["action"], ACTIONS, i)
    allowed = _STEP_KEYS[action] | {"action", "timeout_s"}
    _check_keys(loc, table, raw, allowed, i, what=f"step {i + 1} ({action})")
    kw: dict[str, Any] = {}
    for key in ("height_m", "duration_s", "amplitude", "hold_airspeed_mps", "airspeed_mps"):
        if key in raw:
            kw[key] = _number(loc, table, key, raw[key], i,
                              positive=key != "amplitude")
    if "amplitude" in kw and kw["amplitude"] == 0.0:
        raise loc.error(loc.key_line(table, "amplitude", i), "amplitude must not be 0")
    if action in ("takeoff", "climb") and "height_m" not in kw:
        raise loc.error(line, f"{action} needs height_m")
    if action == "test":
        for key, choices in (("axis", AXES), ("signal", SIGNALS)):
            if key not in raw:
                raise loc.error(line, f"test needs {key} (one of {', '.join(choices)})")
            kw[key] = _choice(loc, table, key, raw[key], choices, i)
        if "injection" in raw:
            kw["injection"] = _choice(loc, table, "injection", raw["injection"], INJECTIONS, i)
    if action == "test" and "duration_s" in kw and not kw["duration_s"].is_integer():
        # the mission item carries the duration as an integer (MISSION_ITEM_INT.x)
        raise loc.error(loc.key_line(table, "duration_s", i),
                        f"duration_s of a test must be whole seconds (its mission item carries whole "
                        f"seconds), got {raw['duration_s']!r}")
    if action == "cruise" and "duration_s" not in kw:
        raise loc.error(line, "cruise needs duration_s")
    if action == "hover" and "duration_s" not in kw:
        raise loc.error(line, "hover needs duration_s")
    if "timeout_s" in raw:
        timeout = _number(loc, table, "timeout_s", raw["timeout_s"], i, positive=True)
    else:
        timeout = _DEFAULT_TIMEOUT[action] + kw.get("duration_s", 0.0)
    return Step(action=action, timeout_s=timeout, line=line, **kw)


def parse_scenario(text: str, path: str = "<scenario>") -> Scenario:
    """Parse and validate scenario TOML ``text`` (``path`` is for messages)."""
    loc = _Locator(text, path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise loc.error(int(m.group(1)) if m else 0, f"not valid TOML: {exc}") from None
    top = {"scenario", "initial", "wind", "params", "step"}
    for key in data:
        if key not in top:
            raise loc.error(loc.key_line(None, key) or loc.table_line(key),
                            f"unknown table or key {key!r} (allowed: {', '.join(sorted(top))})")
    head = data.get("scenario", {})
    _check_keys(loc, "scenario", head, {"name", "description", "seed", "tail_s"})
    name = head.get("name", Path(path).stem)
    if not isinstance(name, str) or not name:
        raise loc.error(loc.key_line("scenario", "name"), "name must be a non-empty string")
    description = head.get("description", "")
    if not isinstance(description, str):
        raise loc.error(loc.key_line("scenario", "description"), "description must be a string")
    seed = head.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED):
        raise loc.error(loc.key_line("scenario", "seed"),
                        f"seed must be an integer in 0..{MAX_SEED}, got {seed!r}")

    tail = DEFAULT_TAIL_S
    if "tail_s" in head:
        tail = _number(loc, "scenario", "tail_s", head["tail_s"], minimum=0.0)
        if tail > MAX_TAIL_S:
            raise loc.error(loc.key_line("scenario", "tail_s"), f"tail_s must be at most {MAX_TAIL_S:g} s, "
                                                              f"got {head['tail_s']!r}")

    ini = data.get("initial", {})
    _check_keys(loc, "initial", ini, {"kind", "height_m", "airspeed_mps", "heading_deg"})
    initial = _build(loc, "initial", InitialCondition,
                     kind=_choice(loc, "initial", "kind", ini.get("kind", "ground"), IC_KINDS),
                     **{key: _number(loc, "initial", key, ini[key], minimum=0.0 if key == "height_m" else None,
                                     positive=key == "airspeed_mps")
                        for key in ("height_m", "airspeed_mps", "heading_deg") if key in ini})

    w = data.get("wind", {})
    _check_keys(loc, "wind", w, {"north_mps", "east_mps", "down_mps", "turbulence"})
    wind = _build(loc, "wind", Wind,
                  **{key: _number(loc, "wind", key, w[key]) for key in ("north_mps", "east_mps", "down_mps")
                     if key in w},
                  turbulence=_choice(loc, "wind", "turbulence", w.get("turbulence", "none"), TURBULENCE))

    params_raw = data.get("params", {})
    params: dict[str, float] = {}
    for key, value in params_raw.items():
        if len(key) > 16:
            raise loc.error(loc.key_line("params", key), f"parameter name {key!r} is longer than 16 characters")
        params[key] = _number(loc, "params", key, value)

    raw_steps = data.get("step", [])
    if not isinstance(raw_steps, list) or not raw_steps:
        raise loc.error(0, "a scenario needs at least one [[step]]")
    steps = tuple(_parse_step(loc, i, raw) for i, raw in enumerate(raw_steps))
    return Scenario(name=name, description=description, seed=seed, tail_s=tail, initial=initial, wind=wind,
                    params=params, steps=steps, source=text, path=path)


def builtin_names() -> list[str]:
    """Names of the scenarios shipped in ``sil/scenarios``."""
    folder = resources.files("sil") / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str) -> Scenario:
    """A built-in scenario by name (``hover``) or a TOML file by path."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        try:
            text = path.read_text()
        except OSError as exc:
            raise ConfigError(f"{path}: cannot read scenario: {exc.strerror or exc}") from None
        return parse_scenario(text, str(path))
    folder = resources.files("sil") / "scenarios"
    candidate = folder / f"{name_or_path}.toml"
    if not candidate.is_file():
        raise ConfigError(
            f"no scenario {name_or_path!r}: not a file, and not a built-in "
            f"({', '.join(builtin_names())})"
        )
    return parse_scenario(candidate.read_text(), f"<builtin>/{name_or_path}.toml")
