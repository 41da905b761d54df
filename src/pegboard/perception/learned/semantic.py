"""The CLIP semantic-group model of stage P (paper IV-A, eqs. 1-4, Table I), built on open_clip.

The model is a tiny open_clip CLIP: CLIP's modified-ResNet image tower (three-conv stem, one bottleneck block
per stage, attention pooling; width 16) on 64x64 crops and a 3-layer, 128-wide text transformer over open_clip's
own BPE tokenizer, 128-d joint space. Its config :data:`CONFIG_FILE` ships beside the weights and is registered
with ``open_clip.add_model_config``. A convolutional tower, because it learns from a few thousand crops on two
CPU cores far faster than a ViT of the same size (measured: a 6-layer, 128-wide ViT with 8-px patches was 2.2x
slower per step and had not learned the part shapes after 250 pretraining steps). It is trained here
from scratch by :mod:`pegboard.perception.training.semantic` in two stages: a generic *pretrained* stage (our
analogue of an off-the-shelf CLIP) and the paper's domain *fine-tuned* stage.

Inference, as in IV-A:

1. **Adaptive ROI crop** (:func:`crop_roi`): a square window centred on the mask's bounding box, its side the
   longer box side times :data:`CONTEXT_FACTOR` (at least :data:`MIN_CROP_PX`, at most the frame's shorter
   side), resized to :data:`INPUT_PX`. Pixels of the window outside the frame are padded with :data:`PAD_RGB`
   (the CLIP mean colour, so they normalise to about zero). The crop is the plain RGB window: nothing outside
   the mask is zeroed or dimmed, because the states that matter (a part resting on this one, a part between the
   jaws, the fingers around a held part) are exactly the pixels that are *not* in the instance's visible mask.
2. **Image embedding** u = normalize(f(crop)) (eq. 1).
3. **Prompts.** Identity prompts come from the detector category (only that category's identity labels);
   state prompts name the category noun ("a hole rotated in-plane") so one label's text differs per category.
   **Template ensembling** (eq. 2): each label's templates are encoded, normalised, averaged and normalised
   again. All label embeddings are computed once, when the model is loaded.
4. **Logits** z = exp(tau) <u, v> with the learned logit scale (eq. 3), and the **category filter**: only the
   groups of :func:`~pegboard.model.observation.groups_for` the detector category are scored, and the
   **group softmax** (eq. 4) runs over each group's labels.

Shipped checkpoints store the token-embedding rows of the words the package's prompts and captions use, not the
whole 49,408-row CLIP vocabulary table (25 MB for a 128-wide tower, more than the rest of the model four times
over); the other rows load as zeros. Every prompt this module or the trainer encodes is inside that vocabulary,
so their embeddings are exactly those of the trained model. Encoding other text with a shipped model is not
supported (:meth:`SemanticModel.encode_texts` refuses it).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image

from pegboard.io import InputError
from pegboard.model.frame import RGBDFrame
from pegboard.model.observation import SEMANTIC_GROUPS, Category, groups_for

logger = logging.getLogger(__name__)

MODEL_NAME = "pegboard_clip_tiny"
"""open_clip model name; the config file is ``<MODEL_NAME>.json`` (open_clip names a config by its stem)."""
CONFIG_FILE = f"{MODEL_NAME}.json"
WEIGHTS_FILES: dict[str, str] = {"finetuned": "semantic.pt", "pretrained": "semantic_pretrained.pt"}
"""Shipped weights per stage, under :func:`models_dir`."""
STAGES: tuple[str, ...] = tuple(WEIGHTS_FILES)
CHECKPOINT_FORMAT = "pegboard-semantic/1"
INPUT_PX = 64
"""Side of the square model input, pixels (the config's ``image_size``)."""
CONTEXT_FACTOR = 1.5
"""Crop side over the longer side of the mask's bounding box: enough context to see the fingers around a held
part, a part resting on this one and the jaws' contents."""
MIN_CROP_PX = 24
"""Smallest crop side, pixels of the frame, so a sliver of a mask still gets some context."""
PAD_RGB: tuple[int, int, int] = (123, 117, 104)
"""Fill for crop pixels outside the frame: CLIP's mean colour, which normalises to about zero."""
IMAGE_MEAN: tuple[float, float, float] = (0.48145466, 0.4578275, 0.40821073)
IMAGE_STD: tuple[float, float, float] = (0.26862954, 0.26130258, 0.27577711)
"""open_clip's (OpenAI) normalisation, kept so the tower sees inputs on the usual scale."""
INFERENCE_THREADS = 1
"""Intra-op threads for one classify call: the batches are a scene's instances, and extra threads only contend
on the shared 2-core machines."""

CATEGORY_NOUN: dict[Category, str] = {
    Category.PEG: "peg", Category.HOLE: "hole", Category.GEAR: "gear", Category.GRIPPER: "gripper",
}

IDENTITY_TEMPLATES: tuple[str, ...] = ("a {}", "a photo of a {}", "a rendering of a {}")
"""Templates of the identity labels ("circle peg", "spur gear", ...); the gripper uses Table I's own three."""
GRIPPER_IDENTITY_PROMPTS: tuple[str, ...] = ("a gripper", "two-finger gripper", "parallel gripper")

STATE_PROMPTS: dict[str, dict[str, tuple[str, ...]]] = {
    # Table I's candidate prompts, with the category noun ({}) injected from the detector category.
    "visibility": {
        "visible": ("a {}, a single object", "a {}, one object visible", "a {}, an isolated object"),
        "occluded": ("a {}, an occluded object", "a {}, a blocked object", "a {}, a covered object",
                     "a {}, an obscured object"),
    },
    "graspable": {
        "grasped": ("a grasped {}", "a {} held by the gripper", "a {} picked up"),
        "free": ("a free {}", "a loose {}", "an unattached {}", "a {} not held"),
    },
    "gear_shaft_exist": {
        "with gear shaft": ("a {} with gear shaft", "a circle {} that is a gear shaft"),
        "no gear shaft": ("a {} with no gear shaft", "a circle {} that is not a gear shaft"),
    },
    "rotation": {
        "aligned": ("an aligned {}", "a {} in axis-aligned orientation", "a horizontal and vertical {}"),
        "misaligned": ("a misaligned {}", "a {} rotated in-plane", "a {} turned within the image plane",
                       "a {} rotated 20 degrees"),
    },
    "occupancy": {
        "occupied": ("a {} grasping a component", "a {} with object between the jaws"),
        "empty": ("a {} grasping nothing", "a {} with empty jaws", "a {} with space between the jaws"),
    },
}

LabelKey = tuple[Category, str, str]
"""(detector category, group name, label): one text of the model."""


def models_dir() -> Path:
    """Directory of the shipped perception models."""
    return Path(str(resources.files("pegboard") / "data" / "models" / "perception"))


def label_prompts(category: Category, group: str, label: str) -> tuple[str, ...]:
    """The template variants of one label for one detector category (``KeyError`` if the group does not apply)."""
    spec = SEMANTIC_GROUPS[group]
    if category not in spec.categories or label not in spec.labels:
        raise KeyError(f"label {label!r} of group {group!r} does not apply to category {category.value}")
    if spec.kind == "identity":
        if group == "gripper_identity":
            return GRIPPER_IDENTITY_PROMPTS
        return tuple(t.format(label) for t in IDENTITY_TEMPLATES)
    noun = CATEGORY_NOUN[category]
    return tuple(t.format(noun) for t in STATE_PROMPTS[group][label])


def label_keys(category: Category | None = None) -> list[LabelKey]:
    """Every (category, group, label) text, in category, registry and label order (one category if given)."""
    cats = list(Category) if category is None else [category]
    return [(c, g.name, label) for c in cats for g in groups_for(c) for label in g.labels]


def all_prompts() -> list[str]:
    """Every prompt the inference path encodes."""
    return [p for key in label_keys() for p in label_prompts(*key)]


@contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Run the block with ``n`` torch intra-op threads (``None``: leave as is), restoring the setting after."""
    before = torch.get_num_threads()
    if n is not None:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


# --- model construction and checkpoints ------------------------------------------------------------------------


def register_config() -> None:
    """Make :data:`MODEL_NAME` known to open_clip (idempotent)."""
    import open_clip  # type: ignore[import-untyped]

    if MODEL_NAME not in open_clip.list_models():
        open_clip.add_model_config(models_dir() / CONFIG_FILE)


def build_model() -> Any:
    """A randomly initialised model of the shipped config (seed torch first for a reproducible one)."""
    import open_clip

    register_config()
    # pretrained=None: nothing is downloaded; every weight comes from our own training. open_clip logs a warning
    # that the model starts random, which is the point here (the checkpoint is loaded next), so it is muted.
    clip_log = logging.getLogger("open_clip.factory")
    level = clip_log.level
    clip_log.setLevel(logging.ERROR)
    try:
        return open_clip.create_model(MODEL_NAME, pretrained=None)
    finally:
        clip_log.setLevel(level)


def build_tokenizer() -> Any:
    """open_clip's BPE tokenizer for the config's context length (the vocabulary ships inside open_clip)."""
    import open_clip

    register_config()
    return open_clip.get_tokenizer(MODEL_NAME)


def vocabulary(tokenizer: Any, texts: Iterable[str]) -> torch.Tensor:
    """Sorted token ids used by ``texts``; raises if a text does not fit the context length."""
    texts = list(texts)
    ids = tokenizer(texts)
    eot = int(tokenizer.eot_token_id)
    for text, row in zip(texts, ids, strict=True):
        if eot not in row.tolist():
            raise ValueError(f"prompt {text!r} is longer than the text context ({ids.shape[1]} tokens)")
    return torch.unique(ids)


def save_checkpoint(model: Any, path: Path, *, stage: str, texts: Iterable[str], meta: dict[str, Any]) -> None:
    """Write a shipped checkpoint: the state dict with the token table cut to the rows ``texts`` use."""
    from pegboard.io import atomic_output

    if stage not in STAGES:
        raise ValueError(f"unknown semantic stage {stage!r}; known: {', '.join(STAGES)}")
    tok = build_tokenizer()
    ids = vocabulary(tok, list(texts) + all_prompts())
    state = {k: v.detach().clone().contiguous() for k, v in model.state_dict().items()}
    table = state.pop("token_embedding.weight")
    payload = {
        "format": CHECKPOINT_FORMAT, "model_name": MODEL_NAME, "stage": stage, "meta": meta,
        "state_dict": state, "token_ids": ids, "token_rows": table[ids].clone(),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path) as tmp:
        torch.save(payload, tmp)


def load_checkpoint(path: Path) -> tuple[Any, dict[str, Any]]:
    """The model of a checkpoint written by :func:`save_checkpoint`, in eval mode, and its payload metadata."""
    if not path.is_file():
        raise InputError(f"{path}: no semantic model weights there (train them with `pegboard train perception`)")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, EOFError, ValueError) as err:
        raise InputError(f"{path}: not a readable semantic checkpoint ({err})") from err
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise InputError(f"{path}: not a semantic checkpoint of format {CHECKPOINT_FORMAT}")
    if payload.get("model_name") != MODEL_NAME:
        raise InputError(f"{path}: made for model {payload.get('model_name')!r}, this code builds {MODEL_NAME}")
    model = build_model()
    state = dict(payload["state_dict"])
    table = torch.zeros_like(model.token_embedding.weight)
    ids = payload["token_ids"].long()
    table[ids] = payload["token_rows"].to(table.dtype)
    state["token_embedding.weight"] = table
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as err:
        raise InputError(f"{path}: weights do not fit the {MODEL_NAME} config ({err})") from err
    model.eval()
    meta = {"stage": str(payload["stage"]), "token_ids": ids, **dict(payload.get("meta") or {})}
    return model, meta


# --- crops ------------------------------------------------------------------------------------------------------


def roi_square(mask: np.ndarray, *, scale: float = 1.0, shift: tuple[float, float] = (0.0, 0.0)
               ) -> tuple[int, int, int]:
    """The adaptive square ROI of a mask as (x0, y0, side) in frame pixels.

    ``scale`` multiplies the side and ``shift`` moves the centre by fractions of the side (training jitter only).
    """
    rows, cols = np.nonzero(mask)
    if rows.size == 0:
        raise ValueError("empty instance mask: nothing to crop")
    h, w = mask.shape
    bw, bh = float(cols.max() + 1 - cols.min()), float(rows.max() + 1 - rows.min())
    side = max(MIN_CROP_PX, max(bw, bh) * CONTEXT_FACTOR) * scale
    side = min(side, float(min(h, w)))
    cx = 0.5 * (cols.min() + cols.max() + 1) + shift[0] * side
    cy = 0.5 * (rows.min() + rows.max() + 1) + shift[1] * side
    s = max(1, int(round(side)))
    return int(round(cx - 0.5 * s)), int(round(cy - 0.5 * s)), s


def crop_square(rgb: np.ndarray, x0: int, y0: int, side: int, size: int = INPUT_PX) -> np.ndarray:
    """The ``side``-pixel square at (x0, y0) of ``rgb``, out-of-frame pixels padded, resized to ``size``."""
    h, w = rgb.shape[:2]
    canvas = np.empty((side, side, 3), dtype=np.uint8)
    canvas[:] = np.asarray(PAD_RGB, dtype=np.uint8)
    fx0, fy0, fx1, fy1 = max(0, x0), max(0, y0), min(w, x0 + side), min(h, y0 + side)
    if fx1 > fx0 and fy1 > fy0:
        canvas[fy0 - y0:fy1 - y0, fx0 - x0:fx1 - x0] = rgb[fy0:fy1, fx0:fx1]
    if side == size:
        return canvas
    return np.asarray(Image.fromarray(canvas).resize((size, size), Image.Resampling.BILINEAR))


def crop_roi(rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The model input of one instance: its adaptive square ROI crop, (INPUT_PX, INPUT_PX, 3) uint8."""
    if mask.shape != rgb.shape[:2]:
        raise ValueError(f"mask shape {mask.shape} does not match the frame {rgb.shape[:2]}")
    return crop_square(rgb, *roi_square(mask))


def to_input(crops: np.ndarray) -> torch.Tensor:
    """(N, S, S, 3) uint8 crops -> normalised (N, 3, S, S) float tensor."""
    x = torch.from_numpy(np.ascontiguousarray(crops)).permute(0, 3, 1, 2).float().div_(255.0)
    mean = torch.tensor(IMAGE_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGE_STD).view(1, 3, 1, 1)
    return (x - mean) / std


# --- the model --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class InstanceSemantics:
    """The semantic groups of one instance: per group of ``groups_for(category)``, labels in SEMANTIC_GROUPS
    order, the group softmax (``groups``), the raw logits z before it (``logits``) and the image embedding u."""

    groups: dict[str, dict[str, float]]
    logits: dict[str, dict[str, float]]
    embedding: list[float]


def label_embeddings(model: Any, tokenizer: Any, keys: Sequence[LabelKey]) -> torch.Tensor:
    """Template-ensembled text embeddings (eq. 2), one normalised row per key."""
    prompts = [label_prompts(*k) for k in keys]
    flat = [p for group in prompts for p in group]
    with torch.no_grad():
        emb = F.normalize(model.encode_text(tokenizer(flat)), dim=-1)
    rows, start = [], 0
    for group in prompts:
        rows.append(F.normalize(emb[start:start + len(group)].mean(dim=0), dim=-1))
        start += len(group)
    return torch.stack(rows)


class SemanticModel:
    """A trained CLIP with its label embeddings precomputed; :meth:`classify` scores instances of a frame."""

    def __init__(self, model: Any, stage: str, *, tokenizer: Any = None, vocabulary_ids: torch.Tensor | None = None
                 ) -> None:
        self.model = model.eval()
        self.stage = stage
        self._tokenizer = tokenizer if tokenizer is not None else build_tokenizer()
        self._vocab = None if vocabulary_ids is None else set(vocabulary_ids.tolist())
        self._keys = label_keys()
        self._row = {k: i for i, k in enumerate(self._keys)}
        self._text = label_embeddings(self.model, self._tokenizer, self._keys)

    @classmethod
    def load(cls, path: Path | None = None, stage: str = "finetuned") -> SemanticModel:
        """Load shipped weights of ``stage`` ("pretrained" or "finetuned"), or the checkpoint at ``path``."""
        if stage not in STAGES:
            raise ValueError(f"unknown semantic stage {stage!r}; known: {', '.join(STAGES)}")
        model, meta = load_checkpoint(path if path is not None else models_dir() / WEIGHTS_FILES[stage])
        return cls(model, str(meta["stage"]), vocabulary_ids=meta["token_ids"])

    @property
    def logit_scale(self) -> float:
        """exp(tau), the learned multiplier of the cosine similarities (eq. 3)."""
        return float(self.model.logit_scale.detach().exp())

    def encode_texts(self, texts: Sequence[str]) -> torch.Tensor:
        """Normalised text embeddings; refuses text outside a shipped model's vocabulary."""
        ids = self._tokenizer(list(texts))
        if self._vocab is not None:
            unknown = set(ids.unique().tolist()) - self._vocab
            if unknown:
                raise ValueError(f"texts use {len(unknown)} tokens outside this checkpoint's stored vocabulary")
        with torch.no_grad():
            return F.normalize(self.model.encode_text(ids), dim=-1)

    def embed_crops(self, crops: np.ndarray) -> torch.Tensor:
        """Normalised image embeddings u (eq. 1) of (N, INPUT_PX, INPUT_PX, 3) uint8 crops."""
        with torch.no_grad():
            return F.normalize(self.model.encode_image(to_input(crops)), dim=-1)

    def scores(self, embedding: torch.Tensor, category: Category) -> tuple[dict[str, dict[str, float]],
                                                                           dict[str, dict[str, float]]]:
        """Group softmax and raw logits of one image embedding under the category filter."""
        scale = self.model.logit_scale.detach().exp()
        groups: dict[str, dict[str, float]] = {}
        logits: dict[str, dict[str, float]] = {}
        for g in groups_for(category):
            rows = [self._row[(category, g.name, label)] for label in g.labels]
            z = scale * (self._text[rows] @ embedding)
            p = torch.softmax(z.double(), dim=0)
            logits[g.name] = {label: float(v) for label, v in zip(g.labels, z.tolist(), strict=True)}
            groups[g.name] = {label: float(v) for label, v in zip(g.labels, p.tolist(), strict=True)}
        return groups, logits

    def classify(self, frame: RGBDFrame, items: Sequence[tuple[np.ndarray, Category]]) -> list[InstanceSemantics]:
        """Semantic groups of each (mask, detector category) item of ``frame``, in item order."""
        if not items:
            return []
        crops = np.stack([crop_roi(frame.rgb, np.asarray(mask, dtype=bool)) for mask, _ in items])
        with torch_threads(INFERENCE_THREADS):
            u = self.embed_crops(crops)
        out: list[InstanceSemantics] = []
        for row, (_, category) in zip(u, items, strict=True):
            groups, logits = self.scores(row, Category(category))
            out.append(InstanceSemantics(groups=groups, logits=logits, embedding=[float(v) for v in row.tolist()]))
        return out
