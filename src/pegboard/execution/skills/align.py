"""align(f): rotate the held part by the minimal angle that matches the female's symmetry (square 90,
hexagon 60). The self-check compares the commanded wrist yaw reached (forward kinematics) plus the grasp
offset with the localized hole yaw."""

from __future__ import annotations

import math
from enum import Enum

from pegboard.execution.cell import SAFE_Z_M
from pegboard.execution.skills.base import SkillGen, Skills, failure, motion_code, register, success
from pegboard.execution.skills.insert import insert_yaw
from pegboard.model import ActionName, PlanStep
from pegboard.world.state import SYMMETRY_DEG, yaw_offset_deg

ALIGN_TOLERANCE_DEG = 2.0
ALIGN_TIMEOUT_S = 20.0


class AlignFailure(str, Enum):
    """Why align failed."""

    NOTHING_HELD = "nothing_held"
    NOT_LOCALIZED = "not_localized"
    MOTION = "motion"
    DROPPED = "dropped"
    RESIDUAL = "residual"


@register(ActionName.ALIGN, timeout_s=ALIGN_TIMEOUT_S, causes=AlignFailure)
def align_step(sk: Skills, step: PlanStep) -> SkillGen:
    """Align the held part to the step's target female."""
    return align(sk, step.target)


def align(sk: Skills, female_id: str) -> SkillGen:
    """Turn the held part onto the nearest symmetric copy of the localized hole yaw (module docstring)."""
    held = sk.belief.held
    if held is None:
        return failure(AlignFailure.NOTHING_HELD, "align: nothing held")
    loc = sk.belief.localized.get(female_id)
    if loc is None:
        return failure(AlignFailure.NOT_LOCALIZED, f"align: {female_id} is not localized")
    f = sk.part(female_id)
    current = sk.belief.insert_yaw_deg.get(female_id, 0.0)
    delta = yaw_offset_deg(f.shape, loc.yaw_deg - current)
    goal = current + delta
    sk.belief.insert_yaw_deg[female_id] = goal
    yaw = insert_yaw(sk, sk.part(held), female_id)
    here = sk.robot.tcp_pos()
    cause = yield from sk.move((loc.x_m, loc.y_m, max(here[2], SAFE_Z_M)), yaw, around_base=True)
    if cause:
        return failure(motion_code(cause, AlignFailure.MOTION, AlignFailure.DROPPED), cause)
    held_yaw_deg = math.degrees(sk.current_yaw()) + sk.belief.held_offset_deg
    residual = yaw_offset_deg(f.shape, held_yaw_deg - loc.yaw_deg) if f.shape in SYMMETRY_DEG else 0.0
    if abs(residual) > ALIGN_TOLERANCE_DEG * 2:
        return failure(AlignFailure.RESIDUAL, f"align: part still {residual:.1f} deg off the hole",
                       rotation_deg=delta)
    return success(rotation_deg=delta, residual_deg=residual)
