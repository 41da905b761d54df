"""Baseline C3's few-shot examples, drawn from the ``train`` split only by a fixed rule, and their committed copy.

The C3 prompt (:mod:`pegboard.baselines.llm_bt`) shows worked INPUT/OUTPUT examples in the kios layout: a
problem (target and initial state) and the whole action sequence that solves it, supportive actions included.
They are derived, never written by hand, so no reporting suite can have shaped them:

1. each train scene (suite order) is observed with the oracle perception backend (the truth as an
   Observation, so the examples show correct states) with its part ids renamed in perception's id style, as
   stage D's examples are (:mod:`pegboard.evaluation.few_shot`), so the model never sees scene ids;
2. for every wanted case in :data:`WANTED_CASES`, the first unused scene that matches gives one example: the
   problem as the C3 prompt renders it for the pairs ``select_pairs`` selects, and the oracle's minimal global
   plan, renamed; a scene whose oracle plan does not pass C3's own dry run on that problem is skipped.

The result is committed as ``data/prompts/llm_bt_examples.json`` (C3 reads that file and never imports this
module, which reads the truth); a test regenerates it and compares bytes. Regenerate with
``python -m pegboard.baselines.llm_bt_examples``. The cases are in the order of their value to the prompt:
C3 drops examples from the end when a large problem needs the context.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from pegboard.baselines.llm_bt import EXAMPLES_FILE, build_problem, dry_run_fail, render_problem, sequence_json
from pegboard.evaluation.few_shot import _renamed
from pegboard.model import PairType, Scene
from pegboard.planning.decompose.pairs import select_pairs
from pegboard.scenes import load_suite
from pegboard.world import global_plan, is_misaligned

SOURCE_SUITE = "train"
SCHEMA_VERSION = 1


@dataclass(frozen=True)
class Case:
    """One kind of example the prompt should show."""

    name: str
    matches: Callable[[Scene], bool]


def _blocked(scene: Scene) -> bool:
    goal_parts = {x for p in scene.goal_pairs for x in (p.male, p.female)}
    return any(p.rests_on in goal_parts for p in scene.parts)


def _plain(scene: Scene) -> bool:
    return not _blocked(scene) and scene.held_part is None and not any(is_misaligned(p) for p in scene.parts)


def _holds_other(scene: Scene) -> bool:
    return scene.held_part is not None and all(scene.held_part != p.male for p in scene.goal_pairs)


WANTED_CASES: tuple[Case, ...] = (
    Case("circle peg, standard state",
         lambda s: _plain(s) and all(p.type is PairType.CIRCLE_PEG_IN_HOLE for p in s.goal_pairs)),
    Case("a part stacked on the male or the female (remove)", _blocked),
    Case("non-circular peg, rotated hole (align)",
         lambda s: any(is_misaligned(p) for p in s.parts) and not _blocked(s) and s.held_part is None),
    Case("the gripper holds another part (release)", _holds_other),
    Case("gear on gear", lambda s: _plain(s) and any(p.type is PairType.GEAR_ON_GEAR for p in s.goal_pairs)),
)
"""In prompt order (most useful first). A case no train scene matches is skipped."""


def build_examples(scenes: list[Scene]) -> list[dict[str, str]]:
    """The examples (see the module docstring), each ``{"case", "scene_id", "problem", "plan"}``."""
    used: set[str] = set()
    out: list[dict[str, str]] = []
    for case in WANTED_CASES:
        for scene in scenes:
            if scene.id in used or not case.matches(scene):
                continue
            obs, mapping = _renamed(scene)
            problem = build_problem(obs, select_pairs(obs, scene.task.instruction))
            steps = [s.step.model_copy(update={
                "target": mapping[s.step.target],
                "params": {k: mapping.get(v, v) if isinstance(v, str) else v for k, v in s.step.params.items()},
            }) for s in global_plan(scene).steps]
            steps = [s.model_copy(update={"id": f"v{i}"}) for i, s in enumerate(steps, start=1)]
            if dry_run_fail(steps, problem.pairs, problem.state, problem.kinds):
                continue  # the truth's plan must pass the check the model's plans face
            out.append({"case": case.name, "scene_id": scene.id, "problem": render_problem(problem),
                        "plan": sequence_json(steps)})
            used.add(scene.id)
            break
    return out


def examples_document() -> str:
    """The canonical text of ``data/prompts/llm_bt_examples.json``."""
    doc = {
        "schema_version": SCHEMA_VERSION,
        "source_suite": SOURCE_SUITE,
        "generator": "python -m pegboard.baselines.llm_bt_examples",
        "examples": build_examples(list(load_suite(SOURCE_SUITE).scenes)),
    }
    return json.dumps(doc, indent=1) + "\n"


def examples_path() -> Path:
    """Where the committed examples live inside the package data."""
    return Path(str(resources.files("pegboard").joinpath(*EXAMPLES_FILE)))


def main() -> int:
    """Regenerate the committed file (``python -m pegboard.baselines.llm_bt_examples``)."""
    from pegboard.io import atomic_write_text

    path = examples_path()
    atomic_write_text(path, examples_document())
    print(path)  # noqa: T201 - a developer command's one line of output
    return 0


if __name__ == "__main__":
    sys.exit(main())
