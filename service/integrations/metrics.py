"""Prometheus metrics: the plant's state computed from the database at scrape time, and the
process's own counters (ingest, adapters, the model cache) beside it.

Why two sources. Everything that is *state* (latest values, bands, alarms, the outbox) lives in
the database that every ``plugwatch serve`` process shares, so it is computed there at scrape
time: any worker answers the same, and nothing is kept in memory that a restart would lose.
What is an *event count* of one process (batches it ingested, their latency, its adapters'
frames, its model evaluations) lives only in that process; with several workers behind one
address those counters use prometheus_client's multiprocess mode (``PROMETHEUS_MULTIPROC_DIR``,
one file per process, summed at scrape), otherwise a plain in-process registry.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING, Any

from prometheus_client import CollectorRegistry, Counter, Histogram, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.multiprocess import MultiProcessCollector
from prometheus_client.registry import Collector
from sqlalchemy import func, select
from sqlalchemy.exc import DBAPIError

from core.clock import now_us
from service.alarms import lifecycle
from service.errors import InvalidInputError
from service.ingest import IngestPipeline, IngestResult, RawReading, _feeder_ids
from service.integrations.live import FeederLive, live_states
from service.predictions import unit_result
from service.read_cache import batch_for
from service.tables import DeliveryAttemptRow, OutboxRow

if TYPE_CHECKING:  # the runtime imports this module to build its pipeline
    from service.runtime import Runtime

PROCESS = CollectorRegistry(auto_describe=True)
"""This process's event counters (files in PROMETHEUS_MULTIPROC_DIR in multiprocess mode)"""

_received = Counter("plugwatch_ingest_readings_received", "Readings offered to the pipeline",
                    registry=PROCESS)
_stored = Counter("plugwatch_ingest_readings_stored", "Readings stored (new rows)",
                  registry=PROCESS)
_duplicates = Counter("plugwatch_ingest_readings_duplicate", "Readings already stored (same "
                      "feeder, channel and time): a no-op", registry=PROCESS)
_rejected = Counter("plugwatch_ingest_readings_rejected", "Readings in batches refused as "
                    "invalid (HTTP 422)", registry=PROCESS)
_conflicts = Counter("plugwatch_ingest_readings_conflict", "Readings re-sent with another value "
                     "than the one stored (not stored: the stored value stands)",
                     registry=PROCESS)
_failed = Counter("plugwatch_ingest_readings_failed", "Readings in batches the database "
                  "refused (lock or serialisation conflict, unavailable); the sender retries",
                  registry=PROCESS)
_batches = Counter("plugwatch_ingest_batches", "Batches by result", ["result"],
                   registry=PROCESS)
for _result in ("stored", "rejected", "failed"):
    _batches.labels(_result)
_latency = Histogram("plugwatch_ingest_batch_duration_seconds", "Time to validate, store and "
                     "evaluate one batch [s]", registry=PROCESS,
                     buckets=(0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5))
_adapter_frames = Counter("plugwatch_adapter_frames", "Frames or messages an adapter received",
                          ["adapter", "feeder_id"], registry=PROCESS)
_adapter_readings = Counter("plugwatch_adapter_readings", "Readings an adapter decoded",
                            ["adapter", "feeder_id"], registry=PROCESS)
_adapter_bad = Counter("plugwatch_adapter_bad_frames", "Frames or payloads an adapter could not "
                       "use, by kind", ["adapter", "feeder_id", "kind"], registry=PROCESS)
_adapter_reconnects = Counter("plugwatch_adapter_reconnects", "Transport reconnects",
                              ["adapter", "feeder_id"], registry=PROCESS)
_model_evaluations = Counter("plugwatch_model_evaluations", "Model evaluations (cache misses of "
                             "the per-pascal result)", registry=PROCESS)
_model_cache_hits = Counter("plugwatch_model_cache_hits", "Per-pascal model results served "
                            "from the cache", registry=PROCESS)

BAD_KINDS = ("error_frames", "unknown_id", "unmapped_id", "invalid_channel", "invalid_value",
             "invalid_time", "log_read_errors", "bad_payload", "unknown_topic",
             "unknown_metric", "unknown_alias", "sequence_gap")
"""Adapter counter keys that count something unusable (``plugwatch_adapter_bad_frames_total``)"""


class MeteredPipeline(IngestPipeline):
    """The ingest pipeline, counted at its boundary: a few counter updates per batch, none per
    reading."""

    def ingest(self, items: Sequence[RawReading], field: str = "readings") -> IngestResult:
        start = time.perf_counter()
        try:
            with batch_for(batch_feeders(items)):
                result = super().ingest(items, field)
        except InvalidInputError:
            _count_failed("rejected", _rejected, len(items))
            raise
        except DBAPIError:
            _count_failed("failed", _failed, len(items))
            raise
        finally:
            _latency.observe(time.perf_counter() - start)
        _received.inc(result.received)
        _stored.inc(result.stored)
        _duplicates.inc(result.duplicates)
        _conflicts.inc(len(result.conflicts))
        _batches.labels("stored").inc()
        return result


def batch_feeders(items: Sequence[RawReading]) -> set[int] | None:
    """The feeders a batch names, or None if one is not a plain id (validation refuses it)."""
    try:
        found = _feeder_ids(items)
    except (AttributeError, KeyError, TypeError):
        return None
    return found if all(type(f) is int for f in found) else None


def _count_failed(result: str, counter: Counter, n: int) -> None:
    _received.inc(n)
    counter.inc(n)
    _batches.labels(result).inc()


class CounterSync:
    """Copies counters kept outside prometheus_client (the adapters' ``Counter``s, the model
    cache's statistics) into :data:`PROCESS` as increments, so multiprocess mode sums them too.
    Called at every scrape and, by ``plugwatch serve``, every second."""

    def __init__(self) -> None:
        self._seen: dict[tuple[Any, ...], float] = {}
        self._lock = threading.Lock()

    def sync(self, runtime: Runtime) -> None:
        with self._lock:
            for feeder_id, adapters in list(runtime.adapters.items()):
                for adapter in adapters:
                    self._adapter(id(adapter), adapter.name, str(feeder_id),
                                  dict(adapter.counters))
            info = unit_result.cache_info()
            self._add(("model", "misses"), info.misses, _model_evaluations)
            self._add(("model", "hits"), info.hits, _model_cache_hits)

    def _adapter(self, instance: int, name: str, feeder_id: str, counters: dict[str, int]) -> None:
        labels = (name, feeder_id)
        self._add((instance, "frames"), counters.get("frames", 0), _adapter_frames.labels(*labels))
        self._add((instance, "received"), counters.get("received", 0),
                  _adapter_readings.labels(*labels))
        self._add((instance, "reconnects"), counters.get("reconnects", 0),
                  _adapter_reconnects.labels(*labels))
        for kind, n in counters.items():
            if kind.split(":", 1)[0] in BAD_KINDS:
                self._add((instance, kind), n, _adapter_bad.labels(*labels, kind))

    def _add(self, key: tuple[Any, ...], total: float, counter: Any) -> None:
        """Add what ``total`` grew by since the last copy (keys: one per adapter instance, so a
        restarted adapter's fresh counters are counted from zero)."""
        delta = total - self._seen.get(key, 0)
        if delta > 0:
            counter.inc(delta)
        self._seen[key] = total


SYNC = CounterSync()

CHANNEL_METRICS: dict[str, tuple[str, float, str]] = {
    "screw_torque_nm": ("plugwatch_screw_torque_newton_meters", 1.0, "Measured screw torque"),
    "motor_torque_pct": ("plugwatch_motor_torque_ratio", 0.01, "Motor torque / rated"),
    "reactor_pressure_pa": ("plugwatch_reactor_pressure_pascals", 1.0,
                            "Reactor (back)pressure, gauge"),
    "screw_speed_rad_s": ("plugwatch_screw_speed_radians_per_second", 1.0, "Screw speed"),
    "motor_current_a": ("plugwatch_motor_current_amperes", 1.0, "Motor current"),
    "plug_pressure_pa": ("plugwatch_plug_pressure_pascals", 1.0, "Measured plug pressure"),
}
"""Channel → (metric name in base units, factor from the channel's unit, help)"""

DERIVED: tuple[tuple[str, str, str], ...] = (
    ("plugwatch_expected_screw_torque_newton_meters", "expected_torque_nm",
     "Expected screw torque: k × model torque per Pa × reactor pressure"),
    ("plugwatch_screw_torque_band_low_newton_meters", "band_low_nm",
     "Bottom of the calibrated torque band"),
    ("plugwatch_screw_torque_band_high_newton_meters", "band_high_nm",
     "Top of the calibrated torque band"),
    ("plugwatch_screw_torque_expected_ratio", "torque_ratio", "Measured / expected torque"),
    ("plugwatch_screw_torque_load_ratio", "load_ratio", "Measured / rated screw torque"),
    ("plugwatch_seizure_margin_ratio", "seizure_margin", "Measured torque / top of the band"),
    ("plugwatch_inferred_plug_pressure_pascals", "inferred_plug_pressure_pa",
     "Torque-inferred peak plug pressure"),
    ("plugwatch_predicted_plug_pressure_pascals", "predicted_plug_pressure_pa",
     "Model peak plug pressure at the current reactor pressure"),
    ("plugwatch_calibration_factor_ratio", "calibration_k", "Calibration k: measured / model"),
)
"""(metric, FeederLive attribute, help) for the per-feeder derived gauges"""

PRIORITIES = ("critical", "high", "medium", "low")


class LiveCollector(Collector):
    """The plant's state from the database, computed when Prometheus scrapes."""

    def __init__(self, runtime: Runtime) -> None:
        self.runtime = runtime

    def collect(self) -> Iterator[Metric]:
        with self.runtime.sessions() as session:
            feeders = live_states(session, now_us())
            outbox = {status: n for status, n in session.execute(
                select(OutboxRow.status, func.count()).group_by(OutboxRow.status))}
            attempts = [(status, n) for status, n in session.execute(
                select(DeliveryAttemptRow.status_code, func.count())
                .group_by(DeliveryAttemptRow.status_code))]
        yield from feeder_metrics(feeders)
        yield from alarm_metrics(feeders)
        depth = GaugeMetricFamily("plugwatch_outbox_messages", "Webhook outbox messages by "
                                  "status (pending + sending is the depth)", labels=["status"])
        for status in ("pending", "sending", "delivered", "dead", "disabled"):
            depth.add_metric([status], outbox.get(status, 0))
        yield depth
        yield delivery_metric(attempts)


def feeder_metrics(feeders: list[FeederLive]) -> Iterator[Metric]:
    labels = ["feeder_id", "feeder"]
    families = {name: GaugeMetricFamily(name, text, labels=labels)
                for name, _, text in CHANNEL_METRICS.values()}
    age = GaugeMetricFamily("plugwatch_reading_age_seconds", "Time since the channel's newest "
                            "reading", labels=[*labels, "channel"])
    derived = {name: GaugeMetricFamily(name, text, labels=labels) for name, _, text in DERIVED}
    for f in feeders:
        ids = [str(f.feeder_id), f.name]
        for channel, point in f.channels.items():
            name, factor, _ = CHANNEL_METRICS[channel]
            families[name].add_metric(ids, point.value * factor)
            age.add_metric([*ids, channel], point.age_s)
        for name, attribute, _ in DERIVED:
            value = getattr(f, attribute)
            if value is not None:
                derived[name].add_metric(ids, value)
    yield from families.values()
    yield age
    yield from derived.values()


def alarm_metrics(feeders: list[FeederLive]) -> Iterator[Metric]:
    counts = {(s, p): 0 for s in lifecycle.STATES for p in PRIORITIES}
    active = GaugeMetricFamily("plugwatch_feeder_alarms_active", "Active alarms of a feeder by "
                               "priority", labels=["feeder_id", "feeder", "priority"])
    for f in feeders:
        by_priority = dict.fromkeys(PRIORITIES, 0)
        for alarm in f.alarms:
            counts[alarm.state, alarm.priority] = counts.get((alarm.state, alarm.priority), 0) + 1
            if alarm.active:
                by_priority[alarm.priority] = by_priority.get(alarm.priority, 0) + 1
        for priority, n in by_priority.items():
            active.add_metric([str(f.feeder_id), f.name, priority], n)
    family = GaugeMetricFamily("plugwatch_alarms", "Alarms by ISA-18.2 state and priority "
                               "(normal included)", labels=["state", "priority"])
    for (state, priority), n in counts.items():
        family.add_metric([state, priority], n)
    yield family
    yield active


def delivery_metric(attempts: Sequence[tuple[int | None, int]]) -> Metric:
    outcomes = {"success": 0, "http_error": 0, "network_error": 0}
    for status, n in attempts:
        kind = ("network_error" if status is None else
                "success" if 200 <= status < 300 else "http_error")
        outcomes[kind] += n
    family = CounterMetricFamily("plugwatch_webhook_delivery_attempts", "Webhook delivery "
                                 "attempts by outcome", labels=["outcome"])
    for outcome, n in outcomes.items():
        family.add_metric([outcome], n)
    return family


class _Process(Collector):
    def collect(self) -> Iterator[Metric]:
        yield from PROCESS.collect()


def multiprocess_dir() -> str | None:
    """prometheus_client's own switch: set before the process starts, shared by its workers."""
    return os.environ.get("PROMETHEUS_MULTIPROC_DIR") or None


def render(runtime: Runtime) -> bytes:
    """One scrape: the process counters (every worker's in multiprocess mode) and the state."""
    SYNC.sync(runtime)
    registry = CollectorRegistry(auto_describe=False)
    directory = multiprocess_dir()
    if directory:
        MultiProcessCollector(registry, directory)  # type: ignore[no-untyped-call]
    else:
        registry.register(_Process())
    registry.register(LiveCollector(runtime))
    return generate_latest(registry)
