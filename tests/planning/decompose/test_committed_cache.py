"""The committed bench100 response cache replays stage D with the embedded model, without loading it."""

from __future__ import annotations

import pytest

from pegboard.llm import CachedBackend, CacheMissError, CacheMode, ResponseCache, packaged_cache_dir
from pegboard.llm.embedded import EmbeddedLlama
from pegboard.model import Observation, PlanSource, Scene
from pegboard.planning.decompose import decompose_detailed


def test_every_bench100_scene_replays_from_the_committed_cache(
    bench_scenes: list[Scene], bench_observations: dict[str, Observation]
) -> None:
    # The committed cache must cover all of bench100 (perception seed 0), so `pegboard plan`, the demo and
    # the planner benchmark replay without loading the model.
    cache = ResponseCache(None, [packaged_cache_dir()])
    model = EmbeddedLlama()
    llm = CachedBackend(model, cache, mode=CacheMode.REPLAY)
    assert len(bench_scenes) == 100
    for scene in bench_scenes:
        scene_id = scene.id
        try:
            result = decompose_detailed(bench_observations[scene_id], scene.task.instruction, llm)
        except CacheMissError:
            pytest.fail(f"committed cache does not cover {scene_id}: rerun benchmarks/bench_decompose.py")
        assert result.pairs and all(c.cached for p in result.pairs for c in p.calls)
        assert all(p.plan.source in (PlanSource.LLM, PlanSource.FALLBACK) for p in result.pairs)
    assert model._llama is None  # the model was never loaded
