"""Learned perception on renders of a reporting suite: Table IV, detector AP, the Observation against the truth,
and perception time per scene on this machine.

    .venv/bin/python benchmarks/bench_perception.py [--suite bench100] [--limit N] \\
        [--json benchmarks/results/perception_bench100.json] [--figures benchmarks/results/figures/perception]

The suite's scenes are rendered with the cell's own look (no domain randomisation; depth noise seeded by the
suite seed and the scene index) into the user cache, once. Nothing here trains or selects anything: the weights
are the shipped ones, fitted on the perception train split and selected on its val split.

- **Table IV**: per-group accuracy and mean GT-signed margin of the semantic model, pretrained and fine-tuned,
  on the renderer's masks and categories (the semantic stage in isolation, as the paper's table), beside the
  paper's numbers; confusion matrices and a t-SNE of the gripper-occupancy embeddings as PNG.
- **Detector**: COCO mask AP, AP50 and AP50 per category of ``maskrcnn``, on this suite and on val.
- **Observation**: for ``maskrcnn`` and for the ``masks`` oracle detector, the fraction of scene parts matched
  by the evaluation's association, hallucinated instances, label accuracy per group after association, size
  accuracy, and ``rests_on`` / ``mounted_on`` precision and recall.
- **Time**: per scene, the render, and perception with each detector (render excluded), measured in one run on
  the same frames, with the torch thread count recorded.
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import time
from collections import Counter
from pathlib import Path
from typing import Any

import torch

from pegboard.evaluation.association import associate
from pegboard.io import atomic_write_text, user_cache_dir
from pegboard.model import Observation, PartKind, Scene
from pegboard.perception.learned.detector import MaskRCNNDetector
from pegboard.perception.learned.pipeline import FramePerception, SizeCalibration
from pegboard.perception.learned.semantic import SemanticModel
from pegboard.perception.oracle import truth_detections
from pegboard.perception.standin import true_labels
from pegboard.perception.training.data import read_sample, render_split, sample_paths
from pegboard.perception.training.detector import evaluate_detector
from pegboard.perception.training.semantic import evaluate_semantic, plot_semantic
from pegboard.provenance import manifest
from pegboard.scenes.suites import SUITES, load_suite

TABLE_IV_GROUPS = ("visibility", "graspable", "rotation", "occupancy")
PAPER_TABLE_IV = {
    # group: (pretrained accuracy, pretrained margin, fine-tuned accuracy, fine-tuned margin)
    "visibility": (0.863, 0.827, 0.995, 3.642),
    "graspable": (0.730, 0.257, 1.000, 4.821),
    "rotation": (0.137, -0.692, 0.966, 3.554),
    "occupancy": (0.200, -1.332, 1.000, 4.885),
}


def _relations(obs: Observation, scene: Scene, ids: dict[str, str]) -> dict[str, Counter[str]]:
    """True/false positives and false negatives of rests_on and mounted_on, in scene part ids."""
    out: dict[str, Counter[str]] = {"rests_on": Counter(), "mounted_on": Counter()}
    for rel in out:
        truth = {(p.id, getattr(p, rel)) for p in scene.parts if getattr(p, rel)}
        seen = {(ids.get(i.id), ids.get(getattr(i, rel))) for i in obs.instances if getattr(i, rel)}
        out[rel]["tp"] += len(truth & seen)
        out[rel]["fp"] += len(seen - truth)
        out[rel]["fn"] += len(truth - seen)
    return out


def _observation_scores(obs: Observation, scene: Scene, acc: dict[str, Any]) -> None:
    ids = associate(obs, scene)
    parts = {p.id: p for p in scene.parts}
    acc["parts"] += len(scene.parts)
    acc["instances"] += len(obs.instances)
    acc["matched"] += len(ids)
    for inst in obs.instances:
        pid = ids.get(inst.id)
        if pid is None:
            continue
        part = parts[pid]
        truth = true_labels(scene, part)
        for group, label in truth.items():
            if group in inst.groups:
                acc["groups"].setdefault(group, Counter())[inst.label(group) == label] += 1
        if part.kind is not PartKind.GRIPPER:
            acc["size"][inst.size_mm is not None and abs(inst.size_mm - part.nominal_mm) < 0.01] += 1
    for rel, counts in _relations(obs, scene, ids).items():
        acc["relations"][rel].update(counts)


def _summary(acc: dict[str, Any]) -> dict[str, Any]:
    def rate(c: Counter[bool]) -> float | None:
        n = c[True] + c[False]
        return round(c[True] / n, 4) if n else None

    rel = {}
    for name, c in acc["relations"].items():
        p = c["tp"] / (c["tp"] + c["fp"]) if c["tp"] + c["fp"] else None
        r = c["tp"] / (c["tp"] + c["fn"]) if c["tp"] + c["fn"] else None
        rel[name] = {"tp": c["tp"], "fp": c["fp"], "fn": c["fn"], "precision": None if p is None else round(p, 4),
                     "recall": None if r is None else round(r, 4)}
    return {"parts": acc["parts"], "instances": acc["instances"], "matched": acc["matched"],
            "part_recall": round(acc["matched"] / max(1, acc["parts"]), 4),
            "unmatched_instances": acc["instances"] - acc["matched"],
            "group_accuracy": {g: rate(c) for g, c in sorted(acc["groups"].items())},
            "size_accuracy": rate(acc["size"]), "relations": rel}


def _new_acc() -> dict[str, Any]:
    return {"parts": 0, "instances": 0, "matched": 0, "groups": {}, "size": Counter(),
            "relations": {"rests_on": Counter(), "mounted_on": Counter()}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="bench100")
    parser.add_argument("--limit", type=int, default=None, help="first N scenes only")
    parser.add_argument("--data", type=Path, default=user_cache_dir() / "perception" / "data")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--figures", type=Path, default=None)
    parser.add_argument("--timing-only", action="store_true",
                        help="only time perception per scene (maskrcnn beside masks, render apart); for a quiet "
                             "machine, written to --json on its own")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if args.suite not in SUITES:
        parser.error(f"unknown suite {args.suite!r}; known: {', '.join(SUITES)}")
    suite = load_suite(args.suite)
    scenes = suite.scenes[: args.limit] if args.limit else suite.scenes
    t_render0 = time.perf_counter()
    paths = render_split(args.data, args.suite, scenes, randomise=False, seed=suite.seed)
    render_cached_s = time.perf_counter() - t_render0

    detector = MaskRCNNDetector.load()
    finetuned = SemanticModel.load(stage="finetuned")
    pretrained = SemanticModel.load(stage="pretrained")
    calibration = SizeCalibration.load()

    if not args.timing_only:
        table_iv = {"finetuned": evaluate_semantic(finetuned, paths),
                    "pretrained": evaluate_semantic(pretrained, paths)}
        figures = [str(p) for p in plot_semantic({"fine-tuned": finetuned, "pretrained": pretrained}, paths,
                                                 args.figures)] if args.figures else []
        det_suite = evaluate_detector(detector, paths)
        det_val = evaluate_detector(detector, sample_paths(args.data, "val")) if sample_paths(args.data, "val") \
            else None

    by_id = {s.id: s for s in scenes}
    rows: list[dict[str, Any]] = []
    accs = {"maskrcnn": _new_acc(), "masks": _new_acc()}
    for acc in accs.values():
        acc["groups"] = {g: Counter() for g in ("peg_identity", "hole_identity", "gear_identity", "visibility",
                                                "graspable", "gear_shaft_exist", "rotation", "occupancy")}
    from pegboard.execution.render import ObservationRenderer

    with ObservationRenderer() as renderer:
        for path in paths:
            sample = read_sample(path)
            scene = by_id[sample.scene_id]
            t0 = time.perf_counter()
            render = renderer.render(scene, seed=0, alone_counts=False)
            render_s = time.perf_counter() - t0
            frame = sample.frame
            row: dict[str, Any] = {"scene": scene.id, "render_s": round(render_s, 3)}
            for name in ("maskrcnn", "masks"):
                t1 = time.perf_counter()
                dets: Any = (detector.detect(frame) if name == "maskrcnn" else
                             truth_detections(scene, sample.instance_map, [p.id for p in scene.parts]))
                obs = FramePerception(finetuned, calibration, f"learned:{name}:finetuned").observe(
                    frame, dets, scene_id=scene.id)
                row[f"{name}_s"] = round(time.perf_counter() - t1, 3)
                row[f"{name}_instances"] = len(obs.instances)
                _observation_scores(obs, scene, accs[name])
            del render
            rows.append(row)

    def med(key: str) -> float:
        return round(statistics.median(r[key] for r in rows), 3)

    timing = {"threads": torch.get_num_threads(), "render_s_median": med("render_s"),
              "maskrcnn_s_median": med("maskrcnn_s"), "masks_s_median": med("masks_s"),
              "maskrcnn_s_max": max(r["maskrcnn_s"] for r in rows),
              "maskrcnn_plus_render_s_median": round(statistics.median(r["maskrcnn_s"] + r["render_s"]
                                                                        for r in rows), 3),
              "render_cache_fill_s": round(render_cached_s, 1),
              "masks_over_maskrcnn": round(med("masks_s") / med("maskrcnn_s"), 3)}
    if args.timing_only:
        out = {"manifest": manifest({"suite": args.suite, "limit": args.limit, "timing_only": True},
                                    {"render_depth_noise": suite.seed}), "timing": timing, "scenes": rows}
        if args.json:
            atomic_write_text(args.json, json.dumps(out, indent=1) + "\n")
        print(json.dumps(timing, indent=1))
        return
    table = {g: {"paper_pretrained": PAPER_TABLE_IV[g][:2], "paper_finetuned": PAPER_TABLE_IV[g][2:],
                 **{stage: {k: table_iv[stage]["groups"].get(g, {}).get(k) for k in ("n", "accuracy", "margin")}
                    for stage in ("pretrained", "finetuned")}} for g in TABLE_IV_GROUPS}
    result = {
        "manifest": manifest({"suite": args.suite, "limit": args.limit}, {"render_depth_noise": suite.seed}),
        "table_iv": table, "semantic_all_groups": table_iv,
        "detector": {args.suite: det_suite, "val": det_val},
        "observation": {name: _summary(acc) for name, acc in accs.items()},
        "timing": timing, "figures": figures, "scenes": rows,
    }
    text = json.dumps(result, indent=1, default=str) + "\n"
    if args.json:
        atomic_write_text(args.json, text)
    print(json.dumps({"table_iv": table, "detector_ap50": det_suite.get("ap50"),
                      "observation": result["observation"], "timing": timing}, indent=1, default=str))


if __name__ == "__main__":
    main()
