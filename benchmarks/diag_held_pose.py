"""Diagnosis, not a benchmark: where the held male sits in the fingers through each phase of every insert.

Usage::

    python benchmarks/diag_held_pose.py trial_i_mixed01 --insertion hybrid

Runs one trials60 trial (oracle observation and plans, as ``bench_execution.py trials``) and prints, when each
insert phase (the policy, the compliant push, the back-out) starts and ends, the simulator's pose of the held
male against the TCP: its yaw offset, its tilt from vertical, its XY offset from the TCP and the TCP's height
above the male's bottom. A male that slides or pivots in the grasp shows up here and nowhere the skills can
see. This reads the simulator's truth, so it is a diagnostic tool only: nothing in the skills or the executor
uses it, and it changes nothing they do.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
from collections.abc import Callable, Generator
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

from pegboard.execution.executor import ExecuteOptions  # noqa: E402
from pegboard.execution.skills import Skills  # noqa: E402
from pegboard.execution.skills import insert as insert_module  # noqa: E402
from pegboard.execution.skills.base import HandOff  # noqa: E402
from pegboard.execution.skills.insert import InsertionMode  # noqa: E402
from pegboard.execution.trials import run_trial, trial_suite  # noqa: E402

PHASES = ("_policy_insert", "_push", "_back_out")
"""The insert module's phase generators that are traced (each takes the skills object first)."""


def held_pose_line(tag: str, sk: Skills) -> str:
    """One line: the held male's true pose against the TCP, or that nothing is held."""
    cell = sk.robot._cell  # diagnosis only: the truth behind the sensing boundary
    held = sk.belief.held
    if held is None or held not in cell.parts:
        return f"{tag}: nothing held"
    p, t = cell.part_pos(held), cell.tcp_pos()
    yaw_off = math.degrees(math.remainder(cell.part_yaw(held) - cell.tcp_yaw(), 2 * math.pi))
    return (f"{tag}: {held} t={cell.time:.2f} s yaw offset {yaw_off:.1f} deg, tilt {cell.part_tilt_deg(held):.1f} deg,"
            f" XY offset ({(p[0] - t[0]) * 1e3:.1f}, {(p[1] - t[1]) * 1e3:.1f}) mm,"
            f" TCP {(t[2] - p[2]) * 1e3:.1f} mm above its bottom")


def traced(name: str, phase: Callable[..., Generator[None, None, Any]]) -> Callable[..., Generator[None, None, Any]]:
    """``phase`` with its held pose printed as it starts and as it ends."""
    def run(sk: Skills, *args: Any, **kwargs: Any) -> Generator[None, None, Any]:
        print(held_pose_line(f"{name} start", sk), flush=True)
        result = yield from phase(sk, *args, **kwargs)
        print(held_pose_line(f"{name} end", sk), flush=True)
        return result
    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("trial", help="a trials60 scene id, e.g. trial_i_mixed01")
    parser.add_argument("--insertion", choices=[m.value for m in InsertionMode], default="hybrid")
    parser.add_argument("--policy-dir", type=Path, default=None, help="hybrid's policy (default: the shipped one)")
    parser.add_argument("--hand-off", choices=[h.value for h in HandOff], default=HandOff.DROP.value)
    args = parser.parse_args()
    trials = {t.scene.id: t for t in trial_suite(10)}
    if args.trial not in trials:
        parser.error(f"unknown trial {args.trial!r}: one of {', '.join(sorted(trials))}")
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    for name in PHASES:
        setattr(insert_module, name, traced(name, getattr(insert_module, name)))
    record, _ = run_trial(trials[args.trial], options=ExecuteOptions(insertion=InsertionMode(args.insertion),
                                                                          policy_dir=args.policy_dir,
                                                                          hand_off=HandOff(args.hand_off)))
    print(record.result.model_dump_json())


if __name__ == "__main__":
    main()
