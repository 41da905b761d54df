"""TOPO on the action semantics: gripper blocks, mutual edges resolved by what they provide, clear guarded,
localized consumed by motion, and pruning that keeps what a later step needs.

Each scene is written by hand as an initial token state, part kinds and local plans (what the oracle plans
for each pair alone); every merged sequence is executed step by step with the action table from S0, and
every test runs over every order of the pairs (and a reversed node list), since the result must not depend
on either.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import networkx as nx
import pytest

from pegboard.graphs import is_linear_extension
from pegboard.model import ActionName, LocalPlan, PartKind, PlanStep
from pegboard.planning.topo import TopoConfig, TopoCycleError, build_global_graph, merge
from pegboard.planning.topo.graph import gripper_blocks, uses_gripper
from pegboard.planning.topo.pipeline import TopoResult
from pegboard.planning.topo.sort import staged_sort
from pegboard.world.checker import simulate
from pegboard.world.tokens import State, Token

PEG, HOLE, GEAR, SHAFT = PartKind.PEG, PartKind.HOLE, PartKind.GEAR, PartKind.SHAFT


def state(*tokens: str) -> State:
    return frozenset(Token.parse(t) for t in tokens)


def step(text: str, index: int) -> PlanStep:
    """``pick peg_1`` / ``insert peg_1 into=hole_1`` / ``remove hole_1 blocker=peg_2``."""
    action, target, *roles = text.split()
    params = dict(r.split("=") for r in roles)
    return PlanStep(id=f"v{index}", action=ActionName(action), target=target, params=params)


def plan(pair: str, male: str, female: str, *steps: str, reverse_nodes: bool = False) -> LocalPlan:
    """A chain plan; with ``reverse_nodes`` the node list is reversed and the chain given as explicit edges."""
    nodes = [step(s, i + 1) for i, s in enumerate(steps)]
    edges = [(a.id, b.id) for a, b in itertools.pairwise(nodes)]
    if reverse_nodes:
        nodes = nodes[::-1]
    return LocalPlan(pair_id=pair, male=male, female=female, nodes=nodes, edges=edges)


@dataclass
class Case:
    """A hand-made scene: S0, kinds, and per pair (male, female, local steps)."""

    s0: State
    kinds: dict[str, PartKind]
    pairs: dict[str, tuple[str, str, tuple[str, ...]]]

    def plans(self, order: tuple[str, ...], *, reverse_nodes: bool = False) -> list[LocalPlan]:
        return [plan(p, *self.pairs[p][:2], *self.pairs[p][2], reverse_nodes=reverse_nodes) for p in order]

    def orders(self) -> list[tuple[str, ...]]:
        return list(itertools.permutations(self.pairs))

    def goals(self) -> set[Token]:
        return {Token("inserted", (m, f)) for m, f, _ in self.pairs.values()}


def execute(case: Case, result: TopoResult) -> list[str]:
    """Problems when the merged sequence runs from S0: unmet preconditions, grounding errors, unmet goals."""
    steps = [s.step for s in result.plan.steps]
    trace = simulate(steps, case.s0, case.kinds)
    problems = [f"{s.gid}: {o.error or ', '.join(o.missing)}" for s, o in zip(result.plan.steps, trace, strict=True)
                if o.missing or o.error]
    final = trace.final_state
    problems += [f"goal {g} unmet" for g in sorted(case.goals(), key=str) if g not in final]
    return problems


def blocks_unsplit(result: TopoResult) -> bool:
    """No step of another pair that needs or changes the gripper runs inside a pair's gripper block."""
    assert result.graph is not None
    position = {s.gid: i for i, s in enumerate(result.plan.steps)}
    for block in set(gripper_blocks(result.graph).values()):
        if len(block) < 2:
            continue
        lo, hi = position[block[0]], position[block[-1]]
        pair = result.graph.nodes[block[0]].pair_id
        for s in result.plan.steps[lo + 1 : hi]:
            if s.pair_id != pair and uses_gripper(result.graph.nodes[s.gid]):
                return False
    return True


def merge_all(case: Case) -> list[tuple[tuple[str, ...], bool, TopoResult]]:
    out = []
    for order in case.orders():
        for reverse in (False, True):
            out.append((order, reverse, merge(case.plans(order, reverse_nodes=reverse), case.s0, case.kinds, "hand")))
    return out


def assert_executable_in_every_order(case: Case) -> list[TopoResult]:
    results = []
    for order, reverse, result in merge_all(case):
        assert execute(case, result) == [], (order, reverse, [s.gid for s in result.plan.steps])
        assert result.graph is not None
        assert is_linear_extension([s.gid for s in result.plan.steps], result.graph.dag)
        assert blocks_unsplit(result), (order, [s.gid for s in result.plan.steps])
        results.append(result)
    return results


# A spur gear goes onto a hub gear that another pair mounts on a shaft; the spur gear rests on that shaft.
HUB_ON_BLOCKED_SHAFT = Case(
    s0=state("gripper_free", "on(spur,shaft_h)", "clear(spur)", "clear(hub)", "movable(spur)", "movable(hub)",
             "fixed(shaft_h)", "aligned(shaft_h)", "aligned(hub)", "aligned(spur)", "fits(spur,hub)",
             "fits(hub,shaft_h)"),
    kinds={"spur": GEAR, "hub": GEAR, "shaft_h": SHAFT},
    pairs={
        "spur_on_hub": ("spur", "hub", ("localize hub", "localize spur", "pick spur", "insert spur into=hub")),
        "hub_on_shaft": ("hub", "shaft_h", ("localize shaft_h", "remove shaft_h blocker=spur", "localize hub",
                                            "pick hub", "insert hub into=shaft_h")),
    },
)


def held(case: Case, part: str = "held_peg") -> Case:
    """The same scene with a distractor in the gripper: every pair releases it before its own first grasp."""
    s0 = (case.s0 - state("gripper_free")) | state(f"holding({part})", f"movable({part})", f"clear({part})")
    pairs = {}
    for pid, (m, f, steps) in case.pairs.items():
        first = next(i for i, s in enumerate(steps) if s.split()[0] in ("pick", "remove"))
        pairs[pid] = (m, f, (*steps[:first], f"release {part}", *steps[first:]))
    return Case(s0=s0, kinds={**case.kinds, part: PEG}, pairs=pairs)


def test_unique_provider_edge_is_kept_whatever_the_pair_order() -> None:
    # Both pairs provide each other something: the hub pair alone gives fixed(hub), while the spur pair's
    # clear(shaft_h) is also made by the hub pair's own remove. The fixed(hub) edge must win in every order.
    for result in assert_executable_in_every_order(HUB_ON_BLOCKED_SHAFT):
        assert ("hub_on_shaft::v5", "spur_on_hub::v4") in result.cross.edges


def test_mutual_gripper_edges_with_a_held_part_keep_the_unique_provider() -> None:
    # With the gripper occupied every pair's terminal also provides gripper_free to the other: the edges
    # become mutual, and the one that only carries gripper_free is the one given up.
    case = held(HUB_ON_BLOCKED_SHAFT)
    for result in assert_executable_in_every_order(case):
        assert ("hub_on_shaft::v6", "spur_on_hub::v5") in result.cross.edges
        assert ("spur_on_hub::v5", "hub_on_shaft::v3") not in result.cross.edges
        releases = [s for s in result.plan.steps if s.step.action is ActionName.RELEASE]
        assert len(releases) == 1


def test_resolving_by_input_order_would_break_the_hub_scene() -> None:
    # The failure the scarcest-first rule prevents: with every edge kept the pairs form a cycle.
    case = held(HUB_ON_BLOCKED_SHAFT)
    with pytest.raises(TopoCycleError) as info:
        merge(case.plans(tuple(case.pairs)), case.s0, case.kinds, "hand", TopoConfig(resolve_mutual=False))
    assert info.value.cycle[0] == info.value.cycle[-1]


def test_localize_then_pick_is_not_split_by_another_pairs_remove_of_that_part() -> None:
    # peg_p rests on hole_q: pair q removes it (moving it, so its localized token is gone), pair p localizes
    # and picks it. Whatever the order, q's remove never lands between p's localize and p's pick.
    case = Case(
        s0=state("gripper_free", "on(peg_p,hole_q)", "clear(peg_p)", "clear(peg_q)", "clear(hole_p)",
                 "movable(peg_p)", "movable(peg_q)", "fixed(hole_p)", "fixed(hole_q)", "aligned(hole_p)",
                 "aligned(hole_q)", "fits(peg_p,hole_p)", "fits(peg_q,hole_q)"),
        kinds={"peg_p": PEG, "peg_q": PEG, "hole_p": HOLE, "hole_q": HOLE},
        pairs={
            "q": ("peg_q", "hole_q", ("localize hole_q", "localize peg_q", "remove hole_q blocker=peg_p",
                                      "pick peg_q", "insert peg_q into=hole_q")),
            "p": ("peg_p", "hole_p", ("localize hole_p", "localize peg_p", "pick peg_p", "insert peg_p into=hole_p")),
        },
    )
    for result in assert_executable_in_every_order(case):
        gids = [s.gid for s in result.plan.steps]
        if "q::v3" in gids:  # the remove survived pruning: it runs before p looks at the peg
            assert gids.index("q::v3") < gids.index("p::v2")


def test_two_pairs_removing_the_same_blocker_keep_one_remove() -> None:
    # A chain: cap on peg_p on hole_q. Pair p must clear its own peg; pair q must clear the peg to lift it off
    # its hole. Both local plans remove the cap; the merged plan removes it once, and in every order.
    case = Case(
        s0=state("gripper_free", "on(cap,peg_p)", "on(peg_p,hole_q)", "clear(cap)", "clear(peg_q)",
                 "clear(hole_p)", "movable(cap)", "movable(peg_p)", "movable(peg_q)", "fixed(hole_p)",
                 "fixed(hole_q)", "aligned(hole_p)", "aligned(hole_q)", "fits(peg_p,hole_p)", "fits(peg_q,hole_q)"),
        kinds={"cap": PEG, "peg_p": PEG, "peg_q": PEG, "hole_p": HOLE, "hole_q": HOLE},
        pairs={
            "p": ("peg_p", "hole_p", ("localize hole_p", "remove peg_p blocker=cap", "localize peg_p", "pick peg_p",
                                      "insert peg_p into=hole_p")),
            "q": ("peg_q", "hole_q", ("localize hole_q", "localize peg_q", "remove peg_p blocker=cap",
                                      "remove hole_q blocker=peg_p", "pick peg_q", "insert peg_q into=hole_q")),
        },
    )
    for result in assert_executable_in_every_order(case):
        removes_of_cap = [s for s in result.plan.steps
                          if s.step.action is ActionName.REMOVE and s.step.params.get("blocker") == "cap"]
        assert len(removes_of_cap) == 1


def test_guarded_clear_two_blockers_on_one_hole() -> None:
    # b1 and b2 both rest on hole_q; b1 is pair p's male. Picking b1 leaves hole_q covered by b2, so p's
    # pick does not provide clear(hole_q): q keeps both removes and the remove of b1 runs before p touches b1.
    case = Case(
        s0=state("gripper_free", "on(b1,hole_q)", "on(b2,hole_q)", "clear(b1)", "clear(b2)", "clear(peg_q)",
                 "clear(hole_p)", "movable(b1)", "movable(b2)", "movable(peg_q)", "fixed(hole_p)", "fixed(hole_q)",
                 "aligned(hole_p)", "aligned(hole_q)", "fits(b1,hole_p)", "fits(peg_q,hole_q)"),
        kinds={"b1": PEG, "b2": PEG, "peg_q": PEG, "hole_p": HOLE, "hole_q": HOLE},
        pairs={
            "q": ("peg_q", "hole_q", ("localize hole_q", "localize peg_q", "remove hole_q blocker=b1",
                                      "remove hole_q blocker=b2", "pick peg_q", "insert peg_q into=hole_q")),
            "p": ("b1", "hole_p", ("localize hole_p", "localize b1", "pick b1", "insert b1 into=hole_p")),
        },
    )
    for result in assert_executable_in_every_order(case):
        gids = [s.gid for s in result.plan.steps]
        assert {"q::v3", "q::v4"} <= set(gids)
        assert gids.index("q::v3") < gids.index("p::v2")


def test_duplicate_releases_of_a_held_part_are_pruned() -> None:
    free = {f"p{k}": (f"peg_{k}", f"hole_{k}", (f"localize hole_{k}", f"localize peg_{k}", f"pick peg_{k}",
                                                f"insert peg_{k} into=hole_{k}")) for k in range(3)}
    tokens = ["gripper_free"] + [t for k in range(3) for t in (
        f"clear(peg_{k})", f"clear(hole_{k})", f"movable(peg_{k})", f"fixed(hole_{k})", f"aligned(hole_{k})",
        f"fits(peg_{k},hole_{k})")]
    kinds = {**{f"peg_{k}": PEG for k in range(3)}, **{f"hole_{k}": HOLE for k in range(3)}}
    case = held(Case(s0=state(*tokens), kinds=kinds, pairs=free))
    for result in assert_executable_in_every_order(case):
        assert sum(s.step.action is ActionName.RELEASE for s in result.plan.steps) == 1
        assert len(result.pruning.removed_nodes) == 2


def test_part_held_from_the_start_is_used_by_one_pair_and_inserted_by_another() -> None:
    # The gripper starts with peg_h (pair h's male). Pair a aligns its hole with that peg, then releases it
    # and uses its own peg. Merged: a aligns first, h inserts the peg, a's release is redundant.
    case = Case(
        s0=state("holding(peg_h)", "clear(peg_a)", "clear(hole_a)", "clear(hole_h)", "movable(peg_a)",
                 "movable(peg_h)", "fixed(hole_a)", "fixed(hole_h)", "misaligned(hole_a)", "aligned(hole_h)",
                 "fits(peg_a,hole_a)", "fits(peg_h,hole_a)", "fits(peg_h,hole_h)"),
        kinds={"peg_a": PEG, "peg_h": PEG, "hole_a": HOLE, "hole_h": HOLE},
        pairs={
            "a": ("peg_a", "hole_a", ("localize hole_a", "align hole_a", "localize peg_a", "release peg_h",
                                      "pick peg_a", "insert peg_a into=hole_a")),
            "h": ("peg_h", "hole_h", ("localize hole_h", "insert peg_h into=hole_h")),
        },
    )
    for result in assert_executable_in_every_order(case):
        gids = [s.gid for s in result.plan.steps]
        assert "a::v4" not in gids
        assert gids.index("a::v2") < gids.index("h::v2") < gids.index("a::v5")


def test_pruning_keeps_a_step_an_uncovered_later_step_needs() -> None:
    # Pair q's localize(hole_q) is also in pair p's net change (p localizes hole_q to lift its peg off it and
    # never moves the hole), so it is covered at q's pick; but q's align of hole_q, between the two, needs it
    # and has no provider of its own: the localize must stay.
    case = Case(
        s0=state("gripper_free", "clear(peg_p)", "clear(peg_q)", "clear(hole_p)", "clear(hole_q)",
                 "movable(peg_p)", "movable(peg_q)", "fixed(hole_p)", "fixed(hole_q)", "aligned(hole_p)",
                 "misaligned(hole_q)", "fits(peg_p,hole_p)", "fits(peg_q,hole_q)"),
        kinds={"peg_p": PEG, "peg_q": PEG, "hole_p": HOLE, "hole_q": HOLE},
        pairs={
            "p": ("peg_p", "hole_p", ("localize hole_q", "localize hole_p", "localize peg_p", "pick peg_p",
                                      "insert peg_p into=hole_p")),
            "q": ("peg_q", "hole_q", ("localize hole_q", "localize peg_q", "pick peg_q", "align hole_q",
                                      "insert peg_q into=hole_q")),
        },
    )
    for result in assert_executable_in_every_order(case):
        assert "q::v1" in {s.gid for s in result.plan.steps} or any(
            e[1] in ("q::v4", "q::v5") for e in result.cross.edges
        )


def test_staged_sort_never_splits_a_gripper_block() -> None:
    # A cross edge into the middle of pair a's pick -> align -> insert block, and one out of its pick: the
    # staged sort cannot honour both without putting b's gripper steps inside a's block, so it names a cycle
    # instead of splitting the block; with the middle edge alone, b runs before the whole block.
    case = Case(
        s0=state("gripper_free", "clear(peg_a)", "clear(peg_b)", "clear(hole_a)", "clear(hole_b)",
                 "movable(peg_a)", "movable(peg_b)", "fixed(hole_a)", "fixed(hole_b)", "misaligned(hole_a)",
                 "aligned(hole_b)", "fits(peg_a,hole_a)", "fits(peg_b,hole_b)"),
        kinds={"peg_a": PEG, "peg_b": PEG, "hole_a": HOLE, "hole_b": HOLE},
        pairs={
            "a": ("peg_a", "hole_a", ("localize hole_a", "localize peg_a", "pick peg_a", "align hole_a",
                                      "insert peg_a into=hole_a")),
            "b": ("peg_b", "hole_b", ("localize hole_b", "localize peg_b", "pick peg_b", "insert peg_b into=hole_b")),
        },
    )
    graph, _ = build_global_graph(case.plans(("a", "b")), case.s0, case.kinds)
    graph.add_edge("b::v4", "a::v4")  # into the middle of a's block
    order = staged_sort(graph, case.s0)
    assert order.index("b::v4") < order.index("a::v3")
    assert is_linear_extension(order, graph.dag)
    graph.add_edge("a::v3", "b::v3")  # a's pick before b's pick, b's insert before a's align
    assert nx.is_directed_acyclic_graph(graph.dag)
    with pytest.raises(TopoCycleError) as info:
        staged_sort(graph, case.s0)
    assert len({g.split("::")[0] for g in info.value.cycle}) == 2


# --- Supportive steps that several pairs share (issue 9, items 5/6 follow-up). The local plans are shaped as
# the pipeline writes them (stage D's canonical plan plus stage S's supportive steps: a release of the held
# part first, localizes, the removes of the blocker chains, pick, align, insert).


def test_remove_of_another_pairs_male_is_dropped_once_that_pair_picked_it() -> None:
    # peg_a (pair a's male) and d both lie on hole_b; pair b removes both. With a distractor in the gripper
    # the pairs' gripper_free edges are mutual, and in one order pair a goes first: its pick takes peg_a off
    # hole_b, so b's remove of peg_a can no longer run (on(peg_a,hole_b) false). Algorithm 5 cannot drop it:
    # the clear(hole_b) it makes is in no other pair's effects (a's pick leaves d there, the guard says not
    # clear), so the merged sequence drops it as spent, b's remove of d being the one that clears the hole.
    case = held(Case(
        s0=state("gripper_free", "on(peg_a,hole_b)", "on(d,hole_b)", "clear(peg_a)", "clear(d)", "clear(peg_b)",
                 "clear(hole_a)", "movable(peg_a)", "movable(d)", "movable(peg_b)", "fixed(hole_a)", "fixed(hole_b)",
                 "aligned(hole_a)", "aligned(hole_b)", "fits(peg_a,hole_a)", "fits(peg_b,hole_b)"),
        kinds={"peg_a": PEG, "d": PEG, "peg_b": PEG, "hole_a": HOLE, "hole_b": HOLE},
        pairs={
            "a": ("peg_a", "hole_a", ("localize hole_a", "localize peg_a", "pick peg_a", "insert peg_a into=hole_a")),
            "b": ("peg_b", "hole_b", ("localize hole_b", "localize peg_b", "remove hole_b blocker=d",
                                      "remove hole_b blocker=peg_a", "pick peg_b", "insert peg_b into=hole_b")),
        },
    ))
    spent_somewhere = False
    for result in assert_executable_in_every_order(case):
        gids = [s.gid for s in result.plan.steps]
        # b's remove of peg_a (b::v5 once the release is prepended) runs before a picks peg_a, or not at all.
        assert "b::v5" not in gids or gids.index("b::v5") < gids.index("a::v4")
        spent_somewhere |= "b::v5" in result.spent.removed_nodes
    assert spent_somewhere
    # The paper-only variant keeps the spent remove and fails in that order.
    order = next(o for o in case.orders() if o[0] == "a")
    paper = merge(case.plans(order), case.s0, case.kinds, "hand", TopoConfig(drop_spent=False))
    assert any("on(peg_a,hole_b)" in p for p in execute(case, paper))


def test_pairs_that_remove_each_others_male_share_the_removes() -> None:
    # p1 and p2 lie on h0, p0 and d1 on h1: pair q0 removes q1's male from its hole, q1 removes q0's, and
    # each remove moves a part the other pair has already localized. Ordering each remove against every
    # step that threatens it is cyclic (the remove of p1 would have to run after q1's pick of p1, because
    # q1's insert makes p1 immovable, and before q1 localizes it). Whichever pair goes first takes its male
    # off the other's hole, which is the other's remove done: that remove is spent and dropped.
    case = Case(
        s0=state("gripper_free", "on(d1,h1)", "on(p1,h0)", "on(p0,h1)", "on(p2,h0)", "clear(d1)", "clear(p0)",
                 "clear(p1)", "clear(p2)", "clear(h2)", "movable(p0)", "movable(p1)", "movable(p2)", "movable(d1)",
                 "fixed(h0)", "fixed(h1)", "fixed(h2)", "aligned(h0)", "misaligned(h1)", "aligned(h2)",
                 "fits(p0,h0)", "fits(p1,h1)", "fits(p2,h2)"),
        kinds={"p0": PEG, "p1": PEG, "p2": PEG, "d1": PEG, "h0": HOLE, "h1": HOLE, "h2": HOLE},
        pairs={
            "q0": ("p0", "h0", ("localize h0", "localize p0", "remove h0 blocker=p1", "remove h0 blocker=p2",
                                "pick p0", "insert p0 into=h0")),
            "q1": ("p1", "h1", ("localize h1", "localize p1", "remove h1 blocker=d1", "remove h1 blocker=p0",
                                "pick p1", "align h1", "insert p1 into=h1")),
            "q2": ("p2", "h2", ("localize h2", "localize p2", "pick p2", "insert p2 into=h2")),
        },
    )
    for result in assert_executable_in_every_order(case):
        removes = [s.step for s in result.plan.steps if s.step.action is ActionName.REMOVE]
        # Exactly one of the two cross removes survives (the one of the pair that goes first).
        assert sum(s.params["blocker"] in ("p0", "p1") for s in removes) == 1
        assert {"q0::v3", "q1::v4"} & set(result.spent.removed_nodes)


def test_cross_removes_with_a_shared_chain_keep_the_pair_order_the_edges_chose() -> None:
    # p0 (q0's male, under d0) lies on s1 and g1 (q1's male) on h0 with d1: each pair removes the other's
    # male, and both remove d0. When q1 goes first (its Delta gives q0's pick clear(p0)), the remove of g1 by
    # q0 is threatened by q1's pick of g1; ordering q0's remove before q1 looks at g1 would interleave the
    # pairs against that edge and leave q0's localize of p0 before q1 moves p0. The threat is resolved the
    # way the pair order already runs (q1's pick first, q0's remove of g1 then spent).
    case = Case(
        s0=state("gripper_free", "on(d1,h0)", "on(p0,s1)", "on(d0,p0)", "on(g1,h0)", "clear(d1)", "clear(d0)",
                 "clear(g1)", "movable(p0)", "movable(g1)", "movable(d0)", "movable(d1)", "fixed(h0)", "fixed(s1)",
                 "aligned(h0)", "aligned(s1)", "fits(p0,h0)", "fits(g1,s1)"),
        kinds={"p0": PEG, "g1": GEAR, "d0": PEG, "d1": PEG, "h0": HOLE, "s1": SHAFT},
        pairs={
            "q0": ("p0", "h0", ("localize h0", "localize p0", "remove p0 blocker=d0", "remove h0 blocker=d1",
                                "remove h0 blocker=g1", "pick p0", "insert p0 into=h0")),
            "q1": ("g1", "s1", ("localize s1", "localize g1", "remove p0 blocker=d0", "remove s1 blocker=p0",
                                "pick g1", "insert g1 into=s1")),
        },
    )
    for result in assert_executable_in_every_order(case):
        steps = [s.step for s in result.plan.steps]
        assert sum(s.action is ActionName.REMOVE and s.params["blocker"] == "d0" for s in steps) == 1


def test_shared_blocker_chain_with_a_held_part_keeps_one_remove() -> None:
    # cap on peg_p on hole_q, a distractor in the gripper: both pairs remove the cap and both release the
    # distractor; the merged plan does each once.
    base = Case(
        s0=state("gripper_free", "on(cap,peg_p)", "on(peg_p,hole_q)", "clear(cap)", "clear(peg_q)",
                 "clear(hole_p)", "movable(cap)", "movable(peg_p)", "movable(peg_q)", "fixed(hole_p)",
                 "fixed(hole_q)", "aligned(hole_p)", "aligned(hole_q)", "fits(peg_p,hole_p)", "fits(peg_q,hole_q)"),
        kinds={"cap": PEG, "peg_p": PEG, "peg_q": PEG, "hole_p": HOLE, "hole_q": HOLE},
        pairs={
            "p": ("peg_p", "hole_p", ("localize hole_p", "localize peg_p", "remove peg_p blocker=cap", "pick peg_p",
                                      "insert peg_p into=hole_p")),
            "q": ("peg_q", "hole_q", ("localize hole_q", "localize peg_q", "remove peg_p blocker=cap",
                                      "remove hole_q blocker=peg_p", "pick peg_q", "insert peg_q into=hole_q")),
        },
    )
    for result in assert_executable_in_every_order(held(base)):
        steps = [s.step for s in result.plan.steps]
        assert sum(s.action is ActionName.REMOVE and s.params.get("blocker") == "cap" for s in steps) == 1
        assert sum(s.action is ActionName.RELEASE for s in steps) == 1


def test_release_of_a_held_male_that_its_pair_inserts_directly_waits_or_goes() -> None:
    # The gripper starts with peg_h, pair h's male, which h aligns and inserts straight from the gripper. Two
    # other pairs release peg_h to free the gripper. The release runs after h's insert (then it is spent or
    # pruned), never before it.
    case = Case(
        s0=state("holding(peg_h)", "clear(peg_h)", "clear(peg_a)", "clear(peg_c)", "clear(hole_a)", "clear(hole_c)",
                 "clear(hole_h)", "movable(peg_a)", "movable(peg_c)", "movable(peg_h)", "fixed(hole_a)",
                 "fixed(hole_c)", "fixed(hole_h)", "aligned(hole_a)", "aligned(hole_c)", "misaligned(hole_h)",
                 "fits(peg_a,hole_a)", "fits(peg_c,hole_c)", "fits(peg_h,hole_h)"),
        kinds={"peg_a": PEG, "peg_c": PEG, "peg_h": PEG, "hole_a": HOLE, "hole_c": HOLE, "hole_h": HOLE},
        pairs={
            "a": ("peg_a", "hole_a", ("release peg_h", "localize hole_a", "localize peg_a", "pick peg_a",
                                      "insert peg_a into=hole_a")),
            "c": ("peg_c", "hole_c", ("release peg_h", "localize hole_c", "localize peg_c", "pick peg_c",
                                      "insert peg_c into=hole_c")),
            "h": ("peg_h", "hole_h", ("localize hole_h", "align hole_h", "insert peg_h into=hole_h")),
        },
    )
    for result in assert_executable_in_every_order(case):
        gids = [s.gid for s in result.plan.steps]
        assert not {"a::v1", "c::v1"} & set(gids)
        assert gids.index("h::v3") < min(gids.index("a::v4"), gids.index("c::v4"))


def test_held_spur_is_released_by_both_and_picked_again_after_its_hub_is_mounted() -> None:
    # Gear chain with the spur in the gripper: the hub pair (a peg on the shaft) releases the spur to free the
    # gripper; the spur pair releases it too, looks at it and picks it again. The hub pair's net change makes
    # holding(spur) false, which the spur's insert needs; but the spur pair's own pick makes it true again,
    # so that literal does not veto the edge that carries fixed(hub) (Algorithm 4's own support).
    case = Case(
        s0=state("holding(spur)", "clear(hub)", "clear(spur)", "movable(hub)", "movable(spur)", "on(d,shaft)",
                 "clear(d)", "movable(d)", "fixed(shaft)", "aligned(shaft)", "aligned(hub)", "aligned(spur)",
                 "fits(hub,shaft)", "fits(spur,hub)"),
        kinds={"hub": GEAR, "spur": GEAR, "shaft": SHAFT, "d": PEG},
        pairs={
            "hub": ("hub", "shaft", ("release spur", "localize shaft", "localize hub", "remove shaft blocker=d",
                                     "pick hub", "insert hub into=shaft")),
            "spur": ("spur", "hub", ("release spur", "localize hub", "localize spur", "pick spur",
                                     "insert spur into=hub")),
        },
    )
    for result in assert_executable_in_every_order(case):
        assert ("hub::v6", "spur::v5") in result.cross.edges
        assert sum(s.step.action is ActionName.RELEASE for s in result.plan.steps) == 1


def test_three_level_gear_chain_with_the_top_gear_on_the_shaft() -> None:
    # clear(shaft) comes from the hub pair's own remove of the top gear, or from the top pair's pick of it;
    # the top pair needs fixed(mid), the mid pair fixed(hub): the edges that carry fixed(...) win every time.
    base = Case(
        s0=state("gripper_free", "on(top,shaft)", "clear(top)", "clear(hub)", "clear(mid)", "movable(hub)",
                 "movable(mid)", "movable(top)", "fixed(shaft)", "aligned(shaft)", "aligned(hub)", "aligned(mid)",
                 "aligned(top)", "fits(hub,shaft)", "fits(mid,hub)", "fits(top,mid)"),
        kinds={"hub": GEAR, "mid": GEAR, "top": GEAR, "shaft": SHAFT},
        pairs={
            "hub": ("hub", "shaft", ("localize shaft", "localize hub", "remove shaft blocker=top", "pick hub",
                                     "insert hub into=shaft")),
            "mid": ("mid", "hub", ("localize hub", "localize mid", "pick mid", "insert mid into=hub")),
            "top": ("top", "mid", ("localize mid", "localize top", "pick top", "insert top into=mid")),
        },
    )
    for case in (base, held(base)):
        for result in assert_executable_in_every_order(case):
            gids = [s.gid for s in result.plan.steps]
            hub_insert = next(g for g in gids if g.startswith("hub::") and result.graph is not None
                              and result.graph.nodes[g].step.action is ActionName.INSERT)
            assert gids.index(hub_insert) < min(gids.index(g) for g in gids if g.startswith(("mid::", "top::"))
                                                and result.graph is not None
                                                and result.graph.nodes[g].step.action is ActionName.INSERT)


def test_spent_steps_never_add_unmet_preconditions() -> None:
    # Dropping a spent step leaves the state a superset (no coverer, no holding kept true), so the merged
    # sequence with spent steps dropped has no unmet precondition that the same sequence with them kept
    # lacks, in every order of the class-1 scene above and its held variant.
    from pegboard.planning.topo.spent import drop_spent_steps

    case = held(Case(
        s0=state("gripper_free", "on(cap,peg_p)", "on(peg_p,hole_q)", "clear(cap)", "clear(peg_q)",
                 "clear(hole_p)", "movable(cap)", "movable(peg_p)", "movable(peg_q)", "fixed(hole_p)",
                 "fixed(hole_q)", "aligned(hole_p)", "aligned(hole_q)", "fits(peg_p,hole_p)", "fits(peg_q,hole_q)"),
        kinds={"cap": PEG, "peg_p": PEG, "peg_q": PEG, "hole_p": HOLE, "hole_q": HOLE},
        pairs={
            "p": ("peg_p", "hole_p", ("localize hole_p", "localize peg_p", "remove peg_p blocker=cap", "pick peg_p",
                                      "insert peg_p into=hole_p")),
            "q": ("peg_q", "hole_q", ("localize hole_q", "localize peg_q", "remove peg_p blocker=cap",
                                      "remove hole_q blocker=peg_p", "pick peg_q", "insert peg_q into=hole_q")),
        },
    ))
    for order in case.orders():
        graph, _ = build_global_graph(case.plans(order), case.s0, case.kinds)
        # Every step of every pair, pairs one after the other: the copies of the shared steps all present.
        sequence = [g for p in order for g in graph.pair_nodes[p]]
        before = simulate([graph.nodes[g].step for g in sequence], case.s0, case.kinds)
        kept, spent = drop_spent_steps(graph, sequence, case.s0, case.kinds)
        after = simulate([graph.nodes[g].step for g in kept], case.s0, case.kinds)
        assert spent.removed_nodes
        missing_before = {g: set(o.missing) for g, o in zip(sequence, before, strict=True)}
        for g, o in zip(kept, after, strict=True):
            assert set(o.missing) <= missing_before[g], (order, g)
        assert case.goals() <= before.final_state | after.final_state
        assert {t for t in case.goals() if t in before.final_state} <= after.final_state
