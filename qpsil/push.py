"""Push parameters to any MAVLink autopilot, all or nothing, verified; and the
one route from a gains file to PARAM_SET (:func:`push_gains`), which
``qpsil push``, ``qpsil autotune`` and validation all take.

:func:`push` applies a mapping {name: value} all or nothing: every current
value is read first (a name the target does not have aborts before any
write), then each change is written and verified in turn; on the first
failure every parameter already changed (and the failed one, if its state
is uncertain) is set back to its old value, verified too. The frozen
:class:`PushResult` lists each parameter's old, requested and final value
and status, and says whether the target is as it was.

:func:`push_gains` maps a gains file through a profile
(:mod:`tuner.profiles`: qpsil's own names, or the documented conversion
for ArduPilot / PX4), reading the target's values the conversion needs,
adds the file's ``[params]`` and pushes the whole set with :func:`push`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import Enum
from typing import Callable, Mapping, Sequence

from kernel.errors import ParamError
from kernel.gainsfile import GainsFile
from kernel.params import Number, ParamType, check_name, float32, format_value
from sil.wire.params import Encoding
from tuner import profiles
from tuner.profiles import Conversion, Profile

from .paramclient import ParamClient, ParamReading, PushError, WriteOutcome, WriteResult, values_equal


def check_requested(requested: Mapping[str, object]) -> dict[str, float]:
    """Validate a {name: value} request: names of 1..16 characters, finite numbers."""
    if not requested:
        raise PushError("nothing to push: no parameters requested")
    out: dict[str, float] = {}
    for name, value in requested.items():
        try:
            check_name(name)
        except ParamError as exc:
            raise PushError(str(exc)) from None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise PushError(f"{name}: value must be a number, got {value!r}")
        if not math.isfinite(value):
            raise PushError(f"{name}: value {value} is not finite")
        try:
            float32(float(value))
        except OverflowError:  # PARAM_SET carries a float32: this value cannot even be sent
            raise PushError(f"{name}: value {value:g} is outside the float32 range of PARAM_SET") from None
        out[name] = value
    return out


def check_against_autopilot(gains: GainsFile, profile: str | Profile = "qpsil") -> None:
    """For qpsil's own autopilot (the qpsil profile), check every value the
    gains file would set against the autopilot's parameter table (type,
    bounds, float32 range) before anything connects or flies: PushError
    naming the file, the parameter and the bound. Other profiles' targets
    keep their own ranges (they judge the write; :func:`check_requested`
    still refuses what PARAM_SET cannot carry)."""
    prof = profiles.get(profile) if isinstance(profile, str) else profile
    if prof.name != "qpsil":
        return
    from autopilot.config import PARAMS

    specs = {s.name: s for s in PARAMS}
    where = f"{gains.path}: " if gains.path is not None else ""
    conversion = gain_values(gains, prof, {})
    for name, value in conversion.values.items():
        spec = specs.get(name)
        if spec is None:
            raise PushError(f"{where}{name} ({conversion.sources.get(name, '?')}) is not a parameter of "
                            f"qpsil's autopilot")
        try:
            spec.check(value)
        except ParamError as exc:
            raise PushError(f"{where}{conversion.sources.get(name, name)}: {exc} "
                            f"(the autopilot's range is {format_value(spec.min)}..{format_value(spec.max)})"
                            ) from None


class Status(str, Enum):
    """What happened to one parameter in a push."""

    UNCHANGED = "unchanged"  # already at the requested value: not written
    WOULD_SET = "would set"  # dry run
    SET = "set"  # written and verified
    REJECTED = "rejected"  # the target refused; it echoed its value
    FAILED = "failed"  # no verifying echo, or the target stored something else
    NOT_WRITTEN = "not written"  # skipped: an earlier write failed
    ROLLED_BACK = "rolled back"  # was changed, restored and verified
    ROLLBACK_FAILED = "ROLLBACK FAILED"  # could not be restored: check the target


class Outcome(str, Enum):
    APPLIED = "applied"
    NOTHING_TO_DO = "nothing to do"
    DRY_RUN = "dry run"
    ROLLED_BACK = "failed, rolled back"
    ROLLBACK_FAILED = "failed, ROLLBACK INCOMPLETE"


@dataclass(frozen=True)
class ParamChange:
    """One parameter of a push. ``final`` is the last value the target
    confirmed (None if unknown: a write whose effect was never confirmed)."""

    name: str
    type: ParamType
    old: Number
    requested: Number
    final: Number | None
    status: Status
    source: str = ""
    reason: str = ""


@dataclass(frozen=True)
class PushResult:
    target: str
    autopilot: str
    encoding: Encoding
    outcome: Outcome
    changes: tuple[ParamChange, ...]
    message: str

    @property
    def ok(self) -> bool:
        return self.outcome in (Outcome.APPLIED, Outcome.NOTHING_TO_DO, Outcome.DRY_RUN)

    @property
    def target_unchanged(self) -> bool:
        """True when every parameter is confirmed at its old value."""
        return all(
            c.final is not None and values_equal(c.final, c.old, c.type) for c in self.changes
        )


def plan_changes(
    current: Mapping[str, ParamReading],
    requested: Mapping[str, Number],
    sources: Mapping[str, str] | None = None,
) -> tuple[ParamChange, ...]:
    """One :class:`ParamChange` per requested name, status UNCHANGED or
    NOT_WRITTEN (to be written), values typed as the target types them.

    Raises PushError (before anything is written) for a value the target's
    type cannot hold: a non-integral value for an integer parameter, or an
    integer outside its type's range.
    """
    sources = sources or {}
    plan = []
    for name, value in requested.items():
        reading = current[name]
        ptype = reading.type
        if ptype.is_integer:
            if float(value) != int(value):
                raise PushError(
                    f"{name}: {format_value(value)} is not an integer, the target types it {ptype.name}"
                )
            value = int(value)
        else:
            value = float32(float(value))
        status = Status.UNCHANGED if values_equal(reading.value, value, ptype) else Status.NOT_WRITTEN
        plan.append(
            ParamChange(name, ptype, reading.value, value, reading.value, status, sources.get(name, ""))
        )
    return tuple(plan)


# -- the client -------------------------------------------------------------
def push(
    client: ParamClient,
    requested: Mapping[str, Number],
    *,
    dry_run: bool = False,
    sources: Mapping[str, str] | None = None,
    on_plan: Callable[[tuple[ParamChange, ...]], None] | None = None,
) -> PushResult:
    """Set every parameter of ``requested`` on the client's target, or none.

    ``sources`` says where each value came from (shown in the result);
    ``on_plan`` is called with the plan (old and requested values) after
    the reads and before the first write, e.g. to print the change.

    Raises PushError before anything is written when a value is invalid,
    a name is unknown on the target, or its current value cannot be read.
    Afterwards never raises for the target's behaviour: the result tells.
    """
    values = check_requested(requested)
    found, missing = client.read(values)
    if missing:
        cfg = client.config
        raise PushError(
            f"not on the target {client.target.where}: {', '.join(missing)} "
            f"(no PARAM_VALUE after {cfg.retries} request(s) of {cfg.timeout_s:g} s); nothing written"
        )
    plan = list(plan_changes(found, values, sources))
    if on_plan is not None:
        on_plan(tuple(plan))
    base = dict(
        target=client.target.describe(),
        autopilot=client.target.autopilot_name,
        encoding=client.target.encoding,
    )
    todo = [i for i, c in enumerate(plan) if c.status is Status.NOT_WRITTEN]
    if not todo:
        return PushResult(**base, outcome=Outcome.NOTHING_TO_DO, changes=tuple(plan),
                          message="every parameter already has the requested value")
    if dry_run:
        for i in todo:
            plan[i] = _with(plan[i], status=Status.WOULD_SET)
        return PushResult(**base, outcome=Outcome.DRY_RUN, changes=tuple(plan),
                          message=f"{len(todo)} parameter(s) would change; nothing written")

    written: list[int] = []
    failure: tuple[int, WriteResult] | None = None
    for i in todo:
        c = plan[i]
        r = client.write(c.name, c.requested, c.type)
        if r.outcome is WriteOutcome.VERIFIED:
            plan[i] = _with(c, final=r.echoed, status=Status.SET)
            written.append(i)
            continue
        failure = (i, r)
        break
    if failure is None:
        return PushResult(**base, outcome=Outcome.APPLIED, changes=tuple(plan),
                          message=f"{len(written)} parameter(s) set and verified")

    i_fail, r_fail = failure
    c = plan[i_fail]
    status = Status.REJECTED if r_fail.outcome is WriteOutcome.REJECTED else Status.FAILED
    # The failed one needs restoring unless the target confirmed its old value.
    restore = [i_fail] if r_fail.echoed is None or not values_equal(r_fail.echoed, c.old, c.type) else []
    plan[i_fail] = _with(c, final=r_fail.echoed, status=status, reason=r_fail.reason)
    rollback_ok = True
    for i in restore + written[::-1]:
        c = plan[i]
        r = client.write(c.name, c.old, c.type, retries=2 * client.config.retries)
        if r.outcome is WriteOutcome.VERIFIED:
            if i in written:
                plan[i] = _with(c, final=r.echoed, status=Status.ROLLED_BACK)
            else:
                plan[i] = _with(c, final=r.echoed, reason=c.reason + "; old value restored")
        else:
            rollback_ok = False
            plan[i] = _with(c, final=r.echoed, status=Status.ROLLBACK_FAILED,
                            reason=f"restoring {format_value(c.old)} failed: {r.reason}")
    first = plan[i_fail]
    what = f"{first.name} {first.status.value} ({first.reason})"
    if rollback_ok:
        undone = f"{len(written)} parameter(s) rolled back" if written else "nothing else was written"
        return PushResult(**base, outcome=Outcome.ROLLED_BACK, changes=tuple(plan),
                          message=f"{what}; {undone}; target unchanged")
    stuck = [c.name for c in plan if c.status is Status.ROLLBACK_FAILED]
    return PushResult(**base, outcome=Outcome.ROLLBACK_FAILED, changes=tuple(plan),
                      message=f"{what}; ROLLBACK FAILED for {', '.join(stuck)}: check the target")


def _with(c: ParamChange, **changes: object) -> ParamChange:
    return replace(c, **changes)


def select(gains: GainsFile, modes: Sequence[str] | None = None, axes: Sequence[str] | None = None) -> GainsFile:
    """``gains`` with only the entries of ``modes`` and ``axes`` (None: all);
    a mode or axis asked for that the file lacks is a one-line PushError."""
    if modes is None and axes is None:
        return gains
    where = gains.path or "gains"
    have = ", ".join(g.label for g in gains.gains) or "none"
    for what, wanted, present in (("--modes", modes, gains.modes), ("--axes", axes, gains.axes)):
        for x in wanted or ():
            if x not in present:
                raise PushError(f"{what} {','.join(wanted)}: {where} has no {x} gains (it has {have})")  # type: ignore[arg-type]
    kept = tuple(g for g in gains.gains if (modes is None or g.mode in modes) and (axes is None or g.axis in axes))
    if not kept:
        raise PushError(f"--modes/--axes leave nothing of {where} to push (it has {have})")
    return replace(gains, gains=kept)


def gain_values(gains: GainsFile, profile: Profile, context: Mapping[str, float], *,
                clamp: bool = False) -> Conversion:
    """The target's parameter values for ``gains``: the profile's conversion
    of its ``[[gains]]`` (``context``: the target's values the conversion
    reads, as the target will have them), then its ``[params]`` as they are,
    all checked against the profile's documented ranges (RangeError, or
    clamped and noted with ``clamp``). A name both mapped and set in
    ``[params]`` is refused (ProfileError)."""
    conversion = profile.convert(gains.gains, {**context, **gains.params}) if gains.gains else Conversion({}, {})
    values, sources = dict(conversion.values), dict(conversion.sources)
    for name, value in gains.params.items():
        if name in values:
            raise profiles.ProfileError(f"{name} is both mapped from [[gains]] and set in [params]: keep one")
        values[name] = float(value)
        sources[name] = "[params]"
    return profile.limit(Conversion(values, sources, conversion.notes), clamp=clamp)


def push_gains(client: ParamClient, gains: GainsFile, profile: str | Profile = "qpsil", *,
               dry_run: bool = False, modes: Sequence[str] | None = None, axes: Sequence[str] | None = None,
               clamp: bool = False, on_conversion: Callable[[Conversion], None] | None = None,
               on_plan: Callable[[Sequence[ParamChange]], None] | None = None) -> PushResult:
    """Push a gains file to the client's target: the one route from a gains
    file to PARAM_SET.

    ``modes``/``axes`` choose the entries pushed (:func:`select`). The
    profile checks the gains before anything is read (ProfileError: a mode
    or axis it cannot push is named, with the ``--modes``/``--axes`` that
    push the rest),
    the values its conversion needs are read from the target (a name the
    target lacks aborts with nothing written), then :func:`gain_values`
    (a value outside its documented range aborts with nothing written,
    unless ``clamp``) and :func:`push` (all or nothing, each write verified). ``on_conversion``
    sees the converted set (its notes say what the conversion assumed)
    before the plan; ``on_plan`` as for :func:`push`.
    """
    prof = profiles.get(profile) if isinstance(profile, str) else profile
    gains = select(gains, modes, axes)
    prof.check(gains.gains)
    context: dict[str, float] = {}
    names = prof.context_params(gains.gains)
    if names:
        got, missing = client.read(names)
        if missing:
            raise PushError(f"the {prof.name} profile reads {', '.join(missing)}, which the target does not "
                            f"have ({prof.summary}); nothing written")
        context = {n: float(r.value) for n, r in got.items()}
    conversion = gain_values(gains, prof, context, clamp=clamp)
    if on_conversion is not None:
        on_conversion(conversion)
    return push(client, dict(conversion.values), dry_run=dry_run, sources=dict(conversion.sources),
                on_plan=on_plan)
