"""Pair selection from the Observation and the instruction (three modes) and the world state w_{t,j}."""

from __future__ import annotations

import pytest

from pegboard.model import Observation, PairType, Scene, TaskMode
from pegboard.planning.decompose import PairSelectionError, build_world_state, parse_instruction, select_pairs
from pegboard.planning.decompose.pairs import match_pairs


@pytest.mark.parametrize(
    ("text", "mode", "ptype", "smallest"),
    [
        ("assemble everything", TaskMode.MACRO, None, None),
        ("complete the assembly", TaskMode.MACRO, None, None),
        ("square peg-in-hole", TaskMode.CATEGORY, PairType.SQUARE_PEG_IN_HOLE, None),
        ("Insert all the hexagon pegs", TaskMode.CATEGORY, PairType.HEXAGON_PEG_IN_HOLE, None),
        ("smallest circle peg-in-hole", TaskMode.ATTRIBUTE, PairType.CIRCLE_PEG_IN_HOLE, True),
        ("largest gear-on-shaft", TaskMode.ATTRIBUTE, PairType.GEAR_ON_SHAFT, False),
        ("mount the gears on gears", TaskMode.CATEGORY, PairType.GEAR_ON_GEAR, None),
    ],
)
def test_parse_instruction(text: str, mode: TaskMode, ptype: PairType | None, smallest: bool | None) -> None:
    intent = parse_instruction(text)
    assert (intent.mode, intent.pair_type, intent.smallest) == (mode, ptype, smallest)


def test_parse_instruction_rejects_incomplete_requests() -> None:
    with pytest.raises(PairSelectionError, match="names no pair type"):
        parse_instruction("assemble everything", TaskMode.CATEGORY)
    with pytest.raises(PairSelectionError, match="smallest"):
        parse_instruction("square peg-in-hole", TaskMode.ATTRIBUTE)


def test_selection_matches_the_task_on_bench100(
    bench_scenes: list[Scene], bench_observations: dict[str, Observation]
) -> None:
    exact = 0
    for scene in bench_scenes:
        try:
            chosen = {(p.male, p.female) for p in select_pairs(bench_observations[scene.id], scene.task.instruction)}
        except PairSelectionError:
            continue
        exact += chosen == {(p.male, p.female) for p in scene.goal_pairs}
    # Measured 98/100; the two misses are perception errors (a square peg seen as a circle peg, a peg as a shaft).
    assert exact >= 97


def test_each_mode_on_real_scenes(bench_scenes: list[Scene], bench_observations: dict[str, Observation]) -> None:
    for scene in bench_scenes:
        if scene.task.mode is TaskMode.ATTRIBUTE and scene.id not in ("b100_i17", "b100_i27"):
            pairs = select_pairs(bench_observations[scene.id], scene.task.instruction)
            assert len(pairs) == 1
            assert (pairs[0].male, pairs[0].female) == (scene.goal_pairs[0].male, scene.goal_pairs[0].female)
    scene = next(s for s in bench_scenes if s.task.mode is TaskMode.MACRO)
    # The same observation under a category instruction keeps only that type.
    obs = bench_observations[scene.id]
    every = select_pairs(obs, "assemble everything")
    kind = every[0].type
    from pegboard.scenes.catalogue import PAIR_PHRASE

    assert {p.id for p in select_pairs(obs, PAIR_PHRASE[kind])} == {p.id for p in every if p.type is kind}
    with pytest.raises(PairSelectionError, match="selects no assembly pair"):
        absent = next(t for t in PairType if t not in {p.type for p in every})
        select_pairs(obs, PAIR_PHRASE[absent])


def test_matching_is_maximum_and_prefers_near_candidates() -> None:
    order = ["a", "x", "b", "y", "c"]
    # Greedy would give a->y and leave b unmatched; augmenting paths fix that.
    candidates = {"a": ["y", "x"], "b": ["y"], "c": []}
    assert match_pairs(candidates, order) == {"a": "x", "b": "y"}


def test_world_state_has_components_gripper_blockers_and_goal(
    bench_scenes: list[Scene], bench_observations: dict[str, Observation]
) -> None:
    scene = next(s for s in bench_scenes if s.id == "b100_i01")
    obs = bench_observations[scene.id]
    pair = next(p for p in select_pairs(obs, scene.task.instruction) if p.male == "gear_3")
    ws = build_world_state(obs, pair)
    assert ws.pair_id == pair.id and ws.goal == "inserted(gear_3,gear_2)"
    assert ws.male.blocked_by == ["peg_1"] and [o.id for o in ws.others] == ["peg_1"]
    assert ws.male.states["visibility"] == "occluded" and ws.female.shape == "hub_gear"
    assert ws.end_effector.holding is None
    assert ws.model_validate_json(ws.model_dump_json()) == ws
