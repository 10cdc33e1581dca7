"""A real webhook receiver for tests: a ThreadingHTTPServer on 127.0.0.1 that records every
request and answers as a ``responder`` says (200 by default).
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from service.webhooks.destinations import DestinationPolicy

LOOPBACK = DestinationPolicy.parse("127.0.0.1")
"""What a dispatcher delivering to a :class:`Receiver` must allow (never allowed by default)"""


@dataclass(frozen=True)
class Received:
    method: str
    path: str
    headers: dict[str, str]
    body: bytes
    at_s: float
    """time.monotonic() on arrival"""

    @property
    def message_id(self) -> str:
        return self.headers["webhook-id"]

    def json(self) -> Any:
        return json.loads(self.body)


Answer = tuple[int, dict[str, str], bytes]
Responder = Callable[[Received, int], Answer]
"""(request, its 0-based index among all requests) -> (status, headers, body)"""


def ok(_request: Received, _index: int) -> Answer:
    return 200, {}, b"ok"


class _Server(ThreadingHTTPServer):
    request_queue_size = 128  # socketserver's 5 refuses connections under a burst
    daemon_threads = True


class Receiver:
    """``with Receiver(responder) as r:`` serves ``r.url`` until the block ends."""

    def __init__(self, responder: Responder = ok, port: int = 0) -> None:
        self.responder = responder
        self.requests: list[Received] = []
        self._lock = threading.Lock()
        self._arrived = threading.Condition(self._lock)
        self._server = _Server(("127.0.0.1", port), self._handler())
        self.port = self._server.server_address[1]
        self._thread = threading.Thread(target=self._server.serve_forever, args=(0.05,),
                                        daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/hook"

    def __enter__(self) -> Receiver:
        self._thread.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self._server.shutdown()
        self._server.server_close()

    def _record(self, request: Received) -> int:
        with self._arrived:
            self.requests.append(request)
            self._arrived.notify_all()
            return len(self.requests) - 1

    def wait_for(self, predicate: Callable[[list[Received]], bool], timeout_s: float) -> bool:
        """Wait until ``predicate(requests)`` holds; whether it did within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        with self._arrived:
            while not predicate(list(self.requests)):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._arrived.wait(left)
            return True

    def _handler(self) -> type[BaseHTTPRequestHandler]:
        receiver = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                body = self.rfile.read(int(self.headers.get("content-length", 0)))
                headers = {k.lower(): v for k, v in self.headers.items()}
                request = Received(self.command, self.path, headers, body, time.monotonic())
                status, extra, answer = receiver.responder(request, receiver._record(request))
                try:
                    self.send_response(status)
                    for name, value in extra.items():
                        self.send_header(name, value)
                    self.send_header("content-length", str(len(answer)))
                    self.end_headers()
                    self.wfile.write(answer)
                except OSError:
                    pass  # the sender gave up (timeout, killed); that is what some tests do

            do_GET = do_PUT = do_POST  # a followed redirect would show up

            def log_message(self, format: str, *args: Any) -> None:
                pass

        return Handler
