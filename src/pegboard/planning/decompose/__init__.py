"""Stage D: LLM local task graphs with the two-stage sanity check and history back-injection (paper IV-B).

Public entry point: :func:`decompose` (``observation, instruction, llm -> list[LocalPlan]``); the detailed
variant :func:`decompose_detailed` also returns world states, attempts and LLM costs.
"""

from pegboard.planning.decompose.loop import LoopConfig, fallback_plan, generate_and_validate
from pegboard.planning.decompose.pairs import PairSelectionError, parse_instruction, select_pairs
from pegboard.planning.decompose.sanity import PairContext, dry_run_check, rule_prune
from pegboard.planning.decompose.stage import decompose, decompose_detailed
from pegboard.planning.decompose.world_state import build_world_state

__all__ = [
    "LoopConfig", "PairContext", "PairSelectionError", "build_world_state", "decompose", "decompose_detailed",
    "dry_run_check", "fallback_plan", "generate_and_validate", "parse_instruction", "rule_prune",
    "select_pairs",
]
