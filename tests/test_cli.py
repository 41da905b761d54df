"""The command line, end to end in a subprocess: verdict exit codes and every bad-input case of issue 2."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pegboard.model import GlobalPlan, Scene, Suite
from pegboard.world import global_plan


def run(*args: str | Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "pegboard.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, **(env or {})},
    )


def replay_env(tmp_path: Path) -> dict[str, str]:
    """LLM responses only from the committed cache: a miss is an error, the model is never loaded."""
    return {"PEGBOARD_LLM_CACHE_MODE": "replay", "PEGBOARD_LLM_CACHE_DIR": str(tmp_path / "llm")}


@pytest.fixture()
def scene_file(tmp_path: Path, bench100: Suite) -> Path:
    path = tmp_path / "scene.json"
    path.write_text(bench100.scenes[3].model_dump_json(indent=2))
    return path


def _scene(path: Path) -> Scene:
    return Scene.model_validate_json(path.read_text())


def test_oracle_then_check_is_executable(scene_file: Path, tmp_path: Path) -> None:
    plan = tmp_path / "plan.json"
    res = run("oracle", scene_file, "--out", plan)
    assert res.returncode == 0, res.stderr
    assert "global plan" in res.stdout
    res = run("check", scene_file, plan, "--json")
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    assert report["executable"] is True and report["step_count"] == len(json.loads(plan.read_text())["steps"])


def test_check_exit_one_when_not_executable(scene_file: Path, tmp_path: Path) -> None:
    plan = json.loads(global_plan(_scene(scene_file)).model_dump_json())
    plan["steps"] = plan["steps"][1:]
    path = tmp_path / "short.json"
    path.write_text(json.dumps(plan))
    res = run("check", scene_file, path)
    assert res.returncode == 1
    assert "NOT EXECUTABLE" in res.stdout and "FAIL" in res.stdout


def _assert_bad_input(res: subprocess.CompletedProcess[str], *fragments: str) -> None:
    assert res.returncode == 2, (res.returncode, res.stdout, res.stderr)
    assert "Traceback" not in res.stderr
    err = " ".join(res.stderr.split())
    for frag in fragments:
        assert frag in err, (frag, err)


def test_malformed_json(tmp_path: Path) -> None:
    bad = tmp_path / "broken.json"
    bad.write_text('{"id": "x", ')
    _assert_bad_input(run("oracle", bad), "broken.json", "not valid JSON", "line 1")


def test_schema_violation_names_the_field(scene_file: Path) -> None:
    data = json.loads(scene_file.read_text())
    data["parts"][2]["nominal_mm"] = -3
    scene_file.write_text(json.dumps(data))
    _assert_bad_input(run("oracle", scene_file), "scene.json", "parts[2].nominal_mm", "greater than 0")


def test_unknown_part_in_plan(scene_file: Path, tmp_path: Path) -> None:
    plan = json.loads(global_plan(_scene(scene_file)).model_dump_json())
    plan["steps"][0]["step"]["target"] = "peg_99"
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(plan))
    _assert_bad_input(run("check", scene_file, path), "plan.json", "unknown part 'peg_99'")


def test_cyclic_local_plan(scene_file: Path, tmp_path: Path) -> None:
    scene = _scene(scene_file)
    pair = scene.goal_pairs[0]
    local = {
        "pair_id": pair.id,
        "nodes": [
            {"id": "a", "action": "localize", "target": pair.male},
            {"id": "b", "action": "pick", "target": pair.male},
        ],
        "edges": [["a", "b"], ["b", "a"]],
    }
    path = tmp_path / "local.json"
    path.write_text(json.dumps(local))
    _assert_bad_input(run("check", scene_file, path), "local.json", "cycle a -> b -> a")


def test_part_resting_on_itself(scene_file: Path) -> None:
    data = json.loads(scene_file.read_text())
    data["parts"][0]["rests_on"] = data["parts"][0]["id"]
    data["parts"][0]["rest_relation"] = "stacked"
    data["parts"][0]["kind"] = "peg"
    scene_file.write_text(json.dumps(data))
    _assert_bad_input(run("oracle", scene_file), "scene.json", "cannot rest on itself")


def test_two_parts_in_gripper(scene_file: Path) -> None:
    data = json.loads(scene_file.read_text())
    movable = [p for p in data["parts"] if p["kind"] in ("peg", "gear") and not p["rests_on"] and not p["mounted_on"]]
    for p in movable[:2]:
        p["in_gripper"] = True
    scene_file.write_text(json.dumps(data))
    _assert_bad_input(run("oracle", scene_file), "cannot hold two parts")


def test_bad_input_leaves_no_partial_output(tmp_path: Path) -> None:
    bad = tmp_path / "broken.json"
    bad.write_text("[1, 2")
    out = tmp_path / "plan.json"
    res = run("oracle", bad, "--out", out)
    assert res.returncode == 2
    assert not out.exists()
    assert list(tmp_path.iterdir()) == [bad]


def test_debug_shows_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "broken.json"
    bad.write_text("{")
    res = run("--debug", "oracle", bad)
    assert res.returncode != 0 and "Traceback" in res.stderr


def test_scenes_commands(tmp_path: Path) -> None:
    res = run("scenes", "stats", "bench100", "--json")
    assert res.returncode == 0
    stats = json.loads(res.stdout)
    assert stats["scenes"] == 100 and stats["independent"] == 77 and stats["dependent"] == 23
    assert 480 <= stats["goal_pairs"] <= 540
    res = run("scenes", "list", "train")
    assert res.returncode == 0 and "train_var45" in res.stdout
    res = run("scenes", "show", "bench100/b100_d01")
    assert res.returncode == 0 and "gripper" in res.stdout and "p1" in res.stdout
    res = run("scenes", "export", "s0_ref", tmp_path / "out")
    assert res.returncode == 0
    assert Scene.model_validate_json((tmp_path / "out" / "S0_ref.json").read_text()).id == "S0_ref"
    _assert_bad_input(run("scenes", "stats", "nosuchsuite"), "unknown suite")


def test_schema_command() -> None:
    res = run("schema", "observation")
    assert res.returncode == 0
    assert json.loads(res.stdout)["title"] == "Observation"
    _assert_bad_input(run("schema", "nope"), "unknown schema 'nope'")


def test_demo_plans_with_the_committed_llm_cache(tmp_path: Path) -> None:
    res = run("demo", "--no-execute", "--cache-dir", tmp_path / "stages", env=replay_env(tmp_path))
    assert res.returncode == 0, res.stderr
    assert "EXECUTABLE" in res.stdout and "oracle minimal plan" in res.stdout


def test_plan_replays_every_stage_on_the_second_run(tmp_path: Path) -> None:
    args = ("plan", "bench100/b100_d06", "--cache-dir", tmp_path / "stages", "--run-dir", tmp_path / "run")
    first = run(*args, env=replay_env(tmp_path))
    assert first.returncode == 0, first.stderr
    assert "EXECUTABLE" in first.stdout and "supportive" in first.stdout
    assert "replayed from cache: none" in " ".join(first.stdout.split())
    second = run(*args, "--json", env=replay_env(tmp_path))
    plan = GlobalPlan.model_validate_json(second.stdout)
    assert plan.planner == "topo" and plan.scene_id == "b100_d06"
    assert {p.name for p in (tmp_path / "run").iterdir()} >= {"observation.json", "global_plan.json", "check.json"}


def test_a_run_whose_language_model_never_answered_is_flagged() -> None:
    from pegboard.cli import _llm_failed_everywhere
    from pegboard.model import ActionName, Attempt, LocalPlan, PlanSource
    from pegboard.world.actions import step_for

    nodes = [step_for(ActionName.LOCALIZE, "peg01", "v1")]
    dead = Attempt(index=1, fail=["FAIL: Output malformed: the language model failed: connection reset"])
    malformed = Attempt(index=1, fail=["FAIL: Output malformed: expected a JSON object"])

    def plan(attempt: Attempt, source: PlanSource = PlanSource.FALLBACK) -> LocalPlan:
        return LocalPlan(pair_id="p", nodes=nodes, source=source, attempts=[attempt])

    assert _llm_failed_everywhere([plan(dead), plan(dead)])
    assert not _llm_failed_everywhere([plan(dead), plan(malformed)])  # the model answered once, badly
    assert not _llm_failed_everywhere([plan(dead), plan(dead, PlanSource.LLM)])
    assert not _llm_failed_everywhere([LocalPlan(pair_id="p", nodes=nodes, source=PlanSource.FALLBACK)])
