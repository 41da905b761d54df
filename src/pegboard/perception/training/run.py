"""``pegboard train perception``: everything learned perception ships, from rendering to weights, one seed.

Steps, each resumable (finished renders and training checkpoints are kept in ``data_root`` and ``run_dir``):

1. render the perception ``train`` and ``val`` splits (:mod:`pegboard.perception.training.data`), after checking
   that no reporting scene, nor a copy of one, is among them;
2. fit the size calibration on ``train`` (:mod:`pegboard.perception.training.calibration`);
3. train the Mask R-CNN detector (:func:`pegboard.perception.training.detector.train_detector`);
4. train the CLIP semantic model, generic stage then domain fine-tuning
   (:func:`pegboard.perception.training.semantic.train_semantic`).

The outputs go to ``out_dir`` (the shipped copy is ``pegboard/data/models/perception``), with a summary
``training.json`` of the wall time of each step next to each component's own metrics file.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from pegboard.io import atomic_write_text
from pegboard.perception.training.data import (
    PERCEPTION_TRAIN_SEED,
    PERCEPTION_VAL_SEED,
    check_disjoint,
    perception_scenes,
    render_split,
)

TRAIN_SCENES = 700
VAL_SCENES = 120
DETECTOR_BUDGET_S = 90 * 60.0
SEMANTIC_BUDGET_S = 60 * 60.0
"""Safety caps on the two trainings, in wall seconds summed over resumes. Each training runs a fixed number of
steps; a cap that is hit stops it short and is recorded (``budget_hit``), and such weights are not the shipped
ones. The caps sit well above the shipped run on a contended 2-core machine (detector 53-74 min, CLIP 22-31 min)
so that a slow machine does not change the result, only the time."""
SUMMARY_FILE = "training.json"


def reporting_scenes() -> list[Any]:
    """Every scene of every frozen reporting suite (what no training set may contain)."""
    from pegboard.scenes.suites import FROZEN_SUITES, load_suite

    return [scene for name in FROZEN_SUITES for scene in load_suite(name).scenes]


def train_perception(out_dir: Path, *, data_root: Path, run_dir: Path, seed: int = 0, threads: int | None = None,
                     progress: bool = True) -> dict[str, Any]:
    """Render, calibrate and train (see the module docstring); returns the summary written to ``out_dir``."""
    import shutil

    from pegboard.perception.learned.semantic import CONFIG_FILE, models_dir
    from pegboard.perception.training.calibration import fit_size_calibration
    from pegboard.perception.training.detector import train_detector
    from pegboard.perception.training.semantic import train_semantic

    out_dir.mkdir(parents=True, exist_ok=True)
    # The CLIP model's architecture is package data, not a training output: the new weights go beside a copy.
    if (models_dir() / CONFIG_FILE).resolve() != (out_dir / CONFIG_FILE).resolve():
        shutil.copyfile(models_dir() / CONFIG_FILE, out_dir / CONFIG_FILE)
    timings: dict[str, float] = {}
    t0 = time.monotonic()
    train_scenes = perception_scenes("train", TRAIN_SCENES)
    val_scenes = perception_scenes("val", VAL_SCENES)
    check_disjoint([*train_scenes, *val_scenes], reporting_scenes())
    train_paths = render_split(data_root, "train", train_scenes, randomise=True, seed=PERCEPTION_TRAIN_SEED,
                               progress=progress)
    render_split(data_root, "val", val_scenes, randomise=True, seed=PERCEPTION_VAL_SEED, progress=progress)
    timings["render_s"] = round(time.monotonic() - t0, 1)
    t1 = time.monotonic()
    fit_size_calibration(train_paths, train_scenes, out_dir / "size_calibration.json")
    timings["calibration_s"] = round(time.monotonic() - t1, 1)
    t2 = time.monotonic()
    detector = train_detector(data_root, out_dir / "detector.pt", seed=seed, run_dir=run_dir / "detector",
                              budget_s=DETECTOR_BUDGET_S, progress=progress, threads=threads)
    timings["detector_s"] = round(time.monotonic() - t2, 1)
    t3 = time.monotonic()
    semantic = train_semantic(data_root, out_dir / "semantic.pt", seed=seed, run_dir=run_dir / "semantic",
                              budget_s=SEMANTIC_BUDGET_S, progress=progress, threads=threads)
    timings["semantic_s"] = round(time.monotonic() - t3, 1)
    timings["total_s"] = round(time.monotonic() - t0, 1)
    summary = {"seed": seed, "train_scenes": TRAIN_SCENES, "val_scenes": VAL_SCENES, "wall": timings,
               "detector": detector, "semantic": semantic}
    atomic_write_text(out_dir / SUMMARY_FILE, json.dumps(summary, indent=1, default=str) + "\n")
    return summary
