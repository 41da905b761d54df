"""Diagnosis: insertion policies on one hand-off of ``pegboard/PegInsert-v0``, rebuilt from a trial's.

Usage::

    python benchmarks/diag_env_case.py --policy shipped=DEFAULT --policy grasp=DIR \\
        --case shape=hexagon size=M clearance_mm=0.5 tilt_deg=1.3 friction=0.4 --offsets 0 3.3 -3.3 --xy 0 1

Prints, per policy, grasp offset and XY error, whether the male seated within the environment's 100 decisions, the
decisions used, how far the male turned in the grasp and slid (simulator truth, for this diagnosis only) and the
depth reached. ``trial_i_mixed01``'s peg_2 was handed over as above, 3.3 mm off-centre.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from pegboard.execution.insertion.env import PegInsertEnv  # noqa: E402
from pegboard.execution.insertion.policy import InsertionPolicy  # noqa: E402


def _value(text: str) -> object:
    try:
        return float(text)
    except ValueError:
        return text


def main() -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", action="append", required=True, help="NAME=DIR (DEFAULT: the shipped policy)")
    ap.add_argument("--case", nargs="+", default=[], help="InsertionCase fields as KEY=VALUE")
    ap.add_argument("--offsets", nargs="+", type=float, default=[0.0])
    ap.add_argument("--xy", nargs="+", type=float, default=[0.0])
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    case = {k: _value(v) for k, _, v in (c.partition("=") for c in args.case)}
    env = PegInsertEnv(max_steps=100)
    for spec in args.policy:
        name, _, where = spec.partition("=")
        policy = InsertionPolicy.load(None if where == "DEFAULT" else Path(where))
        for off in args.offsets:
            for xy in args.xy:
                obs, start = env.reset(seed=args.seed, options={**case, "grasp_offset_mm": off, "xy_error_mm": xy})
                done, steps, info = False, 0, start
                while not done:
                    obs, _, terminated, truncated, info = env.step(policy.act(obs))
                    done, steps = terminated or truncated, steps + 1
                print(f"{name}: offset {off:+.1f} mm, xy {xy:.1f} mm: seated {info['seated']} {info['failure']} "  # noqa: T201
                      f"after {steps} decisions; turned {info['grasp_angle_deg']:.1f} deg in the grasp, slid "
                      f"{start['grasp_height_mm'] - info['grasp_height_mm']:.1f} mm; depth {info['depth_mm']:.1f} mm")


if __name__ == "__main__":
    main()
