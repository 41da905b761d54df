"""The incremental dry-run checker: identical reports to the copying checker it replaced, O(effects) per step.

The reference (the checker before the rewrite) lives in ``benchmarks/bench_checker.py`` and is loaded from there,
so the library carries one implementation only.
"""

from __future__ import annotations

import importlib.util
import random
import sys
import tracemalloc
from functools import cache
from pathlib import Path
from types import ModuleType

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pegboard.model import ActionName, Dependency, PairType, Part, PlanStep, RestRelation, Scene, Suite, TaskMode
from pegboard.scenes import SceneSpec, generate_scene
from pegboard.scenes.catalogue import CATALOGUE
from pegboard.world import dry_run, global_plan, initial_state, simulate, tok
from pegboard.world.actions import LiveState, covered, ground, held_part, step_for, support_of
from pegboard.world.state import part_kinds
from pegboard.world.tokens import Token

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_checker.py"


@cache
def reference() -> ModuleType:
    """``benchmarks/bench_checker.py`` as a module (it holds the pre-incremental checker)."""
    spec = importlib.util.spec_from_file_location("bench_checker_reference", BENCH)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve their module while the file executes
    spec.loader.exec_module(module)
    return module


def _scene(seed: int, n_pairs: int, dependent: bool) -> Scene:
    spec = SceneSpec(
        scene_id=f"c{seed}",
        n_pairs=n_pairs,
        dependency=Dependency.DEPENDENT if dependent and n_pairs >= 2 else Dependency.INDEPENDENT,
        mode=TaskMode.MACRO,
        variant_rate=0.8,
        holding_rate=0.4,
    )
    return generate_scene(spec, seed)


def _random_steps(scene: Scene, rng: random.Random, n: int) -> list[PlanStep]:
    """A random (almost always wrong) plan over the scene's parts, with unknown ids and missing params too."""
    ids = [p.id for p in scene.parts] + ["ghost"]
    steps: list[PlanStep] = []
    for i in range(n):
        action = rng.choice(list(ActionName))
        params: dict[str, str | float | int | bool | list[float]] = {}
        if action is ActionName.INSERT and rng.random() < 0.9:
            params["into"] = rng.choice(ids)
        if action is ActionName.REMOVE and rng.random() < 0.9:
            params["blocker"] = rng.choice(ids)
        steps.append(PlanStep(id=f"r{i}", action=action, target=rng.choice(ids), params=params))
    return steps


def _assert_same_run(scene: Scene, steps: list[PlanStep]) -> None:
    ref = reference()
    assert dry_run(scene, steps) == ref.reference_dry_run(scene, steps)
    s0, kinds = initial_state(scene), part_kinds(scene)
    new, old = simulate(steps, s0, kinds), ref.reference_simulate(steps, s0, kinds)
    assert len(new) == len(old)
    for a, b in zip(new, old, strict=True):
        assert (a.index, a.step, a.missing, a.error) == (b.index, b.step, b.missing, b.error)
        assert a.state_after == b.state_after, a.step.describe()


def test_new_and_old_checker_agree_on_every_bench100_oracle_plan_and_its_wrong_variants(bench100: Suite) -> None:
    ref = reference()
    rng = random.Random(9)
    for scene in bench100.scenes:
        steps = [s.step for s in global_plan(scene).steps]
        new = dry_run(scene, steps)
        assert new.executable and new == ref.reference_dry_run(scene, steps), scene.id
        # Wrong plans: shuffled, one step dropped, one step duplicated.
        shuffled = list(steps)
        rng.shuffle(shuffled)
        k = rng.randrange(len(steps))
        for wrong in (shuffled, steps[:k] + steps[k + 1 :], steps[: k + 1] + steps[k:]):
            assert dry_run(scene, wrong) == ref.reference_dry_run(scene, wrong), scene.id


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 5_000),
    n_pairs=st.integers(1, 4),
    dependent=st.booleans(),
    plan_seed=st.integers(0, 1_000),
    length=st.integers(0, 40),
)
def test_new_and_old_checker_agree_on_random_plans(
    seed: int, n_pairs: int, dependent: bool, plan_seed: int, length: int
) -> None:
    scene = _scene(seed, n_pairs, dependent)
    _assert_same_run(scene, _random_steps(scene, random.Random(plan_seed), length))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 5_000), n_pairs=st.integers(2, 4), dependent=st.booleans(), data=st.data())
def test_new_and_old_checker_agree_on_oracle_plans_with_random_edits(
    seed: int, n_pairs: int, dependent: bool, data: st.DataObject
) -> None:
    scene = _scene(seed, n_pairs, dependent)
    steps = [s.step for s in global_plan(scene).steps]
    _assert_same_run(scene, steps)
    edited = data.draw(st.permutations(steps))
    cut = data.draw(st.integers(0, len(steps)))
    _assert_same_run(scene, list(edited[:cut]) + steps[cut:])


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 5_000), n_pairs=st.integers(1, 4), dependent=st.booleans(), plan_seed=st.integers(0, 999))
def test_live_state_indexes_match_scans_of_the_frozen_state_and_revert_undoes(
    seed: int, n_pairs: int, dependent: bool, plan_seed: int
) -> None:
    scene = _scene(seed, n_pairs, dependent)
    kinds = part_kinds(scene)
    frozen = initial_state(scene)
    live = LiveState(frozen)
    ids = [p.id for p in scene.parts]
    steps = _random_steps(scene, random.Random(plan_seed), 30) + [s.step for s in global_plan(scene).steps]
    for step in steps:
        try:
            action = ground(step, frozen, kinds)
        except ValueError:
            continue
        assert ground(step, live, kinds) == action  # the guard on clear reads the index the same way
        before = live.freeze()
        delta = live.apply(action)
        frozen = action.apply(frozen)
        assert live.freeze() == frozen
        assert delta.added == frozen - before and delta.removed == before - frozen
        assert held_part(live) == held_part(frozen)
        for part in ids:
            assert support_of(live, part) == support_of(frozen, part)
            assert covered(live, part) == covered(frozen, part)
        live.revert(delta)
        assert live.freeze() == before
        live.apply(action)


def _padded(scene: Scene, extra: int) -> frozenset[Token]:
    """The scene's initial state with ``extra`` irrelevant tokens (fits between phantom ids)."""
    return initial_state(scene) | {tok("fits", f"ghost_m{i}", f"ghost_f{i}") for i in range(extra)}


def test_a_dry_run_keeps_no_copy_of_the_state_per_step() -> None:
    scene = _scene(3, 4, dependent=False)
    steps = [s.step for s in global_plan(scene).steps] * 3  # 3 x the plan: long, and wrong after the first
    assert len(steps) >= 40
    state = _padded(scene, 20_000)
    kinds = part_kinds(scene)
    tracemalloc.start()
    frozenset(set(state))
    one_copy = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    tracemalloc.start()
    trace = simulate(steps, state, kinds)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    # One live copy of the state plus small deltas; the copying checker kept one full copy per step.
    assert peak < 3 * one_copy, (peak, one_copy)
    for out in trace:
        action = ground(out.step, out.trace.state_after(out.index - 1) if out.index else state, kinds)
        assert out.added <= action.add and out.removed <= action.delete
    assert trace.final_state == trace[-1].state_after == trace.state_after(len(steps) - 1)


def test_state_after_is_built_on_demand_from_the_deltas() -> None:
    scene = _scene(11, 3, dependent=True)
    steps = [s.step for s in global_plan(scene).steps]
    s0, kinds = initial_state(scene), part_kinds(scene)
    trace = simulate(steps, s0, kinds)
    state = s0
    for out, step in zip(trace, steps, strict=True):
        state = ground(step, state, kinds).apply(state)
        assert out.state_after == state
        assert state == (out.trace.state_after(out.index - 1) if out.index else s0) - out.removed | out.added
    assert simulate([], s0, kinds).final_state == s0


def _part(pid: str, catalogue_id: str, **kw: object) -> Part:
    entry = CATALOGUE[catalogue_id]
    return Part(id=pid, kind=entry.kind, shape=entry.shape, size=entry.size, catalogue_id=catalogue_id,
                nominal_mm=entry.nominal_mm, stub_mm=entry.stub_mm, **kw)  # type: ignore[arg-type]


def _two_blocker_scene() -> Scene:
    """A circle peg-in-hole whose hole carries two blockers (a gear stacked on it and a peg leaning over it)."""
    base = generate_scene(
        SceneSpec("two_blockers", 1, pair_types=(PairType.CIRCLE_PEG_IN_HOLE,), variant_rate=0.0, holding_rate=0.0),
        1,
    )
    hole = base.pairs[0].female
    blockers = [
        _part("blk_1", "gear_spur_L", rests_on=hole, rest_relation=RestRelation.STACKED),
        _part("blk_2", "peg_square_S", rests_on=hole, rest_relation=RestRelation.OCCLUDING),
    ]
    return Scene.model_validate(base.model_copy(update={"parts": [*base.parts, *blockers]}).model_dump())


def test_checker_keeps_a_part_blocked_while_a_second_blocker_rests_on_it() -> None:
    scene = _two_blocker_scene()
    pair = scene.pairs[0]
    hole, peg = pair.female, pair.male
    tail = [
        step_for(ActionName.LOCALIZE, peg, "a"),
        step_for(ActionName.PICK, peg, "b"),
        step_for(ActionName.LOCALIZE, hole, "c"),
        step_for(ActionName.INSERT, peg, "d", into=hole),
    ]
    one = [step_for(ActionName.REMOVE, hole, "r1", blocker="blk_1"), *tail]
    report = dry_run(scene, one)
    assert not report.executable and report.unmet[0].step == f"insert({peg}, into={hole})"
    assert f"clear({hole})" in report.unmet[0].missing
    both = [step_for(ActionName.REMOVE, hole, "r2", blocker="blk_2"), *one]
    assert dry_run(scene, both).executable
    _assert_same_run(scene, one)
    _assert_same_run(scene, both)
