"""The language-model backend contract: one method, typed requests and results, and the errors it may raise.

A backend turns a prompt into text. Structured output is requested with a JSON schema (backends that can,
constrain decoding to it; others only ask for it) or, for llama.cpp-style engines, a GBNF grammar. Every call
reports its token counts and wall-clock latency so that planning cost can be measured per pair.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any, Protocol, runtime_checkable

from pydantic import BaseModel, ConfigDict, Field

DEFAULT_MAX_TOKENS = 128
"""Upper bound on generated tokens when a caller does not say (plans are short)."""

DEFAULT_TEMPERATURE = 0.0


class LLMError(RuntimeError):
    """A backend could not produce a completion (bad response, refused request)."""


class LLMUnavailableError(LLMError):
    """The backend cannot be reached or loaded at all (endpoint down, model file missing)."""


class LLMTimeoutError(LLMError):
    """The backend did not answer within its timeout, after all retries."""


class LLMRequestError(LLMError):
    """The backend refused this request as given (the prompt plus the completion over the model's context
    window): deterministic, so the same request fails the same way every time, and a response cache records
    the refusal like a completion (a replay must fail the same call the recorded run failed)."""


class CompletionRequest(BaseModel):
    """Everything that determines a completion: the cache key is derived from this plus backend and model."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    prompt: str
    json_schema: dict[str, Any] | None = None
    grammar: str | None = Field(default=None, description="A GBNF grammar (llama.cpp engines only).")
    max_tokens: int = Field(default=DEFAULT_MAX_TOKENS, ge=1)
    temperature: float = Field(default=DEFAULT_TEMPERATURE, ge=0.0)
    seed: int | None = None
    stop: tuple[str, ...] = ()

    def key(self, backend: str, model: str) -> str:
        """A stable hex digest of (backend, model, this request): the response-cache key."""
        payload = {"backend": backend, "model": model, **self.model_dump(mode="json")}
        text = json.dumps(payload, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()


class Completion(BaseModel):
    """One completion: the text and what it cost."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    text: str
    backend: str
    model: str
    prompt_tokens: int = Field(ge=0)
    completion_tokens: int = Field(ge=0)
    latency_s: float = Field(ge=0.0, description="Wall-clock seconds of the original call (not the cache read).")
    finish_reason: str | None = None
    cached: bool = Field(default=False, description="True when served from the response cache.")

    @property
    def total_tokens(self) -> int:
        """Prompt plus completion tokens."""
        return self.prompt_tokens + self.completion_tokens


@runtime_checkable
class LLMBackend(Protocol):
    """A language model that completes prompts. ``name`` and ``model`` identify it in cache keys and reports."""

    name: str
    model: str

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
        """Complete ``prompt``; raise :class:`LLMError` (or a subclass) when no completion can be produced."""
        ...


def make_request(
    prompt: str,
    *,
    json_schema: dict[str, Any] | None = None,
    grammar: str | None = None,
    max_tokens: int = DEFAULT_MAX_TOKENS,
    temperature: float = DEFAULT_TEMPERATURE,
    seed: int | None = None,
    stop: tuple[str, ...] = (),
) -> CompletionRequest:
    """Bundle :meth:`LLMBackend.complete` arguments into a :class:`CompletionRequest`."""
    return CompletionRequest(
        prompt=prompt,
        json_schema=json_schema,
        grammar=grammar,
        max_tokens=max_tokens,
        temperature=temperature,
        seed=seed,
        stop=tuple(stop),
    )
