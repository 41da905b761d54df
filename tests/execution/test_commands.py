"""``execute`` / ``bt`` command functions: bad input fails before simulation; traces and renders are written."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from pegboard.execution import commands
from pegboard.execution.executor import validate_plan
from pegboard.io import InputError, load_model, write_model
from pegboard.model import GlobalPlan, GlobalStep, PlanStep
from pegboard.model.trace import ExecutionTrace
from pegboard.perception import oracle_observation
from pegboard.world.oracle import global_plan

if TYPE_CHECKING:
    from conftest import SceneFactory


def _files(tmp_path: Path, scene, plan) -> tuple[Path, Path]:  # type: ignore[no-untyped-def]
    sf, pf = tmp_path / "scene.json", tmp_path / "plan.json"
    write_model(sf, scene)
    write_model(pf, plan)
    return sf, pf


def test_plan_naming_a_missing_part_is_rejected_before_simulation(scenes: SceneFactory, tmp_path: Path) -> None:
    scene = scenes.peg()
    plan = global_plan(scene)
    bad = GlobalPlan(scene_id=scene.id, planner="x", steps=[
        *plan.steps,
        GlobalStep(gid="p1::v9", pair_id="p1", step=PlanStep(id="v9", action="pick", target="peg_77")),
    ])
    sf, pf = _files(tmp_path, scene, bad)
    with pytest.raises(InputError, match="peg_77"):
        commands.execute(sf, pf)


def test_plan_binding_a_role_to_the_wrong_kind_is_rejected(scenes: SceneFactory) -> None:
    scene = scenes.peg()
    plan = global_plan(scene)
    step = PlanStep(id="v9", action="insert", target="peg_1", params={"into": "gripper"})
    bad = GlobalPlan(scene_id=scene.id, planner="x", steps=[GlobalStep(gid="p1::v9", pair_id="p1", step=step)])
    with pytest.raises(InputError, match="role f"):
        validate_plan(oracle_observation(scene), bad)
    del plan


def test_unbuildable_scene_is_rejected_before_simulation(scenes: SceneFactory, tmp_path: Path) -> None:
    scene = scenes.peg(extra=[scenes.part("peg_9", "peg_circle_S", 0.261, -0.121)])
    sf, pf = _files(tmp_path, scene, global_plan(scenes.peg()))
    with pytest.raises(InputError, match="overlap"):
        commands.execute(sf, pf)


def test_execute_prints_the_verdict_and_writes_a_trace(scenes: SceneFactory, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    scene = scenes.gear()
    sf, pf = _files(tmp_path, scene, global_plan(scene))
    out = tmp_path / "trace.json"
    commands.execute(sf, pf, trace=out)
    printed = capsys.readouterr().out
    assert "verdict" in printed and "SUCCESS" in printed
    trace = load_model(out, ExecutionTrace)
    assert trace.success and trace.ticks and trace.ft
    assert trace.observation_backend == "oracle" and trace.repairs == 0
    assert all(s.status.value == "success" for s in trace.steps)


def test_bt_renders_text_and_dot(scenes: SceneFactory, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scene = scenes.peg()
    _, pf = _files(tmp_path, scene, global_plan(scene))
    dot = tmp_path / "tree.dot"
    commands.bt(pf, dot=dot)
    assert "insert(peg_1, into=hole_1)" in capsys.readouterr().out
    assert dot.read_text().startswith(("digraph", "strict digraph"))
