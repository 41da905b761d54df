"""Plain functions behind the stage-S command line (the CLI wires them; they print nothing)."""

from __future__ import annotations

import hashlib
import logging
from dataclasses import replace
from pathlib import Path

from pegboard.planning.augment.dataset import LEARNED_PROFILE, Observer
from pegboard.planning.augment.features import FeatureKind
from pegboard.planning.augment.network import METRICS_FILE, WEIGHTS_FILE, JSTransModel, shipped_model_dir, write_json
from pegboard.planning.augment.training import LEARNED_TRAIN_SEEDS, TrainConfig, evaluate, observations_needed, train

LOG = logging.getLogger(__name__)

PAPER_TABLE_V_S0: dict[str, object] = {
    "micro_f1": 0.935,
    "macro_f1": 0.926,
    "per_action": {
        "release": {"tp": 78, "tn": 432, "fp": 0, "fn": 0},
        "remove": {"tp": 50, "tn": 454, "fp": 6, "fn": 0},
        "align": {"tp": 46, "tn": 446, "fp": 0, "fn": 18},
    },
}
"""The paper's S0 (A0) row of the A3 table, for side-by-side reports."""


def train_jstrans(
    out_dir: Path | None = None, *, seed: int = 0, feature_kind: str = "js", eval_suite: str = "bench100",
    perception: str = "finetuned", observer: Observer | None = None, progress: bool = True,
) -> dict[str, object]:
    """``pegboard train jstrans``: train with a fixed seed, write the checkpoint and a Table-V metrics file.

    With the defaults this reproduces the shipped checkpoint in ``pegboard/data/models/jstrans``. ``perception``
    is the stand-in's profile (``finetuned``, ``pretrained``) or ``learned`` (perception from pixels, with
    :data:`LEARNED_TRAIN_SEEDS`; the only one whose observations carry image embeddings, so A3.1's
    ``embedding`` features need it). Returns the metrics (also written to ``metrics.json`` beside the weights).
    ``observer`` shares observations with other runs under the same perception.
    """
    kind = FeatureKind(feature_kind)
    if kind is FeatureKind.EMBEDDING and perception != LEARNED_PROFILE:
        raise ValueError("embedding features (A3.1) need perception with an image encoder: use perception "
                         f"{LEARNED_PROFILE!r}")
    directory = out_dir or shipped_model_dir()
    cfg = TrainConfig(seed=seed, feature_kind=kind, perception_profile=perception)
    if perception == LEARNED_PROFILE:
        cfg = replace(cfg, train_seeds=LEARNED_TRAIN_SEEDS)
    observer = observer or Observer(perception)
    if observer.profile != perception:
        raise ValueError(f"observer perceives {observer.profile!r}, not {perception!r}")
    if perception == LEARNED_PROFILE:  # about a second per (scene, seed): observe everything first, with a bar
        observer.prefetch(observations_needed(cfg, eval_suite), progress=progress)
    model = train(cfg, observer)
    model.save(directory)
    metrics = evaluate(model, eval_suite, observer=observer)
    metrics["paper_s0"] = PAPER_TABLE_V_S0
    metrics["weights_sha256"] = hashlib.sha256((directory / WEIGHTS_FILE).read_bytes()).hexdigest()
    write_json(directory / METRICS_FILE, metrics)
    LOG.info("JS-Trans checkpoint written to %s (micro-F1 %.3f)", directory, metrics["micro_f1"])
    return metrics


def evaluate_jstrans(model_dir: Path | None = None, suite: str = "bench100", seed: int = 0) -> dict[str, object]:
    """``pegboard eval jstrans``: Table-V metrics of a checkpoint on a suite's goal pairs."""
    model = JSTransModel.load(model_dir or shipped_model_dir())
    return evaluate(model, suite, seed)
