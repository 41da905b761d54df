"""Evaluation figures: replays of two dev scenes (no language model) and hand-built records."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import pytest

from pegboard.evaluation.bench import CONFIGS, BenchConfig, run_scene
from pegboard.evaluation.cache import StageCache
from pegboard.evaluation.figures import (
    FIGURE_NAMES,
    GoalRecord,
    PairRecord,
    SceneRecord,
    build_evaluation_figures,
    ecdf,
    morphology_summary,
    stage_d_rows,
    write_figures,
)
from pegboard.evaluation.pipeline import PipelineConfig, StageChoice
from pegboard.scenes import load_suite

pytest.importorskip("matplotlib")

MIN_PNG_BYTES = 8_000
"""A rendered figure with axes, labels and data is tens of kB; an empty canvas is a few kB."""


def _assert_real_png(path: Path) -> None:
    from matplotlib.image import imread

    assert path.exists(), path
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert path.stat().st_size > MIN_PNG_BYTES, f"{path.name} is only {path.stat().st_size} bytes"
    pixels = imread(path)
    assert pixels.shape[0] > 200 and pixels.shape[1] > 400
    assert float(pixels[..., :3].std()) > 0.05, f"{path.name} is (nearly) one colour"


def _fallback_without_cross() -> PipelineConfig:
    base = CONFIGS["D-fallback"].pipeline
    assert base is not None
    c = base()
    return PipelineConfig(perception=c.perception, decompose=c.decompose, augment=c.augment,
                          topo=StageChoice("topo", {"cross": False}))


def test_figures_from_replays_of_two_dev_scenes_agree_with_the_bench(tmp_path: Path) -> None:
    # No language model: stage D is the fallback template; TOPO without cross-pair edges gives unmet tokens.
    dev = load_suite("dev").scenes
    scenes = [next(s for s in dev if s.id == "dev_i02"), next(s for s in dev if s.id == "dev_d01")]
    configs = {"D-fallback": BenchConfig("D-fallback", "fallback D", pipeline=CONFIGS["D-fallback"].pipeline),
               "fallback-cross": BenchConfig("fallback-cross", "fallback D, TOPO w.o. cross",
                                             pipeline=_fallback_without_cross)}
    cache = StageCache(tmp_path / "stages")
    run, paths, summary = build_evaluation_figures(
        scenes, cache, tmp_path / "figures", configs={k: c.pipeline for k, c in configs.items() if c.pipeline})
    assert [p.name for p in paths] == list(FIGURE_NAMES)
    for path in paths:
        _assert_real_png(path)
    assert run.skipped == {"D-fallback": [], "fallback-cross": []}
    # Only TOPO differs: the second configuration shares the first one's stage D.
    assert run.stage_d == {"D-fallback": ["fallback-cross"]}
    for name, records in run.records.items():
        assert [r.scene_id for r in records] == ["dev_i02", "dev_d01"]
        for record, scene in zip(records, scenes, strict=True):
            bench = run_scene(configs[name], scene, cache)
            assert (record.success, record.unmet) == (bench.metrics["success"], bench.metrics["unmet"])
            assert record.steps == bench.metrics["out_steps"]
            assert record.dependency == scene.dependency.value
            assert len(record.goals) == len(scene.goal_pairs)
            assert record.unmet == len(record.failures)
            # Every goal of an executable plan is assembled cleanly; a plan with unmet tokens spoils some goal.
            assert all(g.assembled for g in record.goals) == bench.metrics["executable"]
            assert all(p.attempts == 0 for p in record.pairs)  # stage D asked no language model
        assert summary[name]["all"]["scenes"] == 2
        assert summary[name]["dependent"]["scenes"] == 1 and summary[name]["independent"]["scenes"] == 1
    assert all(r.unmet == 0 for r in run.records["D-fallback"])
    assert all(r.unmet > 0 for r in run.records["fallback-cross"])
    assert summary["fallback-cross"]["all"]["unmet_zero_share"] == 0.0


def _record(config: str, scene: str, dependency: str, pairs: list[str], unmet: int, *,
            attempts: Sequence[tuple[int, int | None]] = ()) -> SceneRecord:
    from pegboard.evaluation.morphology import mean_chunk_length, switch_rate

    return SceneRecord(
        config=config, scene_id=scene, dependency=dependency, success=unmet == 0, planned=True, steps=len(pairs),
        switch_rate=switch_rate(pairs), chunk_length=mean_chunk_length(pairs), unmet=unmet,
        failures=tuple(("pick: clear", i) for i in range(unmet)),
        pairs=tuple(PairRecord("circle_peg_in_hole", "S", n, at) for n, at in attempts),
        goals=(GoalRecord("circle_peg_in_hole", "S", unmet == 0), GoalRecord("gear_on_shaft", "M", True)),
    )


def _hand_built() -> dict[str, list[SceneRecord]]:
    llm = [(1, 1), (2, 2), (5, None)]
    return {
        "C0": [_record("C0", "s1", "independent", ["a", "a", "b", "b"], 0, attempts=llm),
               _record("C0", "s2", "dependent", ["a", "a", "a", "b"], 0, attempts=llm)],
        "A4-stage": [_record("A4-stage", "s1", "independent", ["a", "b", "a", "b"], 2, attempts=llm),
                     _record("A4-stage", "s2", "dependent", ["a", "b", "a", "b"], 5, attempts=llm)],
    }


def test_morphology_summary_on_hand_built_records() -> None:
    summary = morphology_summary(_hand_built())
    c0, stage = summary["C0"], summary["A4-stage"]
    assert c0["all"]["switch_rate_mean"] == pytest.approx((1 / 3 + 1 / 3) / 2, abs=1e-4)
    assert c0["independent"]["chunk_length_mean"] == 2.0 and c0["dependent"]["chunk_length_mean"] == 2.0
    assert stage["all"]["switch_rate_mean"] == 1.0 and stage["all"]["chunk_length_mean"] == 1.0
    assert (stage["all"]["unmet_mean"], stage["all"]["unmet_max"], stage["all"]["unmet_zero_share"]) == (3.5, 5, 0.0)
    assert (c0["all"]["success_rate"], stage["all"]["success_rate"]) == (100.0, 0.0)


def test_ecdf_steps() -> None:
    assert ecdf([0, 0, 3, 1]) == ([0, 1, 3], [0.5, 0.75, 1.0])
    assert ecdf([]) == ([], [])


def test_stage_d_figures_show_one_row_per_distinct_stage_d() -> None:
    records = _hand_built()
    rows = stage_d_rows(records, {"C0": ["A4-stage"]})
    assert list(rows) == ["C0 (D also in A4-stage)"]
    assert [p.accepted_at for p in rows["C0 (D also in A4-stage)"]] == [1, 2, None, 1, 2, None]
    assert list(stage_d_rows(records, None)) == ["C0", "A4-stage"]


def test_every_figure_draws_from_hand_built_records(tmp_path: Path) -> None:
    paths = write_figures(_hand_built(), tmp_path, stage_d={"C0": ["A4-stage"]})
    for path in paths:
        _assert_real_png(path)


def test_no_records_is_an_error_not_empty_figures(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no scene records"):
        write_figures({"C0": []}, tmp_path)
    assert not any(tmp_path.iterdir())
