"""Fit the size calibration of learned perception: measured widths per catalogue entry on train renders.

Depth measures a part's top-face width and its whole outline's width (:mod:`pegboard.perception.learned.geometry`),
both a little under the CAD width (the top band and the robust extents trim the edges), and the outer width of a
hole fixture or a gear says nothing direct about its bore. The calibration records, per catalogue entry, the
median of both widths over the train split's instances, measured on the renderer's masks; at run time a measured
instance snaps to the nearest entry of its perceived kind and shape. Only ``train`` renders are read.
"""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pegboard.io import atomic_write_text
from pegboard.model import PartKind, Scene
from pegboard.perception.learned.geometry import filtered_depth_m, measure
from pegboard.perception.training.data import read_sample
from pegboard.scenes.catalogue import CATALOGUE


def fit_size_calibration(paths: Sequence[Path], scenes: Sequence[Scene], out_path: Path) -> dict[str, object]:
    """Measure every labelled, non-gripper instance of ``paths`` (train samples of ``scenes``) and write the
    per-entry medians to ``out_path``; returns the written document."""
    by_scene = {s.id: s for s in scenes}
    widths: dict[str, list[tuple[float, float]]] = defaultdict(list)
    for path in paths:
        sample = read_sample(path)
        scene = by_scene.get(sample.scene_id)
        if scene is None:
            raise ValueError(f"{path}: scene {sample.scene_id} is not among the scenes given")
        parts = {p.id: p for p in scene.parts}
        depth = filtered_depth_m(sample.frame)
        for inst in sample.instances:
            part = parts[inst.part_id]
            if part.kind is PartKind.GRIPPER or part.catalogue_id not in CATALOGUE:
                continue
            m = measure(sample.frame, depth, sample.mask(inst.index))
            if m is not None:
                widths[part.catalogue_id].append((m.top_width_mm, m.outer_width_mm))
    entries = []
    for cid in sorted(widths):
        e = CATALOGUE[cid]
        arr = np.asarray(widths[cid])
        entries.append({"catalogue_id": cid, "kind": e.kind.value, "shape": e.shape.value,
                        "nominal_mm": e.nominal_mm, "stub_mm": e.stub_mm, "samples": int(arr.shape[0]),
                        "top_width_mm": round(float(np.median(arr[:, 0])), 2),
                        "outer_width_mm": round(float(np.median(arr[:, 1])), 2)})
    doc: dict[str, object] = {"split": "train", "scenes": len(paths), "entries": entries}
    atomic_write_text(out_path, json.dumps(doc, indent=1) + "\n")
    return doc
