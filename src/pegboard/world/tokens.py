"""Symbolic tokens: ground atoms such as ``holding(peg_1)`` or ``gripper_free``.

A world state is a frozenset of tokens that are true (closed-world: anything absent is false).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

TOKEN_ARITY: dict[str, int] = {
    "localized": 1,  # the part's pose in the workspace is known (cleared by picking it up: it moves)
    "holding": 1,  # the gripper holds the part
    "gripper_free": 0,  # the gripper holds nothing
    "clear": 1,  # nothing rests on / occludes the part
    "on": 2,  # on(upper, lower): upper rests on or occludes lower
    "aligned": 1,  # the female's in-plane rotation matches the held part (always true for circles/shafts)
    "misaligned": 1,  # complement of aligned for rotated non-circular holes (keeps preconditions positive)
    "movable": 1,  # the part can be picked (pegs and unmounted gears)
    "fixed": 1,  # the part is fixed to the board (fixtures, shafts, mounted gears)
    "fits": 2,  # fits(male, female): static geometric compatibility
    "inserted": 2,  # inserted(male, female): the pair is assembled (a gear mounted on a shaft/hub too)
}
"""Every token key and its arity. The action table may use only these."""

_TOKEN_RE = re.compile(r"^\s*([a-z_]+)\s*(?:\(\s*([^()]*?)\s*\))?\s*$")


@dataclass(frozen=True, order=True)
class Token:
    """A ground atom: a key from :data:`TOKEN_ARITY` and its part-id arguments."""

    key: str
    args: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.key not in TOKEN_ARITY:
            raise ValueError(f"unknown token key {self.key!r}")
        if len(self.args) != TOKEN_ARITY[self.key]:
            raise ValueError(f"token {self.key} takes {TOKEN_ARITY[self.key]} arguments, got {len(self.args)}")

    def __str__(self) -> str:
        return self.key if not self.args else f"{self.key}({','.join(self.args)})"

    @classmethod
    def parse(cls, text: str) -> Token:
        """Parse ``key`` or ``key(a,b)``; raises ``ValueError`` naming the text on bad input."""
        match = _TOKEN_RE.match(text)
        if not match:
            raise ValueError(f"not a token: {text!r}")
        key, inner = match.group(1), match.group(2)
        args = tuple(a.strip() for a in inner.split(",")) if inner else ()
        return cls(key, args)


State = frozenset[Token]
"""A symbolic world state: the set of true tokens."""


def tok(key: str, *args: str) -> Token:
    """Shorthand constructor: ``tok("holding", "peg_1")``."""
    return Token(key, tuple(args))
