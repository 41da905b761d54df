"""Where ``pegboard bench`` runs its scenes: in this process (``local``) or as Ray tasks (``ray``).

An executor maps one picklable job, a :class:`SceneJob`, over the scenes a run still needs and yields each
scene's result as soon as it is done, in completion order; the caller (:func:`pegboard.evaluation.bench.run_bench`)
writes each one to its per-scene file at once, so an interrupted run keeps every finished scene whichever
executor ran it.

The Ray executor submits one task per scene to a Ray cluster: ``ray.init(address=...)`` joins an existing one
(``auto``, or ``ray://host:10001``), and no address starts a local instance on this machine (the tests use that;
Ray no longer has a ``local_mode``). Each task opens the stage cache at the same path, so on a multi-machine
cluster that path must be on a shared filesystem. Language-model calls go wherever the ``PEGBOARD_LLM*``
environment of the driver says (an OpenAI-compatible endpoint through ``PEGBOARD_LLM_BASE_URL``, for example):
those variables are passed to every task in its ``runtime_env``, so workers call the same endpoint and share the
same response cache directory.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any, Protocol

from pegboard.model import Scene

logger = logging.getLogger(__name__)

FORWARDED_ENV_PREFIXES = ("PEGBOARD_", "MUJOCO_GL")
"""Environment variables a Ray task inherits from the driver: the LLM backend, its endpoint and response cache,
and the renderer's GL platform."""


class ExecutorKind(str, Enum):
    """The executors ``pegboard bench --executor`` offers."""

    LOCAL = "local"
    """Every scene in this process, one after another."""
    RAY = "ray"
    """One Ray task per scene (see the module docstring)."""


class ExecutorError(RuntimeError):
    """An executor that cannot start (Ray not installed, a cluster address that does not answer)."""


@dataclass(frozen=True)
class SceneJob:
    """Everything one scene's run needs, by value or by path, so that it pickles to a Ray worker."""

    config: str
    cache_dir: Path
    perception: str

    def __call__(self, scene: Scene) -> dict[str, Any]:
        """Run and score ``scene``; the per-scene outcome as a plain dict (what the per-scene file holds)."""
        from pegboard.evaluation.bench import CONFIGS, run_scene
        from pegboard.evaluation.cache import StageCache

        outcome = run_scene(CONFIGS[self.config], scene, StageCache(self.cache_dir), self.perception)
        return dict(outcome.__dict__)


class SceneExecutor(Protocol):
    """Runs a :class:`SceneJob` over scenes and yields ``(scene, result)`` pairs as they finish."""

    def map(self, job: SceneJob, scenes: Sequence[Scene]) -> Iterator[tuple[Scene, dict[str, Any]]]:
        """Each scene of ``scenes`` with its result, in completion order."""
        ...


class LocalExecutor:
    """This process, scene after scene (the default)."""

    def map(self, job: SceneJob, scenes: Sequence[Scene]) -> Iterator[tuple[Scene, dict[str, Any]]]:
        """Run the scenes in order."""
        for scene in scenes:
            yield scene, job(scene)


def forwarded_env(environ: dict[str, str] | None = None) -> dict[str, str]:
    """The driver's variables that a task must see (:data:`FORWARDED_ENV_PREFIXES`)."""
    source = dict(os.environ) if environ is None else environ
    return {k: v for k, v in source.items() if k.startswith(FORWARDED_ENV_PREFIXES)}


class RayExecutor:
    """One Ray task per scene on the cluster at ``address`` (None: a local instance with ``num_cpus``)."""

    def __init__(self, address: str | None = None, *, num_cpus: int | None = None) -> None:
        self.address = address
        self.num_cpus = num_cpus

    def map(self, job: SceneJob, scenes: Sequence[Scene]) -> Iterator[tuple[Scene, dict[str, Any]]]:
        """Submit every scene, then yield each as its task finishes; shuts Ray down when done or interrupted
        (finished scenes have been yielded, so the caller has written them)."""
        if not scenes:
            return
        try:
            import ray
        except ImportError as err:
            raise ExecutorError("--executor ray needs Ray: pip install 'pegboard[distributed]'") from err
        options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                   "runtime_env": {"env_vars": forwarded_env()}}
        if self.address is None:
            options["num_cpus"] = self.num_cpus
            # A local instance's tasks run at the driver's priority: Ray renices its workers to 15 by default,
            # which starves a bench run on a machine that has other work (a joined cluster keeps its own
            # configuration).
            options["_system_config"] = {"worker_niceness": 0}
        try:
            ray.init(address=self.address, **options)
        except (ConnectionError, RuntimeError, ValueError) as err:
            raise ExecutorError(f"--executor ray: cannot start or join Ray at {self.address or 'a local instance'}"
                                f" ({err})") from err
        try:
            remote = ray.remote(_run_job)
            pending = {remote.remote(job, scene): scene for scene in scenes}
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    yield pending.pop(ref), ray.get(ref)
        finally:
            ray.shutdown()


def _run_job(job: SceneJob, scene: Scene) -> dict[str, Any]:
    """The Ray task: a module-level function, so workers import it by name."""
    return job(scene)


def make_executor(kind: ExecutorKind | str, *, address: str | None = None,
                  num_cpus: int | None = None) -> SceneExecutor:
    """The executor named ``kind`` (``address`` and ``num_cpus`` are Ray's)."""
    kind = ExecutorKind(kind)
    if kind is ExecutorKind.RAY:
        return RayExecutor(address, num_cpus=num_cpus)
    if address is not None:
        raise ExecutorError("--ray-address is only for --executor ray")
    return LocalExecutor()
