"""Property-based tests from the service's own OpenAPI document (schemathesis), against a real
``plugwatch serve`` process on each engine.

Every operation of the document gets generated requests, valid ones (positive) and ones the
schema forbids (negative), sent with an admin key; the run fails on any 5xx and on any answer
the document does not describe (status, content type, headers, body schema), and on invalid
data that is accepted. Bounded: ``EXAMPLES`` requests per operation and mode, no shrinking
beyond the first failure.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.core.result import Err
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    negative_data_rejection,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from served import Served, database, served

EXAMPLES = int(os.environ.get("PLUGWATCH_FUZZ_EXAMPLES", "15"))
"""Generated requests per operation and generation mode"""
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance,
          response_headers_conformance, response_schema_conformance, negative_data_rejection]


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def service(request: pytest.FixtureRequest,
            tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    folder = tmp_path_factory.mktemp(f"fuzz-{request.param}")
    with database(request.param, folder) as url, served(url, folder) as running:
        yield running


Operation = schemathesis.APIOperation[Any, Any, Any, Any]


def run_operation(service: Served, operation: Operation,
                  mode: GenerationMode) -> int:
    """Send ``EXAMPLES`` generated requests for one operation; raise on the first failure."""
    sent = []

    @settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
              phases=[Phase.explicit, Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(case=operation.as_strategy(generation_mode=mode, headers=service.admin),
           _=st.just(None))
    def fuzz(case: schemathesis.Case[Operation], _: None) -> None:
        sent.append(1)
        case.call_and_validate(base_url=service.base, checks=CHECKS, timeout=30)

    fuzz()
    return len(sent)


def test_every_operation_answers_as_documented(service: Served,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    schema = schemathesis.openapi.from_url(f"{service.base}/openapi.json")
    started, sent, failures = time.monotonic(), 0, []
    operations = [_loaded(result) for result in schema.get_all_operations()]
    assert operations, "the document lists no operation"
    for operation in operations:
        raw = operation.definition.raw
        if "text/event-stream" in raw["responses"].get("200", {}).get("content", {}):
            continue  # never ends by itself: tests/test_events.py reads it as a client does
        takes_input = bool(raw.get("parameters") or raw.get("requestBody"))
        modes = (GenerationMode.POSITIVE, GenerationMode.NEGATIVE) if takes_input else (
            GenerationMode.POSITIVE,)  # nothing to make invalid
        for mode in modes:
            try:
                sent += run_operation(service, operation, mode)
            except (Exception, BaseExceptionGroup) as error:  # every operation runs
                failures.append(f"{operation.label} ({mode.value}): {error}")
    with capsys.disabled():
        print(f"\nschemathesis: {len(operations)} operations, {sent} requests, "
              f"{len(failures)} failures in {time.monotonic() - started:.0f} s")
    assert not failures, "\n\n".join(failures)[:20000] + "\n" + Path(
        service.log_path).read_text()[-3000:]


def _loaded(result: Any) -> Operation:
    """The operation, or the document's error about it (a document schemathesis cannot read
    is a failure of this test)."""
    if isinstance(result, Err):
        raise AssertionError(f"the OpenAPI document is invalid: {result.err()}")
    operation: Operation = result.ok()
    return operation
