"""``benchmarks/bench_decompose.py``: the coverage writer's record of which cache entries a replay used.

``--write-coverage --prune`` deletes every entry the recording cache did not see, so a cache that records nothing
would empty the committed cache."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import pytest

from pegboard.llm import CacheMode, CompletionRequest, LLMRequestError, ResponseCache
from pegboard.llm.base import Completion
from pegboard.llm.cache import CachedBackend


@pytest.fixture(scope="module")
def bench(benchmark_script: Callable[[str], ModuleType]) -> ModuleType:
    """``benchmarks/bench_decompose.py`` as a module."""
    return benchmark_script("bench_decompose")


class _NeverCalledBackend:
    """A test fake: replay must never reach the model."""

    name, model = "fake", "fake-1"

    def complete(self, prompt: str, **_: object) -> Completion:
        raise AssertionError(f"the model was called for {prompt!r}")


def test_recording_cache_sees_the_completions_and_refusals_a_replay_reads(bench: ModuleType, tmp_path: Path) -> None:
    writer = ResponseCache(tmp_path)
    answered = CompletionRequest(prompt="answered").key("fake", "fake-1")
    refused = CompletionRequest(prompt="refused").key("fake", "fake-1")
    unused = CompletionRequest(prompt="never replayed").key("fake", "fake-1")
    for key in (answered, unused):
        writer.put(key, Completion(text="{}", backend="fake", model="fake-1", prompt_tokens=1,
                                   completion_tokens=1, latency_s=0.0))
    writer.put_refusal(refused, LLMRequestError("exceeds context window"))

    recording = bench._RecordingCache(tmp_path)
    llm = CachedBackend(_NeverCalledBackend(), recording, mode=CacheMode.REPLAY)
    assert llm.complete("answered").cached
    with pytest.raises(LLMRequestError, match="context window"):
        llm.complete("refused")
    assert recording.used == {answered, refused}


def test_every_learned_perception_choice_has_a_perceiver(bench: ModuleType) -> None:
    from pegboard.evaluation.choices import PERCEPTION_CHOICES

    for kind in PERCEPTION_CHOICES:
        assert callable(bench._perceiver(kind, "finetuned", 0))
    with pytest.raises(SystemExit, match="unknown perception 'pixels'"):
        bench._perceiver("pixels", "finetuned", 0)
