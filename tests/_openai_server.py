"""A local OpenAI-compatible chat-completions server for tests and benchmarks (127.0.0.1, random free port).

Each request takes the next scripted :class:`Scripted` action (then the default one): a reply, an HTTP
error status, a reply slower than the client's timeout, a dropped connection, empty content or a
content-filter stop. The server counts requests, keeps their JSON bodies, tracks how many were in
flight at once, and returns ``usage`` computed from the request (see :func:`usage_for`).

``GET .../models`` (the model list, what a run checks before it starts) answers ``models_status``
(200: a list naming ``scripted-vlm``), counted apart in ``model_list_requests``.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

IMAGE_TOKENS = 100
"""Prompt tokens the server charges per image."""


@dataclass(frozen=True)
class Scripted:
    """One scripted answer to a request."""

    text: str | None = "Continue Exploration"
    status: int = 200
    delay_s: float = 0.0
    finish_reason: str = "stop"
    drop: bool = False
    """Close the connection without answering."""
    error_type: str = "server_error"
    error_code: str | None = None
    error_message: str | None = None
    """Default: "scripted status <status>"."""
    headers: tuple[tuple[str, str], ...] = ()
    """Extra response headers, e.g. (("Retry-After", "2"),)."""
    held_for_retry: bool = False
    """Answer only once the next request has arrived: the client gave up on this one (its timeout)."""


def reply(text: str, *, delay_s: float = 0.0) -> Scripted:
    return Scripted(text=text, delay_s=delay_s)


def rate_limited(retry_after: str | None = None) -> Scripted:
    """HTTP 429, with a ``Retry-After`` header when ``retry_after`` is given (seconds or an HTTP date)."""
    return Scripted(status=429, headers=(("Retry-After", retry_after),) if retry_after is not None else ())


def server_error() -> Scripted:
    return Scripted(status=500)


def slower_than_timeout(text: str) -> Scripted:
    """A reply that comes only after the client's retry has arrived, however long its timeout took."""
    return Scripted(text=text, held_for_retry=True)


def dropped() -> Scripted:
    return Scripted(drop=True)


def empty() -> Scripted:
    return Scripted(text="")


def content_filtered() -> Scripted:
    """A reply stopped by the content filter (finish_reason content_filter, no content)."""
    return Scripted(text=None, finish_reason="content_filter")


def policy_violation() -> Scripted:
    """The request rejected by the content policy (HTTP 400 with OpenAI's invalid-prompt message)."""
    message = "Invalid prompt: your prompt was flagged as potentially violating our usage policy."
    return Scripted(
        status=400, error_type="invalid_request_error", error_code="invalid_prompt", error_message=message
    )


def usage_for(body: dict[str, Any], text: str | None) -> dict[str, int]:
    """prompt_tokens = words of the text parts + IMAGE_TOKENS per image; completion_tokens = words of text."""
    prompt_tokens = 0
    for message in body.get("messages", []):
        content = message.get("content")
        parts = content if isinstance(content, list) else [{"type": "text", "text": content or ""}]
        for part in parts:
            if part.get("type") == "image_url":
                prompt_tokens += IMAGE_TOKENS
            else:
                prompt_tokens += len(str(part.get("text", "")).split())
    completion_tokens = len((text or "").split())
    return {
        "prompt_tokens": prompt_tokens,
        "completion_tokens": completion_tokens,
        "total_tokens": prompt_tokens + completion_tokens,
    }


HELD_REPLY_SAFETY_NET_S = 600.0
"""The longest a reply is held for the next request (a test that never sends one has failed already)."""


def free_port() -> int:
    """A port nothing listens on (bound then released): connecting to it is refused."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class OpenAIServer:
    """``with OpenAIServer(default=reply("Object 1")) as server: ... server.base_url ...``"""

    def __init__(
        self, script: Iterable[Scripted] = (), default: Scripted | Callable[[dict], Scripted] | None = None
    ):
        self._script: deque[Scripted] = deque(script)
        self._default = default if default is not None else Scripted()
        self._lock = threading.Lock()
        self._arrived = threading.Condition(self._lock)
        """Notified whenever a request arrives."""
        self.bodies: list[dict[str, Any]] = []
        self.models_status = 200
        self.model_list_requests = 0
        self.in_flight = 0
        self.max_in_flight = 0
        self._server = ThreadingHTTPServer(("127.0.0.1", 0), self._handler_class())
        self._server.daemon_threads = True
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)

    @property
    def port(self) -> int:
        return self._server.server_address[1]

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.port}/v1"

    @property
    def request_count(self) -> int:
        with self._lock:
            return len(self.bodies)

    def push(self, *actions: Scripted) -> None:
        """Queue actions for the next requests."""
        with self._lock:
            self._script.extend(actions)

    def reset(self, default: Scripted | Callable[[dict], Scripted] | None = None) -> None:
        """Forget the script, the counts and the bodies; optionally change the default action."""
        with self._lock:
            self._script.clear()
            self.bodies.clear()
            self.max_in_flight = 0
            self.model_list_requests = 0
            self.models_status = 200
            if default is not None:
                self._default = default

    def _next_action(self, body: dict[str, Any]) -> Scripted:
        with self._lock:
            self.bodies.append(body)
            self._arrived.notify_all()
            self.in_flight += 1
            self.max_in_flight = max(self.max_in_flight, self.in_flight)
            if self._script:
                return self._script.popleft()
            default = self._default
        return default(body) if callable(default) else default

    def _hold_until_request(self, count: int) -> None:
        """Block until more than ``count`` requests have arrived (a test that never sends one fails at the
        client's end, not here: the wait gives up after HELD_REPLY_SAFETY_NET_S)."""
        with self._arrived:
            self._arrived.wait_for(lambda: len(self.bodies) > count, timeout=HELD_REPLY_SAFETY_NET_S)

    def _done(self) -> None:
        with self._lock:
            self.in_flight -= 1

    def _handler_class(self) -> type[BaseHTTPRequestHandler]:
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, format: str, *args: Any) -> None:  # quiet
                return

            def _send_json(
                self, status: int, payload: dict[str, Any], headers: tuple[tuple[str, str], ...] = ()
            ) -> None:
                data = json.dumps(payload).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                for name, value in headers:
                    self.send_header(name, value)
                self.end_headers()
                self.wfile.write(data)

            def do_GET(self) -> None:
                with server._lock:
                    server.model_list_requests += 1
                    status = server.models_status
                if not self.path.endswith("/models"):
                    self._send_json(404, {"error": {"message": f"no route {self.path}", "type": "not_found"}})
                elif status != 200:
                    error = {"message": f"scripted status {status}", "type": "invalid_request_error"}
                    self._send_json(status, {"error": error})
                else:
                    self._send_json(
                        200, {"object": "list", "data": [{"id": "scripted-vlm", "object": "model"}]}
                    )

            def do_POST(self) -> None:
                length = int(self.headers.get("Content-Length", 0))
                body = json.loads(self.rfile.read(length) or b"{}")
                action = server._next_action(body)
                try:
                    if action.held_for_retry:
                        server._hold_until_request(server.request_count)
                    self._answer(body, action)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client gave up (timeout) before the reply
                finally:
                    server._done()

            def _answer(self, body: dict[str, Any], action: Scripted) -> None:
                if action.drop:
                    self.close_connection = True
                    self.connection.shutdown(socket.SHUT_RDWR)
                    return
                if action.delay_s:
                    time.sleep(action.delay_s)
                if action.status != 200:
                    error = {
                        "message": action.error_message or f"scripted status {action.status}",
                        "type": action.error_type,
                        "code": action.error_code,
                    }
                    self._send_json(action.status, {"error": error}, action.headers)
                    return
                message = {"role": "assistant", "content": action.text}
                self._send_json(
                    200,
                    {
                        "id": f"chatcmpl-{len(server.bodies)}",
                        "object": "chat.completion",
                        "created": 0,
                        "model": body.get("model", "scripted"),
                        "choices": [{"index": 0, "message": message, "finish_reason": action.finish_reason}],
                        "usage": usage_for(body, action.text),
                    },
                )

        return Handler

    def start(self) -> OpenAIServer:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(timeout=5)

    def __enter__(self) -> OpenAIServer:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()
