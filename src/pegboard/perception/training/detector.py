"""Training and evaluation of the ``maskrcnn`` detector on rendered samples.

:func:`train_detector` fits :func:`~pegboard.perception.learned.detector.build_model` from scratch on
``data_root/train`` for a fixed number of steps, then measures mask AP on ``data_root/val`` with pycocotools and
writes the weights plus a metrics JSON next to them.

Reproducibility. Everything random is a function of the seed and the step: the sample order is a seeded
permutation per epoch, the flip of each sample is drawn from ``(seed, position)``, and torch's generator (used by
the RPN and RoI samplers) is reseeded at every step. A checkpoint in ``run_dir`` (model, optimiser, step, elapsed
time) is written every :data:`CHECKPOINT_EVERY_S` seconds and on Ctrl-C, and a later call resumes from it, so an
interrupted run ends with the same weights as an uninterrupted one (given the same thread count).
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import math
import os
import platform
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol, cast

import numpy as np
import torch
from pycocotools import mask as mask_utils  # type: ignore[import-untyped]
from pycocotools.coco import COCO  # type: ignore[import-untyped]
from pycocotools.cocoeval import COCOeval  # type: ignore[import-untyped]
from torch import Tensor

from pegboard.model import Category
from pegboard.model.frame import RGBDFrame
from pegboard.perception.learned.detector import (
    EVAL_SCORE_THRESHOLD,
    METRICS_FILE,
    Detection2D,
    MaskRCNNDetector,
    build_model,
    count_parameters,
    frame_tensor,
)
from pegboard.perception.training.data import CATEGORY_IDS, RenderSample, read_sample, sample_paths
from pegboard.provenance import cpu_info

log = logging.getLogger(__name__)

TRAIN_STEPS = 720
"""Optimiser steps of the shipped run (batch :data:`BATCH_SIZE`: about 2 epochs of the 700 train renders).
Chosen so that the whole ``pegboard train perception`` fits 90 minutes on 2 cores of the machines we have
(a step costs 4-5.5 s on one of their threads); the earlier 1800-step run needed a 3x faster CPU for that."""
BATCH_SIZE = 2
"""Full 640x480 frames per step."""
LEARNING_RATE = 1e-3
"""AdamW peak learning rate, reached after :data:`WARMUP_STEPS` and decayed to 0 on a cosine."""
WARMUP_STEPS = 60
"""Linear warm-up, 1/12 of the run."""
WEIGHT_DECAY = 1e-4
GRAD_CLIP_NORM = 5.0
FLIP_PROBABILITY = 0.5
"""Horizontal flips: the cell is left-right symmetric enough, a vertical flip would invert the camera tilt."""
CHECKPOINT_EVERY_S = 180.0
"""Seconds between checkpoints in ``run_dir``."""
CHECKPOINT_FILE = "detector_checkpoint.pt"
LOG_EVERY_STEPS = 100
"""Steps between log lines (for runs without a terminal to draw the progress bar on)."""
TIMING_FRAMES = 20
"""Validation frames timed for the inference figure in the metrics."""


class Detector(Protocol):
    """Anything with :meth:`MaskRCNNDetector.detect`'s signature (the oracle stand-ins in tests too)."""

    def detect(self, frame: RGBDFrame, *, score_threshold: float | None = None) -> list[Detection2D]:
        """Detections of ``frame``."""
        ...


def sample_targets(sample: RenderSample, *, flip: bool) -> tuple[Tensor, dict[str, Tensor]]:
    """The model input and torchvision target of one sample (optionally flipped left-right)."""
    image = frame_tensor(sample.frame.rgb, sample.frame.depth_mm)
    h, w = sample.instance_map.shape
    masks = np.zeros((len(sample.instances), h, w), dtype=np.uint8)
    boxes = np.zeros((len(sample.instances), 4), dtype=np.float32)
    labels = np.zeros(len(sample.instances), dtype=np.int64)
    for k, inst in enumerate(sample.instances):
        masks[k] = sample.mask(inst.index)
        boxes[k] = inst.box_px
        labels[k] = CATEGORY_IDS[inst.category]
    if flip:
        image = torch.flip(image, dims=[2])
        masks = masks[:, :, ::-1]
        boxes = np.stack([w - boxes[:, 2], boxes[:, 1], w - boxes[:, 0], boxes[:, 3]], axis=1)
    target = {"boxes": torch.from_numpy(np.ascontiguousarray(boxes)), "labels": torch.from_numpy(labels),
              "masks": torch.from_numpy(np.ascontiguousarray(masks))}
    return image, target


def _batch_positions(step: int, batch_size: int) -> range:
    return range(step * batch_size, (step + 1) * batch_size)


def _sample_at(position: int, n: int, seed: int) -> tuple[int, bool]:
    """Which sample (and whether flipped) the ``position``-th draw of the run uses."""
    epoch, offset = divmod(position, n)
    order = np.random.default_rng([seed, epoch]).permutation(n)
    flip = bool(np.random.default_rng([seed, 1_000_003, position]).random() < FLIP_PROBABILITY)
    return int(order[offset]), flip


def _learning_rate(step: int, steps: int) -> float:
    if step < WARMUP_STEPS:
        return LEARNING_RATE * (step + 1) / WARMUP_STEPS
    progress = (step - WARMUP_STEPS) / max(1, steps - WARMUP_STEPS)
    return LEARNING_RATE * 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))


def _save_atomic(obj: dict[str, Any], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def train_detector(data_root: Path, out_path: Path, *, seed: int = 0, run_dir: Path, budget_s: float,
                   progress: bool = True, threads: int | None = None, steps: int = TRAIN_STEPS,
                   batch_size: int = BATCH_SIZE, max_steps_this_run: int | None = None) -> dict[str, Any]:
    """Train the detector on ``data_root/train``, write weights to ``out_path`` and metrics next to them.

    ``budget_s`` caps the wall time (resumed time included); a run that hits it stops early, still writes its
    weights and records ``budget_hit``. ``threads`` sets torch's intra-op threads for the run (default: leave
    torch's setting). ``max_steps_this_run`` stops after that many steps with only the checkpoint written (what
    Ctrl-C does), returning ``{}``; the next call resumes. Returns the metrics dict.
    """
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    train_paths = sample_paths(Path(data_root), "train")
    val_paths = sample_paths(Path(data_root), "val")
    if not train_paths:
        raise FileNotFoundError(f"no training samples under {Path(data_root) / 'train'}")
    previous_threads = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        config = {"seed": seed, "steps": steps, "batch_size": batch_size, "train_samples": len(train_paths),
                  "learning_rate": LEARNING_RATE, "warmup_steps": WARMUP_STEPS}
        torch.manual_seed(seed)
        model = build_model()
        optimiser = torch.optim.AdamW(model.parameters(), lr=LEARNING_RATE, weight_decay=WEIGHT_DECAY)
        ckpt_path = Path(run_dir) / CHECKPOINT_FILE
        step, elapsed_before = 0, 0.0
        if ckpt_path.is_file():
            ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=True)
            if ckpt["config"] != config:
                raise ValueError(f"{ckpt_path} is from another configuration ({ckpt['config']} != {config}); "
                                 "remove it or use another run_dir")
            model.load_state_dict(ckpt["model"])
            optimiser.load_state_dict(ckpt["optimiser"])
            step, elapsed_before = int(ckpt["step"]), float(ckpt["elapsed_s"])
            log.info("resuming detector training from %s at step %d", ckpt_path, step)
        start = time.monotonic()
        last_ckpt = start
        stop_at = steps if max_steps_this_run is None else min(steps, step + max_steps_this_run)
        budget_hit = False
        losses: list[float] = []

        def checkpoint() -> None:
            _save_atomic({"config": config, "model": model.state_dict(), "optimiser": optimiser.state_dict(),
                          "step": step, "elapsed_s": elapsed_before + time.monotonic() - start}, ckpt_path)

        model.train()
        columns = (TextColumn("[progress.description]{task.description}"), BarColumn(), MofNCompleteColumn(),
                   TextColumn("loss {task.fields[loss]}"), TimeElapsedColumn(), TimeRemainingColumn())
        try:
            with Progress(*columns, disable=not progress) as bar:
                task = bar.add_task("train detector", total=steps, completed=step, loss="-")
                while step < stop_at:
                    if elapsed_before + time.monotonic() - start > budget_s:
                        budget_hit = True
                        log.warning("detector training hit its budget of %.0f s at step %d/%d", budget_s, step, steps)
                        break
                    torch.manual_seed(seed * 1_000_003 + step)
                    images, targets = [], []
                    for pos in _batch_positions(step, batch_size):
                        idx, flip = _sample_at(pos, len(train_paths), seed)
                        image, target = sample_targets(read_sample(train_paths[idx]), flip=flip)
                        images.append(image)
                        targets.append(target)
                    for group in optimiser.param_groups:
                        group["lr"] = _learning_rate(step, steps)
                    loss_dict = model(images, targets)
                    # Python's sum, in the dict's order, as the shipped weights were trained (a stacked sum
                    # could round differently); the cast only tells the type checker it is a tensor.
                    loss = cast(torch.Tensor, sum(loss_dict.values()))
                    optimiser.zero_grad(set_to_none=True)
                    loss.backward()
                    torch.nn.utils.clip_grad_norm_(model.parameters(), GRAD_CLIP_NORM)
                    optimiser.step()
                    step += 1
                    losses.append(float(loss.detach()))
                    bar.update(task, completed=step, loss=f"{np.mean(losses[-50:]):.3f}")
                    if step % LOG_EVERY_STEPS == 0:
                        log.info("detector step %d/%d loss %.3f elapsed %.0f s", step, steps, np.mean(losses[-50:]),
                                 elapsed_before + time.monotonic() - start)
                    if time.monotonic() - last_ckpt > CHECKPOINT_EVERY_S:
                        checkpoint()
                        last_ckpt = time.monotonic()
        except KeyboardInterrupt:
            checkpoint()
            log.warning("detector training interrupted at step %d; checkpoint in %s", step, ckpt_path)
            raise
        checkpoint()
        if step < steps and not budget_hit:
            return {}
        wall_s = elapsed_before + time.monotonic() - start

        model.eval()
        out_path = Path(out_path)
        _save_atomic({"model": model.state_dict()}, out_path)
        detector = MaskRCNNDetector(model)
        metrics: dict[str, Any] = {
            "model": "maskrcnn (torchvision MaskRCNN, light RGB-D backbone, trained from scratch)",
            "seed": seed, "steps": steps, "steps_done": step, "batch_size": batch_size, "budget_s": budget_s,
            "budget_hit": budget_hit, "train_wall_s": round(wall_s, 1), "threads": torch.get_num_threads(),
            "data_root": str(data_root), "train_samples": len(train_paths), "val_samples": len(val_paths),
            "final_loss_mean_last_50": round(float(np.mean(losses[-50:])), 4) if losses else None,
            "params": count_parameters(model), "file_bytes": out_path.stat().st_size,
            "machine": platform.processor() or platform.machine(), "cpu": cpu_info(),
        }
        if val_paths:
            metrics["val"] = evaluate_detector(detector, val_paths, progress=progress)
            metrics["inference_ms_per_frame"] = metrics["val"]["inference_ms_median"]
        out_path.with_name(METRICS_FILE).write_text(json.dumps(metrics, indent=2) + "\n")
        return metrics
    finally:
        torch.set_num_threads(previous_threads)


def evaluate_detector(detector: Detector, paths: Sequence[Path], *, progress: bool = False) -> dict[str, Any]:
    """Mask AP of ``detector`` on the samples at ``paths`` (COCO segm: AP@[.5:.95], AP50, per category), plus
    the median inference time per frame at the current torch thread count."""
    from rich.progress import Progress

    gts: list[list[tuple[np.ndarray, Category]]] = []
    preds: list[list[Detection2D]] = []
    times_ms: list[float] = []
    with Progress(disable=not progress) as bar:
        task = bar.add_task("evaluate detector", total=len(paths))
        for k, path in enumerate(paths):
            sample = read_sample(path)
            gts.append([(sample.mask(i.index), i.category) for i in sample.instances])
            t0 = time.perf_counter()
            preds.append(detector.detect(sample.frame, score_threshold=EVAL_SCORE_THRESHOLD))
            if k < TIMING_FRAMES:
                times_ms.append(1000.0 * (time.perf_counter() - t0))
            bar.advance(task)
    out = mask_ap(gts, preds)
    out["images"] = len(paths)
    out["inference_ms_median"] = round(float(np.median(times_ms)), 1) if times_ms else None
    out["inference_threads"] = torch.get_num_threads()
    return out


def _rle(mask: np.ndarray) -> dict[str, Any]:
    rle: dict[str, Any] = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    return rle


def mask_ap(gts: Sequence[Sequence[tuple[np.ndarray, Category]]],
            preds: Sequence[Sequence[Detection2D]]) -> dict[str, Any]:
    """COCO mask AP of predictions against ground truth, one list per image (pycocotools, iouType "segm")."""
    if len(gts) != len(preds):
        raise ValueError(f"mask_ap: {len(gts)} ground-truth images but {len(preds)} prediction lists")
    cats = sorted(CATEGORY_IDS.items(), key=lambda kv: kv[1])
    images: list[dict[str, Any]] = []
    annotations: list[dict[str, Any]] = []
    results: list[dict[str, Any]] = []
    for img_id, (gt, pred) in enumerate(zip(gts, preds, strict=True), start=1):
        shape = gt[0][0].shape if gt else (pred[0].mask.shape if pred else (1, 1))
        images.append({"id": img_id, "height": int(shape[0]), "width": int(shape[1])})
        for mask, category in gt:
            rle = _rle(mask)
            x, y, w, h = mask_utils.toBbox(rle).tolist()
            annotations.append({"id": len(annotations) + 1, "image_id": img_id, "category_id": CATEGORY_IDS[category],
                                "segmentation": rle, "area": float(mask_utils.area(rle)), "bbox": [x, y, w, h],
                                "iscrowd": 0})
        for det in pred:
            results.append({"image_id": img_id, "category_id": CATEGORY_IDS[det.category],
                            "segmentation": _rle(det.mask), "score": float(det.score)})
    out: dict[str, Any] = {"instances": len(annotations), "detections": len(results)}
    if not annotations:
        raise ValueError("mask_ap: no ground-truth instances to score against")
    with contextlib.redirect_stdout(io.StringIO()):
        coco_gt = COCO()
        coco_gt.dataset = {"images": images, "annotations": annotations,
                           "categories": [{"id": i, "name": c.value} for c, i in cats]}
        coco_gt.createIndex()
        if not results:
            return {**out, "ap": 0.0, "ap50": 0.0, "ap50_per_category": {c.value: 0.0 for c, _ in cats},
                    "ap_per_category": {c.value: 0.0 for c, _ in cats}}
        coco_dt = coco_gt.loadRes(results)
        ev = COCOeval(coco_gt, coco_dt, iouType="segm")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    precision = ev.eval["precision"]  # [IoU thresholds, recall, category, area range, max dets]
    per50: dict[str, float | None] = {}
    per_all: dict[str, float | None] = {}
    for k, cat_id in enumerate(ev.params.catIds):
        name = next(c.value for c, i in cats if i == cat_id)
        p50 = precision[0, :, k, 0, -1]
        pall = precision[:, :, k, 0, -1]
        per50[name] = round(float(p50[p50 > -1].mean()), 4) if (p50 > -1).any() else None
        per_all[name] = round(float(pall[pall > -1].mean()), 4) if (pall > -1).any() else None
    return {**out, "ap": round(float(ev.stats[0]), 4), "ap50": round(float(ev.stats[1]), 4),
            "ap50_per_category": per50, "ap_per_category": per_all}
