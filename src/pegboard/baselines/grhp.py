"""Baseline C4: a GRHP-style graph neural network planner over the fused scene and task graph.

``plan_grhp(observation, instruction)`` gets the same Observation and instruction as C0 and returns one
:class:`~pegboard.model.GlobalPlan` (planner ``"c4-grhp"``, gids ``<pair_id>::<n>``, ``n`` counting that pair's
steps from 1) in perception's ids, or None when decoding does not reach the goals. It reads only the
Observation and the pairs :func:`pegboard.planning.decompose.pairs.select_pairs` selects; never the scene.

The graph (:func:`build_graph`), rebuilt from the believed token state before every decoding step
    Nodes: one per perceived instance (its detector category, perceived kind, every semantic-group distribution
    in :data:`~pegboard.model.SEMANTIC_GROUPS` order, size, hub stub, height, in-plane yaw offset, plus the
    state tokens it is an argument of and its role in a selected pair), one per selected pair (pair type,
    assembled, male held) and one task node (gripper free, fraction of pairs assembled).
    Edges (typed, each with its reverse as a relation of its own): ``on`` (rests on), ``inserted`` (mounted on),
    ``fits`` (all from :func:`pegboard.world.perceived.perceived_state` and the actions applied since), ``held``
    (the gripper instance and the part it holds), pair membership (pair -> male, pair -> female) and task -> pair.

The network (:class:`GrhpNet`)
    A linear embedding, :data:`NetConfig.layers` relational message-passing layers (R-GCN: per-relation weight
    matrices, mean over each relation's neighbours, a self term, ReLU, residual), and one scoring MLP per action
    of :data:`~pegboard.world.actions.ACTION_TABLE` over (target node, second role's node, task node, six pairwise
    relation flags). The second role is the step's part param (insert's ``into``, remove's ``blocker``) or the part
    the grounding binds from the state (pick's support, align's held part).

Decoding (:func:`decode`)
    Autoregressive, greedy. The candidates at each step are every step the action table can ground on the
    instances (each action's target role over the instances of an allowed kind, times its param role's instances
    when it has one); each is grounded by :func:`pegboard.world.actions.ground` and the chosen one's STRIPS effects
    are applied by :meth:`~pegboard.world.actions.GroundAction.apply`: no action semantics are restated here.
    Decoding stops when the selected pairs' goals hold in the believed state (as classes: a perceived twin, same
    kind and shape and a size within :data:`TWIN_SIZE_TOLERANCE_MM`, may stand in, as the truth's goals allow), or
    after :func:`step_limit` steps (failure ``"step_limit"``).

    Masking (a documented design choice, :class:`Mask`): with ``Mask.PRECONDITIONS``, the default, only
    candidates whose ground preconditions hold in the believed state (and whose required roles are bound) can be
    chosen, so a plan is executable on what perception believes; decoding fails (``"no_applicable_action"``) when
    none is. With ``Mask.NONE`` the network's argmax over every groundable candidate is taken as it is, as a pure
    GRHP sequence model would, and the believed state is advanced optimistically like the dry run (a step with
    unmet preconditions still applies its effects). ``Mask.REVISITS`` adds cycle avoidance to the default: a step
    whose successor is a believed state decoding has been in already is not chosen (greedy decoding otherwise
    loops, e.g. pick / release / localize of one part). The network is trained on the unmasked candidate sets
    (:mod:`pegboard.baselines.grhp_training`), so every mode uses the same weights.

Weights ship in ``pegboard/data/models/grhp`` (``weights.safetensors``, ``config.json`` with the architecture,
the feature layout and the weights' sha256, ``metrics.json``); ``pegboard train grhp`` reproduces them byte for
byte (:func:`pegboard.baselines.grhp_training.train_grhp`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import json
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from enum import Enum
from importlib import resources
from pathlib import Path
from typing import Any

import torch
from torch import nn

from pegboard.io import InputError, atomic_write_bytes, atomic_write_text, read_bytes_limited, read_json
from pegboard.model import (
    SEMANTIC_GROUPS,
    ActionName,
    Category,
    GlobalPlan,
    GlobalStep,
    Observation,
    Pair,
    PairType,
    PartKind,
    PlanStep,
)
from pegboard.planning.decompose.pairs import select_pairs
from pegboard.world.actions import ACTION_TABLE, GroundAction, GroundingError, LiveState, RoleSource, ground, step_for
from pegboard.world.goals import GoalSpec, inserted_combinations
from pegboard.world.oracle import attribute_steps
from pegboard.world.perceived import perceived_part, perceived_state
from pegboard.world.state import yaw_offset_deg
from pegboard.world.tokens import State, Token

PLANNER_NAME = "c4-grhp"
"""The ``planner`` field of every plan this baseline writes."""
FORMAT_VERSION = 1
"""Version of the checkpoint layout and of the feature encoding; a checkpoint of another version is refused."""
WEIGHTS_FILE = "weights.safetensors"
CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.json"
MAX_WEIGHTS_BYTES = 2 * 1024 * 1024
"""Largest weights file accepted (bytes): the shipped one is well under it."""

SIZE_SCALE_MM = 50.0
"""Divides sizes in mm into node features of order one (the largest part, an L gear, is 50 mm)."""
HEIGHT_SCALE_M = 0.1
"""Divides heights in m into node features of order one."""
YAW_SCALE_DEG = 45.0
"""Divides the in-plane yaw offset from the nearest symmetry angle (at most 45 degrees) into [-1, 1]."""
TWIN_SIZE_TOLERANCE_MM = 1.0
"""Two perceived parts of one kind and shape whose sizes differ by at most this are twins for the goal test
(catalogue sizes of one kind differ by at least 2 mm)."""
STEP_LIMIT_BASE = 10
"""Decoding steps allowed beyond :data:`STEP_LIMIT_PER_PAIR` per selected pair (blockers, a held distractor)."""
STEP_LIMIT_PER_PAIR = 8
"""Decoding steps allowed per selected pair (the oracle needs four to six)."""

FAIL_STEP_LIMIT = "step_limit"
FAIL_NO_APPLICABLE = "no_applicable_action"

ACTIONS: tuple[ActionName, ...] = tuple(ACTION_TABLE)
"""Action order of the scoring heads (the table's order)."""

# --------------------------------------------------------------------------------------------- features

_GROUP_SLOTS: tuple[tuple[str, str], ...] = tuple(
    (name, label) for name, group in SEMANTIC_GROUPS.items() for label in group.labels
)
_UNARY_TOKENS = ("localized", "holding", "clear", "movable", "fixed", "aligned", "misaligned")

FEATURES: tuple[str, ...] = (
    "node:instance", "node:pair", "node:task",
    *(f"category:{c.value}" for c in Category),
    *(f"kind:{k.value}" for k in PartKind),
    *(f"group:{g}:{label}" for g, label in _GROUP_SLOTS),
    "size", "stub", "height", "yaw_offset",
    *(f"token:{t}" for t in _UNARY_TOKENS),
    "inserted_in", "occupied", "rests_on", "supports", "gripper_free",
    "role:male", "role:female", "role:pair_done",
    *(f"pair_type:{t.value}" for t in PairType),
    "pair:done", "pair:male_held",
    "task:gripper_free", "task:done_fraction",
)
"""Node feature names, in column order (stored in the checkpoint's config and checked on load)."""
_COLUMN = {name: k for k, name in enumerate(FEATURES)}

RELATIONS: tuple[str, ...] = ("on", "inserted", "fits", "held", "pair_male", "pair_female", "task_pair")
"""Edge types; relation ``k`` runs source -> target, relation ``k + len(RELATIONS)`` is its reverse."""
N_RELATIONS = 2 * len(RELATIONS)
_REL = {name: k for k, name in enumerate(RELATIONS)}

PAIR_FEATURES: tuple[str, ...] = (
    "fits(target,second)", "fits(second,target)", "on(second,target)", "on(target,second)", "same_pair", "bound",
)
"""Per-candidate relation flags between its target and its second role's part, in column order."""


@dataclass(frozen=True)
class NetConfig:
    """Architecture of :class:`GrhpNet`."""

    hidden: int = 64
    layers: int = 3
    features: int = len(FEATURES)
    relations: int = N_RELATIONS
    pair_features: int = len(PAIR_FEATURES)
    actions: int = len(ACTIONS)


@dataclass(frozen=True)
class SceneGraph:
    """The fused scene and task graph of one believed state, as tensors.

    Node order: the observation's instances (its order), then the selected pairs (select_pairs' order), then
    the task node (last).
    """

    instance_ids: tuple[str, ...]
    pair_ids: tuple[str, ...]
    x: torch.Tensor
    """Node features, shape (nodes, len(FEATURES))."""
    src: torch.Tensor
    dst: torch.Tensor
    etype: torch.Tensor
    """Edge sources, targets and relation indexes, each shape (edges,)."""

    @property
    def n_nodes(self) -> int:
        """Instances, pairs and the task node."""
        return len(self.instance_ids) + len(self.pair_ids) + 1

    @property
    def task_index(self) -> int:
        """Index of the task node."""
        return self.n_nodes - 1


@dataclass(frozen=True)
class Candidates:
    """The grounded candidate steps of one decoding step, with what the scoring heads read."""

    steps: tuple[PlanStep, ...]
    grounded: tuple[GroundAction, ...]
    action: torch.Tensor
    """Index into :data:`ACTIONS`, shape (C,)."""
    target: torch.Tensor
    second: torch.Tensor
    """Node index of the target and of the second role's part (-1 when the role is unbound), shape (C,)."""
    rel: torch.Tensor
    """Relation flags (:data:`PAIR_FEATURES`), shape (C, len(PAIR_FEATURES))."""
    applicable: torch.Tensor
    """Ground preconditions hold and every required role is bound, shape (C,), bool."""

    def index(self, step: PlanStep) -> int | None:
        """Position of the candidate equal to ``step`` (action, target and part params), if there is one."""
        key = _step_key(step)
        return next((k for k, s in enumerate(self.steps) if _step_key(s) == key), None)


def _step_key(step: PlanStep) -> tuple[str, str, tuple[tuple[str, str], ...]]:
    parts = tuple(sorted((k, v) for k, v in step.params.items() if isinstance(v, str)))
    return step.action.value, step.target, parts


@dataclass(frozen=True)
class StaticScene:
    """What does not change while decoding one observation: instance features, kinds and the selected pairs."""

    observation: Observation
    pairs: tuple[Pair, ...]
    kinds: dict[str, PartKind]
    base: torch.Tensor
    """Static node features, shape (nodes, len(FEATURES)); the dynamic columns are filled per state."""
    goal: GoalSpec
    """The selected pairs as goal classes over perceived twins (see :func:`perceived_classes`)."""


def perceived_classes(observation: Observation) -> dict[str, str]:
    """Instance id -> a class label shared by perceived twins (same kind and shape, sizes chained within
    :data:`TWIN_SIZE_TOLERANCE_MM`): the goal test's stand-in for catalogue ids, which perception does not see."""
    groups: dict[tuple[str, str], list[tuple[float, str]]] = {}
    for inst in observation.instances:
        part = perceived_part(inst)
        size = inst.size_mm if inst.size_mm is not None else 0.0
        stub = f"{inst.stub_mm:.0f}" if inst.stub_mm is not None else "-"
        groups.setdefault((f"{part.kind.value}/{part.shape.value}", stub), []).append((size, inst.id))
    out: dict[str, str] = {}
    for (family, stub), members in groups.items():
        members.sort()
        cluster, last = 0, None
        for size, iid in members:
            if last is not None and size - last > TWIN_SIZE_TOLERANCE_MM:
                cluster += 1
            out[iid] = f"{family}/{stub}/{cluster}"
            last = size
    return out


def prepare(observation: Observation, pairs: Sequence[Pair]) -> StaticScene:
    """The static part of the graph of ``observation`` for the selected ``pairs``."""
    instances = observation.instances
    n = len(instances) + len(pairs) + 1
    base = torch.zeros((n, len(FEATURES)), dtype=torch.float32)
    kinds: dict[str, PartKind] = {}
    for i, inst in enumerate(instances):
        part = perceived_part(inst)
        kinds[inst.id] = part.kind
        row = base[i]
        row[_COLUMN["node:instance"]] = 1.0
        row[_COLUMN[f"category:{inst.category.value}"]] = 1.0
        row[_COLUMN[f"kind:{part.kind.value}"]] = 1.0
        for group, dist in inst.groups.items():
            for label, p in dist.items():
                row[_COLUMN[f"group:{group}:{label}"]] = float(p)
        row[_COLUMN["size"]] = (inst.size_mm or 0.0) / SIZE_SCALE_MM
        row[_COLUMN["stub"]] = (inst.stub_mm or 0.0) / SIZE_SCALE_MM
        row[_COLUMN["height"]] = inst.pose.z_m / HEIGHT_SCALE_M
        row[_COLUMN["yaw_offset"]] = yaw_offset_deg(part.shape, inst.pose.yaw_deg) / YAW_SCALE_DEG
    for k, pair in enumerate(pairs):
        row = base[len(instances) + k]
        row[_COLUMN["node:pair"]] = 1.0
        row[_COLUMN[f"pair_type:{pair.type.value}"]] = 1.0
    base[n - 1, _COLUMN["node:task"]] = 1.0
    s0 = perceived_state(observation)
    goal = GoalSpec(
        goals=tuple(pairs),
        catalogue=perceived_classes(observation),
        preassembled=frozenset(inserted_combinations(s0)),
    )
    return StaticScene(observation=observation, pairs=tuple(pairs), kinds=kinds, base=base, goal=goal)


def _pair_done(static: StaticScene, state: State) -> dict[str, bool]:
    matched = static.goal.matching(state)
    return {p.id: p.id in matched for p in static.pairs}


def build_graph(static: StaticScene, state: State) -> SceneGraph:
    """The fused scene and task graph of the believed ``state`` (see the module docstring)."""
    instances = static.observation.instances
    index = {inst.id: i for i, inst in enumerate(instances)}
    n_inst = len(instances)
    x = static.base.clone()
    src: list[int] = []
    dst: list[int] = []
    etype: list[int] = []

    def edge(a: int, b: int, relation: str) -> None:
        r = _REL[relation]
        src.extend((a, b))
        dst.extend((b, a))
        etype.extend((r, r + len(RELATIONS)))

    gripper = next((i for i, inst in enumerate(instances) if inst.category is Category.GRIPPER), None)
    free = any(t.key == "gripper_free" for t in state)
    held: list[str] = []
    for t in sorted(state):
        if t.key in _UNARY_TOKENS and t.args[0] in index:
            x[index[t.args[0]], _COLUMN[f"token:{t.key}"]] = 1.0
        if t.key == "holding" and t.args[0] in index:
            held.append(t.args[0])
            if gripper is not None:
                edge(gripper, index[t.args[0]], "held")
        elif t.key in ("on", "inserted", "fits") and t.args[0] in index and t.args[1] in index:
            a, b = index[t.args[0]], index[t.args[1]]
            edge(a, b, t.key)
            if t.key == "on":
                x[a, _COLUMN["rests_on"]] = 1.0
                x[b, _COLUMN["supports"]] = 1.0
            elif t.key == "inserted":
                x[a, _COLUMN["inserted_in"]] = 1.0
                x[b, _COLUMN["occupied"]] = 1.0
    if gripper is not None and free:
        x[gripper, _COLUMN["gripper_free"]] = 1.0
    done = _pair_done(static, state)
    task = n_inst + len(static.pairs)
    for k, pair in enumerate(static.pairs):
        node = n_inst + k
        flag = 1.0 if done[pair.id] else 0.0
        x[node, _COLUMN["pair:done"]] = flag
        x[node, _COLUMN["pair:male_held"]] = 1.0 if pair.male in held else 0.0
        for role, part in (("male", pair.male), ("female", pair.female)):
            if part in index:
                x[index[part], _COLUMN[f"role:{role}"]] = 1.0
                x[index[part], _COLUMN["role:pair_done"]] = max(float(x[index[part], _COLUMN["role:pair_done"]]), flag)
                edge(node, index[part], f"pair_{role}")
        edge(task, node, "task_pair")
    x[task, _COLUMN["task:gripper_free"]] = 1.0 if free else 0.0
    x[task, _COLUMN["task:done_fraction"]] = sum(done.values()) / max(1, len(done))
    as_long = functools.partial(torch.tensor, dtype=torch.long)
    return SceneGraph(
        instance_ids=tuple(inst.id for inst in instances),
        pair_ids=tuple(p.id for p in static.pairs),
        x=x,
        src=as_long(src),
        dst=as_long(dst),
        etype=as_long(etype),
    )


def candidate_steps(static: StaticScene) -> list[PlanStep]:
    """Every step the action table can ground on the instances, in a deterministic order: per action of the
    table, its target role over the instances of an allowed kind (observation order), times its param role's
    instances (other than the target) when it has one."""
    ids = [inst.id for inst in static.observation.instances]
    out: list[PlanStep] = []
    for name, schema in ACTION_TABLE.items():
        target_role = next(r for r in schema.roles if r.source is RoleSource.TARGET)
        param_role = next((r for r in schema.roles if r.source is RoleSource.PARAM), None)
        for x in ids:
            if static.kinds[x] not in target_role.kinds:
                continue
            if param_role is None:
                out.append(step_for(name, x, "s"))
                continue
            for y in ids:
                if y != x and static.kinds[y] in param_role.kinds:
                    out.append(step_for(name, x, "s", **{param_role.param or param_role.name: y}))
    return out


def _second_role(step: PlanStep, action: GroundAction) -> str | None:
    """The part bound to the step's role other than its target (the first such role of the schema)."""
    bound = dict(action.binding)
    for role in ACTION_TABLE[step.action].roles:
        if role.source is not RoleSource.TARGET:
            return bound.get(role.name)
    return None


GroundCache = dict[tuple[object, ...], GroundAction | None]
"""Groundings of one decoding run (see :func:`candidates`); a plain dict owned by the caller."""


def candidates(static: StaticScene, state: State, steps: Sequence[PlanStep], cache: GroundCache | None = None
               ) -> Candidates:
    """Ground ``steps`` on ``state`` (steps that do not ground are left out) with their scoring inputs.

    ``cache`` (owned by one decoding run over ``steps``) memoises groundings. :func:`ground` reads the state only
    through the target's support, the held part and, for the guard on ``clear``, the coverers of the parts bound
    to the roles, so a grounding is reused under the key (step, support, held, coverers of every bound part).
    """
    view = LiveState(state)
    held_now = view.held_part()
    index = {inst.id: i for i, inst in enumerate(static.observation.instances)}
    pair_of: dict[str, set[str]] = {}
    for p in static.pairs:
        for part in (p.male, p.female):
            pair_of.setdefault(part, set()).add(p.id)
    kept: list[PlanStep] = []
    grounded: list[GroundAction] = []
    action_idx: list[int] = []
    targets: list[int] = []
    seconds: list[int] = []
    rel: list[list[float]] = []
    applicable: list[bool] = []
    for k, step in enumerate(steps):
        support = view.support_of(step.target)
        named = (step.target, *(v for v in step.params.values() if isinstance(v, str)), support, held_now)
        key = (k, support, held_now, tuple(view.coverers(p) for p in named if p is not None))
        if cache is None or key not in cache:
            try:
                grounding: GroundAction | None = ground(step, view, static.kinds)
            except GroundingError:
                grounding = None
            if cache is not None:
                cache[key] = grounding
        else:
            grounding = cache[key]
        if grounding is None:
            continue
        action = grounding
        second = _second_role(step, action)
        t = step.target
        flags = [0.0] * len(PAIR_FEATURES)
        if second is not None:
            flags = [
                float(Token("fits", (t, second)) in view),
                float(Token("fits", (second, t)) in view),
                float(Token("on", (second, t)) in view),
                float(Token("on", (t, second)) in view),
                float(bool(pair_of.get(t, set()) & pair_of.get(second, set()))),
                1.0,
            ]
        kept.append(step)
        grounded.append(action)
        action_idx.append(ACTIONS.index(step.action))
        targets.append(index[t])
        seconds.append(index[second] if second is not None else -1)
        rel.append(flags)
        applicable.append(not action.unbound_required and not action.missing(view))
    return Candidates(
        steps=tuple(kept),
        grounded=tuple(grounded),
        action=torch.tensor(action_idx, dtype=torch.long),
        target=torch.tensor(targets, dtype=torch.long),
        second=torch.tensor(seconds, dtype=torch.long),
        rel=torch.tensor(rel, dtype=torch.float32).reshape(len(kept), len(PAIR_FEATURES)),
        applicable=torch.tensor(applicable, dtype=torch.bool),
    )


# ---------------------------------------------------------------------------------------------- network


class _RelationalLayer(nn.Module):
    """One R-GCN layer: h_i + relu(W_0 h_i + sum_r mean_{j in N_r(i)} W_r h_j)."""

    def __init__(self, hidden: int, relations: int) -> None:
        super().__init__()
        self.self_loop = nn.Linear(hidden, hidden)
        # Glorot-scaled per-relation weights (one matrix per relation and direction).
        bound = math.sqrt(6.0 / (2 * hidden))
        self.weight = nn.Parameter(torch.empty(relations, hidden, hidden).uniform_(-bound, bound))

    def forward(self, h: torch.Tensor, src: torch.Tensor, dst: torch.Tensor, etype: torch.Tensor,
                norm: torch.Tensor) -> torch.Tensor:
        """``norm`` is 1 / (number of edges of the edge's relation into its target), per edge."""
        out = self.self_loop(h)
        if src.numel():
            # Transform every node by every relation once, (relations, nodes, hidden), then gather per edge:
            # far cheaper than one matrix per edge when edges outnumber nodes (the fits edges do).
            transformed = torch.matmul(h.unsqueeze(0), self.weight)
            msg = transformed[etype, src] * norm.unsqueeze(1)
            out = out.index_add(0, dst, msg)
        return h + torch.relu(out)


class GrhpNet(nn.Module):
    """Relational message passing over the scene and task graph, then one scoring MLP per action."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.embed = nn.Linear(cfg.features, cfg.hidden)
        self.layers = nn.ModuleList(_RelationalLayer(cfg.hidden, cfg.relations) for _ in range(cfg.layers))
        self.none = nn.Parameter(torch.zeros(cfg.hidden))
        """Stands in for the node of an unbound second role."""
        width = 3 * cfg.hidden + cfg.pair_features
        self.heads = nn.ModuleList(
            nn.Sequential(nn.Linear(width, cfg.hidden), nn.ReLU(), nn.Linear(cfg.hidden, 1))
            for _ in range(cfg.actions)
        )

    def encode(self, x: torch.Tensor, src: torch.Tensor, dst: torch.Tensor, etype: torch.Tensor) -> torch.Tensor:
        """Node embeddings, shape (nodes, hidden)."""
        key = dst * self.cfg.relations + etype
        counts = torch.zeros(x.shape[0] * self.cfg.relations, dtype=torch.float32).index_add(
            0, key, torch.ones(key.shape[0], dtype=torch.float32))
        norm = 1.0 / counts[key].clamp(min=1.0)
        h = torch.relu(self.embed(x))
        for layer in self.layers:
            h = layer(h, src, dst, etype, norm)
        return h

    def score(self, h: torch.Tensor, action: torch.Tensor, target: torch.Tensor, second: torch.Tensor,
              task: torch.Tensor, rel: torch.Tensor) -> torch.Tensor:
        """One score per candidate, shape (C,); ``task`` is each candidate's task node index."""
        padded = torch.cat([h, self.none.unsqueeze(0)], dim=0)
        second_h = padded[torch.where(second >= 0, second, torch.full_like(second, h.shape[0]))]
        z = torch.cat([h[target], second_h, h[task], rel], dim=1)
        out = torch.zeros(action.shape[0], dtype=torch.float32)
        for k, head in enumerate(self.heads):
            sel = (action == k).nonzero(as_tuple=True)[0]
            if sel.numel():
                out = out.index_put((sel,), head(z[sel]).squeeze(1))
        return out

    def forward(self, graph: SceneGraph, cands: Candidates) -> torch.Tensor:
        """Scores of the candidates of one graph."""
        h = self.encode(graph.x, graph.src, graph.dst, graph.etype)
        task = torch.full_like(cands.target, graph.task_index)
        return self.score(h, cands.action, cands.target, cands.second, task, cands.rel)


# ---------------------------------------------------------------------------------------------- decoding


def step_limit(n_pairs: int) -> int:
    """Most steps decoding takes for ``n_pairs`` selected pairs."""
    return STEP_LIMIT_BASE + STEP_LIMIT_PER_PAIR * n_pairs


@dataclass(frozen=True)
class GrhpResult:
    """The outcome of one C4 planning call."""

    success: bool
    """Decoding reached the selected pairs' goals in the believed state."""
    plan: GlobalPlan | None
    steps: tuple[PlanStep, ...]
    """Every decoded step, also when decoding failed."""
    pairs: tuple[Pair, ...]
    seconds: float
    mask: Mask
    failure: str | None = None


class Mask(str, Enum):
    """Which candidates decoding may choose (see the module docstring)."""

    NONE = "none"
    """Every groundable candidate: the network's argmax as it is."""
    PRECONDITIONS = "preconditions"
    """Only candidates whose ground preconditions hold in the believed state (the default)."""
    REVISITS = "preconditions+revisits"
    """As PRECONDITIONS, and never a step whose successor is a believed state decoding has been in already (a
    no-op localize, a pick undone by a release): greedy decoding with cycle avoidance."""


def decode(net: GrhpNet, observation: Observation, pairs: Sequence[Pair], *, mask: Mask = Mask.PRECONDITIONS
           ) -> GrhpResult:
    """Greedy autoregressive decoding of a step sequence for ``pairs`` (see the module docstring)."""
    start = time.perf_counter()
    static = prepare(observation, pairs)
    all_steps = candidate_steps(static)
    state = perceived_state(observation)
    visited = {state}
    chosen: list[PlanStep] = []
    cache: GroundCache = {}
    failure: str | None = None
    limit = step_limit(len(pairs))
    with torch.no_grad():
        while not static.goal.met(state):
            if len(chosen) >= limit:
                failure = FAIL_STEP_LIMIT
                break
            cands = candidates(static, state, all_steps, cache)
            scores = net(build_graph(static, state), cands)
            if mask is not Mask.NONE:
                allowed = cands.applicable.clone()
                if mask is Mask.REVISITS:
                    for k in allowed.nonzero(as_tuple=True)[0].tolist():
                        if cands.grounded[k].apply(state) in visited:
                            allowed[k] = False
                scores = scores.masked_fill(~allowed, -math.inf)
            if not cands.steps or not torch.isfinite(scores).any():
                failure = FAIL_NO_APPLICABLE
                break
            # argmax returns the first maximum: ties go to the earlier candidate (deterministic order).
            k = int(torch.argmax(scores))
            chosen.append(cands.steps[k])
            state = cands.grounded[k].apply(state)
            visited.add(state)
    seconds = time.perf_counter() - start
    plan = _global_plan(observation.scene_id, static, chosen, state) if failure is None else None
    return GrhpResult(success=failure is None, plan=plan, steps=tuple(chosen), pairs=tuple(pairs),
                      seconds=seconds, mask=mask, failure=failure)


def _global_plan(scene_id: str, static: StaticScene, steps: Sequence[PlanStep], state: State) -> GlobalPlan:
    """The decoded steps as a GlobalPlan, each step attributed to a pair as the oracle attributes its own (the
    pair of the next insert that touches its parts), following a twin where one stood in."""
    matched = static.goal.matching(state)
    concrete = [
        p.model_copy(update={"male": matched[p.id][0], "female": matched[p.id][1]}) if p.id in matched else p
        for p in static.pairs
    ]
    owners = attribute_steps(steps, concrete) if steps else []
    counters: dict[str, int] = {}
    out: list[GlobalStep] = []
    for step, owner in zip(steps, owners, strict=True):
        counters[owner] = counters.get(owner, 0) + 1
        n = counters[owner]
        out.append(GlobalStep(gid=f"{owner}::{n}", pair_id=owner, step=step.model_copy(update={"id": str(n)})))
    return GlobalPlan(scene_id=scene_id, planner=PLANNER_NAME, steps=out)


# ----------------------------------------------------------------------------------------- checkpoints


class GrhpModelError(InputError):
    """A checkpoint directory that cannot be loaded: missing, malformed, of another version or inconsistent."""


def save_checkpoint(directory: Path, net: GrhpNet, training: dict[str, Any]) -> str:
    """Write ``weights.safetensors`` and ``config.json`` (which names the weights' sha256); returns the sha256.

    Both are byte-for-byte functions of the weights and ``training``: safetensors lays tensors out by name and
    the JSON is written with sorted keys.
    """
    from safetensors.torch import save

    tensors = {k: v.detach().clone().contiguous() for k, v in net.state_dict().items()}
    data = save(tensors, metadata={"format": f"pegboard-grhp-{FORMAT_VERSION}"})
    digest = hashlib.sha256(data).hexdigest()
    atomic_write_bytes(directory / WEIGHTS_FILE, data)
    config = {
        "format_version": FORMAT_VERSION,
        "net": asdict(net.cfg),
        "features": list(FEATURES),
        "relations": list(RELATIONS),
        "pair_features": list(PAIR_FEATURES),
        "actions": [a.value for a in ACTIONS],
        "training": training,
        "weights_sha256": digest,
    }
    write_json(directory / CONFIG_FILE, config)
    return digest


def write_json(path: Path, data: object) -> None:
    """Write JSON atomically with sorted keys and a trailing newline (byte-stable)."""
    atomic_write_text(path, json.dumps(data, indent=1, sort_keys=True) + "\n")


def load_checkpoint(directory: Path) -> GrhpNet:
    """Load a checkpoint written by :func:`save_checkpoint`.

    Raises :class:`GrhpModelError` naming the file and what is wrong: a missing or malformed config, another
    format version or feature layout, a weights file that is missing, too large, not the one the config names
    (sha256), not safetensors, or whose tensors do not fit the architecture or are not finite.
    """
    config_path = directory / CONFIG_FILE
    weights_path = directory / WEIGHTS_FILE
    try:
        meta = read_json(config_path)
    except InputError as err:
        raise GrhpModelError(f"GRHP checkpoint: {err}") from None
    if not isinstance(meta, dict) or meta.get("format_version") != FORMAT_VERSION:
        version = meta.get("format_version") if isinstance(meta, dict) else None
        raise GrhpModelError(f"{config_path}: not a GRHP checkpoint config of format {FORMAT_VERSION} "
                             f"(format_version={version!r})")
    layout = {"features": list(FEATURES), "relations": list(RELATIONS), "pair_features": list(PAIR_FEATURES),
              "actions": [a.value for a in ACTIONS]}
    for key, expected in layout.items():
        if meta.get(key) != expected:
            raise GrhpModelError(f"{config_path}: its {key} layout differs from this pegboard's; retrain with "
                                 "`pegboard train grhp`")
    try:
        cfg = NetConfig(**meta["net"])
    except (KeyError, TypeError) as err:
        raise GrhpModelError(f"{config_path}: bad 'net' section ({err})") from None
    try:
        data = read_bytes_limited(weights_path, max_bytes=MAX_WEIGHTS_BYTES)
    except InputError as err:
        raise GrhpModelError(f"GRHP checkpoint weights: {err}") from None
    digest = hashlib.sha256(data).hexdigest()
    if digest != meta.get("weights_sha256"):
        raise GrhpModelError(f"{weights_path}: sha256 {digest[:12]}... is not the {CONFIG_FILE}'s "
                             f"{str(meta.get('weights_sha256'))[:12]}... (corrupt or from another run)")
    from safetensors.torch import load

    try:
        tensors = load(data)
    except Exception as err:  # safetensors raises its own error types for malformed bytes
        raise GrhpModelError(f"{weights_path}: not a safetensors file ({err})") from None
    net = GrhpNet(cfg)
    try:
        net.load_state_dict(tensors, strict=True)
    except RuntimeError as err:
        first = str(err).strip().splitlines()[0:2]
        raise GrhpModelError(f"{weights_path}: tensors do not fit the configured network ({' '.join(first)})") \
            from None
    if not all(torch.isfinite(p).all() for p in net.parameters()):
        raise GrhpModelError(f"{weights_path}: holds non-finite weights")
    net.eval()
    return net


def shipped_model_dir() -> Path:
    """Where the shipped C4 checkpoint lives inside the installed package."""
    return Path(str(resources.files("pegboard") / "data" / "models" / "grhp"))


@functools.lru_cache(maxsize=4)
def _cached(directory: str) -> GrhpNet:
    """One loaded network per checkpoint directory and process (read-only after loading)."""
    return load_checkpoint(Path(directory))


def load_shipped() -> GrhpNet:
    """The shipped checkpoint (loaded once per process)."""
    return _cached(str(shipped_model_dir()))


@contextlib.contextmanager
def _single_thread() -> Iterator[None]:
    """One torch thread inside the block (the graphs are tiny: thread hand-offs cost more than they save), and
    the caller's setting back afterwards (torch keeps it process-wide)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def plan_grhp(
    observation: Observation, instruction: str, *, mask: Mask = Mask.PRECONDITIONS, model_dir: Path | None = None
) -> GrhpResult:
    """Plan the instruction on the observation with C4 (see the module docstring).

    ``model_dir`` defaults to the shipped checkpoint. Raises
    :class:`~pegboard.planning.decompose.instructions.PairSelectionError` (a ValueError) when the instruction
    selects nothing in the observation, :class:`GrhpModelError` when the checkpoint cannot be loaded.
    """
    start = time.perf_counter()
    net = _cached(str(model_dir)) if model_dir is not None else load_shipped()
    pairs = select_pairs(observation, instruction)
    with _single_thread(), torch.inference_mode():
        result = decode(net, observation, pairs, mask=mask)
    return dataclasses.replace(result, seconds=time.perf_counter() - start)


def grhp_planner(mask: Mask = Mask.PRECONDITIONS) -> Callable[[Observation, str], tuple[GlobalPlan | None,
                                                                                        dict[str, Any]]]:
    """A bench baseline (observation, instruction) -> (plan or None, what the planner reports) decoding with
    ``mask`` and the shipped weights: C4 is ``grhp_planner()``."""
    def plan(observation: Observation, instruction: str) -> tuple[GlobalPlan | None, dict[str, Any]]:
        result = plan_grhp(observation, instruction, mask=mask)
        return result.plan, {"planner_s": round(result.seconds, 4), "steps": len(result.steps),
                             "mask": mask.value, "failure": result.failure}
    return plan
