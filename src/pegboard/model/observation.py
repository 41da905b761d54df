"""Stage P output: what perception believed about the scene.

Each instance carries, for every mutually exclusive semantic group of the paper's Table I that applies to
its detector category, a probability distribution over that group's labels in a fixed key order. The key
order is part of the contract (JS-Trans concatenates distributions in this order), so it is defined once
here in :data:`SEMANTIC_GROUPS` and validated on every load.
"""

from __future__ import annotations

import math
from enum import Enum

from pydantic import Field, model_validator

from pegboard.model.common import Artifact, Pose, StrictModel


class Category(str, Enum):
    """Detector categories (the prior c_{t,i}). Shafts are detected as circle pegs with a gear shaft."""

    PEG = "peg"
    HOLE = "hole"
    GEAR = "gear"
    GRIPPER = "gripper"


class SemanticGroup(StrictModel):
    """One mutually exclusive group: its labels in fixed order and the categories it applies to."""

    name: str
    labels: tuple[str, ...]
    categories: tuple[Category, ...]
    kind: str = Field(description="'identity' or 'state' (Table I prompt type).")


SEMANTIC_GROUPS: dict[str, SemanticGroup] = {
    g.name: g
    for g in (
        SemanticGroup(
            name="peg_identity",
            labels=("circle peg", "hexagon peg", "square peg"),
            categories=(Category.PEG,),
            kind="identity",
        ),
        SemanticGroup(
            name="hole_identity",
            labels=("circle hole", "hexagon hole", "square hole"),
            categories=(Category.HOLE,),
            kind="identity",
        ),
        SemanticGroup(
            name="gear_identity",
            labels=("spur gear", "hub gear"),
            categories=(Category.GEAR,),
            kind="identity",
        ),
        SemanticGroup(
            name="gripper_identity",
            labels=("gripper",),
            categories=(Category.GRIPPER,),
            kind="identity",
        ),
        # State groups. Label order follows Table I's "group value" column: first listed value first.
        SemanticGroup(
            name="visibility",
            labels=("visible", "occluded"),
            categories=(Category.PEG, Category.GEAR, Category.HOLE),
            kind="state",
        ),
        SemanticGroup(
            name="graspable",
            labels=("grasped", "free"),
            categories=(Category.PEG, Category.GEAR),
            kind="state",
        ),
        SemanticGroup(
            name="gear_shaft_exist",
            labels=("with gear shaft", "no gear shaft"),
            categories=(Category.PEG,),
            kind="state",
        ),
        SemanticGroup(
            name="rotation",
            labels=("aligned", "misaligned"),
            categories=(Category.HOLE,),
            kind="state",
        ),
        SemanticGroup(
            name="occupancy",
            labels=("occupied", "empty"),
            categories=(Category.GRIPPER,),
            kind="state",
        ),
    )
}
"""Table I of the paper, as data. Visibility also applies to holes and gears here, since parts stacked on
a hole fixture or a gear occlude it; the paper lists it under pegs only."""

PROBABILITY_TOLERANCE = 1e-3
"""How far a group distribution may sum from 1 (rounding in JSON files)."""


def groups_for(category: Category) -> list[SemanticGroup]:
    """The semantic groups that apply to a detector category, in registry order."""
    return [g for g in SEMANTIC_GROUPS.values() if category in g.categories]


class Instance(StrictModel):
    """One detected instance r_{t,i}."""

    id: str = Field(min_length=1, description="Instance id; equals the scene part id it was matched to.")
    category: Category
    category_prior: dict[Category, float] = Field(
        default_factory=dict, description="Detector class probabilities, if the detector reports them."
    )
    score: float = Field(default=1.0, ge=0.0, le=1.0)
    box_px: tuple[float, float, float, float] = Field(description="Bounding box x0, y0, x1, y1 in pixels.")
    pose: Pose
    size_mm: float | None = Field(default=None, gt=0, description="Estimated width from RGB-D scale.")
    groups: dict[str, dict[str, float]] = Field(
        description="Group name -> label -> probability, labels in SEMANTIC_GROUPS order."
    )
    embedding: list[float] | None = Field(default=None, description="Image embedding u_{t,i} (ablation A3.1).")
    logits: dict[str, dict[str, float]] | None = Field(
        default=None, description="Raw label logits z_{t,i,l} before the group softmax (ablation A3.2)."
    )
    stub_mm: float | None = Field(default=None, gt=0, description="Estimated stub width of a hub gear.")
    rests_on: str | None = Field(default=None, description="Instance this one was seen resting on/occluding.")
    mounted_on: str | None = Field(default=None, description="Instance this gear was seen mounted on.")

    @model_validator(mode="after")
    def _groups_match_registry(self) -> Instance:
        expected = {g.name for g in groups_for(self.category)}
        got = set(self.groups)
        if got != expected:
            raise ValueError(
                f"instance {self.id}: groups for category {self.category.value} must be "
                f"{sorted(expected)}, got {sorted(got)}"
            )
        for name, dist in self.groups.items():
            labels = SEMANTIC_GROUPS[name].labels
            if tuple(dist) != labels:
                raise ValueError(f"instance {self.id}: group {name} labels must be {list(labels)} in that order")
            if any(p < 0 or not math.isfinite(p) for p in dist.values()):
                raise ValueError(f"instance {self.id}: group {name} has a negative or non-finite probability")
            if abs(sum(dist.values()) - 1.0) > PROBABILITY_TOLERANCE:
                raise ValueError(f"instance {self.id}: group {name} probabilities sum to {sum(dist.values()):.4f}")
        if self.logits is not None:
            for name, scores in self.logits.items():
                if name not in self.groups or tuple(scores) != SEMANTIC_GROUPS[name].labels:
                    raise ValueError(f"instance {self.id}: logits for {name} do not match its group labels")
        return self

    def label(self, group: str) -> str:
        """The discrete state l* = argmax of a group (first label wins ties, deterministically)."""
        dist = self.groups[group]
        return max(dist, key=lambda k: (dist[k], -list(dist).index(k)))


class Observation(Artifact):
    """Stage P output for one scene."""

    scene_id: str
    backend: str = Field(description="Name of the perception backend that produced this.")
    seed: int | None = None
    image_size: tuple[int, int] = (640, 480)
    instances: list[Instance]

    @model_validator(mode="after")
    def _unique(self) -> Observation:
        ids = [i.id for i in self.instances]
        if len(set(ids)) != len(ids):
            raise ValueError("duplicate instance ids")
        return self

    def instance(self, instance_id: str) -> Instance:
        """Return the instance with this id or raise ``KeyError`` naming it."""
        for inst in self.instances:
            if inst.id == instance_id:
                return inst
        raise KeyError(f"observation of {self.scene_id} has no instance {instance_id!r}")
