"""Path and query parameters shared by the routers: bounded row ids and time windows."""

from __future__ import annotations

import re
from datetime import UTC, datetime, timedelta
from typing import Annotated

from fastapi import Path, Query

from core.clock import to_us
from core.limits import MAX_ID
from service.errors import FieldProblem, InvalidInputError

PathId = Annotated[int, Path(ge=1, le=MAX_ID, description="Row id")]
QueryId = Annotated[int | None, Query(ge=1, le=MAX_ID)]


def time_window(start: datetime | None, end: datetime | None,
                default_span: timedelta) -> tuple[int, int]:
    """[start, end) in µs: end defaults to now, start to end − ``default_span``."""
    end = end or datetime.now(UTC)
    start = start or end - default_span
    if start >= end:
        raise InvalidInputError([FieldProblem("query.start", "must be before end")])
    return to_us(start), to_us(end)


_DURATION = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*(ms|s|m|h|d)?\s*$")
_UNIT_S = {"ms": 1e-3, "s": 1.0, "m": 60.0, "h": 3600.0, "d": 86400.0, None: 1.0}


def bucket_us(text: str) -> int:
    """A bucket width [µs] from ``10s``, ``5m`` ... (at least 1 µs)."""
    return max(1, round(parse_bucket_s(text) * 1e6))


def parse_bucket_s(text: str) -> float:
    """A bucket width: seconds, or a number with ms, s, m, h or d (``10s``, ``5m``)."""
    match = _DURATION.match(text)
    if not match or float(match.group(1)) <= 0:
        raise InvalidInputError([FieldProblem("query.bucket", f"{text!r} is not a positive "
                                              "duration like 500ms, 10s, 5m, 1h")])
    return float(match.group(1)) * _UNIT_S[match.group(2)]
