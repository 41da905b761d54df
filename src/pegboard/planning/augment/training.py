"""Training, threshold selection and Table-V-style evaluation of the JS-Trans mapper.

Thresholds (paper VI, A3 text): after every epoch the validation-best threshold tau*_k of each action is
found on a grid; once macro-F1 (at those thresholds) has stabilised — its range over the last
:data:`STABLE_WINDOW` epochs is below :data:`STABLE_TOLERANCE`, from :data:`MIN_EPOCHS` on — training runs
:data:`THRESHOLD_EPOCHS` more epochs and the final tau_k is the median of their tau*_k; the checkpoint is the
model after the last of them (if macro-F1 never stabilises, the last five of :attr:`TrainConfig.max_epochs`
epochs are used). Everything is seeded and single-threaded, so the same seed reproduces the same weights.

Data: the ``train`` split is split by scene (every :data:`VALIDATION_EVERY`-th scene held out), both halves are
cross-paired (see :mod:`.dataset`) and observed under the perception seeds of the config (validation under
different seeds, and without the rotation-flipped copies so its class balance is the natural one). The test
split for the Table V metrics is every goal pair of ``bench100``, never seen in training.
"""

from __future__ import annotations

import logging
import zlib
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace

import numpy as np
import torch
from torch import nn

from pegboard.model import Observation, Scene
from pegboard.planning.augment.dataset import (
    ROTATION_FLIP_SUFFIX,
    Observer,
    Sample,
    cross_paired,
    instance_ids,
    samples_for,
    stack,
)
from pegboard.planning.augment.features import FeatureKind, Reference
from pegboard.planning.augment.network import ACTIONS, JSTransModel, JSTransNet, NetConfig
from pegboard.planning.augment.pipeline import suppress_align
from pegboard.scenes import load_suite

LOG = logging.getLogger(__name__)

THRESHOLD_GRID: tuple[float, ...] = tuple(round(0.05 * k, 2) for k in range(1, 20))
MIN_EPOCHS = 8
STABLE_WINDOW = 3
STABLE_TOLERANCE = 0.01
THRESHOLD_EPOCHS = 5
VALIDATION_EVERY = 5
"""Every 5th train-split scene (and its recombinations) is held out for validation."""
REFERENCE_SEED = 0
"""Perception seed of the S0_ref observation that provides the baseline distributions."""
TEST_SEED = 0
LEARNED_TRAIN_SEEDS = (1, 2, 3)
"""Perception seeds of the training data under learned perception (each (scene, seed) is a render and a pass
of the detector and the CLIP model, about a second, against microseconds for the stand-in's twelve seeds)."""
"""Perception seed of the held-out bench100 evaluation."""


@dataclass(frozen=True)
class TrainConfig:
    """Everything that determines a JS-Trans checkpoint."""

    seed: int = 0
    feature_kind: FeatureKind = FeatureKind.JS
    perception_profile: str = "finetuned"
    train_seeds: tuple[int, ...] = tuple(range(1, 13))
    max_epochs: int = 60
    batch_size: int = 64
    learning_rate: float = 2e-3
    weight_decay: float = 1e-4
    net: NetConfig = field(default_factory=NetConfig)


@dataclass
class Confusion:
    """Binary confusion counts of one action."""

    tp: int = 0
    tn: int = 0
    fp: int = 0
    fn: int = 0

    @property
    def f1(self) -> float:
        """F1 of the positive class (0 when there are no positives and no predictions)."""
        denom = 2 * self.tp + self.fp + self.fn
        return 2 * self.tp / denom if denom else 0.0


def confusion(pred: np.ndarray, truth: np.ndarray) -> Confusion:
    """Counts from boolean vectors."""
    p, t = pred.astype(bool), truth.astype(bool)
    return Confusion(tp=int(np.sum(p & t)), tn=int(np.sum(~p & ~t)), fp=int(np.sum(p & ~t)), fn=int(np.sum(~p & t)))


def table_v_metrics(pred: np.ndarray, truth: np.ndarray) -> dict[str, object]:
    """micro/macro F1 and per-action TP/TN/FP/FN for (N, |A|) boolean predictions."""
    per = {a: confusion(pred[:, k], truth[:, k]) for k, a in enumerate(ACTIONS)}
    total = Confusion(
        tp=sum(c.tp for c in per.values()), tn=sum(c.tn for c in per.values()),
        fp=sum(c.fp for c in per.values()), fn=sum(c.fn for c in per.values()),
    )
    return {
        "n": int(truth.shape[0]),
        "micro_f1": round(total.f1, 4),
        "macro_f1": round(float(np.mean([c.f1 for c in per.values()])), 4),
        "per_action": {a: {**asdict(c), "f1": round(c.f1, 4)} for a, c in per.items()},
    }


def best_thresholds(probs: np.ndarray, truth: np.ndarray) -> tuple[dict[str, float], float]:
    """Per-action F1-maximising threshold on the grid (smallest wins ties) and the macro-F1 they give."""
    taus: dict[str, float] = {}
    f1s: list[float] = []
    for k, a in enumerate(ACTIONS):
        scores = [(confusion(probs[:, k] > t, truth[:, k]).f1, -t) for t in THRESHOLD_GRID]
        f1, neg_t = max(scores)
        taus[a] = -neg_t
        f1s.append(f1)
    return taus, float(np.mean(f1s))


def reference_for(profile: str, observer: Observer | None = None) -> Reference:
    """Baseline distributions (and logits and embeddings) from the committed S0_ref, observed by the perception
    of ``profile``."""
    scene = load_suite("s0_ref").scenes[0]
    return Reference.from_observation((observer or Observer(profile))(scene, REFERENCE_SEED))


def split_scenes(scenes: Sequence[Scene]) -> tuple[list[Scene], list[Scene]]:
    """(train, validation) by base scene: every :data:`VALIDATION_EVERY`-th train-split scene is held out."""
    held = {s.id for k, s in enumerate(scenes) if k % VALIDATION_EVERY == VALIDATION_EVERY - 1}
    train = [s for s in scenes if s.id not in held]
    val = [s for s in scenes if s.id in held]
    return train, val


@contextmanager
def deterministic(seed: int) -> Iterator[None]:
    """Seeded, single-threaded, deterministic torch inside the block; the caller's torch settings and global
    RNG state are restored afterwards (torch keeps these process-wide)."""
    threads, strict = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        torch.set_num_threads(1)
        torch.use_deterministic_algorithms(True)
        try:
            yield
        finally:
            torch.set_num_threads(threads)
            torch.use_deterministic_algorithms(strict)


def fit(train: Sequence[Sample], val: Sequence[Sample], reference: Reference, cfg: TrainConfig) -> JSTransModel:
    """Train the mapper; thresholds by the median-over-five-stable-epochs rule."""
    with deterministic(cfg.seed):
        return _fit(train, val, reference, cfg)


def _fit(train: Sequence[Sample], val: Sequence[Sample], reference: Reference, cfg: TrainConfig) -> JSTransModel:
    x_tr, y_tr = (torch.from_numpy(a) for a in stack(train))
    x_val, y_val = stack(val)
    if x_tr.shape[1] != cfg.net.input_dim:  # embedding features are as long as the embeddings are
        cfg = replace(cfg, net=replace(cfg.net, input_dim=int(x_tr.shape[1])))
    net = JSTransNet(cfg.net)
    loss_fn = nn.BCEWithLogitsLoss()
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.learning_rate, weight_decay=cfg.weight_decay)
    gen = torch.Generator().manual_seed(cfg.seed)
    history: list[dict[str, object]] = []
    stable_at: int | None = None
    model = JSTransModel(net, cfg.net, cfg.feature_kind, reference, thresholds={})
    for epoch in range(1, cfg.max_epochs + 1):
        net.train()
        order = torch.randperm(len(x_tr), generator=gen)
        total = 0.0
        for start in range(0, len(order), cfg.batch_size):
            idx = order[start:start + cfg.batch_size]
            opt.zero_grad()
            loss = loss_fn(net(x_tr[idx]), y_tr[idx])
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        taus, macro = best_thresholds(model.probabilities(x_val), y_val)
        history.append({"epoch": epoch, "loss": round(total / len(x_tr), 5), "val_macro_f1": round(macro, 4),
                        "tau": taus})
        LOG.info("epoch %d loss %.4f val macro-F1 %.4f tau %s", epoch, total / len(x_tr), macro, taus)
        if stable_at is None and epoch >= MIN_EPOCHS:
            window = [float(h["val_macro_f1"]) for h in history[-STABLE_WINDOW:]]  # type: ignore[arg-type]
            if max(window) - min(window) < STABLE_TOLERANCE:
                stable_at = epoch
        if stable_at is not None and epoch == stable_at + THRESHOLD_EPOCHS:
            break
    chosen = history[-THRESHOLD_EPOCHS:]
    model.thresholds = {
        a: float(np.median([h["tau"][a] for h in chosen]))  # type: ignore[index]
        for a in ACTIONS
    }
    model.training = {
        "config": {**asdict(cfg), "feature_kind": cfg.feature_kind.value, "train_seeds": list(cfg.train_seeds)},
        "stable_epoch": stable_at,
        "threshold_epochs": [h["epoch"] for h in chosen],
        "history": history,
        "train_samples": len(train),
        "val_samples": len(val),
    }
    return model


def training_profile(model: JSTransModel) -> str:
    """The perception noise profile a model was trained under (default ``finetuned``)."""
    cfg = model.training.get("config")
    return str(cfg.get("perception_profile", "finetuned")) if isinstance(cfg, dict) else "finetuned"


def predict_flags(model: JSTransModel, samples: Sequence[Sample], scenes: dict[str, Scene], seed: int,
                  observer: Observer | None = None) -> np.ndarray:
    """Thresholded flags with the gear-on-shaft align suppression, as stage S would apply them."""
    x, _ = stack(samples)
    flags = model.flags(x)
    obs_cache: dict[str, tuple[Observation, dict[str, str]]] = {}
    align = ACTIONS.index("align")
    observe = observer or Observer(training_profile(model))
    for k, s in enumerate(samples):
        scene = scenes[s.scene_id]
        if s.scene_id not in obs_cache:
            obs = observe(scene, seed)
            obs_cache[s.scene_id] = (obs, instance_ids(obs, scene))
        obs, instance_of = obs_cache[s.scene_id]
        female = instance_of[scene.pair(s.pair_id).female]
        if suppress_align(obs, female):
            flags[k, align] = False
    return flags


def argmax_rule_predictions(samples: Sequence[Sample], scenes: dict[str, Scene], seed: int,
                            profile: str, observer: Observer | None = None) -> np.ndarray:
    """The argmax rule's flags (:func:`~pegboard.planning.augment.pipeline.argmax_rule_flags`) on the same
    samples, in the order of ACTIONS: JS-Trans's simplest replacement, measured in the same table."""
    from pegboard.planning.augment.pipeline import argmax_rule_flags

    observe = observer or Observer(profile)
    cache: dict[str, tuple[Observation, dict[str, str]]] = {}
    rows = []
    for s in samples:
        scene = scenes[s.scene_id]
        if s.scene_id not in cache:
            obs = observe(scene, seed)
            cache[s.scene_id] = (obs, instance_ids(obs, scene))
        obs, instance_of = cache[s.scene_id]
        pair = scene.pair(s.pair_id)
        flags = argmax_rule_flags(obs, instance_of[pair.male], instance_of[pair.female])
        rows.append([getattr(flags, a) for a in ACTIONS])
    return np.asarray(rows, dtype=bool)


def evaluate(model: JSTransModel, suite: str = "bench100", seed: int = TEST_SEED,
             observer: Observer | None = None) -> dict[str, object]:
    """Table V metrics on every goal pair of a suite (held out from training), oracle labels, under the
    perception the model was trained with (or ``observer``'s); the argmax rule's row on the same samples is
    under ``argmax_rule``."""
    scenes = load_suite(suite).scenes
    observe = observer or Observer(training_profile(model))
    samples = samples_for(scenes, model.reference, [seed], kind=model.feature_kind, observer=observe)
    by_id = {s.id: s for s in scenes}
    flags = predict_flags(model, samples, by_id, seed, observe)
    _, truth = stack(samples)
    metrics = table_v_metrics(flags, truth)
    metrics.update({"split": suite, "perception_seed": seed, "feature_kind": model.feature_kind.value,
                    "perception": observe.profile, "thresholds": model.thresholds})
    metrics["argmax_rule"] = table_v_metrics(
        argmax_rule_predictions(samples, by_id, seed, observe.profile, observe), truth)
    return metrics


def training_data(cfg: TrainConfig) -> tuple[list[Scene], list[int], list[Scene], list[int]]:
    """(train scenes, their perception seeds, validation scenes, theirs): the cross-paired ``train`` split."""
    base_train, base_val = split_scenes(load_suite("train").scenes)
    # Validation keeps the natural rotation prior (no rotation-flipped copies), so thresholds are chosen
    # under the class balance stage S meets in use rather than the balanced one used for learning.
    train_scenes = cross_paired(base_train)
    val_scenes = [s for s in cross_paired(base_val) if not s.id.endswith(ROTATION_FLIP_SUFFIX)]
    # Validation perception seeds differ from the training ones, so no observation is seen twice.
    val_seeds = [zlib.crc32(f"val{s}".encode()) % 100_000 for s in cfg.train_seeds]
    return train_scenes, list(cfg.train_seeds), val_scenes, val_seeds


def observations_needed(cfg: TrainConfig, eval_suite: str | None = None) -> list[tuple[Scene, int]]:
    """Every (scene, perception seed) that training (and the Table V evaluation on ``eval_suite``) observes."""
    train_scenes, train_seeds, val_scenes, val_seeds = training_data(cfg)
    out = [(load_suite("s0_ref").scenes[0], REFERENCE_SEED)]
    out += [(scene, seed) for seed in train_seeds for scene in train_scenes]
    out += [(scene, seed) for seed in val_seeds for scene in val_scenes]
    if eval_suite is not None:
        out += [(scene, TEST_SEED) for scene in load_suite(eval_suite).scenes]
    return out


def train(cfg: TrainConfig | None = None, observer: Observer | None = None) -> JSTransModel:
    """Build the cross-paired training data from the ``train`` split and fit the mapper (``observer``: share
    observations with other runs under the same perception profile)."""
    cfg = cfg or TrainConfig()
    observer = observer or Observer(cfg.perception_profile)
    reference = reference_for(cfg.perception_profile, observer)
    train_scenes, train_seeds, val_scenes, val_seeds = training_data(cfg)
    kw = {"kind": cfg.feature_kind, "observer": observer}
    train_samples = samples_for(train_scenes, reference, train_seeds, **kw)  # type: ignore[arg-type]
    val_samples = samples_for(val_scenes, reference, val_seeds, **kw)  # type: ignore[arg-type]
    LOG.info("JS-Trans data: %d train samples (%d scenes), %d validation samples (%d scenes)",
             len(train_samples), len(train_scenes), len(val_samples), len(val_scenes))
    return fit(train_samples, val_samples, reference, cfg)
