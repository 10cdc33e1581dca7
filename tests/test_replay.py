"""Log replay: traffic recorded by python-can's own writers (``can.Logger``) from a ``virtual``
bus while the live adapter listens replays to the same readings, in every format python-can
writes, compressed too; pacing at the recorded speed, faster, or as fast as possible."""

from __future__ import annotations

import gc
import gzip
import json
import logging
import math
import multiprocessing
import os
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Sequence
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any
from uuid import uuid4

import can
import pytest
from sqlalchemy import func, select
from test_can import random_frames

from adapters import AdapterConfigError, AdapterError, AdapterOptions, Reading, adapter_class
from adapters.can import DEMO_SIGNALS, CanAdapter, CanConfig, Decoder
from adapters.replay import MAX_GAP_S, ReplayAdapter, open_log
from core.channels import SOURCE_CODE
from core.reading import ReadingColumns
from served import run_cli
from service.db import make_engine
from service.demo import seed_demo
from service.runtime import build_runtime
from service.settings import Settings
from service.tables import ReadingRow
from test_serve import free_port

EXACT = (".log", ".log.gz", ".blf", ".blf.gz", ".csv", ".csv.gz", ".db")
"""Formats that keep absolute times to the microsecond (as measured below)"""
TO_1_US = (".trc", ".trc.gz")
"""PCAN TRC keeps them to ±1 µs: start and offsets are rounded apart"""
START_TO_MS = (".asc", ".asc.gz")
"""Vector ASC keeps times relative to the measurement start to the microsecond, but the start
itself only to the millisecond (in the recording machine's local time)"""
NO_ERROR_FRAMES = (".trc", ".trc.gz")
"""python-can's TRC writer drops error frames"""
FAST = AdapterOptions(flush_interval_s=0.01, receive_timeout_s=0.02)
T0 = datetime(2026, 3, 1, 12, 0, 0, tzinfo=UTC).timestamp()


class ListSink(list[Reading]):
    """A sink that keeps every reading in order."""

    def __call__(self, readings: Sequence[Reading]) -> None:
        self.extend(readings)


class Count(can.Listener):
    def __init__(self) -> None:
        self.n = 0

    def on_message_received(self, msg: can.Message) -> None:
        self.n += 1


def config(channel: str = "unused") -> dict[str, Any]:
    return {"feeder_id": 3, "interface": "virtual", "channel": channel,
            "signals": DEMO_SIGNALS}


def traffic() -> list[can.Message]:
    """Every mapped frame with changing values, and bad frames between them."""
    frames = []
    for i in range(60):
        frames += [
            can.Message(arbitration_id=0x181, is_extended_id=False,
                        data=struct.pack("<Hhi", 0x0627, 150 + i, 1190 + i)),
            can.Message(arbitration_id=0x281, is_extended_id=False,
                        data=struct.pack("<hI", 540 + i, 560_000)),
            can.Message(arbitration_id=0x3A1, is_extended_id=False,
                        data=struct.pack("<ihBB", 27_300 + 7 * i, 600, 0, i)),
            can.Message(arbitration_id=0x3A2, is_extended_id=False,
                        data=struct.pack("<ihBB", 236_000 - 11 * i, 600, i % 7 == 3, i))]
    bad = [can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes(8)),
           can.Message(arbitration_id=0x181, is_extended_id=False, data=bytes(3)),
           can.Message(arbitration_id=0x181, is_extended_id=False,
                       data=struct.pack("<Hhi", 0, 32_000, 0)),
           can.Message(arbitration_id=0x0CF00400, is_extended_id=True, data=bytes(8)),
           can.Message(arbitration_id=0x004, is_error_frame=True, data=bytes(8))]
    for k, msg in enumerate(bad):
        frames.insert(17 + 37 * k, msg)
    return frames


Recording = tuple[ListSink, Counter[str], dict[str, Path]]


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Recording:
    """The live adapter and python-can's writers on one virtual bus, one traffic."""
    folder = tmp_path_factory.mktemp("logs")
    channel = f"pw-{uuid4().hex}-bus"  # BLF takes trailing digits for a channel number
    paths = {fmt: folder / f"plant{fmt}" for fmt in EXACT + TO_1_US + START_TO_MS
             if fmt != ".blf.gz"}
    recorder = can.Bus(interface="virtual", channel=channel)
    count = Count()
    notifier = can.Notifier(recorder, [count, *(can.Logger(p) for p in paths.values())])
    live = ListSink()
    adapter = CanAdapter(live, FAST, config=config(channel))
    stop = threading.Event()
    thread = threading.Thread(target=adapter.run, args=(stop,))
    thread.start()
    sent = traffic()
    try:
        while adapter.bus is None:
            time.sleep(0.005)
        with can.Bus(interface="virtual", channel=channel) as sender:
            for msg in sent:
                sender.send(msg)
        deadline = time.monotonic() + 10
        while (count.n < len(sent) or adapter.counters["frames"] < len(sent)
               or adapter.counters["received"] > adapter.counters["emitted"]):
            assert time.monotonic() < deadline
            time.sleep(0.005)
    finally:
        stop.set()
        thread.join(5)
        notifier.stop()
        recorder.shutdown()
    paths[".blf.gz"] = folder / "plant.blf.gz"  # python-can reads it, but does not write it
    with paths[".blf"].open("rb") as blf, gzip.open(paths[".blf.gz"], "wb") as packed:
        shutil.copyfileobj(blf, packed)
    return live, adapter.counters, paths


def replay(path: Path, **kwargs: Any) -> tuple[ListSink, Counter[str]]:
    got = ListSink()
    adapter = ReplayAdapter(got, FAST, path=path, can_config=config(), **kwargs)
    adapter.run()
    return got, adapter.counters


def test_the_live_adapter_saw_the_whole_traffic(recording: Recording) -> None:
    live, counters, _ = recording
    assert counters["frames"] == 245
    # plug pressure with a bad status is not taken; the frame with the torque out of range
    # still gives its speed
    assert len(live) == 60 * 5 - 9 + 1
    assert (counters["unknown_id"], counters["wrong_dlc"], counters["out_of_range"],
            counters["unmapped_id"], counters["error_frames"],
            counters["sensor_status"]) == (1, 1, 1, 1, 1, 9)


@pytest.mark.parametrize("fmt", EXACT + TO_1_US)
def test_replay_gives_the_live_readings_to_the_microsecond(recording: Recording,
                                                            fmt: str) -> None:
    live, live_counters, paths = recording
    got, counters = replay(paths[fmt], speed=0)
    assert [(r.feeder_id, r.channel, r.value) for r in got] == [
        (r.feeder_id, r.channel, r.value) for r in live]
    tolerance = timedelta(microseconds=1 if fmt in TO_1_US else 0)
    assert all(abs(g.time - r.time) <= tolerance for g, r in zip(got, live, strict=True))
    assert {r.source for r in got} == {"replay"}
    assert {r.source for r in live} == {"can"}
    kinds = ("unknown_id", "wrong_dlc", "out_of_range", "unmapped_id", "sensor_status")
    assert [counters[k] for k in kinds] == [live_counters[k] for k in kinds]
    assert counters["error_frames"] == (0 if fmt in NO_ERROR_FRAMES else 1)


@pytest.mark.parametrize("fmt", START_TO_MS)
def test_asc_replay_keeps_the_relative_times_and_the_start_to_the_ms(recording: Recording,
                                                                      fmt: str) -> None:
    live, _, paths = recording
    got, _ = replay(paths[fmt], speed=0)
    assert [(r.channel, r.value) for r in got] == [(r.channel, r.value) for r in live]
    shift = got[0].time - live[0].time
    assert timedelta(milliseconds=-1) < shift <= timedelta(0)
    assert all(abs((g.time - r.time) - shift) <= timedelta(microseconds=1)
               for g, r in zip(got, live, strict=True))


@pytest.mark.parametrize("start_ms", [5, 50, 500])
def test_asc_start_is_read_to_the_ms_whatever_its_milliseconds(tmp_path: Path,
                                                                start_ms: int) -> None:
    # python-can writes 5 ms as ".5", which its reader takes for 500 ms
    first = T0 + start_ms / 1000 + 0.000_321
    path = log_file(tmp_path, [first, first + 0.25], name="start.asc")
    with open_log(path) as reader:
        times = [m.timestamp for m in reader]
    assert first - 0.001 < times[0] <= first
    assert times[1] - times[0] == pytest.approx(0.25, abs=1e-6)


def test_dotted_names_and_gzip_open_where_can_logreader_refuses(recording: Recording,
                                                                tmp_path: Path) -> None:
    path = tmp_path / "plant.2026-03-01.log.gz"
    shutil.copy(recording[2][".log.gz"], path)
    with pytest.raises(ValueError, match="unknown log format"):
        can.LogReader(path)
    with open_log(path) as reader:
        assert sum(1 for _ in reader) == 245


def log_file(folder: Path, timestamps: Sequence[float], name: str = "paced.log") -> Path:
    path = folder / name
    with can.Logger(path) as writer:
        for i, ts in enumerate(timestamps):
            writer.on_message_received(can.Message(
                timestamp=ts, arbitration_id=0x281, is_extended_id=False,
                data=struct.pack("<hI", 500 + i, 560_000)))
    return path


@pytest.mark.parametrize(("speed", "low_s", "high_s"), [
    (1.0, 0.58, 1.5), (4.0, 0.14, 0.45), (0.0, 0.0, 0.1)])
def test_replay_paces_at_the_recorded_speed_or_faster(tmp_path: Path, speed: float,
                                                      low_s: float, high_s: float) -> None:
    path = log_file(tmp_path, [T0 + 0.1 * i for i in range(7)])  # 0.6 s recorded
    started = time.monotonic()
    got, _ = replay(path, speed=speed)
    elapsed_s = time.monotonic() - started
    assert low_s <= elapsed_s <= high_s
    assert [r.time.timestamp() for r in got] == pytest.approx([T0 + 0.1 * i for i in range(7)])


def test_long_pauses_in_a_recording_are_cut(tmp_path: Path) -> None:
    path = log_file(tmp_path, [T0, T0 + 3600.0, T0 + 3600.05])
    started = time.monotonic()
    got, _ = replay(path, speed=1000.0)  # an hour at 1000 × would still take 3.6 s
    assert time.monotonic() - started < MAX_GAP_S / 1000 + 1.0
    assert got[1].time == datetime.fromtimestamp(T0 + 3600.0, UTC)


@pytest.mark.parametrize("name", ["paced.log", "paced.log.gz", "paced.asc"])
def test_progress_bar_counts_the_frames_and_the_share_of_the_file(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str) -> None:
    """Text formats keep no frame count: no counting pass, the bar shows the file read."""
    path = log_file(tmp_path, [T0 + 0.001 * i for i in range(25)], name=name)
    got, _ = replay(path, speed=0, progress=True)
    assert len(got) == 25
    last = capsys.readouterr().err.split("\r")[-1]
    assert name in last and "25frame" in last and "100 % of the file" in last, last


def test_a_damaged_log_ends_the_replay_counted(tmp_path: Path) -> None:
    path = log_file(tmp_path, [T0, T0 + 0.01])
    with path.open("a") as f:
        f.write("this is not candump\n(1772366400.5) vcan0 281#F401C08B0800\n")
    got, counters = replay(path, speed=0)
    assert len(got) == 2
    assert counters["log_read_errors"] == 1


@pytest.mark.parametrize(("name", "match"), [
    ("missing.log", "no such file"), ("notes.txt", "unknown log format"),
    ("notes", "unknown log format")])
def test_bad_paths_are_config_errors(tmp_path: Path, name: str, match: str) -> None:
    if name != "missing.log":
        (tmp_path / name).write_text("x")
    with pytest.raises(AdapterConfigError, match=match):
        replay(tmp_path / name)


def test_speed_must_not_be_negative(tmp_path: Path) -> None:
    with pytest.raises(AdapterConfigError, match="speed"):
        ReplayAdapter(ListSink(), path=tmp_path / "x.log", can_config=config(), speed=-1)
    with pytest.raises(AdapterConfigError, match="speed"):
        ReplayAdapter(ListSink(), path=tmp_path / "x.log", can_config=config(), speed=math.nan)


def test_registry_builds_the_replay_adapter(tmp_path: Path) -> None:
    path = log_file(tmp_path, [T0])
    got = ListSink()
    adapter = adapter_class("replay")(got, path=path, can_config=config(),  # type: ignore[call-arg]
                                      speed=0)
    adapter.run()
    assert [r.channel for r in got] == ["motor_current_a"]


# ------------------------------------------------------------------- plugwatch replay


def replay_cli(log: Path, database_url: str, folder: Path,
               *extra: str) -> tuple[int, dict[str, Any], str]:
    can_config = folder / "can.json"  # the demo feeder with every shipped signal mapped
    can_config.write_text(json.dumps({**config(), "feeder_id": 1}))
    code, out, err = run_cli(["replay", str(log), "--speed", "0", "--can-config",
                              str(can_config), *extra], database_url=database_url)
    summary: dict[str, Any] = json.loads(out.strip().splitlines()[-1])
    return code, summary, err


@pytest.fixture
def demo_database(db_url: str, tmp_path: Path) -> str:
    runtime = build_runtime(Settings(database_url=db_url, data_dir=tmp_path))
    seed_demo(runtime)
    runtime.close()
    return db_url


def test_replay_prints_what_became_of_the_readings(demo_database: str, tmp_path: Path) -> None:
    """One frame dated a day ahead and one in 1970 among 20 good ones: both counted as
    bad_timestamp by the decoder, the 20 stored; a second replay stores nothing and says so."""
    ahead = time.time() + 86_400
    path = log_file(tmp_path, [T0 + 0.1 * i for i in range(20)] + [ahead])
    with path.open("a") as f:  # python-can's writer moves a time before the first one
        f.write("(1.000000) vcan0 281#F401C08B0800\n")
    code, first, _ = replay_cli(path, demo_database, tmp_path)
    assert code == 0
    assert first["adapter"]["bad_timestamp"] == 2 and first["adapter"]["emitted"] == 20
    assert first["sink"] == {"stored": 20, "duplicates": 0, "conflicts": 0, "not_derived": 0,
                             "rejected": 0, "spooled": 0}
    code, second, _ = replay_cli(path, demo_database, tmp_path)
    assert code == 0 and (second["sink"]["stored"], second["sink"]["duplicates"]) == (0, 20)


def test_replay_of_a_damaged_log_exits_non_zero(demo_database: str, tmp_path: Path) -> None:
    path = log_file(tmp_path, [T0, T0 + 0.01])
    with path.open("a") as f:
        f.write("this is not candump\n(1772366400.5) vcan0 281#F401C08B0800\n")
    code, summary, err = replay_cli(path, demo_database, tmp_path)
    assert code == 1 and summary["sink"]["stored"] == 2, summary
    assert err.splitlines()[-1] == "plugwatch: incomplete: the log could not be read to its end"


def test_replay_to_a_service_that_is_down_exits_non_zero(tmp_path: Path) -> None:
    path = log_file(tmp_path, [T0 + 0.1 * i for i in range(5)])
    code, summary, err = replay_cli(path, "sqlite:///unused.db", tmp_path, "--url",
                                    f"http://127.0.0.1:{free_port()}", "--key", "pw_x",
                                    "--spool", str(tmp_path / "spool"))
    assert code == 1 and summary["sink"]["spooled"] == 5
    assert "5 readings still in the spool" in err


# ------------------------------------------------------------ a full-bus BLF recording

BUS_FRAMES = 6_000


@pytest.fixture(scope="module")
def full_bus(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A BLF written by python-can's writer: every DBC message (EEC1 unmapped by the demo
    configuration) in and out of range, wrong lengths, IDs the DBC does not know, error
    frames."""
    path = tmp_path_factory.mktemp("bus") / "full-bus.blf"
    msgs = random_frames(BUS_FRAMES - 3, seed=17, ts=T0)
    for k in range(3):
        msgs.insert(1000 + 2000 * k, can.Message(timestamp=msgs[1000 + 2000 * k].timestamp,
                                                 arbitration_id=0x040, is_error_frame=True,
                                                 data=bytes(8)))
    with can.BLFWriter(path) as writer:
        for msg in msgs:
            writer.on_message_received(msg)
    return path


def by_cantools(path: Path, feeder_id: int = 3) -> tuple[list[Reading], Counter[str]]:
    """What the replay gave before it decoded in batches: cantools, frame by frame."""
    decoder = Decoder(CanConfig.from_dict({**config(), "feeder_id": feeder_id}),
                      source="replay", layouts=False)
    with can.BLFReader(path) as reader:
        return [r for msg in reader for r in decoder.decode(msg)], decoder.counters


BAD_KINDS = ("unknown_id", "wrong_dlc", "out_of_range", "unmapped_id", "sensor_status",
             "error_frames", "frames", "readings_decoded")


@pytest.mark.parametrize("batch_size", [None, 7, 2_500])
def test_a_full_bus_blf_replays_to_the_readings_cantools_gives(full_bus: Path,
                                                               batch_size: int | None) -> None:
    want, reference = by_cantools(full_bus)
    got = ListSink()
    options = AdapterOptions(batch_size=batch_size) if batch_size else None
    adapter = ReplayAdapter(got, options, path=full_bus, can_config=config(), speed=0)
    counters = adapter.run()
    assert got == want  # times, channels, order, source
    assert [r.value.hex() for r in got] == [r.value.hex() for r in want]  # to the bit, -0.0 too
    assert len(want) > BUS_FRAMES // 3
    assert [counters[k] for k in BAD_KINDS] == [reference[k] for k in BAD_KINDS]
    assert counters["frames"] == BUS_FRAMES and counters["error_frames"] == 3
    assert counters["emitted"] == counters["received"] == len(want)
    assert not counters["log_read_errors"]


def test_paced_and_unpaced_replays_give_the_same_readings(full_bus: Path) -> None:
    fast, _ = replay(full_bus, speed=0)
    paced, _ = replay(full_bus, speed=1e6)
    assert fast == paced


def header_count(path: Path, count: int) -> Path:
    """A copy of ``path`` whose BLF header says it holds ``count`` objects."""
    copy = path.with_name(f"counted-{count}.blf")
    data = bytearray(path.read_bytes())
    struct.pack_into("<L", data, BLF_OBJECT_COUNT_AT, count)
    copy.write_bytes(data)
    return copy


BLF_OBJECT_COUNT_AT = 32
"""Offset of the object count in a BLF file header: LOGG, header size, 8 version bytes, file
size and uncompressed size (8 bytes each)"""


def test_progress_comes_from_the_header_count_without_a_counting_pass(
        full_bus: Path, capsys: pytest.CaptureFixture[str]) -> None:
    replay(full_bus, speed=0, progress=True)
    assert f"{BUS_FRAMES}/{BUS_FRAMES}" in capsys.readouterr().err.split("\r")[-1]
    # a header that counts otherwise shows through: the total was never counted
    _, counters = replay(header_count(full_bus, 9_999), speed=0, progress=True)
    assert f"{BUS_FRAMES}/9999" in capsys.readouterr().err.split("\r")[-1]
    assert counters["frames"] == BUS_FRAMES and not counters["log_read_errors"]
    # a recording never closed keeps zeros there: a bar without a total
    replay(header_count(full_bus, 0), speed=0, progress=True)
    assert f"{BUS_FRAMES}frame " in capsys.readouterr().err.split("\r")[-1]


def truncated(path: Path, share: float) -> Path:
    cut = path.with_name(f"cut-{share}.blf")
    data = path.read_bytes()
    cut.write_bytes(data[:int(len(data) * share)])
    return cut


@pytest.mark.parametrize("share", [0.5, 0.999])
def test_a_truncated_blf_replays_what_it_holds_and_says_so(
        full_bus: Path, share: float, caplog: pytest.LogCaptureFixture) -> None:
    want, _ = by_cantools(full_bus)
    with caplog.at_level(logging.WARNING, logger="plugwatch.adapters.replay"):
        got, counters = replay(truncated(full_bus, share), speed=0)
    assert 0 < len(got) < len(want)
    assert got == want[:len(got)]
    assert counters["log_read_errors"] == 1
    assert [r.getMessage() for r in caplog.records
            if r.name == "plugwatch.adapters.replay"] == [
        f"replay: cut-{share}.blf: {int(full_bus.stat().st_size * share)} bytes, its header says "
        f"{full_bus.stat().st_size}: truncated; replaying the frames it holds"]


def test_cli_replays_a_full_bus_blf_into_the_database(demo_database: str, full_bus: Path,
                                                      tmp_path: Path) -> None:
    want, _ = by_cantools(full_bus, feeder_id=1)
    code, summary, _ = replay_cli(full_bus, demo_database, tmp_path)
    assert code == 0
    assert summary["adapter"]["frames"] == BUS_FRAMES
    assert summary["sink"]["stored"] == len(want) and summary["sink"]["rejected"] == 0
    engine = make_engine(demo_database)
    with engine.connect() as conn:
        stored = conn.execute(select(func.count()).select_from(ReadingRow).where(
            ReadingRow.source == SOURCE_CODE["replay"])).scalar_one()
    engine.dispose()
    assert stored == len(want)


def test_cli_stores_what_a_truncated_blf_holds_and_exits_1(demo_database: str, full_bus: Path,
                                                           tmp_path: Path) -> None:
    want, _ = by_cantools(truncated(full_bus, 0.5), feeder_id=1)
    code, summary, err = replay_cli(truncated(full_bus, 0.5), demo_database, tmp_path)
    assert code == 1 and summary["sink"]["stored"] == len(want) > 0
    assert err.splitlines()[-1] == "plugwatch: incomplete: the log could not be read to its end"


@pytest.mark.parametrize("content", [b"", b"LOGG", b"not a BLF file at all" * 10,
                                     b"LOGG" + bytes(200)], ids=["empty", "short", "text",
                                                                  "zeros"])
def test_cli_refuses_a_blf_it_cannot_open_in_one_line(demo_database: str, tmp_path: Path,
                                                      content: bytes) -> None:
    path = tmp_path / "broken.blf"
    path.write_bytes(content)
    code, out, err = run_cli(["replay", str(path), "--speed", "0"],
                             database_url=demo_database)
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "broken.blf" in err, err


def test_the_collector_is_as_it_was_after_a_replay(full_bus: Path) -> None:
    thresholds, frozen = gc.get_threshold(), gc.get_freeze_count()
    replay(full_bus, speed=0)
    with pytest.raises(AdapterConfigError):
        replay(full_bus.with_name("missing.blf"), speed=0)
    assert (gc.get_threshold(), gc.get_freeze_count()) == (thresholds, frozen)


# ------------------------------------------------------------ the decoding process (speed 0)


DECODER = "plugwatch replay decoder"
"""The name the decoding process goes by (``multiprocessing.active_children``)"""


def decoders() -> list[Any]:
    return [p for p in multiprocessing.active_children() if p.name.startswith(DECODER)]


@pytest.fixture(scope="module")
def long_bus(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A BLF far longer than the pipe between the processes holds, in batches of 100: the
    decoding process is still at work when the first batch is stored."""
    path = tmp_path_factory.mktemp("long") / "long-bus.blf"
    with can.BLFWriter(path) as writer:
        for msg in random_frames(60_000, seed=5, ts=T0):
            writer.on_message_received(msg)
    return path


SMALL = AdapterOptions(batch_size=100)


class Watching(ListSink):
    """Keeps the readings, and what each batch arrived as and which decoders were running."""

    def __init__(self) -> None:
        super().__init__()
        self.kinds: list[type] = []
        self.running: list[int] = []

    def __call__(self, readings: Sequence[Reading]) -> None:
        self.kinds.append(type(readings))
        self.running.append(len(decoders()))
        super().__call__(readings)


def test_an_unpaced_replay_decodes_in_a_second_process(long_bus: Path) -> None:
    """Batches arrive as columns from a decoding process running beside this one; the
    readings and counters are those of decoding here, frame by frame; none is left running."""
    want, reference = by_cantools(long_bus)
    got = Watching()
    counters = ReplayAdapter(got, SMALL, path=long_bus, can_config=config(), speed=0).run()
    assert list(got) == want and len(got.kinds) > 100
    assert set(got.kinds) == {ReadingColumns} and got.running[0] == 1
    assert [counters[k] for k in BAD_KINDS] == [reference[k] for k in BAD_KINDS]
    assert counters["emitted"] == counters["received"] == len(want)
    assert not decoders()


class Killing(ListSink):
    """Kills the decoding process once the first batch is in."""

    def __call__(self, readings: Sequence[Reading]) -> None:
        if not self:
            for process in decoders():
                assert process.pid is not None
                os.kill(process.pid, signal.SIGKILL)
        super().__call__(readings)


def test_a_decoding_process_that_dies_ends_the_replay_with_an_error(long_bus: Path) -> None:
    """No hang and no silent end: an error naming the file and the exit code, and every
    batch the process sent before it died is stored, in order."""
    want, _ = by_cantools(long_bus)
    got = Killing()
    adapter = ReplayAdapter(got, SMALL, path=long_bus, can_config=config(), speed=0)
    with pytest.raises(AdapterError, match=r"^replay: long-bus\.blf: the decoding process "
                                           r"ended unexpectedly \(exit code -9\)$"):
        adapter.run()
    assert 0 < len(got) < len(want) and list(got) == want[:len(got)]
    assert adapter.counters["emitted"] == len(got)
    assert not decoders()


class BreaksOnItsSecondBatch(ReplayAdapter):
    """A replay whose decoding fails on the second batch (in the decoding process), before
    decoding it (``decodes_first``: once it is decoded, not yet sent)."""

    decodes_first = False

    def _receive_unpaced(self) -> list[Reading] | None:
        self.calls = getattr(self, "calls", 0) + 1
        breaks = self.calls == 2
        got = super()._receive_unpaced() if self.decodes_first or not breaks else None
        if breaks:
            raise RuntimeError("the DBC said no")
        return got


def test_a_decoding_failure_ends_the_replay_naming_it(long_bus: Path) -> None:
    want, _ = by_cantools(long_bus)
    got = ListSink()
    adapter = BreaksOnItsSecondBatch(got, SMALL, path=long_bus, can_config=config(), speed=0)
    with pytest.raises(AdapterError, match=r"^replay: long-bus\.blf: decoding failed: "
                                           r"RuntimeError: the DBC said no$"):
        adapter.run()
    assert len(got) in (100, 101) and list(got) == want[:len(got)]  # the first batch: 100
    assert not decoders()  # readings, or 101 when its last frame carried two


def test_stopping_an_unpaced_replay_stops_its_decoding_process(long_bus: Path) -> None:
    stop = threading.Event()

    class Stopping(ListSink):
        def __call__(self, readings: Sequence[Reading]) -> None:
            stop.set()
            super().__call__(readings)

    want, _ = by_cantools(long_bus)
    got = Stopping()
    counters = ReplayAdapter(got, SMALL, path=long_bus, can_config=config(), speed=0).run(stop)
    assert 0 < len(got) < len(want) and list(got) == want[:len(got)]
    assert counters["emitted"] == len(got) and counters["frames"] < 60_000
    assert not decoders()


ORPHAN_SCRIPT = """
import os, signal, sys
from adapters.replay import ReplayAdapter
from adapters.base import AdapterOptions
from adapters.can import DEMO_SIGNALS

def sink(readings):
    import multiprocessing
    (decoder,) = [p for p in multiprocessing.active_children() if p.name.startswith({name!r})]
    print(decoder.pid, flush=True)
    os.kill(os.getpid(), signal.SIGKILL)

ReplayAdapter(sink, AdapterOptions(batch_size=100), path=sys.argv[1], speed=0,
              can_config={{"feeder_id": 3, "interface": "virtual", "signals": DEMO_SIGNALS}}).run()
"""


def ended(pid: int) -> bool:
    """Gone, or a zombie nobody has reaped yet (it runs no more either way)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] in "ZX"
    except (FileNotFoundError, IndexError):
        return True


def test_a_decoding_process_ends_when_the_storing_process_is_killed(long_bus: Path) -> None:
    """SIGKILL of the replaying process leaves no decoder reading on: its next send finds
    the pipe closed and it ends."""
    script = ORPHAN_SCRIPT.format(name=DECODER)
    done = subprocess.run([sys.executable, "-c", script, str(long_bus)], capture_output=True,
                          text=True, timeout=60, cwd=Path(__file__).resolve().parents[1])
    assert done.returncode == -signal.SIGKILL, done.stderr
    pid = int(done.stdout.split()[0])
    deadline = time.monotonic() + 10
    while not ended(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert ended(pid)


def test_a_sink_refusing_a_batch_leaves_no_decoding_process(long_bus: Path) -> None:
    """The sink refusing a batch (a feeder that does not exist) ends the replay, and the
    flush on the way out refuses it again: the transport is closed all the same, and the
    decoding process ended, not left blocked on the pipe."""

    def refusing(readings: Sequence[Reading]) -> None:
        raise AdapterConfigError("feeder_id: unknown feeder 3")

    adapter = ReplayAdapter(refusing, SMALL, path=long_bus, can_config=config(), speed=0)
    with pytest.raises(AdapterConfigError, match="unknown feeder 3"):
        adapter.run()
    assert not decoders()


def test_running_a_finished_replay_again_reads_nothing_and_counts_no_error(
        long_bus: Path) -> None:
    got = ListSink()
    adapter = ReplayAdapter(got, SMALL, path=long_bus, can_config=config(), speed=0)
    first = dict(adapter.run())
    assert dict(adapter.run()) == first and first["frames"] == 60_000
    assert not first.get("log_read_errors")


class BreaksAfterItsSecondBatch(BreaksOnItsSecondBatch):
    decodes_first = True


def test_a_decoding_failure_keeps_the_counts_of_its_batch(long_bus: Path) -> None:
    """What the failing batch counted (frames read, readings decoded) reaches the storing
    process, as it would in one process; only the first batch was stored."""
    got = ListSink()
    adapter = BreaksAfterItsSecondBatch(got, SMALL, path=long_bus, can_config=config(),
                                        speed=0)
    with pytest.raises(AdapterError, match="decoding failed: RuntimeError: the DBC said no"):
        adapter.run()
    counters = adapter.counters
    assert counters["emitted"] == len(got) in (100, 101)
    assert 200 <= counters["readings_decoded"] <= 202
    want, _ = by_cantools(long_bus)
    assert list(got) == want[:len(got)]
