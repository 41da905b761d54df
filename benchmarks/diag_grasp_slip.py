"""Diagnosis, not a benchmark: does the insertion policy make the held male slide or pivot in the grasp in
``pegboard/PegInsert-v0``, and would any wrist F/T reading tell the robot so?

Usage::

    python benchmarks/diag_grasp_slip.py --episodes 60 --seed 1 --out benchmarks/results/grasp_slip.json
    python benchmarks/diag_grasp_slip.py --episodes 60 --seed 1 --depth-lead-mm 5 --out /tmp/slip_10N.json
    python benchmarks/diag_grasp_slip.py --episodes 60 --seed 1 --grasp-offset-mm 3 --out /tmp/slip_off3.json
    python benchmarks/diag_grasp_slip.py --episodes 60 --seed 1 --male-shift-mm 3 --out /tmp/slip_shift3.json

Runs the policy (``--policy-dir``, default the shipped one) for its environment's full decision budget on
``--episodes`` hand-offs drawn from ``--seed``: circle, hexagon and square pegs of every size, clearance 0.5, 1 or
2 mm, XY error 0-4 mm in any direction, in-grasp tilt within +-2 degrees, friction 0.3-0.5 (inside the training
curriculum's last stage, XY 0-8 mm and tilt 0-2 degrees; none of these is a reporting case). ``--grasp-offset-mm``
also holds the male off its centre along the pads (the environment's ``grasp_offset_mm``, alternating sides: the
female moves with it, so the XY error stays the male's own, as after a spiral capture with an off-centre grasp);
``--male-shift-mm`` instead moves the male alone along the pads after the reset's tare, so that the shift also
adds to the XY error (how this diagnosis held the male off-centre before the environment had the option).
After every decision it reads, from the simulator's truth, how far the TCP has moved down the male
(slip, mm) and how far the male has turned against the TCP's axis (in-grasp pivot, degrees); and, from the sensed
F/T window the policy saw, the mean axial force, the mean torque magnitude at the sensor and the horizontal moment
about the TCP (the sensor torque moved to the TCP with the robot's own kinematics). The report gives, per episode,
the largest slip and pivot; and, over all decisions, the percentiles of each sensed signal for decisions in which
the male pivots (more than 0.1 degree) against those in which it holds still (under 0.03 degree): where the two
ranges overlap, no threshold on that signal can tell the robot that its grasp is going.

The truth is read for this diagnosis only; nothing in the skills or the environment's observation uses it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from rich.progress import Progress  # noqa: E402

from pegboard.execution.cell import Cell  # noqa: E402
from pegboard.execution.insertion.env import MALE_ID, PegInsertEnv, grasp_state, offset_in_grasp  # noqa: E402
from pegboard.execution.insertion.policy import InsertionPolicy  # noqa: E402
from pegboard.execution.insertion.spaces import Envelope, unscale_wrench  # noqa: E402
from pegboard.provenance import manifest  # noqa: E402

PIVOT_DEG = 0.1
"""A decision in which the male turns more than this against the TCP's axis is a pivoting one."""
STILL_DEG = 0.03
"""A decision in which it turns less than this holds still."""
PERCENTILES = (5, 25, 50, 75, 95)


def episode_cell(env: PegInsertEnv) -> Cell:
    """The running episode's simulated cell (the environment's simulator-side ``runtime``)."""
    if env.runtime is None:
        raise RuntimeError("diag_grasp_slip: no episode is running (reset the environment first)")
    return env.runtime.cell


def in_grasp(env: PegInsertEnv) -> tuple[float, float]:
    """(TCP height above the male's bottom in m, angle in degrees between the male's axis and the TCP's):
    simulator truth, for this diagnosis only."""
    height_mm, angle = grasp_state(episode_cell(env), MALE_ID)
    return height_mm / 1000.0, angle


def moment_at_tcp(env: PegInsertEnv, mean_wrench: np.ndarray) -> float:
    """Horizontal moment (N m) about the TCP of a sensed mean wrench (force, torque at the sensor): the torque
    plus (sensor - TCP) x force, with the robot's kinematics."""
    cell = episode_cell(env)
    lever = cell.data.site_xpos[cell.model.site("ft_site").id] - cell.tcp_pos()
    m = mean_wrench[3:] + np.cross(lever, mean_wrench[:3])
    return float(math.hypot(m[0], m[1]))


def draw_case(rng: np.random.Generator) -> dict[str, Any]:
    """One hand-off (module docstring)."""
    return {"shape": str(rng.choice(["circle", "hexagon", "square"])), "size": str(rng.choice(["S", "M", "L"])),
            "clearance_mm": float(rng.choice([0.5, 1.0, 2.0])), "xy_error_mm": float(rng.uniform(0, 4)),
            "xy_error_dir_deg": float(rng.uniform(0, 360)), "tilt_deg": float(rng.uniform(-2, 2)),
            "friction": float(rng.uniform(0.3, 0.5))}


def run_episode(env: PegInsertEnv, policy: InsertionPolicy, case: dict[str, Any], seed: int,
                male_shift_mm: float = 0.0) -> tuple[dict[str, Any], list[dict[str, float]]]:
    """One episode to its end; returns its summary and one row per decision."""
    obs, _ = env.reset(seed=seed, options=case)
    if male_shift_mm:
        offset_in_grasp(episode_cell(env), MALE_ID, male_shift_mm if seed % 2 == 0 else -male_shift_mm)
    h0, a0 = in_grasp(env)
    rows: list[dict[str, float]] = []
    done, info = False, dict[str, Any]()
    prev_angle = a0
    while not done:
        obs, _, terminated, truncated, info = env.step(policy.act(obs))
        done = terminated or truncated
        h, angle = in_grasp(env)
        mean = unscale_wrench(obs[:6])
        rows.append({"slip_mm": (h - h0) * 1000, "pivot_deg": angle - a0, "dpivot_deg": angle - prev_angle,
                     "fz_n": float(mean[2]), "torque_nm": float(np.linalg.norm(mean[3:])),
                     "moment_tcp_nm": moment_at_tcp(env, mean)})
        prev_angle = angle
    summary = {"case": case, "seated": bool(info.get("is_success")), "failure": info.get("failure", ""),
               "decisions": len(rows), "max_slip_mm": round(-min(r["slip_mm"] for r in rows), 2),
               "max_pivot_deg": round(max(abs(r["pivot_deg"]) for r in rows), 2)}
    return summary, rows


def separation(rows: list[dict[str, float]]) -> dict[str, Any]:
    """Percentiles of each sensed signal in pivoting against still decisions."""
    pivot = [r for r in rows if r["dpivot_deg"] > PIVOT_DEG]
    still = [r for r in rows if abs(r["dpivot_deg"]) < STILL_DEG]
    out: dict[str, Any] = {"pivoting_decisions": len(pivot), "still_decisions": len(still)}
    for key in ("fz_n", "torque_nm", "moment_tcp_nm"):
        out[key] = {name: ([round(float(v), 3) for v in np.percentile([r[key] for r in group], PERCENTILES)]
                           if group else [])
                    for name, group in (("pivoting", pivot), ("still", still))}
    out["percentiles"] = list(PERCENTILES)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=60)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--policy-dir", type=Path, default=None)
    parser.add_argument("--depth-lead-mm", type=float, default=None,
                        help="cap the depth target's lead at this (the trained envelope's by default)")
    parser.add_argument("--grasp-offset-mm", type=float, default=0.0,
                        help="hold the male this far off its centre along the pads, the female moved with it "
                             "(alternating sides)")
    parser.add_argument("--male-shift-mm", type=float, default=0.0,
                        help="move the male alone this far along the pads after the tare (alternating sides)")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error("--episodes must be at least 1")
    try:
        policy = InsertionPolicy.load(args.policy_dir)
    except (FileNotFoundError, ValueError) as err:
        print(f"diag_grasp_slip: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    envelope = Envelope(depth_lead_m=args.depth_lead_mm / 1000) if args.depth_lead_mm is not None else Envelope()
    env = PegInsertEnv(envelope=envelope)
    rng = np.random.default_rng(args.seed)
    episodes, rows = [], []
    t0 = time.perf_counter()
    with Progress() as progress:
        task = progress.add_task("episodes", total=args.episodes)
        for i in range(args.episodes):
            case = draw_case(rng)
            if args.grasp_offset_mm:
                case["grasp_offset_mm"] = args.grasp_offset_mm if i % 2 == 0 else -args.grasp_offset_mm
            summary, ep_rows = run_episode(env, policy, case, seed=i, male_shift_mm=args.male_shift_mm)
            episodes.append(summary)
            rows.extend(ep_rows)
            progress.advance(task)
    sep = separation(rows)
    report: dict[str, Any] = {
        "manifest": manifest({k: str(v) for k, v in vars(args).items()}, {"seed": args.seed}),
        "policy": str(policy.source),
        "envelope": dataclasses.asdict(envelope),
        "grasp_offset_mm": args.grasp_offset_mm,
        "male_shift_mm": args.male_shift_mm,
        "episodes": len(episodes),
        "seated": sum(e["seated"] for e in episodes),
        "slip_over_2mm": sum(e["max_slip_mm"] > 2.0 for e in episodes),
        "pivot_over_5deg": sum(e["max_pivot_deg"] > 5.0 for e in episodes),
        "separation": sep,
        "wall_s": round(time.perf_counter() - t0, 1),
        "per_episode": episodes,
    }
    tmp = args.out.with_suffix(args.out.suffix + ".tmp")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp.write_text(json.dumps(report, indent=1) + "\n")
    tmp.replace(args.out)
    print(f"{report['seated']}/{len(episodes)} seated; slip > 2 mm in {report['slip_over_2mm']}, pivot > 5 deg in "
          f"{report['pivot_over_5deg']}; decisions pivoting {sep['pivoting_decisions']}, still "
          f"{sep['still_decisions']}")
    for key in ("fz_n", "torque_nm", "moment_tcp_nm"):
        print(f"  {key}: pivoting {sep[key]['pivoting']}  still {sep[key]['still']}  (percentiles {PERCENTILES})")


if __name__ == "__main__":
    main()
