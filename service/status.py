"""A feeder's status: the latest value and age of every channel, its adapters' counters, the
current prediction and the alarm band in force, in one call (the control room polls it)."""

from __future__ import annotations

from sqlalchemy.orm import Session

from adapters import Adapter
from core.channels import BY_CODE, SOURCES
from core.clock import from_us, now_us
from service.alarms.bands import current_band
from service.errors import MissingInputError
from service.feeders import get_feeder
from service.predictions import predict
from service.readings import latest_per_channel
from service.schemas import (
    AdapterStatus,
    BandPublic,
    ChannelStatus,
    FeederStatusPublic,
    PredictionPublic,
)


def feeder_status(session: Session, feeder_id: int,
                  adapters: list[Adapter]) -> FeederStatusPublic:
    """The status of ``feeder_id`` now; ``adapters`` are the ones this process runs for it."""
    feeder = get_feeder(session, feeder_id)
    now = now_us()
    latest = latest_per_channel(session.connection(), feeder_id, now)
    channels = {BY_CODE[c].name: ChannelStatus(value=p.value, time=from_us(p.ts_us),
                                               age_s=(now - p.ts_us) / 1e6,
                                               source=SOURCES[p.source])
                for c, p in latest.items()}
    prediction: PredictionPublic | None = None
    reason = None
    try:
        prediction = predict(session, feeder_id, now, latest).public()
    except MissingInputError as error:
        reason = str(error)
    band: BandPublic | None = None
    band_reason = None
    try:
        band = current_band(session, feeder_id)
    except MissingInputError as error:
        band_reason = str(error)
    return FeederStatusPublic(
        feeder_id=feeder_id, name=feeder.name, time=from_us(now), channels=channels,
        adapters=[AdapterStatus(name=a.name, counters=dict(a.counters)) for a in adapters],
        prediction=prediction, prediction_unavailable=reason, band=band,
        band_unavailable=band_reason)
