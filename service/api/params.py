"""Path and query parameters shared by the routers: bounded row ids, time windows, buckets."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Annotated, Any, get_args

from fastapi import Path, Query, Request, params
from fastapi.dependencies.utils import get_flat_params
from pydantic import AwareDatetime

from core.clock import to_us
from core.limits import MAX_ID
from service.errors import FieldProblem, InvalidInputError
from service.history.planner import Alignment
from service.schemas import TIME_MAX, TIME_MIN, TIME_RANGE

PathId = Annotated[int, Path(ge=1, le=MAX_ID, description="Row id")]
QueryId = Annotated[int | None, Query(ge=1, le=MAX_ID)]

MAX_BUCKETS = 100_000
"""Most buckets one downsampled query may ask for (window / bucket width)"""


@dataclass(frozen=True, slots=True)
class _QueryShape:
    names: frozenset[str]
    times: frozenset[str]


_SHAPES: dict[int, _QueryShape] = {}


async def query_checks(request: Request) -> None:
    """Refuse query parameters the route does not take (a misspelt ``strat=`` would otherwise
    be ignored and the answer silently be for another window), and times given as bare
    numbers (which would otherwise be taken for seconds since 1970)."""
    if not request.query_params:
        return
    route = request.scope.get("route")
    shape = _SHAPES.get(id(route))
    if shape is None:
        shape = _SHAPES[id(route)] = _shape(getattr(route, "dependant", None))
    problems = [FieldProblem(f"query.{name}", "unknown parameter; this endpoint takes: "
                             f"{', '.join(sorted(shape.names)) or 'none'}")
                for name in sorted(set(request.query_params) - shape.names)]
    problems += [FieldProblem(f"query.{name}", "must be an ISO 8601 time with its offset, "
                              "such as 2026-12-01T08:00:00Z, not a number")
                 for name in sorted(shape.times) if _is_number(request.query_params.get(name))]
    if problems:
        raise InvalidInputError(problems)


def _shape(dependant: Any) -> _QueryShape:
    fields = ([f for f in get_flat_params(dependant) if isinstance(f.field_info, params.Query)]
              if dependant is not None else [])
    return _QueryShape(frozenset(f.alias for f in fields),
                       frozenset(f.alias for f in fields if _is_time(f.field_info.annotation)))


def _is_time(annotation: Any) -> bool:
    if isinstance(annotation, type):
        return issubclass(annotation, datetime | AwareDatetime)
    return any(_is_time(arg) for arg in get_args(annotation))


def _is_number(text: str | None) -> bool:
    try:
        float(text or "")
    except ValueError:
        return False
    return True


def query_time(moment: datetime | None, name: str) -> datetime | None:
    """``moment`` if it lies in the range the service handles; a 422 naming ``query.<name>``."""
    if moment is not None and not TIME_MIN <= moment < TIME_MAX:
        raise InvalidInputError([FieldProblem(f"query.{name}", f"must lie {TIME_RANGE}")])
    return moment


def time_window(start: datetime | None, end: datetime | None,
                default_span: timedelta) -> tuple[int, int]:
    """[start, end) in µs: end defaults to now, start to end − ``default_span``."""
    end = query_time(end, "end") or datetime.now(UTC)
    start = query_time(start, "start") or end - default_span
    if start >= end:
        raise InvalidInputError([FieldProblem("query.start", "must be before end")])
    return to_us(start), to_us(end)


_DURATION = re.compile(r"^\s*(\d{1,12}(?:\.\d{1,9})?)\s*(ms|s|m|h|d)?\s*$")
_UNIT_S = {"ms": 1e-3, "s": 1.0, "m": 60.0, "h": 3600.0, "d": 86400.0, None: 1.0}
_BUCKET_FORMS = "a positive duration like 500ms, 10s, 5m, 1h"


Align = Annotated[Alignment | None, Query(
    description="Where buckets are anchored (only with `bucket`): `start`, the window's start "
    "(the default); `epoch`, multiples of the bucket since 1970-01-01T00:00Z (whole minutes, "
    "hours, UTC days), the first and last buckets holding only the window's part. "
    "Epoch-anchored buckets of a multiple of 5 s are answered from the rollups alone but for "
    "the window's two edges: the fast way for long windows")]


def bucketing(bucket: str | None, align: str | None, start_us: int, end_us: int,
              max_buckets: int = MAX_BUCKETS, field: str = "query.align") -> tuple[int | None, str]:
    """(bucket width [µs] or None for raw readings, anchoring) of a window [start, end) [µs];
    ``align`` without ``bucket`` is refused, naming ``field`` (it would be silently ignored)."""
    if bucket is None:
        if align is not None:
            raise InvalidInputError([FieldProblem(field, "applies to buckets only: give a "
                                                  "bucket too, or leave it out")])
        return None, "start"
    align = align or "start"
    epoch_start_us = start_us if align == "epoch" else None
    return bucket_us(bucket, end_us - start_us, max_buckets, epoch_start_us), align


EXPORT_MAX_BUCKETS = 10_000_000
"""Most buckets an export may stream (it holds none in memory: the limit only bounds the work)"""


def bucket_us(text: str, window_us: int, max_buckets: int = MAX_BUCKETS,
              epoch_start_us: int | None = None) -> int:
    """A bucket width [µs] from ``10s``, ``5m`` ...: at least 1 ms, at most 366 days, and
    splitting ``window_us`` into at most ``max_buckets`` buckets (for epoch-anchored buckets,
    counted from the grid line at or below the window's start ``epoch_start_us`` [µs])."""
    width_us = round(parse_bucket_s(text) * 1e6)
    if not 1_000 <= width_us <= 366 * 86_400_000_000:
        raise InvalidInputError([FieldProblem("query.bucket", f"{text!r} must lie between "
                                              "1ms and 366d")])
    before_us = epoch_start_us % width_us if epoch_start_us is not None else 0
    if math.ceil((window_us + before_us) / width_us) > max_buckets:
        raise InvalidInputError([FieldProblem("query.bucket", f"{text!r} splits the window "
                                              f"into more than {max_buckets:,} buckets; widen "
                                              "the bucket or shorten the window")])
    return width_us


def parse_bucket_s(text: str) -> float:
    """A bucket width: seconds, or a number with ms, s, m, h or d (``10s``, ``5m``)."""
    match = _DURATION.match(text)
    if not match or float(match.group(1)) <= 0:
        raise InvalidInputError([FieldProblem("query.bucket", f"{text[:40]!r} is not "
                                              f"{_BUCKET_FORMS}")])
    return float(match.group(1)) * _UNIT_S[match.group(2)]
