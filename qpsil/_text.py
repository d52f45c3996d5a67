"""Small text helpers the commands and the report share."""

from __future__ import annotations

import math
from typing import Any, Iterable


def split_list(values: str | Iterable[str] | None) -> tuple[str, ...]:
    """A comma-separated option (or a repeated one: several such strings)
    as its items, blanks dropped; ``()`` when nothing was given."""
    if values is None:
        return ()
    if isinstance(values, str):
        values = (values,)
    return tuple(x.strip() for v in values for x in v.split(",") if x.strip())


def number(x: Any, spec: str, *, none: str = "-", nan: str = "-", inf: str = "never") -> str:
    """``x`` formatted with ``spec``; a missing value prints ``none``, NaN
    ``nan``, an infinite value ``inf`` (a time the response never reached);
    anything not a number as ``str(x)``."""
    if x is None:
        return none
    if isinstance(x, float) and math.isnan(x):
        return nan
    if isinstance(x, float) and math.isinf(x):
        return inf
    return format(x, spec) if isinstance(x, (int, float)) else str(x)


__all__ = ["split_list", "number"]
