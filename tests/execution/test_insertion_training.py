"""PPO training of the insertion policy: reproducible from its seed, resumable after a cap or a Ctrl-C to the same
weights, the curriculum advances, the outputs are written, and the shipped policy files load and act alone.

The runs here are tiny (a few hundred environment steps of 10-step episodes on one pair): they check the
machinery, not that the policy learns (the training run's metrics are the measurement)."""

from __future__ import annotations

import json
import shutil
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import torch  # noqa: E402
from stable_baselines3.common.save_util import load_from_zip_file  # noqa: E402

from pegboard.execution.insertion.env import PairShape, PegInsertEnv  # noqa: E402
from pegboard.execution.insertion.policy import (  # noqa: E402
    POLICY_CONFIG_FILE,
    POLICY_FILE,
    PUSH_DOWN_ACTION,
    InsertionPolicy,
    PushStraightDown,
)
from pegboard.execution.insertion.reward import RewardWeights  # noqa: E402
from pegboard.execution.insertion.spaces import OBS_DIM  # noqa: E402
from pegboard.execution.insertion.training import (  # noqa: E402
    CHECKPOINT_FILE,
    CURVE_FILE,
    METRICS_FILE,
    RECIPES,
    STATUS_FILE,
    Curriculum,
    CurriculumStage,
    CurriculumState,
    EvalGrid,
    PPOConfig,
    TrainResult,
    eval_seed,
    rollout_seed,
    train_insertion,
)
from pegboard.model import SizeClass  # noqa: E402

TINY_CURRICULUM = Curriculum(
    stages=(CurriculumStage("wide", (2.0,), (0.0, 0.5)),
            CurriculumStage("mid", (1.0,), (0.0, 1.0), step_budget=32, advance_success_rate=1.0),
            CurriculumStage("tight", (0.5,), (0.0, 2.0), tilt_deg=(0.0, 1.0))),
    shapes=(PairShape.CIRCLE,), sizes=(SizeClass.M,), advance_success_rate=0.0, window_episodes=3)
"""Three stages on one pair: "wide" advances on its success rule once 3 episodes finished (a bar of 0, since
nothing seats within 10 steps), "mid" (whose own bar is 100 %) on its 32-step budget."""
TINY_PPO = PPOConfig(n_steps=32, batch_size=32, n_epochs=2)
TINY_GRID = EvalGrid(shapes=(PairShape.CIRCLE,), clearances_mm=(1.0,), xy_error_mm=(0.0, 2.0), tilt_deg=(0.0,))
TINY = {"total_steps": 160, "n_envs": 1, "curriculum": TINY_CURRICULUM, "ppo": TINY_PPO, "episode_steps": 10,
        "checkpoint_every": 64, "eval_grid": TINY_GRID, "progress": False}
"""Five rollouts of 32 steps; checkpoints at steps 64 and 128."""


def _weights(directory: Path) -> dict[str, torch.Tensor]:
    _, params, _ = load_from_zip_file(directory / POLICY_FILE, device="cpu", load_data=False)
    return params["policy"]


def _same_weights(a: Path, b: Path) -> bool:
    wa, wb = _weights(a), _weights(b)
    return wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)


def _comparable(metrics: dict) -> dict:
    """The parts of metrics.json that must repeat exactly (not wall times or the session log)."""
    return {k: metrics[k] for k in ("steps_done", "episodes", "cut_episodes", "stages", "curve", "eval")}


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> TrainResult:
    """One uninterrupted tiny run (seed 0) that the other runs are compared with."""
    np.random.seed(1234)
    before = np.random.get_state()[1].copy()
    result = train_insertion(tmp_path_factory.mktemp("reference"), seed=0, **TINY)
    # Training seeds SB3's global RNGs; the caller gets its own back.
    np.testing.assert_array_equal(np.random.get_state()[1], before)
    return result


# ------------------------------------------------------------------------------------------------ unit
def test_curriculum_state_advances_on_success_or_budget() -> None:
    cur = Curriculum(stages=(CurriculumStage("a", (2.0,), (0.0, 1.0), step_budget=1000),
                             CurriculumStage("b", (1.0,), (0.0, 2.0), step_budget=50),
                             CurriculumStage("c", (0.5,), (0.0, 8.0), tilt_deg=(0.0, 2.0))),
                     advance_success_rate=0.75, window_episodes=4)
    st = CurriculumState.start(cur)
    for ok in (True, False, True, True):
        st.record_episode(cur, ok, 1.0)
    assert st.maybe_advance(cur, 100)  # 3 of the last 4: at the bar
    assert st.index == 1 and st.records[0].advanced_by == "success" and st.records[1].start_step == 100
    for ok in (True, True, True):
        st.record_episode(cur, ok, 1.0)
    assert not st.maybe_advance(cur, 120)  # a full window is needed, and the budget is not spent
    assert st.maybe_advance(cur, 150)
    assert st.records[1].advanced_by == "budget" and st.index == 2
    for _ in range(10):
        st.record_episode(cur, True, 1.0)
    assert not st.maybe_advance(cur, 10_000)  # the last stage runs to the end
    again = CurriculumState.from_json(st.to_json())
    assert again == st
    # Each stage's episodes come from its own ranges (the env's CaseDistribution), sharing shapes and friction.
    d0, d2 = cur.distribution(0), cur.distribution(2)
    assert d0.clearances_mm == (2.0,) and d0.xy_error_mm == (0.0, 1.0) and d0.tilt_deg == (0.0, 0.0)
    assert d2.clearances_mm == (0.5,) and d2.xy_error_mm == (0.0, 8.0) and d2.tilt_deg == (0.0, 2.0)
    assert d0.shapes == d2.shapes == tuple(PairShape) and d0.friction == cur.friction


def test_curriculum_and_config_are_validated() -> None:
    with pytest.raises(ValueError, match="unique"):
        Curriculum(stages=(CurriculumStage("a", (2.0,), (0.0, 1.0)), CurriculumStage("a", (1.0,), (0.0, 1.0))))
    with pytest.raises(ValueError, match="clearance"):
        Curriculum(stages=(CurriculumStage("a", (9.0,), (0.0, 1.0)),))
    with pytest.raises(ValueError, match="range"):
        Curriculum(stages=(CurriculumStage("a", (1.0,), (3.0, 1.0)),))
    with pytest.raises(ValueError, match="step_budget"):
        Curriculum(stages=(CurriculumStage("a", (1.0,), (0.0, 1.0), step_budget=0),))
    with pytest.raises(ValueError, match="activation"):
        PPOConfig(activation="gelu")


def test_a_recorded_curriculum_reads_back_and_one_written_before_the_grasp_offset_takes_its_default() -> None:
    for recipe in RECIPES.values():
        assert Curriculum.from_dict(json.loads(json.dumps(recipe.curriculum.as_dict()))) == recipe.curriculum
    old = json.loads(json.dumps(Curriculum().as_dict()))
    for stage in old["stages"]:
        del stage["grasp_offset_mm"]
    assert Curriculum.from_dict(old) == Curriculum()


def test_the_grasp_recipe_trains_on_offset_grasps_with_the_grasp_terms() -> None:
    grasp, shipped = RECIPES["grasp"], RECIPES["shipped"]
    assert shipped.curriculum == Curriculum() and shipped.weights == RewardWeights() and shipped.eval_grid == EvalGrid()
    last = grasp.curriculum.distribution(len(grasp.curriculum.stages) - 1)
    assert last.grasp_offset_mm[1] > 0 and grasp.weights.grasp_slip_per_mm > 0 and grasp.weights.grasp_pivot_per_deg > 0
    assert all(d == 0.0 for d in Curriculum().distribution(3).grasp_offset_mm)


def test_an_eval_grid_with_offsets_adds_cells_and_leaves_the_default_grid_alone() -> None:
    default = EvalGrid().cases()
    assert [c.seed for c in default] == [eval_seed(k, 0) for k in range(len(default))]
    assert all(c.grasp_offset_mm == 0.0 for c in default)
    grid = EvalGrid(shapes=(PairShape.CIRCLE,), clearances_mm=(1.0,), xy_error_mm=(0.0,), tilt_deg=(0.0,),
                    grasp_offset_mm=(0.0, 3.0))
    cases = grid.cases()
    assert [c.grasp_offset_mm for c in cases] == [0.0, 3.0] and cases[0].seed != cases[1].seed
    assert cases[1].distribution().grasp_offset_mm == (3.0, 3.0)


def test_seed_streams_are_fixed_and_disjoint() -> None:
    assert rollout_seed(0, 3) == rollout_seed(0, 3) != rollout_seed(1, 3)
    train = {rollout_seed(s, r) for s in range(5) for r in range(200)}
    held_out = {c.seed for c in EvalGrid(repeats=2).cases()}
    assert len(held_out) == len(EvalGrid(repeats=2).cases()) and not train & held_out
    assert eval_seed(0, 0) == EvalGrid().cases()[0].seed


def test_push_straight_down_baseline() -> None:
    actor = PushStraightDown()
    np.testing.assert_array_equal(actor.act(np.zeros(OBS_DIM, dtype=np.float32)), PUSH_DOWN_ACTION)
    with pytest.raises(ValueError, match="shape"):
        actor.act(np.zeros(3))


# ------------------------------------------------------------------------------------------------ runs
def test_a_run_writes_policy_metrics_and_curve(reference: TrainResult) -> None:
    out = reference.out_dir
    assert reference.finished and reference.stopped_by is None and reference.steps_done == 160
    for name in (POLICY_FILE, POLICY_CONFIG_FILE, METRICS_FILE, CURVE_FILE):
        assert (out / name).is_file(), name
    assert (out / CURVE_FILE).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    metrics = json.loads((out / METRICS_FILE).read_text())
    assert metrics["seed"] == 0 and metrics["steps_done"] == 160 and metrics["wall_s"]["train"] > 0
    assert metrics["policy_file_bytes"] == (out / POLICY_FILE).stat().st_size < 1_000_000
    ev = metrics["eval"]
    assert ev["cases"] == len(TINY_GRID.cases()) == 2
    for actor in ("ppo", "push_down"):
        s = ev[actor]
        assert s["episodes"] == 2 and 0.0 <= s["seated_pct"] <= 100.0
        assert s["mean_steps"] > 0 and s["max_peak_force_n"] >= s["mean_peak_force_n"] >= s["mean_force_n"] >= 0
    # Push straight down keeps pushing: on the 2 mm-off case it is held up by the rim at the capped push (~16 N).
    assert ev["push_down"]["max_peak_force_n"] > 10.0
    assert metrics["curve"] and all(0.0 <= p["success_rate"] <= 1.0 for p in metrics["curve"])
    assert metrics["episodes"] > 0


def test_curriculum_advances_during_a_run(reference: TrainResult) -> None:
    assert reference.metrics is not None
    stages = reference.metrics["stages"]
    assert [s["name"] for s in stages] == ["wide", "mid", "tight"]
    assert stages[0]["advanced_by"] == "success" and stages[1]["advanced_by"] == "budget"
    assert stages[2]["advanced_by"] is None and reference.stage == "tight"
    # Stages change at rollout boundaries (32 steps), "mid" after its 32-step budget.
    assert stages[1]["start_step"] % 32 == 0 and stages[2]["start_step"] - stages[1]["start_step"] == 32
    assert all(s["episodes"] > 0 for s in stages)


def test_same_seed_same_weights_other_seed_other_weights(reference: TrainResult, tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))  # where SB3's default logger would make a folder
    again = train_insertion(tmp_path / "again", seed=0, **TINY)
    assert list(scratch.iterdir()) == []
    assert _same_weights(reference.out_dir, again.out_dir)
    assert again.metrics is not None and reference.metrics is not None
    assert _comparable(again.metrics) == _comparable(reference.metrics)
    other = train_insertion(tmp_path / "other", seed=1, **{**TINY, "total_steps": 32})
    short = train_insertion(tmp_path / "short", seed=0, **{**TINY, "total_steps": 32})
    assert not _same_weights(other.out_dir, short.out_dir)


def test_a_capped_run_writes_no_policy_and_resumes_to_the_same_weights(reference: TrainResult,
                                                                         tmp_path: Path) -> None:
    out = tmp_path / "capped"
    stopped = train_insertion(out, seed=0, step_cap=96, **TINY)
    assert not stopped.finished and stopped.stopped_by == "step_cap" and stopped.steps_done == 96
    assert not (out / POLICY_FILE).exists() and not (out / METRICS_FILE).exists()
    status = json.loads((out / "run" / STATUS_FILE).read_text())
    assert status["steps_done"] == 96 and status["stopped_by"] == "step_cap" and not status["finished"]
    walled = train_insertion(out, seed=0, wall_cap_s=0.0, **TINY)  # stops at its first boundary, no work lost
    assert walled.stopped_by == "wall_cap" and walled.steps_done == 96
    done = train_insertion(out, seed=0, **TINY)
    assert done.finished and _same_weights(reference.out_dir, out)
    assert done.metrics is not None and reference.metrics is not None
    assert _comparable(done.metrics) == _comparable(reference.metrics)
    assert [s["ended_by"] for s in done.metrics["sessions"]] == ["step_cap", "wall_cap", "finished"]


def test_ctrl_c_saves_a_checkpoint_and_the_resumed_run_ends_identical(reference: TrainResult, tmp_path: Path,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    real_step = PegInsertEnv.step
    calls = {"n": 0}

    def interrupting_step(self: PegInsertEnv, action: np.ndarray):  # type: ignore[no-untyped-def]
        # The fake Ctrl-C: mid-rollout (rollouts start at steps 0, 32, 64, ...), once.
        calls["n"] += 1
        if calls["n"] == 75:
            raise KeyboardInterrupt
        return real_step(self, action)

    monkeypatch.setattr(PegInsertEnv, "step", interrupting_step)
    out = tmp_path / "interrupted"
    with pytest.raises(KeyboardInterrupt):
        train_insertion(out, seed=0, **TINY)
    status = json.loads((out / "run" / STATUS_FILE).read_text())
    assert status["stopped_by"] == "interrupted" and status["steps_done"] == 64  # the last rollout boundary
    assert (out / "run" / CHECKPOINT_FILE).is_file() and not (out / POLICY_FILE).exists()
    done = train_insertion(out, seed=0, **TINY)
    assert done.finished and _same_weights(reference.out_dir, out)
    assert done.metrics is not None and reference.metrics is not None
    assert _comparable(done.metrics) == _comparable(reference.metrics)


def test_a_checkpoint_of_other_settings_is_refused(reference: TrainResult, tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    shutil.copytree(reference.run_dir, run_dir)
    with pytest.raises(ValueError, match="episode_steps"):
        train_insertion(tmp_path / "out", seed=0, run_dir=run_dir, **{**TINY, "episode_steps": 12})
    with pytest.raises(ValueError, match="seed"):
        train_insertion(tmp_path / "out", seed=3, run_dir=run_dir, **TINY)
    with pytest.raises(ValueError, match="past total_steps"):
        train_insertion(tmp_path / "out", seed=0, run_dir=run_dir, **{**TINY, "total_steps": 64})


# ------------------------------------------------------------------------------------------------ the shipped policy
def test_the_policy_loads_from_its_two_files_alone_and_acts_in_bounds(reference: TrainResult,
                                                                      tmp_path: Path) -> None:
    shipped = tmp_path / "shipped"
    shipped.mkdir()
    for name in (POLICY_FILE, POLICY_CONFIG_FILE):
        shutil.copyfile(reference.out_dir / name, shipped / name)
    policy = InsertionPolicy.load(shipped)
    env = PegInsertEnv(distribution=TINY_CURRICULUM.distribution(0), max_steps=5)
    obs, _ = env.reset(seed=3)
    for _ in range(5):
        action = policy.act(obs)
        assert action.shape == (7,) and action.dtype == np.float32
        assert np.all(action >= -1.0) and np.all(action <= 1.0)
        np.testing.assert_array_equal(policy.act(obs), action)  # deterministic
        obs, _, term, trunc, _ = env.step(action)
        if term or trunc:
            break
    wild = np.random.default_rng(0).normal(scale=50.0, size=(16, OBS_DIM)).astype(np.float32)
    acts = policy.act_batch(wild)
    assert acts.shape == (16, 7) and np.all(np.abs(acts) <= 1.0)
    # Loading leaves the caller's torch RNG where it was.
    torch.manual_seed(5)
    expected = torch.rand(1)
    torch.manual_seed(5)
    InsertionPolicy.load(shipped)
    assert torch.equal(torch.rand(1), expected)
    config = json.loads((shipped / POLICY_CONFIG_FILE).read_text())
    assert config["env"]["samples_per_step"] == env.samples_per_step and config["training"]["seed"] == 0
    with pytest.raises(ValueError, match="shape"):
        policy.act(np.zeros(6, dtype=np.float32))
    with pytest.raises(ValueError, match="non-finite"):
        policy.act(np.full(OBS_DIM, np.nan, dtype=np.float32))


def test_a_mismatched_or_missing_policy_is_refused(reference: TrainResult, tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="train insertion"):
        InsertionPolicy.load(tmp_path / "nothing")
    broken = tmp_path / "broken"
    shutil.copytree(reference.out_dir, broken)
    config = json.loads((broken / POLICY_CONFIG_FILE).read_text())
    (broken / POLICY_CONFIG_FILE).write_text(json.dumps({**config, "policy_sha256": "0" * 64}))
    with pytest.raises(ValueError, match="not from the same run"):
        InsertionPolicy.load(broken)
    (broken / POLICY_CONFIG_FILE).write_text(json.dumps({**config, "net_arch_pi": [32, 32]}))
    with pytest.raises(ValueError, match="architecture"):
        InsertionPolicy.load(broken)


# ------------------------------------------------------------------------------------------------ two workers
@pytest.mark.slow
def test_two_subprocess_envs_are_reproducible_and_resume_identically(tmp_path: Path) -> None:
    two = {**TINY, "n_envs": 2, "ppo": replace(TINY_PPO, n_steps=16)}
    first = train_insertion(tmp_path / "first", seed=0, **two)
    second = train_insertion(tmp_path / "second", seed=0, **two)
    assert _same_weights(first.out_dir, second.out_dir)
    capped = train_insertion(tmp_path / "capped", seed=0, step_cap=64, **two)
    assert capped.stopped_by == "step_cap"
    resumed = train_insertion(tmp_path / "capped", seed=0, **two)
    assert resumed.finished and _same_weights(first.out_dir, resumed.out_dir)
    assert first.metrics is not None and resumed.metrics is not None
    assert _comparable(first.metrics) == _comparable(resumed.metrics)


def test_the_policy_starts_from_pushing_straight_down(reference: TrainResult, tmp_path: Path) -> None:
    # The mean action is initialised at the push-down prior; after a tiny run it is still near it, while SB3's
    # own initialisation (init_action_mean=None) starts near zero: no push at all.
    obs = np.zeros((8, OBS_DIM), dtype=np.float32)
    prior = InsertionPolicy.load(reference.out_dir).act_batch(obs)
    assert np.all(prior[:, 2] > 0.7) and np.all(np.abs(np.delete(prior, 2, axis=1)) < 0.3)
    plain = train_insertion(tmp_path / "plain", seed=0, **{**TINY, "total_steps": 32,
                                                              "ppo": replace(TINY_PPO, init_action_mean=None)})
    assert np.all(np.abs(InsertionPolicy.load(plain.out_dir).act_batch(obs)[:, 2]) < 0.3)
    with pytest.raises(ValueError, match="init_action_mean"):
        PPOConfig(init_action_mean=(0.0, 1.0))
