"""Log replay: traffic recorded by python-can's own writers (``can.Logger``) from a ``virtual``
bus while the live adapter listens replays to the same readings, in every format python-can
writes, compressed too; pacing at the recorded speed, faster, or as fast as possible."""

from __future__ import annotations

import gzip
import json
import math
import shutil
import struct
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

from adapters import AdapterConfigError, AdapterOptions, Reading, adapter_class
from adapters.can import DEMO_SIGNALS, CanAdapter
from adapters.replay import MAX_GAP_S, ReplayAdapter, open_log
from served import run_cli
from service.demo import seed_demo
from service.runtime import build_runtime
from service.settings import Settings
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
