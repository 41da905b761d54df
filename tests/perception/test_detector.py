"""The learned ``maskrcnn`` detector: shipped weights on a real render, resumable deterministic training, and the
mask-AP evaluation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from pegboard.model import Category, Suite
from pegboard.model.frame import RGBDFrame
from pegboard.perception.learned.detector import (
    METRICS_FILE,
    Detection2D,
    MaskRCNNDetector,
    count_parameters,
    shipped_weights_path,
)
from pegboard.perception.training.data import RenderSample, label_render, read_sample, write_sample
from pegboard.perception.training.detector import evaluate_detector, mask_ap, train_detector


@pytest.fixture(scope="module")
def rendered(train_suite: Suite) -> RenderSample:
    """A real render of the first (single-pair) train-suite scene, with its labels."""
    from pegboard.execution.render import ObservationRenderer

    scene = train_suite.scenes[0]
    with ObservationRenderer() as renderer:
        render = renderer.render(scene, alone_counts=False)
    labels = label_render(scene, render.truth.instance_map, render.truth.part_ids)
    return RenderSample(scene.id, render.frame, render.truth.instance_map, labels)


@pytest.fixture(scope="module")
def shipped() -> MaskRCNNDetector:
    return MaskRCNNDetector.load()


def test_shipped_weights_are_small_and_have_metrics() -> None:
    path = shipped_weights_path()
    assert path.stat().st_size <= 25 * 1024 * 1024
    metrics = json.loads(path.with_name(METRICS_FILE).read_text())
    assert metrics["file_bytes"] == path.stat().st_size
    assert metrics["params"] == count_parameters(MaskRCNNDetector.load().model)
    assert 0.0 <= metrics["val"]["ap"] <= metrics["val"]["ap50"] <= 1.0


def test_detect_on_a_real_render(shipped: MaskRCNNDetector, rendered: RenderSample) -> None:
    frame = rendered.frame
    dets = shipped.detect(frame)
    assert dets, "the shipped detector finds nothing in a one-pair scene"
    scores = [d.score for d in dets]
    assert scores == sorted(scores, reverse=True)
    for det in dets:
        assert isinstance(det, Detection2D)
        assert det.mask.shape == frame.rgb.shape[:2] and det.mask.dtype == np.bool_
        assert isinstance(det.category, Category)
        assert det.score >= shipped.score_threshold
        assert set(det.category_prior) == set(Category)
        assert sum(det.category_prior.values()) == pytest.approx(1.0, abs=1e-5)
        x0, y0, x1, y1 = det.box_px
        assert 0 <= x0 < x1 <= frame.camera.width and 0 <= y0 < y1 <= frame.camera.height
    # The arm is parked in every scene: its gripper must be found.
    assert Category.GRIPPER in {d.category for d in dets}
    # Every labelled part of this small scene is covered by a detection of its category.
    for inst in rendered.instances:
        truth = rendered.mask(inst.index)
        best = max((float((d.mask & truth).sum() / (d.mask | truth).sum()) for d in dets
                    if d.category == inst.category), default=0.0)
        assert best > 0.5, f"{inst.part_id} ({inst.category.value}) not detected: best mask IoU {best:.2f}"


def test_detect_on_an_empty_frame_gives_nothing_or_valid_detections(shipped: MaskRCNNDetector,
                                                                    rendered: RenderSample) -> None:
    cam = rendered.frame.camera
    blank = RGBDFrame(rgb=np.full((cam.height, cam.width, 3), 128, np.uint8),
                      depth_mm=np.zeros((cam.height, cam.width), np.uint16), camera=cam)
    for det in shipped.detect(blank):
        assert det.mask.shape == (cam.height, cam.width)


def test_load_names_a_missing_or_wrong_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        MaskRCNNDetector.load(tmp_path / "nope.pt")
    bad = tmp_path / "bad.pt"
    torch.save({"model": {"weight": torch.zeros(1)}}, bad)
    with pytest.raises(ValueError, match="bad.pt"):
        MaskRCNNDetector.load(bad)


class _Fixed:
    """Returns the same detections for every frame (an oracle stand-in for one known frame)."""

    def __init__(self, truth: list[tuple[np.ndarray, Category]]) -> None:
        self.truth = truth

    def detect(self, frame: RGBDFrame, *, score_threshold: float | None = None) -> list[Detection2D]:
        out = []
        for k, (mask, cat) in enumerate(self.truth):
            rows, cols = np.nonzero(mask)
            out.append(Detection2D(mask=mask, category=cat, score=1.0 - 0.01 * k, category_prior={cat: 1.0},
                                   box_px=(float(cols.min()), float(rows.min()), float(cols.max() + 1),
                                           float(rows.max() + 1))))
        return out


def _toy_truth() -> list[list[tuple[np.ndarray, Category]]]:
    images = []
    for shift in (0, 7):
        peg = np.zeros((48, 64), bool)
        peg[10 + shift:20 + shift, 5:15] = True
        hole = np.zeros((48, 64), bool)
        hole[25:45, 30 + shift:55] = True
        images.append([(peg, Category.PEG), (hole, Category.HOLE)])
    return images


def test_mask_ap_of_perfect_predictions_is_one() -> None:
    truth = _toy_truth()
    preds = [[Detection2D(m, c, 0.9, {c: 1.0}, (0.0, 0.0, 1.0, 1.0)) for m, c in img] for img in truth]
    ap = mask_ap(truth, preds)
    assert ap["ap50"] == pytest.approx(1.0) and ap["ap"] == pytest.approx(1.0)
    assert ap["ap50_per_category"]["peg"] == pytest.approx(1.0)
    assert ap["ap50_per_category"]["gear"] is None  # no gear in the ground truth


def test_mask_ap_drops_with_wrong_category_and_misses() -> None:
    truth = _toy_truth()
    # First image: the peg called a gear; second: the hole missed.
    preds = [[Detection2D(truth[0][0][0], Category.GEAR, 0.9, {}, (0, 0, 1, 1)),
              Detection2D(truth[0][1][0], Category.HOLE, 0.8, {}, (0, 0, 1, 1))],
             [Detection2D(truth[1][0][0], Category.PEG, 0.9, {}, (0, 0, 1, 1))]]
    ap = mask_ap(truth, preds)
    assert ap["ap50_per_category"]["peg"] < 0.6
    assert ap["ap50_per_category"]["hole"] < 0.6
    assert ap["ap50"] < 0.6


def test_evaluate_detector_with_perfect_detections(tmp_path: Path, rendered: RenderSample) -> None:
    path = tmp_path / "val" / "s.npz"
    write_sample(path, rendered)
    sample = read_sample(path)
    truth = [(sample.mask(i.index), i.category) for i in sample.instances]
    out = evaluate_detector(_Fixed(truth), [path])
    assert out["ap50"] == pytest.approx(1.0) and out["instances"] == len(truth) == out["detections"]
    # Dropping one detection costs recall of its category.
    missed = evaluate_detector(_Fixed(truth[1:]), [path])
    assert missed["ap50_per_category"][truth[0][1].value] < 1.0


def test_training_resumes_to_the_same_weights(tmp_path: Path, rendered: RenderSample) -> None:
    root = tmp_path / "data"
    for split in ("train", "val"):
        write_sample(root / split / "a.npz", rendered)
        flipped = RenderSample("b", RGBDFrame(rgb=np.ascontiguousarray(rendered.frame.rgb[:, ::-1]),
                                              depth_mm=np.ascontiguousarray(rendered.frame.depth_mm[:, ::-1]),
                                              camera=rendered.frame.camera),
                               np.ascontiguousarray(rendered.instance_map[:, ::-1]), ())
        write_sample(root / split / "b.npz", flipped)
    kwargs = {"seed": 3, "budget_s": 600.0, "progress": False, "threads": 1, "steps": 2, "batch_size": 1}
    straight = train_detector(root, tmp_path / "a" / "detector.pt", run_dir=tmp_path / "run_a", **kwargs)
    assert straight["steps_done"] == 2 and (tmp_path / "a" / METRICS_FILE).is_file()
    assert train_detector(root, tmp_path / "b" / "detector.pt", run_dir=tmp_path / "run_b",
                          max_steps_this_run=1, **kwargs) == {}
    assert not (tmp_path / "b" / "detector.pt").exists()
    resumed = train_detector(root, tmp_path / "b" / "detector.pt", run_dir=tmp_path / "run_b", **kwargs)
    assert resumed["steps_done"] == 2
    a = torch.load(tmp_path / "a" / "detector.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "b" / "detector.pt", weights_only=True)["model"]
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    # A different seed trains to different weights (the comparison above is not vacuous).
    other = train_detector(root, tmp_path / "c" / "detector.pt", run_dir=tmp_path / "run_c",
                           **{**kwargs, "seed": 4})
    c = torch.load(tmp_path / "c" / "detector.pt", weights_only=True)["model"]
    assert other["steps_done"] == 2
    assert not all(torch.equal(a[k], c[k]) for k in a)
