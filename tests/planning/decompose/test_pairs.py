"""Pair selection from the Observation and the instruction (three modes) and the world state w_{t,j}."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pegboard.evaluation.association import associate
from pegboard.evaluation.metrics import selection_metrics
from pegboard.model import LocalPlan, Observation, Pair, PairType, Pose, Scene, TaskMode
from pegboard.planning.decompose import PairSelectionError, build_world_state, parse_instruction, select_pairs
from pegboard.planning.decompose.pairs import PairSelection, match_pairs, select_pairs_detailed
from pegboard.scenes.catalogue import PAIR_PHRASE
from pegboard.scenes.generator import MACRO_INSTRUCTIONS
from pegboard.world import initial_state, perceived_part, tok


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
        obs = bench_observations[scene.id]
        try:
            pairs = select_pairs(obs, scene.task.instruction)
        except PairSelectionError:
            continue
        plans = [LocalPlan(pair_id=p.id, male=p.male, female=p.female, nodes=[]) for p in pairs]
        row = selection_metrics(scene, plans, associate(obs, scene))
        exact += row.missed == 0 and row.spurious == 0
    # Measured 96/100 at seed 0: three misses are perception errors (b100_i17 a circle peg seen square-holed,
    # b100_i27 and b100_d13 a peg seen as a shaft); in b100_d09 a loose hub gear fits both a shaft and a mounted
    # hub's stub, and the assignment takes the geometrically cheaper reading, which is another goal class.
    assert exact >= 96


def test_each_mode_on_real_scenes(bench_scenes: list[Scene], bench_observations: dict[str, Observation]) -> None:
    for scene in bench_scenes:
        if scene.task.mode is TaskMode.ATTRIBUTE and scene.id not in ("b100_i17", "b100_i27"):
            obs = bench_observations[scene.id]
            pairs = select_pairs(obs, scene.task.instruction)
            assert len(pairs) == 1
            plan = LocalPlan(pair_id=pairs[0].id, male=pairs[0].male, female=pairs[0].female, nodes=[])
            assert selection_metrics(scene, [plan], associate(obs, scene)).correct == 1, scene.id
    scene = next(s for s in bench_scenes if s.task.mode is TaskMode.MACRO)
    # The same observation under a category instruction keeps only that type.
    obs = bench_observations[scene.id]
    every = select_pairs(obs, "assemble everything")
    kind = every[0].type
    assert {p.id for p in select_pairs(obs, PAIR_PHRASE[kind])} == {p.id for p in every if p.type is kind}
    with pytest.raises(PairSelectionError, match="selects no assembly pair"):
        absent = next(t for t in PairType if t not in {p.type for p in every})
        select_pairs(obs, PAIR_PHRASE[absent])


def _part_at(obs: Observation, inst_id: str, x_m: float, y_m: float):
    inst = obs.instances[0]
    return perceived_part(inst.model_copy(update={"id": inst_id, "pose": Pose(x_m=x_m, y_m=y_m)}))


def test_matching_is_maximum_then_nearest(bench_observations: dict[str, Observation]) -> None:
    obs = next(iter(bench_observations.values()))
    parts = {"a": _part_at(obs, "a", 0.0, 0.0), "b": _part_at(obs, "b", 0.5, 0.0),
             "x": _part_at(obs, "x", 0.01, 0.0), "y": _part_at(obs, "y", 0.02, 0.0)}
    # b can only use y, so a takes x (a maximum matching).
    assert match_pairs({"a": ["y", "x"], "b": ["y"]}, parts) == {"a": "x", "b": "y"}
    # b can only use x: maximum cardinality beats distance, so a goes to the farther y.
    assert match_pairs({"a": ["x", "y"], "b": ["x"]}, parts) == {"a": "y", "b": "x"}
    # With free choice each male takes the cheaper (nearer) female.
    far = {**parts, "b": _part_at(obs, "b", 0.021, 0.0)}
    assert match_pairs({"a": ["x", "y"], "b": ["x", "y"]}, far) == {"a": "x", "b": "y"}


def _shuffled_and_renamed(obs: Observation, rng: random.Random) -> tuple[Observation, dict[str, str]]:
    """The same perceived content in another order under other names (relations renamed consistently)."""
    order = list(obs.instances)
    rng.shuffle(order)
    names = [f"r{n:03d}" for n in range(len(order))]
    rng.shuffle(names)
    rename = {inst.id: name for inst, name in zip(order, names, strict=True)}
    instances = [
        inst.model_copy(update={
            "id": rename[inst.id],
            "rests_on": rename.get(inst.rests_on) if inst.rests_on else None,
            "mounted_on": rename.get(inst.mounted_on) if inst.mounted_on else None,
        })
        for inst in order
    ]
    return obs.model_copy(update={"instances": instances}), rename


def test_shuffled_instance_order_and_ids_change_no_selection(
    bench_scenes: list[Scene], bench_observations: dict[str, Observation]
) -> None:
    rng = random.Random(7)
    checked = 0
    for scene in bench_scenes:
        obs = bench_observations[scene.id]
        try:
            base = select_pairs(obs, scene.task.instruction)
        except PairSelectionError:
            continue
        for _ in range(3):
            other, rename = _shuffled_and_renamed(obs, rng)
            again = select_pairs(other, scene.task.instruction)
            expected = [(rename[p.male], rename[p.female], p.type) for p in base]
            assert [(p.male, p.female, p.type) for p in again] == expected, scene.id
            assert [p.id for p in again] == [f"{m}-{f}" for m, f, _ in expected]
        checked += 1
    assert checked >= 95


INSTRUCTIONS = [*MACRO_INSTRUCTIONS, *PAIR_PHRASE.values(), *(f"{w} {p}" for p in PAIR_PHRASE.values()
                                                                 for w in ("smallest", "largest")),
                "put the gear onto the hub gear", "insert the biggest round pin", "stack the gears"]
"""Canonical instructions of every mode and type, and a few paraphrases (gear-on-gear brings prerequisites)."""


def _selection_or_error(obs: Observation, instruction: str) -> PairSelection | str:
    try:
        return select_pairs_detailed(obs, instruction)
    except PairSelectionError as err:
        return type(err).__name__


def _check_shuffle_invariance(data: st.DataObject, scenes: list[Scene], observations: dict[str, Observation]) -> None:
    # Half the draws from scenes with a loose hub gear under "gear-on-gear", where prerequisites get added.
    loose = [s for s in scenes if any(tok("fixed", g.female) not in initial_state(s) for g in s.goal_pairs)]
    if data.draw(st.booleans(), label="loose hub"):
        scene, instruction = data.draw(st.sampled_from(loose), label="scene"), "gear-on-gear"
    else:
        scene = data.draw(st.sampled_from(scenes), label="scene")
        instruction = data.draw(st.sampled_from(INSTRUCTIONS), label="instruction")
    obs = observations[scene.id]
    other, rename = _shuffled_and_renamed(obs, random.Random(data.draw(st.integers(0, 2**32 - 1), label="seed")))
    base, again = _selection_or_error(obs, instruction), _selection_or_error(other, instruction)
    if isinstance(base, str) or isinstance(again, str):
        assert base == again
        return
    assert again.intent == base.intent

    def renamed(pairs: tuple[Pair, ...]) -> list[tuple[str, str, PairType]]:
        return [(rename[p.male], rename[p.female], p.type) for p in pairs]

    assert [(p.male, p.female, p.type) for p in again.pairs] == renamed(base.pairs)
    assert [(p.male, p.female, p.type) for p in again.added] == renamed(base.added)
    assert list(again.unfixed) == [rename[f] for f in base.unfixed]


@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_selection_and_prerequisites_ignore_instance_order_and_ids(
    data: st.DataObject, bench_scenes: list[Scene], bench_observations: dict[str, Observation]
) -> None:
    _check_shuffle_invariance(data, bench_scenes, bench_observations)


@pytest.mark.slow
@settings(max_examples=500, deadline=None)
@given(data=st.data())
def test_selection_and_prerequisites_ignore_instance_order_and_ids_long(
    data: st.DataObject, bench_scenes: list[Scene], bench_observations: dict[str, Observation]
) -> None:
    _check_shuffle_invariance(data, bench_scenes, bench_observations)


def test_world_state_has_components_gripper_blockers_and_goal(
    bench_scenes: list[Scene], bench_truth_observations: dict[str, Observation]
) -> None:
    scene = next(s for s in bench_scenes if s.id == "b100_i01")
    obs = bench_truth_observations[scene.id]
    pair = next(p for p in select_pairs(obs, scene.task.instruction) if p.male == "gear_3")
    ws = build_world_state(obs, pair)
    assert ws.pair_id == pair.id and ws.goal == "inserted(gear_3,gear_2)"
    assert ws.male.blocked_by == ["peg_1"] and [o.id for o in ws.others] == ["peg_1"]
    assert ws.male.states["visibility"] == "occluded" and ws.female.shape == "hub_gear"
    assert ws.end_effector.holding is None
    assert ws.model_validate_json(ws.model_dump_json()) == ws
