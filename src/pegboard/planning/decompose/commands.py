"""Plain functions behind stage-D commands (the CLI wires them; they print nothing).

- :func:`plan_scene`: stage D for one scene (what ``pegboard plan`` runs before stages S and T).
- :func:`run_suite`: stage D over a benchmark suite, resumable: one result file per scene in a run directory,
  written atomically as each scene finishes, and every LLM call in the response cache, so an interrupted run
  picks up where it stopped and a finished one replays for free.
- :func:`format_result`: a plain-text rendering of a result for terminals and logs.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from pegboard.io import InputError, atomic_write_text
from pegboard.llm import LLMBackend
from pegboard.model import Observation, Scene, TaskMode
from pegboard.model.decompose import DecomposeResult
from pegboard.planning.decompose.loop import LoopConfig
from pegboard.planning.decompose.metrics import DecomposeMetrics, summarize
from pegboard.planning.decompose.pairs import PairSelectionError, parse_instruction
from pegboard.planning.decompose.stage import decompose_detailed
from pegboard.scenes import load_suite

logger = logging.getLogger(__name__)

SUMMARY_FILE = "summary.json"

Perceive = Callable[[Scene], Observation]
"""A perception backend's observe function, e.g. ``NoisyTruthPerception(profile="finetuned", seed=0).observe``
(passed in, so stage D never imports a perception stage)."""


def plan_scene(
    scene: Scene,
    llm: LLMBackend,
    perceive: Perceive,
    *,
    task: str | None = None,
    config: LoopConfig | None = None,
) -> DecomposeResult:
    """Observe ``scene`` with ``perceive`` and run stage D on what was observed (``task`` overrides the
    scene's instruction). Stage D reads the task mode from the instruction text, never from the scene."""
    observation = perceive(scene)
    instruction = task or scene.task.instruction
    return decompose_detailed(observation, instruction, llm, config=config)


def run_suite(
    suite_name: str,
    llm: LLMBackend,
    perceive: Perceive,
    run_dir: Path,
    *,
    scene_ids: Sequence[str] | None = None,
    limit: int | None = None,
    config: LoopConfig | None = None,
    on_scene: Callable[[DecomposeResult, float], None] | None = None,
) -> DecomposeMetrics:
    """Stage D over a suite; scenes with a result file in ``run_dir`` are loaded, not replanned.

    ``config`` defaults to the standard loop without recorded prompts (result files stay small).

    Returns the metrics over every scene done so far (and writes them to ``run_dir/summary.json``).
    """
    config = config or LoopConfig(record_prompts=False)
    suite = load_suite(suite_name)
    scenes = list(suite.scenes)
    if scene_ids is not None:  # in the order asked for
        by_id = {s.id: s for s in suite.scenes}
        unknown = sorted(set(scene_ids) - set(by_id))
        if unknown:
            raise InputError(f"suite {suite_name}: no scenes {', '.join(unknown)}")
        scenes = [by_id[i] for i in dict.fromkeys(scene_ids)]
    if limit is not None:
        scenes = scenes[:limit]
    run_dir.mkdir(parents=True, exist_ok=True)
    results: list[DecomposeResult] = []
    done: list[Scene] = []
    observations: dict[str, Observation] = {}
    for scene in scenes:
        path = run_dir / f"{scene.id}.json"
        # Perception is deterministic per scene; scoring needs the observation a result was planned from.
        observations[scene.id] = perceive(scene)
        if path.exists():
            try:
                results.append(DecomposeResult.model_validate_json(path.read_text(encoding="utf-8")))
                done.append(scene)
                continue
            except ValueError as err:
                logger.warning("replanning %s: unreadable result file (%s)", scene.id, err)
        started = time.perf_counter()
        try:
            result = decompose_detailed(observations[scene.id], scene.task.instruction, llm, config=config)
        except PairSelectionError as err:
            # Not understood (InstructionError), or perception made it select nothing: the scene is planned with
            # no pairs and scored as such, never replaced by a guess.
            logger.warning("%s: %s", scene.id, err)
            result = DecomposeResult(scene_id=scene.id, instruction=scene.task.instruction,
                                     mode=_recorded_mode(scene.task.instruction),
                                     llm=f"{llm.name}/{llm.model}", pairs=[])
        elapsed = time.perf_counter() - started
        atomic_write_text(path, result.model_dump_json() + "\n")
        results.append(result)
        done.append(scene)
        if on_scene is not None:
            on_scene(result, elapsed)
    metrics = summarize(results, done, observations)
    atomic_write_text(run_dir / SUMMARY_FILE, json.dumps(metrics.as_dict(), indent=1) + "\n")
    return metrics


def _recorded_mode(instruction: str) -> TaskMode:
    """The mode field of a result with no pairs: the mode stage D reads from the instruction, never the
    scene's label. An instruction it cannot read has no mode; the field then says macro only because it
    must say something, and nothing is selected by it (the result has no pairs)."""
    try:
        return parse_instruction(instruction).mode
    except PairSelectionError:
        return TaskMode.MACRO


def format_result(result: DecomposeResult) -> str:
    """Per pair: the accepted plan, its source, attempts and every FAIL:/GUIDE: line of rejected rounds."""
    lines = [f"scene {result.scene_id}: {result.instruction!r} ({result.mode.value}) with {result.llm}"]
    for p in result.pairs:
        plan = p.plan
        steps = " -> ".join(s.describe() for s in plan.nodes)
        head = f"  {p.pair.id} [{p.pair.type.value}] {plan.source.value}, {len(plan.attempts)} attempt(s)"
        lines.append(f"{head}: {steps}")
        for attempt in plan.attempts:
            for line in (*attempt.fail, *attempt.guide):
                lines.append(f"    #{attempt.index} {line}")
        if p.deferred:
            lines.append(f"    left to supportive actions: {', '.join(p.deferred)}")
    return "\n".join(lines)
