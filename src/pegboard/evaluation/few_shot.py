"""The stage-D few-shot examples, drawn from the ``train`` split only, and their committed copy.

Stage D's prompt prefix shows a handful of worked examples (a pair's world state and its basic-action plan).
They used to be written by hand while looking at bench100; now they are derived, by a fixed rule, from the
train split, so no reporting suite can have shaped them:

1. each train scene (suite order) is observed with the oracle perception backend (the truth as an
   Observation; the examples show correct states) and its part ids are renamed in perception's id style
   (perceived kind and an index: ``peg00``, ``hole01``, ... in part order), so the model never sees scene ids;
2. for every wanted case in :data:`WANTED_CASES`, the first scene whose goal pair matches the case and has not
   been used gives one example: its world state as the prompt renders it, and the oracle's minimal local
   plan restricted to the basic actions (supportive actions are stage S's job, so the prompt never shows one).

The result is committed as ``data/prompts/few_shot.json`` (stage D reads that file and never imports this
module, which reads the truth); a test regenerates it and compares bytes. Regenerate with
``python -m pegboard.evaluation.few_shot``.

Ablation A2's prompt (all six actions) gets ``data/prompts/few_shot_all_actions.json``: the same cases and
scenes, with the oracle's whole minimal local plan (its supportive steps in the plan's order).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from pegboard.model import BASIC_ACTIONS, Observation, Pair, PairType, Scene
from pegboard.model.plan import topological_steps
from pegboard.perception import oracle_observation
from pegboard.perception.standin import INSTANCE_ID_FORMAT
from pegboard.planning.decompose.prompt import FEW_SHOT_FILES, PLAN_CUE, ActionSet, plan_json, render_world_state
from pegboard.planning.decompose.world_state import build_world_state
from pegboard.scenes import load_suite
from pegboard.world import local_plan
from pegboard.world.state import is_misaligned

SOURCE_SUITE = "train"
SCHEMA_VERSION = 1


@dataclass(frozen=True)
class Case:
    """One kind of example the prefix should show."""

    name: str
    matches: Callable[[Scene, Pair], bool]


def _blocked(scene: Scene, pair: Pair) -> bool:
    return any(p.rests_on in (pair.male, pair.female) for p in scene.parts)


def _plain(scene: Scene, pair: Pair) -> bool:
    return not _blocked(scene, pair) and scene.held_part is None


WANTED_CASES: tuple[Case, ...] = (
    Case("circle peg, standard state",
         lambda s, p: p.type is PairType.CIRCLE_PEG_IN_HOLE and _plain(s, p)),
    Case("gear on shaft, a part stacked on the gear or the shaft",
         lambda s, p: p.type is PairType.GEAR_ON_SHAFT and _blocked(s, p)),
    Case("non-circular peg, rotated hole",
         lambda s, p: p.type in (PairType.SQUARE_PEG_IN_HOLE, PairType.HEXAGON_PEG_IN_HOLE)
         and is_misaligned(next(q for q in s.parts if q.id == p.female))),
    Case("gear on gear",
         lambda s, p: p.type is PairType.GEAR_ON_GEAR),
    Case("the gripper holds a part",
         lambda s, p: s.held_part is not None),
)
"""In prefix order. A case no train scene matches is skipped (the test lists which cases are covered)."""


def _renamed(scene: Scene) -> tuple[Observation, dict[str, str]]:
    """The oracle observation of ``scene`` with perception-style ids, and the scene id -> new id map."""
    mapping = {p.id: INSTANCE_ID_FORMAT.format(category=p.kind.value, index=k) for k, p in enumerate(scene.parts)}

    def rename(value: str | None) -> str | None:
        return mapping.get(value, value) if value is not None else None

    obs = oracle_observation(scene)
    instances = [inst.model_copy(update={"id": mapping[inst.id], "rests_on": rename(inst.rests_on),
                                         "mounted_on": rename(inst.mounted_on)}) for inst in obs.instances]
    return obs.model_copy(update={"instances": instances}), mapping


def build_examples(scenes: list[Scene], actions: ActionSet = ActionSet.BASIC) -> list[dict[str, str]]:
    """The examples (see the module docstring), each ``{"case", "scene_id", "world_state", "plan"}``."""
    used: set[str] = set()
    out: list[dict[str, str]] = []
    for case in WANTED_CASES:
        for scene in scenes:
            if scene.id in used:
                continue
            pair = next((p for p in scene.goal_pairs if case.matches(scene, p)), None)
            if pair is None:
                continue
            obs, mapping = _renamed(scene)
            renamed = pair.model_copy(update={"id": f"{mapping[pair.male]}-{mapping[pair.female]}",
                                              "male": mapping[pair.male], "female": mapping[pair.female]})
            oracle = local_plan(scene, pair)
            ordered = topological_steps(list(oracle.nodes), list(oracle.edges))
            steps = [s for s in ordered if actions is ActionSet.ALL or s.action in BASIC_ACTIONS]
            steps = [s.model_copy(update={
                "target": mapping[s.target],
                "params": {k: mapping.get(v, v) if isinstance(v, str) else v for k, v in s.params.items()},
            }) for s in steps]
            out.append({"case": case.name, "scene_id": scene.id,
                        "world_state": render_world_state(build_world_state(obs, renamed)),
                        "plan": plan_json(steps)})
            used.add(scene.id)
            break
    return out


def few_shot_document(actions: ActionSet = ActionSet.BASIC) -> str:
    """The canonical text of the committed examples for ``actions`` (``few_shot.json`` for the basic ones)."""
    doc = {
        "schema_version": SCHEMA_VERSION,
        "source_suite": SOURCE_SUITE,
        "generator": "python -m pegboard.evaluation.few_shot",
        "plan_cue": PLAN_CUE,
        "actions": actions.value,
        "examples": build_examples(list(load_suite(SOURCE_SUITE).scenes), actions),
    }
    if actions is ActionSet.BASIC:
        del doc["actions"]  # the basic file predates the field; its bytes (and C0's cache keys) stay the same
    return json.dumps(doc, indent=1) + "\n"


def few_shot_path(actions: ActionSet = ActionSet.BASIC) -> Path:
    """Where the committed examples for ``actions`` live inside the package data."""
    return Path(str(resources.files("pegboard").joinpath(*FEW_SHOT_FILES[actions])))


def main() -> int:
    """Regenerate the committed files (``python -m pegboard.evaluation.few_shot``)."""
    from pegboard.io import atomic_write_text

    for actions in ActionSet:
        path = few_shot_path(actions)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, few_shot_document(actions))
        print(path)  # noqa: T201 - a developer command's one line of output
    return 0


if __name__ == "__main__":
    sys.exit(main())
