"""The shipped insertion policy: it loads from the package, and it is the run `pegboard train insertion` makes."""

from __future__ import annotations

import json
from dataclasses import asdict

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from pegboard.execution.insertion.policy import (  # noqa: E402
    POLICY_CONFIG_FILE,
    InsertionPolicy,
    shipped_policy_dir,
)
from pegboard.execution.insertion.reward import RewardWeights  # noqa: E402
from pegboard.execution.insertion.spaces import OBS_DIM  # noqa: E402
from pegboard.execution.insertion.training import (  # noqa: E402
    CURVE_FILE,
    DEFAULT_TOTAL_STEPS,
    METRICS_FILE,
    Curriculum,
    PPOConfig,
)


def test_the_shipped_policy_loads_and_acts() -> None:
    policy = InsertionPolicy.load()
    acts = policy.act_batch(np.zeros((4, OBS_DIM), dtype=np.float32))
    assert acts.shape == (4, 7) and np.all(np.abs(acts) <= 1.0)


def test_the_shipped_policy_is_the_default_training_run_with_its_metrics_beside_it() -> None:
    # A policy shipped from another run's settings would not be reproduced by `pegboard train insertion`.
    directory = shipped_policy_dir()
    config = json.loads((directory / POLICY_CONFIG_FILE).read_text())
    metrics = json.loads((directory / METRICS_FILE).read_text())
    assert config["training"]["seed"] == 0 and config["training"]["steps"] == DEFAULT_TOTAL_STEPS
    assert metrics["steps_done"] == DEFAULT_TOTAL_STEPS and metrics["n_envs"] == 2
    assert metrics["ppo"] == json.loads(json.dumps(PPOConfig().__dict__))
    # Read back (a field added since, the stages' grasp offset, takes its default of none).
    assert Curriculum.from_dict(metrics["curriculum"]) == Curriculum()
    assert metrics.get("reward", asdict(RewardWeights())) == asdict(RewardWeights())
    assert {"ppo", "push_down"} <= set(metrics["eval"]) and (directory / CURVE_FILE).is_file()
