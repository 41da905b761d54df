"""Learned perception: one RGB-D frame in, an Observation out (detector -> semantic groups -> geometry).

:class:`FramePerception` never sees a Scene. Its inputs are the frame and, per instance, a mask and a detector
category, from either detector:

- ``maskrcnn``: the torchvision Mask R-CNN trained here (:mod:`pegboard.perception.learned.detector`);
- ``masks``: the renderer's own masks and the scene's categories, an *oracle* detector for upper-bound rows only
  (built by :func:`pegboard.perception.oracle.truth_detections`, which reads the truth).

Per instance it then takes the semantic-group distributions, logits and image embedding from the CLIP model
(:mod:`pegboard.perception.learned.semantic`), the pose, size and yaw from depth
(:mod:`pegboard.perception.learned.geometry`), and ``rests_on`` / ``mounted_on`` from the measured geometry
(never from the scene). Sizes are snapped to the part catalogue (the CAD library a cell knows, not the scene)
through a calibration fitted on the train renders (:class:`SizeCalibration`): the measured widths of the top
face and of the whole instance are matched to each catalogue entry's median widths.

Instances are named and ordered as the stand-in names them (perceived kind + index in raster order of their
table position, seen from the stand-in's canonical overview), so downstream stages see one id scheme.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from pegboard.model import SEMANTIC_GROUPS, Category, Instance, Observation, PartKind, Pose, Shape
from pegboard.model.frame import RGBDFrame
from pegboard.perception.learned.context import PAIRING_PRIOR_NATS, marginal, pair_readings
from pegboard.perception.learned.geometry import (
    Measured,
    filtered_depth_m,
    half_width_mm,
    measure,
    mounted_on,
    on_hidden_carrier,
)
from pegboard.perception.standin import INSTANCE_ID_FORMAT, SeenPart, derive_relations, raster_key_of_position
from pegboard.scenes.catalogue import CLEARANCE_MM, GEAR_THICKNESS_MM
from pegboard.world.perceived import PERCEIVED_SIZE_TOLERANCE_MM, perceived_part
from pegboard.world.state import SYMMETRY_DEG, fits

log = logging.getLogger(__name__)

MODELS_DIR = Path(__file__).resolve().parents[2] / "data" / "models" / "perception"
CALIBRATION_FILE = MODELS_DIR / "size_calibration.json"
_IDENTITY_GROUP = {Category.PEG: "peg_identity", Category.HOLE: "hole_identity"}
_PEG_SHAPES = (Shape.CIRCLE, Shape.HEXAGON, Shape.SQUARE)
SIZE_TEMPERATURE_MM = 4.0
"""Softness (mm of width residual per nat) of the size readings the scene context weighs; chosen on val
(``benchmarks/bench_perception_context.py``: 2 mm finds 461, 4 mm 465 of the 587 val goal pairs)."""
TABLE_TOP_TOLERANCE_MM = 6.0
"""A part whose measured bottom is within this of the table stands on the table (pose z = 0)."""


class Detection(Protocol):
    """What perception needs of a detection (the detector's ``Detection2D`` and the oracle's both fit)."""

    @property
    def mask(self) -> np.ndarray: ...

    @property
    def category(self) -> Category: ...

    @property
    def score(self) -> float: ...

    @property
    def category_prior(self) -> dict[Category, float]: ...


class Semantics(Protocol):
    """One instance's semantic output."""

    @property
    def groups(self) -> dict[str, dict[str, float]]: ...

    @property
    def logits(self) -> dict[str, dict[str, float]]: ...

    @property
    def embedding(self) -> list[float]: ...


class SemanticClassifier(Protocol):
    """The CLIP stage: per (mask, category) the Table I group distributions."""

    def classify(self, frame: RGBDFrame, items: Sequence[tuple[np.ndarray, Category]]) -> Sequence[Semantics]: ...


@dataclass(frozen=True)
class SizeCalibration:
    """Per catalogue entry (kind, shape, nominal size, stub): median measured top and outer widths (mm)."""

    entries: tuple[tuple[str, str, float, float | None, float, float], ...]

    @classmethod
    def load(cls, path: Path = CALIBRATION_FILE) -> SizeCalibration:
        """Read the shipped calibration (written by ``pegboard train perception``)."""
        try:
            rows = json.loads(path.read_text(encoding="utf-8"))["entries"]
            return cls(tuple((str(r["kind"]), str(r["shape"]), float(r["nominal_mm"]),
                              None if r["stub_mm"] is None else float(r["stub_mm"]),
                              float(r["top_width_mm"]), float(r["outer_width_mm"])) for r in rows))
        except (OSError, KeyError, ValueError, TypeError) as err:
            raise ValueError(f"{path}: not a size calibration ({err})") from err

    def snap(self, kind: PartKind, shape: Shape, m: Measured) -> tuple[float, float | None]:
        """(nominal size, stub) of the entry of this kind and shape whose widths are nearest the measurement."""
        rows = [r for r in self.entries if r[0] == kind.value and r[1] == shape.value]
        if not rows:
            return round(m.top_width_mm, 1), None
        best = min(rows, key=lambda r: (self._residual(r, m), r[2]))
        return best[2], best[3]

    def size_probs(self, kind: PartKind, shape: Shape, m: Measured, temperature_mm: float
                   ) -> dict[tuple[float, float | None], float]:
        """(nominal size, stub) -> probability, a softmax of minus each entry's width residual (mm) over
        ``temperature_mm``; its argmax is :meth:`snap`'s answer (with no entry for the kind and shape, that answer
        for sure)."""
        rows = [r for r in self.entries if r[0] == kind.value and r[1] == shape.value]
        if not rows:
            return {self.snap(kind, shape, m): 1.0}
        residual = {(r[2], r[3]): self._residual(r, m) for r in rows}
        least = min(residual.values())
        weights = {k: math.exp(-(v - least) / temperature_mm) for k, v in residual.items()}
        total = sum(weights.values())
        return {k: w / total for k, w in weights.items()}

    @staticmethod
    def _residual(row: tuple[str, str, float, float | None, float, float], m: Measured) -> float:
        return abs(row[4] - m.top_width_mm) + abs(row[5] - m.outer_width_mm)


@dataclass(frozen=True)
class FramePerception:
    """Frame + detections -> Observation (see the module docstring)."""

    semantic: SemanticClassifier
    calibration: SizeCalibration
    backend: str
    pairing_prior_nats: float = PAIRING_PRIOR_NATS
    """Scene context: fitting males and females read together (:mod:`pegboard.perception.learned.context`);
    0 turns it off."""
    size_temperature_mm: float = SIZE_TEMPERATURE_MM
    """Softness of the size readings the scene context weighs (:meth:`SizeCalibration.size_probs`)."""

    def observe(self, frame: RGBDFrame, detections: Sequence[Detection], *, scene_id: str,
                seed: int | None = None) -> Observation:
        """The Observation of one frame. An empty detection list gives an empty Observation and a warning."""
        depth = filtered_depth_m(frame)
        kept: list[tuple[Detection, Measured]] = []
        for det in detections:
            m = measure(frame, depth, det.mask)
            if m is None:
                log.warning("%s: a %s detection has no usable depth; dropped", scene_id, det.category.value)
                continue
            kept.append((det, m))
        if not kept:
            log.warning("%s: no part is in view", scene_id)
            return Observation(scene_id=scene_id, backend=self.backend, seed=seed, instances=[])
        sem = self.semantic.classify(frame, [(d.mask, d.category) for d, _ in kept])
        drafts = [self._draft(frame, d, m, s) for (d, m), s in zip(kept, sem, strict=True)]
        measured = [m for _, m in kept]
        drafts = self._pair_pegs_and_holes(drafts, measured)
        seen = [SeenPart(category=d.category, x_mm=m.x_mm, y_mm=m.y_mm, half_width_mm=half_width_mm(m),
                         bottom_mm=m.bottom_mm, top_mm=m.top_mm) for d, m in zip(drafts, measured, strict=True)]
        rests, _ = derive_relations(seen)
        mounts = mounted_on(measured, [d.category is Category.GEAR for d in drafts],
                            [d.category is Category.PEG for d in drafts])
        rests = [None if mounts[k] is not None else r for k, r in enumerate(rests)]
        busy = {k for k, carrier in enumerate(mounts) if carrier is not None} | {c for c in mounts if c is not None}
        drafts = self._pair_gears_and_shafts(drafts, measured, busy)
        for k in range(len(drafts)):
            if (drafts[k].category is Category.GEAR and rests[k] is None and mounts[k] is None
                    and on_hidden_carrier(measured[k])):
                mounts[k] = len(drafts)
                drafts.append(hidden_shaft(drafts[k]))
                measured.append(measured[k])
                rests.append(None)
                mounts.append(None)
        order = sorted(range(len(drafts)), key=lambda k: raster_key_of_position(
            drafts[k].pose.x_m, drafts[k].pose.y_m, drafts[k].pose.z_m))
        rank = {k: n for n, k in enumerate(order)}
        ids = [INSTANCE_ID_FORMAT.format(category=perceived_part(drafts[k]).kind.value, index=rank[k])
               for k in range(len(drafts))]
        instances = []
        for k in order:
            draft, rest, mount = drafts[k], rests[k], mounts[k]
            z_m = draft.pose.z_m
            if draft.score > 0.0 and draft.category is not Category.GRIPPER:
                z_m = 0.0
                if rest is not None:
                    z_m = measured[rest].top_mm / 1000.0
                elif mount is not None and draft.category is Category.GEAR:
                    # a seated gear's disk ends its thickness below its top; the top reads the same from any
                    # mask, the bottom not (see geometry.HIDDEN_CARRIER_MIN_TOP_MM)
                    z_m = max(0.0, measured[k].top_mm - GEAR_THICKNESS_MM) / 1000.0
                elif mount is not None or measured[k].bottom_mm > TABLE_TOP_TOLERANCE_MM:
                    z_m = measured[k].bottom_mm / 1000.0
            instances.append(draft.model_copy(update={
                "id": ids[k],
                "pose": draft.pose.model_copy(update={"z_m": round(max(0.0, z_m), 4)}),
                "rests_on": ids[rest] if rest is not None else None,
                "mounted_on": ids[mount] if mount is not None else None,
            }))
        return Observation(scene_id=scene_id, backend=self.backend, seed=seed, instances=instances)

    def _pair_pegs_and_holes(self, drafts: list[Instance], measured: Sequence[Measured]) -> list[Instance]:
        """Pegs and holes that fit each other read their (shape, size) jointly (:mod:`.context`); a part whose
        reading changes gets its identity distribution, size and yaw from the pair's joint reading."""
        pegs = [k for k, d in enumerate(drafts) if perceived_part(d).kind is PartKind.PEG]
        holes = [k for k, d in enumerate(drafts) if perceived_part(d).kind is PartKind.HOLE]
        readings = {k: self._shape_size_reading(drafts[k], measured[k]) for k in (*pegs, *holes)}
        parts = {(k, label): perceived_part(_read_as(drafts[k], *label))
                 for k in (*pegs, *holes) for label in readings[k]}

        def fit(i: int, j: int, a: tuple[Shape, float], b: tuple[Shape, float]) -> bool:
            return fits(parts[(pegs[i], a)], parts[(holes[j], b)], tolerance_mm=PERCEIVED_SIZE_TOLERANCE_MM)

        matched = pair_readings([readings[k] for k in pegs], [readings[k] for k in holes], fit,
                                prior_nats=self.pairing_prior_nats)
        out = list(drafts)
        for i, (j, joint) in matched.items():
            for side, k in ((0, pegs[i]), (1, holes[j])):
                shapes: dict[Shape, float] = {}
                for label, p in marginal(joint, side).items():
                    shapes[label[0]] = shapes.get(label[0], 0.0) + p  # type: ignore[index]
                shape = max(shapes, key=lambda sh: (shapes[sh], sh.value))
                label = max((pair[side] for pair in joint if pair[side][0] is shape),
                            key=lambda lab: (sum(p for pr, p in joint.items() if pr[side] == lab), lab[1]))
                group = _IDENTITY_GROUP[drafts[k].category]
                suffix = group.split("_")[0]
                dist = {f"{sh.value} {suffix}": shapes.get(sh, 0.0) for sh in _PEG_SHAPES}
                placed = self._as_label(drafts[k], measured[k], shape, label[1])
                out[k] = placed.model_copy(update={"groups": {**drafts[k].groups, group: dist}})
        return out

    def _pair_gears_and_shafts(self, drafts: list[Instance], measured: Sequence[Measured],
                               busy: set[int]) -> list[Instance]:
        """Gears and the shafts they fit read their sizes jointly (:mod:`.context`); ``busy`` are the indices of
        gears already mounted and of the parts they are mounted on. Only sizes change."""
        kinds = {k: perceived_part(d).kind for k, d in enumerate(drafts)}
        gears = [k for k, kind in kinds.items() if kind is PartKind.GEAR and k not in busy]
        shafts = [k for k, kind in kinds.items() if kind is PartKind.SHAFT and k not in busy]
        readings = {k: self.calibration.size_probs(kinds[k], perceived_part(drafts[k]).shape, measured[k],
                                                   self.size_temperature_mm) for k in (*gears, *shafts)}
        parts = {(k, label): perceived_part(drafts[k].model_copy(update={"size_mm": label[0], "stub_mm": label[1]}))
                 for k in (*gears, *shafts) for label in readings[k]}

        def fit(i: int, j: int, a: tuple[float, float | None], b: tuple[float, float | None]) -> bool:
            return fits(parts[(gears[i], a)], parts[(shafts[j], b)], tolerance_mm=PERCEIVED_SIZE_TOLERANCE_MM)

        matched = pair_readings([readings[k] for k in gears], [readings[k] for k in shafts], fit,
                                prior_nats=self.pairing_prior_nats)
        out = list(drafts)
        for i, (j, joint) in matched.items():
            (a, b) = max(joint, key=lambda pair: (joint[pair], pair[0][0], pair[1][0]))
            for k, (size, stub) in ((gears[i], a), (shafts[j], b)):
                stub = stub if perceived_part(drafts[k]).shape is Shape.HUB_GEAR else None
                out[k] = drafts[k].model_copy(update={"size_mm": size, "stub_mm": stub})
        return out

    def _shape_size_reading(self, inst: Instance, m: Measured) -> dict[tuple[Shape, float], float]:
        """A peg's or hole's joint (shape, size) distribution: identity probability times size probability."""
        kind = perceived_part(inst).kind
        dist = inst.groups[_IDENTITY_GROUP[inst.category]]
        out: dict[tuple[Shape, float], float] = {}
        for label, p in dist.items():
            shape = Shape(label.split()[0])
            for (size, _), q in self.calibration.size_probs(kind, shape, m, self.size_temperature_mm).items():
                if p * q > 0.0:
                    out[(shape, size)] = p * q
        return out

    def _as_label(self, inst: Instance, m: Measured, shape: Shape, size: float) -> Instance:
        """The instance read as a peg or hole of this shape and size, its yaw measured as that shape."""
        return self._geometry(_read_as(inst, shape, size), m).model_copy(update={"size_mm": size})

    def _draft(self, frame: RGBDFrame, det: Detection, m: Measured, sem: Semantics) -> Instance:
        rows, cols = np.nonzero(det.mask)
        box = (float(cols.min()), float(rows.min()), float(cols.max()) + 1.0, float(rows.max()) + 1.0)
        unnamed = Instance(id="unnamed", category=det.category, category_prior=dict(det.category_prior),
                           score=float(min(1.0, max(0.0, det.score))), box_px=box,
                           pose=Pose(x_m=round(m.x_mm / 1000.0, 4), y_m=round(m.y_mm / 1000.0, 4)),
                           groups=sem.groups, logits=sem.logits, embedding=list(sem.embedding))
        if det.category is Category.GRIPPER:
            return unnamed.model_copy(update={"pose": unnamed.pose.model_copy(
                update={"z_m": round(m.bottom_mm / 1000.0, 4)})})
        return self._geometry(unnamed, m)

    def _geometry(self, inst: Instance, m: Measured) -> Instance:
        """Size (snapped to the catalogue entries of the instance's argmax shape), stub and yaw from depth."""
        base = perceived_part(inst)
        size, stub = self.calibration.snap(base.kind, base.shape, m)
        period = SYMMETRY_DEG.get(base.shape)
        yaw = round(m.yaw_deg(period), 1) if period is not None else 0.0
        return inst.model_copy(update={
            "size_mm": size, "stub_mm": stub if base.shape is Shape.HUB_GEAR else None,
            "pose": inst.pose.model_copy(update={"yaw_deg": yaw}),
        })


def _read_as(inst: Instance, shape: Shape, size: float) -> Instance:
    """A peg or hole read surely as this shape and size (everything else as it was)."""
    group = _IDENTITY_GROUP[inst.category]
    suffix = group.split("_")[0]
    dist = {label: (1.0 if label == f"{shape.value} {suffix}" else 0.0) for label in SEMANTIC_GROUPS[group].labels}
    return inst.model_copy(update={"groups": {**inst.groups, group: dist}, "size_mm": size})


INFERRED_CONFIDENCE = 0.95
"""Probability given to the labels of an inferred (not detected) instance."""


def hidden_shaft(gear: Instance) -> Instance:
    """The shaft a gear is inferred to stand on when depth shows it at collar height with nothing seen under it.

    It is marked as inferred by ``score`` 0 (a detection always scores above the detector's threshold), stands at
    the gear's centre on the table, carries the gear's box, and its size is the gear's bore less the fit
    clearance. Its labels are the geometry's conclusion at :data:`INFERRED_CONFIDENCE`: a circle peg with a gear
    shaft, occluded, free.
    """
    def dist(group: str, label: str) -> dict[str, float]:
        labels = SEMANTIC_GROUPS[group].labels
        rest = (1.0 - INFERRED_CONFIDENCE) / (len(labels) - 1)
        return {lab: (INFERRED_CONFIDENCE if lab == label else rest) for lab in labels}

    size = None if gear.size_mm is None else round(max(1.0, gear.size_mm - CLEARANCE_MM), 2)
    return Instance(
        id="unnamed", category=Category.PEG, category_prior={}, score=0.0, box_px=gear.box_px,
        pose=Pose(x_m=gear.pose.x_m, y_m=gear.pose.y_m, z_m=0.0), size_mm=size,
        groups={"peg_identity": dist("peg_identity", "circle peg"),
                "visibility": dist("visibility", "occluded"),
                "graspable": dist("graspable", "free"),
                "gear_shaft_exist": dist("gear_shaft_exist", "with gear shaft")},
    )
