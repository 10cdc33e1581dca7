"""A feeder's prediction and status as the API serves them, their database half kept in a
:class:`service.read_cache.ReadCache` per process: a control room polling them costs no query
and no thread-pool hop until a commit (a reading, a feedstock or band change, anything this
process commits), ``PLUGWATCH_CACHE_TTL_S`` (another process's commits) or the first reading
or feedstock assignment stored ahead of the time they were read. The time-dependent parts
(``at``, ``time``, each channel's age) and the adapters' counters are computed per request,
so a cached answer is the one a fresh read at that moment gives."""

from __future__ import annotations

from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool

from adapters import Adapter
from core.clock import from_us, now_us
from service.predictions import predict
from service.read_cache import ReadCache
from service.schemas import FeederStatusPublic, PredictionPublic
from service.status import StatusInputs, holds_until, render_status, status_inputs


class FeederReads:
    """The cached prediction and status reads of one process."""

    def __init__(self, sessions: sessionmaker[Session], adapters: dict[int, list[Adapter]],
                 ttl_s: float) -> None:
        self.sessions, self.adapters = sessions, adapters
        self.predictions: ReadCache[int, PredictionPublic] = ReadCache(ttl_s, by_feeder=True)
        self.statuses: ReadCache[int, StatusInputs] = ReadCache(ttl_s, by_feeder=True)

    async def prediction(self, feeder_id: int) -> PredictionPublic:
        """The prediction for ``feeder_id`` now."""
        cached = self.cached_prediction(feeder_id)
        if cached is None:
            return await run_in_threadpool(self._read_prediction, feeder_id, now_us())
        return cached

    async def status(self, feeder_id: int) -> FeederStatusPublic:
        """The status of ``feeder_id`` now."""
        cached = self.cached_status(feeder_id)
        if cached is None:
            now = now_us()
            inputs = await run_in_threadpool(self._read_status, feeder_id, now)
            return render_status(inputs, self.adapters.get(feeder_id, []), now)
        return cached

    def cached_prediction(self, feeder_id: int) -> PredictionPublic | None:
        """The prediction for ``feeder_id`` now if it needs no query, else None."""
        now = now_us()
        cached = self.predictions.get(feeder_id)
        return None if cached is None else cached.model_copy(update={"at": from_us(now)})

    def cached_status(self, feeder_id: int) -> FeederStatusPublic | None:
        """The status of ``feeder_id`` now if it needs no query, else None."""
        now = now_us()
        inputs = self.statuses.get(feeder_id)
        if inputs is None:
            return None
        return render_status(inputs, self.adapters.get(feeder_id, []), now)

    def _read_prediction(self, feeder_id: int, now: int) -> PredictionPublic:
        generation = self.predictions.mark(feeder_id)
        with self.sessions() as session:
            answer = predict(session, feeder_id, now).public()
            until = holds_until(session, feeder_id, now)
        self.predictions.put(feeder_id, answer, generation, until)
        return answer

    def _read_status(self, feeder_id: int, now: int) -> StatusInputs:
        generation = self.statuses.mark(feeder_id)
        with self.sessions() as session:
            inputs = status_inputs(session, feeder_id, now)
            until = holds_until(session, feeder_id, now)
        if inputs.prediction_unavailable is None:  # its reason names the time: not kept
            self.statuses.put(feeder_id, inputs, generation, until)
        return inputs
