"""Choosing a language-model backend by name: a registry of lazy entry points, profiles from a config file,
and environment overrides. Selecting a backend is configuration, never a code edit.

Resolution of :func:`make_llm`:

1. the name passed in (``--llm NAME``), else ``$PEGBOARD_LLM``, else the config file's ``default``, else
   ``embedded``;
2. a name is either a profile in the config file (``{"backend": "openai", "base_url": ...}``) or a registered
   backend name used with default options;
3. ``$PEGBOARD_LLM_BASE_URL``, ``$PEGBOARD_LLM_MODEL`` and ``$PEGBOARD_LLM_API_KEY_ENV`` override the options
   of an ``openai`` backend;
4. the result is wrapped in a :class:`~pegboard.llm.cache.CachedBackend` reading the committed package cache
   and a user cache (``$PEGBOARD_LLM_CACHE_DIR`` or ``<user cache>/llm``), in ``$PEGBOARD_LLM_CACHE_MODE``
   (``read-write`` by default).

Config file (JSON, or TOML when it ends in ``.toml``), found at ``--llm-config``, ``$PEGBOARD_LLM_CONFIG`` or
``<user config>/pegboard/llm.json``::

    {"default": "ollama",
     "profiles": {"ollama": {"backend": "openai", "base_url": "http://127.0.0.1:11434/v1",
                             "model": "qwen2.5:7b", "api_key_env": "OLLAMA_KEY"}}}
"""

from __future__ import annotations

import importlib
import inspect
import json
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from pegboard.io import user_cache_dir
from pegboard.llm.base import LLMBackend
from pegboard.llm.cache import CachedBackend, CacheMode, ResponseCache, packaged_cache_dir

DEFAULT_BACKEND = "embedded"
ENV_NAME = "PEGBOARD_LLM"
ENV_CONFIG = "PEGBOARD_LLM_CONFIG"
ENV_BASE_URL = "PEGBOARD_LLM_BASE_URL"
ENV_MODEL = "PEGBOARD_LLM_MODEL"
ENV_API_KEY_ENV = "PEGBOARD_LLM_API_KEY_ENV"
ENV_CACHE_DIR = "PEGBOARD_LLM_CACHE_DIR"
ENV_CACHE_MODE = "PEGBOARD_LLM_CACHE_MODE"


class LLMConfigError(ValueError):
    """A backend name, profile or config file is wrong; the message names which and why."""


@dataclass(frozen=True)
class BackendSpec:
    """A registered backend: its name, a lazy ``"module:Class"`` entry point and default options."""

    name: str
    entry_point: str
    defaults: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""


@dataclass
class LLMRegistry:
    """Backend specs by name. Instances are independent (no process-global registry)."""

    specs: dict[str, BackendSpec] = field(default_factory=dict)

    def register(self, spec: BackendSpec) -> None:
        """Add ``spec``; a name may be registered once."""
        if spec.name in self.specs:
            raise LLMConfigError(f"LLM backend {spec.name!r} is already registered")
        self.specs[spec.name] = spec

    def names(self) -> list[str]:
        """Registered backend names, sorted."""
        return sorted(self.specs)

    def create(self, name: str, **options: Any) -> LLMBackend:
        """Instantiate backend ``name`` with its defaults updated by ``options``."""
        if name not in self.specs:
            raise LLMConfigError(f"unknown LLM backend {name!r}; known: {', '.join(self.names())}")
        spec = self.specs[name]
        module_name, _, attr = spec.entry_point.partition(":")
        factory = getattr(importlib.import_module(module_name), attr)
        try:
            backend = factory(**{**spec.defaults, **options})
        except (TypeError, ValueError) as err:
            raise LLMConfigError(f"LLM backend {name!r}: bad options {sorted(options)}: {err}") from err
        return backend


def default_registry() -> LLMRegistry:
    """A fresh registry with the built-in backends ``embedded`` and ``openai``."""
    registry = LLMRegistry()
    registry.register(BackendSpec(
        "embedded", "pegboard.llm.embedded:EmbeddedLlama",
        description="gemma-3-270m (Q4_K_M) in-process through llama.cpp; offline default",
    ))
    registry.register(BackendSpec(
        "openai", "pegboard.llm.openai_compat:OpenAICompatible",
        description="any OpenAI-compatible endpoint: base_url, model, api_key_env",
    ))
    return registry


class Profile(BaseModel):
    """One named backend configuration in a config file."""

    model_config = ConfigDict(extra="allow")

    backend: str


class LLMConfigFile(BaseModel):
    """The LLM config file: a default profile name and named profiles."""

    model_config = ConfigDict(extra="forbid")

    default: str | None = None
    profiles: dict[str, Profile] = Field(default_factory=dict)


def default_config_path() -> Path:
    """``$XDG_CONFIG_HOME/pegboard/llm.json`` (or ``~/.config/...``)."""
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "pegboard" / "llm.json"


def load_config(path: Path | None, *, env: Mapping[str, str]) -> LLMConfigFile:
    """Read the config file at ``path`` (or ``$PEGBOARD_LLM_CONFIG``, or the default path if it exists)."""
    explicit = path or (Path(env[ENV_CONFIG]) if env.get(ENV_CONFIG) else None)
    candidate = explicit or default_config_path()
    if not candidate.exists():
        if explicit is not None:
            raise LLMConfigError(f"{candidate}: LLM config file does not exist")
        return LLMConfigFile()
    try:
        text = candidate.read_text(encoding="utf-8")
        raw = tomllib.loads(text) if candidate.suffix == ".toml" else json.loads(text)
        return LLMConfigFile.model_validate(raw)
    except (OSError, ValueError, tomllib.TOMLDecodeError) as err:
        detail = err.errors()[0]["msg"] if isinstance(err, ValidationError) else str(err)
        raise LLMConfigError(f"{candidate}: bad LLM config: {detail}") from err


def resolve_backend(
    name: str | None, *, config: LLMConfigFile, env: Mapping[str, str]
) -> tuple[str, dict[str, Any]]:
    """(registered backend name, options) for a profile or backend name, after environment overrides."""
    chosen = name or env.get(ENV_NAME) or config.default or DEFAULT_BACKEND
    if chosen in config.profiles:
        profile = config.profiles[chosen].model_dump()
        backend = str(profile.pop("backend"))
        options: dict[str, Any] = dict(profile)
    else:
        backend, options = chosen, {}
    if backend == "openai":
        for var, option in ((ENV_BASE_URL, "base_url"), (ENV_MODEL, "model"), (ENV_API_KEY_ENV, "api_key_env")):
            if env.get(var):
                options[option] = env[var]
    return backend, options


def make_llm(
    name: str | None = None,
    *,
    config_path: Path | None = None,
    env: Mapping[str, str] | None = None,
    cache_dir: Path | None = None,
    cache_mode: CacheMode | str | None = None,
    registry: LLMRegistry | None = None,
    use_packaged_cache: bool = True,
) -> CachedBackend:
    """Build the configured backend wrapped in its response cache (see the module docstring for the order)."""
    environ = os.environ if env is None else env
    config = load_config(config_path, env=environ)
    backend_name, options = resolve_backend(name, config=config, env=environ)
    backend = (registry or default_registry()).create(backend_name, **options)
    write_dir = cache_dir or (Path(environ[ENV_CACHE_DIR]) if environ.get(ENV_CACHE_DIR) else user_cache_dir() / "llm")
    read_dirs = [packaged_cache_dir()] if use_packaged_cache and packaged_cache_dir() != write_dir else []
    mode = CacheMode(cache_mode or environ.get(ENV_CACHE_MODE) or CacheMode.READ_WRITE)
    return CachedBackend(backend, ResponseCache(write_dir, read_dirs), mode=mode)


_IDENTITY_TYPES = (str, int, float, bool, type(None))


def describe_llm(
    name: str | None = None,
    *,
    config_path: Path | None = None,
    env: Mapping[str, str] | None = None,
    registry: LLMRegistry | None = None,
) -> dict[str, Any]:
    """What :func:`make_llm` would build, as plain JSON, without building it (no model load, no network).

    The backend name and every constructor option after the config file and environment overrides, with the
    constructor's defaults filled in (the base URL, model, route, structured-output style, limits): what a stage
    cache key must hold so that pointing the same ``--llm`` name at another endpoint or model recomputes.
    Callables (an injected ``sleep``) are left out; the API key never appears, only its variable's name.
    """
    environ = os.environ if env is None else env
    config = load_config(config_path, env=environ)
    backend_name, options = resolve_backend(name, config=config, env=environ)
    specs = (registry or default_registry()).specs
    if backend_name not in specs:
        raise LLMConfigError(f"unknown LLM backend {backend_name!r}; known: {', '.join(sorted(specs))}")
    spec = specs[backend_name]
    module_name, _, attr = spec.entry_point.partition(":")
    factory = getattr(importlib.import_module(module_name), attr)
    resolved: dict[str, Any] = {}
    for parameter in inspect.signature(factory).parameters.values():
        if parameter.default is not inspect.Parameter.empty:
            resolved[parameter.name] = parameter.default
    resolved.update(spec.defaults)
    resolved.update(options)
    described = {
        key: (value.value if isinstance(value, Enum) else value)
        for key, value in resolved.items()
    }
    return {
        "backend": backend_name,
        "options": {k: v for k, v in sorted(described.items()) if isinstance(v, _IDENTITY_TYPES)},
    }
