"""The garbage collector's settings for a process that moves batches of thousands of readings.

A batch allocates and frees tens of thousands of dicts and tuples, none in a cycle: at CPython's
thresholds (700, 10, 10) the collector runs every 700 of them, each time traversing what is
alive of the batch being worked on. ``docs/benchmarks/ingest_profile.md`` has what it cost.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager

BATCH_THRESHOLDS = (50_000, 20, 100)
"""The collector's thresholds while batches are moved (CPython's default: 700, 10, 10)"""


def tune_for_batches() -> None:
    """For the rest of the process (``plugwatch serve`` once started): what is alive now is
    frozen out of the collector (the imported stack, the engine, the caches), and the
    collector runs at :data:`BATCH_THRESHOLDS`."""
    gc.collect()
    gc.freeze()
    gc.set_threshold(*BATCH_THRESHOLDS)


@contextmanager
def fewer_collections() -> Iterator[None]:
    """:func:`tune_for_batches` for a block's duration (a replay), the previous thresholds and
    the frozen objects given back afterwards."""
    thresholds = gc.get_threshold()
    gc.freeze()
    gc.set_threshold(*BATCH_THRESHOLDS)
    try:
        yield
    finally:
        gc.set_threshold(*thresholds)
        gc.unfreeze()
