"""The adapter base class: it owns validation, batching, timeouts, reconnects with back-off,
counters and clean shutdown; a backend implements only its transport (``open``, ``receive``,
``close``), as python-can's ``BusABC`` does for buses.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Protocol

from core.channels import NAMES as CHANNELS
from core.errors import PlugWatchError
from core.reading import Reading, ReadingColumns, all_acceptable

log = logging.getLogger("plugwatch.adapters")


class AdapterError(PlugWatchError):
    """Root of the adapters' exceptions."""


class AdapterConfigError(AdapterError):
    """A configuration the adapter cannot run with (names the field and the reason)."""


class TransportError(AdapterError):
    """The transport failed (bus off, connection lost): the base reconnects with back-off."""


class Sink(Protocol):
    """Where readings go: the local ingest pipeline, or the HTTP client with its spool."""

    def __call__(self, readings: Sequence[Reading], /) -> None: ...


SINK_SUMMARY = ("stored", "duplicates", "conflicts", "not_derived", "rejected", "spooled")
"""What a sink reports of the readings handed to it (``plugwatch replay`` prints these):
stored, harmless retries, conflicting re-sends, motor torque not converted, refused, and
waiting in a spool"""


@dataclass(frozen=True, slots=True)
class AdapterPolicy:
    """What the host lets an adapter's configuration reach (a feeder's configuration comes
    over the API from an admin key: it must not name any file on the server)."""

    dbc_dir: Path | None = None
    """The directory a CAN DBC must lie in; None: the shipped ``adapters/dbc``"""


DEFAULT_POLICY = AdapterPolicy()


@dataclass
class AdapterOptions:
    """What the base class owns, with defaults that suit a plant."""

    batch_size: int = 500
    """Flush to the sink at this many readings [-]"""
    flush_interval_s: float = 0.2
    """... or this long after the first buffered reading [s]"""
    receive_timeout_s: float = 0.1
    """How long one ``receive`` may block [s]"""
    backoff_s: tuple[float, ...] = (0.1, 0.5, 1.0, 2.0, 5.0)
    """Waits between reconnect attempts; the last repeats [s]"""


def _joined(buffer: Sequence[Reading], more: Sequence[Reading]) -> Sequence[Reading]:
    """``buffer`` then ``more``: columns stay columns, anything else becomes (or grows) a list
    of readings owned by the adapter."""
    if not more:
        return buffer
    if isinstance(more, ReadingColumns):
        if not buffer:
            return more
        if isinstance(buffer, ReadingColumns) and buffer.source == more.source:
            return ReadingColumns.joined([buffer, more])
    if isinstance(buffer, list):
        buffer += more
        return buffer
    return [*buffer, *more]


class Adapter(ABC):
    """Base of every adapter; subclasses set ``name``/``source`` and implement the transport."""

    name: ClassVar[str]
    source: ClassVar[str]

    def __init__(self, sink: Sink, options: AdapterOptions | None = None) -> None:
        self.sink = sink
        self.options = options or AdapterOptions()
        self.counters: Counter[str] = Counter()
        self._buffer: Sequence[Reading] = []
        """A list, or while only columns arrived (a replay's decoding process), columns"""
        self._first_buffered = 0.0

    # -------------------------------------------------------------- configuration

    @classmethod
    def check_config(cls, config: Mapping[str, Any],
                     policy: AdapterPolicy = DEFAULT_POLICY) -> None:
        """Validate ``config`` as a feeder's JSON holds it (``feeder_id`` included) within
        ``policy``; raise :class:`AdapterConfigError` naming the field. Adapters a feeder
        cannot run refuse."""
        raise AdapterConfigError(f"adapter: {cls.name!r} cannot run from a feeder's "
                                 "configuration")

    @classmethod
    def from_config(cls, sink: Sink, config: Mapping[str, Any],
                    policy: AdapterPolicy = DEFAULT_POLICY) -> Adapter:
        """The adapter a feeder's configuration describes, feeding ``sink``."""
        cls.check_config(config, policy)
        raise AdapterConfigError(f"adapter: {cls.name!r} cannot run from a feeder's "
                                 "configuration")

    # ------------------------------------------------------------------ the transport

    @abstractmethod
    def open(self) -> None:
        """Connect the transport (raise TransportError if it cannot)."""

    @abstractmethod
    def receive(self, timeout_s: float) -> Sequence[Reading] | None:
        """Readings that arrived within ``timeout_s`` ([] if none); None at end of stream."""

    @abstractmethod
    def close(self) -> None:
        """Release the transport."""

    # ------------------------------------------------------------------- the base's job

    def run(self, stop: threading.Event | None = None) -> Counter[str]:
        """Receive until the stream ends or ``stop`` is set; flush and close on the way out."""
        stop = stop or threading.Event()
        attempt = 0
        try:
            while not stop.is_set():
                try:
                    self.open()
                    attempt = 0
                    if self._pump(stop):
                        break
                except TransportError as error:
                    self.counters["transport_errors"] += 1
                    self.counters["reconnects"] += 1
                    self.counters[f"last_error:{type(error).__name__}"] = 1
                    self._safe_close()
                    wait = self.options.backoff_s[min(attempt, len(self.options.backoff_s) - 1)]
                    attempt += 1
                    stop.wait(wait)
        finally:
            try:
                self.flush()
            finally:  # a sink that refuses the last batch must not keep the transport open
                self._safe_close()
        return self.counters

    def _pump(self, stop: threading.Event) -> bool:
        """Move readings to the sink; True at end of stream."""
        while not stop.is_set():
            got = self.receive(self.options.receive_timeout_s)
            if got is None:
                return True
            self.accept_all(got)
            self._maybe_flush()
        return False

    def accept(self, reading: Reading) -> None:
        """Validate one reading and buffer it (invalid ones are counted, never fatal)."""
        self.counters["received"] += 1
        if reading.channel not in CHANNELS:
            self.counters["invalid_channel"] += 1
            return
        if not (isinstance(reading.value, int | float) and math.isfinite(reading.value)):
            self.counters["invalid_value"] += 1
            return
        if reading.time.tzinfo is None:
            self.counters["invalid_time"] += 1
            return
        if not self._buffer:
            self._first_buffered = time.monotonic()
        self._buffer = _joined(self._buffer, [reading])

    def accept_all(self, readings: Sequence[Reading]) -> None:
        """:meth:`accept` each of ``readings``, in one pass when all are valid (the usual
        case: a replay hands over ten thousand at a time)."""
        if not readings:
            return
        if not isinstance(readings, ReadingColumns) and not all_acceptable(readings):
            for reading in readings:  # columns hold only acceptable readings
                self.accept(reading)
            return
        self.counters["received"] += len(readings)
        if not self._buffer:
            self._first_buffered = time.monotonic()
        self._buffer = _joined(self._buffer, readings)

    def _maybe_flush(self) -> None:
        if len(self._buffer) >= self.options.batch_size or (
                self._buffer and time.monotonic() - self._first_buffered
                >= self.options.flush_interval_s):
            self.flush()

    def flush(self) -> None:
        """Hand the buffered readings to the sink; if it fails, keep them for the next try
        (nothing accepted is dropped) and wait a moment so a broken sink is not hammered."""
        if not self._buffer:
            return
        batch, self._buffer = self._buffer, []
        try:
            self.sink(batch)
        except AdapterConfigError:
            self._buffer = _joined(batch, self._buffer)
            raise
        except Exception:
            self._buffer = _joined(batch, self._buffer)
            self.counters["sink_errors"] += 1
            log.exception("sink failed; %d readings kept for the next try", len(batch))
            time.sleep(self.options.backoff_s[0])
            return
        self.counters["emitted"] += len(batch)
        self.counters["batches"] += 1

    def _safe_close(self) -> None:
        try:
            self.close()
        except Exception:  # closing a broken transport must not mask its error
            self.counters["close_errors"] += 1
