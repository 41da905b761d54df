"""The symbolic assembly world: tokens, the action table, the dry-run checker and the oracle planner."""

from pegboard.world.actions import ACTION_TABLE, ActionSchema, GroundAction, GroundingError, Role, RoleSource, ground
from pegboard.world.checker import check_global_plan, dry_run, simulate, unknown_references
from pegboard.world.oracle import OracleError, global_plan, local_plan, lower_bound, search
from pegboard.world.perceived import perceived_kinds, perceived_part, perceived_state
from pegboard.world.state import fits, goal_token, initial_state, is_misaligned, part_kinds
from pegboard.world.tokens import TOKEN_ARITY, State, Token, tok

__all__ = [
    "ACTION_TABLE",
    "TOKEN_ARITY",
    "ActionSchema",
    "GroundAction",
    "GroundingError",
    "OracleError",
    "Role",
    "RoleSource",
    "State",
    "Token",
    "check_global_plan",
    "dry_run",
    "fits",
    "global_plan",
    "goal_token",
    "ground",
    "initial_state",
    "is_misaligned",
    "local_plan",
    "lower_bound",
    "part_kinds",
    "search",
    "perceived_kinds",
    "perceived_part",
    "perceived_state",
    "simulate",
    "tok",
    "unknown_references",
]
