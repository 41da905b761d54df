"""JS-Trans mapper: shipped checkpoint, determinism, threshold rule, Table V metrics, training data."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from pegboard.planning.augment.dataset import cross_paired, oracle_labels
from pegboard.planning.augment.network import (
    ACTIONS,
    CONFIG_FILE,
    METRICS_FILE,
    WEIGHTS_FILE,
    JSTransModel,
    load_shipped,
    shipped_model_dir,
)
from pegboard.planning.augment.training import (
    THRESHOLD_EPOCHS,
    TrainConfig,
    best_thresholds,
    table_v_metrics,
    train,
)
from pegboard.scenes import load_suite

MAX_CHECKPOINT_BYTES = 1 << 20


def test_shipped_checkpoint_is_small_complete_and_consistent() -> None:
    directory = shipped_model_dir()
    weights = directory / WEIGHTS_FILE
    assert weights.stat().st_size + (directory / CONFIG_FILE).stat().st_size < MAX_CHECKPOINT_BYTES
    meta = json.loads((directory / CONFIG_FILE).read_text())
    assert meta["weights_sha256"] == hashlib.sha256(weights.read_bytes()).hexdigest()
    assert meta["actions"] == list(ACTIONS) == ["release", "remove", "align"]
    model = load_shipped()
    assert set(model.thresholds) == set(ACTIONS)
    # Thresholds are the median of the per-epoch validation-best thresholds over the last five epochs.
    history = model.training["history"]
    assert isinstance(history, list)
    for action in ACTIONS:
        taus = [h["tau"][action] for h in history[-THRESHOLD_EPOCHS:]]
        assert model.thresholds[action] == pytest.approx(float(np.median(taus)))


def test_shipped_metrics_have_the_table_v_shape() -> None:
    metrics = json.loads((shipped_model_dir() / METRICS_FILE).read_text())
    assert {"micro_f1", "macro_f1", "per_action", "split", "n"} <= set(metrics)
    assert metrics["split"] == "bench100"
    for action in ACTIONS:
        counts = metrics["per_action"][action]
        assert counts["tp"] + counts["tn"] + counts["fp"] + counts["fn"] == metrics["n"]
    assert metrics["micro_f1"] > 0.85


def test_table_v_metrics_counts() -> None:
    truth = np.array([[1, 0, 0], [1, 1, 0], [0, 0, 1], [0, 0, 0]], dtype=bool)
    pred = np.array([[1, 0, 0], [0, 1, 1], [0, 0, 1], [1, 0, 0]], dtype=bool)
    m = table_v_metrics(pred, truth)
    per = m["per_action"]
    assert isinstance(per, dict)
    assert per["release"] == {"tp": 1, "tn": 1, "fp": 1, "fn": 1, "f1": 0.5}
    assert per["remove"]["f1"] == 1.0
    assert per["align"] == {"tp": 1, "tn": 2, "fp": 1, "fn": 0, "f1": pytest.approx(0.6667)}
    assert m["micro_f1"] == pytest.approx(round(2 * 3 / (2 * 3 + 2 + 1), 4))


def test_best_thresholds_pick_the_separating_value() -> None:
    probs = np.array([[0.9, 0.2, 0.6], [0.8, 0.3, 0.7], [0.1, 0.9, 0.2], [0.2, 0.8, 0.65]])
    truth = np.array([[1, 0, 0], [1, 0, 1], [0, 1, 0], [0, 1, 0]])
    taus, macro = best_thresholds(probs, truth)
    assert macro == 1.0
    assert 0.2 <= taus["release"] < 0.8 and 0.3 <= taus["remove"] < 0.8 and 0.65 <= taus["align"] < 0.7


def test_oracle_labels_and_cross_pairing() -> None:
    train_scenes = load_suite("train").scenes
    holding = next(s for s in train_scenes if s.held_part)
    assert oracle_labels(holding, holding.goal_pairs[0]).tolist() == [1.0, 0.0, 0.0]
    base = train_scenes[0]
    assert oracle_labels(base, base.goal_pairs[0]).tolist() == [0.0, 0.0, 0.0]
    combos = cross_paired(train_scenes[:3] + [holding])
    held_combos = [s for s in combos if s.id.startswith(base.id + "-h")]
    assert held_combos and all(s.held_part and s.held_part.startswith("x") for s in held_combos)
    assert oracle_labels(held_combos[0], held_combos[0].goal_pairs[0])[0] == 1.0
    male_held = next(s for s in combos if s.id == f"{base.id}-mheld")
    assert male_held.held_part == base.goal_pairs[0].male
    assert oracle_labels(male_held, male_held.goal_pairs[0]).tolist() == [0.0, 0.0, 0.0]


def test_training_is_deterministic(tmp_path: Path) -> None:
    cfg = TrainConfig(train_seeds=(1, 2), max_epochs=3)
    a, b = train(cfg), train(cfg)
    a.save(tmp_path / "a")
    b.save(tmp_path / "b")
    assert (tmp_path / "a" / WEIGHTS_FILE).read_bytes() == (tmp_path / "b" / WEIGHTS_FILE).read_bytes()
    assert a.thresholds == b.thresholds
    again = JSTransModel.load(tmp_path / "a")
    x = np.zeros((2, a.net_config.input_dim), dtype=np.float32)
    assert np.allclose(again.probabilities(x), a.probabilities(x))


@pytest.mark.slow
def test_train_command_reproduces_the_shipped_checkpoint(tmp_path: Path) -> None:
    from pegboard.planning.augment.commands import train_jstrans

    metrics = train_jstrans(tmp_path)
    shipped = shipped_model_dir() / WEIGHTS_FILE
    assert (tmp_path / WEIGHTS_FILE).read_bytes() == shipped.read_bytes()
    assert metrics["weights_sha256"] == hashlib.sha256(shipped.read_bytes()).hexdigest()
