"""The paper's execution-morphology metrics of a global plan (VII-B, A4; Figs. 11 and 12).

- *switch rate*: the share of consecutive step pairs of a global plan whose pair changes. A plan that finishes
  one pair before starting the next switches ``pairs - 1`` times; TOPO without its staged strategy interleaves
  the pairs and switches at almost every step;
- *chunk length*: the mean length of a maximal run of consecutive steps of one pair (a plan of ``n`` steps and
  ``s`` switches has ``s + 1`` chunks, so the mean is ``n / (s + 1)``);
- *unmet tokens*: the number of unmet precondition tokens of a plan's dry run on the true scene plus its
  structural errors (an unknown part, a step that cannot be grounded), the same count as Table II's "avg.
  unmet" (:func:`pegboard.evaluation.metrics.scene_metrics`), so the ECDF's mean is that column;
- *failure cells*: every unmet token and structural error of a dry run as (error type, step index), the cells of
  the failure heatmap. The error type of an unmet token is ``action: key`` (the action whose precondition failed
  and the missing token's key, e.g. ``pick: clear``); a structural error is ``action: error``.

Every function here is pure: plans and reports in, numbers out.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

from pegboard.model import CheckReport, GlobalPlan
from pegboard.world.tokens import Token

STRUCTURAL_ERROR = "error"
"""The key of a failure cell for a structural error (a step that could not be grounded)."""

_ERROR_STEP_RE = re.compile(r"^step (\d+) ")
"""The step index at the start of a CheckReport error line (``step 3 (n4): ...``, see world/checker.py)."""


@dataclass(frozen=True)
class PlanMorphology:
    """Switch rate and chunk lengths of one global plan (None where a plan has too few steps to define them)."""

    steps: int
    switches: int
    switch_rate: float | None
    """Switches per transition; None for a plan of fewer than two steps (it has no transition)."""
    chunk_length: float | None
    """Mean run length of one pair's consecutive steps; None for an empty plan."""


def pair_sequence(plan: GlobalPlan) -> list[str]:
    """The pair of every step of a global plan, in execution order."""
    return [step.pair_id for step in plan.steps]


def chunk_lengths(pairs: Sequence[str]) -> list[int]:
    """Lengths of the maximal runs of equal consecutive entries (``a a b a`` -> ``[2, 1, 1]``)."""
    runs: list[int] = []
    for index, pair in enumerate(pairs):
        if index > 0 and pair == pairs[index - 1]:
            runs[-1] += 1
        else:
            runs.append(1)
    return runs


def switch_count(pairs: Sequence[str]) -> int:
    """How many consecutive entries differ (one fewer than the number of chunks; 0 for an empty sequence)."""
    return sum(1 for a, b in zip(pairs, pairs[1:], strict=False) if a != b)


def switch_rate(pairs: Sequence[str]) -> float | None:
    """Switches per transition (``len(pairs) - 1`` transitions); None with fewer than two steps."""
    if len(pairs) < 2:
        return None
    return switch_count(pairs) / (len(pairs) - 1)


def mean_chunk_length(pairs: Sequence[str]) -> float | None:
    """Mean length of the maximal runs of one pair; None for an empty sequence."""
    runs = chunk_lengths(pairs)
    return sum(runs) / len(runs) if runs else None


def plan_morphology(plan: GlobalPlan) -> PlanMorphology:
    """Switch rate and chunk length of a global plan's pair order."""
    pairs = pair_sequence(plan)
    return PlanMorphology(steps=len(pairs), switches=switch_count(pairs), switch_rate=switch_rate(pairs),
                          chunk_length=mean_chunk_length(pairs))


def unmet_tokens(report: CheckReport) -> int:
    """Unmet precondition tokens of a dry run plus its structural errors (Table II's unmet count)."""
    return report.unmet_count + len(report.errors)


def _token_key(text: str) -> str:
    """The key of a token text (``clear(peg_1)`` -> ``clear``); the text itself when it does not parse."""
    try:
        return Token.parse(text).key
    except ValueError:
        return text


def _action_of(step_text: str) -> str:
    """The action of a described step (``pick(peg_1)`` -> ``pick``)."""
    return step_text.split("(", 1)[0].strip()


def failure_cells(report: CheckReport, plan: GlobalPlan | None = None) -> list[tuple[str, int]]:
    """(error type, step index) for every unmet token and structural error of a dry run (see the module
    docstring); ``plan`` (the plan the report is of) names the action of a structural error's step, which the
    error line does not. An error line without a step index is at step -1."""
    cells = [(f"{_action_of(u.step)}: {_token_key(token)}", u.step_index) for u in report.unmet for token in u.missing]
    for line in report.errors:
        match = _ERROR_STEP_RE.match(line)
        index = int(match.group(1)) if match else -1
        action = "step"
        if plan is not None and 0 <= index < len(plan.steps):
            action = plan.steps[index].step.action.value
        cells.append((f"{action}: {STRUCTURAL_ERROR}", index))
    return cells
