"""Parse a model's plan text into plan steps, turning every kind of malformed output into ``FAIL:`` lines.

Accepted shapes (the first is what the prompt and schema ask for; the others are what chat models tend to
write when no grammar constrains them):

- ``{"steps": [["localize", "hole_1"], ["insert", "peg_1", "hole_1"], ...]}``
- ``{"steps": [{"action": "insert", "target": "peg_1", "into": "hole_1"}, ...], "edges": [[1, 2], ...]}``
- a bare JSON list of either step form, or JSON wrapped in a Markdown code fence.

Steps get ids ``v1..vn`` in output order. Optional ``edges`` (1-based step numbers or ids) make a DAG; an
edge set with a cycle, or an unknown action or part id, is reported, never raised.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from typing import Any

from pegboard.model import ActionName, LocalPlan, PlanStep
from pegboard.planning.decompose.prompt import PLAN_KEY, role_params

FAIL_MALFORMED = "FAIL: Output malformed"
FAIL_INVALID = "FAIL: Invalid parameters"
"""Table II's parameter-check message (also the localize check's message in the action table)."""

_FENCE_RE = re.compile(r"```(?:json)?\s*(.*?)```", re.DOTALL)


@dataclass
class ParsedPlan:
    """The steps and explicit edges read from a model's text, and the FAIL: lines parsing produced."""

    steps: list[PlanStep] = field(default_factory=list)
    edges: list[tuple[str, str]] = field(default_factory=list)
    fail: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Parsed without problems."""
        return not self.fail and bool(self.steps)


def _load_json(text: str) -> tuple[Any, str | None]:
    stripped = text.strip()
    fenced = _FENCE_RE.search(stripped)
    if fenced:
        stripped = fenced.group(1).strip()
    try:
        return json.loads(stripped), None
    except json.JSONDecodeError as err:
        # A model may add prose after the JSON: take the longest JSON value at the first bracket.
        start = min((i for i in (stripped.find("{"), stripped.find("[")) if i >= 0), default=-1)
        if start >= 0:
            try:
                value, _ = json.JSONDecoder().raw_decode(stripped[start:])
                return value, None
            except json.JSONDecodeError:
                pass
        return None, f"{FAIL_MALFORMED}: not valid JSON ({err.msg} at char {err.pos}); answer with one JSON object"


def _step(raw: Any, index: int, known: set[str]) -> tuple[PlanStep | None, str | None]:
    where = f"step v{index}"
    if isinstance(raw, dict):
        action_raw = raw.get("action", raw.get("a"))
        items = [action_raw, raw.get("target", raw.get("part"))]
        extra = {k: v for k, v in raw.items() if k not in ("action", "a", "target", "part")}
    elif isinstance(raw, list) and raw:
        action_raw, items, extra = raw[0], list(raw), {}
    else:
        return None, f"{FAIL_MALFORMED}: {where} must be [action, part, ...], got {json.dumps(raw)[:60]}"
    try:
        action = ActionName(str(action_raw).strip().lower())
    except ValueError:
        allowed = ", ".join(a.value for a in ActionName)
        return None, f"{FAIL_INVALID}: {where}: unknown action {action_raw!r} (use one of {allowed})"
    slots = role_params(action)
    if isinstance(raw, list):
        args = items[1:]
        if len(args) != len(slots):
            want = ", ".join(slots)
            return None, f"{FAIL_INVALID}: {where}: {action.value} takes {len(slots)} part(s) ({want}), got {len(args)}"
        values = dict(zip(slots, args, strict=True))
    else:
        values = {"target": items[1], **{s: extra.get(s) for s in slots[1:]}}
        missing = [s for s, v in values.items() if v is None]
        if missing:
            return None, f"{FAIL_INVALID}: {where}: {action.value} is missing {', '.join(missing)}"
    names: dict[str, str] = {}
    for slot, value in values.items():
        if not isinstance(value, str) or value not in known:
            return None, f"{FAIL_INVALID}: {where}: {slot} {value!r} is not a part in this scene"
        names[slot] = value
    params: dict[str, str | float | int | bool | list[float]] = {s: names[s] for s in slots[1:]}
    return PlanStep(id=f"v{index}", action=action, target=names["target"], params=params), None


def _edges(raw: Any, ids: list[str]) -> tuple[list[tuple[str, str]], str | None]:
    if not isinstance(raw, list):
        return [], f"{FAIL_MALFORMED}: edges must be a list of [from, to] pairs"
    out: list[tuple[str, str]] = []
    for edge in raw:
        if not (isinstance(edge, list) and len(edge) == 2):
            return [], f"{FAIL_MALFORMED}: edge {json.dumps(edge)[:40]} is not [from, to]"
        ends: list[str] = []
        for end in edge:
            node = f"v{end}" if isinstance(end, int) else str(end)
            if node not in ids:
                return [], f"{FAIL_INVALID}: edge {json.dumps(edge)} names unknown step {end!r}"
            ends.append(node)
        out.append((ends[0], ends[1]))
    return out, None


def parse_plan(text: str, known_parts: set[str], *, pair_id: str = "pair") -> ParsedPlan:
    """Parse ``text``; problems become ``FAIL:`` lines in the result (this function never raises on input)."""
    result = ParsedPlan()
    data, error = _load_json(text)
    if error:
        result.fail.append(error)
        return result
    raw_steps: Any
    raw_edges: Any = None
    if isinstance(data, dict):
        raw_steps = data.get(PLAN_KEY, data.get("plan"))
        raw_edges = data.get("edges")
    else:
        raw_steps = data
    if not isinstance(raw_steps, list):
        result.fail.append(f'{FAIL_MALFORMED}: expected {{"{PLAN_KEY}": [[action, part, ...], ...]}}')
        return result
    if not raw_steps:
        result.fail.append(f"{FAIL_MALFORMED}: the plan has no steps")
        return result
    for index, raw in enumerate(raw_steps, start=1):
        step, problem = _step(raw, index, known_parts)
        if problem:
            result.fail.append(problem)
        elif step is not None:
            result.steps.append(step)
    if result.fail:
        return result
    if raw_edges is not None:
        edges, problem = _edges(raw_edges, [s.id for s in result.steps])
        if problem:
            result.fail.append(problem)
            return result
        try:
            LocalPlan(pair_id=pair_id, nodes=result.steps, edges=edges)
        except ValueError as err:
            detail = str(err).split("\n")[-1].strip() if "cycle" not in str(err) else _cycle_text(str(err))
            result.fail.append(f"{FAIL_MALFORMED}: the step graph is not a DAG: {detail}")
            return result
        result.edges = edges
    return result


def _cycle_text(message: str) -> str:
    match = re.search(r"cycle [^\n\[]*", message)
    return match.group(0).strip() if match else message
