"""Stage S entry point (Algorithm 3): local DAGs + observation -> augmented local DAGs."""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np

from pegboard.model import SUPPORTIVE_ACTIONS, ActionName, Category, LocalPlan, Observation, PartKind
from pegboard.planning.augment.edits import (
    AugmentError,
    EditTargets,
    Flags,
    apply_edits,
    bind_parameters,
    prune_redundant,
    sanitise_edges,
)
from pegboard.planning.augment.features import FeatureError, anchors, features, pair_view
from pegboard.planning.augment.network import ACTIONS, JSTransModel
from pegboard.world.actions import ACTION_TABLE
from pegboard.world.checker import simulate
from pegboard.world.perceived import perceived_kinds, perceived_part, perceived_state
from pegboard.world.state import SYMMETRY_DEG
from pegboard.world.tokens import State

LOG = logging.getLogger(__name__)


def held_part(observation: Observation, state: State | None = None) -> str | None:
    """The part perception believes is in the gripper, if any (``state``: the observation's perceived state,
    when the caller has it)."""
    state = perceived_state(observation) if state is None else state
    held = next((t.args[0] for t in state if t.key == "holding"), None)
    if held is None:
        # Occupied gripper without a consistent grasped instance: fall back to the most-likely grasped part.
        occupied = any(
            i.category is Category.GRIPPER and i.label("occupancy") == "occupied" for i in observation.instances
        )
        grasped = [i for i in observation.instances if "graspable" in i.groups]
        if occupied and grasped:
            held = max(grasped, key=lambda i: (i.groups["graspable"]["grasped"], i.id)).id
    return held


class _Lookup(Enum):
    """Sentinel: the held part is not known yet and must be read from the observation."""

    LOOKUP = "lookup"


LOOKUP = _Lookup.LOOKUP


def edit_targets(
    observation: Observation,
    male: str,
    female: str,
    held: str | None | _Lookup = LOOKUP,
    *,
    state: State | None = None,
) -> EditTargets:
    """What the edits act on: the perceived held part (``held``, else read from the observation) and every
    perceived ``on(blocker, lower)`` relation (the edits follow the ones above the male and the female);
    ``state`` is the observation's perceived state when the caller has it."""
    state = perceived_state(observation) if state is None else state
    if held is LOOKUP:
        held = held_part(observation, state)
    assert not isinstance(held, _Lookup)
    resting = tuple(sorted((t.args[1], t.args[0]) for t in state if t.key == "on"))
    return EditTargets(male=male, female=female, held=held, resting=resting)


def suppress_align(observation: Observation, female: str) -> bool:
    """Whether align is suppressed: the paper's gear-on-shaft rule, generalised to every female that has no
    rotational misalignment to correct — shafts and gears (only a hole fixture can be aligned) and circle
    holes (no symmetry angle; ``world.state.SYMMETRY_DEG``) — judged from what perception believes."""
    try:
        part = perceived_part(observation.instance(female))
    except KeyError:
        return True
    return part.kind is not PartKind.HOLE or part.shape not in SYMMETRY_DEG


def thresholded(model: JSTransModel, observation: Observation, female: str, probs: np.ndarray) -> Flags:
    """flag_k = 1{y_hat_k > tau_k}, then the align suppression."""
    flag = {a: bool(p > model.thresholds[a]) for a, p in zip(ACTIONS, probs, strict=True)}
    if suppress_align(observation, female):
        flag["align"] = False
    return Flags(**flag)


def decide(model: JSTransModel, observation: Observation, male: str, female: str) -> tuple[Flags, np.ndarray]:
    """Trigger probabilities and the thresholded flags (with the align suppression) for one pair."""
    x = features(pair_view(observation, male, female), model.reference, model.feature_kind)
    probs = model.probabilities(x)[0]
    return thresholded(model, observation, female, probs), probs


def edit_plan(plan: LocalPlan, observation: Observation, flags: Flags, targets: EditTargets) -> LocalPlan:
    """Stale and duplicate supportive steps pruned, the composed Table III edits, pruned again, then edge
    sanitisation and parameter binding; records the added node ids (and forgets dropped ones)."""
    nodes, edges, dropped = prune_redundant(plan.nodes, plan.chain_edges(), targets)
    if dropped:
        # Pruning made the edges explicit; the chain of the remaining nodes is kept through the contraction.
        plan = plan.model_copy(update={"nodes": nodes, "edges": sanitise_edges([n.id for n in nodes], edges)})
    nodes, edges, added = apply_edits(plan, flags, targets)
    nodes, edges, dropped_after = prune_redundant(nodes, edges, targets)
    gone = {*dropped, *dropped_after}
    nodes = bind_parameters(nodes, observation)
    edges = sanitise_edges([n.id for n in nodes], edges)
    return LocalPlan(
        pair_id=plan.pair_id,
        male=plan.male,
        female=plan.female,
        nodes=nodes,
        edges=edges,
        source=plan.source,
        attempts=plan.attempts,
        supportive_added=[i for i in [*plan.supportive_added, *added] if i not in gone],
    )


SUPPORTIVE_TOKEN_KEYS: frozenset[str] = frozenset(
    tpl.key for action in SUPPORTIVE_ACTIONS for tpl in ACTION_TABLE[action].add
)
"""Token keys a supportive action makes true (``gripper_free``, ``clear``, ``aligned``), from the action table:
a step missing one of these is a supportive need the stage left uncovered."""
FAIL_UNANCHORED = "FAIL: No insert to anchor supportive actions on"
FAIL_BLOCKER_LEFT = "FAIL: Blocker left in place"


@dataclass(frozen=True)
class PairReport:
    """What stage S did to one local plan, and the supportive needs it left uncovered."""

    pair_id: str
    flags: Flags | None
    """The thresholded triggers (None when the plan had no insert to anchor on)."""
    added: tuple[str, ...] = ()
    """Steps the edits added, described (e.g. ``remove(hole00, blocker=peg03)``)."""
    dropped: tuple[str, ...] = ()
    """Stale or duplicate supportive steps of the input plan that were pruned, described."""
    fail: tuple[str, ...] = ()
    """``FAIL:`` lines (see :func:`uncovered_needs` and :func:`blockers_left`)."""


@dataclass(frozen=True)
class AugmentReport:
    """Stage S's report for one observation: one :class:`PairReport` per local plan, in input order."""

    scene_id: str
    pairs: tuple[PairReport, ...]

    @property
    def fail(self) -> list[str]:
        """Every pair's ``FAIL:`` lines, in pair order."""
        return [line for p in self.pairs for line in p.fail]


def _described(plan: LocalPlan) -> dict[str, str]:
    return {n.id: n.describe() for n in plan.nodes}


def uncovered_needs(
    before: LocalPlan,
    after: LocalPlan,
    observation: Observation,
    *,
    perceived: tuple[State, dict[str, PartKind]] | None = None,
) -> list[str]:
    """``FAIL:`` lines for the augmented plan, from a dry run of it (in its topological order) on the
    *perceived* initial state: every step missing a token that a supportive action provides (a blocker no
    remove clears, a held part no release frees, a rotated hole no align turns), and every unmet precondition
    or grounding error the edits introduced (absent from the same dry run of the input plan). Preconditions
    that only other pairs can provide (a hub gear that another pair mounts) are not stage S's and are not
    reported. Each line is the action's Table II message, the pair, the step and the missing tokens.
    ``perceived`` is the observation's (perceived state, perceived kinds) when the caller has them."""
    state, kinds = perceived or (perceived_state(observation), perceived_kinds(observation))
    pre_existing = {
        (o.step.id, item)
        for o in simulate(before.topological_order(), state, kinds)
        for item in [*o.missing, *([o.error] if o.error else [])]
    }
    lines: list[str] = []
    for o in simulate(after.topological_order(), state, kinds):
        message = ACTION_TABLE[o.step.action].fail_message
        if o.error and (o.step.id, o.error) not in pre_existing:
            lines.append(f"{message}: {after.pair_id} {o.step.describe()}: {o.error.split(': ', 1)[-1]}")
        missing = [t for t in o.missing
                   if t.split("(", 1)[0] in SUPPORTIVE_TOKEN_KEYS or (o.step.id, t) not in pre_existing]
        if missing:
            lines.append(f"{message}: {after.pair_id} {o.step.describe()} missing {', '.join(missing)}")
    return lines


def blockers_left(plan: LocalPlan, targets: EditTargets) -> list[str]:
    """``FAIL:`` lines for perceived relations in the blocker chain above the pair's parts that no remove of the
    plan clears (the male lying on its own female excepted: its pick lifts it off). The dry run cannot see
    these when perception also reports the lower part visible (``on`` and ``clear`` both believed)."""
    removed = {(n.target, n.params.get("blocker")) for n in plan.nodes if n.action is ActionName.REMOVE}
    return [
        f"{FAIL_BLOCKER_LEFT}: {plan.pair_id} on({blocker},{lower}) is perceived and no remove clears it"
        for lower, blocker in targets.blockers
        if (lower, blocker) not in removed and (lower, blocker) != (targets.female, targets.male)
    ]


def _report(
    before: LocalPlan, after: LocalPlan, observation: Observation, flags: Flags, targets: EditTargets,
    perceived: tuple[State, dict[str, PartKind]],
) -> PairReport:
    old, new = _described(before), _described(after)
    return PairReport(
        pair_id=before.pair_id,
        flags=flags,
        added=tuple(new[i] for i in after.supportive_added if i in new and i not in old),
        dropped=tuple(d for i, d in old.items() if i not in new),
        fail=(*uncovered_needs(before, after, observation, perceived=perceived), *blockers_left(after, targets)),
    )


def _unanchored(plan: LocalPlan, observation: Observation) -> tuple[LocalPlan, PairReport]:
    LOG.warning("local plan %s has no insert step; left unaugmented", plan.pair_id)
    line = f"{FAIL_UNANCHORED}: {plan.pair_id} has no insert of its male into its female; left unaugmented"
    return plan.model_copy(update={"nodes": bind_parameters(plan.nodes, observation)}), PairReport(
        plan.pair_id, None, fail=(line,)
    )


def augment_plan(
    plan: LocalPlan, observation: Observation, model: JSTransModel, *, held: str | None | _Lookup = LOOKUP
) -> LocalPlan:
    """Augment one local plan: features -> flags -> Table III edits -> sanitised edges -> bound parameters.

    ``held`` is the perceived held part when the caller already knows it (see :func:`held_part`)."""
    ends = anchors(plan)
    if ends is None:
        return _unanchored(plan, observation)[0]
    male, female = ends
    try:
        flags, probs = decide(model, observation, male, female)
    except FeatureError as err:
        raise AugmentError(f"local plan {plan.pair_id}: {err}") from err
    LOG.debug("pair %s: p=%s flags=%s", plan.pair_id, np.round(probs, 3).tolist(), flags)
    return edit_plan(plan, observation, flags, edit_targets(observation, male, female, held))


FlagSource = Callable[[Sequence[tuple[str, str]]], list[Flags]]
"""(male, female) of every anchored plan -> their flags, in the same order."""


def _augment_all(
    local_plans: Sequence[LocalPlan], observation: Observation, flags_for: FlagSource
) -> tuple[list[LocalPlan], AugmentReport]:
    perceived = (perceived_state(observation), perceived_kinds(observation))
    held = held_part(observation, perceived[0])
    ends = [anchors(p) for p in local_plans]
    flags = iter(flags_for([e for e in ends if e is not None]))
    out: list[LocalPlan] = []
    reports: list[PairReport] = []
    for plan, end in zip(local_plans, ends, strict=True):
        if end is None:
            augmented, report = _unanchored(plan, observation)
        else:
            f = next(flags)
            targets = edit_targets(observation, *end, held, state=perceived[0])
            augmented = edit_plan(plan, observation, f, targets)
            report = _report(plan, augmented, observation, f, targets, perceived)
        for line in report.fail:
            LOG.warning("stage S: %s", line)
        out.append(augmented)
        reports.append(report)
    return out, AugmentReport(scene_id=observation.scene_id, pairs=tuple(reports))


def augment_with_report(
    local_plans: Sequence[LocalPlan], observation: Observation, model: JSTransModel | None = None
) -> tuple[list[LocalPlan], AugmentReport]:
    """Stage S (``model`` defaults to the shipped checkpoint) and its report, whose ``FAIL:`` lines name every
    supportive need the augmented plans leave uncovered on the perceived state (:func:`uncovered_needs`,
    :func:`blockers_left`).

    All pairs of the observation go through the mapper as one batch (same result as one at a time)."""
    if model is None:
        from pegboard.planning.augment.network import load_shipped

        model = load_shipped()
    mapper = model

    def flags_for(ends: Sequence[tuple[str, str]]) -> list[Flags]:
        rows: list[np.ndarray] = []
        for male, female in ends:
            try:
                rows.append(features(pair_view(observation, male, female), mapper.reference, mapper.feature_kind))
            except FeatureError as err:
                raise AugmentError(f"pair {male} -> {female}: {err}") from err
        if not rows:
            return []
        probs = mapper.probabilities(np.stack(rows))
        out = [thresholded(mapper, observation, female, p) for (_, female), p in zip(ends, probs, strict=True)]
        for (male, female), p, f in zip(ends, probs, out, strict=True):
            LOG.debug("pair %s -> %s: p=%s flags=%s", male, female, np.round(p, 3).tolist(), f)
        return out

    return _augment_all(local_plans, observation, flags_for)


def augment(
    local_plans: Sequence[LocalPlan], observation: Observation, model: JSTransModel | None = None
) -> list[LocalPlan]:
    """Stage S: augment every local plan (``model`` defaults to the shipped checkpoint); the report's ``FAIL:``
    lines are logged (see :func:`augment_with_report` to keep them)."""
    return augment_with_report(local_plans, observation, model)[0]


def argmax_rule_flags(observation: Observation, male: str, female: str) -> Flags:
    """JS-Trans's simplest replacement: the supportive flags read off the argmax group labels.

    release when the gripper is seen occupied and the male is not the grasped part; remove when the male or
    the female is seen occluded; align when the female is seen misaligned (with the same align suppression).
    It reads the same groups as JS-Trans's Delta_JS (peg: visibility, graspable; hole: rotation, visibility;
    tool: occupancy), so the comparison isolates what the learned mapping adds over thresholding at 0.5.
    """
    try:
        view = pair_view(observation, male, female)
    except FeatureError as err:
        raise AugmentError(f"pair {male} -> {female}: {err}") from err
    release = view.tool.label("occupancy") == "occupied" and view.male.label("graspable") != "grasped"
    remove = "occluded" in (view.male.label("visibility"), view.female.label("visibility"))
    align = "rotation" in view.female.groups and view.female.label("rotation") == "misaligned"
    return Flags(release=release, remove=remove, align=align and not suppress_align(observation, female))


def augment_argmax_rule_with_report(
    local_plans: Sequence[LocalPlan], observation: Observation
) -> tuple[list[LocalPlan], AugmentReport]:
    """Stage S with :func:`argmax_rule_flags` instead of the learned mapper (the same edits), and its report."""
    return _augment_all(
        local_plans, observation, lambda ends: [argmax_rule_flags(observation, m, f) for m, f in ends]
    )


def augment_argmax_rule(local_plans: Sequence[LocalPlan], observation: Observation) -> list[LocalPlan]:
    """Stage S with :func:`argmax_rule_flags` instead of the learned mapper (the same Table III edits)."""
    return augment_argmax_rule_with_report(local_plans, observation)[0]
