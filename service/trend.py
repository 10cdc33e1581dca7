"""A feeder's trend in one call, for a chart ``points`` pixels wide: measured torque (mean,
min, max), reactor pressure and screw speed per bucket, with the calibrated expected torque,
the band in force, the torque-inferred and the predicted plug pressure, the absolute limits and
the alarm journal of the window.

The resolution is the finest stored one that gives at most ``points`` buckets: raw readings
for a short window, else the rollup level (5 s … 1 h, ``service/history``) whose grid the
window's start is floored to, so the planner answers from that level's rows alone. The derived
columns are the alarm rules' own (:meth:`service.alarms.rules.Snapshot.of`), with, at each
bucket, the feedstock, the calibration and the learned band that held then.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass

from sqlalchemy import Connection, select, text
from sqlalchemy.orm import Session

from core.channels import BY_NAME
from core.clock import from_us
from service.alarms.engine import base_context, calibration_of, contexts
from service.alarms.evaluator import Evaluator
from service.alarms.queries import journal_public
from service.alarms.rules import PRESSURE, SPEED, TORQUE, FeederContext, Snapshot
from service.errors import FieldProblem, InvalidInputError
from service.feeders import get_feeder
from service.history.levels import LEVELS, ceil_to, floor_to
from service.overview import limits_of
from service.readings import bucketed, latest_at, raw_points
from service.schemas import TrendPublic
from service.tables import CalibrationRow, JournalRow

MAX_SPAN_US = 30 * 86_400_000_000
"""Longest window a trend covers [µs]"""
MAX_TRANSITIONS = 2000
CHANNELS = (TORQUE, PRESSURE, SPEED)
Values = tuple[float, float, float]
"""(mean, min, max) of a channel in one bucket (a raw reading: its value three times)"""


def choose_bucket(conn: Connection, feeder_id: int, start_us: int, end_us: int,
                  points: int) -> tuple[int, int]:
    """(bucket [µs], 0 = raw; the first bucket's start [µs]): the finest stored resolution
    giving at most ``points`` buckets over [start, end) (raw: at most ``points`` readings of
    each channel; a bounded count, it stops at ``points`` + 1)."""
    counts = ", ".join(
        f"(SELECT COUNT(*) FROM (SELECT 1 FROM readings WHERE feeder_id = :f AND channel = "
        f"{BY_NAME[c].code} AND ts_us >= :s AND ts_us < :e LIMIT :n) x{i})"
        for i, c in enumerate(CHANNELS))
    raw_rows = conn.execute(text(f"SELECT {counts}"), {"f": feeder_id, "s": start_us,
                                                       "e": end_us, "n": points + 1}).one()
    if max(raw_rows) <= points:  # every channel's readings fit: raw
        return 0, start_us
    for level in LEVELS:
        first = floor_to(start_us, level.width_us)
        if math.ceil((end_us - first) / level.width_us) <= points:
            return level.width_us, first
    top = LEVELS[-1].width_us
    width = ceil_to(math.ceil((end_us - start_us) / points), top)
    while math.ceil((end_us - floor_to(start_us, width)) / width) > points:
        width += top
    return width, floor_to(start_us, width)


def _columns(conn: Connection, feeder_id: int, start_us: int, end_us: int,
             bucket_us: int) -> dict[int, dict[str, Values]]:
    """Time [µs] → channel → (mean, min, max): raw readings (``bucket_us`` 0) or buckets."""
    out: dict[int, dict[str, Values]] = {}
    for channel in CHANNELS:
        code = BY_NAME[channel].code
        if bucket_us == 0:
            for p in raw_points(conn, feeder_id, code, start_us, end_us, MAX_SPAN_US):
                out.setdefault(p.ts_us, {})[channel] = (p.value, p.value, p.value)
        else:
            for b in bucketed(conn, feeder_id, code, start_us, end_us, bucket_us):
                out.setdefault(b.start_us, {})[channel] = (b.mean, b.min, b.max)
    return out


@dataclass(frozen=True)
class _Holding:
    """What held from ``since_us`` on: a feedstock's context, a calibration, a learned band."""

    since_us: list[int]
    items: list[object]

    def at(self, ts_us: int) -> object | None:
        i = bisect.bisect_right(self.since_us, ts_us) - 1
        return self.items[i] if i >= 0 else None


def _calibrations(session: Session, feeder_id: int, end_us: int) -> tuple[_Holding, _Holding]:
    """(the calibration's evaluator, the learned band (lower, upper)) holding over time."""
    rows = session.scalars(select(CalibrationRow).where(
        CalibrationRow.feeder_id == feeder_id, CalibrationRow.effective_us < end_us)
        .order_by(CalibrationRow.effective_us, CalibrationRow.id)).all()
    cals = [r for r in rows if r.kind == "calibration"]
    bands = [r for r in rows if r.kind == "band" and r.lower_ratio is not None
             and r.upper_ratio is not None]
    return (_Holding([r.effective_us for r in cals],
                     [Evaluator(calibration=calibration_of(r)) for r in cals]),
            _Holding([r.effective_us for r in bands],
                     [(r.lower_ratio, r.upper_ratio, r.effective_us) for r in bands]))


def trend(session: Session, feeder_id: int, start_us: int, end_us: int,
          points: int) -> TrendPublic:
    """The trend of ``feeder_id`` over [start, end) for a chart ``points`` wide."""
    feeder = get_feeder(session, feeder_id)
    if end_us - start_us > MAX_SPAN_US:
        raise InvalidInputError([FieldProblem("query.start", "the window must not be longer "
                                              "than 30 days")])
    conn = session.connection()
    bucket_us, first_us = choose_bucket(conn, feeder_id, start_us, end_us, points)
    columns = _columns(conn, feeder_id, first_us, end_us, bucket_us)
    times = sorted(columns)
    ctxs = contexts(session, feeder, first_us, end_us)
    holding_ctx = _Holding([t for t, _ in ctxs], [c for _, c in ctxs])
    holding_cal, holding_band = _calibrations(session, feeder_id, end_us)
    before = latest_at(conn, feeder_id, BY_NAME[PRESSURE].code, first_us - 1)
    pressure = before.value if before is not None else None
    data: dict[str, list[float | None]] = {name: [] for name in (
        "screw_torque_nm_mean", "screw_torque_nm_min", "screw_torque_nm_max",
        "reactor_pressure_pa", "screw_speed_rad_s", "expected_torque_nm", "band_low_nm",
        "band_high_nm", "inferred_plug_pressure_pa", "predicted_plug_pressure_pa")}
    for ts in times:
        row = columns[ts]
        torque, speed = row.get(TORQUE), row.get(SPEED)
        if PRESSURE in row:
            pressure = row[PRESSURE][0]
        data["screw_torque_nm_mean"].append(torque[0] if torque else None)
        data["screw_torque_nm_min"].append(torque[1] if torque else None)
        data["screw_torque_nm_max"].append(torque[2] if torque else None)
        data["reactor_pressure_pa"].append(row[PRESSURE][0] if PRESSURE in row else None)
        data["screw_speed_rad_s"].append(speed[0] if speed else None)
        ctx = holding_ctx.at(ts) or ctxs[0][1]
        assert isinstance(ctx, FeederContext)
        derived = _derived(ctx, holding_cal.at(ts), holding_band.at(ts), ts,
                           torque[0] if torque else None, pressure)
        for name, value in zip(("expected_torque_nm", "band_low_nm", "band_high_nm",
                                "inferred_plug_pressure_pa", "predicted_plug_pressure_pa"),
                               derived, strict=True):
            data[name].append(value)
    return TrendPublic.model_validate({
        "feeder_id": feeder_id, "start": from_us(first_us), "end": from_us(end_us),
        "bucket_s": bucket_us / 1e6, "time_s": [t / 1e6 for t in times], **data,
        "limits": limits_of(base_context(feeder)),
        "transitions": _transitions(session, feeder_id, first_us, end_us)})


def _derived(ctx: FeederContext, evaluator: object | None, band: object | None, ts_us: int,
             torque_nm: float | None, pressure_pa: float | None) -> Sequence[float | None]:
    """(expected, band low, band high, inferred plug pressure, predicted plug pressure) at one
    bucket, as the rules compute them from its torque and the reactor pressure then."""
    if not isinstance(evaluator, Evaluator):
        evaluator = Evaluator()
    evaluator.last = {}
    if torque_nm is not None:
        evaluator.last[TORQUE] = (ts_us, torque_nm)
    if pressure_pa is not None:
        evaluator.last[PRESSURE] = (ts_us, pressure_pa)
    snap = Snapshot.of(evaluator, ctx)
    expected, limits = snap.expected_nm, snap.band
    lower_upper: tuple[float, float] | None = (limits.lower, limits.upper) if limits else None
    calibration = evaluator.calibration
    if isinstance(band, tuple) and calibration is not None and band[2] >= \
            calibration.effective_us:
        lower_upper = (band[0], band[1])  # the learned band that held then
    if expected is None or lower_upper is None:
        return expected, None, None, snap.inferred_pa, snap.peak_pa
    return (expected, expected * lower_upper[0], expected * lower_upper[1], snap.inferred_pa,
            snap.peak_pa)


def _transitions(session: Session, feeder_id: int, start_us: int,
                 end_us: int) -> list[dict[str, object]]:
    rows = session.scalars(select(JournalRow).where(
        JournalRow.feeder_id == feeder_id, JournalRow.event_us >= start_us,
        JournalRow.event_us < end_us).order_by(JournalRow.id.desc()).limit(MAX_TRANSITIONS))
    return [journal_public(j).model_dump() for j in reversed(rows.all())]
