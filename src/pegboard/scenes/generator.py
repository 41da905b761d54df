"""Seeded procedural generator of multi-pair assembly scenes (paper Fig. 4 baseline and variants).

A scene is built pair by pair: each pair draws its type, size and a variant (standard, non-standard pose,
stacked/occluded by a distractor, in-plane rotated hole). Scene-level variants add a distractor in the gripper.
Dependent scenes add at least one cross-pair interference: a goal male resting on another pair's part, a gear
that must go onto a hub gear another pair mounts first, or the gripper holding another pair's male.

Everything random comes from one ``random.Random(seed)``, and poses are rounded to 0.1 mm / 0.1 degree, so the
same seed gives a byte-identical scene.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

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
from pegboard.scenes.catalogue import (
    CATALOGUE,
    HUB_STUB_SIZE,
    PAIR_PHRASE,
    PAIR_SHAPE,
    SHAFT_COLLAR_MM,
    CatalogueEntry,
)

WORKSPACE_R_MIN_M = 0.16
WORKSPACE_R_MAX_M = 0.42
"""Parts are placed in an annulus sector around the robot base (UR3 reach is 0.5 m)."""
WORKSPACE_HALF_ANGLE_DEG = 70.0
PLACEMENT_GAP_M = 0.012
"""Minimum free gap between the footprints of two parts standing on the table."""
HELD_POSE = Pose(x_m=0.30, y_m=0.0, z_m=0.25, yaw_deg=0.0)
"""Where a part in the gripper is at scene start: under the gripper at its observation pose."""
ROTATED_HOLE_YAW_DEG = (15.0, 40.0)
"""Range of |yaw offset| for in-plane rotated holes; always beyond the align tolerance."""
MAX_PLACEMENT_TRIES = 2000

ALL_PAIR_TYPES = tuple(PairType)
MACRO_INSTRUCTIONS = ("assemble everything", "assemble all pairs", "complete the assembly")


class GenerationError(RuntimeError):
    """The generator could not place a scene (too many parts for the workspace)."""


@dataclass
class _Builder:
    """Mutable scratch space for one scene; discarded after :meth:`scene`."""

    rng: random.Random
    scene_id: str
    parts: list[Part] = field(default_factory=list)
    pairs: list[Pair] = field(default_factory=list)
    variants: set[Variant] = field(default_factory=set)
    counters: dict[str, int] = field(default_factory=dict)
    footprints: list[tuple[float, float, float]] = field(default_factory=list)

    def new_id(self, prefix: str) -> str:
        self.counters[prefix] = self.counters.get(prefix, 0) + 1
        return f"{prefix}_{self.counters[prefix]}"

    def place(self, footprint_mm: float) -> tuple[float, float]:
        """A free table position for a part of this footprint (rejection sampling in the workspace)."""
        radius = footprint_mm / 2000.0
        for _ in range(MAX_PLACEMENT_TRIES):
            r = math.sqrt(self.rng.uniform(WORKSPACE_R_MIN_M**2, WORKSPACE_R_MAX_M**2))
            a = math.radians(self.rng.uniform(-WORKSPACE_HALF_ANGLE_DEG, WORKSPACE_HALF_ANGLE_DEG))
            x, y = r * math.cos(a), r * math.sin(a)
            if all(math.hypot(x - fx, y - fy) >= radius + fr + PLACEMENT_GAP_M for fx, fy, fr in self.footprints):
                self.footprints.append((x, y, radius))
                return round(x, 4), round(y, 4)
        raise GenerationError(f"{self.scene_id}: no free spot for a {footprint_mm} mm part")

    def add(
        self,
        cat: CatalogueEntry,
        prefix: str,
        *,
        yaw: float = 0.0,
        pose: Pose | None = None,
        mounted_on: str | None = None,
    ) -> Part:
        if pose is None:
            x, y = self.place(cat.footprint_mm)
            pose = Pose(x_m=x, y_m=y, z_m=0.0, yaw_deg=round(yaw, 1))
        part = Part(
            id=self.new_id(prefix),
            kind=cat.kind,
            shape=cat.shape,
            size=cat.size,
            catalogue_id=cat.id,
            nominal_mm=cat.nominal_mm,
            stub_mm=cat.stub_mm,
            pose=pose,
            mounted_on=mounted_on,
        )
        self.parts.append(part)
        return part

    def replace(self, part: Part, **update: object) -> Part:
        new = part.model_copy(update=update)
        self.parts[[p.id for p in self.parts].index(part.id)] = new
        return new

    def get(self, part_id: str) -> Part:
        return next(p for p in self.parts if p.id == part_id)


def _rand_yaw(rng: random.Random, shape: Shape, nonstandard: bool) -> float:
    if not nonstandard:
        return 0.0
    return rng.uniform(-180.0, 180.0)


def _add_pair(b: _Builder, ptype: PairType, size: SizeClass, *, nonstandard: bool, misaligned: bool) -> Pair:
    """Add the male and female parts of one pair, standing free on the table."""
    rng = b.rng
    if ptype in PAIR_SHAPE:
        shape = PAIR_SHAPE[ptype]
        peg = CATALOGUE[f"peg_{shape.value}_{size.value}"]
        hole = CATALOGUE[f"hole_{shape.value}_{size.value}"]
        hole_yaw = 0.0
        if misaligned and shape is not Shape.CIRCLE:
            hole_yaw = rng.choice((-1, 1)) * rng.uniform(*ROTATED_HOLE_YAW_DEG)
        male = b.add(peg, "peg", yaw=_rand_yaw(rng, shape, nonstandard))
        female = b.add(hole, "hole", yaw=hole_yaw)
    elif ptype is PairType.GEAR_ON_SHAFT:
        male = b.add(CATALOGUE[f"gear_spur_{size.value}"], "gear", yaw=_rand_yaw(rng, Shape.SPUR_GEAR, nonstandard))
        female = b.add(CATALOGUE[f"shaft_{size.value}"], "shaft")
    else:
        # Gear-on-gear: a hub gear already mounted on its shaft carries the stub the male gear goes onto.
        hub_size = size if size in HUB_STUB_SIZE else SizeClass.M
        shaft = b.add(CATALOGUE[f"shaft_{hub_size.value}"], "shaft")
        hub_pose = shaft.pose.model_copy(update={"z_m": SHAFT_COLLAR_MM / 1000.0})
        female = b.add(CATALOGUE[f"gear_hub_{hub_size.value}"], "gear", pose=hub_pose, mounted_on=shaft.id)
        male_size = HUB_STUB_SIZE[hub_size]
        male = b.add(
            CATALOGUE[f"gear_spur_{male_size.value}"], "gear", yaw=_rand_yaw(rng, Shape.SPUR_GEAR, nonstandard)
        )
    pair = Pair(id=f"p{len(b.pairs) + 1}", type=ptype, male=male.id, female=female.id)
    b.pairs.append(pair)
    return pair


def _rest_on(b: _Builder, upper: Part, lower: Part) -> Part:
    """Move ``upper`` onto ``lower`` (stacked on top, or occluding: offset over its edge)."""
    relation = b.rng.choice((RestRelation.STACKED, RestRelation.OCCLUDING))
    low_cat = CATALOGUE[lower.catalogue_id]
    offset = 0.0 if relation is RestRelation.STACKED else low_cat.footprint_mm / 2000.0 * 0.6
    angle = b.rng.uniform(0, 2 * math.pi)
    pose = Pose(
        x_m=round(lower.pose.x_m + offset * math.cos(angle), 4),
        y_m=round(lower.pose.y_m + offset * math.sin(angle), 4),
        z_m=round(lower.pose.z_m + low_cat.height_mm / 1000.0, 4),
        yaw_deg=upper.pose.yaw_deg,
    )
    # The upper part no longer needs its own table spot.
    b.footprints = [f for f in b.footprints if (round(f[0], 4), round(f[1], 4)) != (upper.pose.x_m, upper.pose.y_m)]
    return b.replace(upper, pose=pose, rests_on=lower.id, rest_relation=relation)


def _distractor(b: _Builder, *, small: bool) -> Part:
    """A part that belongs to no pair (the thing that gets stacked on something or starts in the gripper)."""
    if small or b.rng.random() < 0.5:
        shape = b.rng.choice((Shape.CIRCLE, Shape.HEXAGON, Shape.SQUARE))
        return b.add(CATALOGUE[f"peg_{shape.value}_{SizeClass.S.value}"], "peg")
    return b.add(CATALOGUE[f"gear_spur_{b.rng.choice(list(SizeClass)).value}"], "gear")


def _stack_blocker(b: _Builder, pair: Pair) -> None:
    """Put a distractor on the pair's female fixture, or a small peg on a gear male."""
    male, female = b.get(pair.male), b.get(pair.female)
    if female.kind is PartKind.HOLE and (male.kind is not PartKind.GEAR or b.rng.random() < 0.5):
        _rest_on(b, _distractor(b, small=False), female)
    elif male.kind is PartKind.GEAR:
        _rest_on(b, _distractor(b, small=True), male)
    else:
        _rest_on(b, _distractor(b, small=False), female)


def _hold(b: _Builder, part: Part) -> None:
    b.footprints = [f for f in b.footprints if (round(f[0], 4), round(f[1], 4)) != (part.pose.x_m, part.pose.y_m)]
    b.replace(part, pose=HELD_POSE, in_gripper=True)


@dataclass(frozen=True)
class SceneSpec:
    """What kind of scene to generate."""

    scene_id: str
    n_pairs: int
    dependency: Dependency = Dependency.INDEPENDENT
    mode: TaskMode = TaskMode.MACRO
    variant_rate: float = 0.45
    """Probability that a pair gets a variant (stacked, rotated hole, non-standard pose)."""
    holding_rate: float = 0.15
    """Probability that the gripper starts holding a distractor (independent scenes)."""
    pair_types: tuple[PairType, ...] = ALL_PAIR_TYPES
    forced_variant: Variant | None = None
    """Single-pair training scenes: force exactly this variant (BASELINE forces none)."""
    pair_variants: tuple[Variant, ...] = (Variant.STACKING, Variant.NONSTANDARD_POSE, Variant.MISALIGNED)
    """Which per-pair variants may be drawn (misalignment only ever for hexagon/square pairs)."""


def generate_scene(spec: SceneSpec, seed: int) -> Scene:
    """Generate one scene from ``spec``; the same (spec, seed) always gives the same scene."""
    rng = random.Random(seed)
    b = _Builder(rng=rng, scene_id=spec.scene_id)
    types, sizes = _draw_pairs(rng, spec)
    for ptype, size in zip(types, sizes, strict=True):
        forced = spec.forced_variant
        roll = rng.random()
        variant: Variant | None
        if forced is not None:
            variant = None if forced is Variant.BASELINE else forced
        elif roll < spec.variant_rate:
            options = [Variant.STACKING, Variant.NONSTANDARD_POSE]
            if ptype in (PairType.HEXAGON_PEG_IN_HOLE, PairType.SQUARE_PEG_IN_HOLE):
                options.append(Variant.MISALIGNED)
            options = [v for v in options if v in spec.pair_variants]
            variant = rng.choice(options) if options else None
        else:
            variant = None
        pair = _add_pair(
            b, ptype, size, nonstandard=variant is Variant.NONSTANDARD_POSE, misaligned=variant is Variant.MISALIGNED
        )
        if variant is Variant.MISALIGNED and ptype not in (PairType.HEXAGON_PEG_IN_HOLE, PairType.SQUARE_PEG_IN_HOLE):
            raise GenerationError(f"{spec.scene_id}: misalignment needs a hexagon or square pair, got {ptype.value}")
        if variant is Variant.STACKING:
            _stack_blocker(b, pair)
        if variant is not None and variant is not Variant.GRIPPER_HOLDING:
            b.variants.add(variant)
        if ptype is not PairType.CIRCLE_PEG_IN_HOLE and ptype in PAIR_SHAPE:
            b.variants.add(Variant.NON_CIRCULAR)
    held = spec.forced_variant is Variant.GRIPPER_HOLDING or (
        spec.forced_variant is None and spec.dependency is Dependency.INDEPENDENT and rng.random() < spec.holding_rate
    )
    if held:
        _hold(b, _distractor(b, small=False))
        b.variants.add(Variant.GRIPPER_HOLDING)
    if spec.dependency is Dependency.DEPENDENT:
        _add_dependencies(b)
    if not b.variants:
        b.variants.add(Variant.BASELINE)
    task = _task(rng, spec, b.pairs, b.parts)
    return Scene(
        id=spec.scene_id,
        seed=seed,
        parts=[*b.parts, _gripper()],
        pairs=b.pairs,
        task=task,
        dependency=spec.dependency,
        variants=sorted(b.variants, key=lambda v: list(Variant).index(v)),
    )


def _gripper() -> Part:
    return Part(
        id="gripper",
        kind=PartKind.GRIPPER,
        shape=Shape.JAW,
        catalogue_id="gripper_2f85",
        nominal_mm=85.0,
        pose=HELD_POSE.model_copy(update={"z_m": HELD_POSE.z_m + 0.05}),
    )


def _draw_pairs(rng: random.Random, spec: SceneSpec) -> tuple[list[PairType], list[SizeClass]]:
    n = spec.n_pairs
    if spec.mode is TaskMode.ATTRIBUTE:
        # Two or three pairs of one type in distinct sizes, so "smallest"/"largest" picks exactly one.
        ptype: PairType = rng.choice([t for t in spec.pair_types if t is not PairType.GEAR_ON_GEAR])
        k = min(n, rng.choice((2, 3)))
        sizes = rng.sample(list(SizeClass), k)
        others = [rng.choice([t for t in spec.pair_types if t is not ptype]) for _ in range(n - k)]
        return [ptype] * k + others, sizes + [rng.choice(list(SizeClass)) for _ in others]
    if spec.mode is TaskMode.CATEGORY:
        ptype = rng.choice(list(spec.pair_types))
        k = max(1, n - rng.choice((1, 2)))
        others = [rng.choice([t for t in spec.pair_types if t is not ptype] or [ptype]) for _ in range(n - k)]
        types = [ptype] * k + others
    else:
        types = [rng.choice(spec.pair_types) for _ in range(n)]
    return types, [rng.choice(list(SizeClass)) for _ in types]


def _task(rng: random.Random, spec: SceneSpec, pairs: list[Pair], parts: list[Part]) -> Task:
    if spec.mode is TaskMode.MACRO:
        return Task(
            instruction=rng.choice(MACRO_INSTRUCTIONS), mode=TaskMode.MACRO, selected_pairs=[p.id for p in pairs]
        )
    first = pairs[0].type
    same = [p for p in pairs if p.type is first]
    if spec.mode is TaskMode.CATEGORY:
        return Task(instruction=PAIR_PHRASE[first], mode=TaskMode.CATEGORY, selected_pairs=[p.id for p in same])
    sizes = {p.id: CATALOGUE[next(x for x in parts if x.id == p.male).catalogue_id].nominal_mm for p in same}
    smallest = rng.random() < 0.5
    chosen = min(same, key=lambda p: sizes[p.id]) if smallest else max(same, key=lambda p: sizes[p.id])
    word = "smallest" if smallest else "largest"
    return Task(instruction=f"{word} {PAIR_PHRASE[first]}", mode=TaskMode.ATTRIBUTE, selected_pairs=[chosen.id])


def _add_dependencies(b: _Builder) -> None:
    """Turn an independent layout into a dependent one with 1-2 cross-pair interferences."""
    rng = b.rng
    kinds = [Variant.CROSS_STACKING, Variant.GEAR_CHAIN, Variant.CROSS_HOLDING]
    chosen = rng.sample(kinds, rng.choice((1, 1, 2)))
    applied = False
    for kind in chosen:
        applied |= _apply_dependency(b, kind)
    # Fall back through every mechanism until one applies (a cross-stacking always can with >= 2 pairs).
    for kind in kinds:
        if applied:
            break
        applied = _apply_dependency(b, kind)
    if not applied:
        raise GenerationError(f"{b.scene_id}: could not make the scene dependent")


def _apply_dependency(b: _Builder, kind: Variant) -> bool:
    rng = b.rng
    free_males = [
        p
        for p in b.pairs
        if b.get(p.male).rests_on is None
        and not b.get(p.male).in_gripper
        and not any(x.rests_on == p.male for x in b.parts)
    ]
    if kind is Variant.CROSS_STACKING:
        for upper_pair in rng.sample(free_males, len(free_males)):
            upper = b.get(upper_pair.male)
            lowers = [
                b.get(pid)
                for q in b.pairs
                if q.id != upper_pair.id
                for pid in (q.female, q.male)
                if b.get(pid).kind in (PartKind.HOLE, PartKind.GEAR)
                and b.get(pid).mounted_on is None
                and not b.get(pid).in_gripper
                and b.get(pid).rests_on is None
                and not any(x.rests_on == pid for x in b.parts)
                and not (
                    upper.kind is PartKind.GEAR
                    and b.get(pid).kind is PartKind.GEAR
                    and b.get(pid).shape is Shape.HUB_GEAR
                )
            ]
            if lowers:
                _rest_on(b, upper, rng.choice(lowers))
                b.variants.add(Variant.CROSS_STACKING)
                return True
        return False
    if kind is Variant.GEAR_CHAIN:
        # Add a new pair: hub gear on a shaft (to be mounted) and a gear that goes onto that hub gear.
        size = rng.choice((SizeClass.M, SizeClass.L))
        shaft = b.add(CATALOGUE[f"shaft_{size.value}"], "shaft")
        hub = b.add(CATALOGUE[f"gear_hub_{size.value}"], "gear", yaw=rng.uniform(-180, 180))
        top = b.add(CATALOGUE[f"gear_spur_{HUB_STUB_SIZE[size].value}"], "gear", yaw=rng.uniform(-180, 180))
        b.pairs.append(Pair(id=f"p{len(b.pairs) + 1}", type=PairType.GEAR_ON_SHAFT, male=hub.id, female=shaft.id))
        b.pairs.append(Pair(id=f"p{len(b.pairs) + 1}", type=PairType.GEAR_ON_GEAR, male=top.id, female=hub.id))
        b.variants.add(Variant.GEAR_CHAIN)
        return True
    # CROSS_HOLDING: the gripper starts with a goal male; other pairs need the gripper free.
    if any(p.in_gripper for p in b.parts) or len(b.pairs) < 2 or not free_males:
        return False
    _hold(b, b.get(rng.choice(free_males).male))
    b.variants.add(Variant.CROSS_HOLDING)
    return True
