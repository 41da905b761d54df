"""The sensing boundary: nothing under ``execution/skills/`` or ``execution/bt.py`` touches simulator truth.

Statically: those modules import neither the oracle nor the cell's truth types, and name none of the truth
readers. Dynamically: a real trial runs on an Observation whose instance ids are renamed and whose order is
shuffled, with every truth reader of the cell raising while the tree ticks, and still assembles its pair.
And without the truth there is no silent repair: a plan missing its align or its first localize fails.
"""

from __future__ import annotations

import ast
import random
from pathlib import Path
from typing import TYPE_CHECKING

import py_trees
import pytest

import pegboard.execution.executor as executor_mod
from pegboard.execution.cell import Cell
from pegboard.execution.executor import ExecuteOptions, execute_plan, validate_plan
from pegboard.execution.interface import perceived_parts
from pegboard.execution.oracle import SimOracle
from pegboard.io import InputError
from pegboard.model import ActionName, GlobalPlan, Observation, Scene, Shape
from pegboard.perception import oracle_observation
from pegboard.world.oracle import global_plan

if TYPE_CHECKING:
    from conftest import SceneFactory

EXECUTION = Path(__file__).resolve().parents[2] / "src" / "pegboard" / "execution"
ROBOT_SIDE = sorted((EXECUTION / "skills").glob("*.py")) + [EXECUTION / "bt.py"]
FORBIDDEN_MODULES = {"pegboard.execution.oracle", "pegboard.execution.runtime", "pegboard.execution.vision"}
FORBIDDEN_IMPORTS = {"SimOracle", "Scene", "PartHandle", "Cell", "CellRuntime", "WristCamera", "initial_state",
                     "part_kinds"}
FORBIDDEN_NAMES = {"part_pos", "part_yaw", "part_tilt_deg", "body_id", "body_part", "true_insert_fraction",
                   "Scene", "SimOracle", "PartHandle", "cell", "_cell", "_runtime", "runtime", "scene",
                   "in_gripper", "catalogue_id", "geom_bodyid"}


def _names(tree: ast.AST) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            out.add(node.attr)
        elif isinstance(node, ast.Name):
            out.add(node.id)
        elif isinstance(node, ast.arg):
            out.add(node.arg)
    return out


@pytest.mark.parametrize("path", ROBOT_SIDE, ids=lambda p: p.name)
def test_robot_side_modules_name_no_truth(path: Path) -> None:
    text = path.read_text(encoding="utf-8")
    tree = ast.parse(text)
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            assert node.module not in FORBIDDEN_MODULES, f"{path.name} imports {node.module}"
            bad = {a.name for a in node.names} & FORBIDDEN_IMPORTS
            assert not bad, f"{path.name} imports {bad} from {node.module}"
        elif isinstance(node, ast.Import):
            assert not {a.name for a in node.names} & FORBIDDEN_MODULES, f"{path.name} imports the oracle"
    bad = _names(tree) & FORBIDDEN_NAMES
    assert not bad, f"{path.name} names simulator truth: {sorted(bad)}"
    assert ".parts[" not in text and "cell.parts" not in text


def test_the_static_check_would_catch_a_truth_read() -> None:
    leaky = ast.parse("def f(sk):\n    return sk.robot._cell.part_pos('peg_1')\n")
    assert _names(leaky) & FORBIDDEN_NAMES == {"_cell", "part_pos"}


# ------------------------------------------------------------------------------------------ dynamic check
class _Truth:
    """Whether truth may be read now: closed while the tree ticks, open for the oracle's verdicts."""

    closed = False
    reads_outside_ticks = 0

    @classmethod
    def check(cls, what: str) -> None:
        if cls.closed:
            raise AssertionError(f"the robot side read simulator truth ({what}) while the tree ticked")
        cls.reads_outside_ticks += 1


class _GuardedDict(dict):  # type: ignore[type-arg]
    """A dict of truth that raises when read while the tree ticks."""

    def __getitem__(self, key):  # type: ignore[no-untyped-def]
        _Truth.check(f"[{key!r}]")
        return super().__getitem__(key)

    def __iter__(self):  # type: ignore[no-untyped-def]
        _Truth.check("iteration")
        return super().__iter__()

    def __contains__(self, key):  # type: ignore[no-untyped-def]
        _Truth.check(f"{key!r} in")
        return super().__contains__(key)

    def get(self, key, default=None):  # type: ignore[no-untyped-def]
        _Truth.check(f"get({key!r})")
        return super().get(key, default)

    def items(self):  # type: ignore[no-untyped-def]
        _Truth.check("items()")
        return super().items()

    def values(self):  # type: ignore[no-untyped-def]
        _Truth.check("values()")
        return super().values()

    def keys(self):  # type: ignore[no-untyped-def]
        _Truth.check("keys()")
        return super().keys()


class _GuardedScene:
    def __init__(self, scene: Scene) -> None:
        self._scene = scene

    def __getattr__(self, name: str) -> object:
        _Truth.check(f"scene.{name}")
        return getattr(self._scene, name)


def renamed_shuffled(observation: Observation, plan: GlobalPlan, seed: int = 3) -> tuple[Observation, GlobalPlan]:
    """The observation with instance ids ``obj_NN`` in a shuffled order, and the plan in those ids."""
    order = list(observation.instances)
    random.Random(seed).shuffle(order)
    new_id = {inst.id: f"obj_{k:02d}" for k, inst in enumerate(order)}
    instances = [inst.model_copy(update={
        "id": new_id[inst.id],
        "rests_on": new_id.get(inst.rests_on) if inst.rests_on else None,
        "mounted_on": new_id.get(inst.mounted_on) if inst.mounted_on else None,
    }) for inst in order]
    steps = []
    for gs in plan.steps:
        params = {k: new_id.get(v, v) if isinstance(v, str) else v for k, v in gs.step.params.items()}
        step = gs.step.model_copy(update={"target": new_id[gs.step.target], "params": params})
        steps.append(gs.model_copy(update={"step": step}))
    return (observation.model_copy(update={"instances": instances, "backend": "renamed-oracle"}),
            plan.model_copy(update={"steps": steps}))


@pytest.fixture
def truth_closed_while_ticking(monkeypatch: pytest.MonkeyPatch) -> type[_Truth]:
    """Make every truth reader of the cell raise while the behaviour tree ticks."""
    _Truth.closed = False
    _Truth.reads_outside_ticks = 0
    for name in ("part_pos", "part_yaw", "part_tilt_deg"):
        original = getattr(Cell, name)

        def guarded(self, part_id, _original=original, _name=name):  # type: ignore[no-untyped-def]
            _Truth.check(f"Cell.{_name}({part_id!r})")
            return _original(self, part_id)

        monkeypatch.setattr(Cell, name, guarded)
    build = executor_mod.build_checked

    def build_guarded(scene: Scene) -> Cell:
        cell = build(scene)
        cell.parts = _GuardedDict(cell.parts)
        cell.body_part = _GuardedDict(cell.body_part)
        cell.scene = _GuardedScene(cell.scene)  # type: ignore[assignment]
        return cell

    monkeypatch.setattr(executor_mod, "build_checked", build_guarded)
    tick_once = py_trees.behaviour.Behaviour.tick_once

    def tick_guarded(self):  # type: ignore[no-untyped-def]
        _Truth.closed = True
        try:
            tick_once(self)
        finally:
            _Truth.closed = False

    monkeypatch.setattr(py_trees.behaviour.Behaviour, "tick_once", tick_guarded)
    return _Truth


def test_trial_on_renamed_shuffled_ids_succeeds_with_truth_closed(scenes: SceneFactory,
                                                                truth_closed_while_ticking: type[_Truth]) -> None:
    # A distractor peg of the same category beside the goal peg: association is by category and expected pose.
    distractor = scenes.part("peg_2", "peg_circle_S", 0.22, -0.20)
    scene = scenes.peg(extra=[distractor])
    observation, plan = renamed_shuffled(oracle_observation(scene), global_plan(scene))
    assert {i.id for i in observation.instances}.isdisjoint({p.id for p in scene.parts})
    trace = execute_plan(scene, observation, plan, ExecuteOptions())
    assert trace.success, trace.cause
    assert trace.repairs == 0 and trace.observation_backend == "renamed-oracle"
    assert trace.pairs[0].male == "peg_1" and trace.pairs[0].assembled
    # The guard was live: the oracle read the truth, outside the ticks.
    assert truth_closed_while_ticking.reads_outside_ticks > 0
    with pytest.raises(AssertionError, match="read simulator truth"):
        truth_closed_while_ticking.closed = True
        try:
            truth_closed_while_ticking.check("probe")
        finally:
            truth_closed_while_ticking.closed = False


def test_oracle_accepts_an_identical_female(scenes: SceneFactory) -> None:
    scene = scenes.peg(extra=[scenes.part("hole_2", "hole_circle_M", 0.40, 0.12)])
    oracle = SimOracle(scene, executor_mod.build_checked(scene))
    assert oracle.interchangeable_females("hole_1") == ["hole_1", "hole_2"]


# ------------------------------------------------------------------------------------------ no silent repair
def _without(plan: GlobalPlan, action: ActionName) -> GlobalPlan:
    k = next(i for i, gs in enumerate(plan.steps) if gs.step.action is action)
    return plan.model_copy(update={"steps": [gs for i, gs in enumerate(plan.steps) if i != k]})


def test_a_plan_without_its_align_fails_on_the_believed_state(scenes: SceneFactory) -> None:
    scene = scenes.peg(Shape.HEXAGON, hole_yaw=40.0)
    plan = global_plan(scene)
    assert any(gs.step.action is ActionName.ALIGN for gs in plan.steps)
    trace = execute_plan(scene, oracle_observation(scene), _without(plan, ActionName.ALIGN),
                         ExecuteOptions(max_reentries=0))
    assert not trace.success
    assert "precondition unmet" in (trace.cause or "") and "aligned" in (trace.cause or "")
    insert = next(s for s in trace.steps if s.action == "insert")
    assert insert.cause_code == "precondition_unmet"
    assert trace.repairs == 0


def test_a_plan_without_its_first_localize_fails_unless_the_repair_node_is_asked_for(
        scenes: SceneFactory) -> None:
    scene = scenes.peg()
    plan = _without(global_plan(scene), ActionName.LOCALIZE)
    trace = execute_plan(scene, oracle_observation(scene), plan, ExecuteOptions(max_reentries=0))
    assert not trace.success and "precondition unmet: localized(" in (trace.cause or "")
    assert trace.repairs == 0
    repaired = execute_plan(scene, oracle_observation(scene), plan, ExecuteOptions(repair=True))
    assert repaired.success, repaired.cause
    assert repaired.repairs == 1


# ------------------------------------------------------------------------------------------ light checks
def test_a_plan_in_scene_ids_is_rejected_against_an_observation_with_its_own_ids(scenes: SceneFactory) -> None:
    scene = scenes.peg()
    observation, plan = renamed_shuffled(oracle_observation(scene), global_plan(scene))
    validate_plan(observation, plan)
    with pytest.raises(InputError, match="no instance 'hole_1'"):
        validate_plan(observation, global_plan(scene))


def test_perceived_geometry_is_the_nearest_catalogue_entry(scenes: SceneFactory) -> None:
    for scene in (scenes.peg(Shape.SQUARE), scenes.gear(), scenes.gear_on_gear()):
        observation, _ = renamed_shuffled(oracle_observation(scene), global_plan(scene))
        perceived = perceived_parts(observation)
        by_pose = {(p.pose.x_m, p.pose.y_m, p.pose.z_m): p for p in scene.parts}
        for inst in observation.instances:
            if inst.id in perceived:
                true = by_pose[(inst.pose.x_m, inst.pose.y_m, inst.pose.z_m)]
                assert perceived[inst.id].entry.id == true.catalogue_id
