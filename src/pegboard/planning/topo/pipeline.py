"""Stage T entry points: augmented local plans (+ the observation's S0_init) -> one global sequence."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

from pegboard.model import GlobalPlan, GlobalStep, LocalPlan, Observation, PartKind
from pegboard.planning.topo.dependencies import (
    CrossInference,
    Pruning,
    add_sequential_constraints,
    infer_cross_edges,
    protect_causal_links,
    prune_redundancy,
)
from pegboard.planning.topo.graph import GlobalGraph, build_global_graph
from pegboard.planning.topo.sort import plain_sort, staged_sort
from pegboard.planning.topo.spent import SpentSteps, drop_spent_steps
from pegboard.world.perceived import perceived_kinds, perceived_state
from pegboard.world.tokens import State

LOG = logging.getLogger(__name__)

PLANNER_NAME = "topo"


@dataclass(frozen=True)
class TopoConfig:
    """Switches of stage T. The defaults are the paper's T0; the A4 ablations turn one mechanism off."""

    cross: bool = True
    """Algorithm 4 (cross-pair projection). Off = ``w.o. cross``: only safeguard (i) orders pairs."""
    prune: bool = True
    """Algorithm 5 (redundancy pruning). Off = ``w.o. prune``."""
    staged: bool = True
    """Algorithm 6 (staged sort). Off = ``w.o. stage``: a single-stage FIFO Kahn sort."""
    protect_initial: bool = True
    """Extension beyond the paper (see ``protect_causal_links``): order another pair's step that may destroy
    a token a step relies on (from its own pair, from S0_init or from a provider) before that token's
    supporter or after the step. Off = the paper's Algorithms 4-6 only. It is part of
    cross-pair inference, so ``cross=False`` turns it off too."""
    drop_spent: bool = True
    """Extension beyond the paper (see :mod:`.spent`): drop the steps that are spent at their place in the
    merged sequence (what they make true already holds; they change nothing, or cannot run and would only
    falsify tokens no later step grounds on), e.g. the second copy of a remove two pairs share, or a remove
    of another pair's male that that pair has already picked. It is pruning across pairs, so ``prune=False``
    and ``cross=False`` turn it off too."""
    resolve_mutual: bool = True
    """Reject cross edges that would close a cycle, those carrying the most widely provided tokens first
    (see dependencies.py)."""
    planner: str = PLANNER_NAME
    """Name written into the GlobalPlan."""
    strict: bool = False
    """Raise on a step that cannot be grounded instead of keeping it without token semantics."""


ABLATIONS: dict[str, TopoConfig] = {
    "T0": TopoConfig(),
    "T0 paper-only": TopoConfig(protect_initial=False, drop_spent=False, planner=f"{PLANNER_NAME}-paper"),
    "w.o. cross": TopoConfig(cross=False, planner=f"{PLANNER_NAME}-wo-cross"),
    "w.o. prune": TopoConfig(prune=False, planner=f"{PLANNER_NAME}-wo-prune"),
    "w.o. stage": TopoConfig(staged=False, planner=f"{PLANNER_NAME}-wo-stage"),
}
"""The A4 variants by the paper's names, plus ``T0 paper-only`` (T0 without the two extensions, causal-link
protection and spent-step pruning). ``w.o. cross`` drops every cross-pair inference, both extensions included;
``w.o. prune`` drops both kinds of pruning."""


@dataclass
class TopoResult:
    """The global plan plus what each algorithm did (for reports and debugging)."""

    plan: GlobalPlan
    cross: CrossInference
    pruning: Pruning = field(default_factory=Pruning)
    protection: CrossInference = field(default_factory=CrossInference)
    spent: SpentSteps = field(default_factory=SpentSteps)
    input_steps: int = 0
    ungrounded: list[str] = field(default_factory=list)
    graph: GlobalGraph | None = field(default=None, repr=False)
    """The final global graph the sequence was sorted from (every kept edge; pruned nodes gone)."""

    @property
    def reduction_ratio(self) -> float:
        """Fraction of input local steps removed by pruning (Table A4's reduction ratio)."""
        return 1.0 - len(self.plan.steps) / self.input_steps if self.input_steps else 0.0

    def summary(self) -> dict[str, object]:
        """JSON-friendly diagnostics."""
        return {
            "cross_edges": [list(e) for e in self.cross.edges],
            "rejected_cross_edges": [list(e) for e in self.cross.rejected],
            "sequential_edges": [list(e) for e in self.cross.sequential],
            "pruned_edges": [list(e) for e in self.pruning.removed_edges],
            "bypass_edges": [list(e) for e in self.pruning.bypass_edges],
            "removed_nodes": list(self.pruning.removed_nodes),
            "ungrounded": list(self.ungrounded),
            "protection_edges": [list(e) for e in self.protection.edges],
            "rejected_protection_edges": [list(e) for e in self.protection.rejected],
            "spent_nodes": list(self.spent.removed_nodes),
            "input_steps": self.input_steps,
            "output_steps": len(self.plan.steps),
        }


def merge(
    local_plans: Sequence[LocalPlan],
    s0: State,
    kinds: dict[str, PartKind],
    scene_id: str,
    config: TopoConfig | None = None,
) -> TopoResult:
    """Run TOPO from an explicit initial token state and part kinds (the core of :func:`topo`).

    Raises :class:`~pegboard.planning.topo.graph.TopoInputError` for unusable input and
    :class:`~pegboard.planning.topo.graph.TopoCycleError` naming the cycle when the graph is not a DAG.
    """
    cfg = config or TopoConfig()
    graph, deltas = build_global_graph(local_plans, s0, kinds, strict=cfg.strict)
    cross = CrossInference()
    if cfg.cross:
        cross = infer_cross_edges(graph, deltas, s0, resolve_mutual=cfg.resolve_mutual)
    pruning = prune_redundancy(graph, deltas) if cfg.prune else Pruning()
    protecting = cfg.cross and cfg.protect_initial
    dropping = cfg.cross and cfg.prune and cfg.drop_spent
    protection = (
        protect_causal_links(graph, deltas, s0, spent_dropped=dropping) if protecting else CrossInference()
    )
    # Safeguard (i) after the protection (it only adds edges into roots, which pruning never touches), so
    # the sequential chain follows any order the protected links impose instead of the input order.
    if len(local_plans) > 1 and not cross.edges:
        cross.sequential = add_sequential_constraints(graph)
    order = staged_sort(graph, s0) if cfg.staged else plain_sort(graph, s0)
    spent = SpentSteps()
    if dropping:
        order, spent = drop_spent_steps(graph, order, s0, kinds)
    steps = [GlobalStep(gid=g, pair_id=graph.nodes[g].pair_id, step=graph.nodes[g].step) for g in order]
    LOG.debug(
        "topo %s: %d cross edges (%d rejected), %d sequential, %d pruned edges, %d nodes removed, %d spent",
        scene_id, len(cross.edges), len(cross.rejected), len(cross.sequential),
        len(pruning.removed_edges), len(pruning.removed_nodes), len(spent.removed_nodes),
    )
    plan = GlobalPlan(scene_id=scene_id, planner=cfg.planner, steps=steps)
    return TopoResult(
        plan=plan,
        cross=cross,
        pruning=pruning,
        protection=protection,
        spent=spent,
        input_steps=sum(len(p.nodes) for p in local_plans),
        ungrounded=list(graph.ungrounded),
        graph=graph,
    )


def topo(
    local_plans: Sequence[LocalPlan],
    observation: Observation,
    scene_id: str | None = None,
    config: TopoConfig | None = None,
) -> GlobalPlan:
    """Stage T: merge augmented local plans into one global sequence against the perceived S0_init."""
    s0 = perceived_state(observation)
    kinds = perceived_kinds(observation)
    return merge(local_plans, s0, kinds, scene_id or observation.scene_id, config).plan
