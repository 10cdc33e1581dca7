"""Replay recorded CAN traffic through the live decoder: ``plugwatch replay FILE``.

Any log python-can reads (candump ``.log``, Vector ``.asc`` and ``.blf``, ``.csv``, PCAN
``.trc``, ``.db``; ``.mf4`` with asammdf), gzip-compressed too, is decoded by the same
:class:`~adapters.can.Decoder` and DBC as live traffic, at the recorded pace, faster, or as fast
as possible. Readings keep their recorded times and have source ``replay``.
"""

from __future__ import annotations

import gzip
import logging
import multiprocessing
import re
import signal
import struct
import sys
import threading
import time
import zlib
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import suppress
from itertools import islice
from pathlib import Path
from typing import Any, ClassVar

import can
from can.io.blf import BLFParseError
from can.io.generic import BinaryIOMessageReader, MessageReader, TextIOMessageReader
from tqdm import tqdm

from adapters.base import Adapter, AdapterConfigError, AdapterError, AdapterOptions, Sink
from adapters.can import CanConfig, Decoder
from core.collector import fewer_collections
from core.limits import MAX_BATCH_READINGS
from core.reading import Reading, ReadingColumns

log = logging.getLogger("plugwatch.adapters.replay")

MAX_GAP_S = 60.0
"""A pause in the recording longer than this is cut to it (as ``can.MessageSync`` does) [s]"""


_UNPADDED_MS = re.compile(r"(:\d\d\.)(\d{1,2})\b")


class _AscReader(can.ASCReader):
    """python-can's ASCWriter writes the start's milliseconds unpadded (5 ms as ``.5``), which
    the reader takes for 500 ms; Vector writes three digits, so a shorter fraction is ms."""

    @staticmethod
    def _datetime_to_timestamp(datetime_string: str) -> float:
        padded = _UNPADDED_MS.sub(lambda m: m.group(1) + m.group(2).zfill(3), datetime_string)
        return float(can.ASCReader._datetime_to_timestamp(padded))


def open_log(path: Path) -> MessageReader:
    """A python-can reader for ``path`` by its suffix, with absolute timestamps throughout.

    Unlike ``can.LogReader``, it accepts dots in the file name before ``.log.gz`` and reads
    ``.asc`` with absolute times (python-can's default there is relative to the first frame),
    its start time read right.
    """
    suffixes = [s.lower() for s in path.suffixes]
    compressed = bool(suffixes) and suffixes[-1] == ".gz"
    suffix = suffixes[-2] if compressed and len(suffixes) > 1 else suffixes[-1] if suffixes else ""
    try:
        reader_class = can.io.MESSAGE_READERS[suffix]
    except KeyError:
        known = ", ".join(sorted(can.io.MESSAGE_READERS))
        raise AdapterConfigError(f"replay: {path.name}: unknown log format {suffix!r}; known: "
                                 f"{known} (each also .gz)") from None
    kwargs: dict[str, Any] = {}
    if suffix == ".asc":
        reader_class, kwargs = _AscReader, {"relative_timestamp": False}
    source: Any = path
    if compressed:
        mode = ("rt" if issubclass(reader_class, TextIOMessageReader)
                else "rb" if issubclass(reader_class, BinaryIOMessageReader) else None)
        if mode is None:
            raise AdapterConfigError(f"replay: {path.name}: {suffix} cannot be read compressed")
        source = gzip.open(path, mode)  # noqa: SIM115 - the reader closes it
    try:
        return reader_class(source, **kwargs)
    except (OSError, ValueError, ImportError, EOFError, struct.error, zlib.error,
            BLFParseError) as error:
        raise AdapterConfigError(f"replay: cannot read {path}: {error}") from error


class ReplayAdapter(Adapter):
    """Readings from a CAN log file; ``speed`` 1 is the recorded pace, 0 as fast as possible."""

    name: ClassVar[str] = "replay"
    source: ClassVar[str] = "replay"

    def __init__(self, sink: Sink, options: AdapterOptions | None = None, *, path: Path | str,
                 can_config: CanConfig | Mapping[str, Any], speed: float = 1.0,
                 progress: bool = False) -> None:
        super().__init__(sink, options or AdapterOptions(batch_size=MAX_BATCH_READINGS))
        if not speed >= 0:
            raise AdapterConfigError(f"replay: speed must be ≥ 0, got {speed}")
        self.path = Path(path)
        self.config = (can_config if isinstance(can_config, CanConfig)
                       else CanConfig.from_dict(can_config))
        self.decoder = Decoder(self.config, self.counters, self.source)
        self.speed = speed
        self.progress = progress
        self._reader: MessageReader | None = None
        self._messages: Iterator[can.Message] | None = None
        self._pending: can.Message | None = None
        self._bar: tqdm[Any] | None = None
        self._clock: _Pace | None = None
        self._expected: int | None = None
        """Frames the file's header counts (BLF), None when the format keeps no count"""
        self._position: Callable[[], int] | None = None
        """Bytes of the file read so far, for a progress bar without a frame count"""
        self._worker: _DecodingProcess | None = None
        """The process reading and decoding the log (``speed`` 0), once started"""

    def run(self, stop: threading.Event | None = None) -> Counter[str]:
        with fewer_collections():
            return super().run(stop)

    def open(self) -> None:
        if self._messages is not None:
            return
        if not self.path.is_file():
            raise AdapterConfigError(f"replay: no such file: {self.path}")
        self._reader = open_log(self.path)
        self._messages = self._frames_of(self._reader)
        if isinstance(self._reader, can.BLFReader):
            self._check_blf(self._reader)
        if self.progress and self._expected is None:
            self._position = _file_position(self._reader)
        self._clock = _Pace(self.speed)
        if self.speed == 0 and FORK in multiprocessing.get_all_start_methods():
            self._worker = _DecodingProcess(self)
        if self.progress:  # after the fork: the bar's monitor thread never runs at a fork
            self._bar = tqdm(total=self._expected, unit="frame", desc=self.path.name)

    def receive(self, timeout_s: float) -> Sequence[Reading] | None:
        before = self.counters["frames"]
        readings = (self._worker.receive(timeout_s) if self._worker is not None
                    else self._receive_unpaced() if self.speed == 0
                    else self._receive_paced(timeout_s))
        if self._bar is not None:
            self._show_progress(self._bar, self.counters["frames"] - before)
        return readings

    def _show_progress(self, bar: tqdm[Any], frames: int) -> None:
        """Frames against the header's count; without one, the share of the file read."""
        if self._position is not None:
            bar.set_postfix_str(f"{self._share_read(self._position):.0f} % of the file",
                                refresh=False)
        bar.update(frames)

    def _share_read(self, position: Callable[[], int]) -> float:
        try:
            done = position()
        except (ValueError, OSError):  # the reader closes its file at the end
            return 100.0
        return min(100 * done / max(self.path.stat().st_size, 1), 100.0)

    def _check_blf(self, reader: can.BLFReader) -> None:
        """The frame total from the file's header (no counting pass), and a file shorter than
        its header says counted as unread: python-can's reader ends a cut-off container
        without a word. A recording never closed has zeros there: no total, no check."""
        self._expected = reader.object_count or None
        actual = self.path.stat().st_size
        if reader.file_size and self.path.suffix.lower() == ".blf" and actual < reader.file_size:
            self._read_error(f"{actual} bytes, its header says {reader.file_size}: "
                             "truncated; replaying the frames it holds")

    def _frames_of(self, reader: MessageReader) -> Iterator[can.Message]:
        try:
            yield from reader
        except Exception as error:  # a damaged log ends the replay, counted
            self._read_error(f"stopped reading: {error}")

    def _receive_unpaced(self) -> list[Reading] | None:
        """As fast as the reader goes: no clock, whole batches decoded at a time."""
        readings: list[Reading] = []
        if self._pending is not None:
            readings += self.decoder.decode(self._pending)
            self._pending = None
        if self._messages is None:
            return readings or None
        per_frame = self.decoder.most_readings_per_frame
        while (room := self.options.batch_size - len(readings)) > 0:
            frames = max(room // per_frame, 1)
            before = self.counters["frames"]
            readings += self.decoder.decode_all(islice(self._messages, frames))
            if self.counters["frames"] - before < frames:
                self._end_of_log()
                return readings or None
        return readings

    def _receive_paced(self, timeout_s: float) -> list[Reading] | None:
        deadline = time.monotonic() + timeout_s
        readings: list[Reading] = []
        while len(readings) < self.options.batch_size:
            msg = self._peek()
            if msg is None:
                return readings or None
            if not self._wait_for(msg, deadline):
                break
            self._pending = None
            readings.extend(self.decoder.decode(msg))
        return readings

    def _peek(self) -> can.Message | None:
        if self._pending is None and self._messages is not None:
            self._pending = next(self._messages, None)
        return self._pending

    def _read_error(self, problem: str) -> None:
        self.counters["log_read_errors"] += 1
        log.warning("replay: %s: %s", self.path.name, problem)

    def _end_of_log(self) -> None:
        self._messages = iter(())  # not None: open() would start the file again

    def _wait_for(self, msg: can.Message, deadline: float) -> bool:
        """Sleep until ``msg`` is due; False if it is not due before ``deadline``."""
        assert self._clock is not None
        due = self._clock.due(msg.timestamp)
        now = time.monotonic()
        if due > deadline:
            time.sleep(max(deadline - now, 0.0))
            return False
        if due > now:
            time.sleep(due - now)
        return True

    def close(self) -> None:
        worker, self._worker = self._worker, None
        if worker is not None:
            worker.stop()
        reader, self._reader = self._reader, None
        if reader is not None:
            reader.stop()
        bar, self._bar = self._bar, None
        if bar is not None:
            bar.close()


FORK = "fork"
WORKER_STOP_TIMEOUT_S = 5.0
"""How long closing waits for the decoding process to end before it is killed [s]"""


class _DecodingProcess:
    """The forked process that reads and decodes a replay's log (:meth:`run`), and this
    process's end of its pipe (:meth:`receive`). Messages, in order: ``(kind, payload,
    counters added, bytes of the file read)``, kind ``batch`` (columns, or readings that could
    not be columns), ``end``, or ``failed`` (the error's text)."""

    def __init__(self, adapter: ReplayAdapter) -> None:
        context: Any = multiprocessing.get_context(FORK)
        self._conn, child = context.Pipe(duplex=False)
        self._adapter = adapter
        self._position = 0
        if adapter._position is not None:  # the file is read over there: its position too
            adapter._position = lambda: self._position
        self._process = context.Process(target=self.run, args=(adapter, child, self._conn),
                                        daemon=True,
                                        name=f"plugwatch replay decoder: {adapter.path.name}")
        for stream in (sys.stdout, sys.stderr):  # or the child would write their buffers too
            if stream is not None:  # None: closed when the process started
                stream.flush()
        self._process.start()
        child.close()
        adapter._end_of_log()  # the log is read over there: never here, not on a second run

    @staticmethod
    def run(adapter: ReplayAdapter, conn: Any, other_end: Any) -> None:
        """In the forked process: decode batch after batch, as the one-process replay does."""
        other_end.close()  # held here, it would keep the pipe open after the storer died
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # the storing process stops us
        sys.setprofile(None)  # a profiler of the storing process would only slow us down
        threading.setprofile(None)
        tell = _file_position(adapter._reader) if adapter._reader is not None else None
        sent = adapter.counters.copy()  # what the storing process counted before the fork
        try:
            while True:
                readings = adapter._receive_unpaced()
                added, sent = adapter.counters - sent, adapter.counters.copy()
                try:
                    where = tell() if tell is not None else 0
                except (ValueError, OSError):  # the reader closes its file at the end
                    where = adapter.path.stat().st_size
                if readings is None:
                    conn.send(("end", None, added, where))
                    return
                conn.send(("batch", ReadingColumns.of(readings) or readings, added, where))
        except Exception as error:
            with suppress(OSError):  # the storing process is gone: nobody to tell
                conn.send(("failed", f"{type(error).__name__}: {error}",
                           adapter.counters - sent, 0))
        finally:
            conn.close()

    def receive(self, timeout_s: float) -> Sequence[Reading] | None:
        """The next batch ([] if none came within ``timeout_s``); None at the end of the log."""
        try:
            if not self._conn.poll(timeout_s):
                return []
            kind, payload, added, self._position = self._conn.recv()
        except (EOFError, OSError):  # its end of the pipe closed without a word
            self._process.join(WORKER_STOP_TIMEOUT_S)
            raise AdapterError(f"replay: {self._adapter.path.name}: the decoding process "
                               f"ended unexpectedly (exit code {self._process.exitcode})") \
                from None
        self._adapter.counters.update(added)
        if kind == "failed":
            raise AdapterError(f"replay: {self._adapter.path.name}: decoding failed: {payload}")
        return None if kind == "end" else payload

    def stop(self) -> None:
        """End the process (at the end of the log it has ended by itself) and the pipe."""
        if self._process.is_alive():
            self._process.terminate()
        self._process.join(WORKER_STOP_TIMEOUT_S)
        if self._process.is_alive():
            self._process.kill()
            self._process.join()
        self._conn.close()




def _file_position(reader: MessageReader) -> Callable[[], int] | None:
    """How far into the file on disk ``reader`` is, where python-can keeps a file object:
    the compressed bytes of a ``.gz``, the bytes a text reader's buffer has taken."""
    file: Any = getattr(reader, "file", None)
    while hasattr(file, "buffer"):  # a text wrapper
        file = file.buffer
    if isinstance(file, gzip.GzipFile):
        file = file.fileobj
    tell = getattr(file, "tell", None)
    return tell if callable(tell) else None


class _Pace:
    """Wall-clock due times of recorded timestamps at ``speed`` × the recorded pace."""

    def __init__(self, speed: float) -> None:
        self.speed = speed
        self._start_wall = 0.0
        self._start_recorded: float | None = None
        self._last = 0.0

    def due(self, recorded_s: float) -> float:
        if self.speed == 0:
            return -float("inf")
        if self._start_recorded is None:
            self._start_wall, self._start_recorded, self._last = (time.monotonic(), recorded_s,
                                                                  recorded_s)
        gap = recorded_s - self._last
        if gap > MAX_GAP_S:
            self._start_recorded += gap - MAX_GAP_S
        self._last = max(self._last, recorded_s)
        return self._start_wall + (recorded_s - self._start_recorded) / self.speed


__all__ = ["MAX_GAP_S", "ReplayAdapter", "open_log"]
