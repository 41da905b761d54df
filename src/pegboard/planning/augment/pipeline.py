"""Stage S entry point (Algorithm 3): local DAGs + observation -> augmented local DAGs."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from enum import Enum

import numpy as np

from pegboard.model import Category, LocalPlan, Observation, PartKind
from pegboard.planning.augment.edits import (
    AugmentError,
    EditTargets,
    Flags,
    apply_edits,
    bind_parameters,
    sanitise_edges,
)
from pegboard.planning.augment.features import FeatureError, anchors, features, pair_view
from pegboard.planning.augment.network import ACTIONS, JSTransModel
from pegboard.world.perceived import perceived_part, perceived_state
from pegboard.world.state import SYMMETRY_DEG

LOG = logging.getLogger(__name__)


def held_part(observation: Observation) -> str | None:
    """The part perception believes is in the gripper, if any."""
    held = next((t.args[0] for t in perceived_state(observation) if t.key == "holding"), None)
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
    observation: Observation, male: str, female: str, held: str | None | _Lookup = LOOKUP
) -> EditTargets:
    """What the edits act on: the perceived held part (``held``, else read from the observation) and every
    perceived blocker resting on the male or the female."""
    if held is LOOKUP:
        held = held_part(observation)
    assert not isinstance(held, _Lookup)
    blockers = tuple(
        sorted((i.rests_on, i.id) for i in observation.instances if i.rests_on in (male, female))
    )
    return EditTargets(male=male, female=female, held=held, blockers=blockers)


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
    """Table III edits, then edge sanitisation and parameter binding; records the added node ids."""
    nodes, edges, added = apply_edits(plan, flags, targets)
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
        supportive_added=[*plan.supportive_added, *added],
    )


def _unanchored(plan: LocalPlan, observation: Observation) -> LocalPlan:
    LOG.warning("local plan %s has no insert step; left unaugmented", plan.pair_id)
    return plan.model_copy(update={"nodes": bind_parameters(plan.nodes, observation)})


def augment_plan(
    plan: LocalPlan, observation: Observation, model: JSTransModel, *, held: str | None | _Lookup = LOOKUP
) -> LocalPlan:
    """Augment one local plan: features -> flags -> Table III edits -> sanitised edges -> bound parameters.

    ``held`` is the perceived held part when the caller already knows it (see :func:`held_part`)."""
    ends = anchors(plan)
    if ends is None:
        return _unanchored(plan, observation)
    male, female = ends
    try:
        flags, probs = decide(model, observation, male, female)
    except FeatureError as err:
        raise AugmentError(f"local plan {plan.pair_id}: {err}") from err
    LOG.debug("pair %s: p=%s flags=%s", plan.pair_id, np.round(probs, 3).tolist(), flags)
    return edit_plan(plan, observation, flags, edit_targets(observation, male, female, held))


def augment(
    local_plans: Sequence[LocalPlan], observation: Observation, model: JSTransModel | None = None
) -> list[LocalPlan]:
    """Stage S: augment every local plan (``model`` defaults to the shipped checkpoint).

    All pairs of the observation go through the mapper as one batch (same result as one at a time)."""
    if model is None:
        from pegboard.planning.augment.network import load_shipped

        model = load_shipped()
    held = held_part(observation)
    ends = [anchors(p) for p in local_plans]
    rows: list[np.ndarray] = []
    for plan, end in zip(local_plans, ends, strict=True):
        if end is not None:
            try:
                rows.append(features(pair_view(observation, *end), model.reference, model.feature_kind))
            except FeatureError as err:
                raise AugmentError(f"local plan {plan.pair_id}: {err}") from err
    probs = iter(model.probabilities(np.stack(rows)) if rows else [])
    out: list[LocalPlan] = []
    for plan, end in zip(local_plans, ends, strict=True):
        if end is None:
            out.append(_unanchored(plan, observation))
            continue
        p = next(probs)
        flags = thresholded(model, observation, end[1], p)
        LOG.debug("pair %s: p=%s flags=%s", plan.pair_id, np.round(p, 3).tolist(), flags)
        out.append(edit_plan(plan, observation, flags, edit_targets(observation, *end, held)))
    return out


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


def augment_argmax_rule(local_plans: Sequence[LocalPlan], observation: Observation) -> list[LocalPlan]:
    """Stage S with :func:`argmax_rule_flags` instead of the learned mapper (the same Table III edits)."""
    held = held_part(observation)
    out: list[LocalPlan] = []
    for plan in local_plans:
        end = anchors(plan)
        if end is None:
            out.append(_unanchored(plan, observation))
            continue
        flags = argmax_rule_flags(observation, *end)
        out.append(edit_plan(plan, observation, flags, edit_targets(observation, *end, held)))
    return out
