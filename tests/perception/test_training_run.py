"""``pegboard train perception``'s model step: the detector and the CLIP model trained side by side in two
processes give the same weights as trained one after the other."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from pegboard.model import Suite
from pegboard.model.frame import RGBDFrame
from pegboard.perception.training.data import RenderSample, label_render, write_sample
from pegboard.perception.training.run import train_models
from pegboard.perception.training.semantic import StageSteps


def _tensors(path: Path) -> dict[str, torch.Tensor]:
    """Every weight tensor of a detector or a CLIP checkpoint (the CLIP token table is stored cut)."""
    blob = torch.load(path, weights_only=True)
    if "model" in blob:
        return dict(blob["model"])
    return {**blob["state_dict"], "token_rows": blob["token_rows"]}


@pytest.fixture(scope="module")
def data_root(tmp_path_factory: pytest.TempPathFactory, train_suite: Suite) -> Path:
    """Two real renders (a train-suite scene and its mirror image) in both the train and the val split."""
    from pegboard.execution.render import ObservationRenderer

    scene = train_suite.scenes[0]
    with ObservationRenderer() as renderer:
        render = renderer.render(scene, alone_counts=False)
    labels = label_render(scene, render.truth.instance_map, render.truth.part_ids)
    sample = RenderSample(scene.id, render.frame, render.truth.instance_map, labels)
    mirrored = RenderSample("mirrored", RGBDFrame(rgb=np.ascontiguousarray(render.frame.rgb[:, ::-1]),
                                                  depth_mm=np.ascontiguousarray(render.frame.depth_mm[:, ::-1]),
                                                  camera=render.frame.camera),
                            np.ascontiguousarray(render.truth.instance_map[:, ::-1]), labels)
    root = tmp_path_factory.mktemp("perception_data")
    for split in ("train", "val"):
        write_sample(root / split / "a.npz", sample)
        write_sample(root / split / "b.npz", mirrored)
    return root


@pytest.mark.slow
def test_two_jobs_train_the_same_weights_as_one(tmp_path: Path, data_root: Path) -> None:
    options = {"detector_options": {"steps": 2, "batch_size": 1},
               "semantic_options": {"steps": StageSteps(pretrain=2, frozen=1, full=1)}}
    results = {}
    for jobs in (1, 2):
        out = tmp_path / f"out{jobs}"
        out.mkdir()
        detector, semantic, wall = train_models(data_root, out, tmp_path / f"run{jobs}", seed=1, threads=1,
                                                jobs=jobs, progress=False, **options)
        assert detector["steps_done"] == 2 and semantic["steps_done"] == {"pretrain": 2, "frozen": 1, "full": 1}
        assert set(wall) == {"detector_s", "semantic_s", "models_s"}
        results[jobs] = out
    for name in ("detector.pt", "semantic.pt", "semantic_pretrained.pt"):
        one, two = _tensors(results[1] / name), _tensors(results[2] / name)
        assert one.keys() == two.keys() and one
        assert all(torch.equal(one[k], two[k]) for k in one), name


def test_the_model_step_refuses_other_job_counts(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="jobs=3"):
        train_models(tmp_path, tmp_path, tmp_path, seed=0, threads=None, jobs=3)
