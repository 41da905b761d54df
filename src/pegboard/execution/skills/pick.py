"""pick(x): open, descend, close, verify gOBJ; up to three local retries; lift with the drop guard armed.

The grasp yaw keeps both fingers clear of the *believed* positions of the other instances (the Observation's
poses, updated by the robot's own localizations and placements), with square hole fixtures treated by their
corners.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Generator
from enum import Enum

import numpy as np

from pegboard.execution.cell import SAFE_Z_M
from pegboard.execution.interface import PerceivedPart
from pegboard.execution.robot import FINGER_HALF_STROKE_M
from pegboard.execution.skills.base import (
    SkillGen,
    Skills,
    failure,
    motion_code,
    register,
    success,
    wrap_failure,
)
from pegboard.execution.skills.localize import localize
from pegboard.model import ActionName, PlanStep
from pegboard.world.state import SYMMETRY_DEG

logger = logging.getLogger(__name__)

PICK_RETRIES = 3
GRASP_CLOSE_TIMEOUT_S = 0.8
PICK_APPROACH_M = 0.03
PICK_SPEED_M_S = 0.05
FINGER_CLEARANCE_M = 0.012
"""Distance from a pad's inner face to the outside of its finger plate."""
FINGER_CLEAR_ENOUGH_M = 0.02
"""Finger clearances beyond this are all equally good; then the smallest wrist rotation wins."""
DESCENT_CONTACT_N = 15.0
"""An upward force above this while descending to grasp means the fingers hit something: abort the descent."""
PICK_TIMEOUT_S = 45.0


class PickFailure(str, Enum):
    """Why pick failed."""

    ALREADY_HOLDING = "already_holding"
    NOT_LOCALIZED = "not_localized"
    RELOCALIZE = "relocalize"
    TOO_WIDE = "too_wide"
    NO_OBJECT = "no_object"
    SLIPPED = "slipped"
    DROPPED = "dropped"
    MOTION = "motion"


def grasp_yaw(sk: Skills, part: PerceivedPart, part_yaw_deg: float, x: float, y: float, opening: float) -> float:
    """TCP yaw (rad) that puts the pads on flats and keeps the fingers clear of neighbouring parts.

    Candidates are the yaws equivalent under the part's symmetry (every 15 degrees for round parts); the
    one whose two fingers are farthest from any other believed part's footprint wins, ties going to the
    smallest wrist rotation.
    """
    period = SYMMETRY_DEG.get(part.shape)
    cur = math.degrees(sk.current_yaw())
    if period is None:
        candidates = [cur + d for d in np.arange(-90.0, 90.0, 15.0)]
    else:
        base = part_yaw_deg - 90.0
        k0 = round((cur - base) / period)
        candidates = [base + (k0 + k) * period for k in range(-int(180 // period), int(180 // period) + 1)]
        candidates = [c for c in candidates if abs(c - cur) <= 180.0]
    reach = opening / 2 + FINGER_CLEARANCE_M
    # Each neighbour as a disc: round parts by their footprint's radius, square hole fixtures by the
    # circumscribed radius, so a finger cannot land on a fixture's corner.
    others = [((ox, oy), o.clearance_radius_m) for ox, oy, o in sk.others(part.id)]

    def clearance(yaw_deg: float) -> float:
        a = math.radians(yaw_deg)
        # Fingers open along the tool Y axis, which points at yaw - 90 degrees.
        ux, uy = math.sin(a), -math.cos(a)
        worst = math.inf
        for side in (1.0, -1.0):
            fx, fy = x + side * reach * ux, y + side * reach * uy
            for pos, rad in others:
                worst = min(worst, math.hypot(fx - pos[0], fy - pos[1]) - rad)
        return worst

    best = max(candidates, key=lambda c: (round(min(clearance(c), FINGER_CLEAR_ENOUGH_M), 3), -abs(c - cur)))
    return math.radians(best)


def _descend(sk: Skills, pos: tuple[float, float, float], yaw: float) -> Generator[None, None, str | None]:
    """Slow descent that stops early on contact (the pads landed on something); None unless interrupted."""
    robot = sk.robot
    gen = robot.move(np.asarray(pos, dtype=float), yaw, speed_m_s=PICK_SPEED_M_S)
    try:
        while True:
            next(gen)
            if robot.ft().force[2] > DESCENT_CONTACT_N:
                gen.close()
                robot.hold_current()
                logger.info("descent stopped by contact at z=%.3f", robot.tcp_pos()[2])
                return None
            yield
    except StopIteration as stop:
        ok = stop.value
    return None if ok else (robot.overload or "motion interrupted")


@register(ActionName.PICK, timeout_s=PICK_TIMEOUT_S, causes=PickFailure)
def pick_step(sk: Skills, step: PlanStep) -> SkillGen:
    """Pick the step's target from its localized pose."""
    return pick(sk, step.target)


def pick(sk: Skills, part_id: str) -> SkillGen:
    """Open, descend, close, verify gOBJ; up to three local retries; lift with the drop guard armed."""
    robot = sk.robot
    if sk.belief.held is not None:
        return failure(PickFailure.ALREADY_HOLDING, f"pick: gripper already holds {sk.belief.held}")
    loc = sk.belief.localized.get(part_id)
    if loc is None:
        return failure(PickFailure.NOT_LOCALIZED, f"pick: {part_id} is not localized")
    if loc.t_s < sk.belief.last_disturbance_s:
        # Self-check: the pose predates a part being put down nearby (e.g. the blocker that hid it).
        refresh = yield from localize(sk, part_id)
        if not refresh.ok:
            return wrap_failure(PickFailure.RELOCALIZE, refresh)
        loc = sk.belief.localized[part_id]
    me = sk.part(part_id)
    bottom = loc.top_z_m - me.geometry.height_m
    grasp_z = bottom + me.geometry.grasp_height_m
    width = me.geometry.grasp_width_m
    if width > 2 * FINGER_HALF_STROKE_M - 0.004:
        return failure(PickFailure.TOO_WIDE, f"pick: {part_id} is {width * 1000:.0f} mm wide, beyond the stroke")
    pregrasp = sk.opening_around(me)
    yaw = grasp_yaw(sk, me, loc.yaw_deg, loc.x_m, loc.y_m, pregrasp)
    for attempt in range(1, PICK_RETRIES + 1):
        robot.grip(close=False, opening_m=pregrasp)
        cause = yield from sk.transit(np.array([loc.x_m, loc.y_m, grasp_z + PICK_APPROACH_M]), yaw)
        if cause:
            return failure(motion_code(cause, PickFailure.MOTION), cause)
        yield from robot.wait(0.3)
        robot.tare()
        cause = yield from _descend(sk, (loc.x_m, loc.y_m, grasp_z), yaw)
        if cause:
            return failure(PickFailure.MOTION, cause)
        robot.grip(close=True)
        t_end = robot.time + GRASP_CLOSE_TIMEOUT_S
        yield from robot.wait(0.1)
        while robot.time < t_end and not robot.object_detected():
            yield
        if robot.object_detected():
            sk.belief.held = part_id
            sk.belief.held_offset_deg = loc.yaw_deg - math.degrees(yaw)
            cause = yield from sk.move((loc.x_m, loc.y_m, SAFE_Z_M), yaw)
            if cause or not robot.object_detected():
                # The part left the fingers: it is no longer where it was localized.
                sk.belief.held = None
                sk.belief.localized.pop(part_id, None)
                code = motion_code(cause, PickFailure.MOTION, PickFailure.DROPPED) if cause else PickFailure.SLIPPED
                message = cause or f"pick: {part_id} slipped out while lifting"
                if code is PickFailure.MOTION or attempt == PICK_RETRIES:
                    return failure(code, message, attempts=attempt)
                # Self-check: it fell while lifting, so it lies near where it was. Look for it with the
                # camera (the robot's own sensing; a part it never localized is still refused above) and
                # grasp again from the new pose, as another local attempt.
                logger.info("pick %s: %s (attempt %d): localizing it again", part_id, message, attempt)
                robot.grip(close=False, opening_m=pregrasp)
                refresh = yield from localize(sk, part_id)
                if not refresh.ok:
                    return failure(code, f"{message}; then {refresh.cause}", attempts=attempt)
                loc = sk.belief.localized[part_id]
                bottom = loc.top_z_m - me.geometry.height_m
                grasp_z = bottom + me.geometry.grasp_height_m
                yaw = grasp_yaw(sk, me, loc.yaw_deg, loc.x_m, loc.y_m, pregrasp)
                continue
            sk.belief.localized.pop(part_id, None)
            return success(attempts=attempt)
        logger.info("pick %s: no object detected (attempt %d)", part_id, attempt)
        robot.grip(close=False, opening_m=pregrasp)
        cause = yield from sk.move((loc.x_m, loc.y_m, grasp_z + PICK_APPROACH_M), yaw)
        if cause:
            return failure(PickFailure.MOTION, cause)
    return failure(PickFailure.NO_OBJECT, f"pick: no object detected after {PICK_RETRIES} attempts",
                   attempts=PICK_RETRIES)
