"""Ground-truth scene model: parts, their poses and support relations, pairs and the task.

A :class:`Scene` is what the simulator and the dry-run checker act on. Planners never see it directly:
they see an :class:`~pegboard.model.observation.Observation` produced by perception.
"""

from __future__ import annotations

from enum import Enum

from pydantic import ConfigDict, Field, model_validator

from pegboard.model.common import Artifact, Pose, StrictModel


class PartKind(str, Enum):
    """What role a physical part plays in the cell."""

    PEG = "peg"
    """A male part inserted into a hole fixture."""
    HOLE = "hole"
    """A hole fixture (a block with one hole), fixed to the table."""
    GEAR = "gear"
    """A gear with a bore; ``hub_gear`` shapes also carry a stub another gear mounts on."""
    SHAFT = "shaft"
    """A vertical shaft fixed to the table that a gear mounts on."""
    GRIPPER = "gripper"
    """The parallel-jaw gripper itself (perception sees it as an instance)."""


class Shape(str, Enum):
    """Cross-section or type of a part."""

    CIRCLE = "circle"
    HEXAGON = "hexagon"
    SQUARE = "square"
    SPUR_GEAR = "spur_gear"
    """A plain spur gear with a bore."""
    HUB_GEAR = "hub_gear"
    """A spur gear with a stub on top: once mounted, another gear can be mounted on it."""
    JAW = "jaw"
    """Shape of the gripper part."""


class SizeClass(str, Enum):
    """Catalogue size class; attribute-paired instructions ("smallest ...") refer to it."""

    S = "S"
    M = "M"
    L = "L"


class RestRelation(str, Enum):
    """How an upper part sits on a lower one. Both block the lower part until the upper is moved."""

    STACKED = "stacked"
    """Fully on top of the lower part."""
    OCCLUDING = "occluding"
    """Partly on top of / leaning over the lower part, hiding part of it from the camera."""


class PairType(str, Enum):
    """The five assembly pair types of the benchmark."""

    CIRCLE_PEG_IN_HOLE = "circle_peg_in_hole"
    HEXAGON_PEG_IN_HOLE = "hexagon_peg_in_hole"
    SQUARE_PEG_IN_HOLE = "square_peg_in_hole"
    GEAR_ON_SHAFT = "gear_on_shaft"
    GEAR_ON_GEAR = "gear_on_gear"
    """A gear mounted on the stub of a hub gear that itself sits on a shaft."""


class TaskMode(str, Enum):
    """The paper's three instruction modes (section III-A)."""

    ATTRIBUTE = "attribute"
    """e.g. "smallest circle peg-in-hole": one pair picked out by an attribute."""
    CATEGORY = "category"
    """e.g. "square peg-in-hole": every pair of one type."""
    MACRO = "macro"
    """e.g. "assemble everything": every pair in the scene."""


class Dependency(str, Enum):
    """Whether a scene's goal pairs interfere with each other (the paper's Independent/Dependent split)."""

    INDEPENDENT = "independent"
    DEPENDENT = "dependent"


class Variant(str, Enum):
    """Scene variant tags (paper Fig. 4). A scene may carry several."""

    BASELINE = "baseline"
    NONSTANDARD_POSE = "nonstandard_pose"
    NON_CIRCULAR = "non_circular"
    GRIPPER_HOLDING = "gripper_holding"
    STACKING = "stacking"
    MISALIGNED = "misaligned"
    CROSS_STACKING = "cross_stacking"
    """A part of one goal pair rests on a part of another goal pair."""
    GEAR_CHAIN = "gear_chain"
    """A gear must be mounted on a gear that another goal pair mounts first."""
    CROSS_HOLDING = "cross_holding"
    """The gripper starts holding the male part of a goal pair while other pairs need it free."""
    MULTI_BLOCKER = "multi_blocker"
    """Two or more parts rest on one part (the stress suite): removing one leaves the part blocked."""
    DEEP_STACKING = "deep_stacking"
    """A stacking chain three or more parts deep (a part on a part on a pair's part), as in the stress suite."""
    IDENTICAL_PARTS = "identical_parts"
    """Two pairs share a male's or a female's catalogue id, or a spare part is identical to a pair's male: such
    parts are interchangeable."""
    PREREQUISITE_PAIR = "prerequisite_pair"
    """A selected pair can only be assembled after an unselected pair (a gear onto a hub gear not yet mounted)."""


class Part(StrictModel):
    """One physical part in the cell, with its nominal geometry from the catalogue (finite numbers only)."""

    model_config = ConfigDict(allow_inf_nan=False)

    id: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_\-]+$")
    kind: PartKind
    shape: Shape
    size: SizeClass = SizeClass.M
    catalogue_id: str = Field(description="Key into the parts catalogue (pegboard.scenes.catalogue).")
    nominal_mm: float = Field(gt=0, description="Peg or shaft width, hole width, or gear bore, in mm.")
    stub_mm: float | None = Field(default=None, gt=0, description="Hub gears: width of the top stub, in mm.")
    pose: Pose = Field(default_factory=Pose)
    rests_on: str | None = Field(default=None, description="Id of the part this one rests on, if any.")
    rest_relation: RestRelation | None = None
    in_gripper: bool = False
    mounted_on: str | None = Field(
        default=None, description="Id of the shaft/gear this part is already mounted on at scene start."
    )

    @model_validator(mode="after")
    def _relation_needs_support(self) -> Part:
        if (self.rests_on is None) != (self.rest_relation is None):
            raise ValueError("rests_on and rest_relation must be given together")
        return self


MALE_KINDS = frozenset({PartKind.PEG, PartKind.GEAR})
"""Kinds of part that can be a pair's male (what the gripper carries and inserts or mounts)."""
FEMALE_KINDS = frozenset({PartKind.HOLE, PartKind.SHAFT, PartKind.GEAR})
"""Kinds of part that can be a pair's female (a hole fixture, a shaft, or a hub gear's stub)."""


class Pair(StrictModel):
    """An assembly pair <m, f, tools>: male part m goes into / onto female part f."""

    id: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_\-]+$")
    type: PairType
    male: str
    female: str
    tools: list[str] = Field(default_factory=lambda: ["gripper"])


class Task(StrictModel):
    """A natural-language instruction and the pairs it selects (ground truth for pair selection)."""

    instruction: str = Field(min_length=1)
    mode: TaskMode
    selected_pairs: list[str] = Field(min_length=1)


class Scene(Artifact):
    """Ground truth of one benchmark scene."""

    id: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_\-]+$")
    seed: int | None = None
    parts: list[Part] = Field(min_length=1)
    pairs: list[Pair]
    task: Task
    dependency: Dependency = Dependency.INDEPENDENT
    variants: list[Variant] = Field(default_factory=list)

    @model_validator(mode="after")
    def _consistent(self) -> Scene:
        ids = [p.id for p in self.parts]
        dupes = sorted({i for i in ids if ids.count(i) > 1})
        if dupes:
            raise ValueError(f"duplicate part ids: {', '.join(dupes)}")
        by_id = {p.id: p for p in self.parts}
        grippers = [p.id for p in self.parts if p.kind is PartKind.GRIPPER]
        if len(grippers) != 1:
            raise ValueError(f"a scene needs exactly one gripper part, found {len(grippers)}")
        held = [p.id for p in self.parts if p.in_gripper]
        if len(held) > 1:
            raise ValueError(f"the gripper cannot hold two parts at once: {', '.join(held)}")
        for part in self.parts:
            where = f"parts[{part.id}]"
            if part.rests_on is not None:
                if part.rests_on == part.id:
                    raise ValueError(f"{where}.rests_on: a part cannot rest on itself")
                if part.rests_on not in by_id:
                    raise ValueError(f"{where}.rests_on: unknown part id {part.rests_on!r}")
                if part.kind not in (PartKind.PEG, PartKind.GEAR):
                    raise ValueError(f"{where}.rests_on: only pegs and gears can rest on other parts")
                if part.in_gripper:
                    raise ValueError(f"{where}: a part in the gripper cannot rest on another part")
                if by_id[part.rests_on].in_gripper:
                    raise ValueError(f"{where}.rests_on: cannot rest on {part.rests_on!r}, which is in the gripper")
            if (part.stub_mm is not None) != (part.shape is Shape.HUB_GEAR):
                raise ValueError(f"{where}.stub_mm: given exactly when the shape is hub_gear")
            if part.in_gripper and part.kind not in (PartKind.PEG, PartKind.GEAR):
                raise ValueError(f"{where}.in_gripper: only pegs and gears can be held")
            if part.mounted_on is not None:
                if part.mounted_on not in by_id or part.mounted_on == part.id:
                    raise ValueError(f"{where}.mounted_on: unknown or self part id {part.mounted_on!r}")
                if part.kind is not PartKind.GEAR:
                    raise ValueError(f"{where}.mounted_on: only gears start mounted")
                if part.in_gripper or part.rests_on is not None:
                    raise ValueError(f"{where}: a mounted gear can neither be held nor rest on another part")
        # Support chains must end on the table: walking rests_on may not revisit a part.
        for part in self.parts:
            seen = {part.id}
            cur = part.rests_on
            while cur is not None:
                if cur in seen:
                    raise ValueError(f"parts[{part.id}].rests_on: support cycle through {cur!r}")
                seen.add(cur)
                cur = by_id[cur].rests_on
        pair_ids = [p.id for p in self.pairs]
        if len(set(pair_ids)) != len(pair_ids):
            raise ValueError("duplicate pair ids")
        males: set[str] = set()
        females: set[str] = set()
        for pair in self.pairs:
            for role, pid in (("male", pair.male), ("female", pair.female)):
                if pid not in by_id:
                    raise ValueError(f"pairs[{pair.id}].{role}: unknown part id {pid!r}")
            if pair.male == pair.female:
                raise ValueError(f"pairs[{pair.id}]: male and female are the same part")
            if by_id[pair.male].kind not in MALE_KINDS:
                raise ValueError(f"pairs[{pair.id}].male: {pair.male!r} is a {by_id[pair.male].kind.value}; "
                                 f"a male must be a peg or a gear")
            if by_id[pair.female].kind not in FEMALE_KINDS:
                raise ValueError(f"pairs[{pair.id}].female: {pair.female!r} is a {by_id[pair.female].kind.value}; "
                                 f"a female must be a hole, a shaft or a gear")
            if pair.male in males or pair.female in females:
                raise ValueError(f"pairs[{pair.id}]: a part can be the male (or female) of only one pair")
            males.add(pair.male)
            females.add(pair.female)
        for pid in self.task.selected_pairs:
            if pid not in pair_ids:
                raise ValueError(f"task.selected_pairs: unknown pair id {pid!r}")
        return self

    # Convenience accessors (pure functions of the data, no state).
    def part(self, part_id: str) -> Part:
        """Return the part with this id or raise ``KeyError`` naming it."""
        for p in self.parts:
            if p.id == part_id:
                return p
        raise KeyError(f"scene {self.id} has no part {part_id!r}")

    def pair(self, pair_id: str) -> Pair:
        """Return the pair with this id or raise ``KeyError`` naming it."""
        for p in self.pairs:
            if p.id == pair_id:
                return p
        raise KeyError(f"scene {self.id} has no pair {pair_id!r}")

    @property
    def goal_pairs(self) -> list[Pair]:
        """The pairs the task selects, in the task's order."""
        return [self.pair(pid) for pid in self.task.selected_pairs]

    @property
    def held_part(self) -> str | None:
        """Id of the part in the gripper at scene start, if any."""
        for p in self.parts:
            if p.in_gripper:
                return p.id
        return None


class Suite(Artifact):
    """A named, versioned list of scenes (a benchmark or training split)."""

    name: str = Field(min_length=1)
    seed: int
    generator: str = Field(description="The command that regenerates this suite byte for byte.")
    scenes: list[Scene]

    @model_validator(mode="after")
    def _unique_ids(self) -> Suite:
        ids = [s.id for s in self.scenes]
        if len(set(ids)) != len(ids):
            raise ValueError(f"suite {self.name}: duplicate scene ids")
        return self
