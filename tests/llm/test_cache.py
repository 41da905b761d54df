"""Response cache: keys, atomic JSON entries, layered directories and the cache modes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pegboard.llm import (
    CachedBackend,
    CacheMissError,
    CacheMode,
    Completion,
    CompletionRequest,
    LLMError,
    LLMRequestError,
    ResponseCache,
)


def _completion(text: str = "hello") -> Completion:
    return Completion(text=text, backend="b", model="m", prompt_tokens=3, completion_tokens=2, latency_s=0.5)


def test_key_is_stable_and_sensitive_to_every_parameter() -> None:
    base = CompletionRequest(prompt="p", max_tokens=10, temperature=0.0, seed=1, stop=("\n",), json_schema={"a": 1})
    assert base.key("b", "m") == CompletionRequest(**base.model_dump()).key("b", "m")
    variants = [
        base.model_copy(update={"prompt": "q"}), base.model_copy(update={"max_tokens": 11}),
        base.model_copy(update={"temperature": 0.5}), base.model_copy(update={"seed": 2}),
        base.model_copy(update={"stop": ()}), base.model_copy(update={"json_schema": {"a": 2}}),
        base.model_copy(update={"grammar": "root ::= x"}),
    ]
    keys = {v.key("b", "m") for v in variants} | {base.key("other", "m"), base.key("b", "other")}
    assert base.key("b", "m") not in keys and len(keys) == len(variants) + 2


def test_put_get_roundtrip_is_compact_and_marks_cached(tmp_path: Path) -> None:
    cache = ResponseCache(tmp_path)
    cache.put("ab" + "0" * 62, _completion())
    files = list(tmp_path.glob("ab/*.json"))
    assert len(files) == 1
    text = files[0].read_text()
    assert "\n" == text[-1] and ": " not in text and json.loads(text)["v"] == 1
    hit = cache.get("ab" + "0" * 62)
    assert hit is not None and hit.cached and hit.text == "hello" and hit.latency_s == 0.5
    assert cache.get("cd" + "0" * 62) is None
    assert len(cache) == 1


def test_layered_read_dirs_and_corrupt_entries(tmp_path: Path) -> None:
    shipped, user = tmp_path / "shipped", tmp_path / "user"
    ResponseCache(shipped).put("aa" + "1" * 62, _completion("from shipped"))
    layered = ResponseCache(user, [shipped])
    assert layered.get("aa" + "1" * 62).text == "from shipped"  # type: ignore[union-attr]
    bad = user / "bb" / ("bb" + "2" * 62 + ".json")
    bad.parent.mkdir(parents=True)
    bad.write_text("{not json")
    assert layered.get("bb" + "2" * 62) is None
    with pytest.raises(Exception, match="read-only"):
        ResponseCache(None, [shipped]).put("cc" + "3" * 62, _completion())


def test_cached_backend_modes(tmp_path: Path, fake_backend) -> None:  # type: ignore[no-untyped-def]
    cache = ResponseCache(tmp_path)
    llm = CachedBackend(fake_backend, cache)
    first = llm.complete("prompt", max_tokens=5)
    again = llm.complete("prompt", max_tokens=5)
    assert len(fake_backend.calls) == 1 and not first.cached and again.cached and again.text == first.text
    assert (llm.hits, llm.misses) == (1, 1)
    llm.complete("prompt", max_tokens=6)  # different sampling parameter: a new call
    assert len(fake_backend.calls) == 2

    replay = CachedBackend(fake_backend, cache, mode=CacheMode.REPLAY)
    assert replay.complete("prompt", max_tokens=5).cached
    with pytest.raises(CacheMissError, match="no cached"):
        replay.complete("never asked")

    readonly = CachedBackend(fake_backend, cache, mode="read-only")
    readonly.complete("fresh")
    assert cache.get(CompletionRequest(prompt="fresh").key("fake", "fake-1")) is None

    refresh = CachedBackend(fake_backend, cache, mode=CacheMode.REFRESH)
    refreshed = refresh.complete("prompt", max_tokens=5)
    assert not refreshed.cached and refreshed.text != first.text
    assert llm.complete("prompt", max_tokens=5).text == refreshed.text


class _RefusingBackend:
    """A test fake: refuses every request as over its context window, counting calls."""

    name, model = "fake", "fake-ctx"

    def __init__(self) -> None:
        self.calls = 0

    def complete(self, prompt: str, **_: object) -> Completion:
        self.calls += 1
        raise LLMRequestError("Requested tokens (2080) exceed context window of 2048")


def test_a_refused_request_is_recorded_and_replays_as_the_same_error(tmp_path: Path) -> None:
    inner = _RefusingBackend()
    live = CachedBackend(inner, ResponseCache(tmp_path))  # type: ignore[arg-type]
    with pytest.raises(LLMRequestError, match="context window"):
        live.complete("a long prompt")
    assert inner.calls == 1 and len(ResponseCache(tmp_path)) == 1
    # Replay fails the same call the same way (an LLMError the caller handles as a failed attempt), never a
    # cache miss that would skip the whole scene.
    replay = CachedBackend(inner, ResponseCache(None, [tmp_path]), mode=CacheMode.REPLAY)  # type: ignore[arg-type]
    with pytest.raises(LLMRequestError, match="context window") as caught:
        replay.complete("a long prompt")
    assert not isinstance(caught.value, CacheMissError) and isinstance(caught.value, LLMError)
    assert inner.calls == 1
    assert ResponseCache(tmp_path).get(CompletionRequest(prompt="a long prompt").key("fake", "fake-ctx")) is None
    # Other backend errors are not deterministic refusals: nothing is recorded.
    class Flaky(_RefusingBackend):
        def complete(self, prompt: str, **_: object) -> Completion:
            raise LLMError("HTTP 503")

    flaky_dir = tmp_path / "flaky"
    with pytest.raises(LLMError):
        CachedBackend(Flaky(), ResponseCache(flaky_dir)).complete("p")  # type: ignore[arg-type]
    assert len(ResponseCache(flaky_dir)) == 0
