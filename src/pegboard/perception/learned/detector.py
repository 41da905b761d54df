"""The learned detector ``maskrcnn``: torchvision Mask R-CNN with a light RGB-D backbone, trained here from scratch.

No pretrained weights exist offline, so the backbone is small enough to train on two CPU cores: a narrow
ResNet-style network (BasicBlocks, 32/64/128 channels at strides 4/8/16) with a 64-channel FPN, a 256-unit box
head and a 64-channel mask head. The input is the RGB image plus the depth image as a fourth channel (parts stand
out of the table in depth whatever colour the domain randomisation gave them). Frames are used at their full
640x480 resolution: pegs are only 10-25 px wide, so torchvision's resize is disabled (:class:`_NoResize`).

:meth:`MaskRCNNDetector.detect` returns score-thresholded detections after torchvision's per-class NMS and a
class-agnostic NMS (one part should not come out as both a peg and a gear), sorted by score. Each detection
carries the detector's softmax over the four categories for its box (``category_prior``), re-evaluated on the
final box because torchvision's post-processing keeps only the winning class score.
"""

from __future__ import annotations

import json
import logging
from collections import OrderedDict
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from torchvision.models.detection import MaskRCNN  # type: ignore[import-untyped]
from torchvision.models.detection.anchor_utils import AnchorGenerator  # type: ignore[import-untyped]
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead  # type: ignore[import-untyped]
from torchvision.models.detection.image_list import ImageList  # type: ignore[import-untyped]
from torchvision.models.detection.mask_rcnn import MaskRCNNHeads, MaskRCNNPredictor  # type: ignore[import-untyped]
from torchvision.models.detection.transform import GeneralizedRCNNTransform  # type: ignore[import-untyped]
from torchvision.models.resnet import BasicBlock  # type: ignore[import-untyped]
from torchvision.ops import MultiScaleRoIAlign, box_iou  # type: ignore[import-untyped]
from torchvision.ops.feature_pyramid_network import FeaturePyramidNetwork, LastLevelMaxPool  # type: ignore[import-untyped]

from pegboard.model import Category
from pegboard.model.frame import DEPTH_INVALID_MM, RGBDFrame

log = logging.getLogger(__name__)

CATEGORY_BY_ID: dict[int, Category] = {1: Category.PEG, 2: Category.HOLE, 3: Category.GEAR, 4: Category.GRIPPER}
"""Class id -> category; the inverse of ``pegboard.perception.training.data.CATEGORY_IDS`` (0 is background)."""
NUM_CLASSES = 1 + len(CATEGORY_BY_ID)

SCORE_THRESHOLD = 0.5
"""Class score below which :meth:`MaskRCNNDetector.detect` drops a detection (deployment operating point)."""
EVAL_SCORE_THRESHOLD = 0.05
"""Score threshold used when measuring AP (COCO practice: keep low-confidence detections for the PR curve)."""
MASK_THRESHOLD = 0.5
"""Mask probability above which a pixel belongs to the instance."""
AGNOSTIC_NMS_IOU = 0.6
"""Box IoU above which the lower-scored of two detections of different classes is dropped."""
MAX_DETECTIONS = 60
"""Detections kept per frame (a scene has at most ~30 parts)."""

BACKBONE_CHANNELS = (32, 64, 128)
"""Channels of the three backbone stages (strides 4, 8 and 16 px)."""
FPN_CHANNELS = 64
BOX_HEAD_UNITS = 256
MASK_HEAD_CHANNELS = (64, 64, 64)
ANCHOR_SIZES_PX = ((12, 20), (28, 40), (56, 80), (112, 160))
"""Anchor side lengths per FPN level (strides 4, 8, 16, 32): pegs 10-25 px, holes ~40 px, the gripper ~100 px."""
ANCHOR_RATIOS = (0.5, 1.0, 2.0)
IN_CHANNELS = 4
"""RGB plus depth."""
DEPTH_MEAN_M = 1.0
"""Depth (m) invalid pixels are filled with; also the normalisation mean of the depth channel."""
IMAGE_MEAN = (0.5, 0.5, 0.5, DEPTH_MEAN_M)
IMAGE_STD = (0.25, 0.25, 0.25, 0.15)
"""Per-channel normalisation (RGB in [0, 1], depth in metres)."""
WEIGHTS_FILE = "detector.pt"
METRICS_FILE = "detector_metrics.json"


def shipped_weights_path() -> Path:
    """The weights that ship with pegboard (``pegboard/data/models/perception/detector.pt``)."""
    return Path(str(resources.files("pegboard") / "data" / "models" / "perception" / WEIGHTS_FILE))


@dataclass(frozen=True)
class Detection2D:
    """One detected instance in image space."""

    mask: np.ndarray
    """(H, W) bool, the frame's shape."""
    category: Category
    score: float
    category_prior: dict[Category, float]
    """The detector's distribution over categories for this instance (sums to 1)."""
    box_px: tuple[float, float, float, float]
    """x0, y0, x1, y1 in pixels."""


class _Backbone(nn.Module):
    """Narrow ResNet-style feature extractor returning stride 4/8/16 maps, followed by an FPN."""

    def __init__(self) -> None:
        super().__init__()
        c1, c2, c3 = BACKBONE_CHANNELS
        # Two stride-2 3x3 convolutions instead of ResNet's 7x7 + max-pool: cheaper and keeps thin pegs.
        self.stem = nn.Sequential(
            nn.Conv2d(IN_CHANNELS, 24, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(24), nn.ReLU(inplace=True),
            nn.Conv2d(24, c1, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(c1), nn.ReLU(inplace=True),
        )
        self.layer1 = nn.Sequential(BasicBlock(c1, c1), BasicBlock(c1, c1))
        self.layer2 = nn.Sequential(_down_block(c1, c2), BasicBlock(c2, c2))
        self.layer3 = nn.Sequential(_down_block(c2, c3), BasicBlock(c3, c3))
        self.fpn = FeaturePyramidNetwork(list(BACKBONE_CHANNELS), FPN_CHANNELS, extra_blocks=LastLevelMaxPool())
        self.out_channels = FPN_CHANNELS

    def forward(self, x: Tensor) -> dict[str, Tensor]:
        f1 = self.layer1(self.stem(x))
        f2 = self.layer2(f1)
        f3 = self.layer3(f2)
        out: dict[str, Tensor] = self.fpn(OrderedDict([("0", f1), ("1", f2), ("2", f3)]))
        return out


def _down_block(c_in: int, c_out: int) -> BasicBlock:
    downsample = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride=2, bias=False), nn.BatchNorm2d(c_out))
    return BasicBlock(c_in, c_out, stride=2, downsample=downsample)


class _NoResize(GeneralizedRCNNTransform):
    """Normalise and batch, never resize: training crops and full frames keep their pixel scale."""

    def resize(self, image: Tensor, target: dict[str, Tensor] | None = None) -> tuple[Tensor, dict[str, Tensor] | None]:
        return image, target


def build_model() -> MaskRCNN:
    """A freshly initialised Mask R-CNN with the light backbone and heads (5 classes: background + 4)."""
    backbone = _Backbone()
    anchors = AnchorGenerator(sizes=ANCHOR_SIZES_PX, aspect_ratios=(ANCHOR_RATIOS,) * len(ANCHOR_SIZES_PX))
    box_pool = MultiScaleRoIAlign(featmap_names=["0", "1", "2"], output_size=7, sampling_ratio=2)
    mask_pool = MultiScaleRoIAlign(featmap_names=["0", "1", "2"], output_size=14, sampling_ratio=2)
    model = MaskRCNN(
        backbone,
        num_classes=None,
        min_size=480, max_size=640, image_mean=list(IMAGE_MEAN), image_std=list(IMAGE_STD),
        rpn_anchor_generator=anchors,
        rpn_pre_nms_top_n_train=1000, rpn_post_nms_top_n_train=500,
        rpn_pre_nms_top_n_test=600, rpn_post_nms_top_n_test=300,
        box_roi_pool=box_pool,
        box_head=TwoMLPHead(FPN_CHANNELS * 7 * 7, BOX_HEAD_UNITS),
        box_predictor=FastRCNNPredictor(BOX_HEAD_UNITS, NUM_CLASSES),
        box_score_thresh=EVAL_SCORE_THRESHOLD, box_detections_per_img=MAX_DETECTIONS,
        box_batch_size_per_image=128,
        mask_roi_pool=mask_pool,
        mask_head=MaskRCNNHeads(FPN_CHANNELS, list(MASK_HEAD_CHANNELS), 1),
        mask_predictor=MaskRCNNPredictor(MASK_HEAD_CHANNELS[-1], MASK_HEAD_CHANNELS[-1], NUM_CLASSES),
    )
    model.transform = _NoResize(480, 640, list(IMAGE_MEAN), list(IMAGE_STD))
    return model


def frame_tensor(rgb: np.ndarray, depth_mm: np.ndarray) -> Tensor:
    """The (4, H, W) float input of a frame: RGB in [0, 1] and depth in metres (no reading -> the mean)."""
    depth_m = depth_mm.astype(np.float32) / 1000.0
    depth_m[depth_mm == DEPTH_INVALID_MM] = DEPTH_MEAN_M
    x = np.concatenate([rgb.astype(np.float32) / 255.0, depth_m[..., None]], axis=-1)
    return torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))


def count_parameters(model: nn.Module) -> int:
    """Number of parameters of ``model``."""
    return sum(p.numel() for p in model.parameters())


class MaskRCNNDetector:
    """Instance segmentation of an RGB-D frame into peg, hole, gear and gripper masks."""

    def __init__(self, model: MaskRCNN, *, score_threshold: float = SCORE_THRESHOLD) -> None:
        self.model = model.eval()
        self.score_threshold = score_threshold

    @classmethod
    def load(cls, path: Path | None = None) -> MaskRCNNDetector:
        """Load weights written by ``train_detector`` (``None``: the shipped weights)."""
        path = shipped_weights_path() if path is None else Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"detector weights not found: {path} (train them with `pegboard train perception`)")
        try:
            blob = torch.load(path, map_location="cpu", weights_only=True)
            state = blob["model"] if isinstance(blob, dict) and "model" in blob else blob
            model = build_model()
            model.load_state_dict(state)
        except (RuntimeError, KeyError, TypeError, ValueError, OSError) as err:
            raise ValueError(f"{path}: not detector weights for this architecture ({err})") from err
        return cls(model)

    @torch.no_grad()
    def detect(self, frame: RGBDFrame, *, score_threshold: float | None = None) -> list[Detection2D]:
        """Detections of ``frame`` with score at least ``score_threshold`` (default :data:`SCORE_THRESHOLD`),
        NMS'd within and across classes, sorted by descending score."""
        threshold = self.score_threshold if score_threshold is None else score_threshold
        out = self._raw(frame_tensor(frame.rgb, frame.depth_mm))
        scores = out["scores"]
        keep = _agnostic_nms(out["boxes"], scores, AGNOSTIC_NMS_IOU)
        keep = [int(k) for k in keep if float(scores[k]) >= threshold]
        dets: list[Detection2D] = []
        for k in keep:
            prior = {CATEGORY_BY_ID[c]: float(out["class_probs"][k, c - 1]) for c in CATEGORY_BY_ID}
            box = out["boxes"][k].tolist()
            dets.append(Detection2D(
                mask=(out["masks"][k, 0] > MASK_THRESHOLD).numpy(),
                category=CATEGORY_BY_ID[int(out["labels"][k])], score=float(scores[k]),
                category_prior=prior, box_px=(box[0], box[1], box[2], box[3]),
            ))
        dets.sort(key=lambda d: -d.score)
        return dets

    def _raw(self, image: Tensor) -> dict[str, Tensor]:
        """torchvision's detections of one image plus the foreground class distribution of each final box."""
        model = self.model
        size = (int(image.shape[-2]), int(image.shape[-1]))
        images, _ = model.transform([image])
        features = model.backbone(images.tensors)
        proposals, _ = model.rpn(images, features)
        result, _ = model.roi_heads(features, proposals, images.image_sizes)
        det = result[0]
        det["class_probs"] = _class_probs(model, features, images, det["boxes"])
        det = model.transform.postprocess([det], images.image_sizes, [size])[0]
        return det


def _class_probs(model: MaskRCNN, features: dict[str, Tensor], images: ImageList, boxes: Tensor) -> Tensor:
    """(N, 4) softmax over the foreground classes of the box head evaluated on ``boxes``."""
    if boxes.shape[0] == 0:
        return torch.zeros((0, len(CATEGORY_BY_ID)))
    heads: Any = model.roi_heads
    pooled = heads.box_roi_pool(features, [boxes], images.image_sizes)
    logits, _ = heads.box_predictor(heads.box_head(pooled))
    return torch.softmax(logits[:, 1:], dim=1)


def _agnostic_nms(boxes: Tensor, scores: Tensor, iou: float) -> list[int]:
    """Indices kept by greedy class-agnostic NMS, in descending score order."""
    order = torch.argsort(scores, descending=True).tolist()
    if not order:
        return []
    ious = box_iou(boxes, boxes)
    kept: list[int] = []
    for k in order:
        if all(float(ious[k, j]) <= iou for j in kept):
            kept.append(k)
    return kept


def read_metrics(path: Path | None = None) -> dict[str, Any]:
    """The metrics JSON stored next to detector weights (``None``: the shipped ones)."""
    weights = shipped_weights_path() if path is None else Path(path)
    data: dict[str, Any] = json.loads(weights.with_name(METRICS_FILE).read_text())
    return data
