"""Insertion grid (issue 12): spiral-only against hybrid insertion, in the same run, on the same cases.

Every case is one fixture and the held male (the insertion environment's scene,
:func:`pegboard.execution.insertion.env.insertion_scene`) in the full cell: the robot localizes the female and
the held male through the sensing boundary, then the simulated world is disturbed — the male is tilted in the
grasp by the case's tilt, and the robot's localized female pose is shifted by the case's XY error in a direction
drawn from the case's seed — and the registered insert skill runs, once per mode:

- ``spiral``: spiral search until capture, then the compliant push (``Skills`` without an actor);
- ``hybrid``: spiral search until capture, then the insertion policy (``--policy-dir``, default the shipped
  one);
- ``push-down`` (with ``--with-push-down``): hybrid with :class:`PushStraightDown` as the actor, which shows
  how much of hybrid's result is the hand-over itself rather than the learned policy.

``--hand-off lifted|confirmed`` moves hybrid's (and push-down's) hand-over (:class:`HandOff`); those rows are
named ``hybrid-lifted`` / ``hybrid-confirmed``, so one ``.jsonl`` holds every variant beside the spiral rows.

A case succeeds when the skill reports success and the simulator's truth has the male seated (the oracle is used
for the verdict only). Measured per case: time to seat (simulated seconds of the insert skill), and the peak and
mean F/T force norm over the skill's samples in contact (above :data:`CONTACT_N`). Each finished case is
appended to ``--out``'s ``.jsonl`` at once, so an interrupted run resumes. Run::

    python benchmarks/bench_insertion.py --out benchmarks/results/insertion_grid.json
    python benchmarks/bench_insertion.py --with-push-down --shard 0/2 &   # two processes share the grid,
    python benchmarks/bench_insertion.py --with-push-down --shard 1/2     # then rerun unsharded to report
    python benchmarks/bench_insertion.py --clearances 0.5 --errors 0 6 --tilts 0 --shapes circle --limit 2
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import math
import sys
from collections.abc import Generator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pegboard.execution.cell import build_cell
from pegboard.execution.executor import believed_held
from pegboard.execution.insertion.env import FEMALE_ID, MALE_ID, PairShape, insertion_scene, tilt_in_grasp
from pegboard.execution.insertion.policy import InsertionActor, InsertionPolicy, PushStraightDown
from pegboard.execution.interface import RobotInterface
from pegboard.execution.oracle import SEATED_FRACTION, SimOracle
from pegboard.execution.runtime import TICK_S, CellRuntime, drive
from pegboard.execution.skills import Belief, Skills
from pegboard.execution.skills.base import HandOff
from pegboard.execution.vision import WristCamera
from pegboard.io import atomic_write_text
from pegboard.model import SizeClass
from pegboard.perception import oracle_observation

logger = logging.getLogger(__name__)

CONTACT_N = 1.0
"""A sample counts as in contact above this force norm (N)."""
INSERT_TIMEOUT_S = 150.0
"""Simulated-time budget of one insert (the skill's own budget is about 110 s)."""
SETTLE_S = 0.3


def _drive_recording(rt: CellRuntime, gen: Generator[None, None, Any], timeout_s: float
                     ) -> tuple[Any, list[float]]:
    """Run a skill generator tick by tick (as :func:`drive`), recording the F/T force norm of every tick."""
    forces: list[float] = []
    t_end = rt.cell.time + timeout_s
    try:
        while True:
            next(gen)
            rt.advance(TICK_S)
            forces.append(rt.ft().force_norm)
            if rt.cell.time > t_end:
                gen.close()
                raise TimeoutError(f"insert ran past {timeout_s:.0f} s of simulated time")
    except StopIteration as stop:
        return stop.value, forces


def run_case(shape: PairShape, size: SizeClass, clearance_mm: float, error_mm: float, tilt_deg: float,
             seed: int, actor: InsertionActor | None, hand_off: HandOff = HandOff.DROP) -> dict[str, Any]:
    """One insert of one case with ``actor`` (None: spiral-only) handed the male at ``hand_off``; see the
    module docstring."""
    scene, catalogue = insertion_scene(shape, size, clearance_mm)
    cell = build_cell(scene, check_reach=False, catalogue=catalogue)
    rt = CellRuntime(cell, seed=seed)
    camera = WristCamera(cell)
    try:
        drive(rt, rt.wait(SETTLE_S))
        obs = oracle_observation(scene)
        sk = Skills(RobotInterface.for_cell(rt, camera, obs), Belief.from_observation(obs, believed_held(obs)),
                    insertion_actor=actor, hand_off=hand_off)
        for gen in (sk.localize(FEMALE_ID), sk.localize(MALE_ID)):
            result = drive(rt, gen, timeout_s=60)
            if not result.ok:  # type: ignore[attr-defined]
                raise RuntimeError(f"set-up skill failed: {result.cause}")  # type: ignore[attr-defined]
        tilt_in_grasp(cell, MALE_ID, tilt_deg)
        drive(rt, rt.wait(SETTLE_S))
        direction = np.random.default_rng(seed).uniform(0.0, 2.0 * math.pi)
        loc = sk.belief.localized[FEMALE_ID]
        loc.x_m += error_mm / 1000.0 * math.cos(direction)
        loc.y_m += error_mm / 1000.0 * math.sin(direction)
        rt.peak_force_n = 0.0
        t0 = cell.time
        try:
            result, forces = _drive_recording(rt, sk.insert(MALE_ID, FEMALE_ID), INSERT_TIMEOUT_S)
            code, cause = result.code, result.cause
            ok = bool(result.ok)
            detail = result.detail
        except TimeoutError as err:
            forces, code, cause, ok, detail = [], "timeout", str(err), False, {}
        seated = SimOracle(scene, cell).insert_fraction(MALE_ID, FEMALE_ID) >= SEATED_FRACTION
        contact = [f for f in forces if f > CONTACT_N]
        return {"success": bool(ok and seated), "sensed_success": ok, "true_seated": bool(seated),
                "time_s": round(cell.time - t0, 3), "peak_force_n": round(max(forces, default=0.0), 2),
                "mean_contact_force_n": round(float(np.mean(contact)), 2) if contact else 0.0,
                "failure": None if ok else f"{code}: {cause}",
                # how often the skill fell back on itself: a second insert after the camera saw the male short
                # of the seat (or a seat the camera saw after the fingers, reaching for it again, pushed it
                # home), and the compliant push after the policy ran out of decisions
                "insert_attempts": int(detail.get("insert_attempts", 1)),
                "seated_on_regrasp": int(detail.get("seated_on_regrasp", 0)),
                "policy_fallback_pushes": int(detail.get("policy_fallback_pushes", 0))}
    finally:
        camera.close()


def _rate(rows: Sequence[dict[str, Any]]) -> float | None:
    return round(100.0 * sum(r["success"] for r in rows) / len(rows), 1) if rows else None


def summarise(rows: Sequence[dict[str, Any]], modes: Sequence[str]) -> dict[str, Any]:
    """Per mode: success %, on the bar's subsets too, time to seat and forces; cases one mode loses."""
    by_mode = {m: [r for r in rows if r["mode"] == m] for m in modes}
    out: dict[str, Any] = {}
    for mode, rs in by_mode.items():
        ok = [r for r in rs if r["success"]]
        out[mode] = {
            "cases": len(rs), "success_pct": _rate(rs),
            "success_pct_0p5mm_error_le_5mm": _rate([r for r in rs if r["clearance_mm"] == 0.5
                                                      and r["xy_error_mm"] <= 5]),
            "success_pct_0p5mm_error_6_8mm": _rate([r for r in rs if r["clearance_mm"] == 0.5
                                                     and r["xy_error_mm"] >= 6]),
            "mean_time_to_seat_s": round(float(np.mean([r["time_s"] for r in ok])), 2) if ok else None,
            "mean_peak_force_n": round(float(np.mean([r["peak_force_n"] for r in rs])), 2) if rs else None,
            "mean_contact_force_n": round(float(np.mean([r["mean_contact_force_n"] for r in rs])), 2) if rs else None,
            "cases_inserted_twice": sum(r.get("insert_attempts", 1) > 1 for r in rs),
            "cases_seated_on_regrasp": sum(r.get("seated_on_regrasp", 0) for r in rs),
            "policy_fallback_pushes": sum(r.get("policy_fallback_pushes", 0) for r in rs),
            "by_clearance": {str(c): _rate([r for r in rs if r["clearance_mm"] == c])
                             for c in sorted({r["clearance_mm"] for r in rs})},
        }
    hybrid = next((m for m in by_mode if m.startswith("hybrid")), None)
    if "spiral" in by_mode and hybrid is not None:
        spiral = {r["case"]: r["success"] for r in by_mode["spiral"]}
        out["hybrid_fails_where_spiral_passes"] = sorted(r["case"] for r in by_mode[hybrid]
                                                         if not r["success"] and spiral.get(r["case"]))
        out["hybrid_passes_where_spiral_fails"] = sorted(r["case"] for r in by_mode[hybrid]
                                                         if r["success"] and spiral.get(r["case"]) is False)
    return out


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    from rich.progress import Progress

    from pegboard.provenance import manifest

    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", nargs="+", default=["circle", "hexagon", "square"])
    ap.add_argument("--sizes", nargs="+", default=["M"])
    ap.add_argument("--clearances", nargs="+", type=float, default=[0.5, 1.0, 2.0])
    ap.add_argument("--errors", nargs="+", type=float, default=[0.0, 2.0, 4.0, 5.0, 6.0, 8.0])
    ap.add_argument("--tilts", nargs="+", type=float, default=[0.0, 1.0, 2.0])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0], help="seeds of the error directions")
    ap.add_argument("--policy-dir", type=Path, default=None, help="hybrid's policy (default: the shipped one)")
    ap.add_argument("--hand-off", choices=[h.value for h in HandOff], default=HandOff.DROP.value,
                    help="where hybrid (and push-down) hand over; other than drop, their rows are named "
                         "hybrid-HAND_OFF (push-down-HAND_OFF)")
    ap.add_argument("--with-push-down", action="store_true", help="also hybrid with the push-down actor")
    ap.add_argument("--spiral-only", action="store_true", help="no hybrid row (no policy needed)")
    ap.add_argument("--limit", type=int, default=None, help="first N cases only")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/insertion_grid.json"))
    ap.add_argument("--shard", default="0/1",
                    help="I/N: run every N-th case from the I-th (processes share the .jsonl; a shard writes no "
                         "summary: rerun without --shard to report)")
    args = ap.parse_args(argv)
    try:
        shard_index, shard_count = (int(v) for v in args.shard.split("/"))
        if not 0 <= shard_index < shard_count:
            raise ValueError
    except ValueError:
        print(f"error: --shard {args.shard!r}: expected I/N with 0 <= I < N", file=sys.stderr)  # noqa: T201
        return 2
    try:
        shapes = [PairShape(s) for s in args.shapes]
        sizes = [SizeClass(s) for s in args.sizes]
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)  # noqa: T201 - a benchmark's command line
        return 2
    hand_off = HandOff(args.hand_off)
    suffix = "" if hand_off is HandOff.DROP else f"-{hand_off.value}"
    actors: dict[str, InsertionActor | None] = {"spiral": None}
    if not args.spiral_only:
        try:
            actors["hybrid" + suffix] = InsertionPolicy.load(args.policy_dir)
        except (FileNotFoundError, ValueError) as err:
            print(f"error: --policy-dir: {err}", file=sys.stderr)  # noqa: T201
            return 2
    if args.with_push_down:
        actors["push-down" + suffix] = PushStraightDown()
    cases = list(itertools.product(shapes, sizes, args.clearances, args.errors, args.tilts, args.seeds))
    cases = cases[:args.limit] if args.limit else cases
    log = args.out.with_suffix(".jsonl")
    done: dict[tuple[str, str], dict[str, Any]] = {}
    if log.exists():
        for line in log.read_text(encoding="utf-8").splitlines():
            row = json.loads(line)
            done[(row["case"], row["mode"])] = row
    log.parent.mkdir(parents=True, exist_ok=True)
    with Progress() as bar, log.open("a", encoding="utf-8") as sink:
        task = bar.add_task("insert grid", total=len(cases) * len(actors))
        for k, (shape, size, clearance, error, tilt, seed) in enumerate(cases):
            case = f"{shape.value}_{size.value}_c{clearance:g}_e{error:g}_t{tilt:g}_s{seed}"
            for mode, actor in actors.items():
                if (case, mode) not in done and k % shard_count == shard_index:
                    row = {"case": case, "mode": mode, "shape": shape.value, "size": size.value,
                           "clearance_mm": clearance, "xy_error_mm": error, "tilt_deg": tilt, "seed": seed,
                           **run_case(shape, size, clearance, error, tilt, seed, actor,
                                      HandOff.DROP if actor is None else hand_off)}
                    sink.write(json.dumps(row) + "\n")
                    sink.flush()
                    done[(case, mode)] = row
                bar.advance(task)
    if shard_count > 1:
        print(f"shard {args.shard} done; rerun without --shard to write {args.out}")  # noqa: T201
        return 0
    rows = [r for r in done.values() if r["case"] in {f"{s.value}_{z.value}_c{c:g}_e{e:g}_t{t:g}_s{d}"
                                                      for s, z, c, e, t, d in cases}]
    doc = {"summary": summarise(rows, list(actors)), "rows": rows,
           "manifest": manifest(vars(args) | {"out": str(args.out), "policy_dir": str(args.policy_dir)}, {})}
    atomic_write_text(args.out, json.dumps(doc, indent=1, default=str) + "\n")
    print(json.dumps(doc["summary"], indent=1))  # noqa: T201
    return 0


if __name__ == "__main__":
    sys.exit(main())
