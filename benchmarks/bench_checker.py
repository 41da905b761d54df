"""Dry-run checker scaling: the incremental checker against the copying one it replaced, at 50, 100 and 200 pairs.

The checker before the incremental rewrite (kept here, and only here, as :func:`reference_dry_run`) built a
new frozenset per step and grounded every step by scanning the whole state for the held part, the target's
support and the coverers of a part (building ``state - delete`` for the guard on ``clear``), so a plan of n
steps over a state of size |S| cost O(n |S|). The library's checker (:func:`pegboard.world.checker.dry_run`)
updates one indexed :class:`~pegboard.world.actions.LiveState` in place and keeps per-step deltas, so a step
costs O(size of its effects).

Scenes are *tiled* like ``bench_topo.py``: generated scenes of :data:`TILE_PAIRS` pairs (independent
and dependent alternately, the gripper empty at the start), with part and pair ids prefixed per tile, merged
into one scene. A tile's oracle global plan starts and ends with the gripper free and touches only the
tile's parts, so the tiles' plans concatenated are a valid plan of the merged scene (``valid``). ``shuffled``
is the same steps in a seeded random order: a wrong plan with many unmet preconditions, which exercises the
optimistic path.

Timed per plan and size, best of :data:`REPEATS`: ``dry_run`` (the whole check: initial state, steps, goal
matching, which includes the O(parts^2) ``fits`` tokens of the initial state, identical in both) and
``simulate`` (the step loop alone, from a prebuilt initial state). The ratios old/new do not depend on the
machine. Every new report is compared with the reference report for equality. Usage::

    .venv/bin/python benchmarks/bench_checker.py [--sizes 50 100 200] [--json benchmarks/results/checker.json]
"""

from __future__ import annotations

import argparse
import json
import logging
import random
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TypeVar

from pegboard.model import (
    CheckReport,
    Dependency,
    GoalStatus,
    Pair,
    Part,
    PartKind,
    PlanStep,
    Scene,
    Task,
    TaskMode,
    UnmetPrecondition,
)
from pegboard.provenance import manifest
from pegboard.scenes.generator import SceneSpec, generate_scene
from pegboard.scenes.rename import renamed_parts
from pegboard.world.actions import (
    ACTION_TABLE,
    COVERING_KEYS,
    GroundAction,
    GroundingError,
    RoleSource,
    Template,
)
from pegboard.world.checker import dry_run, simulate
from pegboard.world.goals import goal_spec
from pegboard.world.oracle import global_plan
from pegboard.world.state import goal_token, initial_state, part_kinds
from pegboard.world.tokens import State, Token, tok

LOG = logging.getLogger("bench_checker")

SIZES = (50, 100, 200)
TILE_PAIRS = 4
REPEATS = 5
BASE_SEED = 5150
SHUFFLE_SEED = 7


# --- The reference: the copying checker as it was before the incremental rewrite --------------------------


def _ref_held_part(state: State) -> str | None:
    return min((t.args[0] for t in state if t.key == "holding"), default=None)


def _ref_support_of(state: State, part: str) -> str | None:
    return min((t.args[1] for t in state if t.key == "on" and t.args[0] == part), default=None)


def _ref_covered(state: State, part: str) -> bool:
    return any(t.key in COVERING_KEYS and t.args[1] == part for t in state)


def reference_ground(step: PlanStep, state: State, kinds: dict[str, PartKind]) -> GroundAction:
    """The pre-incremental ``ground``: every state lookup is a scan of the frozen state."""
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
            value = _ref_support_of(state, step.target)
        else:
            value = _ref_held_part(state)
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
    add = frozenset(
        t for t in ground_all(schema.add) if t.key != "clear" or not _ref_covered(state - delete, t.args[0])
    )
    return GroundAction(step.action, tuple(binding.items()), ground_all(schema.pre), add, delete, tuple(unbound))


@dataclass(frozen=True)
class ReferenceOutcome:
    """One step of the reference dry run, with a full copy of the state after it."""

    index: int
    step: PlanStep
    missing: list[str]
    error: str | None
    state_after: State


def reference_simulate(steps: Sequence[PlanStep], state: State, kinds: dict[str, PartKind]) -> list[ReferenceOutcome]:
    """The pre-incremental ``simulate``: a new frozenset per step, kept in every outcome."""
    outcomes: list[ReferenceOutcome] = []
    for index, step in enumerate(steps):
        try:
            action = reference_ground(step, state, kinds)
        except GroundingError as err:
            outcomes.append(ReferenceOutcome(index, step, [], str(err), state))
            continue
        missing = sorted(str(t) for t in action.pre - state)
        bound = dict(action.binding)
        for tpl in ACTION_TABLE[action.name].pre:
            if any(r in action.unbound_required for r in tpl.roles):
                missing.append(f"{tpl.key}({','.join(bound.get(r) or '?' for r in tpl.roles)})")
        state = frozenset((state - action.delete) | action.add)
        outcomes.append(ReferenceOutcome(index, step, missing, None, state))
    return outcomes


def reference_dry_run(scene: Scene, steps: Sequence[PlanStep], *, goals: Sequence[Pair] | None = None) -> CheckReport:
    """The pre-incremental ``dry_run`` (same report fields, built from :func:`reference_simulate`)."""
    goal_pairs = list(scene.goal_pairs if goals is None else goals)
    state = initial_state(scene)
    unmet: list[UnmetPrecondition] = []
    errors: list[str] = []
    for out in reference_simulate(steps, state, part_kinds(scene)):
        if out.error:
            errors.append(f"step {out.index} ({out.step.id}): {out.error}")
        elif out.missing:
            unmet.append(UnmetPrecondition(step_index=out.index, gid=None, step=out.step.describe(),
                                           missing=out.missing))
        state = out.state_after
    matching = goal_spec(scene, goal_pairs).matching(state)
    status = [
        GoalStatus(pair_id=p.id, token=str(tok("inserted", *matching[p.id]) if p.id in matching else goal_token(p)),
                    met=p.id in matching)
        for p in goal_pairs
    ]
    return CheckReport(scene_id=scene.id, step_count=len(steps), unmet=unmet, goals=status, errors=errors,
                       executable=not unmet and not errors and all(g.met for g in status),
                       final_state=sorted(str(t) for t in state))


# --- Scenes and plans --------------------------------------------------------------------------------------


def _prefixed(tile: Scene, prefix: str) -> tuple[list[Part], list[Pair]]:
    parts, pairs = renamed_parts(tile, lambda pid: prefix + pid, keep_gripper=False)
    return parts, [p.model_copy(update={"id": prefix + p.id}) for p in pairs]


def _tile(k: int, n_pairs: int, seed: int) -> Scene:
    """Tile ``k``: a generated scene with ids prefixed ``t<k>_`` whose gripper starts empty."""
    dependent = k % 2 == 1 and n_pairs >= 2
    spec = SceneSpec(scene_id=f"tile{k}", n_pairs=n_pairs, holding_rate=0.0, variant_rate=0.6,
                     dependency=Dependency.DEPENDENT if dependent else Dependency.INDEPENDENT)
    attempt = 0
    while True:
        # A dependent scene may start with a goal male in the gripper (cross holding; tiles share one gripper)
        # or add a prerequisite pair (gear chain): draw the next seed until the gripper is empty and the tile
        # has exactly the pairs asked for, so that a scene has exactly its nominal size.
        tile = generate_scene(spec, seed + 1000 * attempt + k)
        if tile.held_part is None and len(tile.pairs) == n_pairs:
            break
        attempt += 1
    parts, pairs = _prefixed(tile, f"t{k}_")
    gripper = next(p for p in tile.parts if p.kind is PartKind.GRIPPER)
    task = Task(instruction="assemble everything", mode=TaskMode.MACRO, selected_pairs=[p.id for p in pairs])
    return Scene(id=f"tile{k}", seed=tile.seed, parts=[*parts, gripper], pairs=pairs, task=task)


def tiled_scene(n_pairs: int, *, seed: int = BASE_SEED) -> tuple[Scene, list[PlanStep]]:
    """A scene of ``n_pairs`` pairs built from generated tiles, and a valid plan: the tiles' oracle plans
    concatenated (each computed on its own tile, so the oracle's search stays small)."""
    parts: list[Part] = []
    pairs: list[Pair] = []
    steps: list[PlanStep] = []
    gripper: Part | None = None
    k = 0
    while len(pairs) < n_pairs:
        tile = _tile(k, min(TILE_PAIRS, n_pairs - len(pairs)), seed)
        steps += [gs.step.model_copy(update={"id": f"t{k}_{gs.step.id}"}) for gs in global_plan(tile).steps]
        parts += [p for p in tile.parts if p.kind is not PartKind.GRIPPER]
        pairs += tile.pairs
        gripper = next(p for p in tile.parts if p.kind is PartKind.GRIPPER)
        k += 1
    assert gripper is not None
    task = Task(instruction="assemble everything", mode=TaskMode.MACRO, selected_pairs=[p.id for p in pairs])
    scene = Scene(id=f"checker{n_pairs}", seed=seed, parts=[*parts, gripper], pairs=pairs, task=task)
    return scene, steps


def shuffled(steps: Sequence[PlanStep], seed: int = SHUFFLE_SEED) -> list[PlanStep]:
    """The steps in a seeded random order (a wrong plan)."""
    out = list(steps)
    random.Random(seed).shuffle(out)
    return out


# --- Measurement -------------------------------------------------------------------------------------------

T = TypeVar("T")


def _best_of(fn: Callable[[], T], repeats: int = REPEATS) -> tuple[float, T]:
    best = float("inf")
    value: T | None = None
    for _ in range(repeats):
        start = time.perf_counter()
        value = fn()
        best = min(best, time.perf_counter() - start)
    assert value is not None
    return best, value


def measure(scene: Scene, steps: Sequence[PlanStep], plan: str) -> dict[str, object]:
    """Best-of times of the old and new checker on one plan, and whether their reports are identical."""
    s0, kinds = initial_state(scene), part_kinds(scene)
    old_s, old_report = _best_of(lambda: reference_dry_run(scene, steps))
    new_s, new_report = _best_of(lambda: dry_run(scene, steps))
    old_sim, _ = _best_of(lambda: reference_simulate(steps, s0, kinds))
    new_sim, _ = _best_of(lambda: simulate(steps, s0, kinds))
    return {
        "plan": plan,
        "pairs": len(scene.pairs),
        "parts": len(scene.parts),
        "state_tokens": len(s0),
        "steps": len(steps),
        "executable": new_report.executable,
        "unmet_steps": len(new_report.unmet),
        "identical_reports": old_report == new_report,
        "old_dry_run_ms": round(1000 * old_s, 2),
        "new_dry_run_ms": round(1000 * new_s, 2),
        "dry_run_ratio": round(old_s / new_s, 2),
        "old_simulate_ms": round(1000 * old_sim, 2),
        "new_simulate_ms": round(1000 * new_sim, 2),
        "simulate_ratio": round(old_sim / new_sim, 2),
        "old_us_per_step": round(1e6 * old_sim / len(steps), 2),
        "new_us_per_step": round(1e6 * new_sim / len(steps), 2),
    }


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, print one line per (size, plan) and optionally write JSON with a manifest."""
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    parser.add_argument("--json", type=str, default=None)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    rows: list[dict[str, object]] = []
    for n in args.sizes:
        scene, steps = tiled_scene(n)
        for name, plan in (("valid", steps), ("shuffled", shuffled(steps))):
            row = measure(scene, plan, name)
            rows.append(row)
            sys.stdout.write(
                f"pairs={row['pairs']:>4} {name:>8} steps={row['steps']:>5} tokens={row['state_tokens']:>6} "
                f"dry_run old={row['old_dry_run_ms']:>9.2f} new={row['new_dry_run_ms']:>8.2f} ms "
                f"(x{row['dry_run_ratio']}) simulate old={row['old_simulate_ms']:>9.2f} "
                f"new={row['new_simulate_ms']:>7.2f} ms (x{row['simulate_ratio']}) "
                f"executable={row['executable']} identical={row['identical_reports']}\n"
            )
    if args.json:
        config = {"sizes": args.sizes, "tile_pairs": TILE_PAIRS, "repeats": REPEATS}
        seeds = {"base_seed": BASE_SEED, "shuffle_seed": SHUFFLE_SEED}
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"manifest": manifest(config, seeds), "rows": rows}, fh, indent=1)
            fh.write("\n")
    return 0 if all(r["identical_reports"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
