"""Baseline C4 (GRHP-style GNN): the fused graph of a small scene, candidate grounding, decoding with the shipped
weights to a plan the dry run accepts, deterministic training, and clear errors on a bad checkpoint."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import pytest
import torch

from pegboard.baselines.grhp import (
    CONFIG_FILE,
    FEATURES,
    PLANNER_NAME,
    RELATIONS,
    WEIGHTS_FILE,
    GrhpModelError,
    Mask,
    build_graph,
    candidate_steps,
    candidates,
    grhp_planner,
    load_checkpoint,
    perceived_classes,
    plan_grhp,
    prepare,
    save_checkpoint,
    shipped_model_dir,
)
from pegboard.baselines.grhp_training import TrainConfig, collect, fit, merged_scenes
from pegboard.evaluation.association import associate, translate_global_plan
from pegboard.model import ActionName, Scene
from pegboard.perception import NoisyTruthPerception
from pegboard.perception.oracle import oracle_observation
from pegboard.planning.decompose.pairs import select_pairs
from pegboard.scenes import load_suite
from pegboard.world import check_global_plan, perceived_state
from pegboard.world.actions import step_for


@pytest.fixture(scope="module")
def train() -> dict[str, Scene]:
    """Train-split scenes by id (never a frozen reporting suite)."""
    return {s.id: s for s in load_suite("train").scenes}


def _relation_counts(scene: Scene) -> tuple[int, dict[str, int]]:
    obs = oracle_observation(scene)
    static = prepare(obs, select_pairs(obs, scene.task.instruction))
    graph = build_graph(static, perceived_state(obs))
    forward = {name: int((graph.etype == k).sum()) for k, name in enumerate(RELATIONS)}
    reverse = {name: int((graph.etype == k + len(RELATIONS)).sum()) for k, name in enumerate(RELATIONS)}
    assert forward == reverse  # every relation has its reverse edge
    return graph.n_nodes, forward


def test_graph_of_a_stacked_gear_on_gear_scene(train: dict[str, Scene]) -> None:
    # train_var11: hub gear_1 mounted on shaft_1, spur gear_2 to go onto gear_1, peg_1 resting on gear_2.
    nodes, edges = _relation_counts(train["train_var11"])
    assert nodes == 5 + 1 + 1  # four parts and the gripper, one selected pair, the task node
    assert edges == {"on": 1, "inserted": 1, "fits": 2, "held": 0, "pair_male": 1, "pair_female": 1,
                     "task_pair": 1}


def test_graph_of_a_holding_scene_has_the_held_edge(train: dict[str, Scene]) -> None:
    # train_var02: the gripper holds peg_2 (a hexagon distractor that fits nothing).
    nodes, edges = _relation_counts(train["train_var02"])
    assert nodes == 4 + 1 + 1
    assert edges == {"on": 0, "inserted": 0, "fits": 1, "held": 1, "pair_male": 1, "pair_female": 1,
                     "task_pair": 1}


def test_candidates_and_graph_follow_the_applied_steps(train: dict[str, Scene]) -> None:
    scene = train["train_var11"]
    obs = oracle_observation(scene)
    static = prepare(obs, select_pairs(obs, scene.task.instruction))
    steps = candidate_steps(static)
    # localize 4 placed parts, pick 3 movable, insert 7 (male, other female), release 3, remove 9, align 0 (no hole)
    assert len(steps) == 26
    state = perceived_state(obs)
    cands = candidates(static, state, steps)
    applicable = {s.describe() for s, ok in zip(cands.steps, cands.applicable.tolist(), strict=True) if ok}
    assert applicable == {"localize(shaft_1)", "localize(gear_1)", "localize(gear_2)", "localize(peg_1)",
                          "remove(gear_2, blocker=peg_1)"}
    # Apply localize(peg_1), pick(peg_1) through the table: the on edge goes, the held edge comes.
    for step in (step_for(ActionName.LOCALIZE, "peg_1", "s"), step_for(ActionName.PICK, "peg_1", "s")):
        cands = candidates(static, state, steps)
        k = cands.index(step)
        assert k is not None and bool(cands.applicable[k])
        state = cands.grounded[k].apply(state)
    graph = build_graph(static, state)
    on, held = RELATIONS.index("on"), RELATIONS.index("held")
    assert int((graph.etype == on).sum()) == 0 and int((graph.etype == held).sum()) == 1
    peg = graph.instance_ids.index("peg_1")
    assert graph.x[peg, FEATURES.index("token:holding")] == 1.0
    assert graph.x[peg, FEATURES.index("rests_on")] == 0.0


def test_perceived_twins_share_a_goal_class(train: dict[str, Scene]) -> None:
    classes = perceived_classes(oracle_observation(train["train_var03"]))
    # square L peg_1 and square S peg_2 differ in size: not twins; a hole is never a peg's twin
    assert classes["peg_1"] != classes["peg_2"]
    assert len(set(classes.values())) == len(classes)
    merged = merged_scenes([train["train_base01"], train["train_base01"]], 1, (2,), seed=0)[0]
    twins = perceived_classes(oracle_observation(merged))
    assert twins["m0_peg_1"] == twins["m1_peg_1"] and twins["m0_hole_1"] == twins["m1_hole_1"]


# Perception seed 1 for train_var03: under seed 0 the stand-in misses that peg00 rests on the hole (the hole is
# seen covered with nothing on it), so no plan is executable on what perception believes.
@pytest.mark.parametrize(("scene_id", "seed"), [("train_base01", 0), ("train_var03", 1)])
def test_shipped_weights_decode_a_plan_the_checker_accepts(train: dict[str, Scene], scene_id: str, seed: int) -> None:
    scene = train[scene_id]
    obs = NoisyTruthPerception(profile="finetuned", seed=seed).observe(scene)
    result = plan_grhp(obs, scene.task.instruction)
    assert result.success and result.plan is not None, result.failure
    assert result.plan.planner == PLANNER_NAME and result.mask is Mask.PRECONDITIONS
    report = check_global_plan(scene, translate_global_plan(result.plan, associate(obs, scene)))
    assert report.executable, (report.unmet, [s.step.describe() for s in result.plan.steps])
    (pair,) = select_pairs(obs, scene.task.instruction)
    assert [s.gid for s in result.plan.steps] == [f"{pair.id}::{n}" for n in range(1, len(result.plan.steps) + 1)]
    if scene_id == "train_var03":  # a blocker rests on the hole: it must be removed first
        assert any(s.step.action is ActionName.REMOVE for s in result.plan.steps)


def test_bench_baseline_shape(train: dict[str, Scene]) -> None:
    scene = train["train_base01"]
    obs = NoisyTruthPerception(profile="finetuned", seed=0).observe(scene)
    for mask in Mask:
        plan, info = grhp_planner(mask)(obs, scene.task.instruction)
        assert info["mask"] == mask.value and info["steps"] >= 4
        assert plan is None or plan.scene_id == scene.id


def test_training_is_deterministic(train: dict[str, Scene]) -> None:
    scenes = [train["train_base01"], train["train_var03"], train["train_var11"]]
    examples, dropped = collect(scenes, (0,))
    assert not dropped and len(examples) >= 3 * 4
    cfg = TrainConfig(seed=3, epochs=2, batch_size=4)
    first, history = fit(examples, cfg)
    second, again = fit(examples, cfg)
    assert history == again
    for (name, a), (_, b) in zip(first.state_dict().items(), second.state_dict().items(), strict=True):
        assert torch.equal(a, b), name
    other, _ = fit(examples, TrainConfig(seed=4, epochs=2, batch_size=4))
    assert not torch.equal(first.embed.weight, other.embed.weight)


def test_checkpoint_round_trip_is_byte_stable(tmp_path: Path, train: dict[str, Scene]) -> None:
    examples, _ = collect([train["train_base01"]], (0,))
    net, _ = fit(examples, TrainConfig(seed=0, epochs=1))
    a = save_checkpoint(tmp_path / "a", net, {"note": "test"})
    b = save_checkpoint(tmp_path / "b", net, {"note": "test"})
    assert a == b == hashlib.sha256((tmp_path / "a" / WEIGHTS_FILE).read_bytes()).hexdigest()
    assert (tmp_path / "a" / CONFIG_FILE).read_bytes() == (tmp_path / "b" / CONFIG_FILE).read_bytes()
    loaded = load_checkpoint(tmp_path / "a")
    assert torch.equal(loaded.embed.weight, net.embed.weight)


def _copy_shipped(tmp_path: Path) -> Path:
    target = tmp_path / "grhp"
    shutil.copytree(shipped_model_dir(), target)
    return target


def _rewrite_config(directory: Path, **updates: object) -> None:
    path = directory / CONFIG_FILE
    meta = json.loads(path.read_text())
    meta.update(updates)
    path.write_text(json.dumps(meta))


def test_bad_checkpoints_give_clear_errors(tmp_path: Path) -> None:
    directory = _copy_shipped(tmp_path)
    weights = directory / WEIGHTS_FILE
    good = weights.read_bytes()
    weights.write_bytes(good[: len(good) // 2])
    with pytest.raises(GrhpModelError, match="sha256"):
        load_checkpoint(directory)
    garbage = b"not a tensor file at all"
    weights.write_bytes(garbage)
    _rewrite_config(directory, weights_sha256=hashlib.sha256(garbage).hexdigest())
    with pytest.raises(GrhpModelError, match="not a safetensors file"):
        load_checkpoint(directory)
    weights.write_bytes(good)
    meta = json.loads((directory / CONFIG_FILE).read_text())
    _rewrite_config(directory, weights_sha256=hashlib.sha256(good).hexdigest(), net={**meta["net"], "hidden": 8})
    with pytest.raises(GrhpModelError, match="do not fit the configured network"):
        load_checkpoint(directory)
    _rewrite_config(directory, format_version=99)
    with pytest.raises(GrhpModelError, match="format_version=99"):
        load_checkpoint(directory)
    weights.unlink()
    _rewrite_config(directory, format_version=meta["format_version"], net=meta["net"])
    with pytest.raises(GrhpModelError, match="no such file"):
        load_checkpoint(directory)
    with pytest.raises(GrhpModelError, match="no such file"):
        load_checkpoint(tmp_path / "missing")


@pytest.mark.slow
def test_train_grhp_reproduces_the_shipped_checkpoint(tmp_path: Path) -> None:
    from pegboard.baselines.grhp_training import train_grhp

    metrics = train_grhp(tmp_path, seed=0)
    for name in (WEIGHTS_FILE, CONFIG_FILE, "metrics.json"):
        assert (tmp_path / name).read_bytes() == (shipped_model_dir() / name).read_bytes(), name
    assert metrics["weights_sha256"] == json.loads((shipped_model_dir() / CONFIG_FILE).read_text())["weights_sha256"]
