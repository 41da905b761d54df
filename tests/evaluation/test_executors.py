"""``pegboard bench --executor``: the local executor and Ray tasks give the same results."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from pegboard.evaluation.bench import run_bench
from pegboard.evaluation.cache import StageCache
from pegboard.evaluation.executors import (
    ExecutorError,
    LocalExecutor,
    RayExecutor,
    SceneJob,
    forwarded_env,
    make_executor,
)
from pegboard.scenes import load_suite


def _per_scene(work: Path) -> dict[str, dict[str, object]]:
    """Each per-scene file without its wall-clock time (the only field that may differ between executors)."""
    out = {}
    for path in sorted(work.rglob("*.json")):
        doc = json.loads(path.read_text(encoding="utf-8"))
        doc.pop("seconds")
        out[path.name] = doc
    return out


def test_ray_tasks_give_the_local_executors_results(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    scenes = load_suite("dev").scenes[:2]
    runs = {}
    for name, executor in (("local", LocalExecutor()), ("ray", RayExecutor(num_cpus=1))):
        summary = run_bench("D-fallback", scenes, "dev", cache=StageCache(tmp_path / f"cache-{name}"),
                            work_dir=tmp_path / f"work-{name}", out_dir=tmp_path / f"out-{name}", progress=False,
                            executor=executor)
        runs[name] = summary
    assert runs["ray"]["scenes"] == runs["local"]["scenes"] == 2
    assert runs["ray"]["table2"] == runs["local"]["table2"] and runs["ray"]["failures"] == runs["local"]["failures"]
    assert _per_scene(tmp_path / "work-ray") == _per_scene(tmp_path / "work-local")
    # The Ray workers computed their own Observations into the cache the driver named.
    assert sorted(p.name for p in (tmp_path / "cache-ray" / "P").glob("*.json")) == sorted(
        p.name for p in (tmp_path / "cache-local" / "P").glob("*.json"))


def test_a_finished_scene_is_not_run_again(tmp_path: Path) -> None:
    scenes = load_suite("dev").scenes[:2]
    kwargs = {"cache": StageCache(tmp_path / "c"), "work_dir": tmp_path / "w", "out_dir": tmp_path / "o",
              "progress": False}
    run_bench("D-fallback", scenes[:1], "dev", **kwargs)  # type: ignore[arg-type]

    class CountingExecutor(LocalExecutor):
        seen: list[str] = []

        def map(self, job, todo):  # type: ignore[no-untyped-def]
            self.seen.extend(s.id for s in todo)
            yield from super().map(job, todo)

    counting = CountingExecutor()
    summary = run_bench("D-fallback", scenes, "dev", executor=counting, **kwargs)  # type: ignore[arg-type]
    assert counting.seen == [scenes[1].id] and summary["scenes"] == 2


def test_tasks_see_the_drivers_llm_environment() -> None:
    env = {"PEGBOARD_LLM": "ollama", "PEGBOARD_LLM_BASE_URL": "http://10.0.0.2:11434/v1", "MUJOCO_GL": "egl",
           "HOME": "/root", "PATH": "/bin"}
    assert forwarded_env(env) == {"PEGBOARD_LLM": "ollama", "PEGBOARD_LLM_BASE_URL": "http://10.0.0.2:11434/v1",
                                  "MUJOCO_GL": "egl"}


def test_a_scene_job_pickles_for_a_worker(tmp_path: Path) -> None:
    import pickle

    job = SceneJob("C1", tmp_path, "noisy-truth")
    assert pickle.loads(pickle.dumps(job)) == job


def test_bad_executor_choices_refuse(tmp_path: Path, run_cli: CliRunner) -> None:
    with pytest.raises(ValueError):
        make_executor("slurm")
    with pytest.raises(ExecutorError, match="only for --executor ray"):
        make_executor("local", address="auto")
    code, output = run_cli(["bench", "--config", "C1", "--suite", "dev", "--executor", "slurm",
                            "--out", str(tmp_path / "r")])
    assert code == 2 and "unknown executor 'slurm'" in output and output.count("\n") <= 2, output


def test_local_ray_tasks_run_at_the_drivers_priority() -> None:
    pytest.importorskip("ray")
    scene = load_suite("dev").scenes[0]
    # A lambda pickles by value, so the worker needs nothing from the test module.
    job = lambda _scene: {"nice": os.nice(0)}  # noqa: E731
    results = list(RayExecutor(num_cpus=1).map(job, [scene]))  # type: ignore[arg-type]
    assert results == [(scene, {"nice": os.nice(0)})]
