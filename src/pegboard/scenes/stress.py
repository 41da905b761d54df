"""The ``stress`` reporting suite: hand-designed hard cases of the kinds the paper names, built with the generator's
parts, placement and seeded randomness.

The bench generator draws each pair's variant independently, so the cases where planners break are rare there:
several parts resting on one part, stacking chains three and four deep, gear chains three levels deep with the
shaft occluded, a gripper that starts holding a part of each role, interchangeable (identical) pairs, scenes of
9-12 pairs, and instructions worded the way a user would word them. This module builds each of those on purpose,
one scene class at a time (ids ``stress_<class>_<nn>``, see :data:`STRESS_CLASSES`).

Scene-level tags are not chosen by hand: :func:`structural_variants` derives them from the finished scene (what
rests on what, which pair needs which, what the gripper holds), and a scene is dependent exactly when it carries a
cross-pair tag, as in the bench suites.

Nothing here consults a planner, the oracle or the instruction parser: the suite must not be shaped after what they
solve. Tests check afterwards that the oracle solves every scene and that each class shows its property.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from pegboard.model import (
    Dependency,
    Pair,
    PairType,
    Part,
    PartKind,
    Pose,
    RestRelation,
    Scene,
    Shape,
    SizeClass,
    Task,
    TaskMode,
    Variant,
)
from pegboard.scenes.catalogue import CATALOGUE, HUB_STUB_SIZE, PAIR_PHRASE, PAIR_SHAPE, SHAFT_COLLAR_MM
from pegboard.scenes.generator import (
    ALL_PAIR_TYPES,
    MACRO_INSTRUCTIONS,
    GenerationError,
    _add_pair,
    _Builder,
    _gripper,
    _hold,
    _rest_on,
)
from pegboard.world.state import fits, is_misaligned

STRESS_CLASSES: tuple[str, ...] = (
    "multi_blocker",
    "deep_chain",
    "gear_chain",
    "held_role",
    "identical",
    "big_mix",
    "paraphrase",
)
"""The scene classes, in suite order; a scene's id is ``stress_<class>_<nn>``."""

CROSS_VARIANTS = frozenset({Variant.CROSS_STACKING, Variant.GEAR_CHAIN, Variant.CROSS_HOLDING})
"""Tags that make a scene dependent (one goal pair interferes with another)."""

BASE_VARIANT_RATE = 0.3
"""Probability that a plain filler pair gets a non-standard pose or (hexagon/square) a rotated hole."""

MULTI_REST_OFFSET = (0.28, 0.42)
"""Where several parts resting on one part sit: this fraction of the support's footprint from its centre, at
evenly spread angles, so they overlap the support (perception sees them on it) but not each other."""

PEG_SHAPES = (Shape.CIRCLE, Shape.HEXAGON, Shape.SQUARE)


@dataclass(frozen=True)
class Paraphrase:
    """One user-style wording of an instruction and what it means.

    ``pair_type`` is None for "assemble everything"; ``extreme`` is ``"smallest"``/``"largest"`` for an attribute
    instruction (which then names exactly one pair of that type) and None otherwise. ``counts`` are how many pairs
    of the type a category scene may have so that the wording's number (singular "the gear", plural "the pegs")
    stays true.
    """

    text: str
    mode: TaskMode
    pair_type: PairType | None = None
    extreme: str | None = None
    counts: tuple[int, ...] = (1, 2, 3)


PARAPHRASES: tuple[Paraphrase, ...] = (
    # "Everything", without the generator's three fixed phrases.
    Paraphrase("put every part where it belongs", TaskMode.MACRO),
    Paraphrase("go ahead and assemble all of it, every pair on the table", TaskMode.MACRO),
    # Every pair of one type, with shape and gear synonyms and the quantifiers "every", "all", "each", "its".
    Paraphrase("put all the round pegs into their holes", TaskMode.CATEGORY, PairType.CIRCLE_PEG_IN_HOLE,
               counts=(2, 3)),
    Paraphrase("every six-sided peg goes in its matching hole", TaskMode.CATEGORY, PairType.HEXAGON_PEG_IN_HOLE),
    Paraphrase("fit the box-shaped pegs into the square holes", TaskMode.CATEGORY, PairType.SQUARE_PEG_IN_HOLE,
               counts=(2, 3)),
    Paraphrase("slide every cog onto its axle", TaskMode.CATEGORY, PairType.GEAR_ON_SHAFT),
    Paraphrase("put the gear onto the shaft", TaskMode.CATEGORY, PairType.GEAR_ON_SHAFT, counts=(1,)),
    Paraphrase("stack each small cog on top of its hub gear", TaskMode.CATEGORY, PairType.GEAR_ON_GEAR,
               counts=(1, 2)),
    # One pair picked out by size.
    Paraphrase("only the tiny round peg, into its hole", TaskMode.ATTRIBUTE, PairType.CIRCLE_PEG_IN_HOLE, "smallest"),
    Paraphrase("insert the biggest hex peg", TaskMode.ATTRIBUTE, PairType.HEXAGON_PEG_IN_HOLE, "largest"),
    Paraphrase("of the square pegs, just the large one goes in", TaskMode.ATTRIBUTE, PairType.SQUARE_PEG_IN_HOLE,
               "largest"),
    Paraphrase("the biggest wheel goes on its axle, nothing else", TaskMode.ATTRIBUTE, PairType.GEAR_ON_SHAFT,
               "largest"),
)
"""The paraphrase class's instructions: each one is used by exactly one scene, with the pairs it means."""


# --- building blocks ---------------------------------------------------------------------------------------------


def _male_size(b: _Builder, pair: Pair) -> float:
    return b.get(pair.male).nominal_mm


def _new_pair(
    b: _Builder, ptype: PairType, size: SizeClass, *, plain: bool = False, rate: float = BASE_VARIANT_RATE
) -> Pair:
    """Add one pair standing free; unless ``plain``, it may get a non-standard pose or a rotated hole."""
    rotatable = ptype in (PairType.HEXAGON_PEG_IN_HOLE, PairType.SQUARE_PEG_IN_HOLE)
    roll = b.rng.random()
    nonstandard = not plain and roll < rate / 2
    misaligned = not plain and rotatable and rate / 2 <= roll < rate
    return _add_pair(b, ptype, size, nonstandard=nonstandard, misaligned=misaligned)


def _pair_catalogue_ids(ptype: PairType, size: SizeClass) -> set[str]:
    """Catalogue ids of the parts that :func:`_add_pair` makes for this type and size (a gear-on-gear pair also
    makes the shaft its hub gear is mounted on)."""
    if ptype in PAIR_SHAPE:
        return {f"peg_{PAIR_SHAPE[ptype].value}_{size.value}", f"hole_{PAIR_SHAPE[ptype].value}_{size.value}"}
    if ptype is PairType.GEAR_ON_SHAFT:
        return {f"gear_spur_{size.value}", f"shaft_{size.value}"}
    hub = size if size in HUB_STUB_SIZE else SizeClass.M
    return {f"gear_spur_{HUB_STUB_SIZE[hub].value}", f"gear_hub_{hub.value}", f"shaft_{hub.value}"}


def _pair_males(b: _Builder) -> set[str]:
    """Catalogue ids of every pair's male so far."""
    return {b.get(p.male).catalogue_id for p in b.pairs}


def _fillers(b: _Builder, n: int, types: Sequence[PairType] = ALL_PAIR_TYPES) -> list[Pair]:
    """``n`` ordinary pairs of random types and sizes, avoiding parts identical to parts already in the scene
    where the catalogue allows: interchangeable parts are the identical class's property, and elsewhere they would
    only blur which property a failure belongs to."""
    out: list[Pair] = []
    for _ in range(n):
        present = {p.catalogue_id for p in b.parts}
        combos = [(t, s) for t in types for s in SizeClass]
        fresh = [(t, s) for t, s in combos if not _pair_catalogue_ids(t, s) & present]
        ptype, size = b.rng.choice(fresh or combos)
        out.append(_new_pair(b, ptype, size))
    return out


def _spare(b: _Builder, *, small: bool) -> Part:
    """A part of no pair (a blocker or a held part), never identical to a pair's male (see :func:`_fillers`): a
    small peg, or when not ``small`` half the time a spur gear."""
    males = _pair_males(b)
    pegs = [f"peg_{shape.value}_{SizeClass.S.value}" for shape in PEG_SHAPES]
    gears = [f"gear_spur_{size.value}" for size in SizeClass]
    groups = [pegs] if small else ([pegs, gears] if b.rng.random() < 0.5 else [gears, pegs])
    for group in groups:
        options = [c for c in group if c not in males]
        if options:
            cat = CATALOGUE[b.rng.choice(options)]
            return b.add(cat, "peg" if cat.kind is PartKind.PEG else "gear")
    raise GenerationError(f"{b.scene_id}: every spare part would be identical to a pair's male")


def _spare_gear(b: _Builder) -> Part:
    """A spur gear of no pair, not identical to a pair's male (a flat middle link of a stacking chain)."""
    options = [c for c in (f"gear_spur_{size.value}" for size in SizeClass) if c not in _pair_males(b)]
    if not options:
        raise GenerationError(f"{b.scene_id}: every spur gear would be identical to a pair's male")
    return b.add(CATALOGUE[b.rng.choice(options)], "gear")


def _small_peg(b: _Builder) -> Part:
    """A small distractor peg (fits beside another on a support), not identical to a pair's male."""
    return _spare(b, small=True)


def _is_free(b: _Builder, part_id: str) -> bool:
    """On the table (or nothing), holding nothing up: free to be moved onto something."""
    part = b.get(part_id)
    return (
        part.rests_on is None
        and not part.in_gripper
        and part.mounted_on is None
        and not any(p.rests_on == part_id or p.mounted_on == part_id for p in b.parts)
    )


def _free_males(b: _Builder, pairs: Sequence[Pair], kinds: Sequence[PartKind], exclude: Sequence[Pair] = ()
                ) -> list[Pair]:
    """Pairs whose male is free, of one of ``kinds``, and not a hub gear that carries another pair's male."""
    females = {p.female for p in b.pairs}
    return [
        p
        for p in pairs
        if p not in exclude and _is_free(b, p.male) and b.get(p.male).kind in kinds and p.male not in females
    ]


def _unplace(b: _Builder, part: Part) -> None:
    """Give back a part's table spot (it now rests on something or is held)."""
    b.footprints = [f for f in b.footprints if (round(f[0], 4), round(f[1], 4)) != (part.pose.x_m, part.pose.y_m)]


def _rest_many(b: _Builder, uppers: Sequence[Part], lower: Part) -> None:
    """Rest every part of ``uppers`` on ``lower`` at once, spread evenly around its top so they overlap ``lower``
    but not each other (all occluding: partly on it)."""
    low_cat = CATALOGUE[lower.catalogue_id]
    radius = low_cat.footprint_mm / 1000.0 * b.rng.uniform(*MULTI_REST_OFFSET)
    start = b.rng.uniform(0.0, 2 * math.pi)
    k = len(uppers)
    if k >= 2:
        chord = 2 * radius * math.sin(math.pi / k)
        widest = sorted(CATALOGUE[u.catalogue_id].footprint_mm / 1000.0 for u in uppers)[-2:]
        if chord < sum(widest) / 2:
            raise GenerationError(f"{b.scene_id}: {k} parts do not fit side by side on {lower.id}")
    for i, upper in enumerate(uppers):
        angle = start + 2 * math.pi * i / k
        pose = Pose(
            x_m=round(lower.pose.x_m + radius * math.cos(angle), 4),
            y_m=round(lower.pose.y_m + radius * math.sin(angle), 4),
            z_m=round(lower.pose.z_m + low_cat.height_mm / 1000.0, 4),
            yaw_deg=upper.pose.yaw_deg,
        )
        _unplace(b, upper)
        b.replace(upper, pose=pose, rests_on=lower.id, rest_relation=RestRelation.OCCLUDING)


def _rest(b: _Builder, upper: Part, lower: Part) -> None:
    """Rest ``upper`` on ``lower``: as the generator does, except that on a shaft it always leans off-centre (a
    gear centred on a shaft's tip would slide down onto it: that is mounting, not resting)."""
    if lower.kind is PartKind.SHAFT:
        _rest_many(b, [upper], lower)
    else:
        _rest_on(b, upper, lower)


def _chain(b: _Builder, base: Part, links: Sequence[Part]) -> None:
    """Stack ``links`` bottom-up on ``base``: links[0] rests on base, links[1] on links[0], ..."""
    lower = base.id
    for link in links:
        _rest(b, b.get(link.id), b.get(lower))
        lower = link.id


def _hub_chain_sizes() -> tuple[list[SizeClass], SizeClass]:
    """Hub gear sizes of the deepest chain the catalogue allows (each hub's stub takes the next hub's bore), and
    the spur gear size that tops it."""
    best: list[SizeClass] = []
    for start in HUB_STUB_SIZE:
        hubs = [start]
        while HUB_STUB_SIZE.get(hubs[-1]) in HUB_STUB_SIZE:
            hubs.append(HUB_STUB_SIZE[hubs[-1]])
        if len(hubs) > len(best):
            best = hubs
    return best, HUB_STUB_SIZE[best[-1]]


@dataclass(frozen=True)
class GearChain:
    """The pairs of one gear chain, bottom-up: ``mount`` puts the first hub gear on its shaft (None when that hub
    starts mounted), ``stack`` are the gear-on-gear pairs above it."""

    shaft: str
    mount: Pair | None
    stack: tuple[Pair, ...]


def _gear_chain(b: _Builder, *, levels: int = 3, premounted: bool = False) -> GearChain:
    """A gear chain ``levels`` deep: shaft <- hub gear <- (hub gear <-) spur gear, every level checked with
    :func:`fits`. ``premounted`` starts the first hub gear on its shaft (no pair for that level)."""
    hubs, spur = _hub_chain_sizes()
    if levels - 1 > len(hubs):
        raise GenerationError(f"{b.scene_id}: the catalogue's hub stubs allow at most {len(hubs) + 1} levels")
    hubs = hubs[len(hubs) - (levels - 1):]
    shaft = b.add(CATALOGUE[f"shaft_{hubs[0].value}"], "shaft")
    gears: list[Part] = []
    for k, size in enumerate(hubs):
        if k == 0 and premounted:
            pose = shaft.pose.model_copy(update={"z_m": SHAFT_COLLAR_MM / 1000.0})
            gears.append(b.add(CATALOGUE[f"gear_hub_{size.value}"], "gear", pose=pose, mounted_on=shaft.id))
        else:
            gears.append(b.add(CATALOGUE[f"gear_hub_{size.value}"], "gear", yaw=b.rng.uniform(-180, 180)))
    gears.append(b.add(CATALOGUE[f"gear_spur_{spur.value}"], "gear", yaw=b.rng.uniform(-180, 180)))
    mount: Pair | None = None
    if not premounted:
        mount = Pair(id=f"p{len(b.pairs) + 1}", type=PairType.GEAR_ON_SHAFT, male=gears[0].id, female=shaft.id)
        b.pairs.append(mount)
    stack: list[Pair] = []
    for lower, upper in zip(gears, gears[1:], strict=False):
        stack.append(Pair(id=f"p{len(b.pairs) + 1}", type=PairType.GEAR_ON_GEAR, male=upper.id, female=lower.id))
        b.pairs.append(stack[-1])
    for pair in ([mount] if mount else []) + stack:
        if not fits(b.get(pair.male), b.get(pair.female)):
            raise GenerationError(f"{b.scene_id}: catalogue sizes break the gear chain at {pair.id}")
    return GearChain(shaft=shaft.id, mount=mount, stack=tuple(stack))


def _twin_pairs(b: _Builder, k: int, types: Sequence[PairType] = ALL_PAIR_TYPES) -> list[Pair]:
    """``k`` geometrically identical pairs (same catalogue male and female, so interchangeable)."""
    ptype = b.rng.choice([t for t in types if t is not PairType.GEAR_ON_GEAR])
    size = b.rng.choice(list(SizeClass))
    return [_new_pair(b, ptype, size) for _ in range(k)]


def _macro(b: _Builder) -> Task:
    return Task(instruction=b.rng.choice(MACRO_INSTRUCTIONS), mode=TaskMode.MACRO,
                selected_pairs=[p.id for p in b.pairs])


def _category(b: _Builder, ptype: PairType, text: str | None = None) -> Task:
    chosen = [p.id for p in b.pairs if p.type is ptype]
    return Task(instruction=text or PAIR_PHRASE[ptype], mode=TaskMode.CATEGORY, selected_pairs=chosen)


def _attribute(b: _Builder, ptype: PairType, extreme: str, text: str | None = None) -> Task:
    """The one pair of ``ptype`` with the smallest or largest male (sizes of that type must be distinct)."""
    same = [p for p in b.pairs if p.type is ptype]
    sizes = [_male_size(b, p) for p in same]
    if len(set(sizes)) != len(sizes) or len(same) < 2:
        raise GenerationError(f"{b.scene_id}: an attribute task needs 2+ pairs of {ptype.value} in distinct sizes")
    pick = min if extreme == "smallest" else max
    chosen = pick(same, key=lambda p: _male_size(b, p))
    return Task(instruction=text or f"{extreme} {PAIR_PHRASE[ptype]}", mode=TaskMode.ATTRIBUTE,
                selected_pairs=[chosen.id])


# --- structural tags --------------------------------------------------------------------------------------------


def _below(by_id: dict[str, Part], part_id: str) -> list[str]:
    """The parts under ``part_id`` in its support chain, nearest first."""
    out: list[str] = []
    cur = by_id[part_id].rests_on
    while cur is not None:
        out.append(cur)
        cur = by_id[cur].rests_on
    return out


def needed_pairs(scene: Scene) -> list[Pair]:
    """The selected pairs plus every pair they need first: a pair whose male is a selected pair's female that is
    not mounted yet (a hub gear to be mounted before a gear goes onto it), recursively."""
    males = {p.male: p for p in scene.pairs}
    out = list(scene.goal_pairs)
    queue = list(out)
    while queue:
        pair = queue.pop()
        pre = males.get(pair.female)
        if pre is not None and scene.part(pre.male).mounted_on is None and pre not in out:
            out.append(pre)
            queue.append(pre)
    return out


def stacking_depth(scene: Scene) -> int:
    """Parts in the longest support chain (a part on a part on a part is 3; nothing stacked is 1)."""
    by_id = {p.id: p for p in scene.parts}
    return max(1 + len(_below(by_id, p.id)) for p in scene.parts)


def gear_chain_depth(scene: Scene) -> int:
    """Levels in the longest chain of gears each going onto the next (via a pair or already mounted) down to a
    shaft: shaft <- hub gear <- spur gear is 2."""
    onto: dict[str, str] = {p.male: p.female for p in scene.pairs}
    onto.update({p.id: p.mounted_on for p in scene.parts if p.mounted_on})
    best = 0
    for start in onto:
        depth, cur, seen = 0, start, set()
        while cur in onto and cur not in seen:
            seen.add(cur)
            cur = onto[cur]
            depth += 1
        if scene.part(cur).kind is PartKind.SHAFT:
            best = max(best, depth)
    return best


def structural_variants(scene: Scene) -> list[Variant]:
    """The variant tags a scene's structure implies (sorted in :class:`Variant` order).

    Per pair: stacking (something rests on a pair's part), misaligned holes, non-standard poses, non-circular pegs.
    Cross-pair: a pair's part rests, directly or through a chain, on another pair's part; a pair's female is another
    pair's male that is not mounted yet; the gripper holds the male of a needed pair while other needed pairs need
    it free. Stress properties: two or more parts on one part, chains three deep, interchangeable parts, and
    prerequisite pairs the task does not select.
    """
    by_id = {p.id: p for p in scene.parts}
    owner = {pid: pair.id for pair in scene.pairs for pid in (pair.male, pair.female)}
    needed = needed_pairs(scene)
    tags: set[Variant] = set()
    pair_parts = set(owner)
    if any(p.rests_on in pair_parts for p in scene.parts):
        tags.add(Variant.STACKING)
    for pair in scene.pairs:
        male, female = by_id[pair.male], by_id[pair.female]
        if is_misaligned(female):
            tags.add(Variant.MISALIGNED)
        if not male.in_gripper and male.pose.yaw_deg != 0.0 and male.shape is not Shape.HUB_GEAR:
            tags.add(Variant.NONSTANDARD_POSE)
        if male.kind is PartKind.PEG and male.shape is not Shape.CIRCLE:
            tags.add(Variant.NON_CIRCULAR)
    for part in scene.parts:
        if part.id in owner and any(owner.get(q, owner[part.id]) != owner[part.id] for q in _below(by_id, part.id)):
            tags.add(Variant.CROSS_STACKING)
    males = {p.male for p in scene.pairs}
    if any(p.female in males and by_id[p.female].mounted_on is None for p in scene.pairs):
        tags.add(Variant.GEAR_CHAIN)
    held = scene.held_part
    if held is not None:
        if held in {p.male for p in needed} and len(needed) >= 2:
            tags.add(Variant.CROSS_HOLDING)
        else:
            tags.add(Variant.GRIPPER_HOLDING)
    supports = [p.rests_on for p in scene.parts if p.rests_on]
    if any(supports.count(s) >= 2 for s in supports):
        tags.add(Variant.MULTI_BLOCKER)
    if stacking_depth(scene) >= 3:
        tags.add(Variant.DEEP_STACKING)
    male_cats = [by_id[p.male].catalogue_id for p in scene.pairs]
    female_cats = [by_id[p.female].catalogue_id for p in scene.pairs]
    spare = {p.catalogue_id for p in scene.parts if p.id not in owner and p.kind is not PartKind.GRIPPER}
    if len(set(male_cats)) < len(male_cats) or len(set(female_cats)) < len(female_cats) or set(male_cats) & spare:
        tags.add(Variant.IDENTICAL_PARTS)
    if len(needed) > len(scene.goal_pairs):
        tags.add(Variant.PREREQUISITE_PAIR)
    if not tags:
        tags.add(Variant.BASELINE)
    return sorted(tags, key=list(Variant).index)


def _finish(b: _Builder, seed: int, task: Task) -> Scene:
    """The scene with its structural tags; dependent exactly when a cross-pair tag applies."""
    draft = Scene(id=b.scene_id, seed=seed, parts=[*b.parts, _gripper()], pairs=b.pairs, task=task)
    variants = structural_variants(draft)
    dependency = Dependency.DEPENDENT if CROSS_VARIANTS & set(variants) else Dependency.INDEPENDENT
    return draft.model_copy(update={"variants": variants, "dependency": dependency})


# --- the scene classes ------------------------------------------------------------------------------------------
# Each builder takes the builder, the scene's index within its class and returns the task; the index cycles the
# class's cases so every case appears, and the builder's random stream varies everything else.


def _multi_blocker(b: _Builder, k: int) -> Task:
    """Two or three parts on one part: a hole fixture, a gear male or a shaft; sometimes a goal male among them."""
    support_kind = ("hole", "gear", "shaft")[k % 3]
    with_goal_male = k % 2 == 1
    n = b.rng.choice((4, 5, 6, 7, 8))
    target_type = {
        "hole": b.rng.choice((PairType.CIRCLE_PEG_IN_HOLE, PairType.HEXAGON_PEG_IN_HOLE, PairType.SQUARE_PEG_IN_HOLE)),
        "gear": PairType.GEAR_ON_SHAFT,
        "shaft": PairType.GEAR_ON_SHAFT,
    }[support_kind]
    size = SizeClass.L if support_kind != "shaft" else b.rng.choice(list(SizeClass))
    target = _new_pair(b, target_type, size)
    # A second peg pair of small size whose male can join the blockers.
    helper = _new_pair(b, b.rng.choice((PairType.CIRCLE_PEG_IN_HOLE, PairType.HEXAGON_PEG_IN_HOLE)), SizeClass.S)
    _fillers(b, n - 2)
    support = b.get(target.male if support_kind == "gear" else target.female)
    count = 2 if support_kind == "shaft" or b.rng.random() < 0.5 else 3
    uppers = [_small_peg(b) for _ in range(count - int(with_goal_male))]
    if with_goal_male:
        uppers.insert(b.rng.randrange(len(uppers) + 1), b.get(helper.male))
    _rest_many(b, uppers, support)
    if k % 3 == 2 and len(b.pairs) > 2:
        # One more support with two blockers elsewhere in the scene.
        others = [p for p in b.pairs if p not in (target, helper) and p.type in PAIR_SHAPE and _is_free(b, p.female)]
        if others:
            _rest_many(b, [_small_peg(b), _small_peg(b)], b.get(b.rng.choice(others).female))
    return _macro(b)


def _deep_chain(b: _Builder, k: int) -> Task:
    """A part on a part (on a part) on a goal part; middle links are other pairs' males or distractors."""
    depth = (3, 4)[k % 2]
    base_kind = ("hole", "gear", "hole", "shaft", "hole", "gear")[k % 6]
    n = b.rng.choice((4, 5, 6, 7, 8))
    base_type = {
        "hole": b.rng.choice((PairType.CIRCLE_PEG_IN_HOLE, PairType.SQUARE_PEG_IN_HOLE, PairType.HEXAGON_PEG_IN_HOLE)),
        "gear": PairType.GEAR_ON_SHAFT,
        "shaft": PairType.GEAR_ON_SHAFT,
    }[base_kind]
    base_pair = _new_pair(b, base_type, SizeClass.L)
    # Gear males make flat middle links, small peg males good tops.
    _new_pair(b, PairType.GEAR_ON_SHAFT, b.rng.choice((SizeClass.S, SizeClass.M)))
    _new_pair(b, b.rng.choice((PairType.CIRCLE_PEG_IN_HOLE, PairType.SQUARE_PEG_IN_HOLE)), SizeClass.S)
    _fillers(b, n - 3)
    base = b.get(base_pair.male if base_kind == "gear" else base_pair.female)
    gear_males = _free_males(b, b.pairs, (PartKind.GEAR,), exclude=(base_pair,))
    peg_males = [p for p in _free_males(b, b.pairs, (PartKind.PEG,), exclude=(base_pair,))
                 if b.get(p.male).size is SizeClass.S]
    links: list[Part] = []
    for _ in range(depth - 2):
        # A middle link: another pair's gear male or a spur gear distractor (a middle link holds a part up).
        if gear_males and b.rng.random() < 0.6:
            links.append(b.get(gear_males.pop(b.rng.randrange(len(gear_males))).male))
        else:
            links.append(_spare_gear(b))
    if peg_males and b.rng.random() < 0.6:
        links.append(b.get(peg_males.pop(b.rng.randrange(len(peg_males))).male))
    else:
        links.append(_small_peg(b))
    _chain(b, base, links)
    if k % 3 == 1:
        # A second, shorter chain (depth 3) somewhere else.
        holes = [p for p in b.pairs if p.type in PAIR_SHAPE and _is_free(b, p.female) and p is not base_pair]
        if holes:
            lower = b.get(b.rng.choice(holes).female)
            _chain(b, lower, [_spare_gear(b), _small_peg(b)])
    return _macro(b)


def _gear_chain_scene(b: _Builder, k: int) -> Task:
    """Gear chains three levels deep, some with the shaft occluded, some asking only for the gear-on-gear pairs
    while the first hub gear is not yet mounted (its mounting is a prerequisite the task does not name)."""
    case = k % 6
    premounted = case == 2
    chain = _gear_chain(b, levels=3, premounted=premounted)
    _fillers(b, b.rng.choice((1, 2, 3, 4)),
             types=(PairType.CIRCLE_PEG_IN_HOLE, PairType.HEXAGON_PEG_IN_HOLE, PairType.SQUARE_PEG_IN_HOLE,
                    PairType.GEAR_ON_SHAFT))
    if case in (0, 3, 5):
        # The shaft is occluded: a part rests on it.
        _rest(b, _spare(b, small=True), b.get(chain.shaft))
    if case == 5:
        # ...and the middle hub gear, still loose, carries a peg too.
        _rest(b, _small_peg(b), b.get(chain.stack[0].male))
    if case == 2:
        # With the first hub mounted, occlude another pair's shaft instead.
        shafts = [p for p in b.pairs if p.type is PairType.GEAR_ON_SHAFT and _is_free(b, p.female)]
        if shafts:
            _rest(b, _small_peg(b), b.get(b.rng.choice(shafts).female))
    if case in (1, 3):
        return _category(b, PairType.GEAR_ON_GEAR)
    if case == 4:
        return _attribute(b, PairType.GEAR_ON_GEAR, "smallest")
    return _macro(b)


HELD_ROLES: tuple[str, ...] = (
    "goal_male",
    "goal_male_blocked_female",
    "goal_male_misaligned_female",
    "goal_male_loose_hub",
    "other_male",
    "distractor",
    "hub_gear",
    "twin",
)
"""What the part in the gripper is, one held_role scene each: the male of a selected pair (free to insert, its
female blocked, its hole rotated, its hub gear not yet mounted), the male of a pair the task does not select, a
part of no pair, a hub gear that must be mounted before another gear goes onto it, and a spare part identical to
a selected pair's male. (A held part rests on nothing, so it can never be a blocker elsewhere.)"""


def _held_role(b: _Builder, k: int) -> Task:
    """The gripper starts holding a part of the role ``HELD_ROLES[k]``."""
    role = HELD_ROLES[k % len(HELD_ROLES)]
    n = b.rng.choice((3, 4, 5, 6))
    peg_types = (PairType.CIRCLE_PEG_IN_HOLE, PairType.HEXAGON_PEG_IN_HOLE, PairType.SQUARE_PEG_IN_HOLE)
    if role in ("goal_male_loose_hub", "hub_gear"):
        chain = _gear_chain(b, levels=2 if role == "goal_male_loose_hub" else 3)
        _fillers(b, max(1, n - len(b.pairs)))
        held = chain.stack[-1].male if role == "goal_male_loose_hub" else chain.stack[0].female
        if role == "hub_gear":
            _rest(b, _small_peg(b), b.get(chain.shaft))
        _hold(b, b.get(held))
        return _macro(b)
    if role == "goal_male_misaligned_female":
        first = _add_pair(b, b.rng.choice(peg_types[1:]), b.rng.choice(list(SizeClass)), nonstandard=False,
                          misaligned=True)
    else:
        first = _new_pair(b, b.rng.choice(peg_types), b.rng.choice(list(SizeClass)))
    if role == "other_male":
        # A category task of another type: the held male's pair is not selected.
        other_type = b.rng.choice([t for t in peg_types if t is not first.type])
        _new_pair(b, other_type, SizeClass.M)
        _new_pair(b, other_type, SizeClass.L)
        _fillers(b, max(0, n - 3), types=[t for t in ALL_PAIR_TYPES if t is not other_type])
        _hold(b, b.get(first.male))
        return _category(b, other_type)
    _fillers(b, n - 1)
    if role == "goal_male_blocked_female":
        _rest(b, _spare(b, small=False), b.get(first.female))
    if role in ("goal_male", "goal_male_blocked_female", "goal_male_misaligned_female"):
        _hold(b, b.get(first.male))
    elif role == "distractor":
        # Holding a distractor while a cross-stacked pair needs the gripper.
        uppers = _free_males(b, b.pairs[1:], (PartKind.PEG, PartKind.GEAR))
        lowers = [p for p in b.pairs if p.type in PAIR_SHAPE and _is_free(b, p.female)]
        if uppers:
            upper = b.rng.choice(uppers)
            lower_choices = [p for p in lowers if p is not upper]
            if lower_choices:
                _rest(b, b.get(upper.male), b.get(b.rng.choice(lower_choices).female))
        _hold(b, _spare(b, small=False))
    else:  # twin: a spare copy of the first pair's male
        _hold(b, b.add(CATALOGUE[b.get(first.male).catalogue_id], "peg"))
    return _macro(b)


def _identical(b: _Builder, k: int) -> Task:
    """Two or more geometrically identical pairs; some with only one of the identical males requested."""
    case = k % 6
    peg_types = (PairType.CIRCLE_PEG_IN_HOLE, PairType.HEXAGON_PEG_IN_HOLE, PairType.SQUARE_PEG_IN_HOLE)
    if case == 0:
        _twin_pairs(b, 2)
        _fillers(b, b.rng.choice((2, 3, 4)))
        return _macro(b)
    if case == 1:
        # Three identical gear-on-shaft pairs; one twin's male is blocked, so the others can stand in for it.
        twins = _twin_pairs(b, 3, types=(PairType.GEAR_ON_SHAFT,))
        _fillers(b, b.rng.choice((1, 2, 3)))
        _rest(b, _small_peg(b), b.get(twins[0].male))
        return _macro(b)
    if case == 2:
        # The same spur gear is the male of a gear-on-shaft and of a gear-on-gear pair; only the latter is asked.
        _, spur = _hub_chain_sizes()
        hub = next(h for h in HUB_STUB_SIZE if HUB_STUB_SIZE[h] is spur)
        _new_pair(b, PairType.GEAR_ON_SHAFT, spur)
        _new_pair(b, PairType.GEAR_ON_GEAR, hub)
        _fillers(b, b.rng.choice((2, 3)), types=peg_types)
        return _category(b, PairType.GEAR_ON_GEAR)
    if case == 3:
        # A spare copy of a goal male rests on that goal's own hole.
        twins = _twin_pairs(b, 2, types=peg_types)
        _fillers(b, b.rng.choice((2, 3, 4)))
        spare = b.add(CATALOGUE[b.get(twins[0].male).catalogue_id], "peg")
        _rest(b, spare, b.get(twins[1].female))
        return _macro(b)
    if case == 4:
        # Two identical small pairs and a large one of the same type: "largest" selects only the large one.
        ptype = b.rng.choice(peg_types)
        _new_pair(b, ptype, SizeClass.S)
        _new_pair(b, ptype, SizeClass.S)
        _new_pair(b, ptype, SizeClass.L)
        _fillers(b, b.rng.choice((1, 2, 3)), types=[t for t in ALL_PAIR_TYPES if t is not ptype])
        same = [p for p in b.pairs if p.type is ptype]
        large = max(same, key=lambda p: _male_size(b, p))
        return Task(instruction=f"largest {PAIR_PHRASE[ptype]}", mode=TaskMode.ATTRIBUTE, selected_pairs=[large.id])
    # Two identical pairs and one of another size, all of one type: a category task selects all three; a twin's
    # hole is stacked.
    ptype = b.rng.choice(peg_types)
    twins = [_new_pair(b, ptype, SizeClass.M), _new_pair(b, ptype, SizeClass.M)]
    _new_pair(b, ptype, b.rng.choice((SizeClass.S, SizeClass.L)))
    _fillers(b, b.rng.choice((1, 2, 3)), types=[t for t in ALL_PAIR_TYPES if t is not ptype])
    _rest(b, _spare(b, small=False), b.get(twins[1].female))
    return _category(b, ptype)


def _big_mix(b: _Builder, k: int) -> Task:
    """9-12 pairs: a three-level gear chain with its shaft occluded, two blockers on one part (a goal male among
    them), a three-deep chain, identical pairs, and a part in the gripper."""
    n = (9, 10, 11, 12)[k % 4]
    chain = _gear_chain(b, levels=3)
    twins = _twin_pairs(b, 2, types=(PairType.CIRCLE_PEG_IN_HOLE, PairType.SQUARE_PEG_IN_HOLE,
                                     PairType.HEXAGON_PEG_IN_HOLE))
    helper = _new_pair(b, PairType.CIRCLE_PEG_IN_HOLE, SizeClass.S)
    gear_pair = _new_pair(b, PairType.GEAR_ON_SHAFT, b.rng.choice((SizeClass.S, SizeClass.M)))
    _fillers(b, n - len(b.pairs))
    _rest(b, _small_peg(b), b.get(chain.shaft))
    # Two blockers on a twin's hole, one of them another pair's goal male.
    _rest_many(b, [b.get(helper.male), _small_peg(b)], b.get(twins[0].female))
    # A chain three deep: a gear male on a hole, a small peg on that gear.
    holes = [p for p in b.pairs if p.type in PAIR_SHAPE and _is_free(b, p.female) and p not in twins + [helper]]
    if not holes:
        raise GenerationError(f"{b.scene_id}: no free hole for the deep chain")
    _chain(b, b.get(b.rng.choice(holes).female), [b.get(gear_pair.male), _small_peg(b)])
    held_case = k % 4
    if held_case == 0:
        _hold(b, _spare(b, small=False))
    elif held_case == 1:
        _hold(b, b.get(chain.mount.male if chain.mount else chain.stack[0].male))
    elif held_case == 2:
        free = _free_males(b, b.pairs, (PartKind.PEG,))
        if free:
            _hold(b, b.get(b.rng.choice(free).male))
    if held_case == 3:
        return _category(b, PairType.GEAR_ON_GEAR)
    return _macro(b)


def _stack_some(b: _Builder) -> None:
    """Half the time, a distractor on one pair's hole (the paraphrase scenes are not only about wording)."""
    holes = [p for p in b.pairs if p.type in PAIR_SHAPE]
    if holes and b.rng.random() < 0.5:
        _rest(b, _spare(b, small=True), b.get(b.rng.choice(holes).female))


def _paraphrase(b: _Builder, k: int) -> Task:
    """A scene whose instruction is :data:`PARAPHRASES` ``[k]``, with the pairs it means."""
    para = PARAPHRASES[k % len(PARAPHRASES)]
    n = b.rng.choice((4, 5, 6, 7))
    if para.mode is TaskMode.MACRO:
        _fillers(b, n)
        _stack_some(b)
        return Task(instruction=para.text, mode=para.mode, selected_pairs=[p.id for p in b.pairs])
    assert para.pair_type is not None
    ptype = para.pair_type
    # Gear wordings ("cog", "wheel", "axle") stay unambiguous only without the other gear pair type in the scene.
    gears = (PairType.GEAR_ON_SHAFT, PairType.GEAR_ON_GEAR)
    others = [t for t in ALL_PAIR_TYPES if t is not ptype and not (ptype in gears and t in gears)]
    if para.mode is TaskMode.CATEGORY:
        count = b.rng.choice(para.counts)
        for size in b.rng.sample(list(SizeClass), count):
            _new_pair(b, ptype, size)
        _fillers(b, max(1, n - count), types=others)
        _stack_some(b)
        return _category(b, ptype, para.text)
    # Attribute: two or three pairs of the type in distinct sizes that include the named extreme.
    extreme_size = SizeClass.S if para.extreme == "smallest" else SizeClass.L
    rest = [s for s in SizeClass if s is not extreme_size]
    sizes = [extreme_size, *b.rng.sample(rest, b.rng.choice((1, 2)))]
    b.rng.shuffle(sizes)
    for size in sizes:
        _new_pair(b, ptype, size)
    _fillers(b, max(1, n - len(sizes)), types=others)
    assert para.extreme is not None
    return _attribute(b, ptype, para.extreme, para.text)


CLASS_BUILDERS: dict[str, tuple[int, Callable[[_Builder, int], Task]]] = {
    "multi_blocker": (5, _multi_blocker),
    "deep_chain": (5, _deep_chain),
    "gear_chain": (6, _gear_chain_scene),
    "held_role": (len(HELD_ROLES), _held_role),
    "identical": (6, _identical),
    "big_mix": (4, _big_mix),
    "paraphrase": (len(PARAPHRASES), _paraphrase),
}
"""Class name -> (number of scenes, builder)."""

MAX_ATTEMPTS = 100
"""A scene whose layout does not fit the workspace is redrawn from the next seed (the seed kept is the one used)."""


def stress_scene(cls: str, k: int, seed: int) -> Scene:
    """Scene ``k`` (0-based) of class ``cls``, drawn from ``seed`` (redrawn from ``seed + 1``, ... if it cannot be
    placed, at most :data:`MAX_ATTEMPTS` times); the same arguments always give the same scene."""
    _, build = CLASS_BUILDERS[cls]
    scene_id = f"stress_{cls}_{k + 1:02d}"
    last: GenerationError | None = None
    for attempt in range(MAX_ATTEMPTS):
        used = seed + attempt
        b = _Builder(rng=random.Random(used), scene_id=scene_id)
        try:
            task = build(b, k)
        except GenerationError as err:
            last = err
            continue
        return _finish(b, used, task)
    raise GenerationError(f"{scene_id}: no layout after {MAX_ATTEMPTS} attempts ({last})")


def stress_scenes(seed: int) -> list[Scene]:
    """Every scene of the stress suite, class by class (scene ``index`` draws from ``seed * 10000 + 100 * index``)."""
    scenes: list[Scene] = []
    index = 0
    for cls in STRESS_CLASSES:
        count, _ = CLASS_BUILDERS[cls]
        for k in range(count):
            scenes.append(stress_scene(cls, k, seed * 10000 + 100 * index))
            index += 1
    return scenes
