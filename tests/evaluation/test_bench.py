"""``pegboard bench``: configurations run and score like C0, resume from per-scene files, and refuse bad input."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest

from pegboard.evaluation.bench import CONFIGS, BenchConfig, BenchError, pipeline_config, run_bench
from pegboard.evaluation.cache import StageCache
from pegboard.scenes.suites import load_suite

CliRunner = Callable[[list[str]], tuple[int, str]]


def test_fallback_row_runs_scores_and_resumes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    scenes = load_suite("dev").scenes[:2]
    cache = StageCache(tmp_path / "cache")
    first = run_bench("D-fallback", scenes, "dev", cache=cache, work_dir=tmp_path / "work", out_dir=tmp_path / "out",
                      progress=False)
    assert first["scenes"] == 2 and first["table2"] is not None and first["table3"] is not None
    written = json.loads((tmp_path / "out" / "D-fallback" / "dev.json").read_text())
    assert written["table2"] == first["table2"] and "manifest" in written
    assert (tmp_path / "out" / "D-fallback" / "dev.md").read_text().startswith("# D-fallback on dev")

    # A second run reads the per-scene files instead of planning again.
    import pegboard.evaluation.bench as bench

    def _no_run(*_: object) -> None:
        raise AssertionError("a finished scene was planned again")

    monkeypatch.setattr(bench, "run_scene", _no_run)
    again = run_bench("D-fallback", scenes, "dev", cache=cache, work_dir=tmp_path / "work", out_dir=tmp_path / "o2",
                      progress=False)
    assert again["table2"] == first["table2"]


def test_baseline_gets_c0s_cached_observation(tmp_path: Path) -> None:
    pytest.importorskip("gtpyhop")
    scenes = load_suite("dev").scenes[:2]
    cache = StageCache(tmp_path / "cache")
    run_bench("D-fallback", scenes, "dev", cache=cache, work_dir=tmp_path / "w", out_dir=tmp_path / "o",
              progress=False)
    entries = sorted((tmp_path / "cache" / "P").glob("*.json"))
    summary = run_bench("C1", scenes, "dev", cache=cache, work_dir=tmp_path / "w", out_dir=tmp_path / "o",
                        progress=False)
    assert sorted((tmp_path / "cache" / "P").glob("*.json")) == entries  # no new Observation was computed
    assert summary["scenes"] == 2 and "table3" not in summary and summary["paper_table2"]["success_rate_global"] == 73.0


def test_pending_and_unknown_configurations_refuse(tmp_path: Path, run_cli: CliRunner,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(BenchError, match="unknown configuration"):
        run_bench("C9", [], "dev", cache=StageCache(tmp_path), work_dir=tmp_path, out_dir=tmp_path, progress=False)
    # Every shipped configuration runs now; a pending one (a row whose parts are not built) must still refuse.
    pending = "X-pending"
    monkeypatch.setitem(CONFIGS, pending, BenchConfig(pending, "a test row", pending="its planner is not built"))
    for name, message in (("C9", "unknown configuration"), (pending, "cannot run yet")):
        code, output = run_cli(["bench", "--config", name, "--suite", "dev", "--out", str(tmp_path / "r")])
        assert code == 2 and message in output and output.count("\n") <= 2, output


def test_replay_without_any_cached_response_is_one_line_exit_2(tmp_path: Path, run_cli: CliRunner,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    # dev scenes are not in the committed LLM cache, and the writable cache is an empty directory here.
    monkeypatch.setenv("PEGBOARD_LLM_CACHE_DIR", str(tmp_path / "llm"))
    code, output = run_cli(["bench", "--config", "C0", "--suite", "dev", "--limit", "1", "--replay",
                            "--out", str(tmp_path / "r"), "--cache-dir", str(tmp_path / "c"),
                            "--work-dir", str(tmp_path / "w")])
    assert code == 2 and "no scene of dev is in the LLM response cache" in output, output
    assert not (tmp_path / "r" / "C0" / "dev.json").exists() or json.loads(
        (tmp_path / "r" / "C0" / "dev.json").read_text())["scenes"] == 0


def test_a32_uses_the_logits_checkpoint_and_unknown_checkpoints_refuse(tmp_path: Path) -> None:
    from pegboard.evaluation.pipeline import PipelineError
    from pegboard.evaluation.stages import augment_jstrans, decompose_fallback_only
    from pegboard.perception import NoisyTruthPerception

    scene = load_suite("train").scenes[10]
    obs = NoisyTruthPerception(seed=0).observe(scene)
    local = decompose_fallback_only(obs, scene.task.instruction)
    assert augment_jstrans(local, obs, checkpoint="logits").stage == "S"
    with pytest.raises(PipelineError, match="unknown JS-Trans checkpoint"):
        augment_jstrans(local, obs, checkpoint="nope")
    assert CONFIGS["A3.2"].pipeline is not None
    assert CONFIGS["A3.2"].pipeline().augment.options == {"checkpoint": "logits"}


def test_a_run_perception_applies_to_every_configuration_not_defined_by_its_own(tmp_path: Path) -> None:
    from pegboard.evaluation.bench import pipeline_config

    assert pipeline_config(CONFIGS["D-fallback"], "learned").perception.options["detector"] == "maskrcnn"
    assert pipeline_config(CONFIGS["C1"], "learned-masks").perception.options["detector"] == "masks"
    assert pipeline_config(CONFIGS["A1"]).perception.options["semantic"] == "pretrained"
    assert pipeline_config(CONFIGS["A3.1"]).augment.options == {"checkpoint": "embedding"}
    with pytest.raises(BenchError, match="defined with perception learned-pretrained"):
        run_bench("A1", [], "dev", cache=StageCache(tmp_path), work_dir=tmp_path, out_dir=tmp_path, progress=False,
                  perception="learned")
    with pytest.raises(BenchError, match="unknown perception"):
        run_bench("C1", [], "dev", cache=StageCache(tmp_path), work_dir=tmp_path, out_dir=tmp_path, progress=False,
                  perception="x-ray")


def test_a_run_on_learned_perception_writes_its_own_results(tmp_path: Path) -> None:
    pytest.importorskip("mujoco")
    scenes = load_suite("dev").scenes[:1]
    summary = run_bench("D-fallback", scenes, "dev", cache=StageCache(tmp_path / "c"), work_dir=tmp_path / "w",
                        out_dir=tmp_path / "o", progress=False, perception="learned-masks")
    assert summary["perception"] == "learned-masks" and summary["scenes"] == 1
    assert (tmp_path / "o" / "D-fallback" / "dev@learned-masks.json").exists()
    assert not (tmp_path / "o" / "D-fallback" / "dev.json").exists()


def test_all_and_config_together_are_one_line_exit_2(tmp_path: Path, run_cli: CliRunner) -> None:
    code, output = run_cli(["bench", "--all", "--config", "C1", "--suite", "dev", "--out", str(tmp_path / "r")])
    assert code == 2 and "--all and --config" in output and output.count("\n") <= 2, output


@pytest.mark.slow
def test_all_replays_every_runnable_configuration_and_draws_the_figures(tmp_path: Path, run_cli: CliRunner,
                                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("matplotlib")
    monkeypatch.setenv("PEGBOARD_LLM_CACHE_DIR", str(tmp_path / "llm"))  # nothing recorded: LLM rows skip
    code, output = run_cli(["bench", "--all", "--suite", "dev", "--limit", "1", "--out", str(tmp_path / "r"),
                            "--cache-dir", str(tmp_path / "c"), "--work-dir", str(tmp_path / "w"),
                            "--figures", str(tmp_path / "f")])
    assert code == 0, output
    runnable = [n for n, c in CONFIGS.items() if c.pending is None]
    results = {n: json.loads((tmp_path / "r" / n / "dev.json").read_text()) for n in runnable}
    # the language-model rows (C0, its ablations, C3) skip the unrecorded scene; the others score it
    assert results["C3"]["scenes"] == 0 and results["C0"]["scenes"] == 0
    assert results["C1"]["scenes"] == 1 and results["D-fallback"]["scenes"] == 1
    assert "no figures drawn" in output  # every figure configuration replays C0's language model


def test_a2_gives_stage_d_all_six_actions_and_bypasses_jstrans() -> None:
    config = pipeline_config(CONFIGS["A2"])
    c0 = pipeline_config(CONFIGS["C0"])
    assert config.decompose.backend == c0.decompose.backend == "llm"
    assert config.decompose.options["actions"] == "all" and config.augment.backend == "identity"
    assert config.perception == c0.perception and config.topo == c0.topo  # C0's upstream P cache is reused


def test_markdown_shows_table3_beside_the_papers_a2_row() -> None:
    from pegboard.evaluation.bench import PAPER_TABLE3, TABLE3_KEYS, markdown

    t3 = dict.fromkeys(TABLE3_KEYS, 1.5)
    summary = {"config": "A2", "suite": "bench100", "scenes": 1, "description": "d", "table2": None,
               "table3": t3, "paper_table3": PAPER_TABLE3["A2"]}
    lines = markdown(summary).splitlines()
    measured = next(line for line in lines if line.startswith("| measured | 1.5"))
    paper = next(line for line in lines if line.startswith("| paper A2 |"))
    assert measured.count("|") == paper.count("|") == len(TABLE3_KEYS) + 2
    assert "| 37.26 | 99.37 | 1.16 |" in paper


def test_a2_replays_a_scene_whose_recorded_run_hit_the_context_window(tmp_path: Path,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    # b100_i03's fifth attempt for one pair asks for more tokens than gemma's 2048-token window: the recorded run
    # failed that attempt and went on, and the committed cache holds the refusal, so the replay scores the scene
    # as the recorded run did instead of skipping it as a cache miss.
    monkeypatch.setenv("PEGBOARD_LLM_CACHE_MODE", "replay")
    monkeypatch.setenv("PEGBOARD_LLM_CACHE_DIR", str(tmp_path / "user-llm"))
    scenes = [s for s in load_suite("bench100").scenes if s.id == "b100_i03"]
    summary = run_bench("A2", scenes, "bench100", cache=StageCache(tmp_path / "cache"), work_dir=tmp_path / "w",
                        out_dir=tmp_path / "o", progress=False)
    assert summary["skipped"] == {} and summary["scenes"] == 1
    assert summary["table2"]["success_rate_global"] == 100.0
