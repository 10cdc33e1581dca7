"""Replay of a full-bus ``.blf`` recording into SQLite, against python-can's reader alone.

Writes a recording with python-can's ``BLFWriter`` the way a plant's logger would: 8,000
frames/s — a 1 Mbit/s classic CAN bus at its limit (see ``can_bench``) — of the demo drive's
and transducers' frames (TPDO1, TPDO2, reactor and plug pressure) with a fifth of the bus
unmapped (J1939 EEC1, in the DBC but not mapped, and a CANopen heartbeat the DBC does not
know), ``--frames`` frames in all (default 1,000,000: 125 s of bus; ``--quick``: 200,000).

Then, in one run on one file: python-can's ``BLFReader`` iterating it alone (the baseline);
``plugwatch replay``'s path (``ReplayAdapter`` at speed 0 with its progress bar, through
``PipelineSink`` into the service's one ingest pipeline on a fresh SQLite database) with the
alarm engine off and on. At speed 0 the replay reads and decodes in a second process while
this one stores (adapters/replay.py): it is judged on the wall clock, how long a plant waits,
against the reader's wall clock in the same run; the CPU of both processes is reported beside
it. Reported: frames/s, the ratio to the reader, readings stored against those expected, and
the batch count.

Writes ``replay_bench.csv`` and ``replay_bench.md`` to ``--out`` (default
``docs/benchmarks``)::

    python bench/replay_bench.py [--quick] [--frames N] [--rounds N] [--out DIR] [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import csv
import datetime as dt
import pstats
import resource
import struct
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # run as ``python bench/replay_bench.py``
    sys.path.insert(0, str(REPO_ROOT))

import can  # noqa: E402

from adapters.base import AdapterOptions  # noqa: E402
from adapters.can import DEMO_SIGNALS  # noqa: E402
from adapters.replay import ReplayAdapter  # noqa: E402
from bench.can_bench import database, machine, stored  # noqa: E402
from service.runtime import build_runtime  # noqa: E402
from service.settings import Settings  # noqa: E402

DEFAULT_OUT = REPO_ROOT / "docs" / "benchmarks"
STEM = "replay_bench"
RATE_FPS = 8_000
FRAMES = 1_000_000
QUICK_FRAMES = 200_000
CYCLE = 10
"""Frames in one cycle of the bus: two of each mapped frame, EEC1 and a heartbeat [-]"""
READINGS_PER_CYCLE = 2 * (2 + 1 + 1 + 1)
"""TPDO1 carries torque and speed; TPDO2, reactor and plug pressure one reading each [-]"""
ROUNDS = 2
PROFILED_FRAMES = 200_000
TARGET_FPS = 150_000.0
TARGET_RATIO = 1 / 3


# --------------------------------------------------------------------------- recording


def cycle(i: int) -> list[can.Message]:
    """One cycle of the bus at the demo feeder's operating point, its values varying."""
    wobble = (i % 11) - 5
    mapped = [
        can.Message(arbitration_id=0x181, is_extended_id=False,
                    data=struct.pack("<Hhi", 0x0627, 156 + wobble, 1194 + wobble)),
        can.Message(arbitration_id=0x281, is_extended_id=False,
                    data=struct.pack("<hI", 550 + wobble, 560_000)),
        can.Message(arbitration_id=0x3A1, is_extended_id=False,
                    data=struct.pack("<ihBB", 27_300 + 10 * wobble, 600, 0, i % 256)),
        can.Message(arbitration_id=0x3A2, is_extended_id=False,
                    data=struct.pack("<ihBB", 236_000 + 50 * wobble, 600, 0, i % 256))]
    unmapped = [can.Message(arbitration_id=0x0CF00400, is_extended_id=True, data=bytes(8)),
                can.Message(arbitration_id=0x701, is_extended_id=False, data=b"\x05")]
    return mapped[:2] + unmapped[:1] + mapped[2:] + mapped + unmapped[1:]


def write_recording(path: Path, frames: int, start_s: float) -> None:
    """``frames`` frames at RATE_FPS from ``start_s``, as python-can's BLF writer writes."""
    with can.BLFWriter(path) as writer:
        for i, msg in enumerate(_bus(frames)):
            msg.timestamp = start_s + i / RATE_FPS
            writer.on_message_received(msg)


def _bus(frames: int) -> Iterator[can.Message]:
    n = 0
    for i in range((frames + CYCLE - 1) // CYCLE):
        for msg in cycle(i):
            if n == frames:
                return
            yield msg
            n += 1


def expected_readings(frames: int) -> int:
    whole, rest = divmod(frames, CYCLE)
    per_frame = [2, 1, 0, 1, 1, 2, 1, 1, 1, 0]  # the order of cycle()
    return whole * READINGS_PER_CYCLE + sum(per_frame[:rest])


# ----------------------------------------------------------------------------- runs


@dataclass
class Result:
    run: str
    frames: int
    seconds: float
    frames_per_s: float
    ratio_to_reader: float
    cpu_s: float
    """CPU time over the run, the replay's decoding process included [s]"""
    frames_per_cpu_s: float
    cpu_ratio_to_reader: float
    readings_expected: int
    readings_stored: int
    batches: int

    @property
    def passed(self) -> bool:
        if self.run == "BLFReader alone":
            return True
        return (self.readings_stored == self.readings_expected
                and self.frames_per_s >= TARGET_FPS and self.ratio_to_reader >= TARGET_RATIO)


def read_alone(path: Path) -> tuple[int, float, float]:
    """Frames, wall seconds, CPU seconds."""
    start, cpu = time.perf_counter(), time.process_time()
    with can.BLFReader(path) as reader:
        n = sum(1 for _ in reader)
    return n, time.perf_counter() - start, time.process_time() - cpu


def replay(path: Path, alarms: bool, profile: cProfile.Profile | None,
           batch_size: int | None = None) -> tuple[int, float, float, int, int, int]:
    """Frames, wall and CPU seconds, readings stored, readings decoded, batches."""
    with tempfile.TemporaryDirectory() as folder:
        url, feeder_id = database(Path(folder))
        runtime = build_runtime(Settings(database_url=url, data_dir=Path(folder)),
                                alarms=alarms)
        options = AdapterOptions(batch_size=batch_size) if batch_size else None
        adapter = ReplayAdapter(runtime.sink(), options, path=path, speed=0, progress=True,
                                can_config={"feeder_id": feeder_id, "interface": "virtual",
                                            "signals": DEMO_SIGNALS})
        start, cpu = time.perf_counter(), cpu_seconds()
        if profile is not None:
            profile.enable()
        counters = adapter.run()  # its decoding process has ended and been waited for
        if profile is not None:
            profile.disable()
        seconds, cpu_s = time.perf_counter() - start, cpu_seconds() - cpu
        runtime.close()
        return (counters["frames"], seconds, cpu_s, stored(url, feeder_id, "replay"),
                counters["readings_decoded"], counters["batches"])


def cpu_seconds() -> float:
    """CPU time of this process and of its children waited for (the decoding process) [s]."""
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


def run(path: Path, frames: int, rounds: int) -> list[Result]:
    """Each run ``rounds`` times, interleaved; the fastest round of each counts (the machine
    is shared: a slow round says more about the neighbours than about the code)."""
    best: dict[str, Result] = {}
    for _ in range(rounds):
        read, reader_s, reader_cpu_s = read_alone(path)
        assert read == frames, (read, frames)
        keep(best, Result("BLFReader alone", read, reader_s, read / reader_s, 1.0,
                          reader_cpu_s, read / reader_cpu_s, 1.0, 0, 0, 0))
        for alarms in (False, True):
            n, seconds, cpu_s, got, decoded, batches = replay(path, alarms, None)
            assert decoded == expected_readings(frames), (decoded, expected_readings(frames))
            keep(best, Result("replay, alarms on" if alarms else "replay, alarms off", n,
                              seconds, n / seconds, 0.0, cpu_s, n / cpu_s, 0.0,
                              expected_readings(frames), got, batches))
    reader = best["BLFReader alone"]
    for result in best.values():
        result.ratio_to_reader = result.frames_per_s / reader.frames_per_s
        result.cpu_ratio_to_reader = result.frames_per_cpu_s / reader.frames_per_cpu_s
    return list(best.values())


def keep(best: dict[str, Result], result: Result) -> None:
    if result.run not in best or result.seconds < best[result.run].seconds:
        best[result.run] = result


# ---------------------------------------------------------------------- batch size

BATCH_SIZES = (500, 2_500, 10_000)
"""Readings a replay hands the pipeline at a time: the adapters' default, and up to the
pipeline's limit (MAX_BATCH_READINGS, the replay's default) [-]"""


def batch_sweep(path: Path) -> dict[tuple[bool, int], float]:
    """Frames per CPU second at each batch size, alarms off and on."""
    frames = {}
    for alarms in (False, True):
        for size in BATCH_SIZES:
            n, _, cpu_s, _, _, _ = replay(path, alarms, None, size)
            frames[(alarms, size)] = n / cpu_s
    return frames


# ------------------------------------------------------------------------- profile


SHARES = (
    ("reading the file (python-can's BLFReader)", "can/io/blf.py", "__iter__"),
    ("decoding to readings (Decoder.decode_all), less the reading", "adapters/can.py",
     "decode_all"),
    ("adapter base: validation, batching", "adapters/base.py", "accept_all"),
    ("ingest pipeline: all of it", "service/ingest.py", "ingest"),
    ("… of which the alarm engine", "service/alarms/engine.py", "__call__"),
    ("… of which the rollups", "service/history/rollups.py", "__call__"),
)


def profile_shares(path: Path, alarms: bool) -> dict[str, float]:
    """Where a replay's time goes, by cProfile: share of the whole replay for each part
    (cProfile slows Python code more than C code such as SQLite: the shares are a guide)."""
    profile = cProfile.Profile()
    replay(path, alarms, profile)
    stats: dict[tuple[str, int, str], tuple[int, int, float, float, Any]] = \
        pstats.Stats(profile).stats  # type: ignore[attr-defined]
    cumulative = {(file, name): ct for (file, _, name), (_, _, _, ct, _) in stats.items()}
    total = next(ct for (file, name), ct in cumulative.items()
                 if file.endswith("adapters/base.py") and name == "run")

    def cum(suffix: str, name: str) -> float:
        return sum(ct for (file, fn), ct in cumulative.items()
                   if file.endswith(suffix) and fn == name)

    shares = {label: cum(suffix, name) for label, suffix, name in SHARES}
    shares[SHARES[1][0]] -= shares[SHARES[0][0]]
    shares["SQLite calls (within the pipeline, hooks included)"] = sum(
        tt for (file, _, name), (_, _, tt, _, _) in stats.items()
        if file == "~" and "sqlite3" in name)
    return {label: 100 * seconds / total for label, seconds in shares.items()}


# ---------------------------------------------------------------------------- report


def print_table(results: list[Result]) -> None:
    for r in results:
        print(f"{r.run:20s} {r.frames:>9,} frames in {r.seconds:6.2f} s ({r.cpu_s:6.2f} s CPU)"
              f"  {r.frames_per_s:>9,.0f} frames/s ({r.frames_per_cpu_s:>9,.0f} per CPU s)  "
              f"{r.ratio_to_reader:5.2f} × the reader ({r.cpu_ratio_to_reader:4.2f} by CPU)  "
              f"stored {r.readings_stored:,} / {r.readings_expected:,}  "
              f"{'PASS' if r.passed else 'FAIL'}")


def write_csv(results: list[Result], path: Path) -> None:
    rows = [asdict(r) | {"passed": r.passed} for r in results]
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: f"{v:.4g}" if isinstance(v, float) else v
                             for k, v in row.items()})


def markdown(results: list[Result], frames: int, quick: bool, started: dt.datetime,
             file_bytes: int, rounds: int, shares: dict[bool, dict[str, float]],
             sweep: dict[tuple[bool, int], float]) -> str:
    lines = [
        "# Replay benchmark", "",
        f"Run {started:%Y-%m-%d %H:%M} UTC with `python bench/replay_bench.py"
        f"{' --quick' if quick else f' --frames {frames}'}`, the fastest of {rounds} rounds of "
        "each run, interleaved. Written by the benchmark; do not edit.", "",
        f"One `.blf` recording written by python-can's `BLFWriter`: {frames:,} frames at "
        f"{RATE_FPS:,} frames/s ({frames / RATE_FPS:,.0f} s of a full 1 Mbit/s bus, "
        f"{file_bytes / 1e6:.1f} MB), 8 of every 10 frames mapped by the demo configuration "
        "(TPDO1, TPDO2, reactor and plug pressure, 1 reading a frame on average), 2 unmapped "
        "(J1939 EEC1, in the DBC; a heartbeat, not in it). The reader alone is the baseline; "
        "each replay is `plugwatch replay --speed 0`'s path (progress bar included) into a "
        "fresh SQLite database through the one ingest pipeline; it reads and decodes in a "
        "second process while the first stores, so it is judged on the wall clock against the "
        "reader's, with the CPU of both its processes beside it (one core does the reading "
        "and decoding, the other the storing).", "",
        "| run | frames | wall [s] | CPU [s] | frames/s (wall) | frames per CPU s | × the "
        "reader (wall) | × the reader (CPU) | readings stored / expected | batches | target "
        "(≥ 150k frames/s and ≥ 1/3 of the reader's, wall clock) |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
    for r in results:
        target = "baseline" if r.run == "BLFReader alone" else "met" if r.passed else "missed"
        lines.append(f"| {r.run} | {r.frames:,} | {r.seconds:.2f} | {r.cpu_s:.2f} | "
                     f"{r.frames_per_s:,.0f} | {r.frames_per_cpu_s:,.0f} | "
                     f"{r.ratio_to_reader:.2f} | {r.cpu_ratio_to_reader:.2f} | "
                     f"{r.readings_stored:,} / "
                     f"{r.readings_expected:,} | {r.batches:,} | {target} |")
    if sweep:
        lines += ["", f"Batch size (readings handed to the pipeline at a time, one transaction "
                  f"each), on the first {min(frames, PROFILED_FRAMES):,} frames, frames per "
                  "CPU second:", "", "| batch [readings] | alarms off | alarms on |",
                  "| ---: | ---: | ---: |"]
        lines += [f"| {size:,} | {sweep[(False, size)]:,.0f} | {sweep[(True, size)]:,.0f} |"
                  for size in BATCH_SIZES]
    if shares:
        lines += ["", f"Where the storing process's time goes (cProfile of one more replay "
                  f"each, of the first {min(frames, PROFILED_FRAMES):,} frames; share of its "
                  "time, waiting for the decoding process included; reading and decoding run "
                  "in that process, unprofiled; cProfile weighs Python code more than C "
                  "code):", "",
                  "| part | alarms off [%] | alarms on [%] |", "| --- | ---: | ---: |"]
        lines += [f"| {label} | {shares[False][label]:.0f} | {shares[True][label]:.0f} |"
                  for label in shares[False]]
    lines += ["", machine()]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------ main


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    parser.add_argument("--quick", action="store_true", help=f"{QUICK_FRAMES:,} frames")
    parser.add_argument("--frames", type=int, default=None, help=f"default {FRAMES:,}")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--rounds", type=int, default=ROUNDS, help="rounds of each run")
    parser.add_argument("--profile", action="store_true",
                        help="profile one more replay each and say where the time goes; "
                        "sweep the batch size")
    args = parser.parse_args(argv)
    frames = args.frames or (QUICK_FRAMES if args.quick else FRAMES)
    started = dt.datetime.now(dt.UTC)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "full-bus.blf"
        start_s = (started - dt.timedelta(days=1)).replace(microsecond=0).timestamp()
        write_recording(path, frames, start_s)
        results = run(path, frames, args.rounds)
        shares: dict[bool, dict[str, float]] = {}
        sweep: dict[tuple[bool, int], float] = {}
        if args.profile:  # on a shorter recording: cProfile triples the time
            shorter = Path(folder) / "shorter.blf"
            write_recording(shorter, min(frames, PROFILED_FRAMES), start_s)
            shares = {alarms: profile_shares(shorter, alarms) for alarms in (False, True)}
            sweep = batch_sweep(shorter)
        file_bytes = path.stat().st_size
    print_table(results)
    for alarms, parts in shares.items():
        print(f"alarms {'on' if alarms else 'off'}: " + ", ".join(
            f"{label} {share:.0f} %" for label, share in parts.items()))
    args.out.mkdir(parents=True, exist_ok=True)
    write_csv(results, args.out / f"{STEM}.csv")
    for (alarms, size), rate in sweep.items():
        print(f"batch {size:,}, alarms {'on' if alarms else 'off'}: {rate:,.0f} frames per CPU s")
    (args.out / f"{STEM}.md").write_text(markdown(results, frames, args.quick, started,
                                                  file_bytes, args.rounds, shares, sweep))
    print(f"wrote {STEM}.csv, {STEM}.md to {args.out}")
    return 0 if all(r.passed for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
