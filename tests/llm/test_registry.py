"""Choosing a backend by name, config file and environment (never a code edit)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pegboard.llm import BackendSpec, CachedBackend, LLMConfigError, default_registry, make_llm
from pegboard.llm.embedded import EmbeddedLlama
from pegboard.llm.openai_compat import OpenAICompatible


def test_builtin_names_and_unknown_backend() -> None:
    registry = default_registry()
    assert registry.names() == ["embedded", "openai"]
    with pytest.raises(LLMConfigError, match="unknown LLM backend 'nope'; known: embedded, openai"):
        registry.create("nope")
    with pytest.raises(LLMConfigError, match="already registered"):
        registry.register(BackendSpec("openai", "x:y"))
    with pytest.raises(LLMConfigError, match="bad options"):
        registry.create("openai", colour="red")


def test_default_is_embedded_and_lazy(tmp_path: Path) -> None:
    llm = make_llm(env={}, cache_dir=tmp_path, config_path=None)
    assert isinstance(llm, CachedBackend) and isinstance(llm.inner, EmbeddedLlama)
    assert llm.name == "embedded" and llm.inner._llama is None  # nothing loaded until a cache miss


def test_environment_selects_and_configures_openai(tmp_path: Path) -> None:
    env = {"PEGBOARD_LLM": "openai", "PEGBOARD_LLM_BASE_URL": "http://10.0.0.5:11434/v1",
           "PEGBOARD_LLM_MODEL": "qwen", "PEGBOARD_LLM_API_KEY_ENV": "OLLAMA_KEY",
           "PEGBOARD_LLM_CACHE_MODE": "replay", "XDG_CONFIG_HOME": str(tmp_path / "nothing")}
    llm = make_llm(env=env, cache_dir=tmp_path)
    inner = llm.inner
    assert isinstance(inner, OpenAICompatible)
    assert inner.url == "http://10.0.0.5:11434/v1/chat/completions" and inner.model == "qwen"
    assert inner.api_key_env == "OLLAMA_KEY" and llm.mode.value == "replay"


@pytest.mark.parametrize("suffix", [".json", ".toml"])
def test_config_file_profiles(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"llm{suffix}"
    if suffix == ".json":
        path.write_text(json.dumps({"default": "local", "profiles": {"local": {
            "backend": "openai", "base_url": "http://127.0.0.1:9/v1", "model": "tiny", "timeout_s": 5}}}))
    else:
        path.write_text('default = "local"\n[profiles.local]\nbackend = "openai"\n'
                        'base_url = "http://127.0.0.1:9/v1"\nmodel = "tiny"\ntimeout_s = 5\n')
    llm = make_llm(config_path=path, env={}, cache_dir=tmp_path / "c")
    assert isinstance(llm.inner, OpenAICompatible)
    assert llm.inner.model == "tiny" and llm.inner.timeout_s == 5
    # An explicit name beats the file's default; a plain backend name needs no profile.
    assert isinstance(make_llm("embedded", config_path=path, env={}, cache_dir=tmp_path).inner, EmbeddedLlama)


def test_bad_config_files_are_clear(tmp_path: Path) -> None:
    with pytest.raises(LLMConfigError, match="does not exist"):
        make_llm(config_path=tmp_path / "missing.json", env={})
    bad = tmp_path / "bad.json"
    bad.write_text('{"profiles": {"x": {"model": "m"}}}')
    with pytest.raises(LLMConfigError, match="bad LLM config"):
        make_llm(config_path=bad, env={})
    bad.write_text("{")
    with pytest.raises(LLMConfigError, match="bad LLM config"):
        make_llm(config_path=bad, env={})
