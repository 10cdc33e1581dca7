"""The plant at a glance: one tile per feeder (latest values, the calibrated band in force,
the torque-inferred plug pressure against its limit, freshness, the worst alarm), from one
set of queries for every feeder, not a round trip per feeder and channel.

The derived figures are the alarm rules' own: each feeder's evaluator (its calibration and
learned band, from ``rule_state``) is handed the latest stored readings and
:meth:`service.alarms.rules.Snapshot.of` computes expected torque, band and inferred plug
pressure exactly as the engine judges them.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Sequence

from sqlalchemy import Connection, select, text
from sqlalchemy.orm import Session, undefer

from core.channels import BY_NAME
from core.clock import from_us
from service.alarms import lifecycle
from service.alarms.engine import base_context, feedstock_context, load_evaluator
from service.alarms.evaluator import Evaluator
from service.alarms.queries import alarm_public
from service.alarms.rules import PRESSURE, PRIORITIES, SPEED, TORQUE, FeederContext, Snapshot
from service.feeders import model_feedstock
from service.readings import StoredPoint
from service.schemas import (
    AlarmCountsPublic,
    ChannelValuePublic,
    FeederTilePublic,
    LimitsPublic,
    OverviewPublic,
)
from service.tables import (
    AlarmRow,
    FeederRow,
    FeedstockAssignmentRow,
    FeedstockRow,
    RuleStateRow,
)

TILE_CHANNELS = (TORQUE, PRESSURE, SPEED)
STALE_RULES = {TORQUE: "dq_stale_screw_torque_nm", PRESSURE: "dq_stale_reactor_pressure_pa"}
"""The channels whose staleness makes a tile stale, by the rule judging it (its limit [s])"""
TORQUE_HIGH, TORQUE_HIGH_HIGH = "seizure_torque_high", "seizure_torque_high_high"
PLUG_PRESSURE = "seizure_plug_pressure"
RANK = {p: i for i, p in enumerate(PRIORITIES)}
"""critical first"""


def latest_values(conn: Connection, feeder_ids: Sequence[int], channels: Iterable[int],
                  at_us: int) -> dict[tuple[int, int], StoredPoint]:
    """The last reading at or before ``at_us`` of every (feeder, channel): one statement, one
    index probe per pair."""
    codes = list(channels)
    if not feeder_ids or not codes:
        return {}
    pairs = " UNION ALL ".join(f"SELECT {f} AS f, {c} AS c" for f in feeder_ids for c in codes)
    rows = conn.execute(text(
        "SELECT r.feeder_id, r.channel, r.ts_us, r.value, r.source FROM readings r JOIN ("
        "SELECT p.f, p.c, (SELECT x.ts_us FROM readings x WHERE x.feeder_id = p.f AND "
        "x.channel = p.c AND x.ts_us <= :t ORDER BY x.ts_us DESC LIMIT 1) AS ts "
        f"FROM ({pairs}) p) m ON r.feeder_id = m.f AND r.channel = m.c AND r.ts_us = m.ts"),
        {"t": at_us})
    return {(r.feeder_id, r.channel): StoredPoint(r.ts_us, r.value, r.source) for r in rows}


def overview(session: Session, now_us: int) -> OverviewPublic:
    """Every feeder's tile at ``now_us`` [µs], in id order."""
    feeders = list(session.scalars(select(FeederRow).order_by(FeederRow.id)))
    ids = [f.id for f in feeders]
    codes = {name: BY_NAME[name].code for name in TILE_CHANNELS}
    latest = latest_values(session.connection(), ids, codes.values(), now_us)
    states = {r.feeder_id: r for r in session.scalars(
        select(RuleStateRow).options(undefer(RuleStateRow.learner)))}
    ctxs = current_contexts(session, feeders, now_us)
    alarms: dict[int, list[AlarmRow]] = defaultdict(list)
    for row in session.scalars(select(AlarmRow).where(
            AlarmRow.state.in_(lifecycle.ANNUNCIATED))):
        alarms[row.feeder_id].append(row)
    tiles = []
    for feeder in feeders:
        points = {name: latest.get((feeder.id, code)) for name, code in codes.items()}
        state = states.get(feeder.id)
        evaluator = load_evaluator(state) if state is not None else Evaluator()
        tiles.append(_tile(feeder, points, evaluator, ctxs[feeder.id], alarms[feeder.id],
                           now_us))
    return OverviewPublic(time=from_us(now_us), feeders=tiles)


def current_contexts(session: Session, feeders: Sequence[FeederRow],
                     now_us: int) -> dict[int, FeederContext]:
    """Each feeder's rule context with the feedstock loaded at ``now_us`` (two queries for
    every feeder together, where :func:`service.alarms.engine.contexts` asks per feeder)."""
    holding: dict[int, FeedstockAssignmentRow] = {}
    for row in session.scalars(select(FeedstockAssignmentRow).where(
            FeedstockAssignmentRow.start_us <= now_us).order_by(
            FeedstockAssignmentRow.start_us, FeedstockAssignmentRow.id)):
        holding[row.feeder_id] = row  # the latest start wins
    stocks = {f.id: f for f in session.scalars(select(FeedstockRow).where(
        FeedstockRow.id.in_({r.feedstock_id for r in holding.values()})))}
    out = {}
    for feeder in feeders:
        base, held = base_context(feeder), holding.get(feeder.id)
        stock = stocks.get(held.feedstock_id) if held is not None else None
        out[feeder.id] = (feedstock_context(base, feeder, held.start_us, model_feedstock(stock))
                          if held is not None and stock is not None else base)
    return out


def _tile(feeder: FeederRow, points: dict[str, StoredPoint | None], evaluator: Evaluator,
          ctx: FeederContext, alarms: list[AlarmRow], now_us: int) -> FeederTilePublic:
    evaluator.last = {name: (p.ts_us, p.value) for name, p in points.items() if p is not None}
    evaluator.snap = None
    snap = Snapshot.of(evaluator, ctx)
    expected, band = snap.expected_nm, snap.band
    limits = limits_of(ctx)
    counts = {p: 0 for p in PRIORITIES}
    for alarm in alarms:
        counts[alarm.priority] = counts.get(alarm.priority, 0) + 1
    worst = min(alarms, key=lambda a: (RANK.get(a.priority, len(RANK)), -a.changed_us),
                default=None)
    return FeederTilePublic(
        feeder_id=feeder.id, name=feeder.name,
        screw_torque_nm=_value(points[TORQUE], now_us),
        reactor_pressure_pa=_value(points[PRESSURE], now_us),
        screw_speed_rad_s=_value(points[SPEED], now_us),
        expected_torque_nm=expected,
        band_low_nm=expected * band.lower if expected is not None and band else None,
        band_high_nm=expected * band.upper if expected is not None and band else None,
        band_mode=band.mode if band else None,
        inferred_plug_pressure_pa=snap.inferred_pa, predicted_plug_pressure_pa=snap.peak_pa,
        plug_pressure_limit_pa=limits.plug_pressure_high_pa,
        torque_high_nm=limits.torque_high_nm, torque_high_high_nm=limits.torque_high_high_nm,
        stale=_stale(points, ctx, now_us),
        active_alarm_counts=AlarmCountsPublic(**counts),
        worst_alarm=alarm_public(worst) if worst is not None else None)


def limits_of(ctx: FeederContext) -> LimitsPublic:
    """Where the feeder's absolute rules alarm: torque high and high-high, plug pressure."""
    plug = ctx.rules.get(PLUG_PRESSURE)
    return LimitsPublic(
        torque_high_nm=ctx.rules[TORQUE_HIGH].limit * ctx.rated_torque_nm,
        torque_high_high_nm=ctx.rules[TORQUE_HIGH_HIGH].limit * ctx.rated_torque_nm,
        plug_pressure_high_pa=(plug.limit * ctx.max_plug_pressure_pa
                               if plug and ctx.max_plug_pressure_pa is not None else None))


def _value(point: StoredPoint | None, now_us: int) -> ChannelValuePublic | None:
    if point is None:
        return None
    return ChannelValuePublic(value=point.value, time=from_us(point.ts_us),
                              age_s=(now_us - point.ts_us) / 1e6)


def _stale(points: dict[str, StoredPoint | None], ctx: FeederContext, now_us: int) -> bool:
    """No reading, or one older than its staleness rule's limit, of torque or pressure."""
    for channel, rule in STALE_RULES.items():
        point, config = points[channel], ctx.rules.get(rule)
        if point is None or (config and (now_us - point.ts_us) / 1e6 > config.limit):
            return True
    return False
