"""Backend ``openai``: any OpenAI-compatible endpoint (Ollama, vLLM, llama.cpp server, hosted APIs).

Configured by base URL, model name and the *name* of an environment variable holding the API key (the key
itself never appears in configuration files or cache keys). Uses only the standard library (``urllib``).
Transient failures (connection refused, timeouts, HTTP 408/429/5xx) are retried a bounded number of times with
exponential backoff; then an :class:`LLMUnavailableError` or :class:`LLMTimeoutError` says which URL failed.
"""

from __future__ import annotations

import json
import logging
import os
import time
import urllib.error
import urllib.request
from collections.abc import Callable
from enum import Enum
from typing import Any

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
DEFAULT_TIMEOUT_S = 60.0
DEFAULT_MAX_RETRIES = 3
DEFAULT_BACKOFF_S = 0.5
MAX_BACKOFF_S = 8.0
RETRYABLE_HTTP_STATUS = frozenset({408, 409, 429, 500, 502, 503, 504})
SCHEMA_NAME = "pegboard_output"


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


class OpenAICompatible:
    """Backend ``openai``.

    Args:
        base_url: e.g. ``http://127.0.0.1:11434/v1`` (Ollama) or ``https://api.openai.com/v1``.
        model: the model name the server expects.
        api_key_env: name of the environment variable with the API key; unset or empty means no auth header.
        endpoint: ``chat`` or ``completion``.
        structured_output: how JSON schemas are sent (see :class:`StructuredOutput`).
        timeout_s: per-request socket timeout.
        max_retries: retries after the first try, for transient failures only.
        backoff_s: first retry delay; doubles each retry up to :data:`MAX_BACKOFF_S`.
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
        max_retries: int = DEFAULT_MAX_RETRIES,
        backoff_s: float = DEFAULT_BACKOFF_S,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not base_url.startswith(("http://", "https://")):
            raise ValueError(f"openai backend: base_url must start with http:// or https://, got {base_url!r}")
        if max_retries < 0 or timeout_s <= 0:
            raise ValueError("openai backend: max_retries must be >= 0 and timeout_s > 0")
        self.base_url = base_url.rstrip("/")
        self.model = model
        self.api_key_env = api_key_env
        self.endpoint = Endpoint(endpoint)
        self.structured_output = StructuredOutput(structured_output)
        self.timeout_s = timeout_s
        self.max_retries = max_retries
        self.backoff_s = backoff_s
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

    def _post(self, body: dict[str, Any]) -> dict[str, Any]:
        """POST with bounded retries; returns the decoded JSON response."""
        data = json.dumps(body).encode("utf-8")
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        key = os.environ.get(self.api_key_env, "") if self.api_key_env else ""
        if key:
            headers["Authorization"] = f"Bearer {key}"
        last: Exception | None = None
        timed_out = False
        for attempt in range(self.max_retries + 1):
            if attempt:
                delay = min(MAX_BACKOFF_S, self.backoff_s * (2 ** (attempt - 1)))
                logger.warning(
                    "openai backend: retry %d/%d in %.1f s after: %s", attempt, self.max_retries, delay, last
                )
                self._sleep(delay)
            request = urllib.request.Request(self.url, data=data, headers=headers, method="POST")
            try:
                with urllib.request.urlopen(request, timeout=self.timeout_s) as response:
                    payload = response.read().decode("utf-8")
            except urllib.error.HTTPError as err:
                detail = err.read().decode("utf-8", "replace")[:500]
                if err.code in RETRYABLE_HTTP_STATUS:
                    last, timed_out = LLMError(f"HTTP {err.code} from {self.url}: {detail}"), err.code == 408
                    continue
                raise LLMError(f"openai backend: HTTP {err.code} from {self.url}: {detail}") from err
            except TimeoutError as err:
                last, timed_out = err, True
                continue
            except urllib.error.URLError as err:
                timed_out = isinstance(err.reason, TimeoutError)
                last = err
                continue
            except ConnectionError as err:
                last, timed_out = err, False
                continue
            try:
                decoded = json.loads(payload)
            except json.JSONDecodeError as err:
                raise LLMError(f"openai backend: {self.url} answered with non-JSON: {payload[:200]!r}") from err
            if not isinstance(decoded, dict):
                raise LLMError(f"openai backend: {self.url} answered with a JSON {type(decoded).__name__}")
            return decoded
        tries = self.max_retries + 1
        if timed_out:
            raise LLMTimeoutError(
                f"openai backend: {self.url} did not answer within {self.timeout_s:g} s ({tries} tries): {last}"
            )
        raise LLMUnavailableError(f"openai backend: cannot reach {self.url} ({tries} tries): {last}")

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
        """Send one request (chat or completion route) and return its text and usage."""
        body = self._body(prompt, json_schema, grammar, max_tokens, temperature, seed, stop)
        started = time.perf_counter()
        decoded = self._post(body)
        latency = time.perf_counter() - started
        try:
            choice = decoded["choices"][0]
            if self.endpoint is Endpoint.CHAT:
                text = choice["message"].get("content") or ""
            else:
                text = choice["text"]
        except (KeyError, IndexError, TypeError, AttributeError) as err:
            raise LLMError(f"openai backend: unexpected response shape from {self.url}: {str(decoded)[:300]}") from err
        usage = decoded.get("usage") or {}
        return Completion(
            text=str(text),
            backend=self.name,
            model=self.model,
            prompt_tokens=int(usage.get("prompt_tokens") or 0),
            completion_tokens=int(usage.get("completion_tokens") or 0),
            latency_s=round(latency, 4),
            finish_reason=choice.get("finish_reason") if isinstance(choice, dict) else None,
        )
