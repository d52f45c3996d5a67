"""Backing a tuned ArduPilot set off toward the vehicle's own gains, in
flight, where the model's set did not fly better than stock: the validate
stage of ``qpsil autotune --autopilot ardupilot`` (:mod:`qpsil.aptuning`).

Why: the identified rate models hold what the collection's sweeps and
doublets excited, and a 0.2 rad step in cruise excites more. In FBWA at a
fixed throttle the climb it starts costs airspeed (18.4 -> 15.6 m/s over
3 s in the shared SITL's flights) and the flight path catches up with the
attitude (the angle of attack back from 0.068 to 0.05 rad by 1.5 s): the
pitch attitude rises above the model's from 0.8 s and sags after 2 s.
The model predicted no overshoot for the tuned set and it flew 2.6-9.1 %
(ARX, MIMO q/alpha/airspeed and angle-of-attack models were tried, none
holds that slow mode on the held-out flight). A flight decides where the
model cannot.

How: the parameters are grouped as ArduPilot flies them (:func:`groups`):
per axis the hover loop (``Q_A_*``, judged on the hover step) and the
fixed-wing loop (``RLL*``/``PTCH*``, one set flown in the held transition
and in cruise, judged on both steps). A group any of whose steps did not
fly *better* (:func:`qpsil.aptuning.verdict`) is moved along the line from
the vehicle's values to the tuned ones, ``x = stock + lam (tuned -
stock)``, and ``lam`` found by bisection in flight: :data:`PROBES` probe
flights (``lam`` 0.5, then 0.75 or 0.25, ...), each flying every group
still searching at that group's ``lam``, the other parameters at the tuned
set. A probe passes when each of its group's steps is better
than the stock flight's with a margin for the flights' scatter
(:func:`passes`: overshoot within half the verdict's allowance, 2 %
settling :data:`SETTLE_MARGIN` under stock's). The group keeps the largest
``lam`` that passed, or the vehicle's own values (``lam`` 0) when none did.
Each probe flies the whole validation flight (a step flown after other
tests does not start where it starts alone). The set that results is then
flown once more, a flight of its own, and that is the validation's tuned
flight: not the probe that picked it, whose pass is partly the flight's
luck (the same cruise pitch set, 0.875 of the way, flew 0.00 % and 0.94 %
overshoot in two flights of the same scenario). A group that this
confirming flight does not show better steps down to the next ``lam`` that
passed a probe (or to stock) and is confirmed again, up to
:data:`CONFIRMATIONS` flights (:func:`confirm`); the last one is what the
report shows. A group at ``lam`` 0 is left out of the set: the vehicle keeps
its own values (pushing the refined set over a vehicle that holds the
model's set leaves the model's there).

Both fixed-wing and hover loops of an axis fly the held transition (its
mixer runs the hover rate gains), so with both backing off a transition
step judges the pair; the confirming flight judges the result as flown.

The search is pure (:func:`search`, a flight function given); the flights
are :func:`qpsil.apflights.fly` with the probe's set written as a gains
file and pushed through the one route (:func:`qpsil.push.push_gains`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

from tuner import apcopter, apfixedwing, aptune
from tuner.paramranges import ARDUPILOT_RANGES

#: Probe flights per search: lam to 1/8 of the way from stock to tuned.
PROBES = 3
#: Flights of the refined set at most (each stepping the groups it did not show better down).
CONFIRMATIONS = 2
#: A probe's 2 % settling must be this fraction under the stock flight's (where that settles).
SETTLE_MARGIN = 0.02
#: A probe's overshoot may exceed the stock flight's by this many points (half the verdict's allowance).
OVERSHOOT_PP = 0.25


@dataclass(frozen=True)
class Group:
    """Parameters ArduPilot flies together: ``loop`` "quad" (the hover loop)
    or "fw" (the fixed-wing loop), on ``axis``; ``steps`` the (mode, axis)
    steps that judge them; ``params`` their ArduPilot names."""

    loop: str
    axis: str
    steps: tuple[tuple[str, str], ...]
    params: tuple[str, ...]

    @property
    def key(self) -> str:
        return f"{self.loop}/{self.axis}"

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(f"{m}/{a}" for m, a in self.steps)


def groups(steps: Sequence[tuple[str, str]], tuned: Mapping[str, float]) -> list[Group]:
    """The groups of the flown ``steps`` (module doc) whose parameters the tuned set holds."""
    out = []
    for axis in dict.fromkeys(a for _, a in steps):
        for loop, modes, keys, names in (("quad", ("quad",), aptune.QUAD_KEYS, apcopter.param_names(axis)),
                                         ("fw", ("transition", "fw"), aptune.FW_KEYS, apfixedwing.param_names(axis))):
            judged = tuple((m, a) for m, a in steps if a == axis and m in modes)
            params = tuple(names[k] for k in keys if names[k] in tuned)
            if judged and params:
                out.append(Group(loop, axis, judged, params))
    return out


def failing(found: Sequence[Group], axes: Sequence[Mapping[str, Any]]) -> list[Group]:
    """The groups any of whose steps the validation's ``axes`` rows (mode,
    axis, better) judged not better."""
    better = {f"{a['mode']}/{a['axis']}": bool(a["better"]) for a in axes}
    return [g for g in found if not all(better.get(label, True) for label in g.labels)]


def passes(stock: Mapping[str, float], flown: Mapping[str, float]) -> bool:
    """A probe's step against the stock flight's: the validation's verdict
    (:func:`qpsil.aptuning.verdict`) with this module's margins, 2 % settling
    :data:`SETTLE_MARGIN` under stock's and overshoot within
    :data:`OVERSHOOT_PP`; a metric read back as None (never) is infinite."""
    from .aptuning import verdict

    def inf(m: Mapping[str, float]) -> dict[str, float]:
        return {k: math.inf if m.get(k) is None else float(m[k]) for k in ("itae", "settling_time", "overshoot_pct")}

    return verdict(inf(stock), inf(flown), overshoot_pp=OVERSHOOT_PP, settle_margin=SETTLE_MARGIN)


#: Parameters where 0 means "no limit": a stock 0 is not the low end of a line to the tuned value.
UNLIMITED_AT_ZERO = ("Q_A_ACCEL_R_MAX", "Q_A_ACCEL_P_MAX")


def blend(stock: Mapping[str, float], tuned: Mapping[str, float], names: Sequence[str], lam: float
          ) -> dict[str, float]:
    """``tuned`` with ``names`` moved to ``stock + lam (tuned - stock)``,
    within their documented ranges (ArduPlane's own pitch rate P, 0.04, is
    under its documented 0.08), as the vehicle stores them; at ``lam`` 0
    the names are left out: the vehicle keeps its own values. A limit whose
    stock value is 0 (none, :data:`UNLIMITED_AT_ZERO`) takes the tuned one."""
    out = dict(tuned)
    for n in names:
        if lam <= 0.0:
            out.pop(n, None)
            continue
        s = float(stock[n])
        if n in UNLIMITED_AT_ZERO and s == 0.0:
            continue
        v = s + lam * (float(tuned[n]) - s)
        r = ARDUPILOT_RANGES.get(n)
        if r is not None and not (r.zero_off and v < r.lo):
            v = r.clamp(v)
        out[n] = aptune.stored_value(n, v)
    return out


FlyFn = Callable[[str, Mapping[str, float], Sequence[tuple[str, str]]], Mapping[str, Mapping[str, float]]]


def search(moving: Sequence[Group], stock: Mapping[str, float], tuned: Mapping[str, float],
           stock_steps: Mapping[str, Mapping[str, float]], fly: FlyFn, *, probes: int = PROBES
           ) -> tuple[dict[str, float], dict[str, Any]]:
    """Bisect each of the ``moving`` groups' ``lam`` in flight (module doc).

    ``stock``: the vehicle's values of every parameter the groups move;
    ``tuned``: the tuned set; ``stock_steps``: the stock flight's metrics
    per step label ("fw/pitch"); ``fly(name, values, steps)``: flies the
    probe set ``values`` (at least the ``steps``, the groups' own; the
    pipeline flies the whole validation flight) and returns each step's
    metrics by label. Returns the set to fly and the record of every probe."""
    lo = {g.key: 0.0 for g in moving}
    hi = {g.key: 1.0 for g in moving}
    record: dict[str, Any] = {"probes": [], "groups": {}}
    for i in range(probes):
        lam = {g.key: 0.5 * (lo[g.key] + hi[g.key]) for g in moving}
        steps = [s for g in moving for s in g.steps]
        name = f"probe-{i + 1}"
        flown = fly(name, refined(moving, stock, tuned, lam), steps)
        entry: dict[str, Any] = {"name": name, "lam": dict(lam), "steps": {}, "passed": {}}
        for g in moving:
            ok = True
            for label in g.labels:
                m = flown.get(label)
                good = m is not None and passes(stock_steps[label], m)
                entry["steps"][label] = {"metrics": dict(m) if m is not None else None, "passes": good}
                ok = ok and good
            entry["passed"][g.key] = ok
            if ok:
                lo[g.key] = lam[g.key]
            else:
                hi[g.key] = lam[g.key]
        record["probes"].append(entry)
    final = refined(moving, stock, tuned, lo)
    for g in moving:
        record["groups"][g.key] = {"lam": lo[g.key], "steps": list(g.labels), "params": list(g.params),
                                   "model": {n: float(tuned[n]) for n in g.params},
                                   "stock": {n: float(stock[n]) for n in g.params},
                                   "flown": {n: final.get(n, float(stock[n])) for n in g.params}}
    return final, record


def lower(record: Mapping[str, Any], key: str, lam: float) -> float:
    """The next ``lam`` under ``lam`` at which group ``key`` passed a probe, or 0 (stock)."""
    passed = [float(p["lam"][key]) for p in record["probes"] if p["passed"].get(key) and p["lam"][key] < lam]
    return max(passed, default=0.0)


def refined(moving: Sequence[Group], stock: Mapping[str, float], tuned: Mapping[str, float],
            lams: Mapping[str, float]) -> dict[str, float]:
    """``tuned`` with each group at its ``lam`` (:func:`blend`)."""
    out = dict(tuned)
    for g in moving:
        out = blend(stock, out, g.params, lams[g.key])
    return out


ConfirmFn = Callable[[int, Mapping[str, float]], Sequence[Mapping[str, Any]]]


def confirm(moving: Sequence[Group], stock: Mapping[str, float], tuned: Mapping[str, float],
            record: dict[str, Any], fly: ConfirmFn, *, flights: int = CONFIRMATIONS) -> dict[str, float]:
    """Fly the set :func:`search` found in flights of its own (module doc):
    ``fly(attempt, values)`` flies ``values`` (empty: the vehicle's own
    gains) and returns the validation's rows (mode, axis, better); a group
    a flight does not show better steps down (:func:`lower`) and flies
    again, up to ``flights``. Adds ``confirmations`` to ``record``, updates
    each group's kept ``lam`` and values; returns the set the last flight flew."""
    lams = {g.key: float(record["groups"][g.key]["lam"]) for g in moving}
    record["confirmations"] = []
    final: dict[str, float] = {}
    for attempt in range(flights):
        final = refined(moving, stock, tuned, lams)
        short = failing(moving, fly(attempt, final))
        record["confirmations"].append({"lam": dict(lams), "better": {g.key: g not in short for g in moving}})
        stepped = {g.key: lower(record, g.key, lams[g.key]) for g in short if lams[g.key] > 0.0}
        if not stepped or attempt == flights - 1:
            break
        lams.update(stepped)
    for g in moving:
        record["groups"][g.key].update(lam=lams[g.key], flown={n: final.get(n, float(stock[n])) for n in g.params})
    return final


__all__ = ["Group", "groups", "failing", "passes", "lower", "refined", "confirm", "blend", "search", "PROBES",
           "CONFIRMATIONS", "OVERSHOOT_PP", "SETTLE_MARGIN"]
