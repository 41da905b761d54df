"""insert(m, f): approach, detect contact on F/T, spiral-search for the opening, push compliantly, let go.

Success is judged on what the robot senses: the TCP depth the push reached below the localized female top
(the male's bottom relative to the female's rim, through the grasp) must reach the seat's fraction, the push
must end pressing on the seat (F/T), after the let-go the gripper must report gOBJ cleared with the
fingers at the commanded opening, and the wrist camera, from the retreat height, must see the male's top
low enough for the same seat fraction (the male may have slid up in the grasp during the push) and its
outline no wider than its own footprint (a peg lying across the female's top shows its top at about the
height a seated one would). A push
that stalls short of the seat is a false capture (a male tipped into the edge of the opening): back out and
resume the spiral where it stopped.

Two insertion modes (:class:`InsertionMode`): ``spiral`` pushes compliantly once the opening is captured;
``hybrid`` (the paper's V-B) hands control to an insertion policy at capture instead (the ``Skills``'
``insertion_actor``) where the ``Skills``' ``hand_off`` says (:class:`HandOff`: at the spiral's depth drop, the
default; lifted to the environment's free, tared start; or after spiral-only's capture confirmation), which
acts on the 12-D fusion of each decision's F/T samples and moves the commanded pose with the same action
mapping the policy was trained with (:mod:`pegboard.execution.insertion.spaces`) until the sensed depth
reaches the seat; a policy that runs out of decisions short of the seat hands back to
the compliant push before the capture is judged false, and after a false capture under the policy the rest of
the insert runs spiral-only (``detail["policy_handbacks"]``). The F/T hard interrupt stays armed: an overload
stops the policy within the sample that tripped it, like any other motion.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Generator
from enum import Enum

import numpy as np
from scipy.spatial.transform import Rotation

from pegboard.execution.cell import SAFE_Z_M
from pegboard.execution.control import COMPLIANT_STIFFNESS, FREE_STIFFNESS
from pegboard.execution.insertion.policy import InsertionActor
from pegboard.execution.insertion.spaces import (
    HAND_OFF_SETTLE_S,
    INSERTION_STIFFNESS,
    ActionMapping,
    ToolTarget,
    fuse_wrenches,
    hand_off_gap_m,
)
from pegboard.execution.interface import MaskDetection, PerceivedPart
from pegboard.execution.skills.base import (
    BelievedPose,
    HandOff,
    SkillGen,
    Skills,
    failure,
    motion_code,
    register,
    success,
    wrap_failure,
)
from pegboard.execution.skills.localize import localize
from pegboard.execution.skills.pick import pick
from pegboard.model import ActionName, PlanStep
from pegboard.world.state import SYMMETRY_DEG

logger = logging.getLogger(__name__)

APPROACH_CLEARANCE_M = 0.004
"""Gap between the male's bottom and the female's top where the slow approach starts."""
APPROACH_SPEED_M_S = 0.01
CONTACT_FORCE_N = 3.0
"""Rigid contact is declared when the upward force on the tool exceeds this."""
PUSH_FORCE_N = 10.0
SPIRAL_MAX_RADIUS_M = 0.010
SPIRAL_PITCH_M = 0.0004
"""Radial advance per turn; under twice the 0.25 mm radial clearance, so the path passes every capture zone."""
SPIRAL_SPEED_M_S = 0.012
SPIRAL_GROWTH_M_PER_RAD = SPIRAL_PITCH_M / (2 * math.pi)
"""b of the Archimedean spiral r = b theta."""
SPIRAL_MAX_DURATION_S = math.pi * SPIRAL_MAX_RADIUS_M**2 / (SPIRAL_PITCH_M * SPIRAL_SPEED_M_S)
"""Time a full spiral to the maximum radius takes (path length pi R^2 / pitch at constant speed), ~65 s."""
CAPTURE_DROP_M = 0.0015
"""Depth drop below the contact plane that means the male entered the opening."""
CAPTURE_CONFIRM_M = 0.004
"""A capture is confirmed once the male sinks this far below the contact plane."""
CAPTURE_CONFIRM_S = 0.5
SEATED_FRACTION = 0.6
"""The male counts as inserted once the sensed depth is this fraction of the way from the female's top to
its seat."""
SEATED_PUSH_FORCE_N = 1.0
"""At the end of the push the tool must still press up against the seat with at least this force."""
PUSH_TIMEOUT_S = 4.0
SPIRAL_STIFFNESS = (3000.0, 3000.0, 300.0, 60.0, 60.0, 60.0)
INSERT_TIMEOUT_S = SPIRAL_MAX_DURATION_S + 45.0
"""Simulated-time budget of one attempt: a full 10 mm spiral plus approach, push and retreat."""


INSERT_ATTEMPTS = 2
"""Tries of one insert: a male the camera sees short of the seat after the let-go is picked and inserted once
more."""
SEAT_CHECK_GATE_M = 0.02
"""After the let-go, the male's mask is the one of its category whose centre lies within this (XY) of the
localized female."""
UPRIGHT_BAND_M = 0.003
"""The male's outline is read from its mask's points within this of its top: a standing male's top face (and
the top of its sides), a lying peg's upper strip along its length. Points lower down are left out: a seated
gear's whole mask reaches about 9 mm beyond its tip radius from the mask's centre (measured; the cause is not
pinned down), its top band does not."""
UPRIGHT_MARGIN_M = 0.002
"""A male standing in its female shows no point of that band farther from the band's centre (XY) than its own
footprint's corner, ``grasp_width / sqrt(2)`` for every shape (a square's; a circle's and a hexagon's lie
inside it), plus this margin."""


POLICY_SAMPLES_PER_STEP = 10
"""F/T samples (10 ms each) per policy decision: the environment's ``samples_per_step`` (a test checks)."""
POLICY_MAX_STEPS = 100
"""Decisions the policy gets before the attempt is judged: the environment's episode budget."""
HAND_OFF_LIFT_TIMEOUT_S = 1.0
"""Longest the lift to the policy's hand-off may take (it is 1-2 mm)."""
HAND_OFF_TOLERANCE_M = 0.0002
"""The lift to the hand-off ends once the TCP is this close below its target."""
POLICY_SEAT_TOLERANCE_M = 0.001
"""The policy stops once the sensed depth is within this of the seat (the reward's seat tolerance)."""


class InsertionMode(str, Enum):
    """What moves the male once the opening is captured."""

    SPIRAL = "spiral"
    """A compliant push (hand-written)."""
    HYBRID = "hybrid"
    """The insertion policy, spiral search only until capture."""


class InsertFailure(str, Enum):
    """Why insert failed."""

    NOT_HOLDING = "not_holding"
    NOT_LOCALIZED = "not_localized"
    MOTION = "motion"
    DROPPED = "dropped"
    OVERLOAD = "overload"
    SPIRAL_EXHAUSTED = "spiral_exhausted"
    NOT_SEATED = "not_seated"
    STILL_GRIPPED = "still_gripped"


def insert_yaw(sk: Skills, male: PerceivedPart, female_id: str) -> float:
    """TCP yaw (rad) that gives the held part its insertion yaw, nearest the current TCP yaw."""
    part_goal = sk.belief.insert_yaw_deg.get(female_id, 0.0)
    base = part_goal - sk.belief.held_offset_deg
    period = SYMMETRY_DEG.get(male.shape)
    cur = math.degrees(sk.current_yaw())
    if period is None:
        return math.radians(cur)
    k = round((cur - base) / period)
    return math.radians(base + k * period)


@register(ActionName.INSERT, timeout_s=INSERT_TIMEOUT_S, causes=InsertFailure)
def insert_step(sk: Skills, step: PlanStep) -> SkillGen:
    """Insert the held target into the step's ``into`` female."""
    return insert(sk, step.target, str(step.params["into"]))


def insert(sk: Skills, male_id: str, female_id: str, attempt: int = 1) -> SkillGen:
    """Approach, contact, spiral, push, let go, retreat; judged on sensed depth and forces, then by the camera
    (module docstring). A male the camera sees short of the seat is picked again and inserted once more
    (``attempt`` counts the tries), aimed where it went part way in."""
    robot = sk.robot
    if sk.belief.held != male_id:
        return failure(InsertFailure.NOT_HOLDING, f"insert: not holding {male_id}")
    loc = sk.belief.localized.get(female_id)
    if loc is None:
        return failure(InsertFailure.NOT_LOCALIZED, f"insert: {female_id} is not localized")
    m, f = sk.part(male_id), sk.part(female_id)
    yaw = insert_yaw(sk, m, female_id)
    grasp_h = m.geometry.grasp_height_m
    top = loc.top_z_m
    start = np.array([loc.x_m, loc.y_m, top + APPROACH_CLEARANCE_M + grasp_h])
    cause = yield from sk.transit(start, yaw)
    if cause:
        return failure(motion_code(cause, InsertFailure.MOTION, InsertFailure.DROPPED), cause)
    yield from robot.wait(0.2)
    robot.tare()
    robot.set_stiffness(COMPLIANT_STIFFNESS)
    try:
        result = yield from _insert_contact(sk, m, f, start, yaw, top)
    finally:
        # Hold where the push ended before stiffening: the push target lies below the seat, and a stiff
        # spring towards it would drive the opening fingers down onto the female once the male is let go.
        robot.stop_motion()
        robot.hold_current()
        robot.set_stiffness(FREE_STIFFNESS)
    if not result.ok:
        return result
    # Let go and retreat; then judge on what was sensed.
    opening = sk.let_go(m)
    yield from robot.wait(0.4)
    opened = sk.fingers_opened(opening)
    sk.belief.held = None
    sk.belief.last_disturbance_s = robot.time
    # The male now sits on the female: that is where to look for it next (a mounted gear is a female later).
    depth = result.detail.get("depth_reached_mm", 0.0) / 1000
    male_yaw = math.degrees(sk.current_yaw()) + sk.belief.held_offset_deg
    sk.belief.poses[male_id] = BelievedPose(loc.x_m, loc.y_m, top - depth, male_yaw)
    here = robot.tcp_pos()
    cause = yield from sk.move((here[0], here[1], SAFE_Z_M), sk.current_yaw(), guard=False)
    full_depth = f.geometry.height_m - f.geometry.seat_m
    frac = depth / full_depth if full_depth > 0 else 0.0
    push_force = result.detail.get("push_force_n", 0.0)
    if frac < SEATED_FRACTION or push_force < SEATED_PUSH_FORCE_N:
        return failure(InsertFailure.NOT_SEATED, f"insert: {male_id} not seated after release ({frac:.0%} of full "
                       f"depth sensed, {push_force:.1f} N on the seat)", **result.detail)
    if not opened:
        return failure(InsertFailure.STILL_GRIPPED, f"insert: the fingers did not open around {male_id} "
                       f"({robot.finger_opening_m() * 1000:.1f} mm of {opening * 1000:.1f} mm)", **result.detail)
    if cause:
        return failure(InsertFailure.MOTION, cause, **result.detail)
    # The grasp-based depth assumes the male did not slide up between the fingers during the push; once it
    # is let go, the wrist camera sees where its top really is.
    result.detail["insert_attempts"] = float(attempt)
    seen_frac, why = _camera_verdict(sk, male_id, female_id, top, full_depth, male_yaw, result.detail)
    if not why:
        return success(sensed_fraction=frac, **result.detail)
    if seen_frac is None or attempt >= INSERT_ATTEMPTS:
        return failure(InsertFailure.NOT_SEATED, f"{why} (the grasp sensed {frac:.0%})", **result.detail)
    logger.info("%s: picking it again", why)
    # It went part way in where it stands: that is the best estimate of the opening.
    seen_at = sk.belief.poses[male_id]
    loc.x_m, loc.y_m = seen_at.x_m, seen_at.y_m
    for again in (localize(sk, male_id), pick(sk, male_id)):
        res = yield from again
        if res.ok:
            continue
        # The fingers may have pushed it home while they reached for it: look once more before giving up.
        if sk.belief.held is None:
            yield from sk.move((loc.x_m, loc.y_m, SAFE_Z_M), sk.current_yaw(), guard=False)
            _, still = _camera_verdict(sk, male_id, female_id, top, full_depth, male_yaw, result.detail)
            if not still:
                return success(sensed_fraction=frac, seated_on_regrasp=1.0, **result.detail)
        return wrap_failure(InsertFailure.NOT_SEATED, res, **result.detail)
    return (yield from insert(sk, male_id, female_id, attempt + 1))


def _camera_verdict(sk: Skills, male_id: str, female_id: str, top: float, full_depth: float, male_yaw: float,
                    detail: dict[str, float]) -> tuple[float | None, str]:
    """Look for the male in the current wrist frame (:func:`seen_male`); update its believed pose and
    ``detail["seen_fraction"]``. Returns (the seen fraction of full depth, or None when it is not seen there;
    why it is not seated, or "" when it is)."""
    loc = sk.belief.localized[female_id]
    m = sk.part(male_id)
    mask = seen_male(sk, male_id, loc.x_m, loc.y_m)
    if mask is None:
        return None, (f"insert: {male_id} not seen in {female_id} after release (no {m.category.value} mask "
                      f"within {SEAT_CHECK_GATE_M * 1000:.0f} mm)")
    seen = mask.centre
    seen_frac = (top + m.geometry.height_m - float(seen[2])) / full_depth if full_depth > 0 else 0.0
    detail["seen_fraction"] = seen_frac
    sk.belief.poses[male_id] = BelievedPose(float(seen[0]), float(seen[1]), float(seen[2]) - m.geometry.height_m,
                                            male_yaw)
    # A peg lying across the female's top can show its top at the very height a seated one would: only its
    # outline, far wider than its own footprint, tells the two apart.
    band = mask.points[mask.points[:, 2] > float(seen[2]) - UPRIGHT_BAND_M, :2]
    spread = float(np.max(np.linalg.norm(band - band.mean(axis=0), axis=1)))
    allowed = m.geometry.grasp_width_m / math.sqrt(2.0) + UPRIGHT_MARGIN_M
    detail["seen_spread_mm"] = spread * 1000
    if spread > allowed:
        return None, (f"insert: {male_id} is seen lying on {female_id}, not standing in it (its mask reaches "
                      f"{spread * 1000:.1f} mm from its centre; standing, at most {allowed * 1000:.1f} mm)")
    if seen_frac >= SEATED_FRACTION:
        return seen_frac, ""
    return seen_frac, (f"insert: {male_id} not seated after release: its top is seen "
                       f"{(float(seen[2]) - (top - full_depth + m.geometry.height_m)) * 1000:.1f} mm above the "
                       f"seat ({seen_frac:.0%} of full depth)")


def seen_male(sk: Skills, male_id: str, x_m: float, y_m: float) -> MaskDetection | None:
    """The mask of ``male_id`` in the current wrist frame: of the masks of its category whose centres lie
    within :data:`SEAT_CHECK_GATE_M` of (``x_m``, ``y_m``), the one with the highest top (the highest, because a
    gear's female may itself be a gear under it); None when there is none."""
    category = sk.part(male_id).category
    near = [det for det in sk.robot.detect()
            if det.category is category
            and math.hypot(float(det.centre[0]) - x_m, float(det.centre[1]) - y_m) < SEAT_CHECK_GATE_M]
    return max(near, key=lambda d: float(d.centre[2]), default=None)


def _insert_contact(sk: Skills, m: PerceivedPart, f: PerceivedPart, start: np.ndarray, yaw: float,
                    top: float) -> SkillGen:
    robot = sk.robot
    full_depth = f.geometry.height_m - f.geometry.seat_m
    bottom_target = start[2] - APPROACH_CLEARANCE_M - full_depth - 0.003
    t0 = robot.time
    seg = robot.move(np.array([start[0], start[1], bottom_target]), yaw, speed_m_s=APPROACH_SPEED_M_S, settle=False)
    contact_z: float | None = None
    try:
        while True:
            next(seg)
            if robot.ft().force[2] > CONTACT_FORCE_N:
                contact_z = float(robot.tcp_pos()[2])
                seg.close()
                break
            if not sk.grasp_ok():
                seg.close()
                sk.lost_held_part()
                return failure(InsertFailure.DROPPED, f"drop guard: lost {m.id} during approach")
            yield
    except StopIteration:
        pass
    if robot.overload:
        return failure(InsertFailure.OVERLOAD, robot.overload)
    if contact_z is None:
        contact_z = float(robot.tcp_pos()[2])
    # TCP height at which the male's bottom touches the female's top, from the localized pose.
    rim_z = start[2] - APPROACH_CLEARANCE_M
    depth_in = rim_z - contact_z
    detail: dict[str, float] = {"contact_depth_mm": depth_in * 1000}
    need = SEATED_FRACTION * full_depth
    actor = sk.insertion_actor
    # TCP height of HandOff.LIFTED: the male's bottom the environment's hand-off gap above the contact plane.
    lift_z = contact_z + hand_off_gap_m(m.footprint_radius_m)
    if depth_in >= CAPTURE_DROP_M:
        # Went straight in: push (or hand to the policy) to full depth.
        reached = yield from _seat(sk, actor, lift_z, bottom_target, rim_z, full_depth, yaw, detail)
        if robot.overload:
            return failure(InsertFailure.OVERLOAD, robot.overload, **detail)
    else:
        # On the rim: spiral at constant push until the depth drops, then push. A push that stalls short of
        # the seat was a false capture (the male tipped into the edge of the opening): back out to the
        # contact plane and resume the spiral where it stopped.
        theta = 0.0
        false_captures = 0
        policy = actor
        while True:
            # Spiral-only first confirms that the male keeps sinking under its push; hybrid hands over at the
            # depth drop itself unless its hand-off is the confirmed capture (HandOff).
            confirm = policy is None or sk.hand_off is HandOff.CONFIRMED
            captured, theta = yield from _spiral(sk, start[:2], contact_z, yaw, theta, confirm=confirm)
            detail["spiral_radius_mm"] = SPIRAL_GROWTH_M_PER_RAD * theta * 1000
            if robot.overload:
                return failure(InsertFailure.OVERLOAD, robot.overload, **detail)
            if not captured:
                here = robot.tcp_pos()
                yield from sk.move((here[0], here[1], top + 0.03 + m.geometry.grasp_height_m), yaw)
                return failure(InsertFailure.SPIRAL_EXHAUSTED, "insert: spiral search found no opening within 10 mm",
                               **detail)
            reached = yield from _seat(sk, policy, lift_z, bottom_target, rim_z, full_depth, yaw, detail)
            if robot.overload:
                return failure(InsertFailure.OVERLOAD, robot.overload, **detail)
            if rim_z - reached >= need:
                break
            false_captures += 1
            detail["false_captures"] = float(false_captures)
            logger.info("insert: push stalled %.1f mm deep (seat needs %.1f mm): false capture, resuming spiral",
                        (rim_z - reached) * 1000, need * 1000)
            yield from _back_out(sk, contact_z + 0.002, yaw)
            if robot.overload:
                return failure(InsertFailure.OVERLOAD, robot.overload, **detail)
            if policy is not None:
                # The policy had its capture and it stalled: the rest of this insert is spiral-only's, from the
                # spiral's start (confirmed captures, the compliant push), so a hole where the policy keeps
                # catching the rim costs hybrid one false capture, not its whole time budget.
                policy, theta = None, 0.0
                detail["policy_handbacks"] = 1.0
                logger.info("insert: false capture under the policy: spiral-only from here")
    detail["depth_reached_mm"] = (rim_z - reached) * 1000
    detail["push_force_n"] = float(robot.ft().force[2])
    detail["insert_time_s"] = robot.time - t0
    return success(**detail)


def _seat(sk: Skills, actor: InsertionActor | None, lift_z: float, bottom_target: float, rim_z: float,
          full_depth: float, yaw: float, detail: dict[str, float]) -> Generator[None, None, float]:
    """From a capture to the seat: the compliant push, or the policy from the skills' :class:`HandOff` (lifted:
    from TCP height ``lift_z``) and, where the policy stops short of the seat fraction without an overload (its
    decision budget ran out), the compliant push from where it stopped (counted in
    ``detail["policy_fallback_pushes"]``). Returns the TCP height reached."""
    if actor is None:
        return (yield from _push(sk, bottom_target, yaw))
    if sk.hand_off is HandOff.LIFTED:
        yield from _lift_to_hand_off(sk, lift_z, yaw)
        if sk.robot.overload:
            return float(sk.robot.tcp_pos()[2])
    reached = yield from _policy_insert(sk, actor, rim_z, full_depth)
    if sk.robot.overload or rim_z - reached >= SEATED_FRACTION * full_depth:
        return reached
    logger.info("insert: the policy stopped %.1f mm deep (seat needs %.1f mm): compliant push from there",
                (rim_z - reached) * 1000, SEATED_FRACTION * full_depth * 1000)
    detail["policy_fallback_pushes"] = detail.get("policy_fallback_pushes", 0.0) + 1.0
    return (yield from _push(sk, bottom_target, yaw))


def _push(sk: Skills, bottom_target: float, yaw: float) -> Generator[None, None, float]:
    """Compliant push towards a target below the seat, the tool pointing straight down at the insertion ``yaw``,
    until the TCP stalls; returns the TCP height reached. (After the policy the commanded orientation may be
    tilted: the push must not keep it.)"""
    robot = sk.robot
    robot.stop_motion()
    robot.set_stiffness(COMPLIANT_STIFFNESS)
    here = robot.tcp_pos()
    robot.set_target(np.array([here[0], here[1], bottom_target - 0.01]), yaw)
    robot.clear_feedforward()
    t_end = robot.time + PUSH_TIMEOUT_S
    last = float(here[2])
    stall_since = robot.time
    while robot.time < t_end:
        yield
        if robot.overload:
            break
        z = float(robot.tcp_pos()[2])
        if abs(z - last) > 0.0002:
            last, stall_since = z, robot.time
        elif robot.time - stall_since > 0.3:
            break
    return float(robot.tcp_pos()[2])


def _lift_to_hand_off(sk: Skills, z: float, yaw: float) -> Generator[None, None, None]:
    """Bring the male to the policy's hand-off as the environment starts its episodes: lifted at the insertion
    stiffness, the tool straight down at the insertion ``yaw``, to TCP height ``z`` (the male's bottom
    :func:`~pegboard.execution.insertion.spaces.hand_off_gap_m` above the sensed contact plane), settled for
    :data:`~pegboard.execution.insertion.spaces.HAND_OFF_SETTLE_S`, and the sensor tared there.

    Why: at the spiral's depth drop the male is pressed into the edge of the opening under the spiral's push,
    a loaded wrench no training episode starts from. From here the policy's first observations mean what they
    meant in training, and the opening the spiral found lies within about a capture radius below. (A male that
    went straight in on the approach sensed its contact inside the opening: the lift then only relieves the
    approach's push.)"""
    robot = sk.robot
    robot.stop_motion()
    robot.clear_feedforward()
    robot.set_stiffness(INSERTION_STIFFNESS)
    here = robot.tcp_pos()
    robot.set_target(np.array([here[0], here[1], z]), yaw)
    t_end = robot.time + HAND_OFF_LIFT_TIMEOUT_S
    while robot.time < t_end and float(robot.tcp_pos()[2]) < z - HAND_OFF_TOLERANCE_M and not robot.overload:
        yield
    yield from robot.wait(HAND_OFF_SETTLE_S)
    robot.tare()


def _policy_insert(sk: Skills, actor: InsertionActor, rim_z: float, full_depth: float
                   ) -> Generator[None, None, float]:
    """The policy from the captured pose until the sensed depth is within :data:`POLICY_SEAT_TOLERANCE_M` of the
    seat while pressing on it, an overload, or :data:`POLICY_MAX_STEPS` decisions; returns the TCP height reached.

    Exactly the environment's decision loop: the action's increment is spread over the decision's F/T samples,
    each applied to the commanded pose against the measured one (forward kinematics), and the observation is
    the fusion of the samples the decision saw."""
    robot = sk.robot
    robot.stop_motion()
    robot.clear_feedforward()
    robot.set_stiffness(INSERTION_STIFFNESS)
    target = ToolTarget(robot.tcp_pos(), Rotation.from_matrix(robot.tcp_rot()))
    mapping = ActionMapping()
    obs = fuse_wrenches([robot.ft()])
    seat_z = rim_z - full_depth + POLICY_SEAT_TOLERANCE_M
    for decision in range(POLICY_MAX_STEPS):
        inc = mapping.increment(actor.act(obs)).scaled(1.0 / POLICY_SAMPLES_PER_STEP)
        samples = []
        for _ in range(POLICY_SAMPLES_PER_STEP):
            target.apply(inc, robot.tcp_pos(), Rotation.from_matrix(robot.tcp_rot()))
            robot.set_target_pose(target.pos, target.quat)
            yield
            samples.append(robot.ft())
            if robot.overload:
                return float(robot.tcp_pos()[2])
        obs = fuse_wrenches(samples)
        if float(robot.tcp_pos()[2]) <= seat_z and robot.ft().force[2] >= SEATED_PUSH_FORCE_N:
            logger.info("insert: the policy seated the male after %d decisions", decision + 1)
            break
    return float(robot.tcp_pos()[2])


def _back_out(sk: Skills, z: float, yaw: float) -> Generator[None, None, None]:
    """Compliantly lift the held male straight up to height ``z`` (out of a false capture)."""
    robot = sk.robot
    here = robot.tcp_pos()
    robot.set_target(np.array([here[0], here[1], z]), yaw)
    t_end = robot.time + 1.0
    while robot.time < t_end and float(robot.tcp_pos()[2]) < z - 0.0005 and not robot.overload:
        yield


def _spiral(sk: Skills, centre: np.ndarray, contact_z: float, yaw: float,
            theta: float = 0.0, *, confirm: bool = True) -> Generator[None, None, tuple[bool, float]]:
    """Archimedean spiral r = b theta at constant tangential speed and constant push, from angle ``theta``;
    capture = a depth drop (with ``confirm``: one that keeps sinking). Returns (captured, angle reached)."""
    robot = sk.robot
    robot.stop_motion()
    robot.set_stiffness(SPIRAL_STIFFNESS)
    kz = SPIRAL_STIFFNESS[2]
    z_cmd = contact_z - PUSH_FORCE_N / kz
    b = SPIRAL_GROWTH_M_PER_RAD
    dt = 0.001
    r = b * theta
    while r < SPIRAL_MAX_RADIUS_M:
        # Advance theta so the arc length per tick matches the speed (ds = sqrt(r^2 + b^2) dtheta).
        for _ in range(10):
            theta += SPIRAL_SPEED_M_S * dt / math.hypot(b * theta, b)
        r = b * theta
        x = centre[0] + r * math.cos(theta)
        y = centre[1] + r * math.sin(theta)
        robot.set_target(np.array([x, y, z_cmd]), yaw)
        yield
        if robot.overload:
            return False, theta
        if float(robot.tcp_pos()[2]) < contact_z - CAPTURE_DROP_M:
            if not confirm:
                robot.set_stiffness(COMPLIANT_STIFFNESS)
                return True, theta
            # Confirm: a real capture keeps sinking under the push; a male tipping over an edge does not.
            here = robot.tcp_pos()
            robot.set_target(np.array([here[0], here[1], z_cmd]), yaw)
            t_end = robot.time + CAPTURE_CONFIRM_S
            while robot.time < t_end and float(robot.tcp_pos()[2]) > contact_z - CAPTURE_CONFIRM_M:
                yield
            if float(robot.tcp_pos()[2]) <= contact_z - CAPTURE_CONFIRM_M:
                robot.set_stiffness(COMPLIANT_STIFFNESS)
                return True, theta
            logger.info("spiral: false capture at r=%.1f mm, resuming", r * 1000)
            # The male tipped over an edge or wedged: measure the next drop from where it now rests.
            contact_z = float(robot.tcp_pos()[2])
            z_cmd = contact_z - PUSH_FORCE_N / kz
    robot.set_stiffness(COMPLIANT_STIFFNESS)
    return False, theta

