"""The stress reporting suite: it regenerates byte for byte, every class shows its property (checked here from
the scene's structure, not from the generator's own tags), the scenes are physically consistent, and the oracle
solves every one of them with a plan the dry-run checker accepts."""

from __future__ import annotations

import re
from collections import Counter, defaultdict

import pytest

from pegboard.model import PairType, PartKind, Scene, Shape, Suite, TaskMode, Variant
from pegboard.perception.standin import SeenPart, category_of, derive_relations
from pegboard.scenes import (
    CATALOGUE,
    PARAPHRASES,
    STRESS_CLASSES,
    generate_suite,
    load_suite,
    structural_variants,
    suite_json,
)
from pegboard.scenes.catalogue import PAIR_PHRASE
from pegboard.scenes.generator import MACRO_INSTRUCTIONS
from pegboard.scenes.suites import FROZEN_SUITES, SUITES, TUNING_SUITES, suite_path
from pegboard.world import check_global_plan, fits, global_plan, is_misaligned

ID_RE = re.compile(r"^stress_(?P<cls>[a-z_]+)_(?P<n>\d{2})$")


@pytest.fixture(scope="module")
def stress() -> Suite:
    return load_suite("stress")


@pytest.fixture(scope="module")
def by_class(stress: Suite) -> dict[str, list[Scene]]:
    out: dict[str, list[Scene]] = defaultdict(list)
    for scene in stress.scenes:
        match = ID_RE.match(scene.id)
        assert match, scene.id
        out[match["cls"]].append(scene)
    return dict(out)


# --- structure read straight from a scene (independent of pegboard.scenes.stress) -------------------------------


def support_counts(scene: Scene) -> Counter[str]:
    return Counter(p.rests_on for p in scene.parts if p.rests_on)


def chain_below(scene: Scene, part_id: str) -> list[str]:
    out, cur = [], scene.part(part_id).rests_on
    while cur is not None:
        out.append(cur)
        cur = scene.part(cur).rests_on
    return out


def pair_of(scene: Scene) -> dict[str, str]:
    return {pid: pair.id for pair in scene.pairs for pid in (pair.male, pair.female)}


def gear_levels(scene: Scene) -> int:
    """Longest chain gear -> gear -> ... -> shaft, each link a pair or a gear mounted at the start, each fitting."""
    onto = {p.male: p.female for p in scene.pairs if scene.part(p.male).kind is PartKind.GEAR}
    onto.update({p.id: p.mounted_on for p in scene.parts if p.mounted_on})
    best = 0
    for start in onto:
        levels, cur = 0, start
        while cur in onto:
            assert fits(scene.part(cur), scene.part(onto[cur])), (scene.id, cur)
            cur, levels = onto[cur], levels + 1
        if scene.part(cur).kind is PartKind.SHAFT:
            best = max(best, levels)
    return best


def prerequisite_missing(scene: Scene) -> bool:
    """A selected pair's female is the male of an unselected pair, not yet mounted."""
    males = {p.male: p for p in scene.pairs}
    selected = set(scene.task.selected_pairs)
    return any(
        g.female in males and males[g.female].id not in selected and scene.part(g.female).mounted_on is None
        for g in scene.goal_pairs
    )


def held_role(scene: Scene) -> str:
    """What the held part is to the task."""
    held = scene.held_part
    assert held is not None, scene.id
    selected = set(scene.task.selected_pairs)
    as_male = next((p for p in scene.pairs if p.male == held), None)
    as_female = next((p for p in scene.pairs if p.female == held), None)
    if as_female is not None:
        return "hub_gear"
    if as_male is None:
        goal_males = {scene.part(p.male).catalogue_id for p in scene.goal_pairs}
        return "twin" if scene.part(held).catalogue_id in goal_males else "distractor"
    if as_male.id not in selected:
        return "other_male"
    female = scene.part(as_male.female)
    if any(p.rests_on == female.id for p in scene.parts):
        return "goal_male_blocked_female"
    if is_misaligned(female):
        return "goal_male_misaligned_female"
    if female.kind is PartKind.GEAR and female.mounted_on is None:
        return "goal_male_loose_hub"
    return "goal_male"


def identical_male_groups(scene: Scene) -> list[list[str]]:
    groups: dict[str, list[str]] = defaultdict(list)
    for pair in scene.pairs:
        groups[scene.part(pair.male).catalogue_id].append(pair.id)
    return [g for g in groups.values() if len(g) >= 2]


# --- the suite as a whole -----------------------------------------------------------------------------------------


def test_stress_regenerates_byte_identically() -> None:
    assert suite_path("stress").read_text(encoding="utf-8") == suite_json(generate_suite("stress"))


def test_stress_is_a_frozen_reporting_suite_with_its_own_seed(stress: Suite) -> None:
    assert "stress" in FROZEN_SUITES and "stress" not in TUNING_SUITES
    seeds = {name: seed for name, (seed, _) in SUITES.items()}
    assert list(seeds.values()).count(seeds["stress"]) == 1
    assert stress.seed == seeds["stress"] and len(stress.scenes) >= 40


def test_classes_have_four_or_more_scenes_and_sensible_sizes(by_class: dict[str, list[Scene]]) -> None:
    assert set(by_class) == set(STRESS_CLASSES)
    sizes = []
    for cls, scenes in by_class.items():
        assert len(scenes) >= 4, cls
        for scene in scenes:
            n = len(scene.pairs)
            sizes.append(n)
            assert (9 <= n <= 12) if cls == "big_mix" else (3 <= n <= 8), (scene.id, n)
    assert sum(4 <= n <= 8 for n in sizes) > len(sizes) / 2


def test_tags_follow_the_structure_and_dependency_follows_the_tags(stress: Suite) -> None:
    cross = {Variant.CROSS_STACKING, Variant.GEAR_CHAIN, Variant.CROSS_HOLDING}
    for scene in stress.scenes:
        assert scene.variants == structural_variants(scene), scene.id
        assert bool(cross & set(scene.variants)) == (scene.dependency.value == "dependent"), scene.id
    deps = Counter(s.dependency.value for s in stress.scenes)
    assert deps["dependent"] >= 15 and deps["independent"] >= 10


# --- one test per class -------------------------------------------------------------------------------------------


def test_multi_blocker_scenes_rest_two_or_more_parts_on_one(by_class: dict[str, list[Scene]]) -> None:
    support_kinds = set()
    goal_male_among_blockers = 0
    for scene in by_class["multi_blocker"]:
        multi = [s for s, n in support_counts(scene).items() if n >= 2]
        assert multi, scene.id
        owners = pair_of(scene)
        goal_parts = {pid for p in scene.goal_pairs for pid in (p.male, p.female)}
        assert set(multi) & goal_parts, scene.id
        for support in multi:
            support_kinds.add(scene.part(support).kind)
            blockers = [p.id for p in scene.parts if p.rests_on == support]
            goal_males = {p.male for p in scene.goal_pairs}
            if any(b in goal_males and owners[b] != owners.get(support) for b in blockers):
                goal_male_among_blockers += 1
    assert support_kinds == {PartKind.HOLE, PartKind.GEAR, PartKind.SHAFT}
    assert goal_male_among_blockers >= 2


def test_deep_chains_are_three_and_four_deep_over_goal_parts(by_class: dict[str, list[Scene]]) -> None:
    depths = set()
    middle_kinds = set()
    for scene in by_class["deep_chain"]:
        owners = pair_of(scene)
        goal_parts = {pid for p in scene.goal_pairs for pid in (p.male, p.female)}
        deepest = max(scene.parts, key=lambda p: len(chain_below(scene, p.id)))
        below = chain_below(scene, deepest.id)
        assert len(below) + 1 >= 3, scene.id
        assert below[-1] in goal_parts, scene.id  # the chain ends on a goal part
        depths.add(len(below) + 1)
        for middle in below[:-1]:
            middle_kinds.add("pair_male" if middle in owners and owners[middle] != owners[below[-1]] else "spare")
    assert {3, 4} <= depths
    assert middle_kinds == {"pair_male", "spare"}


def test_gear_chains_are_three_levels_with_occluded_shafts_and_prerequisites(
    by_class: dict[str, list[Scene]],
) -> None:
    occluded = prerequisite = 0
    for scene in by_class["gear_chain"]:
        assert gear_levels(scene) >= 3, scene.id
        shafts = {p.id for p in scene.parts if p.kind is PartKind.SHAFT}
        occluded += any(p.rests_on in shafts for p in scene.parts)
        if prerequisite_missing(scene):
            prerequisite += 1
            assert scene.task.mode is not TaskMode.MACRO
            assert all(scene.pair(p).type is PairType.GEAR_ON_GEAR for p in scene.task.selected_pairs)
    assert occluded >= 3 and prerequisite >= 3


def test_held_parts_cover_every_role(by_class: dict[str, list[Scene]]) -> None:
    roles = Counter(held_role(scene) for scene in by_class["held_role"])
    assert set(roles) == {
        "goal_male",
        "goal_male_blocked_female",
        "goal_male_misaligned_female",
        "goal_male_loose_hub",
        "other_male",
        "distractor",
        "hub_gear",
        "twin",
    }
    hub_scene = next(s for s in by_class["held_role"] if held_role(s) == "hub_gear")
    hub = hub_scene.part(hub_scene.held_part or "")
    assert hub.shape is Shape.HUB_GEAR and any(p.male == hub.id for p in hub_scene.goal_pairs)


def test_identical_scenes_hold_interchangeable_pairs(by_class: dict[str, list[Scene]]) -> None:
    same_pair = one_requested = 0
    for scene in by_class["identical"]:
        groups = identical_male_groups(scene)
        assert groups, scene.id
        for group in groups:
            females = {scene.part(scene.pair(p).female).catalogue_id for p in group}
            same_pair += len(females) == 1
            selected = [p for p in group if p in scene.task.selected_pairs]
            one_requested += len(selected) == 1
    assert same_pair >= 4 and one_requested >= 1
    # Across the class, also a spare part identical to a goal male (it can stand in for it).
    assert any(
        p.id not in pair_of(s) and p.catalogue_id in {s.part(g.male).catalogue_id for g in s.goal_pairs}
        for s in by_class["identical"]
        for p in s.parts
    )


def test_big_mixes_combine_every_property(by_class: dict[str, list[Scene]]) -> None:
    held = 0
    for scene in by_class["big_mix"]:
        assert 9 <= len(scene.pairs) <= 12
        assert max(support_counts(scene).values()) >= 2, scene.id
        assert max(len(chain_below(scene, p.id)) for p in scene.parts) >= 2, scene.id
        assert gear_levels(scene) >= 3, scene.id
        assert identical_male_groups(scene), scene.id
        held += scene.held_part is not None
    assert held >= 2
    assert {len(s.pairs) for s in by_class["big_mix"]} == {9, 10, 11, 12}


def test_paraphrases_are_not_the_generator_phrases_and_mean_their_pairs(by_class: dict[str, list[Scene]]) -> None:
    canonical = [*PAIR_PHRASE.values(), *MACRO_INSTRUCTIONS]
    texts = [s.task.instruction for s in by_class["paraphrase"]]
    assert sorted(texts) == sorted(p.text for p in PARAPHRASES)
    meaning = {p.text: p for p in PARAPHRASES}
    for scene in by_class["paraphrase"]:
        text = scene.task.instruction
        assert not any(c in text for c in canonical), text
        para = meaning[text]
        assert scene.task.mode is para.mode
        selected = scene.task.selected_pairs
        if para.mode is TaskMode.MACRO:
            assert selected == [p.id for p in scene.pairs]
        elif para.mode is TaskMode.CATEGORY:
            assert selected == [p.id for p in scene.pairs if p.type is para.pair_type]
            assert len(selected) in para.counts
        else:
            same = [p for p in scene.pairs if p.type is para.pair_type]
            sizes = [scene.part(p.male).nominal_mm for p in same]
            assert len(set(sizes)) == len(sizes) >= 2
            pick = min(sizes) if para.extreme == "smallest" else max(sizes)
            assert [scene.part(scene.pair(p).male).nominal_mm for p in selected] == [pick]
    words = " ".join(texts)
    for synonym in ("round", "hex", "six-sided", "box", "square", "tiny", "biggest", "large one", "cog", "wheel",
                    "axle", "gear onto the shaft", "every", "all", "its"):
        assert synonym in words, synonym


# --- physical consistency -----------------------------------------------------------------------------------------


def test_pairs_fit_and_standing_parts_do_not_overlap(stress: Suite) -> None:
    for scene in stress.scenes:
        for pair in scene.pairs:
            assert fits(scene.part(pair.male), scene.part(pair.female)), (scene.id, pair.id)
        standing = [p for p in scene.parts
                    if p.kind is not PartKind.GRIPPER and not p.rests_on and not p.in_gripper and not p.mounted_on]
        for i, a in enumerate(standing):
            for b in standing[i + 1:]:
                gap = ((a.pose.x_m - b.pose.x_m) ** 2 + (a.pose.y_m - b.pose.y_m) ** 2) ** 0.5
                need = (CATALOGUE[a.catalogue_id].footprint_mm + CATALOGUE[b.catalogue_id].footprint_mm) / 2000
                assert gap >= need, (scene.id, a.id, b.id)


def test_parts_resting_on_one_part_do_not_overlap_each_other(stress: Suite) -> None:
    for scene in stress.scenes:
        for support in support_counts(scene):
            uppers = [p for p in scene.parts if p.rests_on == support]
            for i, a in enumerate(uppers):
                for b in uppers[i + 1:]:
                    gap = ((a.pose.x_m - b.pose.x_m) ** 2 + (a.pose.y_m - b.pose.y_m) ** 2) ** 0.5
                    need = (CATALOGUE[a.catalogue_id].footprint_mm + CATALOGUE[b.catalogue_id].footprint_mm) / 2000
                    assert gap >= need, (scene.id, support, a.id, b.id)


def test_noise_free_geometry_shows_exactly_the_scene_relations(stress: Suite) -> None:
    """What rests on what is perceived from geometry: with no noise, the stand-in's geometry layer must see the
    scene's own relations, so a stress scene tests the planner and not a pose that contradicts its labels."""
    for scene in stress.scenes:
        seen = []
        for p in scene.parts:
            entry = CATALOGUE.get(p.catalogue_id)
            width = entry.footprint_mm if entry else p.nominal_mm
            height = entry.height_mm if entry else 0.0
            z = p.pose.z_m * 1000
            seen.append(SeenPart(category_of(p), p.pose.x_m * 1000, p.pose.y_m * 1000, width / 2, z, z + height))
        rests, mounts = derive_relations(seen)
        ids = [p.id for p in scene.parts]
        for part, rest, mount in zip(scene.parts, rests, mounts, strict=True):
            assert (ids[rest] if rest is not None else None) == part.rests_on, (scene.id, part.id)
            assert (ids[mount] if mount is not None else None) == part.mounted_on, (scene.id, part.id)


# --- the oracle ---------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_the_oracle_solves_every_stress_scene_and_the_checker_accepts_it(stress: Suite) -> None:
    for scene in stress.scenes:
        plan = global_plan(scene)
        report = check_global_plan(scene, plan)
        assert report.executable, (scene.id, report.unmet, report.errors)
        assert all(g.met for g in report.goals), scene.id
