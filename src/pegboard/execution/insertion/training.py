"""Training the fine-insertion policy: Stable-Baselines3 PPO on ``pegboard/PegInsert-v0`` (issue 12, part 2).

:func:`train_insertion` trains an ``MlpPolicy`` with PPO on vectorised environments (a ``SubprocVecEnv`` of
``n_envs`` worker processes, a ``DummyVecEnv`` for one), with observations and rewards normalised by
``VecNormalize``, over a :class:`Curriculum` of clearance, XY error, tilt and yaw error. At the end it writes
the policy (:mod:`pegboard.execution.insertion.policy`), evaluates it and the "push straight down" baseline on
one held-out :class:`EvalGrid` in the same run, and writes ``metrics.json`` and a learning-curve PNG.

Reproducibility
    Everything random comes from the seed. The process's global RNGs (Python, NumPy, torch: SB3 draws actions
    from torch's and minibatches from NumPy's) are seeded by SB3 from it; torch runs on one thread in the
    trainer and in every worker, so the floating-point reductions happen in one order. Each rollout starts
    with every environment reset from a seed derived from (seed, rollout index) (:func:`rollout_seed`), and
    the curriculum moves only at a rollout boundary, on data of earlier rollouts. Two runs with the same seed
    and settings therefore give the same weights bit for bit (a test checks, with one and with two workers).
    What is not bit-identical: the ``policy.zip`` bytes (SB3's ``data`` entry holds the start time and object
    reprs, and the zip entries carry the save time; the ``policy.pth`` and optimizer tensors are identical),
    and wall times. Workers start with ``forkserver``, so a script calling this needs the usual
    ``if __name__ == "__main__":`` guard.

Checkpoints and resuming
    Because every rollout starts from freshly seeded resets, the state at a rollout boundary is small and
    complete: the policy and optimizer, the global RNG states, the ``VecNormalize`` statistics, the
    curriculum state and the episode log. The trainer keeps that state in memory at every boundary and
    writes it (atomically, to ``run_dir/checkpoint.pt``) every ``checkpoint_every`` steps, when a cap stops
    the run, and on Ctrl-C. A resumed run restores it and continues exactly as the uninterrupted run would
    have: the final weights are identical (a test checks, for a step cap and for a ``KeyboardInterrupt``).
    A Ctrl-C loses the rollout in progress (at most ``n_steps * n_envs`` steps, about 15 s of simulation
    work at the defaults), which the resumed run simply redoes. The price of the fresh resets: each rollout
    cuts the episodes that are running at its end (one per environment; they are still trained on, with the
    value bootstrap of a time limit). Cut episodes have no outcome; they are counted (``cut_episodes``) but
    left out of success rates, which slightly favours short episodes (about 1 in 10 at the defaults).

Caps
    ``wall_cap_s`` (this call's training wall time) and ``step_cap`` (total steps) stop the run at a rollout
    boundary: the checkpoint is written, ``run_dir/status.json`` says how far it got, and no policy or
    metrics are written (a stale policy from an earlier run in ``out_dir`` is removed when a run starts or
    resumes), so calling again resumes. The cap is per call (unlike the perception training's summed
    budget): a run can be done in slices, and slicing does not change the result. The final evaluation is
    not under the cap; its wall time is reported apart.
"""

from __future__ import annotations

import copy
import io
import json
import logging
import math
import random
import signal
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

from pegboard.execution.insertion.env import (
    DEFAULT_SAMPLES_PER_STEP,
    CaseDistribution,
    PairShape,
    PegInsertEnv,
)
from pegboard.execution.insertion.policy import (
    POLICY_CONFIG_FILE,
    POLICY_FILE,
    PUSH_DOWN_ACTION,
    InsertionActor,
    InsertionPolicy,
    PushStraightDown,
    write_policy,
)
from pegboard.execution.insertion.reward import RewardWeights
from pegboard.execution.insertion.spaces import INSERTION_STIFFNESS, OBS_DIM, ActionMapping, Envelope
from pegboard.io import atomic_output, atomic_write_bytes, atomic_write_text
from pegboard.model import SizeClass

logger = logging.getLogger(__name__)

DEFAULT_EPISODE_STEPS = 50
"""Decision budget of a training and evaluation episode: 5 s of simulated time at 10 decisions per second
(an aligned male seats in 12-16 steps; 8 mm of lateral search at 1 mm per step still fits)."""
DEFAULT_TOTAL_STEPS = 81_920
"""Steps of the shipped policy's run (``pegboard train insertion``'s default): 80 rollouts of 512 steps on 2
environments, about half an hour on 2 cores, as far as one session's spare wall time went (the policy's
metrics.json has the learning curve)."""
CHECKPOINT_EVERY_STEPS = 10_240
"""Environment steps between checkpoints (ten rollouts at the default 2 x 512)."""
CURVE_WINDOW_EPISODES = 50
"""The learning curve's success rate and mean return are over the last this many finished episodes."""
CHECKPOINT_FILE = "checkpoint.pt"
STATUS_FILE = "status.json"
METRICS_FILE = "metrics.json"
CURVE_FILE = "learning_curve.png"
EVAL_EPISODES_FILE = "eval_episodes.json"
CHECKPOINT_FORMAT = 1
TRAIN_STREAM = 1
"""SeedSequence spawn key of the training resets (:func:`rollout_seed`)."""
EVAL_STREAM = 2
"""SeedSequence spawn key of the evaluation grid (:func:`eval_seed`): disjoint from every training reset."""
EVAL_ENTROPY = 20_261_215
"""Fixed entropy of the evaluation grid's seeds: the same cases whatever the training seed."""
CURVE_DPI = 120


# ------------------------------------------------------------------------------------------------ configuration
@dataclass(frozen=True)
class PPOConfig:
    """PPO's and VecNormalize's settings (SB3 names). ``n_steps`` is per environment and rollout."""

    n_steps: int = 512
    batch_size: int = 64
    n_epochs: int = 10
    learning_rate: float = 3e-4
    """Constant, so a run extended to more steps repeats the shorter run's first steps exactly."""
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    net_arch_pi: tuple[int, ...] = (64, 64)
    net_arch_vf: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    log_std_init: float = -1.0
    """Initial action noise std exp(-1) = 0.37: random 1-degree tilts at std 1 knock a 0.5 mm-clearance male
    off the opening before the policy has learnt anything, and with the push-down prior below a smaller noise
    starts the run near the prior's success rate (std 0.61 was tried first: 40 % seated in the first stage
    after 10k steps, where pushing straight down seats nearly all)."""
    init_action_mean: tuple[float, ...] | None = tuple(float(v) for v in PUSH_DOWN_ACTION)
    """The policy's initial mean action (the bias of SB3's ``action_net``; its weights start near zero, gain
    0.01): pushing straight down, so PPO learns corrections to a controller that already seats aligned males
    rather than discovering from noise that going down is the task (None: SB3's zero mean)."""
    clip_obs: float = 10.0
    clip_reward: float = 10.0

    def __post_init__(self) -> None:
        if min(self.n_steps, self.batch_size, self.n_epochs) < 1:
            raise ValueError("PPO config: n_steps, batch_size and n_epochs must be positive")
        if self.init_action_mean is not None and len(self.init_action_mean) != len(PUSH_DOWN_ACTION):
            raise ValueError(f"PPO config: init_action_mean needs {len(PUSH_DOWN_ACTION)} values")
        if self.activation not in ("tanh", "relu"):
            raise ValueError(f"PPO config: activation must be tanh or relu, got {self.activation!r}")


@dataclass(frozen=True)
class CurriculumStage:
    """One stage: the case ranges its episodes are drawn from, and an optional step budget."""

    name: str
    clearances_mm: tuple[float, ...]
    xy_error_mm: tuple[float, float]
    tilt_deg: tuple[float, float] = (0.0, 0.0)
    yaw_error_deg: tuple[float, float] = (0.0, 0.0)
    step_budget: int | None = None
    """Advance after this many environment steps in the stage even below the success bar (None: never)."""
    advance_success_rate: float | None = None
    """This stage's success bar (None: the curriculum's)."""
    grasp_offset_mm: tuple[float, float] = (0.0, 0.0)
    """Magnitude of the male's in-grasp offset along the pads (:class:`CaseDistribution`)."""


DEFAULT_STAGES = (
    CurriculumStage("c2_xy1", clearances_mm=(2.0,), xy_error_mm=(0.0, 1.0), step_budget=15_000),
    CurriculumStage("c1-2_xy2_tilt0.5", clearances_mm=(1.0, 2.0), xy_error_mm=(0.0, 2.0), tilt_deg=(0.0, 0.5),
                    yaw_error_deg=(0.0, 1.0), step_budget=25_000),
    CurriculumStage("c0.5-2_xy4_tilt1", clearances_mm=(0.5, 1.0, 2.0), xy_error_mm=(0.0, 4.0),
                    tilt_deg=(0.0, 1.0), yaw_error_deg=(0.0, 2.0), step_budget=35_000),
    CurriculumStage("c0.5-2_xy8_tilt2", clearances_mm=(0.5, 1.0, 2.0), xy_error_mm=(0.0, 8.0),
                    tilt_deg=(0.0, 2.0), yaw_error_deg=(0.0, 2.0)),
)
"""From 2 mm clearance, at most 1 mm XY error and no tilt, to the issue's grid: 0.5-2 mm clearance, up to 8 mm
XY error and 2 degrees of tilt."""

GRASP_STAGES = (
    CurriculumStage("c2_xy1", clearances_mm=(2.0,), xy_error_mm=(0.0, 1.0), step_budget=10_000),
    CurriculumStage("c1-2_xy1.5_tilt0.5_off1.5", clearances_mm=(1.0, 2.0), xy_error_mm=(0.0, 1.5),
                    tilt_deg=(0.0, 0.5), yaw_error_deg=(0.0, 1.0), grasp_offset_mm=(0.0, 1.5), step_budget=20_000),
    CurriculumStage("c0.5-2_xy2_tilt1_off3", clearances_mm=(0.5, 1.0, 2.0), xy_error_mm=(0.0, 2.0),
                    tilt_deg=(0.0, 1.0), yaw_error_deg=(0.0, 2.0), grasp_offset_mm=(0.0, 3.0), step_budget=25_000),
    CurriculumStage("c0.5-2_xy3_tilt2_off4", clearances_mm=(0.5, 1.0, 2.0), xy_error_mm=(0.0, 3.0),
                    tilt_deg=(0.0, 2.0), yaw_error_deg=(0.0, 2.0), grasp_offset_mm=(0.0, 4.0)),
)
"""The ``grasp`` recipe's curriculum (:data:`RECIPES`): the hand-offs the hybrid skill makes. The skill hands
over at the spiral's depth drop, with the male already over the opening, so the XY error stops at 3 mm (the
spiral searches the rest); instead the male is held up to 4 mm off its centre along the pads, as a pick after
a localization error of that size leaves it."""


def _json_fields(config: Any) -> dict[str, Any]:
    """A curriculum's or grid's fields as JSON: its shapes and size classes by value."""
    d = asdict(config)
    d["shapes"] = [PairShape(s).value for s in config.shapes]
    d["sizes"] = [SizeClass(s).value for s in config.sizes]
    return d


@dataclass(frozen=True)
class Curriculum:
    """The whole curriculum in one place: the stages, what every stage shares, and the rule that advances it.

    A stage advances at a rollout boundary when the last ``window_episodes`` finished episodes of the stage
    seated at a rate of at least ``advance_success_rate`` (or the stage's own bar), or when its step budget is
    spent. The last stage runs until the end.
    """

    stages: tuple[CurriculumStage, ...] = DEFAULT_STAGES
    shapes: tuple[PairShape, ...] = tuple(PairShape)
    sizes: tuple[SizeClass, ...] = tuple(SizeClass)
    friction: tuple[float, float] = (0.3, 0.5)
    advance_success_rate: float = 0.8
    window_episodes: int = 50

    def __post_init__(self) -> None:
        if not self.stages:
            raise ValueError("curriculum: needs at least one stage")
        if not 0.0 <= self.advance_success_rate <= 1.0 or self.window_episodes < 1:
            raise ValueError("curriculum: advance_success_rate must be in [0, 1] and window_episodes >= 1")
        names = [s.name for s in self.stages]
        if len(set(names)) != len(names):
            raise ValueError(f"curriculum: stage names must be unique, got {names}")
        for k, stage in enumerate(self.stages):
            if stage.step_budget is not None and stage.step_budget < 1:
                raise ValueError(f"curriculum stage {stage.name}: step_budget must be positive")
            if stage.advance_success_rate is not None and not 0.0 <= stage.advance_success_rate <= 1.0:
                raise ValueError(f"curriculum stage {stage.name}: advance_success_rate must be in [0, 1]")
            self.distribution(k)  # CaseDistribution validates every range now, not mid-training

    def distribution(self, index: int) -> CaseDistribution:
        """What stage ``index``'s episodes are drawn from."""
        s = self.stages[index]
        return CaseDistribution(shapes=self.shapes, sizes=self.sizes, clearances_mm=s.clearances_mm,
                                xy_error_mm=s.xy_error_mm, tilt_deg=s.tilt_deg, yaw_error_deg=s.yaw_error_deg,
                                friction=self.friction, grasp_offset_mm=s.grasp_offset_mm)

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly fields (shapes and sizes by value)."""
        return _json_fields(self)

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any]) -> Curriculum:
        """Inverse of :meth:`as_dict`; a field a recorded curriculum lacks (it was written before the field
        existed) takes its default."""
        def tup(v: Any) -> Any:
            return tuple(v) if isinstance(v, list) else v

        stages = tuple(CurriculumStage(**{k: tup(v) for k, v in st.items()}) for st in raw["stages"])
        rest = {k: tup(v) for k, v in raw.items() if k != "stages"}
        return cls(stages=stages, **rest)


@dataclass(frozen=True)
class EvalGrid:
    """The held-out evaluation: every combination of the fields, ``repeats`` seeds per combination.

    A seed (:func:`eval_seed`, from its own stream, so never a training reset's) draws the XY error's
    direction, the tilt's sign and the sensor noise; the yaw error is 0 and the friction nominal.
    """

    shapes: tuple[PairShape, ...] = tuple(PairShape)
    sizes: tuple[SizeClass, ...] = (SizeClass.M,)
    clearances_mm: tuple[float, ...] = (0.5, 1.0, 2.0)
    xy_error_mm: tuple[float, ...] = (0.0, 1.0, 2.0, 4.0, 6.0, 8.0)
    tilt_deg: tuple[float, ...] = (0.0, 2.0)
    repeats: int = 1
    friction: float = 0.4
    grasp_offset_mm: tuple[float, ...] = (0.0,)
    """Magnitudes of the in-grasp offset (the seed draws the sign)."""

    def __post_init__(self) -> None:
        if self.repeats < 1:
            raise ValueError("eval grid: repeats must be >= 1")

    def cases(self) -> list[EvalCase]:
        """Every case, in a fixed order (cell index, then repeat)."""
        out: list[EvalCase] = []
        cell = 0
        for shape in self.shapes:
            for size in self.sizes:
                for clearance in self.clearances_mm:
                    for xy in self.xy_error_mm:
                        for tilt in self.tilt_deg:
                            for offset in self.grasp_offset_mm:
                                for rep in range(self.repeats):
                                    out.append(EvalCase(PairShape(shape), SizeClass(size), float(clearance),
                                                        float(xy), float(tilt), self.friction, eval_seed(cell, rep),
                                                        float(offset)))
                                cell += 1
        return out

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly fields (shapes and sizes by value)."""
        return _json_fields(self)


@dataclass(frozen=True)
class EvalCase:
    """One evaluation episode."""

    shape: PairShape
    size: SizeClass
    clearance_mm: float
    xy_error_mm: float
    tilt_deg: float
    """Magnitude; the seed draws the sign."""
    friction: float
    seed: int
    grasp_offset_mm: float = 0.0
    """Magnitude; the seed draws the sign."""

    def distribution(self) -> CaseDistribution:
        """A distribution that can only give this case (up to the seed's direction and signs)."""
        return CaseDistribution(shapes=(self.shape,), sizes=(self.size,), clearances_mm=(self.clearance_mm,),
                                xy_error_mm=(self.xy_error_mm,) * 2, tilt_deg=(self.tilt_deg,) * 2,
                                yaw_error_deg=(0.0, 0.0), friction=(self.friction,) * 2,
                                grasp_offset_mm=(self.grasp_offset_mm,) * 2)


@dataclass(frozen=True)
class InsertionRecipe:
    """What a training run learns from, besides its seed and length: curriculum, reward and evaluation grid."""

    curriculum: Curriculum
    weights: RewardWeights
    eval_grid: EvalGrid


RECIPES: dict[str, InsertionRecipe] = {
    "shipped": InsertionRecipe(Curriculum(), RewardWeights(), EvalGrid()),
    "grasp": InsertionRecipe(
        Curriculum(stages=GRASP_STAGES),
        RewardWeights(grasp_slip_per_mm=0.2, grasp_pivot_per_deg=0.1),
        EvalGrid(xy_error_mm=(0.0, 1.0, 2.0, 3.0), grasp_offset_mm=(0.0, 3.0))),
}
"""Named training recipes (``pegboard train insertion --recipe``). ``shipped`` is the shipped policy's run.
``grasp`` trains for the hybrid skill's hand-offs (:data:`GRASP_STAGES`) with the reward's grasp terms
(0.2 per mm of slip and 0.1 per degree of pivot in the grasp, per step: a male pivoted 5 degrees costs about
what a 20 N mean force does) and is evaluated on off-centre grasps."""


def rollout_seed(seed: int, rollout: int) -> int:
    """The reset seed of rollout ``rollout`` of a run with ``seed`` (environment ``i`` gets this plus ``i``)."""
    return int(np.random.SeedSequence(seed, spawn_key=(TRAIN_STREAM, rollout)).generate_state(1)[0])


def eval_seed(cell: int, repeat: int) -> int:
    """The reset seed of an evaluation grid's case."""
    return int(np.random.SeedSequence(EVAL_ENTROPY, spawn_key=(EVAL_STREAM, cell, repeat)).generate_state(1)[0])


# ------------------------------------------------------------------------------------------------ results
@dataclass(frozen=True)
class TrainResult:
    """What :func:`train_insertion` did."""

    out_dir: Path
    run_dir: Path
    finished: bool
    """Trained to ``total_steps`` and wrote the policy and metrics."""
    stopped_by: str | None
    """``"wall_cap"`` or ``"step_cap"`` when a cap stopped the run first."""
    steps_done: int
    total_steps: int
    stage: str
    """The curriculum stage the run was in when it ended."""
    train_wall_s: float
    """Training wall time summed over every call of this run."""
    policy_dir: Path | None
    metrics: dict[str, Any] | None


class _StopRun(Exception):
    """Raised by the run callback at a rollout boundary when a cap is reached (the checkpoint is written)."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


# ------------------------------------------------------------------------------------------------ curriculum state
@dataclass
class StageRecord:
    """What happened in one curriculum stage."""

    name: str
    start_step: int
    end_step: int | None = None
    episodes: int = 0
    successes: int = 0
    cut_episodes: int = 0
    return_sum: float = 0.0
    advanced_by: str | None = None
    """``"success"`` or ``"budget"`` once the stage is left."""

    def summary(self) -> dict[str, Any]:
        """JSON-friendly, with the rates."""
        d = asdict(self)
        d["success_rate"] = round(self.successes / self.episodes, 4) if self.episodes else None
        d["mean_return"] = round(self.return_sum / self.episodes, 4) if self.episodes else None
        d["return_sum"] = round(self.return_sum, 4)
        return d


@dataclass
class CurriculumState:
    """Where a run is in its curriculum (serialised into every checkpoint)."""

    index: int = 0
    records: list[StageRecord] = field(default_factory=list)
    recent: list[bool] = field(default_factory=list)
    """Outcomes of the current stage's last ``window_episodes`` finished episodes."""

    @classmethod
    def start(cls, curriculum: Curriculum) -> CurriculumState:
        """The state before the first step."""
        return cls(0, [StageRecord(curriculum.stages[0].name, 0)], [])

    def record_episode(self, curriculum: Curriculum, success: bool, episode_return: float) -> None:
        """Count a finished episode of the current stage."""
        rec = self.records[-1]
        rec.episodes += 1
        rec.successes += int(success)
        rec.return_sum += episode_return
        self.recent = [*self.recent, success][-curriculum.window_episodes:]

    def record_cut(self) -> None:
        """Count an episode cut by a rollout boundary (no outcome)."""
        self.records[-1].cut_episodes += 1

    def maybe_advance(self, curriculum: Curriculum, num_timesteps: int) -> bool:
        """Apply the advance rule (:class:`Curriculum`); True when the stage changed."""
        if self.index >= len(curriculum.stages) - 1:
            return False
        stage, rec = curriculum.stages[self.index], self.records[-1]
        bar = curriculum.advance_success_rate if stage.advance_success_rate is None else stage.advance_success_rate
        full = len(self.recent) >= curriculum.window_episodes
        by_success = full and sum(self.recent) / len(self.recent) >= bar
        by_budget = stage.step_budget is not None and num_timesteps - rec.start_step >= stage.step_budget
        if not (by_success or by_budget):
            return False
        rec.end_step = num_timesteps
        rec.advanced_by = "success" if by_success else "budget"
        self.index += 1
        self.records.append(StageRecord(curriculum.stages[self.index].name, num_timesteps))
        self.recent = []
        return True

    def to_json(self) -> str:
        """Serialised for a checkpoint."""
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str) -> CurriculumState:
        """Inverse of :meth:`to_json`."""
        raw = json.loads(text)
        return cls(int(raw["index"]), [StageRecord(**r) for r in raw["records"]], [bool(v) for v in raw["recent"]])


# ------------------------------------------------------------------------------------------------ helpers
def _make_env(distribution: CaseDistribution, episode_steps: int, weights: RewardWeights, *,
              worker: bool) -> PegInsertEnv:
    """The training environment; in a worker process also one torch thread and no SIGINT (the trainer
    decides when workers stop: a terminal's Ctrl-C reaches the whole process group)."""
    if worker:
        import torch

        torch.set_num_threads(1)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    return PegInsertEnv(distribution=distribution, max_steps=episode_steps, weights=weights)


@contextmanager
def _global_rngs_kept() -> Iterator[None]:
    """SB3 seeds (and draws from) the process's global RNGs; give the caller theirs back afterwards."""
    import torch

    states = (random.getstate(), np.random.get_state(), torch.get_rng_state(), torch.get_num_threads())
    try:
        yield
    finally:
        random.setstate(states[0])
        np.random.set_state(states[1])
        torch.set_rng_state(states[2])
        torch.set_num_threads(states[3])


def _np_state_out(state: Any) -> list[Any]:
    name, keys, pos, has_gauss, cached = state
    return [str(name), [int(k) for k in keys], int(pos), int(has_gauss), float(cached)]


def _np_state_in(raw: Sequence[Any]) -> tuple[Any, ...]:
    return (raw[0], np.asarray(raw[1], dtype=np.uint32), int(raw[2]), int(raw[3]), float(raw[4]))


def _py_state_out(state: Any) -> list[Any]:
    version, internal, gauss = state
    return [int(version), [int(v) for v in internal], gauss]


def _py_state_in(raw: Sequence[Any]) -> tuple[Any, ...]:
    return (int(raw[0]), tuple(int(v) for v in raw[1]), raw[2])


def _rms_out(rms: Any) -> list[Any]:
    return [np.asarray(rms.mean, dtype=float).tolist(), np.asarray(rms.var, dtype=float).tolist(), float(rms.count)]


def _rms_in(rms: Any, raw: Sequence[Any]) -> None:
    rms.mean = np.asarray(raw[0], dtype=np.float64).reshape(np.shape(rms.mean))
    rms.var = np.asarray(raw[1], dtype=np.float64).reshape(np.shape(rms.var))
    rms.count = float(raw[2])


def _env_settings(episode_steps: int) -> dict[str, Any]:
    """What a skill running the policy must reproduce (written into ``policy.json``)."""
    return {"samples_per_step": DEFAULT_SAMPLES_PER_STEP, "episode_steps": episode_steps,
            "stiffness": list(INSERTION_STIFFNESS), "action_mapping": asdict(ActionMapping()),
            "envelope": asdict(Envelope())}


# ------------------------------------------------------------------------------------------------ callbacks
class RunCallback(BaseCallback):
    """The run's bookkeeping at SB3's hooks (module docstring): episode log, curriculum, the boundary state,
    caps, checkpoints, and the seeded resets that start every rollout."""

    def __init__(self, *, venv: VecNormalize, seed: int, curriculum: Curriculum, fingerprint: dict[str, Any],
                 run_dir: Path, checkpoint_every: int, total_steps: int, wall_cap_s: float | None,
                 step_cap: int | None, state: CurriculumState, episodes: list[list[Any]],
                 curve: list[dict[str, Any]], rollouts: int, wall_before_s: float, sessions: list[dict[str, Any]],
                 t_call: float) -> None:
        super().__init__()
        self.venv = venv
        self.seed = seed
        self.curriculum = curriculum
        self.fingerprint = fingerprint
        self.run_dir = run_dir
        self.checkpoint_every = checkpoint_every
        self.total_steps = total_steps
        self.wall_cap_s = wall_cap_s
        self.step_cap = step_cap
        self.state = state
        self.episodes = episodes
        """One row per episode: [end step, stage index, seated 1/0 (-1: cut), return, length, failure]."""
        self.curve = curve
        self.rollouts = rollouts
        self.wall_before_s = wall_before_s
        self.sessions = sessions
        """One entry per earlier call of this run (start and end step, wall, how it ended)."""
        self.t_call = t_call
        self.session_start_step = -1
        self.last_written_step = -1
        self.snapshot: dict[str, Any] | None = None
        self.written_sessions: list[dict[str, Any]] = list(sessions)
        self._ret = np.zeros(venv.num_envs)
        self._len = np.zeros(venv.num_envs, dtype=int)

    # -------------------------------------------------------------- hooks
    def _on_rollout_start(self) -> None:
        steps = int(self.model.num_timesteps)
        if self.session_start_step < 0:
            self.session_start_step = steps
            self.last_written_step = steps
        # The running episodes end here (the resets below): they count as cut, with no outcome.
        self._cut_running(steps)
        if self.state.maybe_advance(self.curriculum, steps):
            rec = self.state.records[-2]
            logger.info("curriculum: %s -> %s at step %d (by %s; %d/%d seated)", rec.name,
                        self.state.records[-1].name, steps, rec.advanced_by, rec.successes, rec.episodes)
        self._take_snapshot()
        stop = None
        if self.wall_cap_s is not None and time.monotonic() - self.t_call >= self.wall_cap_s:
            stop = "wall_cap"
        elif self.step_cap is not None and steps >= self.step_cap:
            stop = "step_cap"
        if stop:
            self.write_checkpoint(ended_by=stop)
            raise _StopRun(stop)
        if steps // self.checkpoint_every > self.last_written_step // self.checkpoint_every:
            self.write_checkpoint(ended_by=None)
        self.venv.set_attr("distribution", self.curriculum.distribution(self.state.index))
        self.venv.seed(rollout_seed(self.seed, self.rollouts))
        self.model._last_obs = self.venv.reset()
        self.model._last_episode_starts = np.ones(self.venv.num_envs, dtype=bool)
        self.rollouts += 1

    def _on_step(self) -> bool:
        infos, dones = self.locals["infos"], self.locals["dones"]
        steps = int(self.model.num_timesteps)
        for i, info in enumerate(infos):
            self._ret[i] += float(info["reward_terms"]["total"])  # the raw reward (VecNormalize scales the other)
            self._len[i] += 1
            if dones[i]:
                success = bool(info.get("is_success", False))
                self.episodes.append([steps, self.state.index, int(success), round(float(self._ret[i]), 4),
                                      int(self._len[i]), str(info.get("failure", ""))])
                self.state.record_episode(self.curriculum, success, float(self._ret[i]))
                self._ret[i] = 0.0
                self._len[i] = 0
        return True

    def _on_rollout_end(self) -> None:
        finished = [e for e in self.episodes[-4 * CURVE_WINDOW_EPISODES:] if e[2] >= 0][-CURVE_WINDOW_EPISODES:]
        if finished:
            self.curve.append({"steps": int(self.model.num_timesteps), "stage": self.state.index,
                               "success_rate": round(sum(e[2] for e in finished) / len(finished), 4),
                               "mean_return": round(sum(e[3] for e in finished) / len(finished), 4),
                               "episodes": sum(1 for e in self.episodes if e[2] >= 0)})

    # -------------------------------------------------------------- state
    def recent_success(self) -> float | None:
        """Seated rate of the last :data:`CURVE_WINDOW_EPISODES` finished episodes (None before any)."""
        recent = [e[2] for e in self.episodes[-4 * CURVE_WINDOW_EPISODES:] if e[2] >= 0][-CURVE_WINDOW_EPISODES:]
        return sum(recent) / len(recent) if recent else None

    def _cut_running(self, steps: int) -> None:
        for i in range(len(self._len)):
            if self._len[i]:
                self.episodes.append([steps, self.state.index, -1, round(float(self._ret[i]), 4),
                                      int(self._len[i]), "cut"])
                self.state.record_cut()
        self._ret[:] = 0.0
        self._len[:] = 0

    def _take_snapshot(self) -> None:
        """Keep the boundary state in memory (cheap: a 10k-parameter network, its optimizer, three RNGs)."""
        model = self.model
        self.snapshot = {
            "num_timesteps": int(model.num_timesteps),
            "n_updates": int(model._n_updates),
            "rollouts": self.rollouts,
            "policy": copy.deepcopy(model.policy.state_dict()),
            "optimizer": copy.deepcopy(model.policy.optimizer.state_dict()),
            "torch_rng": torch.get_rng_state(),
            "numpy_rng": _np_state_out(np.random.get_state()),
            "python_rng": _py_state_out(random.getstate()),
            "obs_rms": _rms_out(self.venv.obs_rms),
            "ret_rms": _rms_out(self.venv.ret_rms),
            "curriculum": self.state.to_json(),
            "n_episodes": len(self.episodes),
            "n_curve": len(self.curve),
        }

    def end_of_training(self) -> None:
        """The state after the last update (``learn`` returns without another rollout start)."""
        steps = int(self.model.num_timesteps)
        self._cut_running(steps)
        self.state.records[-1].end_step = steps
        self._take_snapshot()

    def train_wall_s(self) -> float:
        """Training wall time of this run so far, every call included."""
        return self.wall_before_s + time.monotonic() - self.t_call

    def write_checkpoint(self, *, ended_by: str | None, finished: bool = False) -> None:
        """Write the last boundary's state (atomically) and ``status.json``; ``ended_by`` names a stop."""
        if self.snapshot is None:
            return
        snap = self.snapshot
        sessions = [*self.sessions, {"start_step": max(self.session_start_step, 0),
                                     "end_step": snap["num_timesteps"],
                                     "wall_s": round(time.monotonic() - self.t_call, 1),
                                     "ended_by": ended_by or ("finished" if finished else "running")}]
        payload = {k: v for k, v in snap.items() if k not in ("n_episodes", "n_curve")}
        payload.update({
            "format": CHECKPOINT_FORMAT,
            "fingerprint": json.dumps(self.fingerprint, sort_keys=True),
            "episodes": json.dumps(self.episodes[:snap["n_episodes"]]),
            "curve": json.dumps(self.curve[:snap["n_curve"]]),
            "train_wall_s": self.train_wall_s(),
            "sessions": json.dumps(sessions),
            "finished": finished,
        })
        path = self.run_dir / CHECKPOINT_FILE
        with atomic_output(path) as tmp:
            torch.save(payload, tmp)
        self.last_written_step = snap["num_timesteps"]
        self.written_sessions = sessions
        state = CurriculumState.from_json(snap["curriculum"])
        status = {"finished": finished, "stopped_by": ended_by, "steps_done": snap["num_timesteps"],
                  "total_steps": self.total_steps, "stage": self.curriculum.stages[state.index].name,
                  "stages": [r.summary() for r in state.records], "train_wall_s": round(self.train_wall_s(), 1),
                  "sessions": sessions, "checkpoint": str(path)}
        atomic_write_text(self.run_dir / STATUS_FILE, json.dumps(status, indent=1) + "\n")
        logger.info("checkpoint at step %d -> %s", snap["num_timesteps"], path)


class RichProgressCallback(BaseCallback):
    """A rich progress bar over environment steps, with the curriculum stage and the recent seated rate."""

    def __init__(self, total_steps: int, describe: Callable[[], str], enabled: bool = True) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        super().__init__()
        self.total_steps = total_steps
        self.describe = describe
        self.bar = Progress(TextColumn("PPO insertion"), BarColumn(), MofNCompleteColumn(),
                            TextColumn("{task.fields[info]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                            disable=not enabled)
        self.task: Any = None

    def _on_training_start(self) -> None:
        self.bar.start()
        self.task = self.bar.add_task("train", total=self.total_steps, completed=int(self.model.num_timesteps),
                                      info=self.describe())

    def _on_step(self) -> bool:
        self.bar.update(self.task, completed=int(self.model.num_timesteps))
        return True

    def _on_rollout_end(self) -> None:
        self.bar.update(self.task, info=self.describe())

    def stop(self) -> None:
        """Close the bar (also when training ends by an exception)."""
        self.bar.stop()


# ------------------------------------------------------------------------------------------------ evaluation
def _episode(env: PegInsertEnv, actor: InsertionActor, case: EvalCase) -> dict[str, Any]:
    env.distribution = case.distribution()
    obs, info = env.reset(seed=case.seed)
    rt = env.runtime
    assert rt is not None
    n0 = len(rt.ft_log)  # the samples before the first action (settle, tare, first window) are not the policy's
    done, steps = False, 0
    while not done:
        obs, _, term, trunc, info = env.step(actor.act(obs))
        steps += 1
        done = term or trunc
    forces = np.array([s.force_norm for s in rt.ft_log[n0:]]) if len(rt.ft_log) > n0 else np.zeros(1)
    c = env.case.as_dict() if env.case else {}
    record = {"shape": case.shape.value, "size": case.size.value, "clearance_mm": case.clearance_mm,
              "xy_error_mm": case.xy_error_mm, "tilt_deg": case.tilt_deg, "seed": case.seed,
              "xy_error_dir_deg": round(float(c.get("xy_error_dir_deg", math.nan)), 3),  # type: ignore[arg-type]
              "seated": bool(info["seated"]), "failure": info["failure"], "steps": steps,
              "sim_time_s": round(float(info["sim_time_s"]), 3),
              "depth_mm": round(float(info.get("depth_mm", 0)), 3),
              "mean_force_n": round(float(forces.mean()), 3), "peak_force_n": round(float(forces.max()), 3)}
    if case.grasp_offset_mm:  # signed, as drawn; absent from grids without offsets (records as before)
        record["grasp_offset_mm"] = round(float(c.get("grasp_offset_mm", 0.0)), 3)  # type: ignore[arg-type]
    return record


def _evaluate_chunk(policy_dir: str | None, cases: Sequence[EvalCase], episode_steps: int,
                    worker: bool) -> list[dict[str, Any]]:
    """Run ``cases`` with the policy in ``policy_dir`` (None: push straight down) in one environment."""
    import torch

    if worker:
        torch.set_num_threads(1)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    actor: InsertionActor = InsertionPolicy.load(Path(policy_dir)) if policy_dir else PushStraightDown()
    env = PegInsertEnv(max_steps=episode_steps)
    return [_episode(env, actor, case) for case in cases]


def evaluate_on_grid(actors: Mapping[str, Path | None], grid: EvalGrid, *, episode_steps: int = DEFAULT_EPISODE_STEPS,
                     workers: int = 1, progress: bool = False) -> dict[str, list[dict[str, Any]]]:
    """Per actor (a policy directory, or None for push straight down), one record per grid case, all actors
    on the same cases and seeds; ``workers`` > 1 runs chunks in that many processes."""
    from rich.progress import Progress

    cases = grid.cases()
    chunks_per_actor = max(1, 2 * workers) if workers > 1 else 1
    jobs = [(name, str(path) if path else None, list(range(k, len(cases), chunks_per_actor)))
            for name, path in actors.items() for k in range(chunks_per_actor)]
    jobs = [j for j in jobs if j[2]]
    results: dict[str, list[dict[str, Any] | None]] = {name: [None] * len(cases) for name in actors}
    with Progress(disable=not progress) as bar:
        task = bar.add_task("evaluate", total=sum(len(j[2]) for j in jobs))
        if workers <= 1:
            for name, path, idx in jobs:
                for i, rec in zip(idx, _evaluate_chunk(path, [cases[i] for i in idx], episode_steps, False),
                                  strict=True):
                    results[name][i] = rec
                bar.advance(task, len(idx))
        else:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor, as_completed

            with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("forkserver")) as pool:
                futures = {pool.submit(_evaluate_chunk, path, [cases[i] for i in idx], episode_steps, True):
                           (name, idx) for name, path, idx in jobs}
                for fut in as_completed(futures):
                    name, idx = futures[fut]
                    for i, rec in zip(idx, fut.result(), strict=True):
                        results[name][i] = rec
                    bar.advance(task, len(idx))
    return {name: [r for r in recs if r is not None] for name, recs in results.items()}


def summarise(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Seated %, steps, forces and failures of a list of evaluation records."""
    n = len(records)
    if not n:
        return {"episodes": 0}
    seated = [r for r in records if r["seated"]]
    failures: dict[str, int] = {}
    for r in records:
        if r["failure"]:
            failures[r["failure"]] = failures.get(r["failure"], 0) + 1
    return {
        "episodes": n,
        "seated": len(seated),
        "seated_pct": round(100.0 * len(seated) / n, 2),
        "mean_steps": round(float(np.mean([r["steps"] for r in records])), 2),
        "mean_steps_seated": round(float(np.mean([r["steps"] for r in seated])), 2) if seated else None,
        "mean_force_n": round(float(np.mean([r["mean_force_n"] for r in records])), 3),
        "mean_peak_force_n": round(float(np.mean([r["peak_force_n"] for r in records])), 3),
        "max_peak_force_n": round(float(np.max([r["peak_force_n"] for r in records])), 3),
        "failures": failures,
    }


def _by_cell(records: Sequence[Mapping[str, Any]]) -> dict[str, float]:
    cells: dict[str, list[bool]] = {}
    for r in records:
        off = f"_off{abs(r['grasp_offset_mm']):g}" if r.get("grasp_offset_mm") else ""
        cells.setdefault(f"c{r['clearance_mm']:g}_xy{r['xy_error_mm']:g}{off}", []).append(bool(r["seated"]))
    return {k: round(100.0 * sum(v) / len(v), 1) for k, v in cells.items()}


# ------------------------------------------------------------------------------------------------ plotting
def plot_learning_curve(curve: Sequence[Mapping[str, Any]], stages: Sequence[Mapping[str, Any]], path: Path,
                        title: str) -> Path:
    """Success rate and mean return (rolling, :data:`CURVE_WINDOW_EPISODES`) against environment steps, with
    the curriculum's stage changes marked."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 5.0), dpi=CURVE_DPI, layout="constrained")
    ax_s, ax_r = fig.subplots(2, 1, sharex=True)
    steps = [p["steps"] for p in curve]
    ax_s.plot(steps, [100.0 * p["success_rate"] for p in curve], color="tab:blue")
    ax_r.plot(steps, [p["mean_return"] for p in curve], color="tab:orange")
    for ax in (ax_s, ax_r):
        for rec in stages[1:]:
            ax.axvline(rec["start_step"], color="grey", linestyle="--", linewidth=0.8)
        ax.grid(alpha=0.3)
    right = max([1, *steps, *(rec["start_step"] for rec in stages)])
    ax_s.set_xlim(0, right)
    ax_s.set_ylim(0, 105)
    for rec in stages:  # stage names inside the axes, so that a short run's layout cannot collapse
        ax_s.text(rec["start_step"], 103, f" {rec['name']}", fontsize=6, va="top", ha="left", clip_on=True)
    ax_s.set_ylabel(f"seated % (last {CURVE_WINDOW_EPISODES})")
    ax_r.set_ylabel("mean return")
    ax_r.set_xlabel("environment steps")
    ax_s.set_title(title, fontsize=9)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    atomic_write_bytes(path, buffer.getvalue())
    return path


# ------------------------------------------------------------------------------------------------ training
def _fingerprint(seed: int, n_envs: int, curriculum: Curriculum, ppo: PPOConfig, episode_steps: int,
                 weights: RewardWeights) -> dict[str, Any]:
    """What a checkpoint must match to be resumed (everything that changes the trajectory)."""
    return {"seed": seed, "n_envs": n_envs, "curriculum": curriculum.as_dict(), "ppo": asdict(ppo),
            "episode_steps": episode_steps, "reward": asdict(weights), "env": _env_settings(episode_steps)}


def _load_checkpoint(path: Path, fingerprint: Mapping[str, Any]) -> dict[str, Any]:
    import torch

    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, EOFError) as err:
        raise ValueError(f"{path}: not a readable insertion training checkpoint ({err}); delete it to start "
                         f"over") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not an insertion training checkpoint of format {CHECKPOINT_FORMAT}")
    saved = json.loads(payload["fingerprint"])
    wanted = json.loads(json.dumps(fingerprint, sort_keys=True))
    if saved != wanted:
        differ = sorted(k for k in set(saved) | set(wanted) if saved.get(k) != wanted.get(k))
        raise ValueError(f"{path}: a run with other settings ({', '.join(differ)} differ); use another run "
                         f"directory or resume=False to start over")
    return payload


def _remove_final_outputs(out_dir: Path) -> None:
    for name in (POLICY_FILE, POLICY_CONFIG_FILE, METRICS_FILE, EVAL_EPISODES_FILE, CURVE_FILE):
        (out_dir / name).unlink(missing_ok=True)


def train_insertion(out_dir: Path, *, seed: int = 0, total_steps: int, n_envs: int = 2,
                    curriculum: Curriculum | None = None, resume: bool = True, progress: bool = True,
                    run_dir: Path | None = None, ppo: PPOConfig | None = None,
                    episode_steps: int = DEFAULT_EPISODE_STEPS, checkpoint_every: int = CHECKPOINT_EVERY_STEPS,
                    wall_cap_s: float | None = None, step_cap: int | None = None, eval_grid: EvalGrid | None = None,
                    eval_workers: int | None = None, weights: RewardWeights | None = None) -> TrainResult:
    """Train (or resume) the insertion policy; see the module docstring.

    Args:
        out_dir: where the finished run writes ``policy.zip`` + ``policy.json`` (the shipped pair),
            ``metrics.json``, ``eval_episodes.json`` and ``learning_curve.png``.
        seed: the run's seed (everything random derives from it).
        total_steps: environment steps to train (rounded up to whole rollouts of ``n_steps * n_envs``).
        n_envs: environments; 2 or more run in a ``SubprocVecEnv`` of that many processes.
        curriculum: default :class:`Curriculum`.
        resume: continue from ``run_dir``'s checkpoint if there is one (it must be of the same settings);
            False starts over (the old checkpoint is overwritten at the first new one).
        progress: show a rich progress bar.
        run_dir: checkpoint, ``status.json`` and the curve of a stopped run (default ``out_dir / "run"``).
        ppo: default :class:`PPOConfig`.
        episode_steps: decision budget of an episode (training and evaluation).
        checkpoint_every: environment steps between checkpoints.
        wall_cap_s: stop this call after this much training wall time (a checkpoint, no final outputs).
        step_cap: stop once this many steps are done in total (a checkpoint, no final outputs).
        eval_grid: the final evaluation (default :class:`EvalGrid`).
        eval_workers: processes for the evaluation (default ``n_envs``).
        weights: the reward's weights (default :class:`RewardWeights`).

    Raises:
        ValueError: bad arguments, or a checkpoint of other settings in ``run_dir`` (with ``resume``).
        KeyboardInterrupt: after writing the checkpoint of the last rollout boundary.
    """
    t_call = time.monotonic()
    if total_steps < 1 or n_envs < 1 or episode_steps < 1 or checkpoint_every < 1:
        raise ValueError("total_steps, n_envs, episode_steps and checkpoint_every must be positive")
    if wall_cap_s is not None and wall_cap_s < 0:
        raise ValueError(f"wall_cap_s must be >= 0, got {wall_cap_s}")
    curriculum = curriculum or Curriculum()
    ppo = ppo or PPOConfig()
    eval_grid = eval_grid or EvalGrid()
    weights = weights or RewardWeights()
    out_dir = Path(out_dir)
    run_dir = Path(run_dir) if run_dir is not None else out_dir / "run"
    out_dir.mkdir(parents=True, exist_ok=True)
    run_dir.mkdir(parents=True, exist_ok=True)
    fingerprint = _fingerprint(seed, n_envs, curriculum, ppo, episode_steps, weights)
    ckpt_path = run_dir / CHECKPOINT_FILE
    ckpt = _load_checkpoint(ckpt_path, fingerprint) if resume and ckpt_path.is_file() else None
    if ckpt is None and ckpt_path.is_file():
        logger.info("resume=False: starting over (the checkpoint in %s will be overwritten)", run_dir)
    rollout_steps = ppo.n_steps * n_envs
    if ckpt is not None and int(ckpt["num_timesteps"]) > math.ceil(total_steps / rollout_steps) * rollout_steps:
        raise ValueError(f"{ckpt_path}: the run is at step {int(ckpt['num_timesteps'])}, past total_steps="
                         f"{total_steps}; ask for at least that many steps, or resume=False to start over")
    state = CurriculumState.from_json(ckpt["curriculum"]) if ckpt else CurriculumState.start(curriculum)
    done_before = bool(ckpt and ckpt["finished"] and int(ckpt["num_timesteps"]) >= total_steps)
    if not done_before:
        _remove_final_outputs(out_dir)  # a stopped run must not leave an earlier run's policy looking final

    with _global_rngs_kept():
        torch.set_num_threads(1)
        first = curriculum.distribution(state.index)
        base: DummyVecEnv | SubprocVecEnv
        if n_envs == 1:
            base = DummyVecEnv([partial(_make_env, first, episode_steps, weights, worker=False)])
        else:
            base = SubprocVecEnv([partial(_make_env, first, episode_steps, weights, worker=True)
                                  for _ in range(n_envs)],
                                 start_method="forkserver")
        venv = VecNormalize(base, norm_obs=True, norm_reward=True, clip_obs=ppo.clip_obs,
                            clip_reward=ppo.clip_reward, gamma=ppo.gamma)
        bar: RichProgressCallback | None = None
        try:
            activation = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[ppo.activation]
            model = PPO("MlpPolicy", venv, learning_rate=ppo.learning_rate, n_steps=ppo.n_steps,
                        batch_size=ppo.batch_size, n_epochs=ppo.n_epochs, gamma=ppo.gamma, gae_lambda=ppo.gae_lambda,
                        clip_range=ppo.clip_range, ent_coef=ppo.ent_coef, vf_coef=ppo.vf_coef,
                        max_grad_norm=ppo.max_grad_norm, seed=seed, device="cpu", verbose=0,
                        policy_kwargs={"net_arch": {"pi": list(ppo.net_arch_pi), "vf": list(ppo.net_arch_vf)},
                                       "activation_fn": activation, "log_std_init": ppo.log_std_init})
            # A logger with no outputs: SB3's default one creates an empty /tmp/SB3-<time> folder on every learn().
            # The run's own record is the checkpoint and the curve; nothing here draws on an RNG.
            model.set_logger(Logger(folder=None, output_formats=[]))
            if ppo.init_action_mean is not None:
                with torch.no_grad():  # before a checkpoint's weights, which replace it on a resume
                    head = cast(torch.nn.Linear, model.policy.action_net)
                    head.bias.copy_(torch.as_tensor(ppo.init_action_mean, dtype=torch.float32))
            episodes: list[list[Any]] = []
            curve: list[dict[str, Any]] = []
            rollouts, wall_before, sessions = 0, 0.0, []
            if ckpt is not None:
                # After PPO's own seeding: the checkpoint's RNG states replace it.
                model.policy.load_state_dict(ckpt["policy"])
                model.policy.optimizer.load_state_dict(ckpt["optimizer"])
                model.num_timesteps = int(ckpt["num_timesteps"])
                model._n_updates = int(ckpt["n_updates"])
                _rms_in(venv.obs_rms, ckpt["obs_rms"])
                _rms_in(venv.ret_rms, ckpt["ret_rms"])
                torch.set_rng_state(ckpt["torch_rng"])
                np.random.set_state(_np_state_in(ckpt["numpy_rng"]))
                random.setstate(_py_state_in(ckpt["python_rng"]))
                episodes = json.loads(ckpt["episodes"])
                curve = json.loads(ckpt["curve"])
                rollouts = int(ckpt["rollouts"])
                wall_before = float(ckpt["train_wall_s"])
                sessions = json.loads(ckpt["sessions"])
                logger.info("resuming insertion training at step %d (stage %s)", model.num_timesteps,
                            curriculum.stages[state.index].name)
            run = RunCallback(venv=venv, seed=seed, curriculum=curriculum, fingerprint=fingerprint, run_dir=run_dir,
                              checkpoint_every=checkpoint_every, total_steps=total_steps, wall_cap_s=wall_cap_s,
                              step_cap=step_cap, state=state, episodes=episodes, curve=curve, rollouts=rollouts,
                              wall_before_s=wall_before, sessions=sessions, t_call=t_call)
            if done_before:
                train_wall = wall_before
            else:
                def describe() -> str:
                    rate = run.recent_success()
                    shown = "-" if rate is None else f"{100 * rate:.0f}%"
                    return f"{curriculum.stages[run.state.index].name}  seated {shown}"

                bar = RichProgressCallback(total_steps, describe, progress)
                # A placeholder keeps SB3 from resetting the environments itself: the run callback resets them,
                # seeded, at the start of every rollout.
                model._last_obs = np.zeros((n_envs, OBS_DIM), dtype=np.float32)
                model._last_episode_starts = np.ones(n_envs, dtype=bool)
                try:
                    if model.num_timesteps < total_steps:
                        model.learn(total_steps - model.num_timesteps, callback=CallbackList([run, bar]),
                                    reset_num_timesteps=False)
                except _StopRun as stop:
                    assert run.snapshot is not None
                    steps_done = int(run.snapshot["num_timesteps"])
                    plot_learning_curve(run.curve, [r.summary() for r in run.state.records], run_dir / CURVE_FILE,
                                        f"seed {seed}: stopped by {stop.reason} at {steps_done} of {total_steps} "
                                        f"steps")
                    logger.warning("insertion training stopped by its %s at step %d of %d; the checkpoint is in %s "
                                   "and a new call resumes (no policy written)", stop.reason, steps_done,
                                   total_steps, run_dir)
                    return TrainResult(out_dir, run_dir, False, stop.reason, steps_done, total_steps,
                                       curriculum.stages[run.state.index].name, round(run.train_wall_s(), 1),
                                       None, None)
                except KeyboardInterrupt:
                    run.write_checkpoint(ended_by="interrupted")
                    logger.warning("insertion training interrupted; resumable from step %s (%s)",
                                   run.snapshot["num_timesteps"] if run.snapshot else 0, ckpt_path)
                    raise
                run.end_of_training()
                run.write_checkpoint(ended_by=None, finished=True)
                train_wall = run.train_wall_s()
                sessions = run.written_sessions
            steps_done = int(model.num_timesteps)
            obs_rms: Any = venv.obs_rms  # one RunningMeanStd: the observation space is a Box
            write_policy(out_dir, model, obs_mean=obs_rms.mean, obs_var=obs_rms.var, clip_obs=ppo.clip_obs,
                         obs_epsilon=venv.epsilon, net_arch_pi=ppo.net_arch_pi, net_arch_vf=ppo.net_arch_vf,
                         activation=ppo.activation, log_std_init=ppo.log_std_init, env=_env_settings(episode_steps),
                         training={"seed": seed, "steps": steps_done, "n_envs": n_envs,
                                   "stages": [s.name for s in curriculum.stages]})
        finally:
            if bar is not None:
                bar.stop()
            venv.close()
        t_eval = time.monotonic()
        # The policy is evaluated from the files just written: the shipped loading path, nothing of the run.
        evals = evaluate_on_grid({"ppo": out_dir, "push_down": None}, eval_grid, episode_steps=episode_steps,
                                 workers=eval_workers or n_envs, progress=progress)
        eval_s = time.monotonic() - t_eval
    records = [r.summary() for r in run.state.records]
    policy, baseline = evals["ppo"], evals["push_down"]
    metrics: dict[str, Any] = {
        "seed": seed,
        "n_envs": n_envs,
        "total_steps": total_steps,
        "steps_done": steps_done,
        "episode_steps": episode_steps,
        "episodes": sum(1 for e in run.episodes if e[2] >= 0),
        "cut_episodes": sum(1 for e in run.episodes if e[2] < 0),
        "wall_s": {"train": round(train_wall, 1), "eval": round(eval_s, 1),
                   "train_steps_per_s": round(steps_done / train_wall, 1) if train_wall > 0 else None},
        "sessions": sessions,
        "torch_threads": 1,
        "ppo": asdict(ppo),
        "curriculum": curriculum.as_dict(),
        "reward": asdict(weights),
        "stages": records,
        "policy_file_bytes": (out_dir / POLICY_FILE).stat().st_size,
        "eval": {
            "grid": eval_grid.as_dict(),
            "cases": len(policy),
            "seeds": "eval_seed(cell, repeat) = SeedSequence(EVAL_ENTROPY, spawn_key=(2, cell, repeat)); training "
                     "resets use spawn_key=(1, rollout)",
            "ppo": summarise(policy),
            "push_down": summarise(baseline),
            "ppo_seated_pct_by_clearance_xy": _by_cell(policy),
            "push_down_seated_pct_by_clearance_xy": _by_cell(baseline),
            "ppo_fails_where_push_down_seats": sum(1 for p, b in zip(policy, baseline, strict=True)
                                                   if b["seated"] and not p["seated"]),
            "ppo_seats_where_push_down_fails": sum(1 for p, b in zip(policy, baseline, strict=True)
                                                   if p["seated"] and not b["seated"]),
        },
        "curve": run.curve,
    }
    atomic_write_text(out_dir / EVAL_EPISODES_FILE, json.dumps(evals, indent=1) + "\n")
    atomic_write_text(out_dir / METRICS_FILE, json.dumps(metrics, indent=1) + "\n")
    ev = metrics["eval"]
    plot_learning_curve(run.curve, records, out_dir / CURVE_FILE,
                        f"PPO insertion, seed {seed}, {steps_done} steps: held-out grid seated "
                        f"{ev['ppo']['seated_pct']}% (push down {ev['push_down']['seated_pct']}%)")
    return TrainResult(out_dir, run_dir, True, None, steps_done, total_steps, curriculum.stages[run.state.index].name,
                       round(train_wall, 1), out_dir, metrics)


__all__ = [
    "CHECKPOINT_FILE",
    "CURVE_FILE",
    "DEFAULT_EPISODE_STEPS",
    "DEFAULT_STAGES",
    "EVAL_EPISODES_FILE",
    "METRICS_FILE",
    "STATUS_FILE",
    "Curriculum",
    "CurriculumStage",
    "CurriculumState",
    "EvalCase",
    "EvalGrid",
    "GRASP_STAGES",
    "InsertionRecipe",
    "PPOConfig",
    "RECIPES",
    "TrainResult",
    "eval_seed",
    "evaluate_on_grid",
    "plot_learning_curve",
    "rollout_seed",
    "summarise",
    "RichProgressCallback",
    "RunCallback",
    "train_insertion",
]
