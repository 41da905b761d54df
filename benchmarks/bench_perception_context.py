"""Choose the pairing prior of learned perception's peg/hole shape context on the val renders (never bench100).

    .venv/bin/python benchmarks/bench_perception_context.py [--data DIR] [--priors 0,1,2,3,5] [--limit N] \\
        [--json benchmarks/results/perception_context_val.json]

For each prior (0 = context off, :mod:`pegboard.perception.learned.context`), on every val render and with both
detectors (``maskrcnn`` and the ``masks`` oracle), the Observation is built and scored against the val scene:
peg identity accuracy after association, and pair selection (``select_pairs`` on the scene's instruction) as
goal pairs found, spurious pairs and scenes whose selection is exactly right. The val split is the perception
model-selection split (:mod:`pegboard.perception.training.data`); it must have been rendered
(``pegboard train perception`` does it, into ``--data``).
"""

from __future__ import annotations

import argparse
import json
import logging
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pegboard.evaluation.association import associate
from pegboard.evaluation.metrics import selection_counts
from pegboard.io import atomic_write_text, user_cache_dir
from pegboard.perception.learned.detector import MaskRCNNDetector
from pegboard.perception.learned.pipeline import FramePerception, SizeCalibration
from pegboard.perception.learned.semantic import SemanticModel
from pegboard.perception.oracle import truth_detections
from pegboard.perception.standin import true_labels
from pegboard.perception.training.data import RenderSample, perception_scenes, read_sample, sample_paths
from pegboard.planning.decompose.instructions import PairSelectionError
from pegboard.planning.decompose.pairs import select_pairs
from pegboard.provenance import manifest


def _oracle_detections(sample: RenderSample, scene: Any) -> list[Any]:
    """The renderer's masks of the labelled instances, re-indexed for :func:`truth_detections`."""
    compact = np.full(sample.instance_map.shape, -1, dtype=np.int32)
    for n, inst in enumerate(sample.instances):
        compact[sample.mask(inst.index)] = n
    return truth_detections(scene, compact, [i.part_id for i in sample.instances])


def _score(obs: Any, scene: Any, acc: Counter[str]) -> None:
    ids = associate(obs, scene)
    parts = {p.id: p for p in scene.parts}
    for inst in obs.instances:
        if inst.id in ids and "peg_identity" in inst.groups:
            truth = true_labels(scene, parts[ids[inst.id]]).get("peg_identity")
            if truth is not None:
                acc["peg_correct" if inst.label("peg_identity") == truth else "peg_wrong"] += 1
    for rel in ("rests_on", "mounted_on"):
        true_pairs = {(p.id, getattr(p, rel)) for p in scene.parts if getattr(p, rel)}
        seen = {(ids.get(i.id), ids.get(getattr(i, rel))) for i in obs.instances if getattr(i, rel)}
        acc[f"{rel}_tp"] += len(true_pairs & seen)
        acc[f"{rel}_fp"] += len(seen - true_pairs)
        acc[f"{rel}_fn"] += len(true_pairs - seen)
    try:
        pairs = select_pairs(obs, scene.task.instruction)
    except PairSelectionError:
        pairs = []
        acc["no_pair_selected"] += 1
    combos = [(ids.get(p.male, p.male), ids.get(p.female, p.female)) for p in pairs]
    correct, _, over = selection_counts(scene, combos)
    acc["goal_pairs"] += len(scene.goal_pairs)
    acc["found"] += correct
    acc["spurious"] += over
    acc["scenes"] += 1
    acc["scenes_exact"] += int(correct == len(scene.goal_pairs) and over == 0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=user_cache_dir() / "perception" / "data")
    parser.add_argument("--priors", default="0,1,2,3,5", help="pairing priors in nats (comma-separated)")
    parser.add_argument("--temperatures", default="2", help="size temperatures in mm (comma-separated)")
    parser.add_argument("--limit", type=int, default=None)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--json", type=Path, default=Path(__file__).parent / "results" / "perception_context_val.json")
    args = parser.parse_args()
    logging.disable(logging.WARNING)
    torch.set_num_threads(args.threads)
    priors = [float(x) for x in args.priors.split(",")]
    temperatures = [float(x) for x in args.temperatures.split(",")]
    paths = sample_paths(args.data, "val")[: args.limit]
    if not paths:
        raise SystemExit(f"{args.data}: no val renders (run `pegboard train perception --data {args.data}`)")
    scenes = {s.id: s for s in perception_scenes("val", len(sample_paths(args.data, "val")))}
    semantic, calibration, detector = SemanticModel.load(), SizeCalibration.load(), MaskRCNNDetector.load()
    acc: dict[tuple[str, float, float], Counter[str]] = {}
    for path in paths:
        sample = read_sample(path)
        scene = scenes[sample.scene_id]
        detections = {"maskrcnn": detector.detect(sample.frame), "masks": _oracle_detections(sample, scene)}
        for name, dets in detections.items():
            for prior in priors:
                for temp in temperatures if prior > 0 else temperatures[:1]:
                    perception = FramePerception(semantic, calibration, f"learned:{name}:finetuned",
                                                 pairing_prior_nats=prior, size_temperature_mm=temp)
                    obs = perception.observe(sample.frame, dets, scene_id=scene.id)
                    _score(obs, scene, acc.setdefault((name, prior, temp), Counter()))
    rows = []
    for (name, prior, temp), c in sorted(acc.items()):
        pegs = c["peg_correct"] + c["peg_wrong"]
        rows.append({"detector": name, "pairing_prior_nats": prior, "size_temperature_mm": temp, **dict(c),
                     "peg_identity_accuracy": round(c["peg_correct"] / pegs, 4) if pegs else None})
        print(f"{name:8s} prior {prior:4.1f} T {temp:3.1f}: peg identity {rows[-1]['peg_identity_accuracy']}, "
              f"goal pairs found {c['found']}/{c['goal_pairs']}, spurious {c['spurious']}, "
              f"exact scenes {c['scenes_exact']}/{c['scenes']}; rests_on tp/fp/fn {c['rests_on_tp']}/"
              f"{c['rests_on_fp']}/{c['rests_on_fn']}, mounted_on {c['mounted_on_tp']}/{c['mounted_on_fp']}/"
              f"{c['mounted_on_fn']}")
    out = {"manifest": manifest({"split": "val", "priors": priors, "temperatures": temperatures,
                                 "limit": args.limit}, {}), "rows": rows}
    atomic_write_text(args.json, json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
