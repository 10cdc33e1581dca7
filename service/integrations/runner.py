"""What the integration servers share: an asyncio loop in a ``plugwatch serve`` background
thread, stopped by the thread's event, and the feed of live state and new journal rows they poll."""

from __future__ import annotations

import asyncio
import logging
import threading
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

from core.clock import now_us
from service.integrations.live import FeederLive, journal_after, last_journal_id, live_states
from service.runtime import Runtime
from service.tables import JournalRow

log = logging.getLogger("plugwatch.integrations")

Main = Callable[[asyncio.Event], Awaitable[None]]
"""An integration's coroutine: serve until the event is set"""


def run_until_stopped(main: Main, stop: threading.Event) -> None:
    """Run ``main`` on a new event loop in this thread until ``stop`` is set."""

    async def runner() -> None:
        stopped = asyncio.Event()
        loop = asyncio.get_running_loop()

        def relay() -> None:
            stop.wait()
            loop.call_soon_threadsafe(stopped.set)

        threading.Thread(target=relay, daemon=True, name="integration-stop").start()
        await main(stopped)

    asyncio.run(runner())


async def pause(stopped: asyncio.Event, seconds: float) -> bool:
    """Sleep ``seconds`` unless stopped first; True if stopped."""
    try:
        await asyncio.wait_for(stopped.wait(), seconds)
    except TimeoutError:
        return False
    return True


@dataclass
class LiveFeed:
    """The live state of every feeder, and the journal rows recorded since the last
    :meth:`consumed` (a consumer that fails to pass a row on sees it again)."""

    runtime: Runtime
    after_id: int = -1

    def states(self) -> list[FeederLive]:
        with self.runtime.sessions() as session:
            return live_states(session, now_us())

    def journal(self) -> list[JournalRow]:
        with self.runtime.sessions() as session:
            if self.after_id < 0:
                self.after_id = last_journal_id(session)
            return journal_after(session, self.after_id)

    def consumed(self, row: JournalRow) -> None:
        self.after_id = max(self.after_id, row.id)

    def start_from_now(self) -> None:
        with self.runtime.sessions() as session:
            self.after_id = last_journal_id(session)
