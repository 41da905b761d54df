"""The committed bench100 response cache replays stage D with the embedded model, without loading it.

The cache covers the bench100 (and stress) scenes listed in its ``COVERAGE.json`` (perception seed 0), written by
``benchmarks/bench_decompose.py --write-coverage`` after a recording run; the demo scene is always among them.
"""

from __future__ import annotations

import json

import pytest

from pegboard.llm import CachedBackend, CacheMissError, CacheMode, ResponseCache, packaged_cache_dir
from pegboard.llm.embedded import EmbeddedLlama
from pegboard.model import Observation, PlanSource, Scene
from pegboard.planning.decompose import decompose_detailed

DEMO_SCENE = "b100_d06"


def test_every_covered_bench100_scene_replays_from_the_committed_cache(
    bench_scenes: list[Scene], bench_observations: dict[str, Observation]
) -> None:
    coverage = json.loads((packaged_cache_dir() / "COVERAGE.json").read_text(encoding="utf-8"))
    assert coverage["perception_seed"] == 0
    covered = set(coverage["suites"]["bench100"])
    assert DEMO_SCENE in covered and covered <= {s.id for s in bench_scenes}
    cache = ResponseCache(None, [packaged_cache_dir()])
    model = EmbeddedLlama()
    llm = CachedBackend(model, cache, mode=CacheMode.REPLAY)
    for scene in bench_scenes:
        if scene.id not in covered:
            continue
        try:
            result = decompose_detailed(bench_observations[scene.id], scene.task.instruction, llm)
        except CacheMissError:
            pytest.fail(f"committed cache does not cover {scene.id}: rerun benchmarks/bench_decompose.py")
        assert result.pairs and all(c.cached for p in result.pairs for c in p.calls)
        assert all(p.plan.source in (PlanSource.LLM, PlanSource.FALLBACK) for p in result.pairs)
    assert model._llama is None  # the model was never loaded
