"""Catalogue, generator determinism, and the committed suites (counts, splits, no drift)."""

from __future__ import annotations

from pegboard.model import Dependency, PairType, PartKind, Shape, Suite, TaskMode, Variant
from pegboard.scenes import CATALOGUE, CLEARANCE_MM, SceneSpec, generate_scene, generate_suite, load_suite, suite_json
from pegboard.scenes.suites import SUITES, suite_path, suite_stats
from pegboard.world import fits, initial_state, is_misaligned


def test_catalogue_clearances_are_half_a_millimetre() -> None:
    for entry in CATALOGUE.values():
        if entry.kind is PartKind.HOLE:
            peg = CATALOGUE[entry.id.replace("hole_", "peg_")]
            assert abs(entry.nominal_mm - peg.nominal_mm - CLEARANCE_MM) < 1e-9
        if entry.kind is PartKind.GEAR:
            shaft = CATALOGUE[f"shaft_{entry.size.value}"]
            assert abs(entry.nominal_mm - shaft.nominal_mm - CLEARANCE_MM) < 1e-9
    assert {e.shape for e in CATALOGUE.values() if e.kind is PartKind.PEG} == {
        Shape.CIRCLE,
        Shape.HEXAGON,
        Shape.SQUARE,
    }
    assert sum(1 for e in CATALOGUE.values() if e.kind is PartKind.PEG) == 9


def test_same_seed_gives_byte_identical_scene() -> None:
    spec = SceneSpec(scene_id="det", n_pairs=5, dependency=Dependency.DEPENDENT)
    a = generate_scene(spec, 1234).model_dump_json()
    b = generate_scene(spec, 1234).model_dump_json()
    c = generate_scene(spec, 1235).model_dump_json()
    assert a == b
    assert a != c


def test_committed_suites_match_their_generator() -> None:
    for name in SUITES:
        assert suite_path(name).read_text(encoding="utf-8") == suite_json(generate_suite(name)), (
            f"data/suites/{name}.json drifted from its generator; regenerate with 'pegboard scenes generate {name}' "
            "only if the benchmark is meant to change"
        )


def test_bench100_split_and_counts(bench100: Suite) -> None:
    stats = suite_stats(bench100)
    assert stats["scenes"] == 100
    assert (stats["independent"], stats["dependent"]) == (77, 23)
    assert 480 <= stats["goal_pairs"] <= 540
    assert set(stats["pair_types"]) == {t.value for t in PairType}
    assert set(stats["task_modes"]) == {m.value for m in TaskMode}
    for variant in (
        Variant.STACKING,
        Variant.MISALIGNED,
        Variant.GRIPPER_HOLDING,
        Variant.NONSTANDARD_POSE,
        Variant.CROSS_STACKING,
        Variant.GEAR_CHAIN,
        Variant.CROSS_HOLDING,
    ):
        assert stats["variants"].get(variant.value, 0) > 0, variant


def test_dependent_scenes_carry_a_cross_pair_variant(bench100: Suite) -> None:
    cross = {Variant.CROSS_STACKING, Variant.GEAR_CHAIN, Variant.CROSS_HOLDING}
    for scene in bench100.scenes:
        assert bool(cross & set(scene.variants)) == (scene.dependency is Dependency.DEPENDENT), scene.id


def test_train_split_is_disjoint_from_bench100(bench100: Suite, train_suite: Suite) -> None:
    def content(scene):  # everything but the id and seed
        return scene.model_dump_json(exclude={"id", "seed"})

    assert not {content(s) for s in bench100.scenes} & {content(s) for s in train_suite.scenes}
    assert not {s.id for s in bench100.scenes} & {s.id for s in train_suite.scenes}
    assert sum(Variant.BASELINE in s.variants for s in train_suite.scenes) == 8
    assert len(train_suite.scenes) == 53


def test_s0_ref_is_the_canonical_baseline(s0_ref_scene) -> None:
    assert [p.type for p in s0_ref_scene.pairs] == [PairType.CIRCLE_PEG_IN_HOLE]
    assert s0_ref_scene.variants == [Variant.BASELINE]
    assert s0_ref_scene.held_part is None and not any(p.rests_on for p in s0_ref_scene.parts)


def test_rotations_never_on_circles_or_shafts_and_pairs_fit(bench100: Suite) -> None:
    for scene in bench100.scenes:
        for part in scene.parts:
            if is_misaligned(part):
                assert part.shape in (Shape.HEXAGON, Shape.SQUARE), (scene.id, part.id)
        for pair in scene.pairs:
            assert fits(scene.part(pair.male), scene.part(pair.female)), (scene.id, pair.id)
        state = initial_state(scene)
        assert any(t.key == "gripper_free" or t.key == "holding" for t in state)


def test_attribute_tasks_pick_the_extreme_size(bench100: Suite) -> None:
    for scene in (s for s in bench100.scenes if s.task.mode is TaskMode.ATTRIBUTE):
        word, _, _ = scene.task.instruction.partition(" ")
        chosen = scene.pair(scene.task.selected_pairs[0])
        same = [p for p in scene.pairs if p.type is chosen.type]
        sizes = [scene.part(p.male).nominal_mm for p in same]
        assert len(set(sizes)) == len(sizes) >= 2
        target = min(sizes) if word == "smallest" else max(sizes)
        assert scene.part(chosen.male).nominal_mm == target


def test_category_tasks_select_every_pair_of_the_type(bench100: Suite) -> None:
    for scene in (s for s in bench100.scenes if s.task.mode is TaskMode.CATEGORY):
        types = {scene.pair(p).type for p in scene.task.selected_pairs}
        assert len(types) == 1
        (ptype,) = types
        assert scene.task.selected_pairs == [p.id for p in scene.pairs if p.type is ptype]


def test_parts_on_the_table_do_not_overlap(bench100: Suite) -> None:
    for scene in bench100.scenes:
        standing = [
            p
            for p in scene.parts
            if p.kind is not PartKind.GRIPPER and not p.rests_on and not p.in_gripper and not p.mounted_on
        ]
        for i, a in enumerate(standing):
            for b in standing[i + 1 :]:
                gap = ((a.pose.x_m - b.pose.x_m) ** 2 + (a.pose.y_m - b.pose.y_m) ** 2) ** 0.5
                min_gap = (CATALOGUE[a.catalogue_id].footprint_mm + CATALOGUE[b.catalogue_id].footprint_mm) / 2000
                assert gap >= min_gap, (scene.id, a.id, b.id)


def test_load_suite_names_unknown_suite() -> None:
    try:
        load_suite("nope")
    except KeyError as e:
        assert "nope" in str(e)
    else:
        raise AssertionError("expected KeyError")


def test_trials60_mirrors_the_real_robot_protocol() -> None:
    suite = load_suite("trials60")
    stats = suite_stats(suite)
    assert (stats["scenes"], stats["independent"], stats["dependent"]) == (60, 30, 30)
    for tag in ("i", "d"):
        for subgroup in ("llm", "supp", "mixed"):
            assert sum(s.id.startswith(f"trial_{tag}_{subgroup}") for s in suite.scenes) == 10
    llm = [s for s in suite.scenes if s.id.startswith("trial_i_llm")]
    assert all(not any(p.rests_on for p in s.parts) and s.held_part is None for s in llm)
