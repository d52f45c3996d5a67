"""Repeated tests, averaged: the flight-test way to see a response through
turbulence.

A doublet flown N times at one test point answers the same way each time
while the gusts do not (a few correlation times L/V apart, they are
independent): the average of the N records, aligned at their start, keeps
the response and divides the gust's variance by about N. What the closed
loop and the model do is linear in the records (the trim removed, the same
gains), so a model that simulates the average well simulates the response,
not one gust. Every signal of the segment is averaged alike (outputs, plant
inputs, setpoints, injection, airspeed, the integrators' residue).

Pure: segments in, segments out.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from .dataset import Segment
from .errors import DataError


def group_repeats(segments: Sequence[Segment]) -> list[tuple[Segment, ...]]:
    """The segments grouped by log, mode, axis, signal, injection point,
    amplitude and length: the repeats of one test, in time order."""
    groups: dict[tuple, list[Segment]] = {}
    for s in segments:
        key = (s.log, s.mode, s.axis, s.signal, s.injection_point, round(s.amplitude, 6),
               round(s.end_s - s.start_s, 3), s.pre_samples)
        groups.setdefault(key, []).append(s)
    return [tuple(g) for g in groups.values()]


def average(segments: Sequence[Segment]) -> Segment:
    """One segment, the average of ``segments`` (repeats of one test:
    :func:`group_repeats`), on the length of the shortest; labelled by the
    first with the count."""
    if not segments:
        raise DataError("averaging repeats: no segments")
    s0 = segments[0]
    if len(segments) == 1:
        return s0
    keys = {(s.mode, s.axis, s.signal, s.injection_point, s.pre_samples) for s in segments}
    if len(keys) != 1:
        raise DataError(f"averaging repeats: {s0.label} and the others are not one test repeated")
    n = min(s.n for s in segments)

    def mean(name: str) -> np.ndarray:
        a = np.mean([getattr(s, name)[:n] for s in segments], axis=0)
        a.setflags(write=False)
        return a

    integrator = np.mean([s.integrator for s in segments], axis=0)
    t = s0.t[:n]
    return dataclasses.replace(
        s0, t=t, y=mean("y"), u=mean("u"), setpoint=mean("setpoint"), injection=mean("injection"),
        airspeed=mean("airspeed"), integrator=integrator,
        gains_constant=all(s.gains_constant for s in segments) and all(
            np.array_equal(s.gains, s0.gains) for s in segments),
        end_s=s0.start_s + (n - s0.pre_samples) * s0.dt,
        signal=f"{s0.signal} x{len(segments)} averaged")


def averaged(segments: Sequence[Segment], min_repeats: int = 2) -> list[Segment]:
    """The average of every group of at least ``min_repeats`` repeats."""
    return [average(g) for g in group_repeats(segments) if len(g) >= min_repeats]


__all__ = ["group_repeats", "average", "averaged"]
