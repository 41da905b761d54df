"""The trained fine-insertion policy for inference: the 12-D F/T observation to the 7-D action, deterministic.

A shipped policy is a directory of two files, and nothing else is needed to act with it:

* :data:`POLICY_FILE` (``policy.zip``): the Stable-Baselines3 PPO model as ``PPO.save`` writes it (its
  ``MlpPolicy`` weights, plus the optimizer state and the hyper-parameters SB3 keeps);
* :data:`POLICY_CONFIG_FILE` (``policy.json``): what the weights need around them: the observation
  normalisation the policy was trained with (``VecNormalize``'s running mean and variance, frozen), the
  network's architecture, the environment settings the policy acts under (decision rate, stiffness, action
  scales, episode budget) and the zip's SHA-256 so that a mismatched pair is refused.

Loading never unpickles anything: the zip's tensors are read with ``torch.load(weights_only=True)``
(SB3's ``load_from_zip_file(load_data=False)``), its pickled ``data`` entry is not read at all, and the
``MlpPolicy`` is rebuilt from the architecture in ``policy.json``. So a policy file cannot run code, and
loading does not depend on the Python objects of the run that trained it.

The action is the mean of the policy's Gaussian (no sampling), clipped to ``[-1, 1]^7`` as SB3's ``predict``
clips it, so the same observation always gives the same action.

:class:`PushStraightDown` is the baseline every policy is measured against: the same interface, always
``a = (0, 0, 1, 0, 0, 0, 0)`` (full depth command, no lateral or rotational move).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from pegboard.execution.insertion.spaces import ACTION_DIM, OBS_DIM

POLICY_FILE = "policy.zip"
POLICY_CONFIG_FILE = "policy.json"
POLICY_FORMAT = 1
"""Version of the ``policy.json`` layout; a loader refuses any other."""
ACTIVATIONS = ("tanh", "relu")
"""Hidden-layer activations a policy may name (SB3's MlpPolicy default is tanh)."""
PUSH_DOWN_ACTION = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0], dtype=np.float32)
"""The baseline's action: the depth target moves the full 2 mm deeper every decision step."""


class InsertionActor(Protocol):
    """Anything that maps one 12-D observation to one 7-D action (a trained policy or a baseline)."""

    name: str

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The action for ``obs`` (shape (12,)), shape (7,), float32, in [-1, 1]."""
        ...


@dataclass(frozen=True)
class PolicyConfig:
    """The contents of ``policy.json`` (module docstring)."""

    obs_mean: tuple[float, ...]
    obs_var: tuple[float, ...]
    clip_obs: float
    """Normalised observations are clipped to +-this (VecNormalize's ``clip_obs``)."""
    obs_epsilon: float
    """Added to the variance before the square root (VecNormalize's ``epsilon``)."""
    net_arch_pi: tuple[int, ...]
    net_arch_vf: tuple[int, ...]
    activation: str
    log_std_init: float
    env: dict[str, Any] = field(default_factory=dict)
    """The environment settings the policy was trained under (decision samples, stiffness, action mapping,
    envelope, episode steps), for the skill that runs it to reproduce."""
    training: dict[str, Any] = field(default_factory=dict)
    """Provenance: seed, steps, curriculum name; informational only."""
    policy_sha256: str = ""
    format: int = POLICY_FORMAT

    def __post_init__(self) -> None:
        if self.format != POLICY_FORMAT:
            raise ValueError(f"policy config format {self.format}, this version reads {POLICY_FORMAT}")
        if len(self.obs_mean) != OBS_DIM or len(self.obs_var) != OBS_DIM:
            raise ValueError(f"policy config: obs_mean and obs_var need {OBS_DIM} values, got "
                             f"{len(self.obs_mean)} and {len(self.obs_var)}")
        values = [*self.obs_mean, *self.obs_var, self.clip_obs, self.obs_epsilon, self.log_std_init]
        if not all(isinstance(v, int | float) and math.isfinite(v) for v in values):
            raise ValueError("policy config: normalisation values must be finite numbers")
        if min(self.obs_var) < 0 or self.clip_obs <= 0 or self.obs_epsilon < 0:
            raise ValueError("policy config: variances must be >= 0, clip_obs > 0 and obs_epsilon >= 0")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"policy config: activation {self.activation!r}, known: {', '.join(ACTIVATIONS)}")
        if not all(isinstance(n, int) and n > 0 for n in (*self.net_arch_pi, *self.net_arch_vf)):
            raise ValueError("policy config: layer widths must be positive integers")

    def as_json(self) -> str:
        """``policy.json``'s text."""
        return json.dumps(asdict(self), indent=1) + "\n"

    @classmethod
    def from_mapping(cls, raw: Mapping[str, Any], source: str = "policy.json") -> PolicyConfig:
        """Parse and validate; any problem is a ``ValueError`` naming ``source``."""
        try:
            return cls(
                obs_mean=tuple(float(v) for v in raw["obs_mean"]),
                obs_var=tuple(float(v) for v in raw["obs_var"]),
                clip_obs=float(raw["clip_obs"]),
                obs_epsilon=float(raw["obs_epsilon"]),
                net_arch_pi=tuple(int(v) for v in raw["net_arch_pi"]),
                net_arch_vf=tuple(int(v) for v in raw["net_arch_vf"]),
                activation=str(raw["activation"]),
                log_std_init=float(raw["log_std_init"]),
                env=dict(raw.get("env", {})),
                training=dict(raw.get("training", {})),
                policy_sha256=str(raw.get("policy_sha256", "")),
                format=int(raw.get("format", -1)),
            )
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{source}: not a usable insertion policy config ({type(err).__name__}: {err})") from None


def shipped_policy_dir() -> Path:
    """Where a shipped insertion policy lives inside the installed package."""
    return Path(str(resources.files("pegboard") / "data" / "models" / "insertion"))


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _activation(name: str) -> Any:
    import torch

    return {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[name]


def build_policy_network(config: PolicyConfig) -> Any:
    """A fresh SB3 ``ActorCriticPolicy`` (the PPO ``MlpPolicy``) of ``config``'s architecture, on the CPU."""
    import gymnasium as gym
    import torch
    from stable_baselines3.common.policies import ActorCriticPolicy

    # The network sees normalised observations, in VecNormalize's space, as in training.
    obs_space = gym.spaces.Box(-config.clip_obs, config.clip_obs, shape=(OBS_DIM,), dtype=np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, shape=(ACTION_DIM,), dtype=np.float32)
    # The initial weights are overwritten by a load; drawing them must not move the caller's torch RNG.
    with torch.random.fork_rng(devices=[]):
        return ActorCriticPolicy(obs_space, act_space, lr_schedule=lambda _: 0.0,
                                 net_arch={"pi": list(config.net_arch_pi), "vf": list(config.net_arch_vf)},
                                 activation_fn=_activation(config.activation), log_std_init=config.log_std_init)


class InsertionPolicy:
    """A trained insertion policy (module docstring): ``act(obs)`` maps the 12-D observation to the 7-D action.

    Deterministic (the Gaussian's mean, clipped to the action box); holds no episode state, so one instance
    may serve any number of episodes.
    """

    name = "ppo"

    def __init__(self, network: Any, config: PolicyConfig, source: Path | None = None) -> None:
        import torch

        self.network = network
        self.network.set_training_mode(False)
        self.config = config
        self.source = source
        self._mean = np.asarray(config.obs_mean, dtype=np.float64)
        self._scale = np.sqrt(np.asarray(config.obs_var, dtype=np.float64) + config.obs_epsilon)
        self._torch = torch

    @classmethod
    def load(cls, directory: Path | None = None) -> InsertionPolicy:
        """Load ``directory``'s ``policy.json`` + ``policy.zip`` (default: the shipped policy).

        Raises:
            FileNotFoundError: a file is missing (the message says how to train one).
            ValueError: the files are there but unusable (bad config, hash mismatch, wrong tensors).
        """
        from stable_baselines3.common.save_util import load_from_zip_file

        directory = Path(directory) if directory is not None else shipped_policy_dir()
        config_path, zip_path = directory / POLICY_CONFIG_FILE, directory / POLICY_FILE
        for path in (config_path, zip_path):
            if not path.is_file():
                raise FileNotFoundError(f"{path}: no insertion policy here (train one with "
                                        f"`pegboard train insertion`)")
        from pegboard.io import read_json

        config = PolicyConfig.from_mapping(read_json(config_path), str(config_path))
        digest = file_sha256(zip_path)
        if config.policy_sha256 and digest != config.policy_sha256:
            raise ValueError(f"{zip_path}: SHA-256 {digest[:12]}... does not match {config_path.name} "
                             f"({config.policy_sha256[:12]}...): the two files are not from the same run")
        try:
            _, params, _ = load_from_zip_file(zip_path, device="cpu", load_data=False)
        except (ValueError, OSError, RuntimeError) as err:
            raise ValueError(f"{zip_path}: not an SB3 model zip ({err})") from None
        if "policy" not in params:
            raise ValueError(f"{zip_path}: holds no policy weights (entries: {sorted(params)})")
        network = build_policy_network(config)
        try:
            network.load_state_dict(params["policy"])
        except RuntimeError as err:
            raise ValueError(f"{zip_path}: weights do not fit the architecture in {config_path.name}: "
                             f"{str(err).splitlines()[0]}") from None
        return cls(network, config, directory)

    def normalise(self, obs: np.ndarray) -> np.ndarray:
        """The observation as the network sees it (frozen VecNormalize statistics, clipped)."""
        z = (np.asarray(obs, dtype=np.float64) - self._mean) / self._scale
        return np.clip(z, -self.config.clip_obs, self.config.clip_obs).astype(np.float32)

    def act_batch(self, obs: np.ndarray) -> np.ndarray:
        """Actions (N, 7) for observations (N, 12)."""
        o = np.asarray(obs)
        if o.ndim != 2 or o.shape[1] != OBS_DIM:
            raise ValueError(f"observations must have shape (N, {OBS_DIM}), got {o.shape}")
        if not np.isfinite(o).all():
            raise ValueError("observation has non-finite components")
        with self._torch.no_grad():
            x = self._torch.as_tensor(self.normalise(o))
            mean = self.network.get_distribution(x).distribution.mean
        return np.clip(mean.numpy(), -1.0, 1.0).astype(np.float32)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The action (7,) for one observation (12,)."""
        o = np.asarray(obs)
        if o.shape != (OBS_DIM,):
            raise ValueError(f"observation must have shape ({OBS_DIM},), got {o.shape}")
        return self.act_batch(o[None])[0]

    __call__ = act


class PushStraightDown:
    """The baseline (module docstring): full depth command every step, whatever the F/T reads."""

    name = "push_down"

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Always :data:`PUSH_DOWN_ACTION` (the observation is checked only for its shape)."""
        if np.asarray(obs).shape != (OBS_DIM,):
            raise ValueError(f"observation must have shape ({OBS_DIM},), got {np.asarray(obs).shape}")
        return PUSH_DOWN_ACTION.copy()

    __call__ = act


def write_policy(directory: Path, model: Any, *, obs_mean: Sequence[float], obs_var: Sequence[float],
                 clip_obs: float, obs_epsilon: float, net_arch_pi: Sequence[int], net_arch_vf: Sequence[int],
                 activation: str, log_std_init: float, env: Mapping[str, Any], training: Mapping[str, Any]
                 ) -> PolicyConfig:
    """Write ``model`` (an SB3 PPO) as a shipped policy into ``directory``: the zip first, then the config that
    names its hash, each atomically; returns the config."""
    from pegboard.io import atomic_output, atomic_write_text

    directory.mkdir(parents=True, exist_ok=True)
    zip_path = directory / POLICY_FILE
    with atomic_output(zip_path, keep_suffix=True) as tmp:
        model.save(tmp)
    config = PolicyConfig(obs_mean=tuple(float(v) for v in obs_mean), obs_var=tuple(float(v) for v in obs_var),
                          clip_obs=float(clip_obs), obs_epsilon=float(obs_epsilon),
                          net_arch_pi=tuple(int(n) for n in net_arch_pi),
                          net_arch_vf=tuple(int(n) for n in net_arch_vf), activation=activation,
                          log_std_init=float(log_std_init), env=dict(env), training=dict(training),
                          policy_sha256=file_sha256(zip_path))
    atomic_write_text(directory / POLICY_CONFIG_FILE, config.as_json())
    return config


__all__ = [
    "POLICY_CONFIG_FILE",
    "POLICY_FILE",
    "PUSH_DOWN_ACTION",
    "InsertionActor",
    "InsertionPolicy",
    "PolicyConfig",
    "PushStraightDown",
    "build_policy_network",
    "shipped_policy_dir",
    "write_policy",
]
