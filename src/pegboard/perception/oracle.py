"""Truth-reading perception for upper-bound rows only: the ``oracle`` Observation and the ``masks`` detector.

It keeps the scene's part ids and order, exact poses and sizes, and one-hot group distributions built from
the ground-truth labels. Nothing reported as a result of the *system* may use it: it exists so that the
execution upper bound (oracle plans executed under the sensing boundary) and the ``D=oracle`` rows can be
measured with perception taken out of the question, and it says so in the Observation's ``backend`` field.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from pegboard.model import SEMANTIC_GROUPS, Category, Instance, Observation, PartKind, Scene
from pegboard.perception.standin import box_px, category_of, true_labels

BACKEND_NAME = "oracle"
TRUTH_MIN_PIXELS = 12
"""Visible pixels below which the ``masks`` oracle detector does not report a part (the training labels' floor)."""


def oracle_observation(scene: Scene) -> Observation:
    """The truth as an Observation (ids equal the scene's part ids; see the module docstring)."""
    instances = []
    for part in scene.parts:
        truth = true_labels(scene, part)
        groups = {name: {lab: (1.0 if lab == label else 0.0) for lab in SEMANTIC_GROUPS[name].labels}
                  for name, label in truth.items()}
        category = category_of(part)
        instances.append(Instance(
            id=part.id, category=category, category_prior={category: 1.0}, box_px=box_px(part),
            pose=part.pose, size_mm=None if part.kind is PartKind.GRIPPER else part.nominal_mm,
            stub_mm=part.stub_mm, groups=groups, rests_on=part.rests_on, mounted_on=part.mounted_on,
        ))
    return Observation(scene_id=scene.id, backend=BACKEND_NAME, seed=None, instances=instances)


@dataclass(frozen=True)
class TruthDetection:
    """One detection of the ``masks`` oracle detector: the renderer's visible mask and the true category."""

    mask: np.ndarray
    category: Category
    score: float = 1.0
    category_prior: dict[Category, float] = field(default_factory=dict)


def truth_detections(scene: Scene, instance_map: np.ndarray, part_ids: Sequence[str], *,
                     min_pixels: int = TRUTH_MIN_PIXELS) -> list[TruthDetection]:
    """The ``masks`` oracle detector (an upper bound, never a result of the system): one detection per scene
    part with at least ``min_pixels`` visible pixels in the renderer's instance map, with its true category."""
    by_id = {p.id: p for p in scene.parts}
    out = []
    for k, pid in enumerate(part_ids):
        mask = instance_map == k
        if int(mask.sum()) < min_pixels:
            continue
        category = category_of(by_id[pid])
        out.append(TruthDetection(mask=mask, category=category, category_prior={category: 1.0}))
    return out
