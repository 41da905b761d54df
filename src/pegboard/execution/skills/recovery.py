"""Recovery: wait for the wrench to fall back inside the limits, lift, retreat to the observation pose, reset
the gripper (open it unless it still reports an object)."""

from __future__ import annotations

from enum import Enum

from pegboard.execution.cell import OBSERVATION_TCP_M, SAFE_Z_M
from pegboard.execution.control import FREE_STIFFNESS
from pegboard.execution.skills.base import SkillGen, Skills, failure, register_recovery, success

RECOVERY_SETTLE_S = 1.0
"""How long recovery holds still waiting for the F/T wrench to fall back inside the safety limits."""
RECOVERY_TIMEOUT_S = 30.0


class RecoveryFailure(str, Enum):
    """Why recovery failed."""

    FT_NOT_SETTLED = "ft_not_settled"
    MOTION = "motion"


@register_recovery(timeout_s=RECOVERY_TIMEOUT_S, causes=RecoveryFailure)
def recover(sk: Skills) -> SkillGen:
    """Lift along Z to the safe plane, retreat to the observation pose, reset the gripper."""
    robot = sk.robot
    # Re-arm the safety stop only once the wrench is back inside the limits: clearing it while a collision
    # is still pressing on the tool would trip it again on the next tick.
    t_end = robot.time + RECOVERY_SETTLE_S
    while not robot.within_limits() and robot.time < t_end:
        yield
    if not robot.within_limits():
        return failure(RecoveryFailure.FT_NOT_SETTLED,
                       f"recovery: F/T still beyond the limits after {RECOVERY_SETTLE_S:.1f} s")
    robot.clear_overload()
    robot.stop_motion()
    robot.set_stiffness(FREE_STIFFNESS)
    robot.clear_feedforward()
    here = robot.tcp_pos()
    cause = yield from sk.move((here[0], here[1], max(SAFE_Z_M, here[2] + 0.02)), sk.current_yaw(), guard=False)
    if cause:
        return failure(RecoveryFailure.MOTION, f"recovery: {cause}")
    cause = yield from sk.move(OBSERVATION_TCP_M, sk.current_yaw(), guard=False, around_base=True)
    if cause:
        return failure(RecoveryFailure.MOTION, f"recovery: {cause}")
    if not robot.object_detected():
        robot.grip(close=False)
        sk.belief.held = None
        yield from robot.wait(0.3)
    return success()
