"""Property tests of the oracle and the dry-run checker over the generator's whole space, and hand-made scenes.

Properties (hypothesis, over random :class:`~pegboard.scenes.SceneSpec`: 1-8 pairs, dependent or independent,
every task mode, variant and holding rates anywhere in [0, 1]):

1. every oracle plan is executable: the dry run accepts it and it meets the goal class;
2. the order of the scene's pairs, parts and goals, and the names of its parts, never change the oracle's
   verdict or its plan length, nor the checker's verdict on the same plan renamed;
3. identical parts are interchangeable: a plan that assembles a twin in place of a goal's part is accepted by
   the checker and scored a success by :mod:`pegboard.evaluation.metrics`, and the oracle's optimal length is
   the same whichever reading of the goal class names the goals.

Each property runs with a bounded example count in the default run and again, longer, under ``make test-slow``.
The hand-made scenes are the cases the generator rarely or never draws: several parts on one part and chains
three deep, where the guarded ``clear`` decides what must move.
"""

from __future__ import annotations

import random
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from pegboard.evaluation.metrics import pair_metrics, scene_metrics, selection_metrics
from pegboard.model import (
    BASIC_ACTIONS,
    Dependency,
    GlobalPlan,
    GlobalStep,
    LocalPlan,
    Pair,
    PairType,
    Part,
    PartKind,
    PlanSource,
    PlanStep,
    Pose,
    RestRelation,
    Scene,
    Shape,
    Task,
    TaskMode,
)
from pegboard.scenes import GenerationError, SceneSpec, generate_scene
from pegboard.scenes.catalogue import CATALOGUE
from pegboard.scenes.rename import renamed_parts
from pegboard.world import check_global_plan, dry_run, global_plan, initial_state, search
from pegboard.world.actions import ground
from pegboard.world.goals import goal_spec, prerequisite_closure
from pegboard.world.oracle import DEAD_END, OracleError, exhaustive_min_length, lower_bound, search_exact
from pegboard.world.state import part_kinds

DEFAULT = settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much]
)
SLOW = settings(
    max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much]
)


@st.composite
def scenes(draw: st.DrawFn) -> Scene:
    """A scene from anywhere in the generator's space."""
    n_pairs = draw(st.integers(1, 8))
    spec = SceneSpec(
        scene_id="prop",
        n_pairs=n_pairs,
        dependency=draw(st.sampled_from(list(Dependency))) if n_pairs >= 2 else Dependency.INDEPENDENT,
        mode=draw(st.sampled_from(list(TaskMode))),
        variant_rate=draw(st.floats(0.0, 1.0)),
        holding_rate=draw(st.floats(0.0, 1.0)),
    )
    seed = draw(st.integers(0, 2**31 - 1))
    try:
        return generate_scene(spec, seed)
    except GenerationError:
        assume(False)
        raise


# --- 1. every oracle plan is executable --------------------------------------------------------------------


def _oracle_plans_are_executable(scene: Scene) -> None:
    plan = global_plan(scene)
    report = check_global_plan(scene, plan)
    assert report.executable, (scene.id, report.unmet, report.errors)
    assert goal_spec(scene).met(_final(scene, [s.step for s in plan.steps]))


@DEFAULT
@given(scene=scenes())
def test_every_oracle_plan_is_executable(scene: Scene) -> None:
    _oracle_plans_are_executable(scene)


@pytest.mark.slow
@SLOW
@given(scene=scenes())
def test_every_oracle_plan_is_executable_long(scene: Scene) -> None:
    _oracle_plans_are_executable(scene)


def _final(scene: Scene, steps: list[PlanStep]) -> frozenset:  # type: ignore[type-arg]
    state, kinds = initial_state(scene), part_kinds(scene)
    for step in steps:
        state = ground(step, state, kinds).apply(state)
    return state


# --- 2. order and names never change the verdict or the length ---------------------------------------------


def permuted(scene: Scene, rng: random.Random) -> tuple[Scene, dict[str, str]]:
    """``scene`` with its parts, pairs and goals shuffled and every part but the gripper renamed; the renaming."""
    movable_ids = [p.id for p in scene.parts if p.kind is not PartKind.GRIPPER]
    names = [f"n{k}" for k in range(len(movable_ids))]
    rng.shuffle(names)
    rename = dict(zip(movable_ids, names, strict=True))

    parts, pairs = renamed_parts(scene, rename.__getitem__)
    selected = list(scene.task.selected_pairs)
    rng.shuffle(parts)
    rng.shuffle(pairs)
    rng.shuffle(selected)
    task = scene.task.model_copy(update={"selected_pairs": selected})
    out = Scene.model_validate(scene.model_copy(update={"parts": parts, "pairs": pairs, "task": task}).model_dump())
    return out, rename


def _renamed(step: PlanStep, rename: dict[str, str]) -> PlanStep:
    params = {k: rename.get(v, v) if isinstance(v, str) else v for k, v in step.params.items()}
    return step.model_copy(update={"target": rename.get(step.target, step.target), "params": params})


def _oracle_length(scene: Scene) -> int | None:
    try:
        return len(search(scene, scene.goal_pairs))
    except OracleError:
        return None


def _order_and_names_do_not_matter(scene: Scene, shuffle_seed: int) -> None:
    other, rename = permuted(scene, random.Random(shuffle_seed))
    length = _oracle_length(scene)
    assert _oracle_length(other) == length
    if length is not None:
        steps = search(scene, scene.goal_pairs)
        assert dry_run(other, [_renamed(s, rename) for s in steps]).executable
        assert dry_run(other, search(other, other.goal_pairs)).executable


@DEFAULT
@given(scene=scenes(), shuffle_seed=st.integers(0, 10_000))
def test_pair_and_part_order_and_names_never_change_the_oracle(scene: Scene, shuffle_seed: int) -> None:
    _order_and_names_do_not_matter(scene, shuffle_seed)


@pytest.mark.slow
@SLOW
@given(scene=scenes(), shuffle_seed=st.integers(0, 10_000))
def test_pair_and_part_order_and_names_never_change_the_oracle_long(scene: Scene, shuffle_seed: int) -> None:
    _order_and_names_do_not_matter(scene, shuffle_seed)


# --- 3. identical parts are interchangeable ---------------------------------------------------------------


def _as_global_plan(scene: Scene, steps: list[PlanStep], owner: str) -> GlobalPlan:
    return GlobalPlan(
        scene_id=scene.id,
        planner="twin",
        steps=[GlobalStep(gid=f"{owner}::v{i}", pair_id=owner, step=s) for i, s in enumerate(steps)],
    )


def _twins_are_interchangeable(scene: Scene, pick: Callable[[int], int]) -> None:
    spec = goal_spec(scene)
    readings = spec.bindings()
    s0 = initial_state(scene)
    others = [r for r in readings[1:] if lower_bound(s0, r) < DEAD_END]
    assume(others)
    reading = list(others[pick(len(others))])
    try:
        twin_steps = search_exact(scene, reading)
    except OracleError:
        assume(False)
        raise
    exact = {(g.male, g.female) for g in scene.goal_pairs}
    # The checker accepts the twin plan against the task's goals and names the tokens that met them.
    report = dry_run(scene, twin_steps)
    assert report.executable, (reading, report.unmet)
    assert {g.token for g in report.goals} == {f"inserted({p.male},{p.female})" for p in reading}
    # The metrics count it as a success, its pairs as correct selections, and each twin pair's oracle plan
    # as succeeded and optimal.
    plan = _as_global_plan(scene, twin_steps, scene.goal_pairs[0].id)
    row = scene_metrics(scene, plan, report)
    assert row.success and row.executable and row.over_selected == 0
    locals_ = [LocalPlan(pair_id=f"{p.male}-{p.female}", male=p.male, female=p.female, nodes=[]) for p in reading]
    sel = selection_metrics(scene, locals_)
    assert (sel.correct, sel.missed, sel.spurious) == (len(scene.goal_pairs), 0, 0)
    for pair in reading:
        if (pair.male, pair.female) in exact:
            continue
        start = initial_state(scene)
        nodes = search_exact(scene, [pair], start=_start_for(scene, pair, start))
        # Stage D's plan holds the basic actions; the final plan (after stage S) all of them.
        basic = [n for n in nodes if n.action in BASIC_ACTIONS]
        lp = LocalPlan(pair_id=pair.id, male=pair.male, female=pair.female, nodes=basic, source=PlanSource.ORACLE)
        final = lp.model_copy(update={"nodes": nodes})
        m = pair_metrics(scene, lp, final=final)
        assert m.succeeded and m.optimal and m.executable_after_s, (pair, m)
    # The oracle: one class, one optimum, whichever reading names the goals; no reading beats it.
    assert len(search(scene, reading)) == len(search(scene, scene.goal_pairs)) <= len(twin_steps)


def _start_for(scene: Scene, pair: Pair, start: frozenset) -> frozenset:  # type: ignore[type-arg]
    """The state in which a pair's local plan starts: the loose hub gear its female needs mounted first."""
    prereqs = list(prerequisite_closure(scene, [pair])[1:])
    return _final_from(scene, search_exact(scene, prereqs), start) if prereqs else start


def _final_from(scene: Scene, steps: list[PlanStep], state: frozenset) -> frozenset:  # type: ignore[type-arg]
    kinds = part_kinds(scene)
    for step in steps:
        state = ground(step, state, kinds).apply(state)
    return state


@DEFAULT
@given(scene=scenes(), data=st.data())
def test_identical_parts_are_interchangeable_for_oracle_checker_and_metrics(scene: Scene, data: st.DataObject) -> None:
    _twins_are_interchangeable(scene, lambda n: data.draw(st.integers(0, n - 1)))


@pytest.mark.slow
@SLOW
@given(scene=scenes(), data=st.data())
def test_identical_parts_are_interchangeable_long(scene: Scene, data: st.DataObject) -> None:
    _twins_are_interchangeable(scene, lambda n: data.draw(st.integers(0, n - 1)))


# --- Hand-made scenes: several parts on one part, chains three deep ---------------------------------------


def _part(pid: str, catalogue_id: str, *, on: str | None = None, held: bool = False, x: float = 0.2) -> Part:
    entry = CATALOGUE[catalogue_id]
    return Part(
        id=pid, kind=entry.kind, shape=entry.shape, size=entry.size, catalogue_id=catalogue_id,
        nominal_mm=entry.nominal_mm, stub_mm=entry.stub_mm, pose=Pose(x_m=x, y_m=0.0),
        rests_on=on, rest_relation=RestRelation.STACKED if on else None, in_gripper=held,
    )


def _scene(name: str, parts: list[Part], pairs: list[tuple[str, str, PairType]]) -> Scene:
    gripper = Part(id="gripper", kind=PartKind.GRIPPER, shape=Shape.JAW, catalogue_id="gripper_2f85", nominal_mm=85.0)
    ps = [Pair(id=f"p{i + 1}", type=t, male=m, female=f) for i, (m, f, t) in enumerate(pairs)]
    task = Task(instruction="assemble everything", mode=TaskMode.MACRO, selected_pairs=[p.id for p in ps])
    return Scene(id=name, parts=[*parts, gripper], pairs=ps, task=task)


PEG = PairType.CIRCLE_PEG_IN_HOLE
SQ = PairType.SQUARE_PEG_IN_HOLE
GEAR = PairType.GEAR_ON_SHAFT


def hand_scenes() -> dict[str, Scene]:
    """Scenes with several blockers on one part and blocker chains three and four deep, across pairs."""
    return {
        # Two blockers on one hole: both must move (the guarded clear).
        "two_on_hole": _scene("two_on_hole", [
            _part("peg", "peg_circle_M"), _part("hole", "hole_circle_M"),
            _part("b1", "gear_spur_L", on="hole"), _part("b2", "peg_square_S", on="hole"),
        ], [("peg", "hole", PEG)]),
        # Three on one hole, one of them the other pair's male.
        "three_on_hole_cross": _scene("three_on_hole_cross", [
            _part("peg", "peg_circle_M"), _part("hole", "hole_circle_M"),
            _part("sq", "peg_square_S", on="hole"), _part("sqh", "hole_square_S"),
            _part("b1", "gear_spur_L", on="hole"), _part("b2", "peg_hexagon_S", on="hole"),
        ], [("peg", "hole", PEG), ("sq", "sqh", SQ)]),
        # A chain three deep on the goal female: b3 on b2 on b1 on the hole.
        "chain_three": _scene("chain_three", [
            _part("peg", "peg_circle_M"), _part("hole", "hole_circle_M"),
            _part("b1", "gear_spur_L", on="hole"), _part("b2", "gear_spur_M", on="b1"),
            _part("b3", "peg_square_S", on="b2"),
        ], [("peg", "hole", PEG)]),
        # A chain across pairs, four deep: pair 2's male on pair 1's female, a blocker on that male, and
        # another pair's male on the blocker.
        "chain_across_pairs": _scene("chain_across_pairs", [
            _part("peg", "peg_circle_M"), _part("hole", "hole_circle_M"),
            _part("gear", "gear_spur_M", on="hole"), _part("shaft", "shaft_M"),
            _part("b1", "peg_square_S", on="gear"), _part("sq", "peg_square_M", on="b1"),
            _part("sqh", "hole_square_M"),
        ], [("peg", "hole", PEG), ("gear", "shaft", GEAR), ("sq", "sqh", SQ)]),
        # Two parts on one blocker that itself rests on the goal's male; the gripper holds a third part.
        "fan_on_male_held": _scene("fan_on_male_held", [
            _part("peg", "peg_circle_M"), _part("hole", "hole_circle_M"),
            _part("b1", "gear_spur_L", on="peg"), _part("b2", "peg_square_S", on="b1"),
            _part("b3", "peg_hexagon_S", on="b1"), _part("h", "peg_circle_S", held=True),
        ], [("peg", "hole", PEG)]),
    }


@pytest.mark.parametrize("name", sorted(hand_scenes()))
def test_oracle_on_stacked_scenes_is_executable_minimal_and_its_bound_admissible(name: str) -> None:
    scene = hand_scenes()[name]
    plan = global_plan(scene)
    steps = [s.step for s in plan.steps]
    assert check_global_plan(scene, plan).executable
    # Every blocker on a part that must be clear is moved (a remove, or its own pick as a goal male).
    blockers = {p.id for p in scene.parts if p.rests_on}
    moved = {s.params["blocker"] for s in steps if s.action.value == "remove"} | {
        s.target for s in steps if s.action.value == "pick"}
    assert blockers <= moved
    assert exhaustive_min_length(scene, scene.goal_pairs, max_depth=len(steps)) == len(steps)
    state, kinds = initial_state(scene), part_kinds(scene)
    for k, step in enumerate(steps):
        assert lower_bound(state, scene.goal_pairs) <= len(steps) - k, (name, k)
        state = ground(step, state, kinds).apply(state)
    # Removing the last blocker's remove breaks the plan: a second blocker keeps the part blocked.
    last_remove = max((i for i, s in enumerate(steps) if s.action.value == "remove"), default=None)
    if last_remove is not None:
        assert not dry_run(scene, steps[:last_remove] + steps[last_remove + 1 :]).executable


def test_order_and_names_do_not_matter_on_stacked_scenes() -> None:
    for k, scene in enumerate(hand_scenes().values()):
        _order_and_names_do_not_matter(scene, k)


def _with_independent_pairs(name: str, parts: list[Part], pairs: list[tuple[str, str, PairType]], n: int) -> Scene:
    """The scene plus ``n`` plain circle peg-in-hole pairs, whose interleavings make A*'s plateaus wide."""
    extra = [_part(f"xp{k}", "peg_circle_L") for k in range(n)] + [_part(f"xh{k}", "hole_circle_L") for k in range(n)]
    return _scene(name, parts + extra, pairs + [(f"xp{k}", f"xh{k}", PEG) for k in range(n)])


def tight_scenes() -> dict[str, Scene]:
    """Scenes where a loose bound sent A* through every interleaving of the other pairs (seconds to minutes)."""
    return {
        # The gripper holds a goal male whose hole is blocked: it must be released, localized and picked again.
        "held_male_blocked_female": _with_independent_pairs("held_male_blocked_female", [
            _part("peg", "peg_circle_M", held=True), _part("hole", "hole_circle_M"),
            _part("b1", "gear_spur_L", on="hole"),
        ], [("peg", "hole", PEG)], 5),
        # The gripper holds a spur gear whose hub gear is still loose: the hub must be mounted first.
        "held_male_loose_hub": _with_independent_pairs("held_male_loose_hub", [
            _part("spur", "gear_spur_S", held=True), _part("hub", "gear_hub_M"), _part("shaft", "shaft_M"),
        ], [("spur", "hub", PairType.GEAR_ON_GEAR)], 5),
        # Only the gear-on-gear pair is asked for: the loose hub goes onto a shaft no goal names, and that shaft
        # must be localized for the insert.
        "loose_hub_unnamed_shaft": _with_independent_pairs("loose_hub_unnamed_shaft", [
            _part("spur", "gear_spur_S"), _part("hub", "gear_hub_M"), _part("shaft", "shaft_M"),
        ], [("spur", "hub", PairType.GEAR_ON_GEAR)], 5),
    }


@pytest.mark.parametrize("name", sorted(tight_scenes()))
def test_oracle_bound_is_tight_where_a_held_male_or_a_loose_hub_needs_extra_steps(name: str) -> None:
    scene = tight_scenes()[name]
    s0 = initial_state(scene)
    steps = search_exact(scene, scene.goal_pairs, max_expansions=2_000)
    assert dry_run(scene, steps).executable
    assert lower_bound(s0, scene.goal_pairs) == len(steps)


COUNTEREXAMPLE = Path(__file__).parent / "data" / "oracle_reading_budget_counterexample.json"


@pytest.mark.xfail(strict=True, reason="known oracle limitation: a twin reading searched after the first plan "
                   "gets READING_MAX_EXPANSIONS only, so on this 10-pair scene (found by hypothesis on "
                   "2026-12-15) the oracle returns 27 steps in one part order and 26 in another")
def test_oracle_length_is_order_invariant_on_the_reading_budget_counterexample() -> None:
    scene = Scene.model_validate_json(COUNTEREXAMPLE.read_text(encoding="utf-8"))
    _order_and_names_do_not_matter(scene, 1)
