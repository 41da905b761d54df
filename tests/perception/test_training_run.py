"""``pegboard train perception`` in two processes: rendering split across two processes writes the same
samples as one, and the detector and the CLIP model trained side by side (the size calibration in the CLIP
model's worker) give the same weights and calibration as trained one after the other."""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np
import pytest
import torch

from pegboard.model import Suite
from pegboard.model.frame import RGBDFrame
from pegboard.perception.training.calibration import fit_size_calibration
from pegboard.perception.training.data import (
    RenderSample,
    label_render,
    read_sample,
    render_split,
    sample_paths,
    write_sample,
)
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
def test_two_render_processes_write_the_same_samples_as_one(tmp_path: Path, train_suite: Suite) -> None:
    scenes = train_suite.scenes[:3]
    written = {}
    for jobs in (1, 2):
        render_split(tmp_path / f"data{jobs}", "train", scenes, randomise=True, seed=5, progress=False, jobs=jobs)
        written[jobs] = sample_paths(tmp_path / f"data{jobs}", "train")
    assert [p.name for p in written[1]] == [p.name for p in written[2]] == [f"{s.id}.npz" for s in scenes]
    for one_path, two_path in zip(written[1], written[2], strict=True):
        one, two = read_sample(one_path), read_sample(two_path)
        assert np.array_equal(one.frame.rgb, two.frame.rgb) and np.array_equal(one.frame.depth_mm, two.frame.depth_mm)
        assert np.array_equal(one.instance_map, two.instance_map) and one.instances == two.instances
    # each scene's look is drawn from (seed, index), not from the process: two scenes never look the same
    assert not np.array_equal(read_sample(written[2][0]).frame.rgb, read_sample(written[2][1]).frame.rgb)


def test_rendering_refuses_other_job_counts(tmp_path: Path, train_suite: Suite) -> None:
    with pytest.raises(ValueError, match="jobs=3"):
        render_split(tmp_path, "train", train_suite.scenes[:2], randomise=False, seed=0, jobs=3)


@pytest.mark.slow
def test_two_jobs_train_the_same_weights_as_one(tmp_path: Path, data_root: Path, train_suite: Suite) -> None:
    detector_options = {"steps": 2, "batch_size": 1}
    semantic_options = {"steps": StageSteps(pretrain=2, frozen=1, full=1)}
    results = {}
    for jobs in (1, 2):
        out = tmp_path / f"out{jobs}"
        out.mkdir()
        calibration = partial(fit_size_calibration, [data_root / "train" / "a.npz"], [train_suite.scenes[0]],
                              out / "size_calibration.json")
        detector, semantic, wall = train_models(data_root, out, tmp_path / f"run{jobs}", seed=1, threads=1,
                                                jobs=jobs, progress=False, calibration=calibration,
                                                detector_options=detector_options,
                                                semantic_options=semantic_options)
        assert detector["steps_done"] == 2 and semantic["steps_done"] == {"pretrain": 2, "frozen": 1, "full": 1}
        assert set(wall) == {"calibration_s", "detector_s", "semantic_s", "models_s"}
        results[jobs] = out
    assert (results[1] / "size_calibration.json").read_bytes() == (results[2] / "size_calibration.json").read_bytes()
    for name in ("detector.pt", "semantic.pt", "semantic_pretrained.pt"):
        one, two = _tensors(results[1] / name), _tensors(results[2] / name)
        assert one.keys() == two.keys() and one
        assert all(torch.equal(one[k], two[k]) for k in one), name


def test_the_model_step_refuses_other_job_counts(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="jobs=3"):
        train_models(tmp_path, tmp_path, tmp_path, seed=0, threads=None, jobs=3)
