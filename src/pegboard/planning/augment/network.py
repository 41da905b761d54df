"""The JS-Trans discriminator: a single-token Transformer encoder over x_j (paper IV-C-2), and its checkpoint.

A checkpoint is a directory with ``weights.pt`` (a plain tensor state dict, loaded with
``weights_only=True``) and ``config.json`` (architecture, feature kind, thresholds, the baseline reference
distributions, and the SHA-256 of the weights file).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
import torch
from torch import nn

from pegboard.io import InputError, atomic_write_text, read_json
from pegboard.model import SUPPORTIVE_ACTIONS
from pegboard.planning.augment.features import INPUT_DIM, FeatureKind, Reference

ACTIONS: tuple[str, ...] = tuple(a.value for a in SUPPORTIVE_ACTIONS)
"""Output order of the head: release, remove, align."""
WEIGHTS_FILE = "weights.pt"
CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.json"
DEFAULT_THRESHOLD = 0.5
INFERENCE_THREADS = 1
"""Intra-op threads for a forward pass: the batches are tiny, and extra threads only contend (10x slower
measured on a shared 2-core machine)."""


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the block with ``n`` torch intra-op threads, restoring the caller's setting afterwards."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@dataclass(frozen=True)
class NetConfig:
    """Architecture of the mapper."""

    input_dim: int = INPUT_DIM
    d_model: int = 32
    n_heads: int = 4
    n_layers: int = 2
    ff_dim: int = 64
    dropout: float = 0.1


class JSTransNet(nn.Module):
    """x (B, D) -> one token -> TransformerEncoder -> trigger logits (B, |A_supp|)."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        self.embed = nn.Linear(cfg.input_dim, cfg.d_model)
        layer = nn.TransformerEncoderLayer(
            d_model=cfg.d_model, nhead=cfg.n_heads, dim_feedforward=cfg.ff_dim, dropout=cfg.dropout,
            batch_first=True,
        )
        self.encoder = nn.TransformerEncoder(layer, num_layers=cfg.n_layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(cfg.d_model)
        self.head = nn.Linear(cfg.d_model, len(ACTIONS))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Logits of the supportive-action triggers."""
        token = self.embed(x).unsqueeze(1)  # (B, 1, d): the single token
        return self.head(self.norm(self.encoder(token).squeeze(1)))


@dataclass
class JSTransModel:
    """A trained mapper with its thresholds and baseline reference, ready for :func:`augment`."""

    net: JSTransNet
    net_config: NetConfig
    feature_kind: FeatureKind
    reference: Reference
    thresholds: dict[str, float]
    training: dict[str, object] = field(default_factory=dict)

    def probabilities(self, x: np.ndarray) -> np.ndarray:
        """Trigger probabilities y_hat for a (B, D) or (D,) feature array."""
        batch = np.atleast_2d(x).astype(np.float32)
        self.net.eval()
        with torch.no_grad(), torch_threads(INFERENCE_THREADS):
            return torch.sigmoid(self.net(torch.from_numpy(batch))).numpy()

    def flags(self, x: np.ndarray) -> np.ndarray:
        """Boolean triggers ``y_hat_k > tau_k`` (B, |A_supp|)."""
        tau = np.asarray([self.thresholds.get(a, DEFAULT_THRESHOLD) for a in ACTIONS])
        return self.probabilities(x) > tau

    def save(self, directory: Path) -> None:
        """Write ``weights.pt`` and ``config.json``, each atomically (a temp file renamed on success and removed
        on failure), the config last so that it always names the weights' hash."""
        directory.mkdir(parents=True, exist_ok=True)
        weights = directory / WEIGHTS_FILE
        state = {k: v.detach().clone().contiguous() for k, v in self.net.state_dict().items()}
        # torch names the archive inside the file after the file's stem, so the temp file keeps the stem
        # ("weights.tmp"): the same bytes, and so the same sha256, as every earlier checkpoint.
        tmp = weights.with_suffix(".tmp")
        try:
            torch.save(state, tmp)
            tmp.replace(weights)
        finally:
            tmp.unlink(missing_ok=True)
        meta = {
            "net": asdict(self.net_config),
            "feature_kind": self.feature_kind.value,
            "actions": list(ACTIONS),
            "thresholds": self.thresholds,
            "reference": self.reference.to_json(),
            "training": self.training,
            "weights_sha256": hashlib.sha256(weights.read_bytes()).hexdigest(),
        }
        write_json(directory / CONFIG_FILE, meta)

    @classmethod
    def load(cls, directory: Path) -> JSTransModel:
        """Read a checkpoint directory written by :meth:`save`."""
        meta = read_json(directory / CONFIG_FILE)
        try:
            cfg = NetConfig(**meta["net"])
        except (KeyError, TypeError) as err:
            raise InputError(f"{directory / CONFIG_FILE}: not a JS-Trans config ({err})") from err
        net = JSTransNet(cfg)
        state = torch.load(directory / WEIGHTS_FILE, map_location="cpu", weights_only=True)
        net.load_state_dict(state)
        net.eval()
        return cls(
            net=net,
            net_config=cfg,
            feature_kind=FeatureKind(meta["feature_kind"]),
            reference=Reference.from_json(meta["reference"]),
            thresholds={k: float(v) for k, v in meta["thresholds"].items()},
            training=meta.get("training", {}),
        )


def write_json(path: Path, data: object) -> None:
    """Write JSON atomically (:func:`pegboard.io.atomic_write_text`), sorted keys, trailing newline."""
    atomic_write_text(path, json.dumps(data, indent=1, sort_keys=True) + "\n")


def shipped_model_dir() -> Path:
    """Where the shipped checkpoint lives inside the installed package."""
    return Path(str(resources.files("pegboard") / "data" / "models" / "jstrans"))


def load_shipped() -> JSTransModel:
    """Load the shipped JS-Trans checkpoint."""
    directory = shipped_model_dir()
    if not (directory / WEIGHTS_FILE).exists():
        raise FileNotFoundError(f"no shipped JS-Trans checkpoint in {directory}; run `pegboard train jstrans`")
    return JSTransModel.load(directory)
