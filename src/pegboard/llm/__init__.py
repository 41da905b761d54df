"""Language-model backends: embedded llama.cpp (default, offline), any OpenAI-compatible endpoint, and a
response cache that makes reruns deterministic and free. Choose a backend with :func:`make_llm`."""

from pegboard.llm.base import (
    DEFAULT_MAX_TOKENS,
    Completion,
    CompletionRequest,
    LLMBackend,
    LLMError,
    LLMRequestError,
    LLMTimeoutError,
    LLMUnavailableError,
    make_request,
)
from pegboard.llm.cache import CachedBackend, CacheMissError, CacheMode, ResponseCache, packaged_cache_dir
from pegboard.llm.registry import (
    BackendSpec,
    LLMConfigError,
    LLMRegistry,
    default_registry,
    load_config,
    make_llm,
    resolve_backend,
)

__all__ = [
    "DEFAULT_MAX_TOKENS", "BackendSpec", "CacheMissError", "CacheMode", "CachedBackend", "Completion",
    "CompletionRequest", "LLMBackend", "LLMConfigError", "LLMError", "LLMRegistry", "LLMRequestError",
    "LLMTimeoutError", "LLMUnavailableError", "ResponseCache", "default_registry", "load_config", "make_llm",
    "make_request", "packaged_cache_dir", "resolve_backend",
]
