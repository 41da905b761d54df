"""Baseline C3: LLM-as-BT, a kios-style planner in which the language model writes the whole plan.

``plan_llm_bt(observation, instruction)`` gets the same Observation and instruction as C0. The same embedded
language model that stage D uses (gemma-3-270m through :func:`pegboard.llm.make_llm`, wrapped in the response
cache, so ``--replay`` serves committed responses) writes ONE action sequence for every pair
:func:`~pegboard.planning.decompose.pairs.select_pairs` selects, with all six actions (localize, pick, insert,
release, remove, align) and the cross-pair order of its own choosing. There is no JS-Trans (stage S) and no TOPO
(stage T): the model is the whole planner.

The design follows the kios LLM-as-BT planner (ProNeverFake/kios, ``data/prompts/end_to_end_v3`` and
``seq_planner``): a role and task statement, the domain knowledge (every action with its preconditions and
effects), the problem as ``target`` plus an ``initial_state`` made of *objects* with their properties,
*constraints* that never change and *relations* that actions change, worked input/output examples, the user
feedback slot, and a JSON answer whose ``action_sequence`` the behaviour tree is built from. Three things are
cut for a 270M model with a 2048-token context:

- kios' free-text ``thought`` and the model-written ``behavior_tree`` are not asked for: the tree is a
  deterministic function of the sequence (each action guarded by its preconditions, as kios' own expansion of
  an ``action_sequence`` does), and writing it would cost several times the sequence's tokens;
- the domain text is generated from :data:`~pegboard.world.actions.ACTION_TABLE` (never restated by hand), and
  the state lists only the parts that matter to the selected pairs (their parts, what rests on them,
  recursively, and the held part) and only the ``fits`` constraints of the selected pairs;
- the feedback is the FAIL: lines of the last round only (at most :data:`MAX_FEEDBACK_LINES`, each at most
  :data:`MAX_FEEDBACK_LINE_CHARS` characters), not the whole history.

Symbolic-simulation feedback: each answer is dry-run on the *perceived* initial state
(:func:`pegboard.world.perceived.perceived_state`) with the one checker (:func:`pegboard.world.checker.simulate`),
which gives one FAIL: line per step with unmet preconditions (the action table's message, as stage D's sanity
loop writes it) and one per selected pair whose ``inserted(m,f)`` is false at the end. Nothing is deferred to a
later stage: every precondition is the plan's job. A plan with no FAIL: line is accepted; otherwise the FAIL:
lines go into the next prompt's ``feedback:``, for up to :data:`MAX_ROUNDS` rounds. Malformed output and backend
errors are FAIL: lines of their round, never exceptions (an unreachable backend, or a cache miss in replay mode,
is raised: the benchmark skips the scene). After the last rejected round there is no plan (``None``).

Output decoding is constrained by a JSON schema (the grammar): every step is ``[action, target, *role params]``
in the order of the action's roles, and every part slot lists only the relevant parts whose perceived kind the
role accepts, so the answer always parses when the backend honours the schema and is not cut off.

Few-shot examples come from the committed ``data/prompts/llm_bt_examples.json``, derived from the ``train`` split
by a fixed rule (:mod:`pegboard.baselines.llm_bt_examples`, which reads the truth; this module never imports it).
Every train scene has one goal pair, so the examples never show a cross-pair order. They are dropped from the
end when the prompt would not leave room for the answer in :data:`CONTEXT_TOKENS`.
"""

from __future__ import annotations

import functools
import json
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from typing import Any

from pegboard.llm import LLMBackend, LLMError, LLMUnavailableError, make_llm
from pegboard.llm.embedded import DEFAULT_CONTEXT_TOKENS
from pegboard.model import GlobalPlan, GlobalStep, Observation, Pair, PartKind, PlanStep
from pegboard.planning.decompose.loop import FIRST_TEMPERATURE, RETRY_TEMPERATURE
from pegboard.planning.decompose.pairs import select_pairs
from pegboard.planning.decompose.parse import FAIL_MALFORMED, ParsedPlan, parse_plan
from pegboard.planning.decompose.prompt import step_to_compact
from pegboard.planning.decompose.sanity import FAIL_GOAL
from pegboard.world.actions import ACTION_TABLE, RoleSource, Template
from pegboard.world.checker import simulate
from pegboard.world.oracle import attribute_steps
from pegboard.world.perceived import perceived_kinds, perceived_part, perceived_state
from pegboard.world.tokens import State, tok

logger = logging.getLogger(__name__)

PLANNER_NAME = "c3-llm-bt"
MAX_ROUNDS = 5
"""Rounds of generate, dry-run and feed back (the paper's C3 budget)."""
SEQUENCE_KEY = "action_sequence"
"""kios' name for the plan in the answer object."""
PLAN_CUE = "OUTPUT: "
MAX_STEPS_PER_PAIR = 7
"""Room per pair in the output schema: the basic four steps and three supportive ones (the train split's oracle
plans need at most five per pair); more would leave no context for the examples on an 8-pair scene."""
TOKENS_PER_STEP = 9
"""Generated tokens of one compact step such as ``["insert","peg00","hole01"],`` with the gemma-3 tokenizer
(7.6 to 8.4 on average in the examples' plans), rounded up."""
ANSWER_OVERHEAD_TOKENS = 8
"""Tokens of ``{"action_sequence":[`` and the closing brackets."""
CONTEXT_TOKENS = DEFAULT_CONTEXT_TOKENS
"""The embedded model's context window (prompt plus answer), in tokens."""
CHARS_PER_TOKEN = 2.9
"""A conservative characters-per-token ratio for sizing prompts without a tokenizer: every train and dev prompt
of this layout measured 3.08 to 3.34 characters per gemma-3 token (ids, brackets and digits tokenize finely)."""
MAX_FEEDBACK_LINES = 6
MAX_FEEDBACK_LINE_CHARS = 160
"""Feedback limits: a long malformed answer or a long list of failures must not crowd out the state."""
STOP_SEQUENCES: tuple[str, ...] = ("\n\n",)
EXAMPLES_FILE = ("data", "prompts", "llm_bt_examples.json")
NO_FEEDBACK = "none"

FAIL_ROUNDS = "rounds"
"""``info["failure"]`` when every round's plan failed the dry run on the perceived state."""

ROLE = "You are an excellent planner for robotic assembly tasks."
TASK = """The input is:
target: the tokens that must be true at the end (one inserted(m,f) per pair to assemble).
initial_state: objects with their properties; constraints that never change; relations that actions change.
feedback: FAIL lines from simulating your last action sequence, or none.
Write ONE action sequence for all pairs, in the order the robot should run it; you choose the order of the pairs.
It runs as a behavior tree: every action checks its preconditions first, and a failed check stops the tree.
Use only the domain's actions and the object names of the initial state. Fix every FAIL line.
Answer with a JSON object only: {"action_sequence": [[action, arg, ...], ...]}."""


def _tokens_text(templates: Sequence[Template]) -> str:
    return " ".join(str(t) for t in templates) or "-"


def domain_text() -> str:
    """The domain knowledge: one line per action of the action table (arguments, preconditions, effects)."""
    lines = ["Domain actions ([name, args]: the tokens it needs, adds and deletes):"]
    for action, schema in ACTION_TABLE.items():
        names = [r.name for r in schema.roles if r.source in (RoleSource.TARGET, RoleSource.PARAM)]
        implicit = [f"{r.name} = {'the part it rests on' if r.source is RoleSource.SUPPORT else 'the held part'}"
                    for r in schema.roles if r.source not in (RoleSource.TARGET, RoleSource.PARAM)]
        head = "[" + ", ".join([json.dumps(action.value), *names]) + "]"
        where = f" ({'; '.join(implicit)})" if implicit else ""
        lines.append(f"{head}{where}: needs {_tokens_text(schema.pre)}; adds {_tokens_text(schema.add)}; "
                     f"deletes {_tokens_text(schema.delete)}")
    return "\n".join(lines)


@dataclass(frozen=True)
class Problem:
    """What the model is asked to plan: the pairs, the perceived state and the parts the prompt shows."""

    pairs: tuple[Pair, ...]
    state: State
    kinds: dict[str, PartKind]
    parts: tuple[str, ...]
    """The relevant part ids, in a stable order (pairs first, then blockers and the held part)."""
    labels: dict[str, str]
    """Part id -> ``circle peg 10.0mm``-style description (perceived shape, kind, size)."""


def relevant_parts(pairs: Sequence[Pair], state: State) -> list[str]:
    """The pairs' parts, every part resting on one of them (recursively) and the held part, in that order."""
    out: list[str] = list(dict.fromkeys(x for p in pairs for x in (p.male, p.female)))
    on = sorted((t.args[0], t.args[1]) for t in state if t.key == "on")
    held = sorted(t.args[0] for t in state if t.key == "holding")
    grew = True
    while grew:  # a fixed point: stacks of any height
        grew = False
        for upper, lower in on:
            if lower in out and upper not in out:
                out.append(upper)
                grew = True
    out.extend(h for h in held if h not in out)
    return out


def build_problem(observation: Observation, pairs: Sequence[Pair]) -> Problem:
    """The :class:`Problem` of ``pairs`` on what perception reported (never the scene)."""
    state = perceived_state(observation)
    parts = relevant_parts(pairs, state)
    labels: dict[str, str] = {}
    for inst in observation.instances:
        if inst.id not in parts:
            continue
        part = perceived_part(inst)
        shape = part.shape.value.replace("_", " ")
        name = shape if shape.endswith(part.kind.value) else f"{shape} {part.kind.value}"
        size = f" {inst.size_mm:.1f}mm" if inst.size_mm is not None else ""
        labels[inst.id] = f"{name}{size}"
    return Problem(tuple(pairs), state, perceived_kinds(observation), tuple(parts), labels)


def render_problem(problem: Problem) -> str:
    """``target:`` and the kios-style ``initial_state`` (objects, constraints, relations) as compact lines."""
    shown = set(problem.parts)
    target = " ".join(str(tok("inserted", p.male, p.female)) for p in problem.pairs)
    lines = [f"target: {target}", "initial_state:", "objects:"]
    for part in problem.parts:
        props = sorted(t.key for t in problem.state if len(t.args) == 1 and t.args[0] == part and t.key != "holding")
        lines.append(f"- {part}: {problem.labels.get(part, problem.kinds[part].value)}; {' '.join(props) or '-'}")
    constraints = [str(tok("fits", p.male, p.female)) for p in problem.pairs
                   if tok("fits", p.male, p.female) in problem.state]
    relations = sorted(str(t) for t in problem.state
                       if t.key != "fits" and (len(t.args) != 1 or t.key == "holding") and set(t.args) <= shown)
    lines.append(f"constraints: {' '.join(constraints) or '-'}")
    lines.append(f"relations: {' '.join(relations) or '-'}")
    return "\n".join(lines)


def sequence_json(steps: Sequence[PlanStep]) -> str:
    """A plan as the model is asked to write it: ``{"action_sequence": [["localize", "hole01"], ...]}``."""
    return json.dumps({SEQUENCE_KEY: [step_to_compact(s) for s in steps]}, separators=(",", ":"))


def example_text(problem_text: str, plan: str) -> str:
    """One worked example in the prompt's INPUT/OUTPUT layout."""
    return f"INPUT:\n{problem_text}\nfeedback: {NO_FEEDBACK}\n{PLAN_CUE}{plan}\n"


@functools.cache
def load_examples() -> tuple[str, ...]:
    """The committed worked examples as prompt text (read once: a pure function of package data)."""
    path = resources.files("pegboard").joinpath(*EXAMPLES_FILE)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        return tuple(example_text(e["problem"], e["plan"]) for e in doc["examples"])
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise RuntimeError(f"{'/'.join(EXAMPLES_FILE)} in the pegboard package is missing or malformed ({err}); "
                           "regenerate it with 'python -m pegboard.baselines.llm_bt_examples'") from err


def prompt_prefix(examples: Sequence[str]) -> str:
    """The fixed part of every prompt of a scene (role, task, domain, examples): llama.cpp reuses its KV cache."""
    shown = "".join(f"Example {i}:\n{text}" for i, text in enumerate(examples, start=1))
    return f"{ROLE}\n{TASK}\n\n{domain_text()}\n\n{shown}\nNow the problem.\n"


def render_feedback(fail: Sequence[str]) -> str:
    """The ``feedback:`` block: the FAIL: lines of the last round, truncated (see the module docstring)."""
    if not fail:
        return f"feedback: {NO_FEEDBACK}"
    lines = [f if len(f) <= MAX_FEEDBACK_LINE_CHARS else f[: MAX_FEEDBACK_LINE_CHARS - 3] + "..."
             for f in fail[:MAX_FEEDBACK_LINES]]
    if len(fail) > MAX_FEEDBACK_LINES:
        lines.append(f"... and {len(fail) - MAX_FEEDBACK_LINES} more FAIL lines")
    return "feedback: your last action sequence failed the simulation:\n" + "\n".join(lines)


def build_prompt(prefix: str, problem_text: str, fail: Sequence[str]) -> str:
    """Prefix + the problem + the feedback + the answer cue."""
    return f"{prefix}INPUT:\n{problem_text}\n{render_feedback(fail)}\n{PLAN_CUE}"


def estimate_tokens(text: str) -> int:
    """An upper estimate of ``text``'s token count (see :data:`CHARS_PER_TOKEN`)."""
    return math.ceil(len(text) / CHARS_PER_TOKEN)


def answer_budget(n_pairs: int) -> tuple[int, int]:
    """(max steps, max new tokens) for a problem of ``n_pairs`` pairs."""
    steps = MAX_STEPS_PER_PAIR * max(1, n_pairs)
    return steps, ANSWER_OVERHEAD_TOKENS + TOKENS_PER_STEP * steps


def _worst_feedback() -> str:
    return render_feedback(["F" * MAX_FEEDBACK_LINE_CHARS] * (MAX_FEEDBACK_LINES + 1))


def fit_examples(problem_text: str, max_tokens: int, examples: Sequence[str],
                 context_tokens: int = CONTEXT_TOKENS) -> tuple[str, ...]:
    """The longest leading run of ``examples`` whose prompt, with the longest feedback, leaves ``max_tokens``."""
    chosen = list(examples)
    while chosen:
        prompt = build_prompt(prompt_prefix(chosen), problem_text, []) + _worst_feedback()
        if estimate_tokens(prompt) + max_tokens <= context_tokens:
            break
        chosen.pop()
    return tuple(chosen)


def output_schema(problem: Problem, max_steps: int) -> dict[str, Any]:
    """JSON schema of the answer: ``action_sequence`` of typed compact steps over the relevant parts."""
    variants: list[dict[str, Any]] = []
    for action, schema in ACTION_TABLE.items():
        slots: list[dict[str, Any]] = [{"const": action.value}]
        for role in schema.roles:
            if role.source not in (RoleSource.TARGET, RoleSource.PARAM):
                continue
            allowed = [p for p in problem.parts if problem.kinds.get(p) in role.kinds]
            if not allowed:
                break  # no relevant part can fill this role: the action cannot be written at all
            slots.append({"enum": allowed})
        else:
            variants.append({"type": "array", "prefixItems": slots, "items": False,
                             "minItems": len(slots), "maxItems": len(slots)})
    return {
        "type": "object",
        "properties": {SEQUENCE_KEY: {"type": "array", "items": {"anyOf": variants},
                                      "minItems": 1, "maxItems": max_steps}},
        "required": [SEQUENCE_KEY],
        "additionalProperties": False,
    }


def parse_sequence(text: str, known_parts: set[str]) -> ParsedPlan:
    """The answer's steps (ids ``v1..vn``); problems become FAIL: lines, never exceptions."""
    try:
        data = json.loads(text.strip())
    except json.JSONDecodeError:
        return parse_plan(text, known_parts)  # its FAIL: line says where the JSON broke
    if isinstance(data, dict):
        if SEQUENCE_KEY not in data:
            return ParsedPlan(fail=[f'{FAIL_MALFORMED}: expected {{"{SEQUENCE_KEY}": [[action, arg, ...], ...]}}'])
        data = data[SEQUENCE_KEY]
    if not isinstance(data, list):
        return ParsedPlan(fail=[f"{FAIL_MALFORMED}: {SEQUENCE_KEY} must be a list of [action, arg, ...] steps"])
    # A bare list has no edges: the sequence is the order.
    return parse_plan(json.dumps(data), known_parts)


def _label(step: PlanStep) -> str:
    return f"step {step.id} {step.describe()}"


def dry_run_fail(steps: Sequence[PlanStep], pairs: Sequence[Pair], state: State,
                 kinds: dict[str, PartKind]) -> list[str]:
    """FAIL: lines of ``steps`` run from the perceived ``state``: unmet preconditions, ungroundable steps, and
    every pair whose goal is false at the end. Empty when the plan passes."""
    if not steps:
        return [f"{FAIL_MALFORMED}: the action sequence has no steps"]
    trace = simulate(steps, state, kinds)
    fail: list[str] = []
    for outcome in trace:
        message = ACTION_TABLE[outcome.step.action].fail_message
        if outcome.error:
            fail.append(f"{message}: {_label(outcome.step)}: {outcome.error.split(': ', 1)[-1]}")
        elif outcome.missing:
            fail.append(f"{message}: {_label(outcome.step)} missing {', '.join(outcome.missing)}")
    final = trace.final_state
    for pair in pairs:
        goal = tok("inserted", pair.male, pair.female)
        if goal not in final:
            fail.append(f"{FAIL_GOAL}: {goal} is false at the end; insert {pair.male} into {pair.female}")
    return fail


def to_global_plan(scene_id: str, steps: Sequence[PlanStep], pairs: Sequence[Pair]) -> GlobalPlan:
    """The accepted sequence as a GlobalPlan, gids ``<pair_id>::<n>`` (n counts each pair's steps from 1).

    A step belongs to the pair of the next insert that involves its parts, else to the pair of the next insert
    (a release or a remove made for it), else to the last pair (the oracle's attribution rule)."""
    counters: dict[str, int] = {}
    out: list[GlobalStep] = []
    for step, owner in zip(steps, attribute_steps(steps, list(pairs)), strict=True):
        counters[owner] = counters.get(owner, 0) + 1
        node = step.model_copy(update={"id": str(counters[owner])})
        out.append(GlobalStep(gid=f"{owner}::{node.id}", pair_id=owner, step=node))
    return GlobalPlan(scene_id=scene_id, planner=PLANNER_NAME, steps=out)


def plan_llm_bt(
    observation: Observation,
    instruction: str,
    *,
    llm: LLMBackend | None = None,
    max_rounds: int = MAX_ROUNDS,
    seed: int = 0,
) -> tuple[GlobalPlan | None, dict[str, Any]]:
    """Baseline C3 (see the module docstring): (the accepted plan in perception's ids or None, info).

    ``llm`` defaults to :func:`pegboard.llm.make_llm` (the configured backend in its response cache, in
    ``$PEGBOARD_LLM_CACHE_MODE``). ``info`` is JSON-serialisable: ``rounds`` (rounds used), ``accepted``
    (the dry run on the perceived state passed), ``llm_calls``, ``fail`` (the FAIL: lines of every rejected
    round, one list per round), ``examples`` (few-shot examples that fitted the context), ``max_tokens``,
    ``prompt_tokens`` (per call, as the backend reported them), ``cached`` (calls served from the cache),
    ``responses`` (raw answers) and ``failure`` (:data:`FAIL_ROUNDS` when no round passed).

    Raises :class:`~pegboard.planning.decompose.pairs.PairSelectionError` (a ValueError) for an instruction
    that selects nothing, :class:`~pegboard.llm.LLMUnavailableError` when the backend cannot be reached (or a
    replay misses the cache), and ``ValueError`` for ``max_rounds < 1``.
    """
    if max_rounds < 1:
        raise ValueError(f"plan_llm_bt: max_rounds must be at least 1, got {max_rounds}")
    backend = llm if llm is not None else make_llm()
    pairs = select_pairs(observation, instruction)
    problem = build_problem(observation, pairs)
    problem_text = render_problem(problem)
    max_steps, max_tokens = answer_budget(len(pairs))
    examples = fit_examples(problem_text, max_tokens, load_examples())
    prefix = prompt_prefix(examples)
    schema = output_schema(problem, max_steps)
    known = set(problem.kinds)
    info: dict[str, Any] = {
        "planner": PLANNER_NAME, "pairs": [p.id for p in pairs], "examples": len(examples),
        "max_tokens": max_tokens, "rounds": 0, "accepted": False, "llm_calls": 0, "cached": 0,
        "prompt_tokens": [], "responses": [], "fail": [], "failure": None,
    }
    fail: list[str] = []
    for k in range(1, max_rounds + 1):
        info["rounds"] = k
        prompt = build_prompt(prefix, problem_text, fail)
        info["llm_calls"] += 1
        try:
            completion = backend.complete(
                prompt, json_schema=schema, max_tokens=max_tokens,
                temperature=FIRST_TEMPERATURE if k == 1 else RETRY_TEMPERATURE,
                seed=seed + k - 1, stop=STOP_SEQUENCES,
            )
        except LLMUnavailableError:
            raise
        except LLMError as err:
            fail = [f"{FAIL_MALFORMED}: the language model failed: {err}"]
            info["responses"].append(None)
            info["fail"].append(fail)
            continue
        info["prompt_tokens"].append(completion.prompt_tokens)
        info["cached"] += int(completion.cached)
        info["responses"].append(completion.text)
        parsed = parse_sequence(completion.text, known)
        fail = list(parsed.fail) or dry_run_fail(parsed.steps, pairs, problem.state, problem.kinds)
        if not fail:
            info["accepted"] = True
            logger.info("%s: C3 plan accepted in round %d", observation.scene_id, k)
            return to_global_plan(observation.scene_id, parsed.steps, pairs), info
        info["fail"].append(fail)
        logger.debug("%s: C3 round %d rejected: %s", observation.scene_id, k, "; ".join(fail))
    info["failure"] = FAIL_ROUNDS
    return None, info


__all__ = [
    "FAIL_ROUNDS", "MAX_ROUNDS", "PLANNER_NAME", "Problem", "answer_budget", "build_problem", "build_prompt",
    "domain_text", "dry_run_fail", "fit_examples", "load_examples", "output_schema", "parse_sequence",
    "plan_llm_bt", "prompt_prefix", "relevant_parts", "render_feedback", "render_problem", "sequence_json",
    "to_global_plan",
]
