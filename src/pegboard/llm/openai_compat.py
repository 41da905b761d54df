"""Backend ``openai``: any OpenAI-compatible endpoint (Ollama, vLLM, llama.cpp server, hosted APIs).

Configured by base URL, model name and the *name* of an environment variable holding the API key (the key
itself never appears in configuration files or cache keys).

The transport is the standard library's :mod:`http.client` with a watchdog, because neither urllib nor httpx has
a *total* deadline: both time out per socket read, so a server trickling one byte per second holds a call forever.
Here every attempt is cut at ``timeout_s`` of wall-clock time whatever phase it is in (connect, send, headers,
body): a timer shuts the socket down, which unblocks the reading thread at once. Every call (all attempts and
backoff sleeps together) is cut at ``deadline_s``. Replies are capped at ``max_reply_bytes`` and parsed strictly
(:func:`pegboard.io.loads_json`: strict UTF-8, depth and size limits, finite numbers; then a strict schema of the
fields read), so a hostile or broken server yields an :class:`LLMError` naming what was wrong, never a traceback.

Transient failures (connection refused or reset, an attempt cut at its timeout, HTTP 408/409/429/5xx) are
retried a bounded number of times with exponential backoff, within the deadline; then an
:class:`LLMUnavailableError` or :class:`LLMTimeoutError` says which URL failed. The retry loop is a few lines
kept here rather than tenacity, because its budget is this call's deadline, which the loop must share with the
attempts' own timeouts.
"""

from __future__ import annotations

import http.client
import json
import logging
import os
import socket
import threading
import time
import urllib.parse
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from pegboard.io import InputError, describe_validation_error, loads_json
from pegboard.llm.base import (
    DEFAULT_MAX_TOKENS,
    DEFAULT_TEMPERATURE,
    Completion,
    LLMError,
    LLMTimeoutError,
    LLMUnavailableError,
)

logger = logging.getLogger(__name__)

BACKEND_NAME = "openai"
DEFAULT_BASE_URL = "http://127.0.0.1:8000/v1"
DEFAULT_API_KEY_ENV = "OPENAI_API_KEY"
DEFAULT_TIMEOUT_S = 30.0
"""Wall-clock limit of one attempt (connect to last byte); a hanging or trickling server is cut here."""
DEFAULT_DEADLINE_S = 60.0
"""Wall-clock limit of one call: every attempt and backoff sleep together (a hanging endpoint: two attempts)."""
DEFAULT_MAX_RETRIES = 3
DEFAULT_BACKOFF_S = 0.5
MAX_BACKOFF_S = 8.0
DEFAULT_MAX_REPLY_BYTES = 1024 * 1024
"""Largest reply accepted: plans are a few hundred tokens, so 1 MiB is thousands of times what a reply needs."""
MAX_ERROR_DETAIL_CHARS = 300
"""How much of an HTTP error body is quoted in the message."""
MAX_REPORTED_TOKENS = 10**9
"""Token counts above this are not counts but garbage."""
RETRYABLE_HTTP_STATUS = frozenset({408, 409, 429, 500, 502, 503, 504})
SCHEMA_NAME = "pegboard_output"
_READ_CHUNK = 64 * 1024


class Endpoint(str, Enum):
    """Which OpenAI-style route to call."""

    CHAT = "chat"
    """``/chat/completions`` with one user message (instruction-tuned models, hosted APIs)."""
    COMPLETION = "completion"
    """``/completions`` with the raw prompt (base models; what few-shot prompting expects)."""


class StructuredOutput(str, Enum):
    """How a JSON schema is passed to the server (servers disagree)."""

    JSON_SCHEMA = "json_schema"
    """OpenAI's ``response_format={"type": "json_schema", "json_schema": {...}}`` (OpenAI, vLLM, Ollama)."""
    JSON_OBJECT_SCHEMA = "json_object_schema"
    """``response_format={"type": "json_object", "schema": {...}}`` (llama-cpp-python's server)."""
    GUIDED_JSON = "guided_json"
    """vLLM's ``guided_json`` extension field."""
    NONE = "none"
    """Do not send the schema; rely on the prompt (the sanity loop catches malformed output)."""


class _Usage(BaseModel):
    """The ``usage`` object: only non-negative integers (or null) are token counts."""

    model_config = ConfigDict(extra="ignore", strict=True)

    prompt_tokens: int | None = Field(default=None, ge=0, le=MAX_REPORTED_TOKENS)
    completion_tokens: int | None = Field(default=None, ge=0, le=MAX_REPORTED_TOKENS)


class _Message(BaseModel):
    model_config = ConfigDict(extra="ignore", strict=True)

    content: str | None = None


class _ChatChoice(BaseModel):
    model_config = ConfigDict(extra="ignore", strict=True)

    message: _Message
    finish_reason: str | None = None


class _TextChoice(BaseModel):
    model_config = ConfigDict(extra="ignore", strict=True)

    text: str
    finish_reason: str | None = None


class _ChatReply(BaseModel):
    """The fields of a ``/chat/completions`` reply this backend reads (others are ignored)."""

    model_config = ConfigDict(extra="ignore", strict=True)

    choices: list[_ChatChoice] = Field(min_length=1)
    usage: _Usage | None = None


class _TextReply(BaseModel):
    """The fields of a ``/completions`` reply this backend reads (others are ignored)."""

    model_config = ConfigDict(extra="ignore", strict=True)

    choices: list[_TextChoice] = Field(min_length=1)
    usage: _Usage | None = None


@dataclass(frozen=True)
class _Reply:
    """What one attempt received: the status and the body (at most the reply cap)."""

    status: int
    body: bytes


class _AttemptTimeout(Exception):
    """An attempt was cut at its wall-clock limit."""


class _Transient(Exception):
    """An attempt failed in a way worth retrying: refused or unresolvable (``reached`` False), or reset or
    answered with something that is not HTTP (``reached`` True)."""

    def __init__(self, message: str, *, reached: bool) -> None:
        super().__init__(message)
        self.reached = reached


def _abort(sockets: list[socket.socket], fired: threading.Event) -> None:
    """Watchdog: mark the attempt expired and shut its socket down, which unblocks any read or write on it."""
    fired.set()
    for sock in sockets:
        try:
            sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass  # already closed: the attempt is over anyway


class OpenAICompatible:
    """Backend ``openai``.

    Args:
        base_url: e.g. ``http://127.0.0.1:11434/v1`` (Ollama) or ``https://api.openai.com/v1``.
        model: the model name the server expects.
        api_key_env: name of the environment variable with the API key; unset or empty means no auth header.
        endpoint: ``chat`` or ``completion``.
        structured_output: how JSON schemas are sent (see :class:`StructuredOutput`).
        timeout_s: wall-clock limit of one attempt, connect to last byte (not a per-read timeout).
        deadline_s: wall-clock limit of one :meth:`complete` call, all attempts and backoff included.
        max_retries: retries after the first try, for transient failures only, while the deadline allows.
        backoff_s: first retry delay; doubles each retry up to :data:`MAX_BACKOFF_S`.
        max_reply_bytes: replies (and error bodies) longer than this are refused.
        sleep: injectable sleep (tests pass a recorder).
    """

    name: str = BACKEND_NAME

    def __init__(
        self,
        *,
        base_url: str = DEFAULT_BASE_URL,
        model: str = "default",
        api_key_env: str = DEFAULT_API_KEY_ENV,
        endpoint: Endpoint | str = Endpoint.CHAT,
        structured_output: StructuredOutput | str = StructuredOutput.JSON_SCHEMA,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        deadline_s: float = DEFAULT_DEADLINE_S,
        max_retries: int = DEFAULT_MAX_RETRIES,
        backoff_s: float = DEFAULT_BACKOFF_S,
        max_reply_bytes: int = DEFAULT_MAX_REPLY_BYTES,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not isinstance(base_url, str) or not base_url.startswith(("http://", "https://")):
            raise ValueError(f"openai backend: base_url must start with http:// or https://, got {base_url!r}")
        try:
            split = urllib.parse.urlsplit(base_url)
            split.port  # noqa: B018 - raises ValueError on a bad port
        except ValueError as err:
            raise ValueError(f"openai backend: bad base_url {base_url!r}: {err}") from None
        if not split.hostname:
            raise ValueError(f"openai backend: base_url {base_url!r} has no host")
        for label, value in (("timeout_s", timeout_s), ("deadline_s", deadline_s), ("backoff_s", backoff_s)):
            if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value < float("inf"):
                raise ValueError(f"openai backend: {label} must be a finite number >= 0, got {value!r}")
        if timeout_s <= 0 or deadline_s <= 0:
            raise ValueError("openai backend: timeout_s and deadline_s must be > 0")
        for label, count in (("max_retries", max_retries), ("max_reply_bytes", max_reply_bytes)):
            if isinstance(count, bool) or not isinstance(count, int) or count < 0:
                raise ValueError(f"openai backend: {label} must be an integer >= 0, got {count!r}")
        self.base_url = base_url.rstrip("/")
        self.model = model
        self.api_key_env = api_key_env
        self.endpoint = Endpoint(endpoint)
        self.structured_output = StructuredOutput(structured_output)
        self.timeout_s = float(timeout_s)
        self.deadline_s = float(deadline_s)
        self.max_retries = max_retries
        self.backoff_s = float(backoff_s)
        self.max_reply_bytes = max_reply_bytes
        self._sleep = sleep

    @property
    def url(self) -> str:
        """The full URL this backend posts to."""
        route = "chat/completions" if self.endpoint is Endpoint.CHAT else "completions"
        return f"{self.base_url}/{route}"

    def _body(
        self,
        prompt: str,
        json_schema: dict[str, Any] | None,
        grammar: str | None,
        max_tokens: int,
        temperature: float,
        seed: int | None,
        stop: tuple[str, ...],
    ) -> dict[str, Any]:
        body: dict[str, Any] = {"model": self.model, "max_tokens": max_tokens, "temperature": temperature}
        if self.endpoint is Endpoint.CHAT:
            body["messages"] = [{"role": "user", "content": prompt}]
        else:
            body["prompt"] = prompt
        if seed is not None:
            body["seed"] = seed
        if stop:
            body["stop"] = list(stop)
        if grammar is not None:
            body["grammar"] = grammar  # llama.cpp servers; others ignore or reject unknown fields
        if json_schema is not None:
            mode = self.structured_output
            if mode is StructuredOutput.JSON_SCHEMA:
                body["response_format"] = {
                    "type": "json_schema",
                    "json_schema": {"name": SCHEMA_NAME, "schema": json_schema, "strict": True},
                }
            elif mode is StructuredOutput.JSON_OBJECT_SCHEMA:
                if self.endpoint is Endpoint.CHAT:
                    body["response_format"] = {"type": "json_object", "schema": json_schema}
                elif grammar is None:
                    from pegboard.llm.grammar import json_schema_to_gbnf

                    body["grammar"] = json_schema_to_gbnf(json_schema)
            elif mode is StructuredOutput.GUIDED_JSON:
                body["guided_json"] = json_schema
        return body

    def _attempt(self, data: bytes, headers: dict[str, str], limit_s: float) -> _Reply:
        """One POST, cut at ``limit_s`` seconds of wall-clock time whatever it is waiting for."""
        split = urllib.parse.urlsplit(self.url)
        factory = http.client.HTTPSConnection if split.scheme == "https" else http.client.HTTPConnection
        path = split.path + (f"?{split.query}" if split.query else "")
        # The socket timeout bounds connect(); the watchdog bounds everything after it.
        connection = factory(split.hostname or "", split.port, timeout=limit_s)
        fired = threading.Event()
        # The socket itself, not connection.sock: http.client hands it to the response and forgets it there.
        sockets: list[socket.socket] = []
        watchdog = threading.Timer(limit_s, _abort, args=(sockets, fired))
        watchdog.daemon = True
        watchdog.start()
        try:
            try:
                connection.connect()
            except OSError as err:
                if fired.is_set() or isinstance(err, TimeoutError):
                    raise _AttemptTimeout() from None
                raise _Transient(f"{type(err).__name__}: {err}", reached=False) from None
            if connection.sock is not None:
                sockets.append(connection.sock)
            if fired.is_set():  # expired between connect() and here: the watchdog saw no socket to shut
                raise _AttemptTimeout()
            connection.request("POST", path, body=data, headers=headers)
            response = connection.getresponse()
            declared = response.getheader("Content-Length")
            if declared is not None and declared.strip().isdigit() and int(declared) > self.max_reply_bytes:
                raise LLMError(f"openai backend: reply from {self.url} is too large ({int(declared):,} bytes "
                               f"declared; the limit is {self.max_reply_bytes:,})")
            chunks: list[bytes] = []
            size = 0
            while chunk := response.read(_READ_CHUNK):
                size += len(chunk)
                if size > self.max_reply_bytes:
                    raise LLMError(f"openai backend: reply from {self.url} is too large (over "
                                   f"{self.max_reply_bytes:,} bytes)")
                chunks.append(chunk)
            if fired.is_set():  # the watchdog's shutdown reads as an early end of the body
                raise _AttemptTimeout()
            if response.length:  # http.client's read(amt) stops quietly at EOF; the declared length is owed
                raise LLMError(f"openai backend: reply from {self.url} is truncated ({size:,} bytes received, "
                               f"{size + response.length:,} declared)")
            return _Reply(response.status, b"".join(chunks))
        except http.client.IncompleteRead as err:
            if fired.is_set():
                raise _AttemptTimeout() from None
            raise LLMError(f"openai backend: reply from {self.url} is truncated ({len(err.partial):,} bytes "
                           f"received, {err.expected if err.expected is not None else 'more'} expected)") from None
        except (OSError, http.client.HTTPException, ValueError) as err:
            # ValueError: http.client's reading of a malformed chunk size.
            if fired.is_set() or isinstance(err, TimeoutError):
                raise _AttemptTimeout() from None
            raise _Transient(f"{type(err).__name__}: {str(err)[:MAX_ERROR_DETAIL_CHARS]!r}", reached=True) from None
        finally:
            watchdog.cancel()
            connection.close()

    def _post(self, body: dict[str, Any]) -> Any:
        """POST with bounded retries inside the call's deadline; returns the parsed JSON reply."""
        data = json.dumps(body).encode("utf-8")
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        key = os.environ.get(self.api_key_env, "") if self.api_key_env else ""
        if key:
            headers["Authorization"] = f"Bearer {key}"
        deadline = time.monotonic() + self.deadline_s
        last = ""
        timed_out = reached = False
        tries = 0
        for attempt in range(self.max_retries + 1):
            if attempt:
                delay = min(MAX_BACKOFF_S, self.backoff_s * (2 ** (attempt - 1)))
                if time.monotonic() + delay >= deadline:
                    break
                logger.warning(
                    "openai backend: retry %d/%d in %.1f s after: %s", attempt, self.max_retries, delay, last
                )
                self._sleep(delay)
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            tries += 1
            limit = min(self.timeout_s, remaining)
            try:
                reply = self._attempt(data, headers, limit)
            except _AttemptTimeout:
                last, timed_out = f"no complete reply within {limit:.3g} s", True
                continue
            except _Transient as err:
                last, timed_out, reached = str(err), False, reached or err.reached
                continue
            if reply.status != 200:
                detail = reply.body[:MAX_ERROR_DETAIL_CHARS].decode("utf-8", "replace")
                message = f"HTTP {reply.status} from {self.url}: {detail!r}"
                if reply.status in RETRYABLE_HTTP_STATUS:
                    last, timed_out, reached = message, reply.status == 408, True
                    continue
                raise LLMError(f"openai backend: {message}")
            try:
                return loads_json(reply.body, source=f"reply from {self.url}", max_bytes=self.max_reply_bytes)
            except InputError as err:
                raise LLMError(f"openai backend: non-JSON or malformed reply ({err})") from None
        spent = f"{tries} {'try' if tries == 1 else 'tries'}"
        if timed_out:
            raise LLMTimeoutError(
                f"openai backend: {self.url} did not answer within {self.timeout_s:g} s ({spent}, "
                f"deadline {self.deadline_s:g} s): {last}"
            )
        if reached:
            # The server is there but broken (resets, non-HTTP bytes, 5xx): a failed call, not a missing backend.
            raise LLMError(f"openai backend: {self.url} failed ({spent}): {last}")
        raise LLMUnavailableError(f"openai backend: cannot reach {self.url} ({spent}): {last}")

    def complete(
        self,
        prompt: str,
        *,
        json_schema: dict[str, Any] | None = None,
        grammar: str | None = None,
        max_tokens: int = DEFAULT_MAX_TOKENS,
        temperature: float = DEFAULT_TEMPERATURE,
        seed: int | None = None,
        stop: tuple[str, ...] = (),
    ) -> Completion:
        """Send one request (chat or completion route) and return its text and usage.

        Raises :class:`LLMError` (a bad or oversized reply, a refused request), :class:`LLMTimeoutError` (no
        complete reply within the limits) or :class:`LLMUnavailableError` (the endpoint cannot be reached).
        """
        body = self._body(prompt, json_schema, grammar, max_tokens, temperature, seed, stop)
        started = time.perf_counter()
        decoded = self._post(body)
        latency = time.perf_counter() - started
        shape: type[_ChatReply] | type[_TextReply] = _ChatReply if self.endpoint is Endpoint.CHAT else _TextReply
        try:
            reply = shape.model_validate(decoded)
        except ValidationError as err:
            raise LLMError(
                f"openai backend: unexpected response shape from {self.url}: {describe_validation_error(err)}"
            ) from None
        choice = reply.choices[0]
        text = (choice.message.content or "") if isinstance(choice, _ChatChoice) else choice.text
        usage = reply.usage or _Usage()
        return Completion(
            text=text,
            backend=self.name,
            model=self.model,
            prompt_tokens=usage.prompt_tokens or 0,
            completion_tokens=usage.completion_tokens or 0,
            latency_s=round(latency, 4),
            finish_reason=choice.finish_reason,
        )
