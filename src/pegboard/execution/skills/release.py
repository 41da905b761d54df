"""release(x): carry the held part to a free table spot, set it down, open and lift.

The free spot is chosen against the *believed* positions of the other instances. The self-check is sensed:
the TCP reached the set-down height (the part's bottom at the table, through the grasp), and after opening
the gripper reports gOBJ cleared with the fingers at the commanded opening.
"""

from __future__ import annotations

import logging
import math
from enum import Enum

import numpy as np

from pegboard.execution.cell import SAFE_Z_M
from pegboard.execution.skills.base import (
    BelievedPose,
    SkillGen,
    Skills,
    failure,
    motion_code,
    register,
    success,
)
from pegboard.execution.skills.pick import PICK_SPEED_M_S
from pegboard.model import ActionName, PlanStep

logger = logging.getLogger(__name__)

PLACE_GAP_M = 0.03
"""Free gap around a placed part, so open fingers can later descend around it and its neighbours."""
PLACE_RING_M = (0.2, 0.38)
PLACE_HALF_ANGLE_DEG = 60.0
SET_DOWN_GAP_M = 0.002
"""The part's bottom is carried down to this height above the table before the fingers open."""
RELEASE_REST_Z_M = 0.005
"""The TCP must bring the held part's bottom this close to the table (else something is under it)."""
RELEASE_TIMEOUT_S = 30.0


class ReleaseFailure(str, Enum):
    """Why release failed."""

    NOT_HOLDING = "not_holding"
    NO_FREE_SPOT = "no_free_spot"
    MOTION = "motion"
    DROPPED = "dropped"
    NOT_SET_DOWN = "not_set_down"
    STILL_GRIPPED = "still_gripped"


def placement_zone(sk: Skills, part_id: str) -> tuple[float, float]:
    """A free table spot for ``part_id`` among the believed positions of the other parts, nearest the TCP."""
    radius = sk.part(part_id).footprint_radius_m
    tcp = sk.robot.tcp_pos()
    occupied = [(ox, oy, o.footprint_radius_m) for ox, oy, o in sk.others(part_id)]
    best: tuple[float, float] | None = None
    best_d = math.inf
    for r in np.arange(PLACE_RING_M[0], PLACE_RING_M[1] + 1e-9, 0.02):
        for a in np.radians(np.arange(-PLACE_HALF_ANGLE_DEG, PLACE_HALF_ANGLE_DEG + 1e-9, 5.0)):
            x, y = r * math.cos(a), r * math.sin(a)
            if all(math.hypot(x - ox, y - oy) >= radius + orad + PLACE_GAP_M for ox, oy, orad in occupied):
                d = math.hypot(x - tcp[0], y - tcp[1])
                if d < best_d:
                    best, best_d = (x, y), d
    if best is None:
        raise LookupError(f"release: no free spot on the table for {part_id}")
    return best


@register(ActionName.RELEASE, timeout_s=RELEASE_TIMEOUT_S, causes=ReleaseFailure)
def release_step(sk: Skills, step: PlanStep) -> SkillGen:
    """Put the held target down in a free zone."""
    return release(sk, step.target)


def release(sk: Skills, part_id: str) -> SkillGen:
    """Carry the held part to a free zone, set it down on the table, open and lift (module docstring)."""
    robot = sk.robot
    if sk.belief.held != part_id:
        return failure(ReleaseFailure.NOT_HOLDING, f"release: not holding {part_id}")
    me = sk.part(part_id)
    try:
        x, y = placement_zone(sk, part_id)
    except LookupError as err:
        return failure(ReleaseFailure.NO_FREE_SPOT, str(err))
    yaw = sk.current_yaw()
    z = me.geometry.grasp_height_m + SET_DOWN_GAP_M
    cause = yield from sk.transit(np.array([x, y, z + 0.02]), yaw)
    if cause:
        return failure(motion_code(cause, ReleaseFailure.MOTION, ReleaseFailure.DROPPED), cause)
    cause = yield from sk.move((x, y, z), yaw, speed=PICK_SPEED_M_S)
    if cause:
        return failure(motion_code(cause, ReleaseFailure.MOTION, ReleaseFailure.DROPPED), cause)
    bottom_z = float(robot.tcp_pos()[2]) - me.geometry.grasp_height_m
    opening = sk.let_go(me)
    yield from robot.wait(0.4)
    opened = sk.fingers_opened(opening)
    held_yaw_deg = math.degrees(sk.current_yaw()) + sk.belief.held_offset_deg
    sk.belief.held = None
    sk.belief.last_disturbance_s = robot.time
    sk.belief.poses[part_id] = BelievedPose(x, y, 0.0, held_yaw_deg)
    cause = yield from sk.move((x, y, SAFE_Z_M), yaw, guard=False)
    if cause:
        return failure(ReleaseFailure.MOTION, cause)
    if bottom_z > RELEASE_REST_Z_M:
        return failure(ReleaseFailure.NOT_SET_DOWN, f"release: {part_id} did not come to rest on the table "
                       f"(set down {bottom_z * 1000:.1f} mm above it)")
    if not opened:
        return failure(ReleaseFailure.STILL_GRIPPED, f"release: the fingers did not open around {part_id}")
    return success(x_m=x, y_m=y, set_down_z_mm=bottom_z * 1000)
