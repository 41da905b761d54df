"""The two-stage sanity check (Table II): rule layer prunes with GUIDE:, dry-run FAIL: lines from the action
table, and the stage-D relaxation that leaves supportive needs to stage S."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from pegboard.model import ActionName, Pair, PairType, PartKind, PlanStep
from pegboard.planning.decompose import PairContext, dry_run_check, rule_prune
from pegboard.planning.decompose.sanity import SUPPORTIVE_TOKEN_KEYS, fan_out_removes, topological_order
from pegboard.world import ACTION_TABLE, State, Token
from pegboard.world.actions import step_for

KINDS = {"peg_1": PartKind.PEG, "hole_1": PartKind.HOLE, "peg_2": PartKind.PEG, "gear_1": PartKind.GEAR,
         "hole_2": PartKind.HOLE, "gripper": PartKind.GRIPPER}
PAIR = Pair(id="peg_1-hole_1", type=PairType.SQUARE_PEG_IN_HOLE, male="peg_1", female="hole_1")


def state(*tokens: str) -> State:
    return frozenset(Token.parse(t) for t in tokens)


BASE = ("gripper_free", "clear(peg_1)", "clear(hole_1)", "clear(peg_2)", "clear(hole_2)", "movable(peg_1)",
        "movable(peg_2)", "fixed(hole_1)", "fixed(hole_2)", "aligned(hole_1)", "aligned(hole_2)",
        "fits(peg_1,hole_1)", "fits(peg_2,hole_2)", "movable(gear_1)", "clear(gear_1)")


def ctx(*tokens: str, drop: tuple[str, ...] = ()) -> PairContext:
    return PairContext(PAIR, state(*[t for t in (*BASE, *tokens) if t not in drop]), KINDS)


def steps(*spec: tuple[str, ...]) -> list[PlanStep]:
    out = []
    for i, (action, target, *rest) in enumerate(spec, start=1):
        roles = {"into": rest[0]} if action == "insert" else ({"blocker": rest[0]} if rest else {})
        out.append(step_for(ActionName(action), target, f"v{i}", **roles))
    return out


GOOD = (("localize", "hole_1"), ("localize", "peg_1"), ("pick", "peg_1"), ("insert", "peg_1", "hole_1"))


def test_supportive_token_keys_come_from_the_action_table() -> None:
    assert SUPPORTIVE_TOKEN_KEYS == {"gripper_free", "clear", "aligned"}


def test_minimal_plan_passes() -> None:
    c = ctx()
    rules = rule_prune(steps(*GOOD), c)
    assert rules.guide == [] and rules.edges == []
    check = dry_run_check(rules.steps, rules.edges, c)
    assert check.valid and check.deferred == [] and c.goal in check.final_state


def test_dry_run_fail_lines_use_the_action_table_messages() -> None:
    c = ctx()
    plan = steps(("localize", "hole_1"), ("pick", "peg_1"), ("insert", "peg_1", "hole_1"))
    check = dry_run_check(plan, [], c)
    assert check.fail == [f"{ACTION_TABLE[ActionName.PICK].fail_message}: step v2 pick(peg_1) missing localized(peg_1)"]
    no_female = dry_run_check(steps(("localize", "peg_1"), ("pick", "peg_1"), ("insert", "peg_1", "hole_1")), [], c)
    assert no_female.fail[0].startswith("FAIL: Insert preconditions unmet: step v3")
    assert "localized(hole_1)" in no_female.fail[0]
    wrong_kind = dry_run_check(steps(("localize", "hole_1"), ("pick", "hole_1")), [], c)
    assert wrong_kind.fail[0].startswith("FAIL: Preconditions unmet: step v2 pick(hole_1): role x must be")
    assert any(line.startswith("FAIL: Goal not reached") for line in wrong_kind.fail)


def test_wrong_female_fails_on_the_goal() -> None:
    c = ctx("fits(peg_1,hole_2)")
    plan = steps(("localize", "hole_2"), ("localize", "peg_1"), ("pick", "peg_1"), ("insert", "peg_1", "hole_2"))
    check = dry_run_check(plan, [], c)
    assert check.fail == ["FAIL: Goal not reached: inserted(peg_1,hole_1) is false at the end; the plan must "
                          "insert peg_1 into hole_1"]


def test_scene_deviations_are_deferred_to_stage_s() -> None:
    # Gripper holds a distractor, the peg is under a blocker, the hole is rotated: basic plan still accepted.
    c = ctx("holding(gear_1)", "on(peg_2,peg_1)", "misaligned(hole_1)",
            drop=("gripper_free", "clear(peg_1)", "aligned(hole_1)"))
    check = dry_run_check(steps(*GOOD), [], c)
    assert check.valid, check.fail
    assert check.deferred == ["clear(peg_1) before v3", "gripper_free before v3", "aligned(hole_1) before v4"]


def test_tokens_the_plan_destroys_itself_are_failures() -> None:
    c = ctx("fits(peg_2,hole_1)")
    plan = steps(("localize", "peg_2"), ("pick", "peg_2"), ("localize", "peg_1"), ("pick", "peg_1"),
                 ("localize", "hole_1"), ("insert", "peg_1", "hole_1"))
    check = dry_run_check(plan, [], c)
    assert check.fail == ["FAIL: Preconditions unmet: step v4 pick(peg_1) missing gripper_free"]
    twice = dry_run_check(steps(*GOOD, ("insert", "peg_1", "hole_1")), [], c)
    assert "missing clear(hole_1), holding(peg_1)" in twice.fail[0]


def test_rule_layer_prunes_with_guide_lines() -> None:
    c = ctx()
    plan = steps(("localize", "hole_1"), ("localize", "hole_1"), ("localize", "peg_1"), ("pick", "peg_1"),
                 ("pick", "peg_1"), ("align", "hole_1"), ("release", "peg_2"), ("insert", "peg_1", "hole_1"))
    rules = rule_prune(plan, c, basic_only=False)
    assert [s.id for s in rules.steps] == ["v1", "v3", "v4", "v7", "v8"]
    assert rules.guide[0] == ("GUIDE: remove redundant localization: step v2 localize(hole_1) "
                              "(localized(hole_1) already true)")
    assert rules.guide[1].startswith("GUIDE: avoid repetitive picking: step v5 pick(peg_1)")
    assert rules.guide[2].startswith("GUIDE: unnecessary align: step v6 align(hole_1)")
    # release(peg_2) is not redundant (the gripper is not empty: it holds peg_1) but wrong: the dry run fails it.
    check = dry_run_check(rules.steps, rules.edges, c)
    assert check.fail == ["FAIL: Release invalid/wasteful: step v7 release(peg_2) missing holding(peg_2)"]


def test_supportive_prunes_and_basic_only() -> None:
    c = ctx()
    plan = steps(("release", "peg_1"), ("remove", "peg_1", "peg_2"), *GOOD)
    rules = rule_prune(plan, c, basic_only=False)
    assert rules.guide[0].startswith("GUIDE: supportive action redundancy: step v1 release(peg_1)")
    assert rules.guide[1].startswith("GUIDE: supportive action redundancy: step v2 remove(peg_1, blocker=peg_2)")
    basic = rule_prune(steps(("align", "hole_1"), *GOOD), ctx("misaligned(hole_1)", drop=("aligned(hole_1)",)))
    assert basic.guide == ["GUIDE: supportive action redundancy: step v1 align(hole_1): plan basic actions only "
                           "(localize, pick, insert)"]


def test_held_male_localize_is_pruned_and_needs_no_pick() -> None:
    c = ctx("holding(peg_1)", drop=("gripper_free",))
    rules = rule_prune(steps(*GOOD), c)
    assert [s.describe() for s in rules.steps] == ["localize(hole_1)", "insert(peg_1, into=hole_1)"]
    assert len(rules.guide) == 2 and "it is in the gripper" in rules.guide[1]
    assert dry_run_check(rules.steps, rules.edges, c).valid


def test_fan_out_fan_in_of_independent_removes() -> None:
    start = state(*BASE, "on(peg_2,peg_1)", "on(gear_1,hole_1)")
    plan = steps(("localize", "hole_1"), ("remove", "peg_1", "peg_2"), ("remove", "hole_1", "gear_1"),
                 ("localize", "peg_1"))
    edges = fan_out_removes(plan, start)
    assert sorted(edges) == [("v1", "v2"), ("v1", "v3"), ("v2", "v4"), ("v3", "v4")]
    assert [s.id for s in topological_order(plan, edges)] == ["v1", "v2", "v3", "v4"]
    # Dependent removes (the second clears the first's blocker) stay a chain.
    dependent = steps(("remove", "peg_1", "peg_2"), ("remove", "peg_2", "gear_1"))
    assert fan_out_removes(dependent, start) == []
    assert fan_out_removes(plan[:2], start) == []


_ACTIONS = st.sampled_from([ActionName.LOCALIZE, ActionName.PICK, ActionName.INSERT])
_PARTS = st.sampled_from(["peg_1", "hole_1", "peg_2"])


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(_ACTIONS, _PARTS, _PARTS), min_size=0, max_size=8), st.booleans())
def test_sanity_check_never_raises_and_accepts_only_goal_reaching_plans(
    raw: list[tuple[ActionName, str, str]], held: bool
) -> None:
    c = ctx("holding(peg_2)", drop=("gripper_free",)) if held else ctx()
    plan = [
        step_for(a, t, f"v{i}", into=f) if a is ActionName.INSERT else step_for(a, t, f"v{i}")
        for i, (a, t, f) in enumerate(raw, start=1)
    ]
    rules = rule_prune(plan, c)
    check = dry_run_check(rules.steps, rules.edges, c)
    if check.valid:
        assert c.goal in check.final_state
        assert all(line.startswith("GUIDE:") for line in rules.guide)
    assert all(line.startswith("FAIL:") for line in check.fail)


_TWO_PICKS_SCRIPT = """
import json
from pegboard.model import ActionName, Pair, PairType, PartKind
from pegboard.planning.decompose import PairContext, dry_run_check, rule_prune
from pegboard.world import Token
from pegboard.world.actions import step_for
kinds = {"gear_4": PartKind.GEAR, "gear_5": PartKind.GEAR, "shaft_1": PartKind.SHAFT}
start = frozenset({Token("gripper_free", ()), Token("clear", ("gear_4",)), Token("clear", ("gear_5",)),
                   Token("movable", ("gear_5",)), Token("fixed", ("gear_4",)),
                   Token("fits", ("gear_5", "gear_4"))})
ctx = PairContext(Pair(id="p", type=PairType.GEAR_ON_GEAR, male="gear_5", female="gear_4"), start, kinds)
plan = [step_for(ActionName.LOCALIZE, "gear_5", "v1"), step_for(ActionName.PICK, "gear_5", "v2"),
        step_for(ActionName.PICK, "gear_4", "v3"), step_for(ActionName.LOCALIZE, "gear_4", "v4"),
        step_for(ActionName.INSERT, "gear_4", "v5", into="gear_5")]
rules = rule_prune(plan, ctx)
print(json.dumps([rules.guide, dry_run_check(rules.steps, rules.edges, ctx).fail]))
"""


def test_guide_and_fail_lines_do_not_depend_on_the_process_hash_seed() -> None:
    # Two picks leave the optimistic dry-run state holding two parts; which one "is held" must not depend on
    # set iteration order (string hashes are randomised per process), or the retry prompts, and so the response
    # cache keys, change from one process to the next.
    import os
    import subprocess
    import sys

    outputs = set()
    for seed in ("1", "2", "3", "4", "5", "6"):
        env = {**os.environ, "PYTHONHASHSEED": seed}
        run = subprocess.run([sys.executable, "-c", _TWO_PICKS_SCRIPT], env=env, capture_output=True, text=True,
                             check=True)
        outputs.add(run.stdout)
    assert len(outputs) == 1, outputs
