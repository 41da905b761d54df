"""``pegboard train perception``: everything learned perception ships, from rendering to weights, one seed.

Steps, each resumable (finished renders and training checkpoints are kept in ``data_root`` and ``run_dir``):

1. render the perception ``train`` and ``val`` splits (:mod:`pegboard.perception.training.data`), after checking
   that no reporting scene, nor a copy of one, is among them (with ``jobs=2`` in two processes);
2. fit the size calibration on ``train`` (:mod:`pegboard.perception.training.calibration`; with ``jobs=2`` in
   the worker, before the CLIP model);
3. train the Mask R-CNN detector (:func:`pegboard.perception.training.detector.train_detector`);
4. train the CLIP semantic model, generic stage then domain fine-tuning
   (:func:`pegboard.perception.training.semantic.train_semantic`).

Steps 3 and 4 are independent (both read the renders, neither reads the other's output), so with ``jobs=2``
they run side by side, the CLIP model in a spawned worker process, one torch thread each unless ``threads``
says otherwise. One thread per training is also how the shipped weights were trained: torch's CPU kernels
give bit-identical results for a fixed thread count, whether the other training runs beside them or not.

The outputs go to ``out_dir`` (the shipped copy is ``pegboard/data/models/perception``), with a summary
``training.json`` of the wall time of each step next to each component's own metrics file.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

from pegboard.io import atomic_write_text
from pegboard.perception.training.beside import run_beside
from pegboard.perception.training.data import (
    PERCEPTION_TRAIN_SEED,
    PERCEPTION_VAL_SEED,
    check_disjoint,
    perception_scenes,
    render_split,
)
from pegboard.provenance import cpu_info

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
                     jobs: int = 1, progress: bool = True) -> dict[str, Any]:
    """Render, calibrate and train (see the module docstring); returns the summary written to ``out_dir``."""
    import shutil

    from pegboard.perception.learned.semantic import CONFIG_FILE, models_dir
    from pegboard.perception.training.calibration import fit_size_calibration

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
                               progress=progress, jobs=jobs)
    render_split(data_root, "val", val_scenes, randomise=True, seed=PERCEPTION_VAL_SEED, progress=progress,
                 jobs=jobs)
    timings["render_s"] = round(time.monotonic() - t0, 1)
    calibration = partial(fit_size_calibration, train_paths, train_scenes, out_dir / "size_calibration.json")
    detector, semantic, model_timings = train_models(data_root, out_dir, run_dir, seed=seed, threads=threads,
                                                     jobs=jobs, progress=progress, calibration=calibration)
    timings.update(model_timings)
    timings["total_s"] = round(time.monotonic() - t0, 1)
    summary = {"seed": seed, "train_scenes": TRAIN_SCENES, "val_scenes": VAL_SCENES, "jobs": jobs,
               "threads": threads, "wall": timings, "cpu": cpu_info(), "detector": detector, "semantic": semantic}
    atomic_write_text(out_dir / SUMMARY_FILE, json.dumps(summary, indent=1, default=str) + "\n")
    return summary


def train_models(data_root: Path, out_dir: Path, run_dir: Path, *, seed: int, threads: int | None, jobs: int,
                 progress: bool = True, detector_options: dict[str, Any] | None = None,
                 semantic_options: dict[str, Any] | None = None,
                 calibration: Callable[[], Any] | None = None) -> tuple[dict[str, Any], dict[str, Any],
                                                                        dict[str, float]]:
    """Train the detector and the CLIP model on ``data_root``'s renders into ``out_dir``.

    ``jobs=1`` trains one after the other in this process; ``jobs=2`` trains the CLIP model in a spawned
    worker while the detector trains here (with ``threads=None``, one torch thread each, so the two fill two
    cores). Either way both resume from ``run_dir``. ``detector_options`` and ``semantic_options`` pass extra
    keyword arguments (step counts) to the two trainings. ``calibration``, if given, runs first where the CLIP
    model trains (it is short, and the detector is the longer training). Returns both metrics dicts and the
    wall times.
    """
    from pegboard.perception.training.detector import train_detector
    from pegboard.perception.training.semantic import train_semantic

    if jobs not in (1, 2):
        raise ValueError(f"jobs={jobs}: the perception training runs 1 or 2 jobs (the detector and the CLIP model)")
    per_job_threads = 1 if jobs == 2 and threads is None else threads
    detector_job = partial(train_detector, data_root, out_dir / "detector.pt", seed=seed, run_dir=run_dir / "detector",
                           budget_s=DETECTOR_BUDGET_S, threads=per_job_threads, **(detector_options or {}))
    semantic_job = partial(train_semantic, data_root, out_dir / "semantic.pt", seed=seed,
                           run_dir=run_dir / "semantic", budget_s=SEMANTIC_BUDGET_S, threads=per_job_threads,
                           **(semantic_options or {}))
    t0 = time.monotonic()
    calibration_s = 0.0
    if jobs == 1:
        if calibration is not None:
            _, calibration_s = _timed(calibration)
        detector, detector_s = _timed(detector_job, progress=progress)
        semantic, semantic_s = _timed(semantic_job, progress=progress)
    else:
        # One worker runs its calls in order: the calibration, then the CLIP model.
        worker_calls = [partial(_timed, calibration)] if calibration is not None else []
        (detector, detector_s), done = run_beside([*worker_calls, partial(_timed, semantic_job, progress=False)],
                                                  partial(_timed, detector_job, progress=progress))
        if calibration is not None:
            calibration_s = done[0][1]
        semantic, semantic_s = done[-1]
    timings = {"calibration_s": round(calibration_s, 1), "detector_s": round(detector_s, 1),
               "semantic_s": round(semantic_s, 1),
               "models_s": round(time.monotonic() - t0, 1)}
    return detector, semantic, timings


def _timed(job: Callable[..., dict[str, Any]], **kwargs: Any) -> tuple[dict[str, Any], float]:
    """Run one training job; its metrics and wall seconds (module level, so a worker process can run it)."""
    t0 = time.monotonic()
    result = job(**kwargs)
    return result, time.monotonic() - t0
