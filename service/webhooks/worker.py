"""A standalone webhook dispatcher: ``python -m service.webhooks.worker`` (or ``plugwatch
dispatch``) delivers the outbox of ``PLUGWATCH_DATABASE_URL`` until SIGTERM or SIGINT.

Run as many as you like on PostgreSQL; on SQLite they take turns at the single writer.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from collections.abc import Sequence
from dataclasses import fields

from service.db import check_schema, make_engine
from service.webhooks.dispatcher import DispatchConfig, Dispatcher

log = logging.getLogger(__name__)


def run_dispatch(url: str, config: DispatchConfig, stop: threading.Event) -> None:
    """Dispatch the outbox of the database at ``url`` until ``stop`` is set."""
    engine = make_engine(url)
    try:
        check_schema(engine)
        with Dispatcher(engine, config) as dispatcher:
            log.info("webhook dispatcher started")
            dispatcher.run_forever(stop)
        log.info("webhook dispatcher stopped")
    finally:
        engine.dispose()


def _seconds_list(text: str) -> tuple[float, ...]:
    return tuple(float(part) for part in text.split(",") if part.strip())


def parse_config(argv: Sequence[str] | None = None) -> DispatchConfig:
    """A :class:`DispatchConfig` from ``--timeout-s 15 --schedule-s 1,5,30 ...``."""
    parser = argparse.ArgumentParser(prog="python -m service.webhooks.worker",
                                     description="Deliver the webhook outbox.")
    for field in fields(DispatchConfig):
        flag = "--" + field.name.replace("_", "-")
        kind = _seconds_list if field.name == "schedule_s" else type(field.default)
        parser.add_argument(flag, type=kind, default=field.default, dest=field.name)
    return DispatchConfig(**vars(parser.parse_args(argv)))


def main(argv: Sequence[str] | None = None) -> None:
    from service.settings import Settings

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: "
                        "%(message)s")
    logging.getLogger("httpx").setLevel(logging.WARNING)  # its lines carry receiver URLs
    config = parse_config(argv)
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    run_dispatch(Settings().resolved_database_url, config, stop)


if __name__ == "__main__":
    main()
