"""The in-process sink: adapters that ``plugwatch serve`` (or a local CLI command) runs hand
their readings straight to the service's ingest pipeline.

Adapters never import the service; the service builds this sink and gives it to them (see
:mod:`service.runtime`). Remote adapters use ``adapters.sinks.HttpSink`` instead; both end in
the same pipeline and keep the same counters: ``stored``, ``duplicates``, ``conflicts``,
``not_derived``, ``rejected`` (one per reading).
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Sequence

from adapters import SINK_SUMMARY, AdapterConfigError
from core.reading import Reading
from service.errors import InvalidInputError
from service.ingest import IngestPipeline, IngestResult

log = logging.getLogger("plugwatch.sinks")


class PipelineSink:
    """Hand readings to an in-process :class:`~service.ingest.IngestPipeline`."""

    def __init__(self, pipeline: IngestPipeline) -> None:
        self.pipeline = pipeline
        self.counters: Counter[str] = Counter()

    def __call__(self, readings: Sequence[Reading]) -> None:
        step = self.pipeline.max_batch
        for start in range(0, len(readings), step):
            self._ingest(readings[start:start + step])

    def summary(self) -> dict[str, int]:
        """What became of every reading handed over (nothing waits in a spool here)."""
        return {name: self.counters[name] for name in SINK_SUMMARY}

    def _ingest(self, readings: Sequence[Reading]) -> None:
        """One bad reading must not sink its batch: the pipeline names every bad one, so the
        rest is stored on the next try."""
        try:
            self._count(self.pipeline.ingest(readings))
        except InvalidInputError as error:
            bad = {p.index for p in error.problems if p.index is not None}
            unknown = {p.index for p in error.problems if p.field.endswith(".feeder_id")}
            if len(unknown) == len(readings):
                # no reading can ever be stored: the adapter is configured for a missing feeder
                raise AdapterConfigError(f"feeder_id: {error.problems[0].reason} (create it, "
                                         "or run `plugwatch serve --demo` once)") from None
            rejected = bad or set(range(len(readings)))
            self.counters["rejected"] += len(rejected)
            log.warning("%d readings rejected: %s", len(rejected), error)
            rest = [r for i, r in enumerate(readings) if i not in rejected]
            if rest:
                self._ingest(rest)

    def _count(self, result: IngestResult) -> None:
        self.counters["stored"] += result.stored
        self.counters["duplicates"] += result.duplicates
        self.counters["conflicts"] += len(result.conflicts)
        self.counters["not_derived"] += len(result.not_derived)
        for conflict in result.conflicts[:3]:
            log.warning("reading not stored: another value (%g) is stored for its time; sent "
                        "%g", conflict.stored_value, conflict.reading.value)
