"""The pipeline runner: P -> D -> S -> T -> dry run, with every stage output cached (cache-replay protocol).

Stages are plain callables looked up by name in a :class:`StageRegistry` of lazy ``"module:function"`` entry
points, so baselines and ablations are configuration, not forks of the pipeline, and importing the runner
does not import torch or llama.cpp until a stage that needs them runs. The registry is an object passed in,
never process-global state.

Each stage's cache key hashes its backend name, its options and its inputs; an ablation that swaps one stage
recomputes only that stage and the ones downstream of it. A run interrupted with Ctrl-C keeps every finished
stage entry (writes are atomic) and resumes from them.
"""

from __future__ import annotations

import importlib
import inspect
import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TypeVar

from pydantic import BaseModel

from pegboard.evaluation.association import associate, translate_global_plan
from pegboard.evaluation.cache import StageCache, cache_key, code_version
from pegboard.io import write_model
from pegboard.model import CheckReport, GlobalPlan, LocalPlanSet, Observation, Scene
from pegboard.world import check_global_plan

log = logging.getLogger(__name__)

M = TypeVar("M", bound=BaseModel)

STAGES = ("P", "D", "S", "T")
"""Stage names in pipeline order."""


class PerceptionStage(Protocol):
    """P: scene -> Observation."""

    def __call__(self, scene: Scene, **options: Any) -> Observation: ...


class DecomposeStage(Protocol):
    """D: observation + instruction -> local plans."""

    def __call__(self, observation: Observation, instruction: str, **options: Any) -> LocalPlanSet: ...


class AugmentStage(Protocol):
    """S: local plans + observation -> augmented local plans."""

    def __call__(self, plans: LocalPlanSet, observation: Observation, **options: Any) -> LocalPlanSet: ...


class TopoStage(Protocol):
    """T: augmented local plans + observation -> global plan."""

    def __call__(self, plans: LocalPlanSet, observation: Observation, **options: Any) -> GlobalPlan: ...


def _transient(value: object) -> bool:
    """Whether a stage output depends on a passing outage and must not be cached: local plans made while the
    language model gave no answer (a later run with the endpoint back must ask it, not replay the fallbacks)."""
    return isinstance(value, LocalPlanSet) and any(a.llm_failed for p in value.plans for a in p.attempts)


class PipelineError(RuntimeError):
    """A stage failed for a reason that is the input's or the configuration's, not a crash."""


@dataclass(frozen=True)
class StageChoice:
    """Which backend runs a stage, and its options (part of the cache key)."""

    backend: str
    options: Mapping[str, Any] = field(default_factory=dict)

    def key_config(self) -> dict[str, Any]:
        """What identifies this choice in a cache key."""
        return {"backend": self.backend, "options": dict(self.options)}


@dataclass
class StageRegistry:
    """Stage -> backend name -> ``"module:function"`` entry point (or a callable, for tests)."""

    entries: dict[str, dict[str, str | Callable[..., Any]]] = field(default_factory=lambda: {s: {} for s in STAGES})
    truth_readers: set[tuple[str, str]] = field(default_factory=set)
    """(stage, backend) pairs that are oracles: they also receive the true ``scene`` (upper-bound rows only)."""

    def register(self, stage: str, name: str, target: str | Callable[..., Any], *, reads_truth: bool = False) -> None:
        """Add (or replace) a backend for a stage; ``reads_truth`` marks an oracle backend, which is called with
        the true scene as the keyword ``scene`` (and whose cache key includes it)."""
        if stage not in STAGES:
            raise ValueError(f"unknown stage {stage!r}; stages are {', '.join(STAGES)}")
        self.entries[stage][name] = target
        if reads_truth:
            self.truth_readers.add((stage, name))
        else:
            self.truth_readers.discard((stage, name))

    def reads_truth(self, stage: str, name: str) -> bool:
        """Whether a backend is an oracle that reads the true scene."""
        return (stage, name) in self.truth_readers

    def resolve(self, stage: str, name: str) -> Callable[..., Any]:
        """Import and return a backend's callable; the error names the known backends."""
        known = self.entries.get(stage, {})
        if name not in known:
            raise PipelineError(f"unknown {stage} backend {name!r}; known: {', '.join(sorted(known)) or 'none'}")
        target = known[name]
        if callable(target):
            return target
        module_name, _, attr = target.partition(":")
        resolved: Callable[..., Any] = getattr(importlib.import_module(module_name), attr)
        return resolved

    def names(self, stage: str) -> list[str]:
        """Registered backend names of a stage."""
        return sorted(self.entries.get(stage, {}))


@dataclass(frozen=True)
class PipelineConfig:
    """One configuration of the four stages (A0/C0 by default; ablations swap one choice)."""

    perception: StageChoice
    decompose: StageChoice
    augment: StageChoice
    topo: StageChoice

    def choice(self, stage: str) -> StageChoice:
        """The choice for a stage by its letter."""
        return {"P": self.perception, "D": self.decompose, "S": self.augment, "T": self.topo}[stage]


@dataclass(frozen=True)
class SceneResult:
    """Everything one pipeline run produced for a scene, plus per-stage wall time (0 when replayed)."""

    scene: Scene
    observation: Observation
    local_plans: LocalPlanSet
    augmented: LocalPlanSet
    global_plan: GlobalPlan | None
    report: CheckReport | None
    error: str | None
    seconds: dict[str, float]
    replayed: dict[str, bool]


class Pipeline:
    """Runs the configured stages on scenes through a :class:`StageCache`."""

    def __init__(self, config: PipelineConfig, registry: StageRegistry, cache: StageCache) -> None:
        self.config = config
        self.registry = registry
        self.cache = cache
        self._key_configs: dict[str, dict[str, Any]] = {}

    def key_config(self, stage: str) -> dict[str, Any]:
        """Everything that identifies a stage's computation in its cache key (computed once per pipeline).

        The backend name and its options with the backend's own defaults filled in; the stage's code version
        (:func:`~pegboard.evaluation.cache.code_version`: package version, source digest, data file hashes such as
        the JS-Trans weights); and, for a backend with an ``llm`` option, the resolved language-model configuration
        (:func:`pegboard.llm.registry.describe_llm`: backend, URL, model, route, limits after the config file and
        environment), so pointing the same ``--llm`` name at another endpoint recomputes stage D.
        """
        if stage not in self._key_configs:
            choice = self.config.choice(stage)
            target = self.registry.resolve(stage, choice.backend)
            options: dict[str, Any] = dict(choice.options)
            try:
                parameters = inspect.signature(target).parameters
            except (TypeError, ValueError):  # a builtin without a signature: only the given options are known
                parameters = {}  # type: ignore[assignment]
            for parameter in parameters.values():
                if parameter.name not in options and isinstance(parameter.default, str | int | float | bool):
                    options[parameter.name] = parameter.default
            config: dict[str, Any] = {"backend": choice.backend, "options": options, "code": code_version(stage)}
            if "llm" in parameters:
                from pegboard.llm.registry import describe_llm

                config["llm"] = describe_llm(options.get("llm"))
            self._key_configs[stage] = config
        return self._key_configs[stage]

    def _cached(
        self,
        stage: str,
        model: type[M],
        inputs: list[Any],
        compute: Callable[[], M],
        timings: dict[str, float],
        replayed: dict[str, bool],
    ) -> M:
        key = cache_key(stage, self.key_config(stage), inputs)
        hit = self.cache.get(stage, key, model)
        if hit is not None:
            timings[stage], replayed[stage] = 0.0, True
            return hit
        start = time.perf_counter()
        value = compute()
        timings[stage], replayed[stage] = time.perf_counter() - start, False
        if not _transient(value):
            self.cache.put(stage, key, value)
        return value

    def perceive(self, scene: Scene) -> Observation:
        """Stage P alone, through the cache (what a baseline gets: the same Observation as the pipeline)."""
        perceive = self.registry.resolve("P", self.config.perception.backend)
        return self._cached("P", Observation, [scene], lambda: perceive(scene, **self.config.perception.options),
                            {}, {})

    def run(self, scene: Scene, *, instruction: str | None = None, run_dir: Path | None = None) -> SceneResult:
        """Run P, D, S, T on one scene and dry-run the global plan on the true scene.

        The global plan names instance ids; it is translated to scene part ids through
        :func:`~pegboard.evaluation.association.associate` before the dry run (the written ``global_plan.json``
        keeps the instance ids the planner used).

        A TOPO failure (e.g. a cycle) is recorded as the result's ``error``, not raised.
        """
        task = instruction or scene.task.instruction
        cfg = self.config
        t: dict[str, float] = {}
        r: dict[str, bool] = {}
        perceive = self.registry.resolve("P", cfg.perception.backend)
        obs = self._cached("P", Observation, [scene], lambda: perceive(scene, **cfg.perception.options), t, r)
        decompose = self.registry.resolve("D", cfg.decompose.backend)
        truth = {"scene": scene} if self.registry.reads_truth("D", cfg.decompose.backend) else {}
        local = self._cached(
            "D", LocalPlanSet, [obs, task, *truth.values()],
            lambda: decompose(obs, task, **truth, **cfg.decompose.options), t, r,
        )
        augment = self.registry.resolve("S", cfg.augment.backend)
        aug = self._cached("S", LocalPlanSet, [local, obs], lambda: augment(local, obs, **cfg.augment.options), t, r)
        topo = self.registry.resolve("T", cfg.topo.backend)
        plan: GlobalPlan | None = None
        report: CheckReport | None = None
        error: str | None = None
        try:
            plan = self._cached("T", GlobalPlan, [aug, obs], lambda: topo(aug, obs, **cfg.topo.options), t, r)
            # The plan speaks perception's instance ids; the dry run acts on the truth, so associate first.
            report = check_global_plan(scene, translate_global_plan(plan, associate(obs, scene)))
        except PipelineError as err:
            error = str(err)
        if run_dir is not None:
            write_model(run_dir / "observation.json", obs)
            write_model(run_dir / "local_plans.json", local)
            write_model(run_dir / "augmented.json", aug)
            if plan is not None and report is not None:
                write_model(run_dir / "global_plan.json", plan)
                write_model(run_dir / "check.json", report)
        return SceneResult(scene, obs, local, aug, plan, report, error, t, r)
