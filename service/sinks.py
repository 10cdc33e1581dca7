"""The in-process sink: adapters that ``plugwatch serve`` (or a local CLI command) runs hand
their readings straight to the service's ingest pipeline.

Adapters never import the service; the service builds this sink and gives it to them (see
:mod:`service.runtime`). Remote adapters use ``adapters.sinks.HttpSink`` instead; both end in
the same pipeline.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Sequence

from adapters import AdapterConfigError
from core.reading import Reading
from service.errors import InvalidInputError
from service.ingest import IngestPipeline

log = logging.getLogger("plugwatch.sinks")


class PipelineSink:
    """Hand readings to an in-process :class:`~service.ingest.IngestPipeline`."""

    def __init__(self, pipeline: IngestPipeline) -> None:
        self.pipeline = pipeline
        self.counters: Counter[str] = Counter()

    def __call__(self, readings: Sequence[Reading]) -> None:
        try:
            result = self.pipeline.ingest(readings)
        except InvalidInputError as error:
            unknown = {p.index for p in error.problems if p.field.endswith(".feeder_id")}
            if len(unknown) == len(readings):
                # no reading can ever be stored: the adapter is configured for a missing feeder
                raise AdapterConfigError(f"feeder_id: {error.problems[0].reason} (create it, "
                                         "or run `plugwatch serve --demo` once)") from None
            self._one_by_one(readings)
            return
        self.counters["stored"] += result.stored
        self.counters["duplicates"] += result.duplicates

    def _one_by_one(self, readings: Sequence[Reading]) -> None:
        """One bad reading must not sink its batch: store the rest one by one."""
        for reading in readings:
            try:
                result = self.pipeline.ingest([reading])
            except InvalidInputError as error:
                self.counters["rejected"] += 1
                log.warning("reading rejected: %s", error)
            else:
                self.counters["stored"] += result.stored
                self.counters["duplicates"] += result.duplicates
