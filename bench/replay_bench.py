"""Replay of a full-bus ``.blf`` recording into SQLite, against python-can's reader alone.

Writes a recording with python-can's ``BLFWriter`` the way a plant's logger would: 8,000
frames/s — a 1 Mbit/s classic CAN bus at its limit (see ``can_bench``) — of the demo drive's
and transducers' frames (TPDO1, TPDO2, reactor and plug pressure) with a fifth of the bus
unmapped (J1939 EEC1, in the DBC but not mapped, and a CANopen heartbeat the DBC does not
know), ``--frames`` frames in all (default 1,000,000: 125 s of bus; ``--quick``: 200,000).

Then, in one run on one file: python-can's ``BLFReader`` iterating it alone (the baseline);
``plugwatch replay``'s path (``ReplayAdapter`` at speed 0 with its progress bar, through
``PipelineSink`` into the service's one ingest pipeline on a fresh SQLite database) with the
alarm engine off and on. Reported: frames/s, the ratio to the reader, readings stored against
those expected, and the batch count.

Writes ``replay_bench.csv`` and ``replay_bench.md`` to ``--out`` (default
``docs/benchmarks``)::

    python bench/replay_bench.py [--quick] [--frames N] [--out DIR] [--profile FILE]
"""

from __future__ import annotations

import argparse
import cProfile
import csv
import datetime as dt
import struct
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # run as ``python bench/replay_bench.py``
    sys.path.insert(0, str(REPO_ROOT))

import can  # noqa: E402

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
    readings_expected: int
    readings_stored: int
    batches: int

    @property
    def passed(self) -> bool:
        if self.run == "BLFReader alone":
            return True
        return (self.readings_stored == self.readings_expected
                and self.frames_per_s >= TARGET_FPS and self.ratio_to_reader >= TARGET_RATIO)


def read_alone(path: Path) -> tuple[int, float]:
    start = time.perf_counter()
    with can.BLFReader(path) as reader:
        n = sum(1 for _ in reader)
    return n, time.perf_counter() - start


def replay(path: Path, alarms: bool, profile: cProfile.Profile | None
           ) -> tuple[int, float, int, int, int]:
    """Frames, seconds, readings stored, readings expected, batches."""
    with tempfile.TemporaryDirectory() as folder:
        url, feeder_id = database(Path(folder))
        runtime = build_runtime(Settings(database_url=url, data_dir=Path(folder)),
                                alarms=alarms)
        adapter = ReplayAdapter(runtime.sink(), path=path, speed=0, progress=True,
                                can_config={"feeder_id": feeder_id, "interface": "virtual",
                                            "signals": DEMO_SIGNALS})
        start = time.perf_counter()
        if profile is not None:
            profile.enable()
        counters = adapter.run()
        if profile is not None:
            profile.disable()
        seconds = time.perf_counter() - start
        runtime.close()
        return (counters["frames"], seconds, stored(url, feeder_id, "replay"),
                counters["readings_decoded"], counters["batches"])


def run(path: Path, frames: int, profile_to: Path | None) -> list[Result]:
    read, reader_s = read_alone(path)
    assert read == frames, (read, frames)
    reader_fps = read / reader_s
    results = [Result("BLFReader alone", read, reader_s, reader_fps, 1.0, 0, 0, 0)]
    for alarms in (False, True):
        profile = cProfile.Profile() if profile_to is not None else None
        n, seconds, got, decoded, batches = replay(path, alarms, profile)
        assert decoded == expected_readings(frames), (decoded, expected_readings(frames))
        results.append(Result("replay, alarms on" if alarms else "replay, alarms off", n,
                              seconds, n / seconds, n / seconds / reader_fps,
                              expected_readings(frames), got, batches))
        if profile is not None and profile_to is not None:
            profile.dump_stats(profile_to.with_suffix(".on" if alarms else ".off"))
    return results


# ---------------------------------------------------------------------------- report


def print_table(results: list[Result]) -> None:
    for r in results:
        print(f"{r.run:20s} {r.frames:>9,} frames in {r.seconds:6.2f} s  "
              f"{r.frames_per_s:>9,.0f} frames/s  {r.ratio_to_reader:5.2f} × the reader  "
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
             file_bytes: int) -> str:
    lines = [
        "# Replay benchmark", "",
        f"Run {started:%Y-%m-%d %H:%M} UTC with `python bench/replay_bench.py"
        f"{' --quick' if quick else f' --frames {frames}'}`. Written by the benchmark; do not "
        "edit.", "",
        f"One `.blf` recording written by python-can's `BLFWriter`: {frames:,} frames at "
        f"{RATE_FPS:,} frames/s ({frames / RATE_FPS:,.0f} s of a full 1 Mbit/s bus, "
        f"{file_bytes / 1e6:.1f} MB), 8 of every 10 frames mapped by the demo configuration "
        "(TPDO1, TPDO2, reactor and plug pressure, 1 reading a frame on average), 2 unmapped "
        "(J1939 EEC1, in the DBC; a heartbeat, not in it). The reader alone is the baseline; "
        "each replay is `plugwatch replay --speed 0`'s path (progress bar included) into a "
        "fresh SQLite database through the one ingest pipeline.", "",
        "| run | frames | time [s] | frames/s | × the reader | readings stored / expected | "
        "batches | target (≥ 150k frames/s and ≥ 1/3 of the reader) |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
    for r in results:
        target = "baseline" if r.run == "BLFReader alone" else "met" if r.passed else "missed"
        lines.append(f"| {r.run} | {r.frames:,} | {r.seconds:.2f} | {r.frames_per_s:,.0f} | "
                     f"{r.ratio_to_reader:.2f} | {r.readings_stored:,} / "
                     f"{r.readings_expected:,} | {r.batches:,} | {target} |")
    lines += ["", machine()]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------ main


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    parser.add_argument("--quick", action="store_true", help=f"{QUICK_FRAMES:,} frames")
    parser.add_argument("--frames", type=int, default=None, help=f"default {FRAMES:,}")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--profile", type=Path, default=None,
                        help="write cProfiles of the replays here (suffixes .off, .on)")
    args = parser.parse_args(argv)
    frames = args.frames or (QUICK_FRAMES if args.quick else FRAMES)
    started = dt.datetime.now(dt.UTC)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "full-bus.blf"
        start_s = (started - dt.timedelta(days=1)).replace(microsecond=0).timestamp()
        write_recording(path, frames, start_s)
        results = run(path, frames, args.profile)
        file_bytes = path.stat().st_size
    print_table(results)
    args.out.mkdir(parents=True, exist_ok=True)
    write_csv(results, args.out / f"{STEM}.csv")
    (args.out / f"{STEM}.md").write_text(markdown(results, frames, args.quick, started,
                                                  file_bytes))
    print(f"wrote {STEM}.csv, {STEM}.md to {args.out}")
    return 0 if all(r.passed for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
