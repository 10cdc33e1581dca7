"""A batch as columns (``core.reading.ReadingColumns``, what a replay's decoding process sends):
the same readings read back, the same verdict from the ingest pipeline as the readings
themselves (stored alike, refused with the same problems), and kept as columns by the adapter
base until its sink has taken them."""

from __future__ import annotations

import math
from collections.abc import Sequence
from datetime import UTC, datetime, timedelta, timezone

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sqlalchemy import select

from adapters.base import Adapter, AdapterOptions
from core.channels import BY_NAME, NAMES, SOURCE_CODE
from core.clock import EARLIEST_US, from_us, now_us, to_us
from core.drive import DEMO_DRIVE
from core.reading import Reading, ReadingColumns
from service.db import make_engine
from service.demo import demo_geometry_in, seed_demo
from service.errors import InvalidInputError
from service.feeders import create_feeder
from service.ingest import IngestPipeline, _epoch_us
from service.runtime import build_runtime
from service.schemas import DriveIn, FeederCreate
from service.settings import Settings
from service.tables import ReadingRow

CHANNEL_NAMES = sorted(NAMES)
DRIVES = {1: DEMO_DRIVE, 2: DEMO_DRIVE}
"""Feeders 1 and 2 exist; any other id is unknown to the pipeline"""


def moments(*ranges_us: tuple[int, int]) -> st.SearchStrategy[datetime]:
    """Aware times in any of ``ranges_us``, in UTC or another fixed offset."""
    return st.builds(lambda ts, minutes: from_us(ts).astimezone(timezone(timedelta(
        minutes=minutes))), st.one_of(*(st.integers(lo, hi) for lo, hi in ranges_us)),
        st.integers(-720, 720))


NOW_US = now_us()
ACCEPTED_US = (EARLIEST_US, NOW_US)
EDGES_US = ((EARLIEST_US - 10**7, EARLIEST_US + 10**7), (NOW_US, NOW_US + 10**9))
"""Around 2000-01-01 and around the end of the future tolerance (300 s ahead)"""


def in_range(name: str, share: float) -> float:
    channel = BY_NAME[name]
    return channel.low + share * (channel.high - channel.low)


def readings(valid: bool) -> st.SearchStrategy[Reading]:
    """One source's readings: in range and known (``valid``), or each field now and then
    not (an unknown feeder, a value out of range, a time before 2000 or too far ahead).
    (Float values: columns hold floats, so an int would come back as a float and a refusal
    would show it as one.)"""
    if valid:
        return st.builds(lambda feeder, moment, name, share: Reading(
            feeder, moment, name, in_range(name, share), "replay"),
            st.sampled_from(sorted(DRIVES)), moments(ACCEPTED_US),
            st.sampled_from(CHANNEL_NAMES), st.floats(0, 1))
    return st.builds(lambda feeder, moment, name, share, wild: Reading(
        feeder, moment, name, in_range(name, share) if wild is None else wild, "replay"),
        st.sampled_from([1, 2, 1, 2, 1, 2, 0, 3]), moments(ACCEPTED_US, *EDGES_US),
        st.sampled_from(CHANNEL_NAMES), st.floats(0, 1),
        st.none() | st.none() | st.floats(-2e9, 2e9))


def verdict(pipeline: IngestPipeline, items: Sequence[Reading]) -> object:
    """What validation makes of ``items``: the readings to store, or every problem named."""
    try:
        return pipeline._validate(items, DRIVES, "readings")
    except InvalidInputError as error:
        return [(p.field, p.reason, p.index) for p in error.problems]


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory: pytest.TempPathFactory) -> IngestPipeline:
    """A pipeline for its validation only (nothing here reaches the database)."""
    return IngestPipeline(make_engine(f"sqlite:///{tmp_path_factory.mktemp('v') / 'v.db'}"))


@settings(max_examples=200, deadline=None)
@given(st.lists(readings(valid=True), min_size=1, max_size=40))
def test_columns_read_back_as_the_readings_they_were_made_of(batch: list[Reading]) -> None:
    """Times to the µs in UTC, values as floats, order kept; slices and joins alike."""
    columns = ReadingColumns.of(batch)
    assert columns is not None and len(columns) == len(batch)
    want = [r._replace(time=from_us(to_us(r.time)), value=float(r.value)) for r in batch]
    assert list(columns) == want
    assert [columns[i] for i in range(len(batch))] == want
    half = len(batch) // 2
    assert list(columns[half:]) == want[half:]
    assert list(ReadingColumns.joined([columns[:half], columns[half:]])) == want


@settings(max_examples=300, deadline=None)
@given(st.lists(readings(valid=False), min_size=1, max_size=30))
def test_the_pipeline_judges_columns_as_it_judges_the_readings(pipeline: IngestPipeline,
                                                              batch: list[Reading]) -> None:
    """Unknown feeders, values out of their channel's range, times before 2000 or beyond the
    future tolerance: the same readings stored, or the same problems under the same paths."""
    columns = ReadingColumns.of(batch)
    assert columns is not None  # finite numbers, known channels, aware times: columns
    assert verdict(pipeline, columns) == verdict(pipeline, batch)


@pytest.mark.parametrize("source", ["drive", "telepathy"])
def test_a_source_the_pipeline_refuses_is_refused_as_columns_too(pipeline: IngestPipeline,
                                                                 source: str) -> None:
    batch = [Reading(1, from_us(now_us()), "screw_torque_nm", 1.0, source)]
    columns = ReadingColumns.of(batch)
    assert columns is not None
    refused = verdict(pipeline, columns)
    assert refused == verdict(pipeline, batch)
    assert isinstance(refused, list) and refused[0][0] == "readings[0].source"


NOW = datetime(2026, 1, 1, tzinfo=UTC)


@pytest.mark.parametrize("bad", [
    Reading(1, NOW, "screw_torque_nm", math.nan, "replay"),
    Reading(1, NOW, "screw_torque_nm", math.inf, "replay"),
    Reading(1, NOW, "screw_torque_nm", True, "replay"),
    Reading(1, NOW.replace(tzinfo=None), "screw_torque_nm", 1.0, "replay"),
    Reading(1, NOW, "screw_torque_furlongs", 1.0, "replay"),
    Reading(1, NOW, "screw_torque_nm", 1.0, "can"),  # a second source in the batch
    Reading(1.5, NOW, "screw_torque_nm", 1.0, "replay"),  # type: ignore[arg-type]
    Reading("1", NOW, "screw_torque_nm", 1.0, "replay"),  # type: ignore[arg-type]
], ids=["nan", "inf", "bool", "naive", "channel", "sources", "float id", "text id"])
def test_a_batch_with_a_reading_the_adapter_would_refuse_is_not_made_columns(
        bad: Reading) -> None:
    """Those go to the adapter base as readings, which counts and drops each one."""
    good = Reading(1, NOW, "screw_torque_nm", 1.0, "replay")
    assert ReadingColumns.of([good]) is not None
    assert ReadingColumns.of([good, bad]) is None
    assert ReadingColumns.of([]) is None


def test_columns_are_stored_as_the_readings_are(db_url: str, tmp_path: object) -> None:
    """Both engines: a batch as columns for one feeder and as readings for another store
    the same rows."""
    runtime = build_runtime(Settings(database_url=db_url, data_dir=tmp_path), alarms=False)
    seed_demo(runtime)
    with runtime.sessions() as session:
        other = create_feeder(session, FeederCreate(name="columns twin",
                                                    geometry=demo_geometry_in(),
                                                    drive=DriveIn.of(DEMO_DRIVE))).id
        session.commit()
    start = now_us() - 3_600_000_000
    batch = [Reading(1, from_us(start + 1_000 * i), CHANNEL_NAMES[i % len(CHANNEL_NAMES)],
                     BY_NAME[CHANNEL_NAMES[i % len(CHANNEL_NAMES)]].low / 2 + i * 1e-3,
                     "replay") for i in range(1_000)]
    columns = ReadingColumns.of(batch)
    assert columns is not None
    by_columns = runtime.pipeline.ingest(columns)
    by_list = runtime.pipeline.ingest([r._replace(feeder_id=other) for r in batch])
    assert by_columns.stored == by_list.stored == 1_000
    assert by_columns.derived == by_list.derived > 0  # motor torque converted alike
    with runtime.sessions() as session:
        rows = {feeder: [(r.channel, r.ts_us, r.value.hex(), r.source) for r in session.scalars(
            select(ReadingRow).where(ReadingRow.feeder_id == feeder)
            .order_by(ReadingRow.channel, ReadingRow.ts_us))] for feeder in (1, other)}
    runtime.close()
    assert rows[1] == rows[other] and len(rows[1]) == 1_000 + by_list.derived
    assert {source for *_, source in rows[1]} == {SOURCE_CODE["replay"], SOURCE_CODE["drive"]}


class Handed(Adapter):
    """An adapter whose transport hands over prepared batches, one per receive."""

    name = "handed"
    source = "replay"

    def __init__(self, batches: list[Sequence[Reading]], fail_first: bool = False) -> None:
        super().__init__(self.take, AdapterOptions(batch_size=10**6, flush_interval_s=3600,
                                                   backoff_s=(0.0,)))
        self.batches = batches
        self.taken: list[Sequence[Reading]] = []
        self.fail_first = fail_first

    def take(self, readings: Sequence[Reading]) -> None:
        if self.fail_first:
            self.fail_first = False
            raise RuntimeError("the sink is down")
        self.taken.append(readings)

    def open(self) -> None:
        pass

    def receive(self, timeout_s: float) -> Sequence[Reading] | None:
        return self.batches.pop(0) if self.batches else None

    def close(self) -> None:
        pass


def some(n: int, first: int = 0) -> list[Reading]:
    return [Reading(1, from_us(1_767_225_600_000_000 + 1_000 * i), "screw_torque_nm",
                    float(i), "replay") for i in range(first, first + n)]


def test_the_adapter_base_hands_columns_on_as_columns() -> None:
    parts = [ReadingColumns.of(some(3)), ReadingColumns.of(some(4, first=3))]
    adapter = Handed([p for p in parts if p is not None])
    counters = adapter.run()
    assert len(adapter.taken) == 1 and isinstance(adapter.taken[0], ReadingColumns)
    assert list(adapter.taken[0]) == some(7)
    assert counters["received"] == counters["emitted"] == 7


def test_columns_and_readings_mixed_reach_the_sink_in_order_as_readings() -> None:
    columns = ReadingColumns.of(some(3))
    assert columns is not None
    adapter = Handed([columns, some(2, first=3), [some(1, first=5)[0]._replace(
        value=math.nan)]])  # the NaN is counted and dropped
    counters = adapter.run()
    assert [list(batch) for batch in adapter.taken] == [some(5)]
    assert counters["invalid_value"] == 1 and counters["emitted"] == 5


def test_columns_a_sink_failed_to_take_are_handed_over_again() -> None:
    columns = ReadingColumns.of(some(3))
    assert columns is not None
    adapter = Handed([columns, []], fail_first=True)
    adapter.options.flush_interval_s = 0.0  # flush after each receive
    counters = adapter.run()
    assert [list(batch) for batch in adapter.taken] == [some(3)]
    assert counters["sink_errors"] == 1 and counters["emitted"] == 3


def test_columns_of_different_sources_are_not_joined_as_one() -> None:
    """The adapter base keeps both, as readings, each with its own source."""
    can = ReadingColumns.of([r._replace(source="can") for r in some(2)])
    replayed = ReadingColumns.of(some(2, first=2))
    assert can is not None and replayed is not None
    with pytest.raises(ValueError, match="different sources"):
        ReadingColumns.joined([can, replayed])
    adapter = Handed([can, replayed])
    adapter.run()
    assert [r.source for batch in adapter.taken for r in batch] == ["can"] * 2 + ["replay"] * 2


OFFSETS = st.integers(-23 * 60, 23 * 60).map(lambda m: timezone(timedelta(minutes=m)))


@settings(max_examples=200)
@given(st.lists(st.datetimes(datetime(1900, 1, 1), datetime(2200, 1, 1)), min_size=1,
                max_size=40), OFFSETS, st.lists(OFFSETS, min_size=1, max_size=3))
def test_times_in_us_are_exact_for_one_shared_offset_and_for_mixed_ones(
        naive: list[datetime], shared: timezone, mixed: list[timezone]) -> None:
    """``service.ingest._epoch_us`` (integer arithmetic over arrays: days, seconds and µs of
    each difference) equals ``core.clock.to_us`` of every time, exactly, whether the batch's
    times share one tzinfo object (the fast path) or not."""
    one = [moment.replace(tzinfo=shared) for moment in naive]
    assert _epoch_us(one).tolist() == [to_us(m) for m in one]
    several = [moment.replace(tzinfo=mixed[i % len(mixed)]) for i, moment in enumerate(naive)]
    assert _epoch_us(several).tolist() == [to_us(m) for m in several]
