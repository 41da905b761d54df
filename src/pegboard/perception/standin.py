"""A calibrated perception stand-in: an Observation built from the true scene with per-group noise.

This is *not* learned perception. It exists so that planning can be developed and evaluated against
perception errors of a known size before the rendering + detector + CLIP pipeline lands. It is registered
under the name ``noisy-truth`` and says so in every Observation it writes.

Noise model. For each instance and semantic group the true label gets logit ``m`` and every other label
logit 0, where the margin ``m ~ Normal(mu, sigma)``. ``mu`` is the paper's Table IV "GT-signed margin" and
``sigma`` is chosen so that ``P(m > 0)`` equals the Table IV accuracy (for two labels, the argmax is right
exactly when the margin is positive). Probabilities are the group softmax of these logits, and the logits are
kept for ablation A3.2. Poses get millimetre-level Gaussian noise; sizes a fraction of a millimetre.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

from pegboard.model import (
    SEMANTIC_GROUPS,
    Category,
    Instance,
    Observation,
    Part,
    PartKind,
    Pose,
    Scene,
    Shape,
    groups_for,
)
from pegboard.scenes.catalogue import CATALOGUE
from pegboard.world.state import is_misaligned

BACKEND_NAME = "noisy-truth"
POSITION_NOISE_M = 0.001
YAW_NOISE_DEG = 1.0
SIZE_NOISE_MM = 0.15
ACCURACY_CAP = 0.9995
"""Accuracy 1.000 in Table IV is read as 'no error in the sample'; we cap it to get a finite sigma."""

# A fixed overview camera for bounding boxes: 640x480 pinhole looking straight down at the workspace.
_CAM_X_M, _CAM_Y_M, _CAM_Z_M = 0.30, 0.0, 0.75
_FOCAL_PX = 615.0
_CX_PX, _CY_PX = 320.0, 240.0


@dataclass(frozen=True)
class GroupNoise:
    """Margin distribution of one group: mean margin (logit units) and target accuracy."""

    margin: float
    accuracy: float

    @property
    def sigma(self) -> float:
        """Standard deviation that makes P(margin > 0) equal the accuracy."""
        z = NormalDist().inv_cdf(min(self.accuracy, ACCURACY_CAP))
        return abs(self.margin / z) if abs(z) > 1e-9 else 1.0


PROFILES: dict[str, dict[str, GroupNoise]] = {
    # Table IV, fine-tuned CLIP (A0): accuracy and GT-signed margin per group.
    "finetuned": {
        "visibility": GroupNoise(3.642, 0.995),
        "graspable": GroupNoise(4.821, 1.000),
        "rotation": GroupNoise(3.554, 0.966),
        "occupancy": GroupNoise(4.885, 1.000),
        "gear_shaft_exist": GroupNoise(4.0, 0.999),
        "identity": GroupNoise(4.0, 0.999),
    },
    # Table IV, pretrained CLIP (ablation A1).
    "pretrained": {
        "visibility": GroupNoise(0.827, 0.863),
        "graspable": GroupNoise(0.257, 0.730),
        "rotation": GroupNoise(-0.692, 0.137),
        "occupancy": GroupNoise(-1.332, 0.200),
        "gear_shaft_exist": GroupNoise(1.0, 0.85),
        "identity": GroupNoise(2.0, 0.95),
    },
}
"""Noise profiles by name. Identity and gear_shaft_exist are not in Table IV; their values are our choice."""


def category_of(part: Part) -> Category:
    """Detector category of a part: shafts look like circle pegs (gear_shaft_exist tells them apart)."""
    return {
        PartKind.PEG: Category.PEG,
        PartKind.SHAFT: Category.PEG,
        PartKind.HOLE: Category.HOLE,
        PartKind.GEAR: Category.GEAR,
        PartKind.GRIPPER: Category.GRIPPER,
    }[part.kind]


def true_labels(scene: Scene, part: Part) -> dict[str, str]:
    """The ground-truth label of every semantic group that applies to the part's category."""
    covered = {p.rests_on for p in scene.parts if p.rests_on}
    held = scene.held_part
    labels: dict[str, str] = {}
    shape_word = {Shape.CIRCLE: "circle", Shape.HEXAGON: "hexagon", Shape.SQUARE: "square"}
    for group in groups_for(category_of(part)):
        name = group.name
        if name == "peg_identity":
            labels[name] = f"{shape_word.get(part.shape, 'circle')} peg"
        elif name == "hole_identity":
            labels[name] = f"{shape_word[part.shape]} hole"
        elif name == "gear_identity":
            labels[name] = "hub gear" if part.shape is Shape.HUB_GEAR else "spur gear"
        elif name == "gripper_identity":
            labels[name] = "gripper"
        elif name == "visibility":
            labels[name] = "occluded" if part.id in covered else "visible"
        elif name == "graspable":
            labels[name] = "grasped" if part.in_gripper else "free"
        elif name == "gear_shaft_exist":
            labels[name] = "with gear shaft" if part.kind is PartKind.SHAFT else "no gear shaft"
        elif name == "rotation":
            labels[name] = "misaligned" if is_misaligned(part) else "aligned"
        elif name == "occupancy":
            labels[name] = "occupied" if held else "empty"
        else:  # pragma: no cover - the registry and this function must list the same groups
            raise KeyError(f"no ground truth rule for semantic group {name!r}")
    return labels


def _box(part: Part, rng: np.random.Generator) -> tuple[float, float, float, float]:
    """Project the part's footprint into the overview camera (a square box around its centre)."""
    depth = max(0.05, _CAM_Z_M - part.pose.z_m)
    u = _CX_PX + _FOCAL_PX * (part.pose.y_m - _CAM_Y_M) / depth
    v = _CY_PX + _FOCAL_PX * (part.pose.x_m - _CAM_X_M) / depth
    width_mm = CATALOGUE[part.catalogue_id].footprint_mm if part.catalogue_id in CATALOGUE else part.nominal_mm
    half = 0.5 * _FOCAL_PX * width_mm / 1000.0 / depth + float(rng.normal(0.0, 0.5))
    return (round(u - half, 1), round(v - half, 1), round(u + half, 1), round(v + half, 1))


@dataclass(frozen=True)
class NoisyTruthPerception:
    """Perception stand-in ``noisy-truth``: truth plus calibrated noise, deterministic per (seed, scene)."""

    profile: str = "finetuned"
    seed: int = 0

    def __post_init__(self) -> None:
        if self.profile not in PROFILES:
            raise ValueError(f"unknown noise profile {self.profile!r}; known: {', '.join(PROFILES)}")

    def observe(self, scene: Scene) -> Observation:
        """Produce the Observation of ``scene``."""
        rng = np.random.default_rng([self.seed, zlib.crc32(scene.id.encode())])
        noise = PROFILES[self.profile]
        instances: list[Instance] = []
        for part in scene.parts:
            category = category_of(part)
            truth = true_labels(scene, part)
            groups: dict[str, dict[str, float]] = {}
            logits: dict[str, dict[str, float]] = {}
            for name, label in truth.items():
                group = SEMANTIC_GROUPS[name]
                model = noise["identity" if group.kind == "identity" else name]
                margin = float(rng.normal(model.margin, model.sigma))
                z = {lab: (margin if lab == label else 0.0) + float(rng.normal(0.0, 0.05)) for lab in group.labels}
                top = max(z.values())
                expz = {lab: math.exp(v - top) for lab, v in z.items()}
                total = sum(expz.values())
                groups[name] = {lab: round(e / total, 6) for lab, e in expz.items()}
                # Re-normalise after rounding so the stored distribution sums to 1 within tolerance.
                drift = 1.0 - sum(groups[name].values())
                first = group.labels[0]
                groups[name][first] = round(groups[name][first] + drift, 6)
                logits[name] = {lab: round(v, 4) for lab, v in z.items()}
            pose = Pose(
                x_m=round(part.pose.x_m + float(rng.normal(0, POSITION_NOISE_M)), 4),
                y_m=round(part.pose.y_m + float(rng.normal(0, POSITION_NOISE_M)), 4),
                z_m=round(part.pose.z_m + float(rng.normal(0, POSITION_NOISE_M)), 4),
                yaw_deg=round(part.pose.yaw_deg + float(rng.normal(0, YAW_NOISE_DEG)), 1),
            )
            size = None
            if part.kind is not PartKind.GRIPPER:
                size = round(part.nominal_mm + float(rng.normal(0, SIZE_NOISE_MM)), 2)
            instances.append(
                Instance(
                    id=part.id,
                    category=category,
                    category_prior={category: 1.0},
                    box_px=_box(part, rng),
                    pose=pose,
                    size_mm=size,
                    stub_mm=part.stub_mm,
                    groups=groups,
                    logits=logits,
                    rests_on=part.rests_on,
                    mounted_on=part.mounted_on,
                )
            )
        return Observation(
            scene_id=scene.id,
            backend=f"{BACKEND_NAME}:{self.profile}",
            seed=self.seed,
            instances=instances,
        )
