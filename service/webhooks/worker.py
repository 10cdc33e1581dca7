"""A standalone webhook dispatcher (``plugwatch dispatch``): delivers the outbox until stopped.

Run as many as you like on PostgreSQL; on SQLite they take turns at the single writer.
"""

from __future__ import annotations

import logging
import threading

from sqlalchemy import Engine

from service.webhooks.dispatcher import DispatchConfig, Dispatcher

log = logging.getLogger(__name__)


def run_dispatch(engine: Engine, config: DispatchConfig, stop: threading.Event) -> None:
    """Dispatch the outbox of ``engine``'s database until ``stop`` is set."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: "
                        "%(message)s")
    logging.getLogger("httpx").setLevel(logging.WARNING)  # its lines carry receiver URLs
    with Dispatcher(engine, config) as dispatcher:
        log.info("webhook dispatcher started")
        dispatcher.run_forever(stop)
    log.info("webhook dispatcher stopped")
