"""The stage cache: keys change with config and inputs, entries replay exactly, corrupt entries are misses."""

from __future__ import annotations

from pathlib import Path

from pegboard.evaluation.cache import StageCache, cache_key
from pegboard.model import GlobalPlan, Scene
from pegboard.world import global_plan


def test_key_depends_on_stage_config_and_inputs(s0_ref_scene: Scene) -> None:
    base = cache_key("T", {"prune": True}, [s0_ref_scene])
    assert base == cache_key("T", {"prune": True}, [s0_ref_scene])
    assert base != cache_key("T", {"prune": False}, [s0_ref_scene])
    assert base != cache_key("S", {"prune": True}, [s0_ref_scene])
    moved = s0_ref_scene.model_copy(deep=True)
    moved.parts[0].pose.x_m += 0.001
    assert base != cache_key("T", {"prune": True}, [moved])
    # Key order in a config mapping does not matter.
    assert cache_key("T", {"a": 1, "b": 2}, []) == cache_key("T", {"b": 2, "a": 1}, [])


def test_round_trip_and_miss(tmp_path: Path, s0_ref_scene: Scene) -> None:
    cache = StageCache(tmp_path)
    plan = global_plan(s0_ref_scene)
    key = cache_key("T", {}, [s0_ref_scene])
    assert cache.get("T", key, GlobalPlan) is None
    cache.put("T", key, plan)
    assert cache.get("T", key, GlobalPlan) == plan
    assert [p.name for p in cache.entries("T")] == [f"{key}.json"]
    assert not list(tmp_path.rglob("*.tmp"))


def test_corrupt_entry_is_a_miss(tmp_path: Path, s0_ref_scene: Scene) -> None:
    cache = StageCache(tmp_path)
    key = cache_key("T", {}, [])
    cache.put("T", key, global_plan(s0_ref_scene))
    cache.path("T", key).write_text('{"schema_version": 1, "stage": "T", "artifact": {"steps": 3}}')
    assert cache.get("T", key, GlobalPlan) is None
    cache.path("T", key).write_text("{not json")
    assert cache.get("T", key, GlobalPlan) is None
