"""Property tests of stage S over random scenes from the generator's whole space (issue 9).

Scenes: :func:`pegboard.scenes.generator.generate_scene` with random specs (1-8 pairs, dependent or
independent, every task mode, any variant and holding rate), optionally with up to four extra small pegs
stacked on goal parts or on each other (chains and several blockers on one part, which the generator alone
never makes), goal males moved onto other goal parts (chains across pairs) and a goal part of any role in the
gripper. Perception is the oracle backend, so the perceived relations are exactly the true ones; each
pair's input plan is its oracle local plan stripped to basic actions, or the stage-D canonical fallback.

1. Every supportive need the truth has -- every link of the blocker chain above the pair's male and female,
   a held part in the way, a misaligned hole -- is covered by a JS-Trans edit or by a ``FAIL:`` line of the
   stage's report for that pair.
2. Per-pair augmented plans of pairs that need no other pair (their female is fixed at the start) dry-run
   cleanly on the truth: always when the flags are the true needs, and with the shipped JS-Trans whenever the
   report has no ``FAIL:`` line for the pair.

The default run is bounded and derandomized; ``make test-slow`` runs a longer random profile.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from pegboard.evaluation.association import associate, instances_of, translate_local_plan, translate_step
from pegboard.model import ActionName, Dependency, LocalPlan, Pair, Part, PartKind, RestRelation, Scene, TaskMode
from pegboard.perception import oracle_observation
from pegboard.planning.augment import Flags
from pegboard.planning.augment.network import JSTransModel, load_shipped
from pegboard.planning.augment.pipeline import augment_with_report, edit_plan, edit_targets
from pegboard.planning.decompose.loop import canonical_plan
from pegboard.planning.decompose.sanity import PairContext
from pegboard.scenes.catalogue import CATALOGUE
from pegboard.scenes.generator import GenerationError, SceneSpec, generate_scene
from pegboard.world.checker import dry_run
from pegboard.world.oracle import OracleError, local_plan
from pegboard.world.perceived import perceived_kinds, perceived_state
from pegboard.world.state import initial_state
from pegboard.world.tokens import tok

BASIC = (ActionName.LOCALIZE, ActionName.PICK, ActionName.INSERT)
DEFAULT = settings(max_examples=30, deadline=None, derandomize=True, database=None,
                   suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
LONG = settings(max_examples=400, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


@st.composite
def scenes(draw: st.DrawFn) -> Scene:
    """A generated scene, then (each optional) up to two goal males moved onto other goal parts, a goal part
    put in an empty gripper, and up to four extra small pegs stacked on goal parts or on earlier extras."""
    spec = SceneSpec(
        scene_id="prop",
        n_pairs=draw(st.integers(1, 8)),
        dependency=draw(st.sampled_from(list(Dependency))),
        mode=draw(st.sampled_from(list(TaskMode))),
        variant_rate=draw(st.sampled_from((0.0, 0.45, 1.0))),
        holding_rate=draw(st.sampled_from((0.0, 0.15, 1.0))),
    )
    try:
        scene = generate_scene(spec, draw(st.integers(0, 2**31 - 1)))
    except GenerationError:
        assume(False)
        raise
    parts = {p.id: p for p in scene.parts}
    goal_parts = [pid for p in scene.goal_pairs for pid in (p.male, p.female)]

    def free(pid: str) -> bool:
        part = parts[pid]
        return (not part.in_gripper and part.rests_on is None and part.mounted_on is None
                and part.kind in (PartKind.PEG, PartKind.GEAR) and not any(q.rests_on == pid for q in parts.values()))

    def supports(pid: str) -> list[str]:
        out = [pid]
        while parts[out[-1]].rests_on is not None:
            out.append(str(parts[out[-1]].rests_on))
        return out

    # Goal males moved onto other goal parts (chains across pairs, a male on its own female) ...
    for mover, target in draw(st.lists(st.tuples(st.integers(0, 1 << 16), st.integers(0, 1 << 16)), max_size=2)):
        males = [p.male for p in scene.goal_pairs if free(p.male)]
        lowers = [pid for pid in goal_parts if parts[pid].kind is not PartKind.SHAFT and not parts[pid].in_gripper]
        if not males or not lowers:
            break
        male, lower = males[mover % len(males)], lowers[target % len(lowers)]
        if male not in supports(lower):
            parts[male] = parts[male].model_copy(update={"rests_on": lower, "rest_relation": RestRelation.STACKED})
    # ... a goal part of any role put in the empty gripper ...
    hold = draw(st.none() | st.integers(0, 1 << 16))
    holdable = [pid for pid in goal_parts if free(pid)]
    if hold is not None and holdable and not any(p.in_gripper for p in parts.values()):
        pid = holdable[hold % len(holdable)]
        parts[pid] = parts[pid].model_copy(update={"in_gripper": True})
    # ... and extra small pegs stacked on goal parts or on earlier extras.
    extras = draw(st.lists(st.tuples(st.booleans(), st.integers(0, 1 << 16)), max_size=4))
    for k, (on_last, pick) in enumerate(extras, start=1):
        bases = [p for p in parts.values() if (p.id in goal_parts or p.id.startswith("xb")) and not p.in_gripper
                 and p.kind in (PartKind.PEG, PartKind.GEAR, PartKind.HOLE)]
        if not bases:
            break
        # On the previous extra half the time, so chains three and four deep are common.
        low = parts[f"xb{k - 1}"] if on_last and k > 1 else bases[pick % len(bases)]
        cat = CATALOGUE["peg_circle_S"]
        pose = low.pose.model_copy(update={"x_m": round(low.pose.x_m + 0.005 * k, 4),
                                           "z_m": round(low.pose.z_m + 0.03 * k, 4)})
        parts[f"xb{k}"] = Part(id=f"xb{k}", kind=cat.kind, shape=cat.shape, size=cat.size, catalogue_id=cat.id,
                               nominal_mm=cat.nominal_mm, pose=pose, rests_on=low.id,
                               rest_relation=RestRelation.STACKED)
    return Scene.model_validate({**scene.model_dump(), "parts": [p.model_dump() for p in parts.values()]})


@dataclass(frozen=True)
class Needs:
    """The supportive needs the truth gives one pair, in scene ids."""

    links: tuple[tuple[str, str], ...]
    """(lower, blocker) for every true relation in the chain above the male and the female."""
    below: dict[str, tuple[str, ...]]
    """Blocker -> the parts under it down to the pair's part (its chain's lower parts)."""
    release: str | None
    """The held part, when it is in this pair's way."""
    align: str | None
    """The female, when it is misaligned."""


def truth_needs(scene: Scene, pair: Pair, picks_male: bool) -> Needs:
    """What the true initial state demands of the pair (independent of stage S's own chain code)."""
    on_top: dict[str, list[str]] = {}
    for p in scene.parts:
        if p.rests_on:
            on_top.setdefault(p.rests_on, []).append(p.id)
    links: list[tuple[str, str]] = []
    below: dict[str, tuple[str, ...]] = {pair.male: (pair.male,), pair.female: (pair.female,)}
    frontier = [pair.male, pair.female]
    while frontier:
        lower = frontier.pop()
        for upper in on_top.get(lower, []):
            if (lower, upper) == (pair.female, pair.male):
                continue  # the male lying on its own female: picking it is what moves it
            if (lower, upper) not in links:
                links.append((lower, upper))
                below[upper] = (*below[lower], upper)
                frontier.append(upper)
    held = scene.held_part
    in_way = held is not None and (held != pair.male or bool(links) or picks_male)
    misaligned = tok("misaligned", pair.female) in initial_state(scene)
    return Needs(tuple(links), below, held if in_way else None, pair.female if misaligned else None)


def input_plans(scene: Scene, inst: dict[str, str], fallback: bool) -> list[LocalPlan]:
    """Per goal pair, in instance ids: the oracle's local plan without supportive steps, or the canonical
    fallback of stage D (also used where the oracle finds no local plan)."""
    obs_state = None
    out: list[LocalPlan] = []
    for pair in scene.goal_pairs:
        plan: LocalPlan | None = None
        if not fallback:
            try:
                oracle = local_plan(scene, pair)
                plan = LocalPlan(pair_id=pair.id, male=pair.male, female=pair.female,
                                 nodes=[n for n in oracle.nodes if n.action in BASIC])
            except OracleError:
                plan = None
        if plan is None:
            obs_state = obs_state or _perceived(scene)
            ipair = pair.model_copy(update={"male": inst[pair.male], "female": inst[pair.female]})
            steps = canonical_plan(PairContext(pair=ipair, start=obs_state[0], kinds=obs_state[1]))
            out.append(LocalPlan(pair_id=pair.id, male=ipair.male, female=ipair.female, nodes=steps))
        else:
            out.append(translate_local_plan(plan, inst))
    return out


def _perceived(scene: Scene):  # type: ignore[no-untyped-def]
    obs = oracle_observation(scene)
    return perceived_state(obs), perceived_kinds(obs)


MAPPERS = ("shipped", "silent", "eager")
"""The shipped JS-Trans; the same with thresholds that never fire (every need must then be a FAIL line); and
with thresholds that always fire (every edit is tried, also where it is not needed)."""


@pytest.fixture(scope="module")
def models() -> dict[str, JSTransModel]:
    """The mappers of :data:`MAPPERS` by name."""
    shipped = load_shipped()
    return {
        "shipped": shipped,
        "silent": replace(shipped, thresholds=dict.fromkeys(shipped.thresholds, 1.0)),
        "eager": replace(shipped, thresholds=dict.fromkeys(shipped.thresholds, -1.0)),
    }


def _mentions(lines: list[str], pair_id: str, token: str) -> bool:
    return any(f": {pair_id} " in line and token in line for line in lines)


def check_coverage(scene: Scene, fallback: bool, model: JSTransModel) -> None:
    """Property 1 on one scene."""
    obs = oracle_observation(scene)
    inst = instances_of(obs, scene)
    assume(all(p.male in inst and p.female in inst for p in scene.goal_pairs))
    plans = input_plans(scene, inst, fallback)
    augmented, report = augment_with_report(plans, obs, model)
    to_scene = associate(obs, scene)
    for pair, before, after in zip(scene.goal_pairs, plans, augmented, strict=True):
        order = [translate_step(n, to_scene) for n in after.topological_order()]
        picks_male = any(n.action is ActionName.PICK and n.target == inst[pair.male] for n in before.nodes)
        needs = truth_needs(scene, pair, picks_male)
        fail = report.fail
        steps = [s.describe() for s in order]
        for lower, blocker in needs.links:
            covered = f"remove({lower}, blocker={blocker})" in steps or any(
                _mentions(fail, pair.id, f"clear({inst[y]})") for y in needs.below[lower])
            assert covered, (pair.id, lower, blocker, steps, fail)
        if needs.release is not None:
            rel = f"release({needs.release})"
            repicked = needs.release != pair.male or (
                rel in steps and f"pick({pair.male})" in steps[steps.index(rel):])
            assert (rel in steps and repicked) or _mentions(fail, pair.id, "gripper_free"), (pair.id, steps, fail)
        if needs.align is not None:
            assert f"align({needs.align})" in steps or _mentions(fail, pair.id, f"aligned({inst[needs.align]})"), (
                pair.id, steps, fail)
        # No duplicate supportive step survives augmenting.
        supportive = [s for s in steps if s.split("(")[0] in ("release", "remove", "align")]
        assert len(supportive) == len(set(supportive)), steps


def _needs_no_other_pair(scene: Scene, pair: Pair) -> bool:
    return tok("fixed", pair.female) in initial_state(scene)


def check_independent_pairs_run(scene: Scene, fallback: bool, model: JSTransModel) -> None:
    """Property 2 on one scene."""
    obs = oracle_observation(scene)
    inst = instances_of(obs, scene)
    assume(all(p.male in inst and p.female in inst for p in scene.goal_pairs))
    plans = input_plans(scene, inst, fallback)
    to_scene = associate(obs, scene)
    augmented, report = augment_with_report(plans, obs, model)
    jstrans = dict(zip([p.id for p in scene.goal_pairs], augmented, strict=True))

    def runs(plan: LocalPlan, pair: Pair) -> bool:
        return dry_run(scene, [translate_step(n, to_scene) for n in plan.topological_order()],
                       goals=[pair]).executable

    for pair, plan in zip(scene.goal_pairs, plans, strict=True):
        if not _needs_no_other_pair(scene, pair):
            continue
        picks_male = any(n.action is ActionName.PICK and n.target == inst[pair.male] for n in plan.nodes)
        needs = truth_needs(scene, pair, picks_male)
        flags = Flags(release=needs.release is not None, remove=bool(needs.links), align=needs.align is not None)
        true_flags = edit_plan(plan, obs, flags, edit_targets(obs, inst[pair.male], inst[pair.female]))
        assert runs(true_flags, pair), (pair.id, [n.describe() for n in true_flags.topological_order()])
        if not any(f": {pair.id} " in line for line in report.fail):
            assert runs(jstrans[pair.id], pair), (pair.id, [n.describe() for n in jstrans[pair.id].nodes])


@DEFAULT
@given(scene=scenes(), fallback=st.booleans(), mapper=st.sampled_from(MAPPERS))
def test_every_true_supportive_need_is_an_edit_or_a_fail_line(
    scene: Scene, fallback: bool, mapper: str, models: dict[str, JSTransModel]
) -> None:
    check_coverage(scene, fallback, models[mapper])


@DEFAULT
@given(scene=scenes(), fallback=st.booleans(), mapper=st.sampled_from(MAPPERS))
def test_augmented_plans_of_self_contained_pairs_dry_run(
    scene: Scene, fallback: bool, mapper: str, models: dict[str, JSTransModel]
) -> None:
    check_independent_pairs_run(scene, fallback, models[mapper])


@pytest.mark.slow
@LONG
@given(scene=scenes(), fallback=st.booleans(), mapper=st.sampled_from(MAPPERS))
def test_every_true_supportive_need_is_covered_long(
    scene: Scene, fallback: bool, mapper: str, models: dict[str, JSTransModel]
) -> None:
    check_coverage(scene, fallback, models[mapper])


@pytest.mark.slow
@LONG
@given(scene=scenes(), fallback=st.booleans(), mapper=st.sampled_from(MAPPERS))
def test_augmented_plans_of_self_contained_pairs_dry_run_long(
    scene: Scene, fallback: bool, mapper: str, models: dict[str, JSTransModel]
) -> None:
    check_independent_pairs_run(scene, fallback, models[mapper])
