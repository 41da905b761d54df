"""Training and evaluation of the semantic-group CLIP (paper IV-A, "Domain Adaptation Fine-Tuning").

Everything is trained here from scratch on rendered crops of the ``train`` split (no hub weights exist offline):

1. **Pretrained stage** (:data:`PRETRAIN_STEPS`), our analogue of an off-the-shelf CLIP: generic contrastive
   image-text training on ROI crops with *generic captions* that use only category and shape words ("a photo of
   a hexagon peg", "a photo of a gear"... see :data:`GENERIC_TEMPLATES`); no state word is ever shown. Batches are
   uniform random crops; since many crops share a caption, the symmetric InfoNCE targets spread over every
   batch entry with the same caption (otherwise identical captions would be each other's negatives).
2. **Domain fine-tuning**, the paper's: symmetric InfoNCE over (crop, prompt) pairs built from the Table I labels
   of each instance (for each group that applies, the positive is the true label's prompt, one of its templates
   drawn at random), batches from :func:`balanced_batch`, AdamW, in two stages: :data:`FROZEN_STEPS` with the
   vision backbone frozen (only the text tower, the visual projection and the logit scale learn: stabilise the
   multimodal mapping without disturbing the image features), then :data:`FULL_STEPS` with every parameter.
   Besides the batch's positives, every other label text joins each batch as a negative only (so a crop always
   meets the competing labels of its groups, and a label with no training example, such as an occluded peg, is
   still pushed away from the crops it does not describe); the *contrastive filtering* masks any entry whose
   text is true of the crop without being its positive, so no true description is ever treated as a negative.

Runs are deterministic given the seed: the model is initialised from ``torch.manual_seed(seed)``, and every
step's batch and augmentation come from a generator seeded by (seed, stage, step), so a resumed run draws the
same batches as an uninterrupted one. State is checkpointed to ``run_dir`` every :data:`CHECKPOINT_EVERY_S` and on
Ctrl-C; calling :func:`train_semantic` again with the same ``run_dir`` resumes.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import shutil
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from pegboard.io import atomic_output, atomic_write_text
from pegboard.model.observation import SEMANTIC_GROUPS, Category, groups_for
from pegboard.perception.learned.semantic import (
    INPUT_PX,
    MODEL_NAME,
    STAGES,
    LabelKey,
    SemanticModel,
    build_model,
    build_tokenizer,
    crop_square,
    label_keys,
    label_prompts,
    load_checkpoint,
    models_dir,
    roi_square,
    save_checkpoint,
    to_input,
    torch_threads,
)
from pegboard.perception.training.data import read_sample, sample_paths
from pegboard.provenance import cpu_info

logger = logging.getLogger(__name__)

PRETRAIN_STEPS = 1500
FROZEN_STEPS = 300
FULL_STEPS = 3500
"""Optimizer steps of the three stages (fixed, for reproducibility; ``budget_s`` only caps them)."""
PRETRAIN_BATCH = 32
"""Crops per pretraining step."""
FINETUNE_BATCHES_PER_STEP = 3
"""Balanced batches whose InfoNCE losses are averaged into one fine-tuning step (each batch is its own
contrastive set; the average only steadies the gradient)."""
PRETRAIN_LR = 1e-3
FROZEN_LR = 1e-3
FULL_LR = 5e-4
WEIGHT_DECAY = 0.05
WARMUP_FRACTION = 0.05
"""Linear warm-up share of each stage, then cosine decay to :data:`FINAL_LR_FRACTION` of the peak."""
FINAL_LR_FRACTION = 0.05
MAX_LOGIT_SCALE = math.log(100.0)
"""CLIP's clamp on tau, so exp(tau) never exceeds 100."""
VIEWS_PER_INSTANCE = 3
"""Crops stored per training instance: the exact ROI plus jittered ones (detector masks are not exact)."""
JITTER_SCALE = (0.85, 1.2)
"""Range of the ROI side multiplier of a jittered view."""
JITTER_SHIFT = 0.08
"""Largest shift of a jittered view's centre, as a fraction of its side."""
BRIGHTNESS = (0.8, 1.2)
CONTRAST = (0.8, 1.2)
"""Per-crop colour jitter factors (the renders are already domain-randomised; this only adds variety)."""
CHECKPOINT_EVERY_S = 180.0
VISUAL_HEAD: tuple[str, ...] = ("visual.proj", "visual.attnpool.c_proj.")
"""The image tower's final projection into the joint space (ViT / modified-ResNet names): the one part of the
vision tower that still learns while its backbone is frozen."""
MAX_SAMPLER_TRIES = 8
"""Candidates the balanced sampler draws for one prompt before giving that prompt up for the batch."""
CLASSIFY_TIMING_SCENES = 20
"""Val scenes timed for the classify cost per instance."""

GENERIC_TEMPLATES: tuple[str, ...] = ("a photo of a {}", "a {}", "a picture of a {}", "a rendering of a {}")
"""Generic caption templates of the pretrained stage, filled with the instance's category and shape words."""
STAGE_ORDER: tuple[str, ...] = ("pretrain", "frozen", "full")
STATE_FILE = "semantic_state.pt"


def generic_caption_word(category: Category, labels: Mapping[str, str]) -> str:
    """Category and shape words of an instance ("hexagon peg", "spur gear", "gripper"): its identity label."""
    identity = next(g.name for g in groups_for(category) if g.kind == "identity")
    return labels[identity]


def generic_captions() -> list[str]:
    """Every generic caption the pretrained stage can draw."""
    words = [label for g in SEMANTIC_GROUPS.values() if g.kind == "identity" for label in g.labels]
    return [t.format(w) for w in words for t in GENERIC_TEMPLATES]


# --- crops of a split ---------------------------------------------------------------------------------------------


@dataclass
class CropSet:
    """The ROI crops of every labelled instance of some samples.

    ``crops`` is (N, V, INPUT_PX, INPUT_PX, 3) uint8, view 0 the exact ROI; ``scene`` indexes the sample.
    """

    crops: np.ndarray
    categories: list[Category]
    labels: list[dict[str, str]]
    scene: np.ndarray

    def __len__(self) -> int:
        return len(self.categories)

    def keys_of(self, i: int) -> frozenset[LabelKey]:
        """The (category, group, label) texts that are true of instance ``i``."""
        c = self.categories[i]
        return frozenset((c, g, label) for g, label in self.labels[i].items())


def build_crops(paths: Sequence[Path], *, views: int, seed: int, progress: bool = False) -> CropSet:
    """Crop every labelled instance of ``paths``: view 0 the exact ROI, views 1.. jittered (seeded per file)."""
    from rich.progress import Progress

    crops: list[np.ndarray] = []
    cats: list[Category] = []
    labels: list[dict[str, str]] = []
    scene: list[int] = []
    with Progress(disable=not progress) as bar:
        task = bar.add_task("crop instances", total=len(paths))
        for k, path in enumerate(paths):
            sample = read_sample(path)
            rng = np.random.default_rng([seed, k])
            for inst in sample.instances:
                mask = sample.mask(inst.index)
                stack = []
                for v in range(views):
                    if v == 0:
                        box = roi_square(mask)
                    else:
                        box = roi_square(mask, scale=float(rng.uniform(*JITTER_SCALE)),
                                         shift=(float(rng.uniform(-JITTER_SHIFT, JITTER_SHIFT)),
                                                float(rng.uniform(-JITTER_SHIFT, JITTER_SHIFT))))
                    stack.append(crop_square(sample.frame.rgb, *box))
                crops.append(np.stack(stack))
                cats.append(inst.category)
                labels.append(dict(inst.labels))
                scene.append(k)
            bar.advance(task)
    arr = np.stack(crops) if crops else np.zeros((0, views, INPUT_PX, INPUT_PX, 3), np.uint8)
    return CropSet(arr, cats, labels, np.asarray(scene, dtype=np.int64))


def _cached_crops(paths: Sequence[Path], run_dir: Path, *, seed: int, progress: bool) -> CropSet:
    """:func:`build_crops` of the training files, cached in ``run_dir`` under a digest of the file names."""
    digest = hashlib.sha256(json.dumps([seed, VIEWS_PER_INSTANCE, INPUT_PX, [p.name for p in paths]]).encode())
    cache = run_dir / f"crops_{digest.hexdigest()[:12]}.npz"
    if cache.is_file():
        with np.load(cache, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            return CropSet(z["crops"], [Category(c) for c in meta["categories"]], meta["labels"], z["scene"])
    data = build_crops(paths, views=VIEWS_PER_INSTANCE, seed=seed, progress=progress)
    meta = {"categories": [c.value for c in data.categories], "labels": data.labels}
    with atomic_output(cache) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, crops=data.crops, scene=data.scene, meta=np.array(json.dumps(meta)))
    return data


# --- batches ------------------------------------------------------------------------------------------------------


def balanced_batch(data: CropSet, by_key: Mapping[LabelKey, np.ndarray], rng: np.random.Generator
                   ) -> list[tuple[int, LabelKey]]:
    """One balanced fine-tuning batch of (instance, prompt key) pairs.

    **Mutual exclusion.** In CLIP's symmetric InfoNCE every other pair's text is a negative for a crop, and every
    other crop a negative for a text. With a handful of labels per group, random batches would hold many crops
    of one state (several "visible" pegs, often crops of one image) and their shared prompt would be a positive
    and a negative at once. The batch is built so that this never happens: for any two pairs (x_i, t_i) and
    (x_j, t_j), t_j is *not* a true label of x_i (and t_i not of x_j), and no instance appears twice. So within a
    batch every positive is a positive of exactly one crop and every negative is a true negative.

    **Balance.** Semantic groups (per category) are visited in a random order and, within a group, every label
    that has examples gets a turn with a uniformly drawn instance of it, so rare states (occluded, misaligned,
    grasped, occupied) come up as often as common ones, and a label's competitors of the same group are
    usually in the batch as hard negatives. A candidate that would break the exclusion is redrawn up to
    :data:`MAX_SAMPLER_TRIES` times, then that label sits the batch out.
    """
    groups = sorted({(k[0], k[1]) for k in by_key}, key=lambda cg: (cg[0].value, cg[1]))
    texts: set[LabelKey] = set()      # prompts already in the batch
    covered: set[LabelKey] = set()    # every prompt true of some crop already in the batch
    used: set[int] = set()
    batch: list[tuple[int, LabelKey]] = []
    for gi in rng.permutation(len(groups)):
        cat, group = groups[int(gi)]
        labels = [label for label in SEMANTIC_GROUPS[group].labels if (cat, group, label) in by_key]
        for li in rng.permutation(len(labels)):
            key = (cat, group, labels[int(li)])
            if key in covered:
                continue
            pool = by_key[key]
            for _ in range(MAX_SAMPLER_TRIES):
                i = int(pool[rng.integers(len(pool))])
                true = data.keys_of(i)
                if i in used or true & texts:
                    continue
                batch.append((i, key))
                texts.add(key)
                covered |= true
                used.add(i)
                break
    return batch


def index_by_key(data: CropSet) -> dict[LabelKey, np.ndarray]:
    """Instances per (category, group, label) text."""
    out: dict[LabelKey, list[int]] = {}
    for i in range(len(data)):
        for key in data.keys_of(i):
            out.setdefault(key, []).append(i)
    return {k: np.asarray(v, dtype=np.int64) for k, v in sorted(out.items(), key=lambda kv: (kv[0][0].value,
                                                                                              kv[0][1], kv[0][2]))}


def augment(crops: np.ndarray, rng: np.random.Generator) -> torch.Tensor:
    """Model input of (B, S, S, 3) uint8 crops with a random horizontal flip and brightness/contrast jitter.

    A mirror keeps every Table I label (a rotated hole stays rotated); in-plane rotations would not, so none.
    """
    x = crops.copy()
    flip = rng.random(len(x)) < 0.5
    x[flip] = x[flip, :, ::-1]
    f = x.astype(np.float32)
    b = rng.uniform(*BRIGHTNESS, size=(len(f), 1, 1, 1)).astype(np.float32)
    c = rng.uniform(*CONTRAST, size=(len(f), 1, 1, 1)).astype(np.float32)
    mean = f.mean(axis=(1, 2, 3), keepdims=True)
    f = np.clip(((f - mean) * c + mean) * b, 0.0, 255.0)
    return to_input(f.astype(np.uint8))


def soft_infonce(img: torch.Tensor, txt: torch.Tensor, scale: torch.Tensor, classes: Sequence[object]
                 ) -> torch.Tensor:
    """Symmetric InfoNCE with targets spread over entries of the same class (one class each: plain CLIP loss)."""
    logits = scale * img @ txt.T
    same = torch.tensor([[a == b for b in classes] for a in classes], dtype=torch.float32)
    target = same / same.sum(dim=1, keepdim=True)
    loss_i = -(target * F.log_softmax(logits, dim=1)).sum(dim=1).mean()
    loss_t = -(target * F.log_softmax(logits.T, dim=1)).sum(dim=1).mean()
    return 0.5 * (loss_i + loss_t)


def infonce(img: torch.Tensor, txt: torch.Tensor, scale: torch.Tensor, false_negative: torch.Tensor | None = None
            ) -> torch.Tensor:
    """CLIP's symmetric InfoNCE: crop i's positive is text i (the first ``len(img)`` texts).

    Texts past ``len(img)`` are negatives only (no crop of theirs is in the batch): they enter the crop-to-text
    softmax and are not scored text-to-crop. ``false_negative`` (crops x texts, bool) removes entries whose text
    is true of the crop although it is not the crop's positive (the contrastive filtering).
    """
    logits = scale * img @ txt.T
    if false_negative is not None:
        logits = logits.masked_fill(false_negative, float("-inf"))
    n = len(img)
    target = torch.arange(n)
    return 0.5 * (F.cross_entropy(logits, target) + F.cross_entropy(logits[:, :n].T, target))


def negative_texts(batch: Sequence[tuple[int, LabelKey]], keys: Sequence[LabelKey]) -> list[LabelKey]:
    """Every text of ``keys`` that is not a positive of ``batch``, to be used as a negative only."""
    pos = {k for _, k in batch}
    return [k for k in keys if k not in pos]


def false_negatives(data: CropSet, batch: Sequence[tuple[int, LabelKey]], texts: Sequence[LabelKey]
                    ) -> torch.Tensor:
    """(crops x texts) mask of texts that are true of a crop but are not its positive."""
    return torch.tensor([[t in data.keys_of(i) and t != key for t in texts] for i, key in batch], dtype=torch.bool)


# --- the training loop --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StageSteps:
    """Optimizer steps per stage."""

    pretrain: int = PRETRAIN_STEPS
    frozen: int = FROZEN_STEPS
    full: int = FULL_STEPS

    def of(self, stage: str) -> int:
        """Steps of one stage by name."""
        return int(getattr(self, stage))


@dataclass
class _RunState:
    stage: str = "pretrain"
    step: int = 0
    wall_s: dict[str, float] = field(default_factory=dict)
    steps_done: dict[str, int] = field(default_factory=dict)
    budget_hit: str | None = None
    last_loss: dict[str, float] = field(default_factory=dict)


def _lr(stage_steps: int, step: int, peak: float) -> float:
    warm = max(1, int(WARMUP_FRACTION * stage_steps))
    if step < warm:
        return peak * (step + 1) / warm
    t = (step - warm) / max(1, stage_steps - warm)
    return peak * (FINAL_LR_FRACTION + (1 - FINAL_LR_FRACTION) * 0.5 * (1 + math.cos(math.pi * t)))


def _optimizer(model: Any, stage: str) -> torch.optim.AdamW:
    """AdamW over the stage's trainable parameters; norms, biases, embeddings and the scale without decay."""
    frozen = stage == "frozen"
    decay: list[torch.nn.Parameter] = []
    no_decay: list[torch.nn.Parameter] = []
    for name, p in model.named_parameters():
        trainable = not (frozen and name.startswith("visual.") and not name.startswith(VISUAL_HEAD))
        p.requires_grad_(trainable)
        if not trainable:
            continue
        (no_decay if p.ndim < 2 or "embedding" in name or "logit_scale" in name else decay).append(p)
    peak = {"pretrain": PRETRAIN_LR, "frozen": FROZEN_LR, "full": FULL_LR}[stage]
    return torch.optim.AdamW([{"params": decay, "weight_decay": WEIGHT_DECAY},
                              {"params": no_decay, "weight_decay": 0.0}], lr=peak, betas=(0.9, 0.98), eps=1e-6)


def _step_loss(model: Any, tokenizer: Any, data: CropSet, by_key: Mapping[LabelKey, np.ndarray], stage: str,
               rng: np.random.Generator) -> torch.Tensor:
    all_keys = label_keys()
    scale = model.logit_scale.exp()
    if stage == "pretrain":
        idx = rng.choice(len(data), size=min(PRETRAIN_BATCH, len(data)), replace=False)
        words = [generic_caption_word(data.categories[i], data.labels[i]) for i in idx]
        captions = [GENERIC_TEMPLATES[int(rng.integers(len(GENERIC_TEMPLATES)))].format(w) for w in words]
        views = data.crops[idx, rng.integers(VIEWS_PER_INSTANCE, size=len(idx))]
        img = F.normalize(model.encode_image(augment(views, rng)), dim=-1)
        txt = F.normalize(model.encode_text(tokenizer(captions)), dim=-1)
        return soft_infonce(img, txt, scale, words)
    batches = [balanced_batch(data, by_key, rng) for _ in range(FINETUNE_BATCHES_PER_STEP)]
    pairs = [p for b in batches for p in b]
    idx = np.asarray([i for i, _ in pairs])
    views = data.crops[idx, rng.integers(VIEWS_PER_INSTANCE, size=len(idx))]
    img = F.normalize(model.encode_image(augment(views, rng)), dim=-1)
    # Each batch's texts: its positives, then every other label text as a negative only, so a crop always meets
    # the other labels of its groups (and labels with no training example still get pushed away).
    texts = [[k for _, k in b] + negative_texts(b, all_keys) for b in batches]
    prompts = []
    for key in (k for ts in texts for k in ts):
        options = label_prompts(*key)
        prompts.append(options[int(rng.integers(len(options)))])
    txt = F.normalize(model.encode_text(tokenizer(prompts)), dim=-1)
    losses, start, t_start = [], 0, 0
    for b, ts in zip(batches, texts, strict=True):
        end, t_end = start + len(b), t_start + len(ts)
        if len(b) > 1:
            mask = false_negatives(data, b, ts)
            losses.append(infonce(img[start:end], txt[t_start:t_end], scale, mask))
        start, t_start = end, t_end
    return torch.stack(losses).mean()


def _save_state(path: Path, model: Any, opt: torch.optim.Optimizer | None, state: _RunState, seed: int) -> None:
    payload = {"model": model.state_dict(), "optim": None if opt is None else opt.state_dict(),
               "run": json.dumps(asdict(state)), "seed": seed}
    with atomic_output(path) as tmp:
        torch.save(payload, tmp)


def run_stages(data: CropSet, run_dir: Path, *, seed: int, steps: StageSteps, budget_s: float, progress: bool,
               on_stage_end: Any = None, stop_after: int | None = None) -> tuple[Any, _RunState]:
    """Run (or resume) the three stages on ``data``; returns the final model and the run record.

    ``on_stage_end(stage, model)`` is called after each stage (the trainer saves the pretrained weights there).
    ``stop_after`` raises ``KeyboardInterrupt`` after that many steps of this call (tests of resuming).
    """
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    run_dir.mkdir(parents=True, exist_ok=True)
    state_path = run_dir / STATE_FILE
    torch.manual_seed(seed)
    model = build_model()
    tokenizer = build_tokenizer()
    state = _RunState()
    saved_optim = None
    if state_path.is_file():
        payload = torch.load(state_path, map_location="cpu", weights_only=True)
        if int(payload["seed"]) != seed:
            raise ValueError(f"{state_path}: a run with seed {payload['seed']}, asked for seed {seed}")
        model.load_state_dict(payload["model"])
        state = _RunState(**json.loads(payload["run"]))
        saved_optim = payload["optim"]
        logger.info("resuming semantic training at %s step %d", state.stage, state.step)
    by_key = index_by_key(data)
    stage_id = {name: k for k, name in enumerate(STAGE_ORDER)}
    done_this_call = 0
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                  TextColumn("loss {task.fields[loss]:.3f}"), TimeRemainingColumn(), disable=not progress) as bar:
        for stage in STAGE_ORDER[STAGE_ORDER.index(state.stage):] if state.stage != "done" else ():
            total = steps.of(stage)
            opt = _optimizer(model, stage)
            if saved_optim is not None and state.stage == stage and state.step > 0:
                opt.load_state_dict(saved_optim)
            saved_optim = None
            model.train()
            if stage == "frozen":
                model.visual.eval()  # a frozen backbone keeps its batch-norm statistics too
            task = bar.add_task(f"semantic {stage}", total=total, completed=state.step,
                                loss=state.last_loss.get(stage, float("nan")))
            t_stage = time.monotonic() - state.wall_s.get(stage, 0.0)
            t_saved = time.monotonic()
            others = sum(v for k, v in state.wall_s.items() if k != stage)
            capped = False
            try:
                while state.step < total:
                    if others + time.monotonic() - t_stage > budget_s:
                        state.budget_hit = state.budget_hit or stage
                        logger.warning("semantic training hit its %.0f s budget in %s at step %d; its state is "
                                       "kept, so a run with a larger budget resumes here", budget_s, stage,
                                       state.step)
                        capped = True
                        break
                    rng = np.random.default_rng([seed, stage_id[stage], state.step])
                    for group in opt.param_groups:
                        group["lr"] = _lr(total, state.step, {"pretrain": PRETRAIN_LR, "frozen": FROZEN_LR,
                                                              "full": FULL_LR}[stage])
                    loss = _step_loss(model, tokenizer, data, by_key, stage, rng)
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    opt.step()
                    with torch.no_grad():
                        model.logit_scale.clamp_(0.0, MAX_LOGIT_SCALE)
                    state.step += 1
                    state.last_loss[stage] = float(loss.detach())
                    state.wall_s[stage] = time.monotonic() - t_stage
                    bar.update(task, advance=1, loss=state.last_loss[stage])
                    done_this_call += 1
                    if stop_after is not None and done_this_call >= stop_after:
                        raise KeyboardInterrupt
                    if time.monotonic() - t_saved > CHECKPOINT_EVERY_S:
                        _save_state(state_path, model, opt, state, seed)
                        t_saved = time.monotonic()
            except KeyboardInterrupt:
                _save_state(state_path, model, opt, state, seed)
                logger.warning("semantic training interrupted at %s step %d; state saved to %s", stage,
                               state.step, state_path)
                raise
            state.steps_done[stage] = state.step
            state.wall_s[stage] = time.monotonic() - t_stage
            if capped:  # stopped short: keep the stage open (the weights written from here are flagged)
                _save_state(state_path, model, opt, state, seed)
                break
            model.eval()
            if on_stage_end is not None:
                on_stage_end(stage, model)
            state.stage = STAGE_ORDER[STAGE_ORDER.index(stage) + 1] if stage != STAGE_ORDER[-1] else "done"
            state.step = 0
            _save_state(state_path, model, None, state, seed)
    for p in model.parameters():
        p.requires_grad_(True)
    model.eval()
    return model, state


def _sibling(out_path: Path, suffix: str) -> Path:
    return out_path.with_name(f"{out_path.stem}{suffix}")


PRETRAINED_RUN_FILE = "pretrained_stage.pt"
"""The pretrained stage's weights as the run directory keeps them."""


def train_semantic(data_root: Path, out_path: Path, *, seed: int = 0, run_dir: Path, budget_s: float,
                   progress: bool = True, threads: int | None = None, steps: StageSteps | None = None,
                   max_train_scenes: int | None = None, max_val_scenes: int | None = None) -> dict[str, Any]:
    """Pretrain, fine-tune, save both stages and their metrics; returns the metrics.

    Writes ``out_path`` (fine-tuned), ``<stem>_pretrained.pt`` and ``<stem>_metrics.json`` beside it; with the
    default ``out_path`` name ``semantic.pt`` these are the shipped file names. Both stages are evaluated on
    ``data_root/val`` (never on a reporting split). ``threads`` sets torch's intra-op threads for the run.
    """
    t0 = time.monotonic()
    steps = steps or StageSteps()
    train_paths = sample_paths(data_root, "train")[:max_train_scenes]
    val_paths = sample_paths(data_root, "val")[:max_val_scenes]
    if not train_paths:
        raise FileNotFoundError(f"no training samples under {data_root / 'train'} (render them first)")
    pretrained_path = _sibling(out_path, "_pretrained.pt")
    metrics_path = _sibling(out_path, "_metrics.json")
    texts = generic_captions()
    with torch_threads(threads):
        t_crop = time.monotonic()
        run_dir.mkdir(parents=True, exist_ok=True)
        data = _cached_crops(train_paths, run_dir, seed=seed, progress=progress)
        crop_s = time.monotonic() - t_crop

        # The pretrained stage is kept in the run directory too: a run resumed past pretraining into a fresh
        # output directory copies it from there.
        kept_pretrained = run_dir / PRETRAINED_RUN_FILE

        def on_stage_end(stage: str, model: Any) -> None:
            if stage == "pretrain":
                save_checkpoint(model, kept_pretrained, stage="pretrained", texts=texts,
                                meta={"seed": seed, "steps": steps.pretrain})

        model, run = run_stages(data, run_dir, seed=seed, steps=steps, budget_s=budget_s, progress=progress,
                                on_stage_end=on_stage_end)
        if run.stage != "done":
            raise RuntimeError(f"semantic training stopped at its {budget_s:.0f} s budget in stage {run.stage} at "
                               f"step {run.step}; no weights written. Run again with a larger budget to resume "
                               f"(the state is in {run_dir})")
        if not kept_pretrained.exists():
            raise FileNotFoundError(f"{kept_pretrained}: the pretrained stage of this run is missing (the run "
                                    f"directory predates it); delete {run_dir} to train again from the start")
        shutil.copyfile(kept_pretrained, pretrained_path)
        save_checkpoint(model, out_path, stage="finetuned", texts=texts,
                        meta={"seed": seed, "steps": {"frozen": steps.frozen, "full": steps.full}})
        t_eval = time.monotonic()
        stages = {"pretrained": SemanticModel.load(pretrained_path), "finetuned": SemanticModel.load(out_path)}
        evals = {name: evaluate_semantic(m, val_paths) for name, m in stages.items()}
        timing = classify_ms_per_instance(stages["finetuned"], val_paths[:CLASSIFY_TIMING_SCENES])
        eval_s = time.monotonic() - t_eval
    _, meta = load_checkpoint(out_path)
    n_params = sum(p.numel() for p in stages["finetuned"].model.parameters())
    n_vocab = int(meta["token_ids"].numel())
    table = stages["finetuned"].model.token_embedding.weight
    metrics: dict[str, Any] = {
        "model": MODEL_NAME, "seed": seed, "data_root": str(data_root),
        "train": {"scenes": len(train_paths), "instances": len(data),
                  "labels": {f"{k[0].value}/{k[1]}/{k[2]}": int(len(v)) for k, v in index_by_key(data).items()}},
        "val_scenes": len(val_paths),
        "steps": {s: steps.of(s) for s in STAGE_ORDER}, "steps_done": run.steps_done,
        "batch": {"pretrain_crops": PRETRAIN_BATCH, "finetune_balanced_batches_per_step": FINETUNE_BATCHES_PER_STEP},
        "lr": {"pretrain": PRETRAIN_LR, "frozen": FROZEN_LR, "full": FULL_LR, "weight_decay": WEIGHT_DECAY},
        "wall_s": {"crops": round(crop_s, 1), **{k: round(v, 1) for k, v in run.wall_s.items()},
                   "eval": round(eval_s, 1), "total_this_call": round(time.monotonic() - t0, 1)},
        "budget_s": budget_s, "budget_hit": run.budget_hit, "threads": threads or torch.get_num_threads(),
        "params": {"total": n_params, "token_table_rows_stored": n_vocab,
                   "stored": n_params - table.numel() + n_vocab * table.shape[1]},
        "file_bytes": {"finetuned": out_path.stat().st_size, "pretrained": pretrained_path.stat().st_size},
        "logit_scale": {name: round(m.logit_scale, 3) for name, m in stages.items()},
        "cpu": cpu_info(),
        "classify_ms_per_instance": round(timing, 3),
        "val": {name: {k: v for k, v in e.items() if k != "records"} for name, e in evals.items()},
    }
    atomic_write_text(metrics_path, json.dumps(metrics, indent=2) + "\n")
    return metrics


# --- evaluation ---------------------------------------------------------------------------------------------------


def predict(model: SemanticModel, paths: Sequence[Path]) -> list[dict[str, Any]]:
    """Per labelled instance of ``paths``: classify with the renderer's true mask and true category."""
    records: list[dict[str, Any]] = []
    for path in paths:
        sample = read_sample(path)
        items = [(sample.mask(i.index), i.category) for i in sample.instances]
        for inst, sem in zip(sample.instances, model.classify(sample.frame, items), strict=True):
            records.append({"scene": sample.scene_id, "category": inst.category.value, "labels": inst.labels,
                            "groups": sem.groups, "logits": sem.logits, "embedding": sem.embedding})
    return records


def summarize(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Per group: n, accuracy, mean GT-signed margin, NLL, Brier and the confusion matrix (rows true)."""
    out: dict[str, Any] = {}
    for name, group in SEMANTIC_GROUPS.items():
        labels = list(group.labels)
        conf = np.zeros((len(labels), len(labels)), dtype=np.int64)
        margins, nll, brier = [], [], []
        by_cat: dict[str, list[bool]] = {}
        for r in records:
            if name not in r["labels"] or name not in r["groups"]:
                continue
            true = r["labels"][name]
            p, z = r["groups"][name], r["logits"][name]
            pred = max(labels, key=lambda k: (p[k], -labels.index(k)))
            conf[labels.index(true), labels.index(pred)] += 1
            by_cat.setdefault(str(r["category"]), []).append(pred == true)
            others = [z[k] for k in labels if k != true]
            margins.append(z[true] - max(others) if others else 0.0)
            nll.append(-math.log(max(p[true], 1e-12)))
            brier.append(sum((p[k] - (k == true)) ** 2 for k in labels))
        n = int(conf.sum())
        if n == 0:
            continue
        out[name] = {"n": n, "accuracy": round(float(np.trace(conf)) / n, 4),
                     "accuracy_by_category": {c: round(float(np.mean(v)), 4) for c, v in sorted(by_cat.items())},
                     "margin": round(float(np.mean(margins)), 4), "nll": round(float(np.mean(nll)), 4),
                     "brier": round(float(np.mean(brier)), 4), "labels": labels, "confusion": conf.tolist()}
    return out


def evaluate_semantic(model: SemanticModel, paths: Sequence[Path]) -> dict[str, Any]:
    """Per-group accuracy, GT-signed margin (true label's logit minus the best other), NLL, Brier and confusion
    over the labelled instances of ``paths``, classified with the renderer's true masks and categories (stage P's
    semantic part in isolation, as Table IV)."""
    records = predict(model, paths)
    return {"stage": model.stage, "scenes": len(paths), "instances": len(records), "groups": summarize(records)}


def classify_ms_per_instance(model: SemanticModel, paths: Sequence[Path]) -> float:
    """Wall milliseconds of :meth:`SemanticModel.classify` per instance over ``paths`` (crop included)."""
    samples = [read_sample(p) for p in paths]
    n, total = 0, 0.0
    for s in samples:
        items = [(s.mask(i.index), i.category) for i in s.instances]
        t = time.perf_counter()
        model.classify(s.frame, items)
        total += time.perf_counter() - t
        n += len(items)
    return 1000.0 * total / max(1, n)


def plot_semantic(models: Mapping[str, SemanticModel], paths: Sequence[Path], out_dir: Path, *,
                  groups: Sequence[str] = ("visibility", "graspable", "rotation", "occupancy"),
                  tsne_group: str = "occupancy", seed: int = 0) -> list[Path]:
    """Write ``confusion_<group>.png`` (one panel per model) and ``tsne_<tsne_group>.png`` (the image embeddings
    of that group's instances, coloured by true label, one panel per model) into ``out_dir``; return the paths.

    ``models`` maps a panel title (e.g. "fine-tuned", "pretrained") to a model; instances use true masks and
    categories, as :func:`evaluate_semantic`.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from sklearn.manifold import TSNE  # type: ignore[import-untyped]

    out_dir.mkdir(parents=True, exist_ok=True)
    records = {title: predict(m, paths) for title, m in models.items()}
    summaries = {title: summarize(r) for title, r in records.items()}
    written: list[Path] = []
    for group in groups:
        fig, axes = plt.subplots(1, len(models), figsize=(3.2 * len(models), 3.0), squeeze=False)
        for ax, (title, summ) in zip(axes[0], summaries.items(), strict=True):
            if group not in summ:
                ax.set_axis_off()
                ax.set_title(f"{title}: no {group} instances")
                continue
            conf = np.asarray(summ[group]["confusion"])
            labels = summ[group]["labels"]
            ax.imshow(conf, cmap="Blues")
            for (r, c), v in np.ndenumerate(conf):
                ax.text(c, r, str(v), ha="center", va="center",
                        color="white" if v > conf.max() / 2 else "black")
            ax.set_xticks(range(len(labels)), labels)
            ax.set_yticks(range(len(labels)), labels)
            ax.set_xlabel("predicted")
            ax.set_ylabel("true")
            ax.set_title(f"{title} {group}\nacc {summ[group]['accuracy']:.3f} (n={summ[group]['n']})", fontsize=9)
        fig.tight_layout()
        path = out_dir / f"confusion_{group}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)
    fig, axes = plt.subplots(1, len(models), figsize=(4.0 * len(models), 3.6), squeeze=False)
    for ax, (title, recs) in zip(axes[0], records.items(), strict=True):
        sel = [r for r in recs if tsne_group in r["labels"]]
        if len(sel) < 3:
            ax.set_axis_off()
            ax.set_title(f"{title}: too few {tsne_group} instances")
            continue
        emb = np.asarray([r["embedding"] for r in sel])
        xy = TSNE(n_components=2, perplexity=min(30.0, (len(sel) - 1) / 3.0), random_state=seed,
                  init="pca").fit_transform(emb)
        for label in SEMANTIC_GROUPS[tsne_group].labels:
            m = np.asarray([r["labels"][tsne_group] == label for r in sel])
            ax.scatter(xy[m, 0], xy[m, 1], s=10, label=f"{label} ({int(m.sum())})")
        ax.set_title(f"{title}: {tsne_group} embeddings (t-SNE)", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.legend(fontsize=8)
    fig.tight_layout()
    path = out_dir / f"tsne_{tsne_group}.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    written.append(path)
    return written


def default_out_path() -> Path:
    """Where the shipped fine-tuned weights live."""
    return models_dir() / "semantic.pt"


__all__ = ["STAGES", "StageSteps", "balanced_batch", "build_crops", "evaluate_semantic", "plot_semantic",
           "train_semantic", "default_out_path"]
