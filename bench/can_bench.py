"""Sustained CAN ingest: a full 1 Mbit/s classic CAN load through decode into the real pipeline.

A sender thread offers the demo drive's and transducers' frames (TPDO1, TPDO2, reactor and plug
pressure in turn: DLC 8, 6, 8, 8) on a python-can ``virtual`` bus at 8,000 frames/s — a
1 Mbit/s bus at its limit, by the frame-length arithmetic in the report — for 60 s (``--quick``:
5 s). :class:`adapters.can.CanAdapter` receives them on its own bus instance, decodes them with
the shipped DBC and hands them through :class:`service.sinks.PipelineSink` to the service's
:class:`service.ingest.IngestPipeline` on a temporary SQLite database (migrated, demo feeder
seeded), once as constructed bare and once with the alarm engine hooked in as ``plugwatch
serve`` runs it.

The adapter's receive queue is bounded (``--rx-queue`` frames, as a kernel socket buffer is):
a frame that finds it full is lost and counted, so "lost" is real. Reported: frames offered,
lost, decoded and their rate, readings stored, the largest backlog, how long the backlog took to
drain after the sender stopped, the age of the oldest reading of each batch at commit, and CPU
(process, adapter thread, sender thread, as a share of one core). The target: decode at the
full offered rate with nothing lost.

Writes ``can_bench.csv`` and ``can_bench.md`` to ``--out`` (default ``docs/benchmarks``)::

    python bench/can_bench.py [--quick] [--out DIR] [--rate FPS] [--seconds S] [--rx-queue N]
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import math
import os
import platform
import sqlite3
import statistics
import struct
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from uuid import uuid4

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # run as ``python bench/can_bench.py``
    sys.path.insert(0, str(REPO_ROOT))

import can  # noqa: E402
import cantools  # noqa: E402
from sqlalchemy import func, select  # noqa: E402

from adapters import AdapterOptions, Reading  # noqa: E402
from adapters.can import DEMO_SIGNALS, CanAdapter  # noqa: E402
from core.channels import SOURCE_CODE  # noqa: E402
from service.db import make_engine, upgrade  # noqa: E402
from service.demo import DEMO_FEEDER, seed_demo  # noqa: E402
from service.runtime import build_runtime  # noqa: E402
from service.settings import Settings  # noqa: E402
from service.sinks import PipelineSink  # noqa: E402
from service.tables import FeederRow, ReadingRow  # noqa: E402

DEFAULT_OUT = REPO_ROOT / "docs" / "benchmarks"
STEM = "can_bench"
RATE_FPS = 8_000.0
SECONDS = 60.0
QUICK_SECONDS = 5.0
RX_QUEUE = 2_000
"""Frames the adapter's receive queue holds: 0.25 s at the full rate [-]"""
BITRATE = 1_000_000
DRAIN_TIMEOUT_S = 30.0
SAMPLE_S = 0.05
"""How often the sender samples the backlog [s]"""
MIX = (("DRIVE_TPDO1", 0x181, 8), ("DRIVE_TPDO2", 0x281, 6), ("PT_REACTOR", 0x3A1, 8),
       ("PT_PLUG", 0x3A2, 8))
READINGS_PER_FRAME = (2, 1, 1, 1)
"""Readings each frame of the mix carries (TPDO1 has torque and speed)"""


# ------------------------------------------------------------------------------ frames


def frame_bits(dlc: int, stuffed: bool) -> int:
    """Bits one classic CAN frame with an 11-bit ID occupies, interframe space included.

    SOF, ID, RTR, IDE, r0, DLC, data, CRC: 34 + 8·DLC bits, which bit stuffing can lengthen by
    one bit in four at worst; then CRC delimiter, ACK slot and delimiter, EOF and IFS: 13.
    """
    stuffable = 34 + 8 * dlc
    return stuffable + 13 + ((stuffable - 1) // 4 if stuffed else 0)


def expected_readings(frame_count: int) -> int:
    cycles, rest = divmod(frame_count, len(MIX))
    return cycles * sum(READINGS_PER_FRAME) + sum(READINGS_PER_FRAME[:rest])


def frames(count: int) -> list[can.Message]:
    """``count`` cycles of the mix at the demo feeder's normal operating point, varying."""
    out = []
    for i in range(count):
        wobble = (i % 11) - 5
        out += [can.Message(arbitration_id=0x181, is_extended_id=False,
                            data=struct.pack("<Hhi", 0x0627, 156 + wobble, 1194 + wobble)),
                can.Message(arbitration_id=0x281, is_extended_id=False,
                            data=struct.pack("<hI", 550 + wobble, 560_000)),
                can.Message(arbitration_id=0x3A1, is_extended_id=False,
                            data=struct.pack("<ihBB", 27_300 + 10 * wobble, 600, 0, i % 256)),
                can.Message(arbitration_id=0x3A2, is_extended_id=False,
                            data=struct.pack("<ihBB", 236_000 + 50 * wobble, 600, 0, i % 256))]
    return out


# ------------------------------------------------------------------------------ threads


@dataclass
class Sender:
    """Offers frames at ``rate_fps`` for ``seconds``; a frame the full queue refuses is lost."""

    bus: can.BusABC
    rate_fps: float
    seconds: float
    adapter: CanAdapter
    offered: int = 0
    lost: int = 0
    max_backlog: int = 0
    cpu_s: float = 0.0
    elapsed_s: float = 0.0

    def run(self) -> None:
        cycle = frames(100)
        start = time.perf_counter()
        next_sample = start
        while (now := time.perf_counter()) - start < self.seconds:
            due = int((now - start) * self.rate_fps)
            while self.offered < due:
                self._send(cycle[self.offered % len(cycle)])
            if now >= next_sample:
                self.max_backlog = max(self.max_backlog, backlog(self.adapter))
                next_sample = now + SAMPLE_S
            time.sleep(0.0005)
        self.elapsed_s = time.perf_counter() - start
        self.cpu_s = time.thread_time()

    def _send(self, msg: can.Message) -> None:
        self.offered += 1
        try:
            self.bus.send(msg, timeout=0)
        except can.CanOperationError:
            self.lost += 1


def backlog(adapter: CanAdapter) -> int:
    queue = getattr(adapter.bus, "queue", None)
    return queue.qsize() if queue is not None else 0


@dataclass
class TimedSink:
    """The real sink, timed: ingest duration and the oldest reading's age at commit."""

    inner: PipelineSink
    ingest_s: list[float] = field(default_factory=list)
    age_s: list[float] = field(default_factory=list)

    def __call__(self, readings: Sequence[Reading]) -> None:
        start = time.perf_counter()
        self.inner(readings)
        self.ingest_s.append(time.perf_counter() - start)
        self.age_s.append(time.time() - min(r.time for r in readings).timestamp())


@dataclass
class AdapterThread:
    adapter: CanAdapter
    stop: threading.Event = field(default_factory=threading.Event)
    cpu_s: float = 0.0

    def run(self) -> None:
        self.adapter.run(self.stop)
        self.cpu_s = time.thread_time()


# ------------------------------------------------------------------------------- run


@dataclass(frozen=True)
class Config:
    quick: bool
    out_dir: Path
    rate_fps: float
    seconds: float
    rx_queue: int


@dataclass
class Result:
    pipeline: str
    seconds: float
    offered_fps: float
    offered: int
    lost: int
    decoded: int
    decoded_fps: float
    readings_expected: int
    readings_stored: int
    readings_derived: int
    rejected: int
    max_backlog: int
    drain_s: float
    age_p50_ms: float
    age_p99_ms: float
    age_max_ms: float
    ingest_p50_ms: float
    ingest_max_ms: float
    batches: int
    cpu_process_pct: float
    cpu_adapter_pct: float
    cpu_sender_pct: float

    @property
    def passed(self) -> bool:
        return (self.lost == 0 and self.decoded == self.offered and self.rejected == 0
                and self.readings_stored == self.readings_expected)


def database(tmp: Path) -> tuple[str, int]:
    url = f"sqlite:///{tmp / 'bench.db'}"
    upgrade(url)
    runtime = build_runtime(Settings(database_url=url, data_dir=tmp))
    seed_demo(runtime)
    runtime.close()
    with make_engine(url).connect() as conn:
        feeder_id = conn.execute(select(FeederRow.id).where(FeederRow.name == DEMO_FEEDER))
        return url, int(feeder_id.scalar_one())


def stored(url: str, feeder_id: int, source: str) -> int:
    with make_engine(url).connect() as conn:
        n = conn.execute(select(func.count()).select_from(ReadingRow).where(
            ReadingRow.feeder_id == feeder_id, ReadingRow.source == SOURCE_CODE[source]))
        return int(n.scalar_one())


def run_one(cfg: Config, alarms: bool) -> Result:
    with tempfile.TemporaryDirectory() as folder:
        url, feeder_id = database(Path(folder))
        runtime = build_runtime(Settings(database_url=url, data_dir=Path(folder)), alarms=alarms)
        sink = TimedSink(runtime.sink())
        channel = f"bench-{uuid4().hex}"
        adapter = CanAdapter(sink, AdapterOptions(), config={
            "feeder_id": feeder_id, "interface": "virtual", "channel": channel,
            "signals": DEMO_SIGNALS, "bus_options": {"rx_queue_size": cfg.rx_queue}})
        worker = AdapterThread(adapter)
        return drive(cfg, url, feeder_id, sink, worker, "service + alarm engine" if alarms
                     else "service ingest")


def drive(cfg: Config, url: str, feeder_id: int, sink: TimedSink, worker: AdapterThread,
          name: str) -> Result:
    adapter = worker.adapter
    receiver = threading.Thread(target=worker.run, name="adapter")
    receiver.start()
    while adapter.bus is None:
        time.sleep(0.01)
    cpu0 = time.process_time()
    with can.Bus(interface="virtual", channel=adapter.config.resolved_channel) as bus:
        sender = Sender(bus, cfg.rate_fps, cfg.seconds, adapter)
        thread = threading.Thread(target=sender.run, name="sender")
        start = time.perf_counter()
        thread.start()
        thread.join()
        drain_s = drain(adapter, sender.offered - sender.lost)
        decoded_s = time.perf_counter() - start
    worker.stop.set()
    receiver.join()
    cpu_s = time.process_time() - cpu0
    return result(name, cfg, sender, worker, sink, url, feeder_id, drain_s, decoded_s, cpu_s)


def drain(adapter: CanAdapter, delivered: int) -> float:
    start = time.perf_counter()
    while adapter.counters["frames"] < delivered and time.perf_counter() - start < \
            DRAIN_TIMEOUT_S:
        time.sleep(0.001)
    return time.perf_counter() - start


def result(name: str, cfg: Config, sender: Sender, worker: AdapterThread, sink: TimedSink,
           url: str, feeder_id: int, drain_s: float, decoded_s: float, cpu_s: float) -> Result:
    counters = worker.adapter.counters
    ages, ingest = sorted(sink.age_s), sink.ingest_s
    return Result(
        pipeline=name, seconds=sender.elapsed_s, offered_fps=sender.offered / sender.elapsed_s,
        offered=sender.offered, lost=sender.lost, decoded=counters["frames"],
        decoded_fps=counters["frames"] / decoded_s,
        readings_expected=expected_readings(sender.offered),
        readings_stored=stored(url, feeder_id, "can"),
        readings_derived=stored(url, feeder_id, "drive"),
        rejected=sink.inner.counters["rejected"], max_backlog=sender.max_backlog,
        drain_s=drain_s, age_p50_ms=1e3 * statistics.median(ages),
        age_p99_ms=1e3 * ages[min(len(ages) - 1, math.ceil(0.99 * len(ages)) - 1)],
        age_max_ms=1e3 * ages[-1], ingest_p50_ms=1e3 * statistics.median(ingest),
        ingest_max_ms=1e3 * max(ingest), batches=counters["batches"],
        cpu_process_pct=100 * cpu_s / decoded_s, cpu_adapter_pct=100 * worker.cpu_s / decoded_s,
        cpu_sender_pct=100 * sender.cpu_s / sender.elapsed_s)


# ------------------------------------------------------------------------------ report


def bus_load() -> dict[str, float]:
    """Frames/s a 1 Mbit/s bus carries with this mix, without and with worst-case stuffing."""
    nominal = statistics.mean(frame_bits(dlc, False) for _, _, dlc in MIX)
    worst = statistics.mean(frame_bits(dlc, True) for _, _, dlc in MIX)
    return {"bits_nominal": nominal, "bits_worst": worst, "fps_nominal": BITRATE / nominal,
            "fps_worst": BITRATE / worst}


def print_table(results: list[Result]) -> None:
    for r in results:
        print(f"{r.pipeline:24s} offered {r.offered_fps:7.0f}/s  decoded {r.decoded_fps:7.0f}/s"
              f"  lost {r.lost}  stored {r.readings_stored}  backlog ≤ {r.max_backlog}"
              f"  age p99 {r.age_p99_ms:.0f} ms  adapter CPU {r.cpu_adapter_pct:.0f} %"
              f"  {'PASS' if r.passed else 'FAIL'}")


def write_csv(results: list[Result], path: Path) -> None:
    rows = [asdict(r) | {"passed": r.passed} for r in results]
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: f"{v:.4g}" if isinstance(v, float) else v
                             for k, v in row.items()})


def markdown(results: list[Result], cfg: Config, started: dt.datetime) -> str:
    load = bus_load()
    lines = [
        "# CAN ingest benchmark", "",
        f"Run {started:%Y-%m-%d %H:%M} UTC with `python bench/can_bench.py"
        f"{' --quick' if cfg.quick else ''}` ({cfg.seconds:g} s per pipeline, "
        f"{cfg.rate_fps:,.0f} frames/s offered, receive queue {cfg.rx_queue:,} frames). "
        "Written by the benchmark; do not edit.", "",
        f"The mix (TPDO1, TPDO2, reactor and plug pressure: DLC 8, 6, 8, 8) averages "
        f"{load['bits_nominal']:.1f} bits a frame unstuffed and {load['bits_worst']:.1f} with "
        f"worst-case bit stuffing, so a 1 Mbit/s bus carries {load['fps_worst']:,.0f} to "
        f"{load['fps_nominal']:,.0f} of these frames a second: {cfg.rate_fps:,.0f}/s is the "
        "bus at its limit. Each frame is decoded by the shipped DBC (1.25 readings a frame) "
        "and stored by the service's ingest pipeline in SQLite, one transaction per batch.", "",
        "| pipeline | offered [frames/s] | lost | decoded [frames/s] | readings stored / "
        "expected | "
        "derived screw torque | max backlog [frames] | drain [s] | oldest reading at commit "
        "p50 / p99 / max [ms] | ingest per batch p50 / max [ms] | CPU process / adapter / "
        "sender [% of a core] | target |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
    for r in results:
        lines.append(
            f"| {r.pipeline} | {r.offered_fps:,.0f} | {r.lost} | {r.decoded_fps:,.0f} | "
            f"{r.readings_stored:,} / {r.readings_expected:,} | {r.readings_derived:,} | "
            f"{r.max_backlog:,} | "
            f"{r.drain_s:.2f} | {r.age_p50_ms:.0f} / {r.age_p99_ms:.0f} / {r.age_max_ms:.0f} | "
            f"{r.ingest_p50_ms:.1f} / {r.ingest_max_ms:.1f} | {r.cpu_process_pct:.0f} / "
            f"{r.cpu_adapter_pct:.0f} / {r.cpu_sender_pct:.0f} | "
            f"{'met' if r.passed else 'missed'} |")
    lines += ["", *notes(), "", machine()]
    return "\n".join(lines) + "\n"


def notes() -> list[str]:
    return [
        "- *lost*: frames the bounded receive queue refused (the sender counts them); "
        "*decoded*: frames the adapter took off the bus over the sending time plus the drain.",
        "- *oldest reading at commit*: wall time from the oldest reading of a batch to the end "
        "of its ingest transaction — the adapter flushes every 500 readings or 0.2 s.",
        "- *derived screw torque*: readings the pipeline computes from motor_torque_pct "
        "through the feeder's drive (source `drive`).",
        "- The adapter thread does receive, decode, batching and ingest; the sender thread "
        "shares the interpreter lock with it, which a real bus (the kernel, another process) "
        "would not. CPU is thread time over wall time.",
        "- The virtual bus does not model arbitration or bit timing; the frame rate stands for "
        "the load. On socketcan the queue is the socket's receive buffer (SO_RCVBUF, "
        "`net.core.rmem_default`)."]


def machine() -> str:
    return (f"Machine: {platform.machine()}, {_cpu_model()}, {os.cpu_count() or 1} cores; "
            f"Python {platform.python_version()}, python-can "
            f"{can.__version__}, cantools {cantools.__version__}, SQLite "
            f"{sqlite3.sqlite_version}.")


def _cpu_model() -> str:
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.processor() or "unknown CPU"
    names = [line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")]
    return names[0] if names else platform.processor() or "unknown CPU"


# -------------------------------------------------------------------------------- main


def parse_args(argv: list[str] | None) -> Config:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help=f"{QUICK_SECONDS:g} s a pipeline")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--rate", type=float, default=RATE_FPS, help="frames/s offered")
    parser.add_argument("--seconds", type=float, default=None, help="sending time a pipeline")
    parser.add_argument("--rx-queue", type=int, default=RX_QUEUE, help="receive queue [frames]")
    args = parser.parse_args(argv)
    seconds = args.seconds or (QUICK_SECONDS if args.quick else SECONDS)
    return Config(args.quick, args.out, args.rate, seconds, args.rx_queue)


def main(argv: list[str] | None = None) -> int:
    cfg = parse_args(argv)
    started = dt.datetime.now(dt.UTC)
    results = [run_one(cfg, alarms) for alarms in (False, True)]
    print_table(results)
    cfg.out_dir.mkdir(parents=True, exist_ok=True)
    write_csv(results, cfg.out_dir / f"{STEM}.csv")
    (cfg.out_dir / f"{STEM}.md").write_text(markdown(results, cfg, started))
    print(f"wrote {STEM}.csv, {STEM}.md to {cfg.out_dir}")
    return 0 if all(r.passed for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
