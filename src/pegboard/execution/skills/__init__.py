"""Force-aware skills (paper section V-A), one module per skill, each registered by the action it executes.

Importing this package registers every skill in :data:`REGISTRY` (ActionName -> :class:`SkillSpec`: the
action, its simulated-time timeout per attempt and its failure-cause enum) and the recovery behaviour in
:data:`RECOVERY`; the behaviour-tree compiler reads the registry. Skills see the cell only through
:class:`~pegboard.execution.interface.RobotInterface` and act on the robot's :class:`Belief`.
"""

from __future__ import annotations

from pegboard.execution.skills import align, insert, localize, pick, recovery, release, remove
from pegboard.execution.skills.align import AlignFailure
from pegboard.execution.skills.base import (
    PREGRASP_MARGIN_M,
    RECOVERY,
    REGISTRY,
    Belief,
    BelievedPose,
    Localized,
    RecoverySpec,
    SkillGen,
    SkillResult,
    Skills,
    SkillSpec,
    SkillStatus,
    skill_spec,
    success,
)
from pegboard.execution.skills.insert import SEATED_FRACTION, SPIRAL_MAX_DURATION_S, InsertFailure
from pegboard.execution.skills.localize import SERVO_TOLERANCE_M, LocalizeFailure
from pegboard.execution.skills.pick import PickFailure
from pegboard.execution.skills.recovery import RecoveryFailure
from pegboard.execution.skills.release import ReleaseFailure
from pegboard.execution.skills.remove import RemoveFailure

__all__ = [
    "PREGRASP_MARGIN_M",
    "RECOVERY",
    "REGISTRY",
    "SEATED_FRACTION",
    "SERVO_TOLERANCE_M",
    "SPIRAL_MAX_DURATION_S",
    "AlignFailure",
    "Belief",
    "BelievedPose",
    "InsertFailure",
    "LocalizeFailure",
    "Localized",
    "PickFailure",
    "RecoveryFailure",
    "RecoverySpec",
    "ReleaseFailure",
    "RemoveFailure",
    "SkillGen",
    "SkillResult",
    "SkillSpec",
    "SkillStatus",
    "Skills",
    "align",
    "insert",
    "localize",
    "pick",
    "recovery",
    "release",
    "remove",
    "skill_spec",
    "success",
]
