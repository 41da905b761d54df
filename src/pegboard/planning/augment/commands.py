"""Plain functions behind the stage-S command line (the CLI wires them; they print nothing)."""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

from pegboard.planning.augment.features import FeatureKind
from pegboard.planning.augment.network import METRICS_FILE, WEIGHTS_FILE, JSTransModel, shipped_model_dir, write_json
from pegboard.planning.augment.training import TrainConfig, evaluate, train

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
    out_dir: Path | None = None, *, seed: int = 0, feature_kind: str = "js", eval_suite: str = "bench100"
) -> dict[str, object]:
    """``pegboard train jstrans``: train with a fixed seed, write the checkpoint and a Table-V metrics file.

    With the defaults this reproduces the shipped checkpoint in ``pegboard/data/models/jstrans``. Returns the
    metrics (also written to ``metrics.json`` beside the weights).
    """
    directory = out_dir or shipped_model_dir()
    cfg = TrainConfig(seed=seed, feature_kind=FeatureKind(feature_kind))
    model = train(cfg)
    model.save(directory)
    metrics = evaluate(model, eval_suite)
    metrics["paper_s0"] = PAPER_TABLE_V_S0
    metrics["weights_sha256"] = hashlib.sha256((directory / WEIGHTS_FILE).read_bytes()).hexdigest()
    write_json(directory / METRICS_FILE, metrics)
    LOG.info("JS-Trans checkpoint written to %s (micro-F1 %.3f)", directory, metrics["micro_f1"])
    return metrics


def evaluate_jstrans(model_dir: Path | None = None, suite: str = "bench100", seed: int = 0) -> dict[str, object]:
    """``pegboard eval jstrans``: Table-V metrics of a checkpoint on a suite's goal pairs."""
    model = JSTransModel.load(model_dir or shipped_model_dir())
    return evaluate(model, suite, seed)
