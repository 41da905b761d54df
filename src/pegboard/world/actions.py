"""The action table: preconditions and effects of every action, written once, as data.

Everything that reasons about actions reads this table: the dry-run checker, the oracle planner, the
rule-based sanity checks, TOPO's Pre/Eff extraction, the PDDL/HTN baselines' domain and the behaviour-tree
preconditions. Do not restate these semantics anywhere else; derive from :data:`ACTION_TABLE`.

Each action has *roles* (variables) bound either from the plan step (its ``target`` or a named param that
holds a part id) or from the current state (the part the target rests on, the part in the gripper).
Preconditions, add and delete lists are token templates over those roles. A template that mentions an
optional role left unbound is skipped (e.g. picking a part that rests on nothing clears nothing).
Preconditions are all positive; negation is expressed with complementary tokens (aligned/misaligned).

``clear`` is *guarded*: an add of ``clear(y)`` takes effect only when, after the action's deletes, nothing else
still rests on y (``on(_, y)``) or is inserted in it (``inserted(_, y)``). Picking one of two parts stacked on
a hole therefore leaves the hole blocked. The guard is the one conditional effect of the domain; it is
evaluated by :func:`ground` against the state the step is grounded in, so a :class:`GroundAction` is still a
plain STRIPS action (the PDDL encoding writes it as a ``when`` effect over ``forall``).

``localized`` is consumed by motion: every action that moves a part (pick, release, remove of the blocker,
insert of the male) deletes that part's ``localized`` token, so a moved part must be looked at again.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from collections.abc import Set as AbstractSet
from dataclasses import dataclass
from enum import Enum

from pegboard.model import ActionName, PartKind, PlanStep
from pegboard.world.tokens import TOKEN_ARITY, State, Token


class RoleSource(str, Enum):
    """Where a role's part id comes from when an action is grounded."""

    TARGET = "target"
    """The step's ``target`` field."""
    PARAM = "param"
    """A step param whose value is a part id (the role's ``param`` name)."""
    SUPPORT = "support"
    """The part the target rests on in the current state (``on(target, s)``), if any."""
    HELD = "held"
    """The part in the gripper in the current state, if any."""


@dataclass(frozen=True)
class Role:
    """One variable of an action schema."""

    name: str
    source: RoleSource
    kinds: frozenset[PartKind]
    param: str | None = None
    required: bool = True


@dataclass(frozen=True)
class Template:
    """A token with role names in place of part ids, e.g. ``holding(m)``."""

    key: str
    roles: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if TOKEN_ARITY.get(self.key) != len(self.roles):
            raise ValueError(f"template {self.key}{self.roles} does not match the token table")

    def ground(self, binding: dict[str, str | None]) -> Token | None:
        """The token for this binding, or None when a role is unbound (optional role absent)."""
        args = [binding.get(r) for r in self.roles]
        if any(a is None for a in args):
            return None
        return Token(self.key, tuple(a for a in args if a is not None))

    def __str__(self) -> str:
        return self.key if not self.roles else f"{self.key}({','.join(self.roles)})"


def _t(text: str) -> Template:
    token = Token.parse(text)
    return Template(token.key, token.args)


@dataclass(frozen=True)
class ActionSchema:
    """Preconditions and effects of one action, plus the dry-run message of the paper's Table II."""

    name: ActionName
    roles: tuple[Role, ...]
    pre: tuple[Template, ...]
    add: tuple[Template, ...]
    delete: tuple[Template, ...]
    fail_message: str
    description: str

    def role(self, name: str) -> Role:
        """Look up a role by name."""
        for r in self.roles:
            if r.name == name:
                return r
        raise KeyError(f"action {self.name.value} has no role {name!r}")


_MOVABLE = frozenset({PartKind.PEG, PartKind.GEAR})
_PLACED = frozenset({PartKind.PEG, PartKind.GEAR, PartKind.HOLE, PartKind.SHAFT})
_FEMALE = frozenset({PartKind.HOLE, PartKind.SHAFT, PartKind.GEAR})


def _schema(
    name: ActionName, roles: tuple[Role, ...], pre: str, add: str, delete: str, fail: str, description: str
) -> ActionSchema:
    split = lambda s: tuple(_t(x) for x in s.split()) if s else ()  # noqa: E731
    schema = ActionSchema(name, roles, split(pre), split(add), split(delete), fail, description)
    names = {r.name for r in roles}
    for tpl in (*schema.pre, *schema.add, *schema.delete):
        unknown = set(tpl.roles) - names
        if unknown:
            raise ValueError(f"{name.value}: template {tpl} uses unknown roles {unknown}")
    return schema


ACTION_TABLE: dict[ActionName, ActionSchema] = {
    s.name: s
    for s in (
        _schema(
            ActionName.LOCALIZE,
            (Role("x", RoleSource.TARGET, _PLACED),),
            pre="",
            add="localized(x)",
            delete="",
            fail="FAIL: Invalid parameters",
            description="Visually servo the wrist camera onto x and record its pose.",
        ),
        _schema(
            ActionName.PICK,
            (
                Role("x", RoleSource.TARGET, _MOVABLE),
                Role("s", RoleSource.SUPPORT, frozenset(PartKind) - {PartKind.GRIPPER}, required=False),
            ),
            pre="localized(x) gripper_free clear(x) movable(x)",
            add="holding(x) clear(s)",
            delete="gripper_free localized(x) on(x,s)",
            fail="FAIL: Preconditions unmet",
            description="Grasp x; if x rested on s, s becomes clear. x's recorded pose is consumed.",
        ),
        _schema(
            ActionName.INSERT,
            (
                Role("m", RoleSource.TARGET, _MOVABLE),
                Role("f", RoleSource.PARAM, _FEMALE, param="into"),
            ),
            pre="holding(m) localized(f) clear(f) fixed(f) aligned(f) fits(m,f)",
            add="inserted(m,f) fixed(m) gripper_free",
            delete="holding(m) movable(m) clear(f) localized(m)",
            fail="FAIL: Insert preconditions unmet",
            description="Insert the held male m into (or mount it onto) the female f, then open.",
        ),
        _schema(
            ActionName.RELEASE,
            (Role("x", RoleSource.TARGET, _MOVABLE),),
            pre="holding(x)",
            add="gripper_free",
            delete="holding(x) localized(x)",
            fail="FAIL: Release invalid/wasteful",
            description="Place the held part x in a free zone of the table and open; x's pose is unknown again.",
        ),
        _schema(
            ActionName.REMOVE,
            (
                Role("x", RoleSource.TARGET, _PLACED),
                Role("b", RoleSource.PARAM, _MOVABLE, param="blocker"),
            ),
            pre="gripper_free on(b,x) clear(b) movable(b)",
            add="clear(x)",
            delete="on(b,x) localized(b)",
            fail="FAIL: Remove preconditions unmet",
            description=(
                "Clear x by moving its blocker b away (localize, pick, release of b); b's pose is unknown again."
            ),
        ),
        _schema(
            ActionName.ALIGN,
            (
                Role("f", RoleSource.TARGET, frozenset({PartKind.HOLE})),
                Role("m", RoleSource.HELD, _MOVABLE),
            ),
            pre="holding(m) localized(f) misaligned(f) fits(m,f)",
            add="aligned(f)",
            delete="misaligned(f)",
            fail="FAIL: Alignment sequence error",
            description="Rotate the held part m by the minimal angle that matches hole f's symmetry.",
        ),
    )
}
"""The one source of truth for action semantics."""


class GroundingError(ValueError):
    """A step cannot be grounded: unknown part, wrong kind of part for a role, missing role param."""


def held_part(state: StateLike) -> str | None:
    """The part the gripper holds in ``state``, if any.

    A dry run is optimistic (a step with unmet preconditions still applies its effects), so a wrong plan can
    reach a state with two ``holding`` tokens; the smallest id is returned then, never whichever one set
    iteration (string hashing, randomised per process) happens to yield first, so that FAIL/GUIDE lines, the
    prompts built from them and their response-cache keys are the same in every process.
    """
    if isinstance(state, LiveState):
        return state.held_part()
    return min((t.args[0] for t in state if t.key == "holding"), default=None)


def support_of(state: StateLike, part: str) -> str | None:
    """The part ``part`` rests on in ``state``, if any (the smallest id if an optimistic state has several)."""
    if isinstance(state, LiveState):
        return state.support_of(part)
    return min((t.args[1] for t in state if t.key == "on" and t.args[0] == part), default=None)


@dataclass(frozen=True)
class GroundAction:
    """An action schema with its roles bound to part ids, and its ground pre/add/delete sets."""

    name: ActionName
    binding: tuple[tuple[str, str | None], ...]
    pre: frozenset[Token]
    add: frozenset[Token]
    delete: frozenset[Token]
    unbound_required: tuple[str, ...] = ()

    def missing(self, state: StateLike) -> list[str]:
        """Preconditions false in ``state``, as strings; an unbound required role shows as ``key(?)``."""
        # Membership tests only (no set difference), so this costs O(|pre|) on a frozenset and a LiveState.
        out = sorted(str(t) for t in self.pre if t not in state)
        bound = dict(self.binding)
        for tpl in ACTION_TABLE[self.name].pre:
            if any(r in self.unbound_required for r in tpl.roles):
                out.append(f"{tpl.key}({','.join(bound.get(r) or '?' for r in tpl.roles)})")
        return out

    def apply(self, state: State) -> State:
        """STRIPS successor: (state - delete) | add, as a new frozen state. Does not check preconditions.

        This copies ``state``; a long dry run applies actions in place instead (:meth:`LiveState.apply`).
        """
        # frozenset() of a frozenset is the same object (no copy); it keeps the result frozen for a plain set.
        return frozenset((state - self.delete) | self.add)


def ground(step: PlanStep, state: StateLike, kinds: dict[str, PartKind]) -> GroundAction:
    """Bind a plan step's roles against ``state``; ``kinds`` maps every known part id to its kind.

    ``state`` may be a frozen :data:`State` or a :class:`LiveState`; on a LiveState grounding reads its indexes
    and costs O(size of the action), independent of the size of the state.

    Raises :class:`GroundingError` naming the step and role when a part id is unknown, of the wrong kind,
    or a required role param is missing.
    """
    schema = ACTION_TABLE[step.action]
    binding: dict[str, str | None] = {}
    unbound: list[str] = []
    for role in schema.roles:
        value: str | None
        if role.source is RoleSource.TARGET:
            value = step.target
        elif role.source is RoleSource.PARAM:
            raw = step.params.get(role.param or role.name)
            if raw is None:
                raise GroundingError(f"{step.describe()}: missing param {role.param!r} (a part id)")
            if not isinstance(raw, str):
                raise GroundingError(f"{step.describe()}: param {role.param!r} must be a part id string")
            value = raw
        elif role.source is RoleSource.SUPPORT:
            value = support_of(state, step.target)
        else:
            value = held_part(state)
        if value is not None:
            if value not in kinds:
                raise GroundingError(f"{step.describe()}: unknown part id {value!r}")
            if kinds[value] not in role.kinds:
                allowed = "/".join(sorted(k.value for k in role.kinds))
                raise GroundingError(
                    f"{step.describe()}: role {role.name} must be a {allowed}, {value!r} is a {kinds[value].value}"
                )
        elif role.required:
            unbound.append(role.name)
        binding[role.name] = value

    def ground_all(templates: tuple[Template, ...]) -> frozenset[Token]:
        return frozenset(t for t in (tpl.ground(binding) for tpl in templates) if t is not None)

    delete = ground_all(schema.delete)
    # The guard on clear (module docstring): covered in the state after the deletes.
    add = frozenset(
        t for t in ground_all(schema.add) if t.key != "clear" or not _covered_after(state, t.args[0], delete)
    )
    return GroundAction(
        name=step.action,
        binding=tuple(binding.items()),
        pre=ground_all(schema.pre),
        add=add,
        delete=delete,
        unbound_required=tuple(unbound),
    )


COVERING_KEYS: frozenset[str] = frozenset({"on", "inserted"})
"""Binary tokens whose second argument is covered by the first: ``clear(y)`` is false while one holds."""


def covered(state: StateLike, part: str) -> bool:
    """Whether anything rests on or is inserted in ``part`` in ``state`` (the guard on adding ``clear``)."""
    return _covered_after(state, part, frozenset())


def _covered_after(state: StateLike, part: str, delete: frozenset[Token]) -> bool:
    """Whether ``part`` is covered in ``state - delete``, without building that set."""
    if isinstance(state, LiveState):
        return any(t not in delete for t in state.coverers(part))
    return any(t.key in COVERING_KEYS and t.args[1] == part and t not in delete for t in state)


@dataclass(frozen=True)
class Delta:
    """What one applied action changed: the tokens it made true and the tokens it made false.

    Only real changes: ``added`` were false before, ``removed`` were true before and are false after.
    """

    added: frozenset[Token]
    removed: frozenset[Token]


class LiveState(AbstractSet[Token]):
    """A mutable world state with the indexes that grounding reads, for long dry runs.

    A frozen :data:`State` must be copied to apply an action, and :func:`ground` scans it for the held part, a
    part's support and the coverers of a part. A LiveState applies an action in place and keeps those three
    lookups indexed, so one step costs O(size of its effects) rather than O(size of the state). It is a
    :class:`~collections.abc.Set` of tokens (``in``, ``<=``, iteration; changed only by :meth:`apply` and
    :meth:`revert`), so :meth:`GroundAction.missing` and goal tests read it like a frozen state; :meth:`freeze`
    returns one.
    """

    __slots__ = ("_tokens", "_held", "_supports", "_coverers")

    def __init__(self, tokens: Iterable[Token] = ()) -> None:
        self._tokens: set[Token] = set(tokens)
        self._held: set[str] = set()
        self._supports: dict[str, set[str]] = {}
        self._coverers: dict[str, set[Token]] = {}
        for token in self._tokens:
            self._index(token)

    def __contains__(self, token: object) -> bool:
        return token in self._tokens

    def __iter__(self) -> Iterator[Token]:
        return iter(self._tokens)

    def __len__(self) -> int:
        return len(self._tokens)

    def __repr__(self) -> str:
        return f"LiveState({sorted(map(str, self._tokens))})"

    def held_part(self) -> str | None:
        """The part in the gripper (the smallest id if an optimistic state holds several); see :func:`held_part`."""
        return min(self._held, default=None)

    def support_of(self, part: str) -> str | None:
        """The part ``part`` rests on (the smallest id if several); see :func:`support_of`."""
        return min(self._supports.get(part, ()), default=None)

    def coverers(self, part: str) -> frozenset[Token]:
        """The covering tokens (:data:`COVERING_KEYS`) whose covered argument is ``part``."""
        return frozenset(self._coverers.get(part, ()))

    def freeze(self) -> State:
        """The current state as a frozen :data:`State` (a copy: O(size of the state))."""
        return frozenset(self._tokens)

    def apply(self, action: GroundAction) -> Delta:
        """Apply ``action``'s STRIPS effects in place, (state - delete) | add; returns what changed.

        Does not check preconditions (like :meth:`GroundAction.apply`).
        """
        removed = frozenset(t for t in action.delete if t in self._tokens and t not in action.add)
        added = frozenset(t for t in action.add if t not in self._tokens)
        for token in removed:
            self._discard(token)
        for token in added:
            self._add(token)
        return Delta(added=added, removed=removed)

    def revert(self, delta: Delta) -> None:
        """Undo a :class:`Delta` returned by :meth:`apply` (the last one applied)."""
        for token in delta.added:
            self._discard(token)
        for token in delta.removed:
            self._add(token)

    def _add(self, token: Token) -> None:
        if token not in self._tokens:
            self._tokens.add(token)
            self._index(token)

    def _index(self, token: Token) -> None:
        if token.key == "holding":
            self._held.add(token.args[0])
        elif token.key in COVERING_KEYS:
            self._coverers.setdefault(token.args[1], set()).add(token)
            if token.key == "on":
                self._supports.setdefault(token.args[0], set()).add(token.args[1])

    def _discard(self, token: Token) -> None:
        if token not in self._tokens:
            return
        self._tokens.discard(token)
        if token.key == "holding":
            self._held.discard(token.args[0])
        elif token.key in COVERING_KEYS:
            self._coverers[token.args[1]].discard(token)
            if token.key == "on":
                self._supports[token.args[0]].discard(token.args[1])


StateLike = State | LiveState
"""What grounding and precondition checks accept: a frozen state or a live one."""


def step_for(action: ActionName, target: str, step_id: str, **roles: str) -> PlanStep:
    """Build a plan step for ``action`` on ``target`` with the action's role params (e.g. ``into=``)."""
    schema = ACTION_TABLE[action]
    allowed = {r.param for r in schema.roles if r.source is RoleSource.PARAM}
    extra = set(roles) - allowed
    if extra:
        raise ValueError(f"{action.value} takes no role params {sorted(extra)}")
    return PlanStep(id=step_id, action=action, target=target, params=dict(roles))
