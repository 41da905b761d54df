"""Fakes for the LLM backend tests: a counting backend and a scripted OpenAI-compatible HTTP server."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import pytest

from pegboard.llm import Completion


@dataclass
class FakeBackend:
    """Returns ``text`` for every call and counts calls."""

    text: str = '{"steps":[]}'
    name: str = "fake"
    model: str = "fake-1"
    calls: list[dict[str, Any]] = field(default_factory=list)

    def complete(self, prompt: str, **kwargs: Any) -> Completion:
        self.calls.append({"prompt": prompt, **kwargs})
        return Completion(text=f"{self.text}#{len(self.calls)}", backend=self.name, model=self.model,
                          prompt_tokens=len(prompt.split()), completion_tokens=3, latency_s=0.01)


@pytest.fixture
def fake_backend() -> FakeBackend:
    return FakeBackend()


@dataclass
class FakeServerScript:
    """What the fake server answers: a queue of (status, body, delay_s); the last entry repeats."""

    replies: list[tuple[int, dict[str, Any] | str, float]]
    requests: list[dict[str, Any]] = field(default_factory=list)
    headers: list[dict[str, str]] = field(default_factory=list)

    def next(self) -> tuple[int, dict[str, Any] | str, float]:
        return self.replies.pop(0) if len(self.replies) > 1 else self.replies[0]


class FakeOpenAIServer:
    """A real HTTP server on 127.0.0.1 speaking just enough of the OpenAI API, scripted per test."""

    def __init__(self, script: FakeServerScript) -> None:
        self.script = script
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:  # noqa: N802 - http.server API
                length = int(self.headers.get("Content-Length", "0"))
                outer.script.requests.append(json.loads(self.rfile.read(length)))
                outer.script.headers.append({k: v for k, v in self.headers.items()})
                outer.script.requests[-1]["_path"] = self.path
                status, body, delay = outer.script.next()
                time.sleep(delay)
                data = (body if isinstance(body, str) else json.dumps(body)).encode()
                try:
                    self.send_response(status)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(data)))
                    self.end_headers()
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):
                    pass

            def log_message(self, *args: Any) -> None:
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    @property
    def base_url(self) -> str:
        host, port = self.httpd.server_address[:2]
        return f"http://{host!s}:{port}/v1"

    def __enter__(self) -> FakeOpenAIServer:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


def chat_reply(text: str) -> dict[str, Any]:
    """An OpenAI chat completion body."""
    return {"choices": [{"message": {"role": "assistant", "content": text}, "finish_reason": "stop"}],
            "usage": {"prompt_tokens": 11, "completion_tokens": 5}}


@pytest.fixture
def fake_server() -> Iterator[type[FakeOpenAIServer]]:
    yield FakeOpenAIServer
