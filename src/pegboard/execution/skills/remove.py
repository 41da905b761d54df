"""remove(target, blocker): the localize -> pick -> release subtree applied to the blocker, then the target
it uncovered is measured again (a blocker resting off-centre biases the first mask centroid by up to 12 mm)."""

from __future__ import annotations

import logging
import math
from enum import Enum

from pegboard.execution.skills.base import SkillGen, Skills, register, success, wrap_failure
from pegboard.execution.skills.localize import localize
from pegboard.execution.skills.pick import pick
from pegboard.execution.skills.release import release
from pegboard.model import ActionName, PlanStep

logger = logging.getLogger(__name__)

REMOVE_TIMEOUT_S = 90.0


class RemoveFailure(str, Enum):
    """Why remove failed (the sub-skill's own code follows after a slash)."""

    LOCALIZE_BLOCKER = "localize_blocker"
    PICK_BLOCKER = "pick_blocker"
    RELEASE_BLOCKER = "release_blocker"
    RELOCALIZE_TARGET = "relocalize_target"


@register(ActionName.REMOVE, timeout_s=REMOVE_TIMEOUT_S, causes=RemoveFailure)
def remove_step(sk: Skills, step: PlanStep) -> SkillGen:
    """Remove the step's ``blocker`` from its target."""
    return remove(sk, step.target, str(step.params["blocker"]))


def remove(sk: Skills, target_id: str, blocker_id: str) -> SkillGen:
    """Localize, pick and release the blocker; re-measure the target if it had been localized."""
    stages = ((RemoveFailure.LOCALIZE_BLOCKER, localize(sk, blocker_id)),
              (RemoveFailure.PICK_BLOCKER, pick(sk, blocker_id)),
              (RemoveFailure.RELEASE_BLOCKER, release(sk, blocker_id)))
    for code, gen in stages:
        result = yield from gen
        if not result.ok:
            return wrap_failure(code, result)
    logger.info("removed %s from %s", blocker_id, target_id)
    if target_id not in sk.belief.localized:
        return success()
    # The target's pose was measured while the blocker covered part of it, which biases the mask centroid
    # (by up to ~10 mm for a gear resting off-centre on a hole): measure it again now that it is clear.
    stale = sk.belief.localized[target_id]
    result = yield from localize(sk, target_id)
    if not result.ok:
        return wrap_failure(RemoveFailure.RELOCALIZE_TARGET, result)
    fresh = sk.belief.localized[target_id]
    return success(relocalized_shift_mm=math.hypot(fresh.x_m - stale.x_m, fresh.y_m - stale.y_m) * 1000)
