"""Baseline C2: a PDDL model generated from the one action table, solved by Fast Downward, validated by UP.

The domain is *derived* from :data:`pegboard.world.actions.ACTION_TABLE`, never restated: every schema becomes
one unified-planning :class:`~unified_planning.model.InstantaneousAction` whose parameters, preconditions and
effects are read off the schema's roles and token templates, and the PDDL text is written by unified-planning's
:class:`~unified_planning.io.PDDLWriter`. The translation rules:

- one object type ``part``; every non-gripper part (or perceived instance) is an object. A role that admits only
  some part kinds gets a precondition over the static kind predicates ``kind_peg``, ``kind_gear``, ``kind_hole``,
  ``kind_shaft`` (a disjunction when it admits several), so a plan never grounds a role with the wrong kind
  (the dry run calls that a grounding error).
- roles bound from the step (``target``, a named param) are action parameters. A *required* role bound from
  the state (align's held male ``m``) is a parameter too, tied to the state by its binding precondition
  (``holding(m)``). An *optional* state role (pick's support ``s``) becomes a ``forall (?s) (when (on ?x ?s)
  ...)`` effect that carries every template that mentions it (a part rests on at most one part, so this is
  the dry run's binding).
- the guarded ``clear`` (see :mod:`pegboard.world.actions`) is a conditional effect: ``clear(y)`` is added only
  when no covering token (``on(_, y)``, ``inserted(_, y)``) survives the action's own deletes, written as
  ``(when (and (not (exists (?z) (and (on ?z ?y) (not (= ?z ?x))))) (not (exists (?z) (inserted ?z ?y))))
  (clear ?y))`` (an empty exclusion when the action deletes no coverer of y).
- the initial state is the token set itself: the truth's :func:`pegboard.world.state.initial_state` for a
  :class:`~pegboard.model.Scene`, :func:`pegboard.world.perceived.perceived_state` for an
  :class:`~pegboard.model.Observation`. The goal of an Observation is ``inserted(m, f)`` for exactly the pairs
  :func:`pegboard.planning.decompose.pairs.select_pairs` chooses (requested and prerequisite pairs, what C0 plans
  for). The goal of a Scene is its task's goal *class* as the dry run scores it (:mod:`pegboard.world.goals`):
  the disjunction of its concrete readings (which interchangeable twin goes where), so that every plan the
  checker accepts, the oracle's included, is valid here too; prerequisite pairs need no goal of their own, since
  ``insert`` needs ``fixed(f)`` and only mounting the loose female makes it fixed.

Fast Downward's ``astar(lmcut())`` supports neither conditional effects nor the axioms its translator makes of
negated existentials, and unified-planning's own compilers cannot remove a guard that quantifies over parts
without an exponential blow-up, so the optimal engine solves a STRIPS compilation (:func:`ground_model`): the
actions grounded over the model's objects, with the guard and pick's optional support split into action
variants whose preconditions are positive and negative ground literals. It is exact, by two facts read off the
table (see :class:`_Grounder`); its plan is mapped back to the lifted actions and validated against the lifted
problem, so a compilation error would show as a validation failure. ``lama-first`` solves the lifted ADL
problem as written.

The paper-style variant (``variant="paper"``) is the model whose fluents cannot express cross-pair stacking.
It drops exactly:

1. the ``on`` fluent (every ``on(x, y)``). In the generated scenes ``on`` never relates two parts of one pair:
   what rests on a goal part is a distractor or a part of another pair, so these are exactly the cross-pair
   stacking facts. With ``on`` go the templates that mention it: pick's support role ``s`` (its ``forall``
   effect and the ``clear(s)`` it adds) and the whole ``remove`` action, whose precondition ``on(b, x)`` cannot
   be stated (dropping only that precondition would let the model clear anything for free);
2. the guard on ``clear``, i.e. the domain's only conditional effect (with ``on`` gone no action adds ``clear``);
3. in the initial state, ``on`` facts are removed and ``clear(y)`` is recomputed from the fluents kept: a part
   that was covered only by ``on`` facts (nothing ``inserted`` in it) is believed clear, because nothing in the
   model can say why it is blocked. Such a plan skips the blocker and fails the dry run on the truth.

Planning never reads the truth: :func:`plan_pddl` takes an Observation. Evaluation (benchmarks) translates the
plan to scene ids through :mod:`pegboard.evaluation.association` and dry-runs it on the true scene.
"""

from __future__ import annotations

import io
import itertools
import re
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import unified_planning.shortcuts as ups  # type: ignore[import-untyped,import-not-found,unused-ignore]
from pydantic import ValidationError
from unified_planning.engines import PlanGenerationResultStatus  # type: ignore[import-untyped,import-not-found,unused-ignore]
from unified_planning.engines.plan_validator import SequentialPlanValidator  # type: ignore[import-untyped,import-not-found,unused-ignore]
from unified_planning.engines.results import ValidationResultStatus  # type: ignore[import-untyped,import-not-found,unused-ignore]
from unified_planning.io import PDDLReader, PDDLWriter  # type: ignore[import-untyped,import-not-found,unused-ignore]
from unified_planning.model import ExpressionManager, Fluent, FNode, InstantaneousAction, Object, Problem  # type: ignore[import-untyped,import-not-found,unused-ignore]
from unified_planning.model.metrics import MinimizeSequentialPlanLength  # type: ignore[import-untyped,import-not-found,unused-ignore]
from unified_planning.model.types import Type  # type: ignore[import-untyped,import-not-found,unused-ignore]
from unified_planning.plans import ActionInstance, SequentialPlan  # type: ignore[import-untyped,import-not-found,unused-ignore]
from up_fast_downward import FastDownwardOptimalPDDLPlanner, FastDownwardPDDLPlanner  # type: ignore[import-untyped,import-not-found,unused-ignore]

from pegboard.io import InputError, atomic_write_text, describe_validation_error, read_json
from pegboard.model import ActionName, GlobalPlan, GlobalStep, Observation, Pair, PartKind, PlanStep, Scene
from pegboard.planning.decompose.pairs import select_pairs
from pegboard.world.actions import ACTION_TABLE, COVERING_KEYS, ActionSchema, Role, RoleSource, Template
from pegboard.world.goals import goal_spec
from pegboard.world.perceived import perceived_kinds, perceived_state
from pegboard.world.state import initial_state, part_kinds
from pegboard.world.tokens import TOKEN_ARITY, State, Token, tok

VARIANTS: tuple[str, ...] = ("complete", "paper")
"""Model variants: the complete model, and the paper-style model without cross-pair stacking."""
ENGINES: tuple[str, ...] = ("astar-lmcut", "lama-first")
"""Fast Downward configurations: optimal A* with LM-cut, and the first plan of LAMA."""

PAPER_DROPPED_FLUENTS: frozenset[str] = frozenset({"on"})
"""Fluents the paper-style variant drops (the guard on ``clear`` goes with them; see the module docstring)."""

DEFAULT_TIMEOUT_S = 30.0
"""Default wall-clock limit of one planner call, seconds."""

PART_TYPE_NAME = "part"
"""The PDDL object type of every part."""
KIND_PREFIX = "kind_"
"""Prefix of the static kind predicates (``kind_peg`` ...)."""
DOMAIN_NAME = "pegboard"
"""Name of the generated domain (``pegboard`` or ``pegboard_paper``)."""
GLOBAL_PAIR = "global"
"""Pair id of a plan step that touches no selected pair's parts."""

_PLANNED_KINDS: tuple[PartKind, ...] = tuple(k for k in PartKind if k is not PartKind.GRIPPER)
_SEARCH_TIME_RE = re.compile(r"Search time:\s*([0-9.]+)s")
_PDDL_NAME_RE = re.compile(r"[^a-z0-9_]")


class PddlInputError(ValueError):
    """The input cannot be turned into a PDDL problem (no selectable pair, unknown variant or engine, ...)."""


@dataclass(frozen=True)
class PddlModel:
    """A generated unified-planning problem and the part id behind every object."""

    problem: Problem
    variant: str
    goals: tuple[Pair, ...]
    part_of: dict[str, str]
    """Object name -> part (or instance) id."""
    object_of: dict[str, Object]
    """Part (or instance) id -> object."""
    state: State
    """The initial token state the problem was built from (after the variant's drops)."""
    kinds: dict[str, PartKind]
    """Part (or instance) id -> kind, for the parts that are objects."""


@dataclass(frozen=True)
class PddlResult:
    """What one C2 planner call returned: the plan in perception's ids, the solver status and the validation."""

    plan: GlobalPlan | None
    engine: str
    variant: str
    status: str
    """unified-planning's :class:`~unified_planning.engines.PlanGenerationResultStatus` name."""
    solved: bool
    search_s: float | None
    """Fast Downward's own search time (from its log), seconds; None if it did not report one."""
    total_s: float
    """Planning wall time: model building, compilation, Fast Downward's process start, translator and search,
    and plan parsing, seconds (validation not included)."""
    validate_s: float
    """Wall time of unified-planning's validator on the plan, seconds (0 when no plan came back)."""
    valid: bool | None
    """unified-planning's plan validator on the generated (lifted) problem; None when no plan came back."""
    validation_reason: str | None = None
    up_plan: list[str] = field(default_factory=list)
    """The plan as unified-planning action instances, ``pick(peg01)`` ..."""


# --------------------------------------------------------------------------------------------------- domain


def _pddl_name(ident: str, taken: set[str]) -> str:
    """A PDDL-safe, unique object name for a part id (lower case, letters first)."""
    base = _PDDL_NAME_RE.sub("_", ident.lower())
    if not base or not base[0].isalpha():
        base = "p_" + base
    name, k = base, 1
    while name in taken:
        k += 1
        name = f"{base}_{k}"
    taken.add(name)
    return name


def _dropped(variant: str) -> frozenset[str]:
    if variant not in VARIANTS:
        raise PddlInputError(f"unknown PDDL variant {variant!r}; known: {', '.join(VARIANTS)}")
    return PAPER_DROPPED_FLUENTS if variant == "paper" else frozenset()


def _binding_template(schema: ActionSchema, role: Role) -> Template | None:
    """The token that ties a state-bound role to the state: ``on(target, s)`` for a support, ``holding(m)``."""
    target = next(r.name for r in schema.roles if r.source is RoleSource.TARGET)
    if role.source is RoleSource.SUPPORT:
        return Template("on", (target, role.name))
    if role.source is RoleSource.HELD:
        return Template("holding", (role.name,))
    return None


class _DomainBuilder:
    """Builds the fluents and actions of one variant from the action table."""

    def __init__(self, variant: str) -> None:
        self.variant = variant
        self.dropped = _dropped(variant)
        self.part: Type = ups.UserType(PART_TYPE_NAME)
        self.fluents: dict[str, Fluent] = {}
        for key, arity in TOKEN_ARITY.items():
            if key in self.dropped:
                continue
            params = {f"a{i}": self.part for i in range(arity)}
            self.fluents[key] = Fluent(key, ups.BoolType(), **params)
        self.kind_fluents: dict[PartKind, Fluent] = {
            k: Fluent(KIND_PREFIX + k.value, ups.BoolType(), a0=self.part) for k in _PLANNED_KINDS
        }

    def _atom(self, tpl: Template, env: dict[str, FNode]) -> FNode:
        fluent = self.fluents[tpl.key]
        return fluent(*(env[r] for r in tpl.roles)) if tpl.roles else fluent()

    def _kind_condition(self, role: Role, var: FNode) -> FNode | None:
        allowed = [k for k in _PLANNED_KINDS if k in role.kinds]
        if len(allowed) == len(_PLANNED_KINDS):
            return None
        if not allowed:
            raise ValueError(f"role {role.name} admits no plannable part kind")
        atoms = [self.kind_fluents[k](var) for k in allowed]
        return atoms[0] if len(atoms) == 1 else ups.Or(*atoms)

    def _guard(self, tpl: Template, env: dict[str, FNode], deletes: Sequence[Template]) -> FNode:
        """The condition under which the guarded add ``clear(y)`` takes effect: no covering token of y survives
        this action's deletes (the deletes of this very action are excluded, since PDDL conditions read the
        state before the action)."""
        covered = env[tpl.roles[0]]
        parts: list[FNode] = []
        for key in sorted(COVERING_KEYS):
            if key in self.dropped:
                continue
            z = ups.Variable("z", self.part)
            excluded = [env[d.roles[0]] for d in deletes if d.key == key and d.roles[1] == tpl.roles[0]]
            body: FNode = self.fluents[key](z, covered)
            if excluded:
                body = ups.And(body, *(ups.Not(ups.Equals(z, e)) for e in excluded))
            parts.append(ups.Not(ups.Exists(body, z)))
        return ups.And(*parts) if len(parts) > 1 else parts[0]

    def action(self, schema: ActionSchema) -> InstantaneousAction | None:
        """The action for one schema, or None when the variant cannot state one of its preconditions."""
        if any(t.key in self.dropped for t in schema.pre):
            return None
        params: dict[str, Type] = {}
        optional: list[Role] = []
        for role in schema.roles:
            binding = _binding_template(schema, role)
            if binding is not None and binding.key in self.dropped:
                continue  # the role cannot be bound in this variant: its templates go with it
            if role.source in (RoleSource.TARGET, RoleSource.PARAM) or role.required:
                params[role.name] = self.part
            else:
                optional.append(role)
        act = InstantaneousAction(schema.name.value, **params)
        env: dict[str, FNode] = {name: act.parameter(name) for name in params}

        def usable(tpl: Template, scope: Iterable[str]) -> bool:
            return tpl.key not in self.dropped and set(tpl.roles) <= set(scope)

        for role in schema.roles:
            if role.name not in env:
                continue
            kind = self._kind_condition(role, env[role.name])
            if kind is not None:
                act.add_precondition(kind)
            binding = _binding_template(schema, role)
            if binding is not None and binding not in schema.pre:
                act.add_precondition(self._atom(binding, env))
        for tpl in schema.pre:
            if usable(tpl, env):
                act.add_precondition(self._atom(tpl, env))
        self._effects(act, schema, env, usable)
        for role in optional:
            self._optional_effects(act, schema, role, env)
        return act

    def _effects(self, act: InstantaneousAction, schema: ActionSchema, env: dict[str, FNode], usable: object) -> None:
        assert callable(usable)
        deletes = [d for d in schema.delete if usable(d, env)]
        for tpl in deletes:
            act.add_effect(self._atom(tpl, env), False)
        for tpl in schema.add:
            if not usable(tpl, env):
                continue
            if tpl.key == "clear" and not self.dropped:
                act.add_effect(self._atom(tpl, env), True, condition=self._guard(tpl, env, deletes))
            else:
                act.add_effect(self._atom(tpl, env), True)

    def _optional_effects(self, act: InstantaneousAction, schema: ActionSchema, role: Role,
                          env: dict[str, FNode]) -> None:
        """Templates that mention an optional state role, as ``forall (?role) (when binding ...)`` effects."""
        var = ups.Variable(role.name, self.part)
        inner = {**env, role.name: var}
        binding = _binding_template(schema, role)
        assert binding is not None
        when: list[FNode] = [self._atom(binding, inner)]
        kind = self._kind_condition(role, var)
        if kind is not None:
            when.append(kind)
        for tpl in schema.pre:
            if role.name in tpl.roles:
                raise NotImplementedError(f"{schema.name.value}: a precondition over optional role {role.name}")
        mentions = [t for t in (*schema.delete, *schema.add) if role.name in t.roles and t.key not in self.dropped]
        deletes = [d for d in schema.delete if d.key not in self.dropped and set(d.roles) <= set(inner)]
        for tpl in mentions:
            is_add = tpl in schema.add
            cond = list(when)
            if is_add and tpl.key == "clear":
                cond.append(self._guard(tpl, inner, deletes))
            act.add_effect(self._atom(tpl, inner), is_add, condition=ups.And(*cond), forall=(var,))


# -------------------------------------------------------------------------------------------------- problem


def paper_state(state: State) -> State:
    """The paper-style initial state: no ``on`` facts, and a part covered only by them believed clear."""
    on_covered = {t.args[1] for t in state if t.key == "on"}
    inserted_in = {t.args[1] for t in state if t.key == "inserted"}
    kept = {t for t in state if t.key not in PAPER_DROPPED_FLUENTS}
    kept |= {tok("clear", y) for y in on_covered - inserted_in}
    return frozenset(kept)


def build_problem(
    state: State,
    kinds: dict[str, PartKind],
    goals: Sequence[Pair],
    *,
    name: str,
    variant: str = "complete",
    readings: Sequence[Sequence[Pair]] = (),
) -> PddlModel:
    """The unified-planning problem of ``goals`` from ``state`` over the parts in ``kinds`` (gripper left out).

    With ``readings`` (concrete readings of a goal class, :meth:`pegboard.world.goals.GoalSpec.bindings`) the
    goal is their disjunction: any one reading assembled meets it. Otherwise it is ``goals`` exactly.

    Raises :class:`PddlInputError` naming a goal part or a token argument that is not a known part.
    """
    builder = _DomainBuilder(variant)
    if not goals:
        raise PddlInputError(f"{name}: no goal pair to plan for")
    ids = sorted(pid for pid, k in kinds.items() if k is not PartKind.GRIPPER)
    taken: set[str] = set()
    object_of = {pid: Object(_pddl_name(pid, taken), builder.part) for pid in ids}
    for pair in (*goals, *(p for r in readings for p in r)):
        for pid in (pair.male, pair.female):
            if pid not in object_of:
                raise PddlInputError(f"{name}: goal pair {pair.id} names {pid!r}, which is not a plannable part")
    problem = Problem(_pddl_name(name, set()))
    for fluent in (*builder.fluents.values(), *builder.kind_fluents.values()):
        problem.add_fluent(fluent, default_initial_value=False)
    problem.add_objects(object_of.values())
    for schema in ACTION_TABLE.values():
        act = builder.action(schema)
        if act is not None:
            problem.add_action(act)
    start = paper_state(state) if variant == "paper" else state
    for token in sorted(start):
        if token.key in builder.dropped:
            continue
        missing = [a for a in token.args if a not in object_of]
        if missing:
            raise PddlInputError(f"{name}: state token {token} names unknown part(s) {', '.join(missing)}")
        fluent = builder.fluents[token.key]
        problem.set_initial_value(fluent(*(object_of[a] for a in token.args)) if token.args else fluent(), True)
    for pid in ids:
        problem.set_initial_value(builder.kind_fluents[kinds[pid]](object_of[pid]), True)
    def conjunction(pairs: Sequence[Pair]) -> FNode:
        return em.And(*(builder.fluents["inserted"](object_of[p.male], object_of[p.female]) for p in pairs))

    em = problem.environment.expression_manager
    if len(readings) > 1:
        problem.add_goal(em.Or(*(conjunction(r) for r in readings)))
    else:
        problem.add_goal(conjunction(readings[0] if readings else goals))
    # Plan length is the quality measure: the optimal engine then reports SOLVED_OPTIMALLY.
    problem.add_quality_metric(MinimizeSequentialPlanLength())
    return PddlModel(
        problem=problem,
        variant=variant,
        goals=tuple(goals),
        part_of={obj.name: pid for pid, obj in object_of.items()},
        object_of=object_of,
        state=frozenset(t for t in start if t.key not in builder.dropped),
        kinds={pid: kinds[pid] for pid in ids},
    )


def model_for(source: Scene | Observation, *, instruction: str | None = None, variant: str = "complete") -> PddlModel:
    """The generated problem of a Scene (truth) or an Observation (perceived state + selected pairs).

    For an Observation, ``instruction`` is required; for a Scene it defaults to the scene's own task and must
    be None (a Scene's goal is its task). Raises :class:`PddlInputError` with the reason otherwise, and when
    the instruction selects no pair (the selection error's message is kept).
    """
    _dropped(variant)
    if isinstance(source, Scene):
        if instruction is not None and instruction != source.task.instruction:
            raise PddlInputError(
                f"scene {source.id}: a Scene's goal is its own task ({source.task.instruction!r}); plan another "
                f"instruction from an Observation"
            )
        spec = goal_spec(source)
        return build_problem(initial_state(source), part_kinds(source), spec.goals, name=source.id,
                             variant=variant, readings=spec.bindings())
    if instruction is None:
        raise PddlInputError(f"observation {source.scene_id}: an instruction is needed to select the pairs")
    try:
        goals = select_pairs(source, instruction)
    except ValueError as err:  # InstructionError, PairSelectionError
        raise PddlInputError(f"observation {source.scene_id}: {err}") from err
    return build_problem(perceived_state(source), perceived_kinds(source), goals, name=source.scene_id,
                         variant=variant)


def write_pddl(model: PddlModel) -> tuple[str, str]:
    """Domain and problem text of a generated model, by unified-planning's PDDLWriter."""
    writer = PDDLWriter(model.problem)
    domain = writer.get_domain()
    if model.variant == "paper":
        domain = domain.replace(f"(domain {model.problem.name}-domain)", f"(domain {DOMAIN_NAME}_paper)", 1)
    return domain, writer.get_problem()


def export_pddl(
    source: Scene | Observation, *, instruction: str | None = None, variant: str = "complete"
) -> tuple[str, str]:
    """PDDL domain and problem text for a Scene (truth and its task) or an Observation and an instruction."""
    return write_pddl(model_for(source, instruction=instruction, variant=variant))


def export_pddl_files(source_path: Path, out_dir: Path, instruction: str | None,
                      *, variant: str = "complete") -> list[Path]:
    """Write ``domain.pddl`` and ``problem.pddl`` for a Scene or Observation JSON file into ``out_dir``.

    The file is a Scene when it has ``parts`` and an Observation when it has ``instances``. Returns the two paths
    written. Raises :class:`~pegboard.io.InputError` (one line naming the file) for an unreadable file or one
    that is neither, and :class:`PddlInputError` for an Observation without an instruction or one that selects
    no pair.
    """
    data = read_json(source_path)
    model_type: type[Scene] | type[Observation]
    if isinstance(data, dict) and "parts" in data:
        model_type = Scene
    elif isinstance(data, dict) and "instances" in data:
        model_type = Observation
    else:
        raise InputError(f"{source_path}: expected a Scene (with 'parts') or an Observation (with 'instances')")
    try:
        artifact = model_type.model_validate(data)
    except ValidationError as err:
        raise InputError(f"{source_path}: {describe_validation_error(err)}") from None
    domain, problem = export_pddl(artifact, instruction=instruction, variant=variant)
    paths = [out_dir / "domain.pddl", out_dir / "problem.pddl"]
    for path, text in zip(paths, (domain, problem), strict=True):
        atomic_write_text(path, text, inputs=[source_path], parents=True)
    return paths


# -------------------------------------------------------------------------------- STRIPS compilation (LM-cut)


def _added_keys(dropped: frozenset[str]) -> frozenset[str]:
    """Token keys some action of the variant can make true."""
    return frozenset(t.key for schema in ACTION_TABLE.values() for t in schema.add if t.key not in dropped)


def _changed_keys(dropped: frozenset[str]) -> frozenset[str]:
    """Token keys some action of the variant adds or deletes (the others are static)."""
    return _added_keys(dropped) | frozenset(
        t.key for schema in ACTION_TABLE.values() for t in schema.delete if t.key not in dropped
    )


def _add_guards(dropped: frozenset[str]) -> dict[str, frozenset[str]]:
    """Per added key, the static keys that guard *every* add of it with the same arguments (``inserted(m, f)``
    is only ever added by an action that needs ``fits(m, f)``): an atom of the key can become true only where
    such a guard holds in the initial state."""
    static = frozenset(TOKEN_ARITY) - _changed_keys(dropped)
    out: dict[str, frozenset[str]] = {}
    for schema in ACTION_TABLE.values():
        for tpl in schema.add:
            guards = frozenset(p.key for p in schema.pre if p.key in static and p.roles == tpl.roles)
            out[tpl.key] = out[tpl.key] & guards if tpl.key in out else guards
    return out


@dataclass(frozen=True)
class GroundModel:
    """The STRIPS (+ negative preconditions) compilation of a model, for LM-cut, and its actions as plan steps."""

    problem: Problem
    steps: dict[str, PlanStep]
    """Ground action name -> the plan step it is (in the model's part ids)."""


class _Grounder:
    """Grounds the action table over one model's objects and initial state, compiling the guard away.

    Sound by two facts read off the table (not assumed): a key no action adds is true only where it is true
    initially (``on`` is only ever deleted), and an atom of an added key is possible only where the static
    keys that guard every add of it hold (:func:`_add_guards`). So the support of a part is its initial one,
    and the possible coverers of a part are finitely many known atoms: the guard's negated existential becomes a
    conjunction of negative literals (one action variant that clears) or one of them positive (one variant per
    coverer that keeps the part covered), and pick's optional support becomes one variant per possible support
    plus one for none. Groundings whose precondition needs an impossible atom are left out.
    """

    def __init__(self, model: PddlModel) -> None:
        self.model = model
        self.dropped = _dropped(model.variant)
        self.guarded = not self.dropped
        self.added = _added_keys(self.dropped)
        self.guards = _add_guards(self.dropped)
        self.state = model.state
        self.ids = sorted(model.kinds)
        self.fluents = {f.name: f for f in model.problem.fluents}

    def possible(self, token: Token) -> bool:
        """Whether ``token`` can be true in some reachable state (an over-approximation)."""
        if token in self.state:
            return True
        if token.key not in self.added:
            return False
        guards = self.guards.get(token.key, frozenset())
        return all(Token(g, token.args) in self.state for g in guards)

    def coverers(self, part: str, deleted: frozenset[Token]) -> list[Token]:
        """Possible covering atoms of ``part`` that survive this action's deletes."""
        return [
            t for key in sorted(COVERING_KEYS - self.dropped) for z in self.ids
            if (t := Token(key, (z, part))) not in deleted and self.possible(t)
        ]

    def atom(self, token: Token) -> FNode:
        fluent = self.fluents[token.key]
        objs = [self.model.object_of[a] for a in token.args]
        return fluent(*objs) if objs else fluent()

    def candidates(self, role: Role) -> list[str]:
        return [pid for pid in self.ids if self.model.kinds[pid] in role.kinds]

    def actions(self) -> Iterable[tuple[ActionSchema, dict[str, str | None], list[FNode], list[tuple[FNode, bool]]]]:
        """Every ground action variant: (schema, binding, preconditions, effects)."""
        for schema in ACTION_TABLE.values():
            if any(t.key in self.dropped for t in schema.pre):
                continue
            fixed: list[Role] = []
            optional: list[Role] = []
            for role in schema.roles:
                binding = _binding_template(schema, role)
                if binding is not None and binding.key in self.dropped:
                    continue
                (fixed if role.source in (RoleSource.TARGET, RoleSource.PARAM) or role.required else optional
                 ).append(role)
            for values in itertools.product(*(self.candidates(r) for r in fixed)):
                bound: dict[str, str | None] = dict(zip((r.name for r in fixed), values, strict=True))
                yield from self._variants(schema, bound, optional)

    def _variants(self, schema: ActionSchema, bound: dict[str, str | None], optional: list[Role]
                  ) -> Iterable[tuple[ActionSchema, dict[str, str | None], list[FNode], list[tuple[FNode, bool]]]]:
        pre: list[Token] = []
        for role in schema.roles:
            binding = _binding_template(schema, role)
            if role.name in bound and binding is not None and binding not in schema.pre:
                pre.append(binding.ground(bound) or _never())
        pre += [g for t in schema.pre if t.key not in self.dropped and (g := t.ground(bound)) is not None]
        if not all(self.possible(t) for t in pre):
            return
        # Each optional role: bound to one possible value, or unbound (no possible binding atom holds).
        choices: list[list[tuple[str | None, list[FNode]]]] = []
        for role in optional:
            binding = _binding_template(schema, role)
            assert binding is not None
            options: list[tuple[str | None, list[FNode]]] = []
            atoms: list[Token] = []
            for value in self.candidates(role):
                atom = binding.ground({**bound, role.name: value})
                if atom is not None and self.possible(atom):
                    atoms.append(atom)
                    options.append((value, [self.atom(atom)]))
            options.append((None, [self.em.Not(self.atom(a)) for a in atoms]))
            choices.append(options)
        for combo in itertools.product(*choices):
            full: dict[str, str | None] = dict(bound)
            extra: list[FNode] = []
            for role, (chosen, conds) in zip(optional, combo, strict=True):
                full[role.name] = chosen
                extra += conds
            deletes = frozenset(g for t in schema.delete if t.key not in self.dropped
                                and (g := t.ground(full)) is not None)
            adds = [g for t in schema.add if t.key not in self.dropped and (g := t.ground(full)) is not None]
            plain = [a for a in adds if not (self.guarded and a.key == "clear")]
            guarded = [a for a in adds if self.guarded and a.key == "clear"]
            # Every guarded add: it clears (no possible coverer holds) or one named coverer keeps it covered.
            cases: list[list[tuple[list[FNode], list[Token]]]] = []
            for add in guarded:
                covering = self.coverers(add.args[0], deletes)
                options2 = [([self.em.Not(self.atom(c)) for c in covering], [add])]
                options2 += [([self.atom(c)], []) for c in covering]
                cases.append(options2)
            for case in itertools.product(*cases):
                conds = [self.atom(t) for t in pre] + extra + [c for cs, _ in case for c in cs]
                made = plain + [t for _, ts in case for t in ts]
                effects = [(self.atom(t), False) for t in sorted(deletes)] + [(self.atom(t), True) for t in made]
                yield schema, full, conds, effects

    @property
    def em(self) -> ExpressionManager:
        return self.model.problem.environment.expression_manager


def _never() -> Token:  # pragma: no cover - a bound role's binding template always grounds
    raise AssertionError("binding template did not ground")


def ground_model(model: PddlModel) -> GroundModel:
    """The STRIPS compilation of ``model`` (see :class:`_Grounder`): ground actions with positive and negative
    literal preconditions and unconditional effects, the same objects, initial state and goal."""
    grounder = _Grounder(model)
    problem = model.problem.clone()
    problem.clear_actions()
    problem.name = f"{model.problem.name}_ground"
    steps: dict[str, PlanStep] = {}
    for k, (schema, binding, conds, effects) in enumerate(grounder.actions()):
        name = f"{schema.name.value}_g{k}"
        act = InstantaneousAction(name, _env=problem.environment)
        for cond in conds:
            act.add_precondition(cond)
        for fluent, value in effects:
            act.add_effect(fluent, value)
        problem.add_action(act)
        target = next(binding[r.name] for r in schema.roles if r.source is RoleSource.TARGET)
        params: dict[str, str | float | int | bool | list[float]] = {
            r.param or r.name: str(binding[r.name]) for r in schema.roles if r.source is RoleSource.PARAM
        }
        steps[name] = PlanStep(id=name, action=schema.name, target=str(target), params=params)
    return GroundModel(problem=problem, steps=steps)


# ------------------------------------------------------------------------------------------ plans and solving


def steps_from_up_plan(plan: SequentialPlan, model: PddlModel) -> list[PlanStep]:
    """Plan steps (in the model's part ids) of a unified-planning plan over the model's lifted actions."""
    steps: list[PlanStep] = []
    for index, inst in enumerate(plan.actions, start=1):
        schema = ACTION_TABLE[ActionName(inst.action.name)]
        bound = {p.name: model.part_of[v.object().name] for p, v in zip(inst.action.parameters,
                                                                          inst.actual_parameters, strict=True)}
        target = next(bound[r.name] for r in schema.roles if r.source is RoleSource.TARGET)
        params: dict[str, str | float | int | bool | list[float]] = {
            r.param or r.name: bound[r.name] for r in schema.roles if r.source is RoleSource.PARAM
        }
        steps.append(PlanStep(id=f"s{index}", action=schema.name, target=target, params=params))
    return steps


def up_plan_from_steps(steps: Sequence[PlanStep], model: PddlModel, problem: Problem | None = None) -> SequentialPlan:
    """The unified-planning plan of ``steps`` (in the model's part ids) over the model's lifted actions, or over
    the same-named actions and objects of ``problem`` (e.g. the model read back from its PDDL text).

    State-bound required roles (align's held male) are bound by tracking the held part along the steps; a
    step naming a part that is not an object raises :class:`PddlInputError`.
    """
    target_problem = model.problem if problem is None else problem
    held: str | None = next((t.args[0] for t in model.state if t.key == "holding"), None)
    out: list[ActionInstance] = []
    for step in steps:
        schema = ACTION_TABLE[step.action]
        if not target_problem.has_action(step.action.value):
            raise PddlInputError(f"{step.describe()}: {target_problem.name} has no action {step.action.value!r} "
                                 f"(the {model.variant} variant cannot express it)")
        action = target_problem.action(step.action.value)
        args: list[Object] = []
        for p in action.parameters:
            role = schema.role(p.name)
            if role.source is RoleSource.TARGET:
                pid = step.target
            elif role.source is RoleSource.PARAM:
                pid = str(step.params.get(role.param or role.name))
            elif role.source is RoleSource.HELD:
                pid = held or ""
            else:
                raise PddlInputError(f"{step.describe()}: cannot bind state role {role.name} from a plan step")
            if pid not in model.object_of:
                raise PddlInputError(f"{step.describe()}: {pid!r} is not an object of {target_problem.name}")
            args.append(target_problem.object(model.object_of[pid].name))
        out.append(ActionInstance(action, tuple(args)))
        # Only the held part is read back from the state (align's role); track it along the plan.
        if step.action is ActionName.PICK:
            held = step.target
        elif step.action in (ActionName.INSERT, ActionName.RELEASE):
            held = None
    return SequentialPlan(out)


def read_pddl(domain: str, problem: str) -> Problem:
    """Parse PDDL domain and problem text with unified-planning's PDDLReader (for round trips)."""
    return PDDLReader().parse_problem_string(domain, problem)


def validate(model: PddlModel, plan: SequentialPlan, problem: Problem | None = None) -> tuple[bool, str | None]:
    """unified-planning's sequential plan validator on the model's (lifted) problem, or on ``problem`` (the plan
    must be over its actions): (valid, the reason if not)."""
    with SequentialPlanValidator() as validator:
        result = validator.validate(model.problem if problem is None else problem, plan)
    ok = result.status is ValidationResultStatus.VALID
    reason = None if ok else (str(result.reason) if result.reason is not None else "invalid")
    if not ok and result.inapplicable_action is not None:
        reason = f"{reason}: {result.inapplicable_action}"
    return ok, reason


def owners(steps: Sequence[PlanStep], goals: Sequence[Pair]) -> list[str]:
    """The pair each step belongs to: the first goal pair whose parts it touches, else :data:`GLOBAL_PAIR`."""
    out: list[str] = []
    for step in steps:
        touched = {step.target} | {v for v in step.params.values() if isinstance(v, str)}
        out.append(next((p.id for p in goals if touched & {p.male, p.female}), GLOBAL_PAIR))
    return out


def global_plan_of(steps: Sequence[PlanStep], goals: Sequence[Pair], *, scene_id: str, planner: str) -> GlobalPlan:
    """A GlobalPlan with gids ``<pair_id>::<n>`` (n counts each pair's steps from 1)."""
    counters: dict[str, int] = {}
    out: list[GlobalStep] = []
    for step, owner in zip(steps, owners(steps, goals), strict=True):
        counters[owner] = counters.get(owner, 0) + 1
        node = step.model_copy(update={"id": str(counters[owner])})
        out.append(GlobalStep(gid=f"{owner}::{node.id}", pair_id=owner, step=node))
    return GlobalPlan(scene_id=scene_id, planner=planner, steps=out)


def _planner(engine: str) -> FastDownwardOptimalPDDLPlanner | FastDownwardPDDLPlanner:
    # The engine classes are built directly rather than through unified-planning's factory: the factory prints
    # credits to the process-wide environment's stream, and silencing it would mutate global state.
    if engine == "astar-lmcut":
        return FastDownwardOptimalPDDLPlanner()
    if engine == "lama-first":
        return FastDownwardPDDLPlanner(fast_downward_alias="lama-first")
    raise PddlInputError(f"unknown C2 engine {engine!r}; known: {', '.join(ENGINES)}")


def solve_model(model: PddlModel, *, engine: str = "astar-lmcut", timeout_s: float = DEFAULT_TIMEOUT_S
                ) -> tuple[SequentialPlan | None, str, float | None]:
    """Solve a generated model with Fast Downward: (plan over the lifted actions or None, status, search s).

    ``astar-lmcut`` solves the STRIPS compilation of :func:`ground_model` (LM-cut supports neither conditional
    effects nor axioms) and its plan is mapped back to the lifted actions; ``lama-first`` solves the lifted ADL
    problem as written.
    """
    ground: GroundModel | None = ground_model(model) if engine == "astar-lmcut" else None
    problem = ground.problem if ground is not None else model.problem
    log = io.StringIO()
    with _planner(engine) as planner:
        result = planner.solve(problem, timeout=timeout_s, output_stream=log)
    match = _SEARCH_TIME_RE.findall(log.getvalue())
    search_s = float(match[-1]) if match else None
    plan = result.plan
    if plan is not None:
        assert isinstance(plan, SequentialPlan)
        if ground is not None:
            plan = up_plan_from_steps([ground.steps[a.action.name] for a in plan.actions], model)
    return plan, result.status.name, search_s


def plan_pddl(
    observation: Observation,
    instruction: str,
    *,
    engine: str = "astar-lmcut",
    timeout_s: float = DEFAULT_TIMEOUT_S,
    variant: str = "complete",
) -> PddlResult:
    """Plan the instruction on what perception saw with C2: generate, solve, validate (see the module docstring).

    Raises :class:`PddlInputError` for an unknown engine or variant and for an instruction that selects no pair.
    """
    started = time.perf_counter()
    if engine not in ENGINES:
        raise PddlInputError(f"unknown C2 engine {engine!r}; known: {', '.join(ENGINES)}")
    model = model_for(observation, instruction=instruction, variant=variant)
    up_plan, status, search_s = solve_model(model, engine=engine, timeout_s=timeout_s)
    solved = up_plan is not None and status in (PlanGenerationResultStatus.SOLVED_SATISFICING.name,
                                                PlanGenerationResultStatus.SOLVED_OPTIMALLY.name)
    plan: GlobalPlan | None = None
    valid: bool | None = None
    reason: str | None = None
    names: list[str] = []
    if up_plan is not None:
        steps = steps_from_up_plan(up_plan, model)
        plan = global_plan_of(steps, model.goals, scene_id=observation.scene_id, planner=f"c2-{engine}")
        names = [str(a) for a in up_plan.actions]
    planned = time.perf_counter()
    if up_plan is not None:
        valid, reason = validate(model, up_plan)
    return PddlResult(plan=plan, engine=engine, variant=variant, status=status, solved=solved, search_s=search_s,
                      total_s=planned - started, validate_s=time.perf_counter() - planned, valid=valid,
                      validation_reason=reason, up_plan=names)
