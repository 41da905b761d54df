"""A response cache for language-model calls, and a backend wrapper that uses it.

Entries are keyed by backend name, model name, prompt and every sampling parameter (see
:meth:`CompletionRequest.key`), stored one compact JSON file per entry under a two-character shard directory,
and written atomically, so an interrupted run keeps every finished call and a rerun is deterministic and free.
The prompt itself is not stored (only its digest is in the key), which keeps a committed cache small.

A cache may read from several directories (e.g. the committed bench100 cache shipped in the package, then a
user cache) and writes to one.

A request the backend refused as given (:class:`~pegboard.llm.base.LLMRequestError`: the prompt plus the
completion over the context window) is recorded too, as an entry holding the error message instead of a
completion: the refusal is deterministic, and without it a replay would miss a call that the recorded run made
and failed, and skip a scene that the recorded run scored.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from enum import Enum
from importlib import resources
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from pegboard.io import InputError, atomic_write_text, describe_validation_error, read_json
from pegboard.llm.base import (
    DEFAULT_MAX_TOKENS,
    DEFAULT_TEMPERATURE,
    Completion,
    LLMBackend,
    LLMError,
    LLMRequestError,
    LLMUnavailableError,
    make_request,
)

logger = logging.getLogger(__name__)

CACHE_FORMAT_VERSION = 1
ENTRY_SUFFIX = ".json"


class CacheMissError(LLMUnavailableError):
    """A read-only cache had no entry for a request (replay of a run that never made this call)."""


def packaged_cache_dir() -> Path:
    """The response cache committed inside the package (bench100 replays)."""
    return Path(str(resources.files("pegboard") / "data" / "llm_cache"))


class ResponseCache:
    """Completions on disk, keyed by request digest.

    Args:
        write_dir: where new entries go (created on first write); None makes the cache read-only.
        read_dirs: extra directories searched after ``write_dir``, in order.
    """

    def __init__(self, write_dir: Path | None, read_dirs: Sequence[Path] = ()) -> None:
        self.write_dir = write_dir
        self.read_dirs = [d for d in ([write_dir] if write_dir else []) + list(read_dirs)]

    @staticmethod
    def _relpath(key: str) -> Path:
        return Path(key[:2]) / f"{key}{ENTRY_SUFFIX}"

    def get(self, key: str) -> Completion | None:
        """The cached completion for ``key``, marked ``cached=True``, or None (also for a recorded refusal:
        :meth:`lookup` tells the two apart).

        A corrupt entry (unreadable, not UTF-8, not JSON, over the input limits of :func:`pegboard.io.read_json`,
        not an object, another format version, or not a valid completion) is logged as a warning and counts as a
        miss; the next read directory is then tried.
        """
        found = self.lookup(key)
        return found if isinstance(found, Completion) else None

    def lookup(self, key: str) -> Completion | LLMRequestError | None:
        """The cached completion for ``key``, the recorded refusal of that request (an error to raise), or None
        (see :meth:`get` for corrupt entries)."""
        for directory in self.read_dirs:
            path = directory / self._relpath(key)
            if not path.exists():
                continue
            try:
                raw = read_json(path)
            except InputError as err:
                logger.warning("ignoring unreadable cache entry (%s); treating it as a miss", err)
                continue
            if not isinstance(raw, dict):
                logger.warning("ignoring cache entry %s: not a JSON object; treating it as a miss", path)
                continue
            if raw.pop("v", None) != CACHE_FORMAT_VERSION:
                logger.warning("ignoring cache entry %s: unknown format version", path)
                continue
            if set(raw) == {"error"} and isinstance(raw["error"], str):
                return LLMRequestError(raw["error"])
            try:
                return Completion.model_validate({**raw, "cached": True})
            except ValidationError as err:
                logger.warning(
                    "ignoring invalid cache entry %s (%s); treating it as a miss", path, describe_validation_error(err)
                )
        return None

    def put(self, key: str, completion: Completion) -> None:
        """Store ``completion`` under ``key`` (atomic write, compact JSON)."""
        if self.write_dir is None:
            raise LLMError("this response cache is read-only")
        data = {"v": CACHE_FORMAT_VERSION, **completion.model_dump(mode="json", exclude={"cached"})}
        atomic_write_text(
            self.write_dir / self._relpath(key), json.dumps(data, separators=(",", ":"), sort_keys=True) + "\n"
        )

    def put_refusal(self, key: str, error: LLMRequestError) -> None:
        """Record that the backend refused the request ``key`` (atomic write, compact JSON)."""
        if self.write_dir is None:
            raise LLMError("this response cache is read-only")
        data = {"v": CACHE_FORMAT_VERSION, "error": str(error)}
        atomic_write_text(
            self.write_dir / self._relpath(key), json.dumps(data, separators=(",", ":"), sort_keys=True) + "\n"
        )

    def __len__(self) -> int:
        keys = {p.stem for d in self.read_dirs if d.exists() for p in d.glob(f"??/*{ENTRY_SUFFIX}")}
        return len(keys)


class CacheMode(str, Enum):
    """How :class:`CachedBackend` uses its cache."""

    READ_WRITE = "read-write"
    """Serve hits; call the backend on a miss and store the result."""
    READ_ONLY = "read-only"
    """Serve hits; call the backend on a miss but store nothing."""
    REPLAY = "replay"
    """Serve hits; a miss is a :class:`CacheMissError` (the backend is never called)."""
    REFRESH = "refresh"
    """Always call the backend and overwrite the entry."""


class CachedBackend:
    """Wraps a backend with a :class:`ResponseCache`; has the same interface and the same name and model."""

    def __init__(
        self, inner: LLMBackend, cache: ResponseCache, *, mode: CacheMode | str = CacheMode.READ_WRITE
    ) -> None:
        self.inner = inner
        self.cache = cache
        self.mode = CacheMode(mode)
        self.name = inner.name
        self.model = inner.model
        self.hits = 0
        self.misses = 0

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
        """Answer from the cache if possible, else from the wrapped backend (see :class:`CacheMode`)."""
        request = make_request(
            prompt, json_schema=json_schema, grammar=grammar, max_tokens=max_tokens,
            temperature=temperature, seed=seed, stop=stop,
        )
        key = request.key(self.name, self.model)
        if self.mode is not CacheMode.REFRESH:
            hit = self.cache.lookup(key)
            if isinstance(hit, LLMRequestError):
                self.hits += 1
                raise hit  # the recorded run's backend refused this very request
            if hit is not None:
                self.hits += 1
                return hit
        if self.mode is CacheMode.REPLAY:
            raise CacheMissError(
                f"replay: no cached {self.name}/{self.model} response for request {key[:12]} "
                f"(run once without replay to fill the cache)"
            )
        self.misses += 1
        store = self.mode in (CacheMode.READ_WRITE, CacheMode.REFRESH) and self.cache.write_dir is not None
        try:
            completion = self.inner.complete(
                prompt, json_schema=json_schema, grammar=grammar, max_tokens=max_tokens,
                temperature=temperature, seed=seed, stop=stop,
            )
        except LLMRequestError as err:
            if store:
                self.cache.put_refusal(key, err)
            raise
        if store:
            self.cache.put(key, completion)
        return completion
