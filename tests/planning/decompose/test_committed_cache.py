"""The committed bench100 response cache replays stage D with the embedded model, without loading it."""

from __future__ import annotations

import pytest

from pegboard.llm import CachedBackend, CacheMissError, CacheMode, ResponseCache, packaged_cache_dir
from pegboard.llm.embedded import EmbeddedLlama
from pegboard.model import Observation, PlanSource, Scene
from pegboard.planning.decompose import decompose_detailed

REPLAYED_SCENES = ("b100_i01", "b100_i02", "b100_i03", "b100_i04")
"""Scenes whose every call is in the committed cache (the first scenes of the bench100 run)."""


def test_replay_from_the_committed_cache(bench_scenes: list[Scene], bench_observations: dict[str, Observation]) -> None:
    cache = ResponseCache(None, [packaged_cache_dir()])
    if len(cache) == 0:
        pytest.skip("no committed LLM response cache")
    model = EmbeddedLlama()
    llm = CachedBackend(model, cache, mode=CacheMode.REPLAY)
    by_id = {s.id: s for s in bench_scenes}
    for scene_id in REPLAYED_SCENES:
        scene = by_id[scene_id]
        try:
            result = decompose_detailed(bench_observations[scene_id], scene.task.instruction, llm)
        except CacheMissError:
            pytest.fail(f"committed cache does not cover {scene_id}: rerun benchmarks/bench_decompose.py")
        assert result.pairs and all(c.cached for p in result.pairs for c in p.calls)
        assert all(p.plan.source in (PlanSource.LLM, PlanSource.FALLBACK) for p in result.pairs)
    assert model._llama is None  # the model was never loaded
