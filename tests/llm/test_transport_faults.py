"""The OpenAI-compatible transport against a loopback fault server: every broken reply is a one-line
:class:`LLMError` naming what was wrong, within the call's deadline, and stage D records it as a failed call."""

from __future__ import annotations

import json
import socket
import socketserver
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import pytest

from pegboard.llm import LLMError, LLMTimeoutError, LLMUnavailableError
from pegboard.llm.openai_compat import OpenAICompatible

TIMEOUT_S = 0.6
DEADLINE_S = 1.5
SLACK_S = 0.6
"""Scheduling slack on a loaded 2-core machine; still far below any per-read behaviour (40 s in the issue)."""

Writer = Callable[[socket.socket, threading.Event], None]


def _http(body: bytes, *, status: str = "200 OK", length: int | None = None) -> bytes:
    declared = len(body) if length is None else length
    return (f"HTTP/1.1 {status}\r\nContent-Type: application/json\r\nContent-Length: {declared}\r\n"
            "Connection: close\r\n\r\n").encode() + body


def _chat(content: object = '{"steps":[]}', *, usage: object = None, finish_reason: object = "stop") -> bytes:
    reply: dict[str, object] = {"choices": [{"message": {"role": "assistant", "content": content},
                                             "finish_reason": finish_reason}]}
    if usage is not None:
        reply["usage"] = usage
    return _http(json.dumps(reply).encode())


def send(raw: bytes) -> Writer:
    """Answer with ``raw`` bytes at once, then close."""
    return lambda conn, _stop: conn.sendall(raw)


def hang(conn: socket.socket, stop: threading.Event) -> None:
    """Accept the request and never answer."""
    stop.wait(30)


def slow(conn: socket.socket, stop: threading.Event) -> None:
    """A valid reply, but only after far longer than the attempt's timeout."""
    if not stop.wait(TIMEOUT_S * 5):
        conn.sendall(_chat())


def trickle_body(conn: socket.socket, stop: threading.Event) -> None:
    """Valid headers, then the body one byte every 0.1 s (each read is quick; the whole never ends in time)."""
    body = json.dumps({"choices": [{"message": {"content": "x" * 200}}]}).encode()
    conn.sendall(_http(b"", length=len(body)))
    for byte in body:
        if stop.wait(0.1):
            return
        conn.sendall(bytes([byte]))


def trickle_headers(conn: socket.socket, stop: threading.Event) -> None:
    """The status line and headers themselves, one byte every 0.1 s."""
    for byte in _chat():
        if stop.wait(0.1):
            return
        conn.sendall(bytes([byte]))


def endless_chunks(conn: socket.socket, stop: threading.Event) -> None:
    """A chunked reply that never ends (no Content-Length to refuse up front): the size cap must cut it."""
    conn.sendall(b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nTransfer-Encoding: chunked\r\n\r\n")
    chunk = b"[" * 65536
    frame = f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n"
    try:
        while not stop.is_set():
            conn.sendall(frame)
    except OSError:
        pass  # the client hung up, as it should


@dataclass
class FaultServer:
    """A TCP server on 127.0.0.1 whose every connection reads one HTTP request and then runs ``writer``."""

    writer: Writer
    stop: threading.Event = field(default_factory=threading.Event)
    connections: int = 0

    def __post_init__(self) -> None:
        outer = self

        class Handler(socketserver.BaseRequestHandler):
            def handle(self) -> None:
                outer.connections += 1
                conn: socket.socket = self.request
                conn.settimeout(5)
                data = b""
                try:
                    while b"\r\n\r\n" not in data:
                        data += conn.recv(65536)
                    head, _, rest = data.partition(b"\r\n\r\n")
                    length = next((int(line.split(b":")[1]) for line in head.split(b"\r\n")
                                   if line.lower().startswith(b"content-length:")), 0)
                    while len(rest) < length:
                        rest += conn.recv(65536)
                    outer.writer(conn, outer.stop)
                except OSError:
                    pass

        socketserver.ThreadingTCPServer.allow_reuse_address = True
        self.server = socketserver.ThreadingTCPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        self.thread = threading.Thread(target=self.server.serve_forever, args=(0.05,), daemon=True)

    @property
    def base_url(self) -> str:
        host, port = self.server.server_address[:2]
        return f"http://{host!s}:{port}/v1"

    def __enter__(self) -> FaultServer:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def fault_server() -> Iterator[Callable[[Writer], FaultServer]]:
    servers: list[FaultServer] = []

    def start(writer: Writer) -> FaultServer:
        server = FaultServer(writer).__enter__()
        servers.append(server)
        return server

    yield start
    for server in servers:
        server.__exit__()


def _client(server: FaultServer, **options: object) -> OpenAICompatible:
    settings: dict[str, object] = {"timeout_s": TIMEOUT_S, "deadline_s": DEADLINE_S, "backoff_s": 0.05,
                                   "max_retries": 3, "api_key_env": ""}
    settings.update(options)
    return OpenAICompatible(base_url=server.base_url, **settings)  # type: ignore[arg-type]


def _fails(llm: OpenAICompatible, error: type[LLMError], match: str) -> float:
    started = time.monotonic()
    with pytest.raises(error, match=match) as caught:
        llm.complete("x")
    elapsed = time.monotonic() - started
    assert "\n" not in str(caught.value)
    return elapsed


@pytest.mark.parametrize("writer", [hang, slow, trickle_body, trickle_headers],
                         ids=["hang", "slow", "trickle-body", "trickle-headers"])
def test_a_server_that_does_not_finish_costs_at_most_the_deadline(
    fault_server: Callable[[Writer], FaultServer], writer: Writer
) -> None:
    server = fault_server(writer)
    elapsed = _fails(_client(server), LLMTimeoutError, r"did not answer within 0\.6 s \(\d tries, deadline 1\.5 s\)")
    assert elapsed <= DEADLINE_S + SLACK_S
    # A timed-out attempt is retried while the deadline leaves room: 0.6 + 0.05 + 0.6 + 0.05 + the 0.2 left.
    assert 2 <= server.connections <= 3


def test_one_attempt_is_cut_at_its_timeout_even_without_retries(fault_server: Callable[[Writer], FaultServer]) -> None:
    server = fault_server(trickle_body)
    elapsed = _fails(_client(server, max_retries=0, deadline_s=60), LLMTimeoutError, r"\(1 try, deadline 60 s\)")
    assert TIMEOUT_S - 0.05 <= elapsed <= TIMEOUT_S + SLACK_S


BAD_REPLIES: list[tuple[str, bytes, str]] = [
    ("non-utf8", _http(b'{"choices": [{"message": {"content": "\xff\xfe"}}]}'), r"not valid UTF-8 \(byte offset"),
    ("deeply-nested", _http(b"[" * 50_000 + b"]" * 50_000), r"nested|deep"),
    ("truncated-json", _http(b'{"choices": [{"message": {"con'), r"not valid JSON"),
    ("truncated-body", _http(b'{"choices": []}', length=5000), r"truncated \(15 bytes received, 5,000 declared\)"),
    ("empty-body", _http(b""), r"empty"),
    ("not-json", _http(b"<html>busy</html>"), r"non-JSON or malformed reply .*not valid JSON"),
    ("huge-declared", _http(b"{}", length=20 * 1024 * 1024), r"too large \(20,971,520 bytes declared"),
    ("top-level-list", _http(b"[1, 2]"), r"unexpected response shape .*valid dictionary"),
    ("no-choices", _http(b'{"choices": []}'), r"unexpected response shape .*choices"),
    ("choices-not-list", _http(b'{"choices": {"0": 1}}'), r"unexpected response shape .*choices"),
    ("content-not-string", _chat(content=["a"]), r"choices\[0\]\.message\.content"),
    ("negative-usage", _chat(usage={"prompt_tokens": -3, "completion_tokens": 1}), r"usage\.prompt_tokens"),
    ("string-usage", _chat(usage={"prompt_tokens": "12", "completion_tokens": 1}), r"usage\.prompt_tokens"),
    ("list-usage-field", _chat(usage={"prompt_tokens": 1, "completion_tokens": [1]}), r"usage\.completion_tokens"),
    ("usage-is-list", _chat(usage=[1, 2]), r"usage"),
    ("bool-usage", _chat(usage={"prompt_tokens": True}), r"usage\.prompt_tokens"),
    ("float-usage", _chat(usage={"prompt_tokens": 1.5}), r"usage\.prompt_tokens"),
    ("finish-reason-not-string", _chat(finish_reason={"why": 1}), r"choices\[0\]\.finish_reason"),
    ("nan", _http(b'{"choices": [{"message": {"content": "a"}}], "usage": {"prompt_tokens": NaN}}'), r"NaN"),
]


@pytest.mark.parametrize(("raw", "match"), [(raw, match) for _, raw, match in BAD_REPLIES],
                         ids=[name for name, _, _ in BAD_REPLIES])
def test_a_bad_reply_is_one_clear_error_and_is_not_retried(
    fault_server: Callable[[Writer], FaultServer], raw: bytes, match: str
) -> None:
    server = fault_server(send(raw))
    elapsed = _fails(_client(server), LLMError, match)
    assert elapsed <= DEADLINE_S + SLACK_S
    assert server.connections == 1  # a broken reply is the server's answer; asking again costs time for nothing


def test_an_endless_reply_is_cut_at_the_size_cap(fault_server: Callable[[Writer], FaultServer]) -> None:
    server = fault_server(endless_chunks)
    _fails(_client(server, max_reply_bytes=256 * 1024, deadline_s=30, timeout_s=30), LLMError,
           r"too large \(over 262,144 bytes\)")


def test_garbage_that_is_not_http_is_a_failed_call_not_an_unreachable_backend(
    fault_server: Callable[[Writer], FaultServer]
) -> None:
    server = fault_server(send(b"\x00\x01 hello, this is not HTTP\r\n\r\n"))
    with pytest.raises(LLMError, match=r"failed \(4 tries\): BadStatusLine") as caught:
        _client(server).complete("x")
    assert not isinstance(caught.value, LLMUnavailableError | LLMTimeoutError)


def test_a_reset_before_any_reply_is_retried_then_a_failed_call(fault_server: Callable[[Writer], FaultServer]) -> None:
    server = fault_server(send(b""))  # accepts the request, closes without a byte
    with pytest.raises(LLMError, match=r"failed \(4 tries\): RemoteDisconnected"):
        _client(server).complete("x")
    assert server.connections == 4


def test_strict_fields_still_accept_a_well_formed_reply(fault_server: Callable[[Writer], FaultServer]) -> None:
    server = fault_server(send(_chat("done", usage={"prompt_tokens": 9, "completion_tokens": None},
                                     finish_reason=None)))
    out = _client(server).complete("x")
    assert (out.text, out.prompt_tokens, out.completion_tokens, out.finish_reason) == ("done", 9, 0, None)


@pytest.mark.parametrize("options", [{"timeout_s": float("nan")}, {"deadline_s": 0}, {"max_retries": -1},
                                     {"max_reply_bytes": "big"}, {"base_url": "http://:80/v1"},
                                     {"base_url": "http://h:99999/v1"}, {"base_url": "ftp://h/v1"}])
def test_bad_transport_settings_are_value_errors(options: dict[str, object]) -> None:
    settings: dict[str, object] = {"base_url": "http://127.0.0.1:1/v1", **options}
    with pytest.raises(ValueError, match="openai backend"):
        OpenAICompatible(**settings)  # type: ignore[arg-type]


def test_stage_d_records_a_broken_endpoint_as_failed_calls_and_fail_lines(
    fault_server: Callable[[Writer], FaultServer]
) -> None:
    from pegboard.perception import NoisyTruthPerception
    from pegboard.planning.decompose import LoopConfig
    from pegboard.planning.decompose.stage import decompose_detailed
    from pegboard.scenes import load_suite

    scene = next(iter(load_suite("bench100").scenes))
    observation = NoisyTruthPerception(profile="finetuned", seed=0).observe(scene)
    server = fault_server(send(_chat(usage={"prompt_tokens": -1})))
    result = decompose_detailed(observation, scene.task.instruction, _client(server),
                                config=LoopConfig(max_rounds=2, record_prompts=False))
    assert result.pairs
    for pair in result.pairs:
        assert len(pair.calls) == 2 and all(c.error and "usage.prompt_tokens" in c.error for c in pair.calls)
        assert all(any("the language model failed" in line for line in a.fail) for a in pair.plan.attempts)
        assert pair.plan.source != "llm"
