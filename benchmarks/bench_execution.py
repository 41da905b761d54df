"""Execution benchmarks (not timed tests): real-time factor, trial suite, spiral search vs clearance and XY error.

Usage::

    python benchmarks/bench_execution.py rtf
    python benchmarks/bench_execution.py trials --per-subgroup 2 --out trials.json
    python benchmarks/bench_execution.py trials --run-dir runs/trials --shard 0/2 &   # two workers share
    python benchmarks/bench_execution.py trials --run-dir runs/trials --shard 1/2     # the suite, resumably
    python benchmarks/bench_execution.py trials --run-dir runs/trials --out benchmarks/results/trials60.json

Trials run under the sensing boundary on the oracle observation with oracle plans: the "execution upper
bound (oracle perception + oracle plans)" row, with no plan repair unless ``--repair``.
    python benchmarks/bench_execution.py spiral --clearances 0.5 1 2 --errors 0 2 4 6 8 --repeats 1

Everything runs on simulated time; wall times depend on the machine's load (report the core count with them).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from pegboard.execution.cell import build_cell  # noqa: E402
from pegboard.execution.executor import ExecuteOptions  # noqa: E402
from pegboard.execution.interface import RobotInterface  # noqa: E402
from pegboard.execution.oracle import SEATED_FRACTION, SimOracle  # noqa: E402
from pegboard.execution.runtime import CellRuntime, drive  # noqa: E402
from pegboard.execution.skills import Belief, Skills  # noqa: E402
from pegboard.execution.skills.base import HandOff  # noqa: E402
from pegboard.execution.skills.insert import InsertionMode  # noqa: E402
from pegboard.execution.trials import run_trials, trial_suite  # noqa: E402
from pegboard.execution.vision import WristCamera  # noqa: E402
from pegboard.model import Pair, PairType, Part, PartKind, Pose, Scene, Shape, Task, TaskMode  # noqa: E402
from pegboard.perception import oracle_observation  # noqa: E402
from pegboard.provenance import manifest  # noqa: E402
from pegboard.scenes import load_suite  # noqa: E402
from pegboard.scenes.catalogue import CATALOGUE  # noqa: E402

logger = logging.getLogger("bench_execution")


def bench_rtf(seconds: float) -> dict[str, float]:
    """Real-time factor of the full cell (a bench100 scene, impedance loop at 1 kHz, F/T at 100 Hz)."""
    scene = load_suite("bench100").scenes[0]
    cell = build_cell(scene)
    rt = CellRuntime(cell)
    target = cell.tcp_pos()
    t0 = time.perf_counter()
    # Sweep the TCP back and forth so the controller and contacts do real work.
    for k in range(int(seconds)):
        goal = target + np.array([0.0, 0.08 if k % 2 else -0.08, 0.0])
        drive(rt, rt.move(goal, 0.0))
    wall = time.perf_counter() - t0
    return {"sim_s": cell.time, "wall_s": round(wall, 2), "real_time_factor": round(cell.time / wall, 2),
            "ngeom": cell.model.ngeom, "nbody": cell.model.nbody, "cpu_count": os.cpu_count() or 0}


def _spiral_scene(clearance_mm: float) -> tuple[Scene, dict[str, object]]:
    peg = CATALOGUE["peg_circle_M"]
    hole = dataclasses.replace(CATALOGUE["hole_circle_M"], id="hole_circle_M_bench",
                               nominal_mm=peg.nominal_mm + clearance_mm)
    catalogue = dict(CATALOGUE)
    catalogue[hole.id] = hole
    parts = [
        Part(id="peg_1", kind=PartKind.PEG, shape=Shape.CIRCLE, catalogue_id=peg.id, nominal_mm=peg.nominal_mm,
             pose=Pose(x_m=0.26, y_m=-0.12)),
        Part(id="hole_1", kind=PartKind.HOLE, shape=Shape.CIRCLE, catalogue_id=hole.id, nominal_mm=hole.nominal_mm,
             pose=Pose(x_m=0.26, y_m=0.10)),
        Part(id="gripper", kind=PartKind.GRIPPER, shape=Shape.JAW, catalogue_id="gripper_2f85", nominal_mm=85.0),
    ]
    scene = Scene(id="bench_spiral", parts=parts,
                  pairs=[Pair(id="p1", type=PairType.CIRCLE_PEG_IN_HOLE, male="peg_1", female="hole_1")],
                  task=Task(instruction="assemble everything", mode=TaskMode.MACRO, selected_pairs=["p1"]))
    return scene, catalogue  # type: ignore[return-value]


def bench_spiral(clearances: list[float], errors: list[float], repeats: int, seed: int) -> list[dict[str, float]]:
    """Insertion success of spiral search alone against hole clearance and initial XY error."""
    rng = np.random.default_rng(seed)
    rows = []
    for clearance in clearances:
        for err in errors:
            for rep in range(repeats):
                scene, catalogue = _spiral_scene(clearance)
                cell = build_cell(scene, catalogue=catalogue)  # type: ignore[arg-type]
                rt = CellRuntime(cell, seed=rep)
                obs = oracle_observation(scene)
                camera = WristCamera(cell)
                sk = Skills(RobotInterface.for_cell(rt, camera, obs), Belief.from_observation(obs, None))
                oracle = SimOracle(scene, cell)
                drive(rt, rt.wait(0.3))
                for gen in (sk.localize("hole_1"), sk.localize("peg_1"), sk.pick("peg_1")):
                    if not drive(rt, gen).ok:  # type: ignore[union-attr]
                        raise RuntimeError("set-up skills failed")
                a = rng.uniform(0, 2 * math.pi)
                loc = sk.belief.localized["hole_1"]
                loc.x_m += err / 1000 * math.cos(a)
                loc.y_m += err / 1000 * math.sin(a)
                t0 = cell.time
                result = drive(rt, sk.insert("peg_1", "hole_1"), timeout_s=120)
                seated = oracle.insert_fraction("peg_1", "hole_1") >= SEATED_FRACTION
                rows.append({"clearance_mm": clearance, "xy_error_mm": err, "repeat": rep,
                             "success": float(result.ok and seated),  # type: ignore[union-attr]
                             "sensed_success": float(result.ok),  # type: ignore[union-attr]
                             "insert_sim_s": round(cell.time - t0, 2),
                             "spiral_radius_mm": round(result.detail.get("spiral_radius_mm", 0.0), 2)})  # type: ignore[union-attr]
                camera.close()
                logger.info("spiral %s", rows[-1])
    return rows


def main() -> None:
    """Command line entry point."""
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    ap = argparse.ArgumentParser(description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("rtf")
    r.add_argument("--seconds", type=float, default=6.0)
    t = sub.add_parser("trials")
    t.add_argument("--per-subgroup", type=int, default=10)
    t.add_argument("--suite", default="trials60", help="execution suite: trials60, or the held-out holdout30")
    t.add_argument("--run-dir", type=Path, default=None,
                   help="keep one record per finished trial here; a rerun resumes (and reports) from it")
    t.add_argument("--shard", default="0/1", help="I/N: run every N-th trial starting at I (parallel workers)")
    t.add_argument("--out", type=Path, default=None)
    t.add_argument("--repair", action="store_true", help="compile the explicit repair node (off: no repair)")
    t.add_argument("--insertion", choices=[m.value for m in InsertionMode], default=InsertionMode.SPIRAL.value,
                   help="insert skill: spiral-only, or hybrid (spiral until capture, then the insertion policy)")
    t.add_argument("--policy-dir", type=Path, default=None, help="hybrid's policy (default: the shipped one)")
    t.add_argument("--hand-off", choices=[h.value for h in HandOff], default=HandOff.DROP.value,
                   help="where hybrid hands the male to the policy")
    s = sub.add_parser("spiral")
    s.add_argument("--clearances", type=float, nargs="+", default=[0.5, 1.0, 2.0])
    s.add_argument("--errors", type=float, nargs="+", default=[0.0, 2.0, 4.0, 6.0, 8.0])
    s.add_argument("--repeats", type=int, default=1)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    if args.cmd == "rtf":
        out: object = bench_rtf(args.seconds)
    elif args.cmd == "trials":
        index, count = (int(v) for v in args.shard.split("/"))
        options = ExecuteOptions(repair=args.repair, insertion=InsertionMode(args.insertion),
                                 policy_dir=args.policy_dir, hand_off=HandOff(args.hand_off))
        report, _ = run_trials(trial_suite(args.per_subgroup, suite=args.suite), options=options, run_dir=args.run_dir,
                               shard=(index, count))
        report = report.model_copy(update={"repair": args.repair})
        out = {"manifest": manifest({"suite": args.suite, "per_subgroup": args.per_subgroup, "repair": args.repair,
                                     "shard": args.shard, "insertion": args.insertion, "hand_off": args.hand_off,
                                     "policy_dir": str(args.policy_dir) if args.policy_dir else None},
                                    {"execution": options.seed}),
               **report.model_dump(mode="json")}
    else:
        out = bench_spiral(args.clearances, args.errors, args.repeats, args.seed)
    text = json.dumps(out, indent=2)
    if getattr(args, "out", None):
        args.out.write_text(text + "\n", encoding="utf-8")
    print(text)  # noqa: T201 - a benchmark script reports on stdout


if __name__ == "__main__":
    main()
