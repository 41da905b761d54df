"""The stage-D prompt and its output schema.

Layout, chosen for a small base model and for llama.cpp's prefix KV-cache reuse:

1. a fixed prefix (task statement, the three basic actions, worked examples from the train split) that is
   byte-identical for
   every call, so llama.cpp evaluates it once and reuses it;
2. the pair's world state w_{t,j} in a compact line format;
3. the planning history h_{t,j} (tried plan, FAIL:, GUIDE: lines of the most recent attempts);
4. ``plan:`` after which the model writes ``{"steps": [[action, part, ...], ...]}``.

The output schema is derived from the action table: each step is ``[action, target, *role params]`` in the
order of the action's roles, and every part slot lists only the pair's parts whose perceived kind the role
accepts (so ``pick`` can name only a movable part). :data:`ROLE_TYPED` can be switched off to offer every part
in every slot (an ablation that shows how much the grammar helps).

Ablation A2 (:class:`ActionSet` ``ALL``) gives the model all six actions: the intro lists release, remove and
align too, the worked examples (``data/prompts/few_shot_all_actions.json``, the same train-split cases) show the
oracle's whole local plan with its supportive steps, and the schema offers every action over the pair's parts,
the parts stacked on them and the held part. Stage S is bypassed in that ablation, so the plan must be complete.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from importlib import resources
from typing import Any

from pegboard.model import BASIC_ACTIONS, ActionName, ComponentState, PartKind, PlanStep, WorldState
from pegboard.world import ACTION_TABLE, RoleSource


class ActionSet(str, Enum):
    """Which actions stage D's model may write."""

    BASIC = "basic"
    """localize, pick, insert: the paper's stage D (stage S adds the supportive actions)."""
    ALL = "all"
    """All six actions, the whole local plan from the model (ablation A2, with stage S bypassed)."""


PLAN_KEY = "steps"
PLAN_CUE = "plan: "
STOP_SEQUENCES: tuple[str, ...] = ("\n\n",)
MAX_PLAN_STEPS = 8
MAX_HISTORY_TEXT_CHARS = 400
"""A tried plan longer than this is shown truncated in the history (malformed output can be long)."""

INTRO = """Robot assembly planner. Plan ONE pair using only these basic actions:
["localize", X] = look at part X and record its pose; ["pick", X] = grasp the male part X;
["insert", X, Y] = put the held male X into (or onto) the female Y.
A part must be localized before it is picked; picking moves it. The female must be localized before insert.
If the gripper already holds the male, do not pick it again. Ignore blockers and rotation: other modules handle them.
Answer with JSON only.
"""

INTRO_ALL = """Robot assembly planner. Plan ONE pair completely using these actions:
["localize", X] = look at part X and record its pose; ["pick", X] = grasp the male part X;
["insert", X, Y] = put the held male X into (or onto) the female Y;
["release", X] = put down the held part X (the gripper must be empty before a pick);
["remove", X, B] = take the blocker B off part X (a part "under B" must be cleared before it is picked or used);
["align", Y] = turn the misaligned female Y to match the held male (before insert).
A part must be localized before it is picked; picking moves it. The female must be localized before insert.
If the gripper already holds the male, do not pick it again.
Answer with JSON only.
"""


def role_params(action: ActionName) -> list[str]:
    """The positional slots of a compact step after the action: the target, then each role param name."""
    schema = ACTION_TABLE[action]
    return ["target", *(r.param or r.name for r in schema.roles if r.source is RoleSource.PARAM)]


def step_to_compact(step: PlanStep) -> list[str]:
    """``insert(peg_1, into=hole_1)`` -> ``["insert", "peg_1", "hole_1"]``."""
    params = [str(step.params.get(p, "?")) for p in role_params(step.action)[1:]]
    return [step.action.value, step.target, *params]


def plan_json(steps: Sequence[PlanStep]) -> str:
    """The compact JSON text of a plan, exactly as the model is asked to write it."""
    return json.dumps({PLAN_KEY: [step_to_compact(s) for s in steps]}, separators=(",", ":"))


def _component_line(role: str, c: ComponentState) -> str:
    size = f" {c.size_mm:.1f}mm" if c.size_mm is not None else ""
    states = " ".join(v for k, v in c.states.items() if k != "gear_shaft_exist")
    blocked = f" under {','.join(c.blocked_by)}" if c.blocked_by else ""
    return f"{role} {c.id}: {c.shape.replace('_', ' ')} {c.category}{size} {states}{blocked}".rstrip()


def render_world_state(ws: WorldState) -> str:
    """w_{t,j} as the prompt shows it (a few short lines)."""
    joiner = "into" if ws.female.category == PartKind.HOLE.value else "onto"
    ee = ws.end_effector
    gripper = f"holding {ee.holding}" if ee.holding else "empty"
    lines = [
        f"pair: {ws.male.id} {joiner} {ws.female.id} ({ws.pair_type.replace('_', ' ')})",
        _component_line("male", ws.male),
        _component_line("female", ws.female),
        f"gripper: {gripper} at ({ee.pose.x_m:.2f},{ee.pose.y_m:.2f},{ee.pose.z_m:.2f})",
        f"goal: {ws.goal}",
    ]
    return "\n".join(lines)


@dataclass(frozen=True)
class HistoryEntry:
    """One tried plan and what the sanity check said about it (an element of h_{t,j})."""

    tried: str
    fail: tuple[str, ...]
    guide: tuple[str, ...]

    def render(self) -> str:
        """``tried plan:`` line followed by every FAIL: and GUIDE: line."""
        tried = self.tried if len(self.tried) <= MAX_HISTORY_TEXT_CHARS else self.tried[:MAX_HISTORY_TEXT_CHARS] + "..."
        return "\n".join([f"tried plan: {tried}", *self.fail, *self.guide])


def _example(ws: str, plan: str) -> str:
    return f"{ws}\n{PLAN_CUE}{plan}\n"


FEW_SHOT_FILE = ("data", "prompts", "few_shot.json")
"""The worked examples, derived from the train split by :mod:`pegboard.evaluation.few_shot` and committed."""
FEW_SHOT_FILES: dict[ActionSet, tuple[str, ...]] = {
    ActionSet.BASIC: FEW_SHOT_FILE,
    ActionSet.ALL: ("data", "prompts", "few_shot_all_actions.json"),
}
INTROS: dict[ActionSet, str] = {ActionSet.BASIC: INTRO, ActionSet.ALL: INTRO_ALL}


def load_examples(actions: ActionSet = ActionSet.BASIC) -> tuple[str, ...]:
    """The committed worked examples as prompt text (world state, then the plan cue and the plan).

    No example shows a history: with one, gemma-3-270m copied the example's faulty tried plan into its first
    answers (found on a bench100 sample before the split discipline; not re-measured since).
    """
    relpath = FEW_SHOT_FILES[actions]
    path = resources.files("pegboard").joinpath(*relpath)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        return tuple(_example(e["world_state"], e["plan"]) for e in doc["examples"])
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise RuntimeError(f"{'/'.join(relpath)} in the pegboard package is missing or malformed ({err}); "
                           "regenerate it with 'python -m pegboard.evaluation.few_shot'") from err


@functools.cache
def few_shot_prefix(actions: ActionSet = ActionSet.BASIC) -> str:
    """The fixed prefix of every stage-D prompt (never formatted per call: llama.cpp reuses its KV cache).

    Read once from the committed file (a pure function of package data, so caching it is safe)."""
    return INTROS[actions] + "\n" + "\n".join(load_examples(actions)) + "\n"


def build_prompt(ws: WorldState, history: Sequence[HistoryEntry], actions: ActionSet = ActionSet.BASIC) -> str:
    """Prefix + world state + history (oldest first) + the plan cue."""
    hist = "".join(entry.render() + "\n" for entry in history)
    return f"{few_shot_prefix(actions)}{render_world_state(ws)}\n{hist}{PLAN_CUE}"


ROLE_TYPED = True


def plan_schema(
    male: str,
    female: str,
    kinds: dict[str, PartKind],
    *,
    role_typed: bool = ROLE_TYPED,
    max_steps: int = MAX_PLAN_STEPS,
    actions: ActionSet = ActionSet.BASIC,
    others: Sequence[str] = (),
) -> dict[str, Any]:
    """JSON schema of a compact plan for one pair, derived from the action table's roles.

    ``actions`` picks the vocabulary (basic, or all six); ``others`` are further parts a slot may name (with
    all six actions: the parts stacked on the pair's parts and the held part, which remove and release act on).
    """
    parts = [male, female, *(p for p in others if p not in (male, female))]
    variants: list[dict[str, Any]] = []
    for action in (BASIC_ACTIONS if actions is ActionSet.BASIC else tuple(ActionName)):
        schema = ACTION_TABLE[action]
        slots: list[dict[str, Any]] = [{"const": action.value}]
        for role in schema.roles:
            if role.source not in (RoleSource.TARGET, RoleSource.PARAM):
                continue
            allowed = [p for p in parts if kinds.get(p) in role.kinds] if role_typed else parts
            slots.append({"enum": allowed or parts})
        variants.append(
            {"type": "array", "prefixItems": slots, "items": False, "minItems": len(slots), "maxItems": len(slots)}
        )
    return {
        "type": "object",
        "properties": {PLAN_KEY: {"type": "array", "items": {"anyOf": variants}, "minItems": 1, "maxItems": max_steps}},
        "required": [PLAN_KEY],
        "additionalProperties": False,
    }
