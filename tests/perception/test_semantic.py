"""The CLIP semantic-group model: shipped weights, classify on a real render, the category filter, the group
softmax, the checkpoint's cut vocabulary, the balanced sampler's mutual exclusion, and resumable training.

One module-scoped render of the first train-suite scene serves the classify tests (its renderer truth masks and
true categories stand in for the detector). The resume tests are marked slow: each writes several 100 MB training
states (about 40 s on the shared machine).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from pegboard.execution.render import ObservationRenderer, Render
from pegboard.model import Scene
from pegboard.model.observation import SEMANTIC_GROUPS, Category, groups_for
from pegboard.perception.learned.semantic import (
    INPUT_PX,
    PAD_RGB,
    STAGES,
    SemanticModel,
    all_prompts,
    build_model,
    build_tokenizer,
    crop_roi,
    label_keys,
    save_checkpoint,
    vocabulary,
)
from pegboard.perception.standin import category_of, true_labels
from pegboard.perception.training.data import MIN_LABELLED_PX, RenderSample, label_render, sample_paths, write_sample
from pegboard.perception.training.semantic import (
    STATE_FILE,
    CropSet,
    StageSteps,
    balanced_batch,
    evaluate_semantic,
    generic_captions,
    index_by_key,
    run_stages,
)
from pegboard.scenes import load_suite

SUM_TOL = 1e-5
EMBED_DIM = 128


@pytest.fixture(scope="module")
def scene() -> Scene:
    return load_suite("train").scenes[0]


@pytest.fixture(scope="module")
def render(scene: Scene) -> Render:
    with ObservationRenderer() as renderer:
        return renderer.render(scene, alone_counts=False)


@pytest.fixture(scope="module")
def items(scene: Scene, render: Render) -> list[tuple[np.ndarray, Category]]:
    """(true mask, true category) of every part the camera sees enough of."""
    by_id = {p.id: p for p in scene.parts}
    out = []
    for k, pid in enumerate(render.truth.part_ids):
        mask = render.truth.instance_map == k
        if mask.sum() >= MIN_LABELLED_PX:
            out.append((mask, category_of(by_id[pid])))
    return out


@pytest.fixture(scope="module")
def finetuned() -> SemanticModel:
    return SemanticModel.load()


@pytest.mark.parametrize("stage", STAGES)
def test_shipped_weights_load(stage: str) -> None:
    model = SemanticModel.load(stage=stage)
    assert model.stage == stage
    assert 1.0 <= model.logit_scale <= 100.0 + 1e-3


def test_stages_differ(finetuned: SemanticModel) -> None:
    pretrained = SemanticModel.load(stage="pretrained")
    a, b = finetuned.model.state_dict(), pretrained.model.state_dict()
    assert any(not torch.equal(a[k], b[k]) for k in a)


def test_classify_real_render_gives_every_filtered_group_summing_to_one(
        finetuned: SemanticModel, render: Render, items: list[tuple[np.ndarray, Category]]) -> None:
    cats = {c for _, c in items}
    assert {Category.PEG, Category.HOLE, Category.GRIPPER} <= cats, "the smallest train scene changed"
    out = finetuned.classify(render.frame, items)
    assert len(out) == len(items)
    for (_, category), sem in zip(items, out, strict=True):
        expected = [g.name for g in groups_for(category)]
        assert list(sem.groups) == expected
        assert list(sem.logits) == expected
        for name in expected:
            labels = SEMANTIC_GROUPS[name].labels
            assert tuple(sem.groups[name]) == labels
            assert tuple(sem.logits[name]) == labels
            assert abs(sum(sem.groups[name].values()) - 1.0) <= SUM_TOL
            assert all(0.0 <= p <= 1.0 for p in sem.groups[name].values())
            # the softmax of the returned logits is the returned distribution
            z = np.asarray(list(sem.logits[name].values()))
            p = np.exp(z - z.max()) / np.exp(z - z.max()).sum()
            assert np.allclose(p, list(sem.groups[name].values()), atol=1e-6)
        assert len(sem.embedding) == EMBED_DIM
        assert math.isclose(float(np.linalg.norm(sem.embedding)), 1.0, rel_tol=1e-4)


def test_category_filter(finetuned: SemanticModel, render: Render,
                         items: list[tuple[np.ndarray, Category]]) -> None:
    gripper = next(m for m, c in items if c is Category.GRIPPER)
    peg = next(m for m, c in items if c is Category.PEG)
    g_sem, p_sem, p_as_hole = finetuned.classify(
        render.frame, [(gripper, Category.GRIPPER), (peg, Category.PEG), (peg, Category.HOLE)])
    assert set(g_sem.groups) == {"gripper_identity", "occupancy"}
    hole_only = {g.name for g in groups_for(Category.HOLE)} - {g.name for g in groups_for(Category.PEG)}
    assert not hole_only & set(p_sem.groups)
    assert not {"circle hole", "hexagon hole", "square hole"} & {k for d in p_sem.groups.values() for k in d}
    # the same pixels under another detector category get that category's groups (identity from the detector)
    assert set(p_as_hole.groups) == {g.name for g in groups_for(Category.HOLE)}
    assert p_sem.embedding == p_as_hole.embedding


def test_classify_nothing(finetuned: SemanticModel, render: Render) -> None:
    assert finetuned.classify(render.frame, []) == []


def test_crop_pads_outside_the_frame(render: Render) -> None:
    mask = np.zeros(render.frame.rgb.shape[:2], dtype=bool)
    mask[0:10, 0:10] = True  # a corner: most of the square window is outside the frame
    crop = crop_roi(render.frame.rgb, mask)
    assert crop.shape == (INPUT_PX, INPUT_PX, 3) and crop.dtype == np.uint8
    assert (crop[0, 0] == np.asarray(PAD_RGB)).all()
    with pytest.raises(ValueError, match="empty"):
        crop_roi(render.frame.rgb, np.zeros_like(mask))


def test_checkpoint_keeps_every_prompt_exact(tmp_path: Path) -> None:
    """The stored vocabulary is cut to the prompts' tokens; their text embeddings must be unchanged by it."""
    torch.manual_seed(1)
    model = build_model().eval()
    tok = build_tokenizer()
    path = tmp_path / "m.pt"
    save_checkpoint(model, path, stage="pretrained", texts=generic_captions(), meta={})
    loaded = SemanticModel.load(path)
    with torch.no_grad():
        before = torch.nn.functional.normalize(model.encode_text(tok(all_prompts() + generic_captions())), dim=-1)
    after = loaded.encode_texts(all_prompts() + generic_captions())
    assert torch.allclose(before, after, atol=1e-6)
    with pytest.raises(ValueError, match="vocabulary"):
        loaded.encode_texts(["a zebra"])
    assert vocabulary(tok, all_prompts()).numel() < 200


def _synthetic_crops(n: int, seed: int) -> CropSet:
    """Instances with plausible label mixes (rare states rare) and random pixels."""
    rng = np.random.default_rng(seed)
    cats, labels = [], []
    for _ in range(n):
        cat = list(Category)[int(rng.integers(4))]
        lab: dict[str, str] = {}
        for g in groups_for(cat):
            rare = g.labels[0] if g.name in ("graspable", "occupancy") else g.labels[-1]
            if g.kind == "identity":
                lab[g.name] = g.labels[int(rng.integers(len(g.labels)))]
            else:
                lab[g.name] = rare if rng.random() < 0.08 else next(x for x in g.labels if x != rare)
        cats.append(cat)
        labels.append(lab)
    crops = rng.integers(0, 256, size=(n, 3, INPUT_PX, INPUT_PX, 3), dtype=np.uint8)
    return CropSet(crops, cats, labels, np.arange(n) // 8)


def test_balanced_sampler_keeps_positives_and_negatives_mutually_exclusive() -> None:
    data = _synthetic_crops(400, seed=3)
    by_key = index_by_key(data)
    rng = np.random.default_rng(0)
    counts: dict[tuple[Category, str, str], int] = {}
    for _ in range(300):
        batch = balanced_batch(data, by_key, rng)
        assert len(batch) >= 4
        insts = [i for i, _ in batch]
        keys = [k for _, k in batch]
        assert len(set(insts)) == len(insts) and len(set(keys)) == len(keys)
        for i, key in batch:
            assert key in data.keys_of(i)  # each pair is a true positive
        for a, (i, _) in enumerate(batch):
            for b, (_, key) in enumerate(batch):
                if a != b:
                    assert key not in data.keys_of(i), "another pair's prompt is true of this crop"
        for key in keys:
            counts[key] = counts.get(key, 0) + 1
    # balanced exposure: a rare state (about 8 % of its category) is drawn about as often as the common one
    for cat, group, rare, common in ((Category.HOLE, "rotation", "misaligned", "aligned"),
                                     (Category.GRIPPER, "occupancy", "occupied", "empty")):
        assert counts[(cat, group, rare)] >= 0.5 * counts[(cat, group, common)]


def _resume_matches(tmp_path: Path, steps: StageSteps, stop_after: int) -> None:
    data = _synthetic_crops(40, seed=5)
    straight, _ = run_stages(data, tmp_path / "a", seed=0, steps=steps, budget_s=1e9, progress=False)
    with pytest.raises(KeyboardInterrupt):
        run_stages(data, tmp_path / "b", seed=0, steps=steps, budget_s=1e9, progress=False, stop_after=stop_after)
    assert (tmp_path / "b" / STATE_FILE).is_file()
    resumed, run = run_stages(data, tmp_path / "b", seed=0, steps=steps, budget_s=1e9, progress=False)
    assert run.steps_done == {"pretrain": steps.pretrain, "frozen": steps.frozen, "full": steps.full}
    a, b = straight.state_dict(), resumed.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    # and training changed the weights (the comparison would pass vacuously otherwise)
    torch.manual_seed(0)
    init = build_model().state_dict()
    assert any(not torch.equal(init[k], a[k]) for k in a if k.startswith("visual."))


@pytest.mark.slow
def test_training_resumes_to_the_same_weights(tmp_path: Path) -> None:
    """Two fine-tuning steps, interrupted after the first: the optimizer state and the step's batch resume."""
    _resume_matches(tmp_path, StageSteps(pretrain=0, frozen=0, full=2), stop_after=1)


@pytest.mark.slow
def test_training_resumes_across_stages(tmp_path: Path) -> None:
    """All three stages, interrupted inside the frozen one."""
    _resume_matches(tmp_path, StageSteps(pretrain=2, frozen=2, full=2), stop_after=3)


def test_evaluate_on_a_written_sample(tmp_path: Path, finetuned: SemanticModel, scene: Scene,
                                      render: Render) -> None:
    labels = label_render(scene, render.truth.instance_map, render.truth.part_ids)
    write_sample(tmp_path / "val" / "s.npz", RenderSample(scene.id, render.frame, render.truth.instance_map, labels))
    result = evaluate_semantic(finetuned, sample_paths(tmp_path, "val"))
    assert result["instances"] == len(labels)
    for name, g in result["groups"].items():
        assert int(np.sum(g["confusion"])) == g["n"] == sum(name in i.labels for i in labels)
        assert 0.0 <= g["accuracy"] <= 1.0
    assert result["groups"]["gripper_identity"]["accuracy"] == 1.0
    part = next(p for p in scene.parts if p.id == labels[0].part_id)
    assert labels[0].labels == true_labels(scene, part)


def test_every_label_has_prompts() -> None:
    keys = label_keys()
    assert {(c, g.name) for c in Category for g in groups_for(c)} == {(c, g) for c, g, _ in keys}
    assert vocabulary(build_tokenizer(), all_prompts()).numel() > 0  # every prompt fits the context


@pytest.mark.slow
def test_a_run_stopped_by_its_budget_resumes_with_a_larger_one(tmp_path: Path) -> None:
    """A budget that is hit keeps the stage open: the next run continues it to the same weights."""
    data = _synthetic_crops(40, seed=5)
    steps = StageSteps(pretrain=0, frozen=0, full=2)
    straight, _ = run_stages(data, tmp_path / "a", seed=0, steps=steps, budget_s=1e9, progress=False)
    _, capped = run_stages(data, tmp_path / "b", seed=0, steps=steps, budget_s=0.0, progress=False)
    assert capped.budget_hit == "full" and capped.stage == "full"
    resumed, run = run_stages(data, tmp_path / "b", seed=0, steps=steps, budget_s=1e9, progress=False)
    assert run.stage == "done" and run.steps_done["full"] == 2
    a, b = straight.state_dict(), resumed.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
