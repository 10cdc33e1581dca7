"""Each feeder's live state, computed from the database: the latest value of every channel, the
expected torque and its band, the torque-inferred plug pressure, the alarms.

One definition for every integration (metrics, OPC UA, MQTT, Modbus): the derived figures come
from the alarm engine's own :class:`~service.alarms.rules.Snapshot`, so a PLC, a historian and the
alarm rules never disagree about what "expected torque" means.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

from sqlalchemy import Connection, select, text
from sqlalchemy.orm import Session

from core.channels import BY_CODE, CHANNELS
from service.alarms import lifecycle
from service.alarms.engine import contexts, load_evaluator
from service.alarms.evaluator import Evaluator
from service.alarms.rules import FeederContext, Snapshot
from service.tables import AlarmRow, FeederRow, JournalRow, RuleStateRow


@dataclass(frozen=True, slots=True)
class ChannelValue:
    """The newest reading of one channel."""

    value: float
    """In the channel's unit (its name says which)"""
    ts_us: int
    """Reading time [µs since the epoch]"""
    age_s: float
    """How long ago, by the wall clock [s]"""


@dataclass(frozen=True, slots=True)
class AlarmState:
    """One rule's ISA-18.2 state on one feeder."""

    rule: str
    state: str
    active: bool
    priority: str
    changed_us: int

    @property
    def acked(self) -> bool:
        """False only while the operator still has to acknowledge it."""
        return self.state not in (lifecycle.UNACK, lifecycle.RTN_UNACK)

    @property
    def shelved(self) -> bool:
        return self.state == lifecycle.SHELVED


@dataclass(frozen=True, slots=True)
class FeederLive:
    """A feeder at one instant, with every figure the integrations publish."""

    feeder_id: int
    name: str
    at_us: int
    """When this state was computed [µs since the epoch]"""
    channels: dict[str, ChannelValue]
    rated_torque_nm: float
    """Rated screw torque: motor rated torque × gear ratio × efficiency [N·m]"""
    rated_speed_rad_s: float
    """Rated screw speed [rad/s]"""
    max_plug_pressure_pa: float | None
    """Plug pressure limit [Pa]"""
    expected_torque_nm: float | None
    """k × model torque per Pa × reactor pressure [N·m] (None without a calibration)"""
    band_low_nm: float | None
    """Bottom of the calibrated torque band [N·m]"""
    band_high_nm: float | None
    """Top of the calibrated torque band [N·m]"""
    predicted_plug_pressure_pa: float | None
    """Model peak plug pressure at the current reactor pressure [Pa]"""
    inferred_plug_pressure_pa: float | None
    """Torque-inferred plug pressure: model peak × measured / expected torque [Pa]"""
    calibration_k: float | None
    """Calibration factor: measured / model torque [-]"""
    calibration_spread: float | None
    """Calibration spread relative to k [-]"""
    alarms: tuple[AlarmState, ...]

    def value(self, channel: str) -> float | None:
        point = self.channels.get(channel)
        return point.value if point else None

    @property
    def torque_nm(self) -> float | None:
        """Measured screw torque [N·m]"""
        return self.value("screw_torque_nm")

    @property
    def torque_ratio(self) -> float | None:
        """Measured / expected torque [-]"""
        return _ratio(self.torque_nm, self.expected_torque_nm)

    @property
    def load_ratio(self) -> float | None:
        """Measured / rated screw torque [-]"""
        return _ratio(self.torque_nm, self.rated_torque_nm)

    @property
    def seizure_margin(self) -> float | None:
        """Measured torque / top of the band [-]: 1 is the band's edge"""
        return _ratio(self.torque_nm, self.band_high_nm)


def _ratio(a: float | None, b: float | None) -> float | None:
    return a / b if a is not None and b is not None and b > 0 else None


_NEWEST = ("(SELECT x.{column} FROM readings x WHERE x.feeder_id = f.id AND x.channel = c.code"
           " AND x.ts_us <= :at ORDER BY x.ts_us DESC LIMIT 1)")
LATEST_SQL = text(
    f"SELECT f.id AS feeder_id, c.code AS channel, {_NEWEST.format(column='ts_us')} AS ts_us, "
    f"{_NEWEST.format(column='value')} AS value FROM feeders f CROSS JOIN ("
    + " UNION ALL ".join(f"SELECT {c.code} AS code" for c in CHANNELS) + ") c")
"""The newest reading at or before ``:at`` of every (feeder, channel): two index probes each, one
round trip for the whole plant (no LATERAL or DISTINCT ON: SQLite has neither; no join back to
``readings``, which SQLite's planner would scan)"""


def latest_readings(conn: Connection, at_us: int) -> dict[int, dict[str, ChannelValue]]:
    """feeder id → channel name → its newest reading at or before ``at_us``."""
    found: dict[int, dict[str, ChannelValue]] = defaultdict(dict)
    for row in conn.execute(LATEST_SQL, {"at": at_us}):
        if row.ts_us is None:
            continue
        found[row.feeder_id][BY_CODE[row.channel].name] = ChannelValue(
            float(row.value), int(row.ts_us), (at_us - row.ts_us) / 1e6)
    return found


def live_states(session: Session, at_us: int) -> list[FeederLive]:
    """Every feeder's live state at ``at_us`` (the wall clock, for the REST status's agreement)."""
    conn = session.connection()
    latest = latest_readings(conn, at_us)
    alarms: dict[int, list[AlarmState]] = defaultdict(list)
    for row in session.scalars(select(AlarmRow).order_by(AlarmRow.feeder_id, AlarmRow.rule)):
        alarms[row.feeder_id].append(AlarmState(row.rule, row.state, row.active, row.priority,
                                                row.changed_us))
    states = {row.feeder_id: row for row in session.scalars(select(RuleStateRow))}
    return [feeder_live(feeder, contexts(session, feeder, at_us, at_us)[-1][1],
                        cached_evaluator(session, states.get(feeder.id)),
                        latest.get(feeder.id, {}), alarms[feeder.id], at_us)
            for feeder in session.scalars(select(FeederRow).order_by(FeederRow.id))]


_EVALUATORS: dict[tuple[str, int], tuple[int, Evaluator]] = {}
"""(database, feeder id) → (the rule state's ``updated_us``, its evaluator)"""


def cached_evaluator(session: Session, row: RuleStateRow | None) -> Evaluator:
    """The alarm engine's evaluator for a feeder (its calibration, band and latest readings),
    parsed again only when the engine has written the state since."""
    if row is None:
        return Evaluator()
    slot = (session.get_bind().engine.url.render_as_string(), row.feeder_id)
    cached = _EVALUATORS.get(slot)
    if cached is not None and cached[0] == row.updated_us:
        return cached[1]
    evaluator = load_evaluator(row)
    _EVALUATORS[slot] = (row.updated_us, evaluator)
    return evaluator


def feeder_live(feeder: FeederRow, ctx: FeederContext, evaluator: Evaluator,
                channels: dict[str, ChannelValue], alarms: list[AlarmState],
                at_us: int) -> FeederLive:
    """The alarm rules' own derived quantities (:class:`Snapshot`) for the engine's state."""
    snap = Snapshot.of(evaluator, ctx)
    low = high = None
    if snap.expected_nm is not None and snap.band is not None:
        low, high = snap.expected_nm * snap.band.lower, snap.expected_nm * snap.band.upper
    calibration = evaluator.calibration
    return FeederLive(feeder.id, feeder.name, at_us, channels, ctx.rated_torque_nm,
                      ctx.rated_speed_rad_s, ctx.max_plug_pressure_pa, snap.expected_nm, low,
                      high, snap.peak_pa, snap.inferred_pa,
                      calibration.k if calibration else None,
                      calibration.spread if calibration else None, tuple(alarms))


def journal_after(session: Session, after_id: int, limit: int = 500) -> list[JournalRow]:
    """Journal rows recorded after ``after_id``, oldest first (what the publishers tail)."""
    return list(session.scalars(select(JournalRow).where(JournalRow.id > after_id)
                                .order_by(JournalRow.id).limit(limit)))


def last_journal_id(session: Session) -> int:
    """The newest journal row's id (0 when empty): a publisher starts after it."""
    newest = session.scalars(select(JournalRow.id).order_by(JournalRow.id.desc()).limit(1)).first()
    return int(newest or 0)
