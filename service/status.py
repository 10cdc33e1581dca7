"""A feeder's status: the latest value and age of every channel, its adapters' counters, the
current prediction and the alarm band in force, in one call (the control room polls it).

It is read in two halves: :func:`status_inputs`, what the database holds at a time (which
:class:`service.feeder_reads.FeederReads` may keep), and :func:`render_status`, the answer at
a time from those and the adapters' live counters."""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from adapters import Adapter
from core.channels import BY_CODE, SOURCES
from core.clock import from_us, now_us
from service.alarms.bands import current_band
from service.errors import MissingInputError
from service.feeders import get_feeder
from service.predictions import predict
from service.readings import StoredPoint, latest_per_channel, next_after
from service.schemas import (
    AdapterStatus,
    BandPublic,
    ChannelStatus,
    FeederStatusPublic,
    PredictionPublic,
)
from service.tables import FeedstockAssignmentRow

NEVER_US = 2**63 - 1


@dataclass(frozen=True, slots=True)
class StatusInputs:
    """What the database says of a feeder's status at ``at_us``."""

    feeder_id: int
    name: str
    at_us: int
    latest: dict[int, StoredPoint]
    """The latest reading per channel code at ``at_us``"""
    prediction: PredictionPublic | None
    prediction_unavailable: str | None
    band: BandPublic | None
    band_unavailable: str | None


def status_inputs(session: Session, feeder_id: int, at_us: int) -> StatusInputs:
    """The database half of the status of ``feeder_id`` at ``at_us``."""
    feeder = get_feeder(session, feeder_id)
    latest = latest_per_channel(session.connection(), feeder_id, at_us)
    prediction: PredictionPublic | None = None
    reason = None
    try:
        prediction = predict(session, feeder_id, at_us, latest).public()
    except MissingInputError as error:
        reason = str(error)
    band: BandPublic | None = None
    band_reason = None
    try:
        band = current_band(session, feeder_id)
    except MissingInputError as error:
        band_reason = str(error)
    return StatusInputs(feeder_id, feeder.name, at_us, latest, prediction, reason, band,
                        band_reason)


def render_status(inputs: StatusInputs, adapters: list[Adapter],
                  now: int) -> FeederStatusPublic:
    """The status at ``now`` from ``inputs`` (read at ``now`` or still holding then)."""
    channels = {BY_CODE[c].name: ChannelStatus(value=p.value, time=from_us(p.ts_us),
                                               age_s=(now - p.ts_us) / 1e6,
                                               source=SOURCES[p.source])
                for c, p in inputs.latest.items()}
    prediction = inputs.prediction
    if prediction is not None and inputs.at_us != now:
        prediction = prediction.model_copy(update={"at": from_us(now)})
    return FeederStatusPublic(
        feeder_id=inputs.feeder_id, name=inputs.name, time=from_us(now), channels=channels,
        adapters=[AdapterStatus(name=a.name, counters=dict(a.counters)) for a in adapters],
        prediction=prediction, prediction_unavailable=inputs.prediction_unavailable,
        band=inputs.band, band_unavailable=inputs.band_unavailable)


def feeder_status(session: Session, feeder_id: int, adapters: list[Adapter],
                  at_us: int | None = None) -> FeederStatusPublic:
    """The status of ``feeder_id`` now (or at ``at_us``); ``adapters`` are the ones this
    process runs for it."""
    now = now_us() if at_us is None else at_us
    return render_status(status_inputs(session, feeder_id, now), adapters, now)


def holds_until(session: Session, feeder_id: int, at_us: int) -> int:
    """When what the database says of ``feeder_id`` at ``at_us`` stops holding without a new
    commit: the first reading stored ahead of ``at_us``, or the start of a feedstock
    assignment after it [µs]; :data:`NEVER_US` if neither."""
    reading = next_after(session.connection(), feeder_id, at_us)
    start = session.scalars(select(FeedstockAssignmentRow.start_us).where(
        FeedstockAssignmentRow.feeder_id == feeder_id, FeedstockAssignmentRow.start_us > at_us)
        .order_by(FeedstockAssignmentRow.start_us).limit(1)).first()
    return min(reading if reading is not None else NEVER_US,
               start if start is not None else NEVER_US)
